//! From the wire protocol's configuration messages to the core's types: a `SetConfig`
//! ([`BoardConfig`]) becomes a [`ControllerConfig`], a [`ControllerKind`] (the core's one
//! table of names and codes) and the wheel-speed
//! loop's gains ([`BoardSettings`]); a `StartTrajectory` kind ([`TrajectoryKind`]) becomes a
//! [`Reference`]; and the two make one of the four controllers ([`AnyController`]).
//!
//! Only field mapping and validation: units and meanings are the same on both sides (see
//! [`crate::protocol`] for the wire fields). A board calls [`BoardSettings::from_wire`] on
//! `SetConfig` and [`AnyController::new`] on `StartTrajectory`, and acknowledges a refusal with
//! [`WireConfigError::ack_reason`].
//!
//! | wire field | core |
//! |---|---|
//! | `extended_states`, `damping`, `natural_frequency`, `extra_pole` | [`ObserverDesign`] (f32 → f64) |
//! | `discretization` ([`discretization_code`]) | [`Discretization`] |
//! | `sample_time`, `delay_samples`, `tracking_gain` | [`ControllerConfig`] |
//! | `max_vx`, `max_vy`, `max_w`, `max_wheel_speed` (0 = none) | [`VelocityLimits`] |
//! | `wheel_radius`, `base_radius`, `wheel_angle` | [`OmniKinematics`] |
//! | `controller` ([`controller_code`](crate::protocol::controller_code)), `predictor_stages` | [`ControllerKind`], stages ([`controller_from_codes`]) |
//! | `speed_kp`, `speed_ki`, `speed_ff` | [`WheelSpeedGains`] |
//! | `stage_gain` | [`SubPredictorDesign::stage_gain`] ([`BoardSettings::stage_gain`]) |
//! | `predictor` (3 × u8 + 6 × f32), `error_prediction` (code), `blend_start` (flag + 5 × f32), `command_filter` (f32) | [`ControllerConfig::predictor`], [`ControllerConfig::error_prediction`], [`ControllerConfig::reference_start`], [`ControllerConfig::command_filter`] (checked by [`ControllerConfig::validate`]) |
//! | `delay_estimation` (flag + 7 × f32) | [`ControllerConfig::delay_estimation`] (same settings; checked by [`ControllerConfig::validate`], the capacity and the controller kind by the controller: [`ConfigError::Estimation`], [`ConfigError::EstimationUnsupported`]) |

use core::fmt;

use crate::angle::Pose;
use crate::controller::{
    AdrcNoPrediction, ConfigError, ControlOutput, ControllerConfig, ControllerKind, PredictiveAdrc,
    StatePredictorController, SubPredictorController, SubPredictorDesign, TrackingController,
};
use crate::kinematics::{KinematicsError, OmniKinematics, VelocityLimits};
use crate::observer::{Discretization, ObserverDesign, ObserverError, MAX_EXTENDED_STATES};

use crate::protocol::{
    discretization_code, AckReason, BoardConfig, HeadingSpec, LissajousParams, TrajectoryKind,
};
use crate::reference::{Heading, Reference};
use crate::wheel_speed::WheelSpeedGains;

/// Why a wire configuration cannot be used. Each variant names the problem.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WireConfigError {
    /// [`BoardConfig::check`] refused it (`InvalidConfig`, or `DelayTooLong` for the capacity).
    Rejected(AckReason),
    /// `discretization` is not a [`discretization_code`].
    UnknownDiscretization(u8),
    /// `controller` is not a [`controller_code`](crate::protocol::controller_code).
    UnknownController(u8),
    /// `predictor_stages` must be > 0 for the sub-predictor controller and 0 for the others.
    StagesMismatch {
        /// The controller code.
        controller: u8,
        /// The stage count received.
        stages: u8,
    },
    /// The observer design is invalid.
    Observer(ObserverError),
    /// The kinematic parameters are invalid.
    Kinematics(KinematicsError),
    /// The controller configuration (or the controller built from it) is invalid.
    Controller(ConfigError),
}

impl WireConfigError {
    /// The reason to acknowledge the refused `SetConfig` with: the check's own reason, else
    /// [`AckReason::InvalidConfig`].
    pub fn ack_reason(&self) -> AckReason {
        match self {
            Self::Rejected(reason) => *reason,
            _ => AckReason::InvalidConfig,
        }
    }
}

impl fmt::Display for WireConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Rejected(reason) => write!(f, "configuration refused: {reason}"),
            Self::UnknownDiscretization(c) => write!(f, "unknown discretization code {c}"),
            Self::UnknownController(c) => write!(f, "unknown controller code {c}"),
            Self::StagesMismatch { controller, stages } => write!(
                f,
                "predictor_stages {stages} does not fit controller code {controller} \
                 (> 0 for the sub-predictor controller only)"
            ),
            Self::Observer(e) => write!(f, "observer: {e}"),
            Self::Kinematics(e) => write!(f, "kinematics: {e}"),
            Self::Controller(e) => write!(f, "controller: {e}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for WireConfigError {}

impl From<ConfigError> for WireConfigError {
    fn from(e: ConfigError) -> Self {
        Self::Controller(e)
    }
}

/// The [`Discretization`] of a [`discretization_code`].
pub fn discretization_from_code(code: u8) -> Result<Discretization, WireConfigError> {
    match code {
        discretization_code::EXACT => Ok(Discretization::Exact),
        discretization_code::EULER => Ok(Discretization::Euler),
        other => Err(WireConfigError::UnknownDiscretization(other)),
    }
}

/// The controller a configuration selects: its [`ControllerKind`] (from the wire's
/// `controller`, a [`controller_code`](crate::protocol::controller_code)) and the sub-predictor stage count (the wire's
/// `predictor_stages`: > 0 for [`ControllerKind::SubPredictors`], 0 for the others).
pub fn controller_from_codes(
    controller: u8,
    predictor_stages: u8,
) -> Result<(ControllerKind, usize), WireConfigError> {
    let kind = ControllerKind::from_wire_code(controller)
        .ok_or(WireConfigError::UnknownController(controller))?;
    let sub = kind == ControllerKind::SubPredictors;
    if sub != (predictor_stages > 0) {
        return Err(WireConfigError::StagesMismatch {
            controller,
            stages: predictor_stages,
        });
    }
    Ok((kind, usize::from(predictor_stages)))
}

impl TryFrom<&BoardConfig> for ControllerConfig {
    type Error = WireConfigError;

    /// Maps the fields (table in the module documentation) and validates the result with
    /// [`ControllerConfig::validate`]. `max_wheel_speed = 0` means no wheel-speed limit. The
    /// delay is not checked against a capacity here (the controllers do that).
    fn try_from(config: &BoardConfig) -> Result<Self, Self::Error> {
        let observer = ObserverDesign::new(
            usize::from(config.extended_states),
            f64::from(config.damping),
            f64::from(config.natural_frequency),
            f64::from(config.extra_pole),
        )
        .map_err(WireConfigError::Observer)?;
        let kinematics =
            OmniKinematics::new(config.wheel_radius, config.base_radius, config.wheel_angle)
                .map_err(WireConfigError::Kinematics)?;
        let controller = ControllerConfig {
            observer,
            discretization: discretization_from_code(config.discretization)?,
            sample_time: config.sample_time,
            delay_samples: usize::from(config.delay_samples),
            tracking_gain: config.tracking_gain,
            limits: VelocityLimits {
                max_vx: config.max_vx,
                max_vy: config.max_vy,
                max_w: config.max_w,
                max_wheel_speed: (config.max_wheel_speed != 0.0).then_some(config.max_wheel_speed),
            },
            kinematics,
            predictor: config.predictor,
            reference_start: config.blend_start.into(),
            error_prediction: config.error_prediction,
            delay_estimation: config.delay_estimation,
            command_filter: config.command_filter,
        };
        controller.validate()?;
        Ok(controller)
    }
}

/// An accepted `SetConfig`, in the core's types.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardSettings {
    /// Controller configuration (observer, T_s, delay, K, limits, kinematics).
    pub controller: ControllerConfig,
    /// Which controller.
    pub kind: ControllerKind,
    /// Sub-predictor stages; 0 for the other controllers.
    pub stages: usize,
    /// Sub-predictor stage gain per axis, 1/s (used by the sub-predictor controller only).
    pub stage_gain: [f32; 3],
    /// Wheel-speed loop gains.
    pub wheel: WheelSpeedGains,
    /// Telemetry every n-th step (≥ 1).
    pub telemetry_divider: u8,
}

impl BoardSettings {
    /// Checks a received configuration for a runner whose controllers have the delay-line
    /// capacity `N` ([`BoardConfig::check`], then the conversion, then building the selected
    /// controller once, which checks what the fields alone cannot, e.g. a stage count that does
    /// not divide the delay) and converts it.
    pub fn from_wire<const N: usize>(config: &BoardConfig) -> Result<Self, WireConfigError> {
        config
            .check(N, MAX_EXTENDED_STATES)
            .map_err(WireConfigError::Rejected)?;
        let wheel = WheelSpeedGains {
            kp: config.speed_kp,
            ki: config.speed_ki,
            feed_forward: config.speed_ff,
        };
        let (kind, stages) = controller_from_codes(config.controller, config.predictor_stages)?;
        let settings = Self {
            controller: ControllerConfig::try_from(config)?,
            kind,
            stages,
            stage_gain: config.stage_gain,
            wheel,
            telemetry_divider: config.telemetry_divider,
        };
        AnyController::<N>::new(&settings, Reference::Constant(Pose::zeros()))?;
        Ok(settings)
    }
}

impl From<&TrajectoryKind> for Reference {
    /// The reference of a `StartTrajectory` kind (same parameters, same units).
    fn from(kind: &TrajectoryKind) -> Self {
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
}

impl From<&Reference> for TrajectoryKind {
    /// The `StartTrajectory` kind of a reference, the exact inverse of
    /// `From<&TrajectoryKind> for Reference` for `Constant` and `Lissajous` (the paper curves
    /// are Lissajous curves here; send [`TrajectoryKind::PaperExperiment`] or
    /// [`TrajectoryKind::PaperSimulation`] by name to keep their names on the wire).
    fn from(reference: &Reference) -> Self {
        match *reference {
            Reference::Constant(p) => TrajectoryKind::Constant {
                x: p.x,
                y: p.y,
                psi: p.z,
            },
            Reference::Lissajous {
                center_x,
                center_y,
                amplitude_x,
                amplitude_y,
                frequency_x,
                frequency_y,
                phase_x,
                phase_y,
                heading,
            } => TrajectoryKind::Lissajous(LissajousParams {
                cx: center_x,
                cy: center_y,
                ax: amplitude_x,
                ay: amplitude_y,
                wx: frequency_x,
                wy: frequency_y,
                phx: phase_x,
                phy: phase_y,
                heading: match heading {
                    Heading::Fixed(psi) => HeadingSpec::Fixed(psi),
                    Heading::Tangent => HeadingSpec::Tangent,
                },
            }),
        }
    }
}

/// One of the four controllers, chosen at run time, with the delay-line capacity `N`
/// (statically dispatched).
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)] // one instance, in place
pub enum AnyController<const N: usize> {
    /// The paper's predictive ADRC.
    Predictive(PredictiveAdrc<N>),
    /// Baseline B0.
    NoPrediction(AdrcNoPrediction<N>),
    /// Baseline B1.
    StatePredictor(StatePredictorController<N>),
    /// Baseline B2.
    SubPredictor(SubPredictorController<N>),
}

impl<const N: usize> AnyController<N> {
    /// Builds the configured controller for `reference` (sub-predictors with the
    /// configuration's stage count and stage gain).
    pub fn new(settings: &BoardSettings, reference: Reference) -> Result<Self, ConfigError> {
        let design = SubPredictorDesign {
            stages: settings.stages,
            stage_gain: settings.stage_gain,
        };
        Self::build(settings.kind, &settings.controller, &design, reference)
    }

    /// Builds the controller of `kind` from `config` for `reference`: the one controller
    /// factory of the board, the simulator and the bindings. `sub_predictor` is used by
    /// [`ControllerKind::SubPredictors`] only.
    pub fn build(
        kind: ControllerKind,
        config: &ControllerConfig,
        sub_predictor: &SubPredictorDesign,
        reference: Reference,
    ) -> Result<Self, ConfigError> {
        Ok(match kind {
            ControllerKind::Proposed => Self::Predictive(PredictiveAdrc::new(config, reference)?),
            ControllerKind::NoPrediction => {
                Self::NoPrediction(AdrcNoPrediction::new(config, reference)?)
            }
            ControllerKind::StatePredictor => {
                Self::StatePredictor(StatePredictorController::new(config, reference)?)
            }
            ControllerKind::SubPredictors => Self::SubPredictor(
                SubPredictorController::with_design(config, sub_predictor, reference)?,
            ),
        })
    }

    /// Which controller this is.
    pub fn kind(&self) -> ControllerKind {
        match self {
            Self::Predictive(_) => ControllerKind::Proposed,
            Self::NoPrediction(_) => ControllerKind::NoPrediction,
            Self::StatePredictor(_) => ControllerKind::StatePredictor,
            Self::SubPredictor(_) => ControllerKind::SubPredictors,
        }
    }
}

impl<const N: usize> TrackingController for AnyController<N> {
    fn step(&mut self, t: f32, measured: Option<&Pose>) -> ControlOutput {
        match self {
            Self::Predictive(c) => c.step(t, measured),
            Self::NoPrediction(c) => c.step(t, measured),
            Self::StatePredictor(c) => c.step(t, measured),
            Self::SubPredictor(c) => c.step(t, measured),
        }
    }

    fn reset(&mut self, initial_estimate: &Pose) {
        match self {
            Self::Predictive(c) => c.reset(initial_estimate),
            Self::NoPrediction(c) => c.reset(initial_estimate),
            Self::StatePredictor(c) => c.reset(initial_estimate),
            Self::SubPredictor(c) => c.reset(initial_estimate),
        }
    }
    fn tell_delay(&mut self, tau: f32) -> bool {
        match self {
            Self::Predictive(c) => c.tell_delay(tau),
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::BOARD_DELAY_CAPACITY;
    use crate::protocol::controller_code;

    fn wire() -> BoardConfig {
        BoardConfig {
            delay_samples: 40,
            extended_states: 5,
            discretization: discretization_code::EXACT,
            controller: controller_code::PREDICTIVE_ADRC,
            predictor_stages: 0,
            sample_time: 0.005,
            damping: 1.0,
            natural_frequency: 2.0,
            extra_pole: 20.0,
            tracking_gain: [1.5, 1.4, 1.3],
            max_vx: 0.4,
            max_vy: 0.3,
            max_w: 3.5,
            max_wheel_speed: 0.0,
            wheel_radius: 0.05,
            base_radius: 0.15,
            wheel_angle: core::f32::consts::FRAC_PI_6,
            speed_kp: 0.01,
            speed_ki: 0.2,
            speed_ff: 0.05,
            telemetry_divider: 3,
            delay_estimation: None,
            stage_gain: crate::controller::DEFAULT_STAGE_GAIN,
            predictor: crate::predictor::PredictorSettings::taylor(),
            error_prediction: crate::controller::ErrorPrediction::Exponential,
            blend_start: None,
            command_filter: 0.0,
        }
    }

    #[test]
    fn references_and_trajectory_kinds_convert_both_ways_exactly() {
        let references = [
            Reference::paper_experiment(),
            Reference::paper_simulation(),
            Reference::Constant(Pose::new(0.5, -0.25, 1.0)),
            Reference::ellipse(0.1, 0.2, 0.5, 0.3, 0.7, 0.4, Heading::Fixed(0.3)),
        ];
        for r in references {
            let kind = TrajectoryKind::from(&r);
            assert_eq!(Reference::from(&kind), r);
            assert_eq!(TrajectoryKind::from(&Reference::from(&kind)), kind);
        }
        assert!(matches!(
            TrajectoryKind::from(&Reference::paper_simulation()),
            TrajectoryKind::Lissajous(LissajousParams {
                heading: HeadingSpec::Tangent,
                ..
            })
        ));
    }

    #[test]
    fn fields_map_to_the_core_types() {
        let s = BoardSettings::from_wire::<BOARD_DELAY_CAPACITY>(&wire()).unwrap();
        let c = s.controller;
        assert_eq!(c.observer, ObserverDesign::paper_experiment());
        assert_eq!(c.discretization, Discretization::Exact);
        assert_eq!((c.sample_time, c.delay_samples), (0.005, 40));
        assert_eq!(c.tracking_gain, [1.5, 1.4, 1.3]);
        assert_eq!(
            c.limits,
            VelocityLimits {
                max_vx: 0.4,
                max_vy: 0.3,
                max_w: 3.5,
                max_wheel_speed: None
            }
        );
        assert_eq!(
            c.kinematics,
            OmniKinematics::new(0.05, 0.15, core::f32::consts::FRAC_PI_6).unwrap()
        );
        assert_eq!(s.kind, ControllerKind::Proposed);
        assert_eq!(
            s.wheel,
            WheelSpeedGains {
                kp: 0.01,
                ki: 0.2,
                feed_forward: 0.05
            }
        );
        assert_eq!(s.telemetry_divider, 3);
        // A wheel limit and Euler.
        let mut w = wire();
        w.max_wheel_speed = 12.0;
        w.discretization = discretization_code::EULER;
        let c = ControllerConfig::try_from(&w).unwrap();
        assert_eq!(c.limits.max_wheel_speed, Some(12.0));
        assert_eq!(c.discretization, Discretization::Euler);
    }

    #[test]
    fn every_controller_kind_is_built() {
        let cases = [
            (
                controller_code::PREDICTIVE_ADRC,
                0,
                ControllerKind::Proposed,
            ),
            (
                controller_code::ADRC_NO_PREDICTION,
                0,
                ControllerKind::NoPrediction,
            ),
            (
                controller_code::STATE_PREDICTOR,
                0,
                ControllerKind::StatePredictor,
            ),
            (
                controller_code::SUB_PREDICTOR,
                4,
                ControllerKind::SubPredictors,
            ),
        ];
        for (code, stages, kind) in cases {
            let mut w = wire();
            w.controller = code;
            w.predictor_stages = stages;
            let s = BoardSettings::from_wire::<64>(&w).unwrap();
            assert_eq!((s.kind, s.stages), (kind, usize::from(stages)));
            assert_eq!(kind.wire_code(), code);
            let reference = Reference::from(&TrajectoryKind::PaperExperiment);
            let mut c = AnyController::<64>::new(&s, reference).unwrap();
            assert_eq!(c.kind(), kind);
            // It runs: the same outputs as the concrete controller built directly.
            let y = Pose::new(0.5, 0.0, 0.0);
            let out = c.step(0.0, Some(&y));
            let direct = match kind {
                ControllerKind::Proposed => PredictiveAdrc::<64>::new(&s.controller, reference)
                    .unwrap()
                    .step(0.0, Some(&y)),
                ControllerKind::NoPrediction => {
                    AdrcNoPrediction::<64>::new(&s.controller, reference)
                        .unwrap()
                        .step(0.0, Some(&y))
                }
                ControllerKind::StatePredictor => {
                    StatePredictorController::<64>::new(&s.controller, reference)
                        .unwrap()
                        .step(0.0, Some(&y))
                }
                ControllerKind::SubPredictors => SubPredictorController::<64>::with_design(
                    &s.controller,
                    &SubPredictorDesign {
                        stages: s.stages,
                        stage_gain: s.stage_gain,
                    },
                    reference,
                )
                .unwrap()
                .step(0.0, Some(&y)),
            };
            assert_eq!(out, direct);
        }
    }

    #[test]
    fn refusals_name_the_problem() {
        // The wire check: capacity, then ranges.
        let e = BoardSettings::from_wire::<32>(&wire()).unwrap_err();
        assert_eq!(e, WireConfigError::Rejected(AckReason::DelayTooLong));
        assert_eq!(e.ack_reason(), AckReason::DelayTooLong);
        assert_eq!(
            e.to_string(),
            "configuration refused: delay longer than the delay line"
        );
        let mut w = wire();
        w.damping = f32::NAN;
        let e = BoardSettings::from_wire::<256>(&w).unwrap_err();
        assert_eq!(e.ack_reason(), AckReason::InvalidConfig);
        // The conversion alone (no capacity): each problem by name.
        let mut w = wire();
        w.discretization = 7;
        assert_eq!(
            ControllerConfig::try_from(&w),
            Err(WireConfigError::UnknownDiscretization(7))
        );
        let mut w = wire();
        w.wheel_angle = 2.0;
        let e = ControllerConfig::try_from(&w).unwrap_err();
        assert!(matches!(e, WireConfigError::Kinematics(_)));
        assert!(e.to_string().contains("wheel angle"), "{e}");
        let mut w = wire();
        w.extended_states = 9;
        assert!(matches!(
            ControllerConfig::try_from(&w),
            Err(WireConfigError::Observer(_))
        ));
        let mut w = wire();
        w.max_wheel_speed = -1.0;
        assert!(matches!(
            ControllerConfig::try_from(&w),
            Err(WireConfigError::Controller(ConfigError::Kinematics(_)))
        ));
        assert_eq!(
            controller_from_codes(9, 0),
            Err(WireConfigError::UnknownController(9))
        );
        assert!(controller_from_codes(controller_code::SUB_PREDICTOR, 0).is_err());
        let e = controller_from_codes(controller_code::STATE_PREDICTOR, 2).unwrap_err();
        assert!(e.to_string().contains("predictor_stages 2"), "{e}");
        // What only the constructor knows: 3 stages do not divide 40 samples.
        let mut w = wire();
        w.controller = controller_code::SUB_PREDICTOR;
        w.predictor_stages = 3;
        let e = BoardSettings::from_wire::<256>(&w).unwrap_err();
        assert_eq!(
            e,
            WireConfigError::Controller(ConfigError::StagesDoNotDivideDelay {
                stages: 3,
                delay_samples: 40
            })
        );
        assert_eq!(e.ack_reason(), AckReason::InvalidConfig);
    }

    #[test]
    fn delay_estimation_is_carried_and_refused_by_name() {
        use crate::delay_estimator::{DelayEstimationSettings, EstimationError};
        let settings = DelayEstimationSettings::new(0.25, 0.05, 1.2);
        let mut w = wire();
        w.delay_estimation = Some(settings);
        let s = BoardSettings::from_wire::<BOARD_DELAY_CAPACITY>(&w).unwrap();
        assert_eq!(s.controller.delay_estimation, Some(settings));
        // The board's controller estimates: its output reports the guess, then the estimator's.
        let mut c =
            AnyController::<BOARD_DELAY_CAPACITY>::new(&s, Reference::paper_experiment()).unwrap();
        let out = c.step(0.0, Some(&Pose::new(0.5, 0.0, 0.0)));
        assert!((out.delay_estimate - 0.25).abs() < 1e-6, "{out:?}");
        // Out of range: each named.
        let cases = [
            (
                DelayEstimationSettings {
                    initial: 2.0,
                    ..settings
                },
                "initial",
            ),
            (
                DelayEstimationSettings {
                    window: f32::NAN,
                    ..settings
                },
                "window",
            ),
            (
                DelayEstimationSettings {
                    min_confidence: 1.0,
                    ..settings
                },
                "min_confidence",
            ),
            (
                DelayEstimationSettings {
                    max_rate: 0.0,
                    ..settings
                },
                "max_rate",
            ),
        ];
        for (bad, name) in cases {
            let mut w = wire();
            w.delay_estimation = Some(bad);
            let e = BoardSettings::from_wire::<BOARD_DELAY_CAPACITY>(&w).unwrap_err();
            assert!(
                matches!(e, WireConfigError::Controller(ConfigError::Estimation(_))),
                "{e:?}"
            );
            assert_eq!(e.ack_reason(), AckReason::InvalidConfig);
            assert!(e.to_string().contains(name), "{e}");
        }
        // Longer than the board's delay line (256 samples = 1.275 s at 200 Hz).
        let mut w = wire();
        w.delay_estimation = Some(DelayEstimationSettings::new(0.25, 0.05, 2.0));
        let e = BoardSettings::from_wire::<BOARD_DELAY_CAPACITY>(&w).unwrap_err();
        assert!(
            matches!(
                e,
                WireConfigError::Controller(ConfigError::Estimation(
                    EstimationError::MaxBeyondCapacity { .. }
                ))
            ),
            "{e:?}"
        );
        // Only the proposed controller estimates.
        let mut w = wire();
        w.delay_estimation = Some(settings);
        w.controller = crate::protocol::controller_code::ADRC_NO_PREDICTION;
        let e = BoardSettings::from_wire::<BOARD_DELAY_CAPACITY>(&w).unwrap_err();
        assert!(
            matches!(
                e,
                WireConfigError::Controller(ConfigError::EstimationUnsupported(_))
            ),
            "{e:?}"
        );
    }

    #[test]
    fn trajectory_kinds_map_to_references() {
        assert_eq!(
            Reference::from(&TrajectoryKind::PaperSimulation),
            Reference::paper_simulation()
        );
        assert_eq!(
            Reference::from(&TrajectoryKind::Constant {
                x: 1.0,
                y: -2.0,
                psi: 0.5
            }),
            Reference::Constant(Pose::new(1.0, -2.0, 0.5))
        );
        let l = LissajousParams {
            cx: 0.1,
            cy: 0.2,
            ax: 0.3,
            ay: 0.4,
            wx: 0.5,
            wy: 0.6,
            phx: 0.7,
            phy: 0.8,
            heading: HeadingSpec::Tangent,
        };
        assert_eq!(
            Reference::from(&TrajectoryKind::Lissajous(l)),
            Reference::Lissajous {
                center_x: 0.1,
                center_y: 0.2,
                amplitude_x: 0.3,
                amplitude_y: 0.4,
                frequency_x: 0.5,
                frequency_y: 0.6,
                phase_x: 0.7,
                phase_y: 0.8,
                heading: Heading::Tangent,
            }
        );
        let fixed = LissajousParams {
            heading: HeadingSpec::Fixed(0.25),
            ..l
        };
        assert!(matches!(
            Reference::from(&TrajectoryKind::Lissajous(fixed)),
            Reference::Lissajous {
                heading: Heading::Fixed(h),
                ..
            } if h == 0.25
        ));
    }
}
