//! From the wire to the core: a `SetConfig` ([`BoardConfig`]) becomes a
//! [`ControllerConfig`] plus the board's own settings, a `StartTrajectory` kind becomes a
//! [`Reference`], and the two make one of the four core controllers. No maths here: only
//! field mapping and the core's own validation.

use omniadrc_core::angle::Pose;
use omniadrc_core::controller::{
    AdrcNoPrediction, ConfigError, ControlOutput, ControllerConfig, PredictiveAdrc,
    StatePredictorController, SubPredictorController, SubPredictorDesign, TrackingController,
    BOARD_DELAY_CAPACITY, DEFAULT_STAGE_GAIN,
};
use omniadrc_core::kinematics::{OmniKinematics, VelocityLimits};
use omniadrc_core::observer::{Discretization, ObserverDesign, MAX_EXTENDED_STATES};
use omniadrc_core::protocol::{
    controller_code, discretization_code, AckReason, BoardConfig, HeadingSpec, TrajectoryKind,
};
use omniadrc_core::reference::{Heading, Reference};

use crate::wheel_speed::WheelSpeedGains;

/// Which controller a configuration selects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControllerKind {
    /// The paper's predictive ADRC.
    Predictive,
    /// ADRC without prediction (baseline B0).
    NoPrediction,
    /// State predictor (baseline B1).
    StatePredictor,
    /// Chain of sub-predictors with this many stages (baseline B2).
    SubPredictor(usize),
}

/// An accepted configuration, in the core's types.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardSettings {
    /// Controller configuration (observer, T_s, delay, K, limits, kinematics).
    pub controller: ControllerConfig,
    /// Which controller.
    pub kind: ControllerKind,
    /// Wheel-speed loop gains.
    pub wheel: WheelSpeedGains,
    /// Telemetry every n-th step (≥ 1).
    pub telemetry_divider: u8,
}

impl BoardSettings {
    /// Checks a received configuration ([`BoardConfig::check`] against this board's delay
    /// capacity, then the core's own validation) and converts it. The refusal reason is the
    /// one to acknowledge with.
    pub fn from_wire(config: &BoardConfig) -> Result<Self, AckReason> {
        config.check(BOARD_DELAY_CAPACITY, MAX_EXTENDED_STATES)?;
        let observer = ObserverDesign::new(
            usize::from(config.extended_states),
            f64::from(config.damping),
            f64::from(config.natural_frequency),
            f64::from(config.extra_pole),
        )
        .map_err(invalid)?;
        let discretization = match config.discretization {
            discretization_code::EULER => Discretization::Euler,
            _ => Discretization::Exact,
        };
        let kinematics =
            OmniKinematics::new(config.wheel_radius, config.base_radius, config.wheel_angle)
                .map_err(invalid)?;
        let limits = VelocityLimits {
            max_vx: config.max_vx,
            max_vy: config.max_vy,
            max_w: config.max_w,
            max_wheel_speed: (config.max_wheel_speed > 0.0).then_some(config.max_wheel_speed),
        };
        let controller = ControllerConfig {
            observer,
            discretization,
            sample_time: config.sample_time,
            delay_samples: usize::from(config.delay_samples),
            tracking_gain: config.tracking_gain,
            limits,
            kinematics,
        };
        controller.validate().map_err(invalid)?;
        let kind = match config.controller {
            controller_code::ADRC_NO_PREDICTION => ControllerKind::NoPrediction,
            controller_code::STATE_PREDICTOR => ControllerKind::StatePredictor,
            controller_code::SUB_PREDICTOR => {
                ControllerKind::SubPredictor(usize::from(config.predictor_stages))
            }
            _ => ControllerKind::Predictive,
        };
        let settings = BoardSettings {
            controller,
            kind,
            wheel: WheelSpeedGains {
                kp: config.speed_kp,
                ki: config.speed_ki,
                feed_forward: config.speed_ff,
            },
            telemetry_divider: config.telemetry_divider,
        };
        // Build once with a constant reference: the constructors check what the wire check
        // cannot (stage count dividing the delay, discretisation, …).
        let probe = Reference::Constant(Pose::zeros());
        BoardController::new(&settings, probe).map_err(invalid)?;
        Ok(settings)
    }
}

/// Any configuration error of the core maps to one ack reason.
fn invalid<E>(_: E) -> AckReason {
    AckReason::InvalidConfig
}

/// The reference of a `StartTrajectory` kind (same parameters, same units).
pub fn reference_of(kind: &TrajectoryKind) -> Reference {
    match *kind {
        TrajectoryKind::PaperExperiment => Reference::paper_experiment(),
        TrajectoryKind::PaperSimulation => Reference::paper_simulation(),
        TrajectoryKind::Lissajous(l) => Reference::Lissajous {
            center_x: l.cx,
            center_y: l.cy,
            amplitude_x: l.ax,
            amplitude_y: l.ay,
            frequency_x: l.wx,
            frequency_y: l.wy,
            phase_x: l.phx,
            phase_y: l.phy,
            heading: match l.heading {
                HeadingSpec::Fixed(psi) => Heading::Fixed(psi),
                HeadingSpec::Tangent => Heading::Tangent,
            },
        },
        TrajectoryKind::Constant { x, y, psi } => Reference::Constant(Pose::new(x, y, psi)),
    }
}

/// One of the core's four controllers with the board's delay-line capacity
/// ([`BOARD_DELAY_CAPACITY`] = 256 samples, 1.28 s at 200 Hz).
#[allow(clippy::large_enum_variant)] // lives once, in static RAM
pub enum BoardController {
    /// The paper's predictive ADRC.
    Predictive(PredictiveAdrc<BOARD_DELAY_CAPACITY>),
    /// Baseline B0.
    NoPrediction(AdrcNoPrediction<BOARD_DELAY_CAPACITY>),
    /// Baseline B1.
    StatePredictor(StatePredictorController<BOARD_DELAY_CAPACITY>),
    /// Baseline B2.
    SubPredictor(SubPredictorController<BOARD_DELAY_CAPACITY>),
}

impl BoardController {
    /// Builds the configured controller for `reference`.
    pub fn new(settings: &BoardSettings, reference: Reference) -> Result<Self, ConfigError> {
        let c = &settings.controller;
        Ok(match settings.kind {
            ControllerKind::Predictive => Self::Predictive(PredictiveAdrc::new(c, reference)?),
            ControllerKind::NoPrediction => {
                Self::NoPrediction(AdrcNoPrediction::new(c, reference)?)
            }
            ControllerKind::StatePredictor => {
                Self::StatePredictor(StatePredictorController::new(c, reference)?)
            }
            ControllerKind::SubPredictor(stages) => {
                let design = SubPredictorDesign {
                    stages,
                    stage_gain: DEFAULT_STAGE_GAIN,
                };
                Self::SubPredictor(SubPredictorController::with_design(c, &design, reference)?)
            }
        })
    }

    fn inner(&mut self) -> &mut dyn TrackingController {
        match self {
            Self::Predictive(c) => c,
            Self::NoPrediction(c) => c,
            Self::StatePredictor(c) => c,
            Self::SubPredictor(c) => c,
        }
    }
}

impl TrackingController for BoardController {
    fn step(&mut self, t: f32, measured: Option<&Pose>) -> ControlOutput {
        self.inner().step(t, measured)
    }

    fn reset(&mut self, initial_estimate: &Pose) {
        self.inner().reset(initial_estimate);
    }
}
