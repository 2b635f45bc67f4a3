//! Trajectory-tracking controllers for the delayed omnidirectional plant
//! `ξ̇(t) = R(ψ) U(t − τ) + F(t)` (`docs/method.md` §5, §8).
//!
//! * [`PredictiveAdrc`]: the paper's scheme (ESO + Taylor disturbance prediction + predicted
//!   error feedback).
//! * [`AdrcNoPrediction`]: baseline B0, the same ESO, control law ignoring the delay.
//! * [`StatePredictorController`]: baseline B1, model-based (Smith-like) pose prediction over
//!   the commands in flight, no disturbance prediction.
//! * [`SubPredictorController`]: baseline B2, a chain of sequential sub-predictors (the paper's
//!   comparison \[4\], reconstructed).
//!
//! All four are generic over the capacity `N` of their delay line of past commands
//! ([`HOST_DELAY_CAPACITY`], [`BOARD_DELAY_CAPACITY`]), never allocate, run in f32 and are built
//! with `new(&ControllerConfig, Reference) -> Result<Self, ConfigError>`. They implement
//! [`TrackingController`]; the simulator and the firmware only call
//! [`TrackingController::step`] once per sample time `T_s`, with `t = k T_s`.
//!
//! # Timing and the exact order of operations in `step`
//!
//! The plant is sampled: over `[t_k, t_(k+1))` it receives the command computed `d` samples
//! earlier, `U_(k−d)` (zero-order hold), with `τ = d T_s` (`d = ControllerConfig::delay_samples`).
//! Every controller runs the same shared code for everything but the prediction and the control
//! law, in this order, at `t = t_k` with the measurement `y_k = ξ(t_k)` (or `None`):
//!
//! 0. **Delay estimate** (only with [`ControllerConfig::delay_estimation`], [`PredictiveAdrc`]):
//!    the [`DelayEstimator`] takes `y_k` and the delay line (newest entry `U_(k−1)`) and
//!    returns τ̂, rate-limited and bounded; from here on the step uses `τ = τ̂` and
//!    `d = round(τ̂ / T_s)` (which so changes by at most one sample per step). Without
//!    estimation this step does nothing and the controllers are exactly the fixed-delay ones.
//! 1. **Applied command.** Read `applied = U(t − τ) = U_(k−d)` from the delay line (the command
//!    the plant receives over the coming sample; for `d = 0` it is the command computed in
//!    step 5, known only then).
//! 2. **Observer update.** The ESO advances from `t_(k−1)` to `t_k` with the *previous* sample's
//!    measurement `y_(k−1)` and the command applied over `[t_(k−1), t_k)`:
//!    `x_k = Φ x_(k−1) + Γ R(ψ̂_(k−1)) U_(k−1−d) + L (y_(k−1) − C x_(k−1))` (see
//!    [`ExtendedStateObserver::update`]). So `ξ̂(t_k)` is the observer's one-step prediction from
//!    the measurements up to `t_(k−1)`, consistent with its predictor-form update; `y_k` is kept
//!    for the next step. A missing (or non-finite) measurement makes that update open loop.
//!    The first finite measurement, on an observer that [`TrackingController::reset`] did not
//!    initialise, initialises it instead (`ξ̂ = y_k`, `ρ̂ = 0`, no update in that step); `reset`
//!    sets `ξ̂(0)` to a given value (the paper starts `ξ̂(0) ≠ ξ(0)`). B2 advances its
//!    sub-predictor chain here too.
//! 3. **Prediction**, controller-specific (`F̂(t + τ)`, the predicted pose, or nothing).
//! 4. **Control law**, controller-specific: `command_unsaturated`.
//! 5. **Saturation** with [`VelocityLimits::saturate`] (box, then wheel speeds; a non-finite
//!    command becomes zero): `command`.
//! 6. **Delay line.** `command` is pushed into the delay line; the applied command of this
//!    sample (step 1) is what the observer is fed in the next step's update, so the observer
//!    always sees the *saturated* command actually applied.
//!
//! Before the first measurement (and without `reset`) there is no estimate: the controllers
//! send their pure feedforward and report `pose_estimate = ξ*(t)`.
//!
//! # Heading
//!
//! The controllers use the reference heading `ψ*` only through `R(ψ*)` and through wrapped
//! differences ([`pose_error`]), so the wrapped tangent heading of [`Reference::sample`] is
//! safe; the estimate `ψ̂` is continuous.
//!
//! # Default tracking gain
//!
//! [`DEFAULT_TRACKING_GAIN`] `K = diag(1.5, 1.5, 1.5)` 1/s (the paper gives no K; see the
//! constant for the evidence). B2's stage gains: [`DEFAULT_STAGE_GAIN`].

mod no_prediction;
mod proposed;
mod state_predictor;
mod sub_predictors;

pub use no_prediction::AdrcNoPrediction;
pub use proposed::{CommandFilter, PredictiveAdrc};
pub use state_predictor::{predict_pose, predict_pose_turning, StatePredictorController};
pub use sub_predictors::{
    SubPredictorController, SubPredictorDesign, DEFAULT_STAGE_GAIN, DEFAULT_STAGE_HORIZON,
    MAX_SUB_PREDICTOR_STAGES,
};

/// The controller table and the error-prediction choice, defined with the wire format that
/// carries them (`omniadrc_protocol::settings`).
pub use omniadrc_protocol::settings::{ControllerKind, ErrorPrediction};

use crate::angle::{pose_error, BodyVelocity, Pose};
use crate::delay_estimator::{
    DelayEstimationSettings, DelayEstimator, EstimationError, Probe, DELAY_CANDIDATES,
};
use crate::delay_line::{DelayError, DelayLine};
use crate::kinematics::{KinematicsError, OmniKinematics, VelocityLimits};
use crate::observer::{
    is_finite_pose, Discretization, ExtendedStateObserver, ObserverDesign, ObserverError,
    OscillatorObserver,
};
use crate::predictor::{PredictorError, PredictorSettings};
use crate::reference::{Reference, ReferenceError, ReferenceSample, ReferenceStart, StartBlend};
use core::fmt;
use nalgebra::Vector3;

/// Delay-line capacity for host runs: 2048 samples, 10.24 s at 200 Hz.
pub const HOST_DELAY_CAPACITY: usize = 2048;

/// Delay-line capacity on the board: 256 samples, 1.28 s at 200 Hz.
pub const BOARD_DELAY_CAPACITY: usize = 256;

/// Default tracking gain `K = diag(k_x, k_y, k_ψ)` (1/s).
///
/// The paper does not give K. With the predicted error `ε(t + τ) = e^(−Kτ) ε(t)` the ideal
/// closed loop of [`PredictiveAdrc`] is `ė(t) = −K e^(−Kτ) e(t − τ)`, stable for every K > 0
/// (`K e^(−Kτ) τ ≤ 1/e < π/2`), and its effective gain `K e^(−Kτ)` peaks at `K = 1/τ`;
/// baseline B0 (`ė = −K e(t − τ)`) needs `K τ < π/2`.
///
/// Evidence (closed loops of the tests' plant, 200 Hz, 80 s, RMSE over the last 40 s): with the
/// ESO's disturbance cancellation the proposed scheme's steady error hardly depends on K
/// (0.1–0.6 mm for K = 0.5 … 3 at τ = 0.1 … 1 s on both paper curves), so K sets the speed of
/// the transient; B1's steady error under a disturbance `F` is `F τ + F / K` and B0's error grows
/// as `1/K` until `K τ` nears `π/2`. K = 1.5 1/s keeps B0 tracking at τ = 0.5 s (RMSE ≈ 1 cm on
/// the simulation curve) and losing it at 1 s (≈ 0.5 m), while K = 2 makes B0 diverge at 1 s
/// and K = 3 already at 0.5 s; smaller K only slows every controller. 1.5 is fast relative to the
/// paper's curves (periods 25 s and 40 s) without handicapping the baselines.
pub const DEFAULT_TRACKING_GAIN: [f32; 3] = [1.5, 1.5, 1.5];

/// Everything a controller needs besides its reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// ESO design (p, ζ, ω_n, p_d).
    pub observer: ObserverDesign,
    /// ESO discretisation ([`Discretization::Exact`] by default).
    pub discretization: Discretization,
    /// Sample time `T_s` (s), finite and > 0 (the paper: 0.005 s).
    pub sample_time: f32,
    /// The input delay `d = τ / T_s` (samples), `d ≤ N`; see [`crate::delay_line::delay_samples`].
    pub delay_samples: usize,
    /// Tracking gain `K = diag(k_x, k_y, k_ψ)` (1/s), each finite and > 0.
    pub tracking_gain: [f32; 3],
    /// Command limits (box and wheel speed).
    pub limits: VelocityLimits,
    /// Wheel kinematics (wheel speeds of the command, wheel-speed saturation).
    pub kinematics: OmniKinematics,
    /// How [`PredictiveAdrc`] forms `F̂(t + τ)` (terms, filter); the other controllers ignore
    /// it. [`PredictorSettings::taylor`] is the paper's series; the automatic choice is
    /// [`crate::predictor_design::automatic_settings`].
    pub predictor: PredictorSettings,
    /// How the reference starts: the curve as it is (the paper's) or a blend from the first
    /// measured pose ([`StartBlend`]).
    pub reference_start: ReferenceStart,
    /// How [`PredictiveAdrc`] predicts the tracking error τ ahead (the paper's `e^(−Kτ)`, or
    /// over the commands in flight).
    pub error_prediction: ErrorPrediction,
    /// Online estimation of the delay (`docs/delay-estimation.md`), [`PredictiveAdrc`] only.
    /// `None`: the delay is `delay_samples` and fixed (the paper's assumption). `Some`: the
    /// controller starts from the settings' `initial` guess (`delay_samples` is then unused)
    /// and follows the [`DelayEstimator`]'s τ̂ in the observer's input (`U_(k−round(τ̂/T_s))`),
    /// `e^(−Kτ̂)`, the Taylor horizon and the reference ahead, `ξ*(t + τ̂)`.
    pub delay_estimation: Option<DelayEstimationSettings>,
    /// Cut-off ω_c (rad/s) of [`PredictiveAdrc`]'s command filter, a first-order low-pass on
    /// the feedback part of the command, `K ε(t + τ) + F̂(t + τ)` ([`CommandFilter`]); finite
    /// and ≥ 0, 0 = no filter (the paper's law). The other controllers ignore it.
    pub command_filter: f32,
}

impl ControllerConfig {
    /// A configuration with the defaults: exact discretisation, [`DEFAULT_TRACKING_GAIN`],
    /// the paper's experimental limits ([`VelocityLimits::paper_experiment`]), the paper's
    /// Taylor predictor and reference (no start blend).
    pub fn with_defaults(
        observer: ObserverDesign,
        sample_time: f32,
        delay_samples: usize,
        kinematics: OmniKinematics,
    ) -> Self {
        Self {
            observer,
            discretization: Discretization::Exact,
            sample_time,
            delay_samples,
            tracking_gain: DEFAULT_TRACKING_GAIN,
            limits: VelocityLimits::paper_experiment(),
            kinematics,
            predictor: PredictorSettings::taylor(),
            reference_start: ReferenceStart::Curve,
            error_prediction: ErrorPrediction::Exponential,
            delay_estimation: None,
            command_filter: 0.0,
        }
    }

    /// The delay `τ = d T_s` (s) the controllers compensate.
    pub fn delay(&self) -> f32 {
        (f64::from(self.sample_time) * self.delay_samples as f64) as f32
    }

    /// Checks every field except the delay-line capacity (checked by the controllers, which
    /// know `N`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.sample_time.is_finite() && self.sample_time > 0.0) {
            return Err(ConfigError::InvalidSampleTime(self.sample_time));
        }
        for (axis, &k) in self.tracking_gain.iter().enumerate() {
            if !(k.is_finite() && k > 0.0) {
                return Err(ConfigError::InvalidTrackingGain { axis, value: k });
            }
        }
        if !(self.command_filter.is_finite() && self.command_filter >= 0.0) {
            return Err(ConfigError::InvalidCommandFilter(self.command_filter));
        }
        self.kinematics.validate()?;
        self.limits.validate()?;
        self.observer.validate()?;
        self.predictor.validate()?;
        self.reference_start.validate()?;
        if let Some(e) = &self.delay_estimation {
            // The capacity is checked by the controllers; here only the values.
            e.validate(self.sample_time, usize::MAX)?;
        }
        Ok(())
    }
}

/// A controller configuration that cannot run. Each variant names the problem.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConfigError {
    /// The observer design or its discretisation failed.
    Observer(ObserverError),
    /// The delay does not fit the delay line.
    Delay(DelayError),
    /// Invalid kinematic parameters or velocity limits.
    Kinematics(KinematicsError),
    /// Invalid reference parameters (or start blend).
    Reference(ReferenceError),
    /// Invalid predictor settings.
    Predictor(PredictorError),
    /// Invalid delay-estimation settings.
    Estimation(EstimationError),
    /// Delay estimation was asked of a controller other than [`PredictiveAdrc`].
    EstimationUnsupported(ControllerKind),
    /// `sample_time` (s) is not finite and > 0.
    InvalidSampleTime(f32),
    /// A tracking gain (1/s) is not finite and > 0.
    InvalidTrackingGain {
        /// 0 = x, 1 = y, 2 = ψ.
        axis: usize,
        /// The rejected value.
        value: f32,
    },
    /// The command filter's cut-off (rad/s) is not finite and ≥ 0.
    InvalidCommandFilter(f32),
    /// A sub-predictor stage gain (1/s) is not finite and > 0.
    InvalidStageGain {
        /// 0 = x, 1 = y, 2 = ψ.
        axis: usize,
        /// The rejected value.
        value: f32,
    },
    /// The sub-predictor stage count must be in `1..=MAX_SUB_PREDICTOR_STAGES`.
    InvalidStageCount {
        /// The rejected value.
        stages: usize,
    },
    /// `τ / (m T_s)` must be an integer: the delay in samples must be a multiple of the stages.
    StagesDoNotDivideDelay {
        /// The stage count m.
        stages: usize,
        /// The delay (samples).
        delay_samples: usize,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Observer(e) => write!(f, "observer: {e}"),
            Self::Delay(e) => write!(f, "delay: {e}"),
            Self::Kinematics(e) => write!(f, "kinematics: {e}"),
            Self::Reference(e) => write!(f, "reference: {e}"),
            Self::Predictor(e) => write!(f, "{e}"),
            Self::Estimation(e) => write!(f, "delay estimation: {e}"),
            Self::EstimationUnsupported(kind) => write!(
                f,
                "delay estimation is available for the proposed controller only, not {}",
                kind.name()
            ),
            Self::InvalidSampleTime(ts) => {
                write!(f, "sample time must be finite and > 0 s, got {ts}")
            }
            Self::InvalidTrackingGain { axis, value } => write!(
                f,
                "tracking gain on axis {} must be finite and > 0 1/s, got {value}",
                axis_name(*axis)
            ),
            Self::InvalidCommandFilter(w) => write!(
                f,
                "command filter cut-off must be finite and >= 0 rad/s (0 = none), got {w}"
            ),
            Self::InvalidStageGain { axis, value } => write!(
                f,
                "sub-predictor stage gain on axis {} must be finite and > 0 1/s, got {value}",
                axis_name(*axis)
            ),
            Self::InvalidStageCount { stages } => write!(
                f,
                "sub-predictor stages must be in 1..={MAX_SUB_PREDICTOR_STAGES}, got {stages}"
            ),
            Self::StagesDoNotDivideDelay {
                stages,
                delay_samples,
            } => write!(
                f,
                "the delay of {delay_samples} samples is not a multiple of the {stages} \
                 sub-predictor stages (tau / (m T_s) must be an integer)"
            ),
        }
    }
}

fn axis_name(axis: usize) -> &'static str {
    match axis {
        0 => "x",
        1 => "y",
        2 => "psi",
        _ => "?",
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ConfigError {}

impl From<ObserverError> for ConfigError {
    fn from(e: ObserverError) -> Self {
        Self::Observer(e)
    }
}

impl From<DelayError> for ConfigError {
    fn from(e: DelayError) -> Self {
        Self::Delay(e)
    }
}

impl From<KinematicsError> for ConfigError {
    fn from(e: KinematicsError) -> Self {
        Self::Kinematics(e)
    }
}

impl From<PredictorError> for ConfigError {
    fn from(e: PredictorError) -> Self {
        Self::Predictor(e)
    }
}

impl From<EstimationError> for ConfigError {
    fn from(e: EstimationError) -> Self {
        Self::Estimation(e)
    }
}

impl From<ReferenceError> for ConfigError {
    fn from(e: ReferenceError) -> Self {
        Self::Reference(e)
    }
}

/// What one control step produces (all f32, SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// `U(t)` before saturation (m/s, m/s, rad/s).
    pub command_unsaturated: BodyVelocity,
    /// `U(t)` after saturation: what is sent and stored in the delay line.
    pub command: BodyVelocity,
    /// `U(t − d T_s)` from the delay line with the configured delay `d` =
    /// [`ControllerConfig::delay_samples`]: what the plant (a board that imposes the delay)
    /// receives over the coming sample. With [`ControllerConfig::delay_estimation`] the
    /// imposed delay stays `d` (it is part of the plant the estimator learns), while the
    /// observer is fed `U_(k−round(τ̂/T_s))`.
    pub applied: BodyVelocity,
    /// Wheel speeds of `command` (rad/s).
    pub wheel_speeds: [f32; 3],
    /// `ξ̂(t)` (m, m, rad; ψ̂ continuous).
    pub pose_estimate: Pose,
    /// `ρ̂0(t)`, the ESO's disturbance estimate (world frame: m/s, m/s, rad/s).
    pub disturbance_estimate: Vector3<f32>,
    /// `F̂(t + τ)` (world frame); zero for controllers without disturbance prediction.
    pub predicted_disturbance: Vector3<f32>,
    /// `ξ*(t)`, `ξ̇*(t)`.
    pub reference: ReferenceSample,
    /// The delay τ the step compensated, s: the configured one, or the estimate τ̂ with
    /// [`ControllerConfig::delay_estimation`].
    pub delay_estimate: f32,
    /// The estimator's confidence in `[0, 1]` (0 without estimation).
    pub delay_confidence: f32,
}

/// A sampled trajectory-tracking controller for the delayed plant.
pub trait TrackingController {
    /// One control step at `t = k T_s` (s since the trajectory started) with the measured pose
    /// (or `None` when no measurement arrived: the observer runs open loop). See the module
    /// documentation for the exact order of operations.
    fn step(&mut self, t: f32, measured: Option<&Pose>) -> ControlOutput;

    /// Restarts the controller: the observer is set to `ξ̂ = initial_estimate`, `ρ̂ = 0`, the
    /// delay line to zero commands, and the next step runs as the first one (no observer update
    /// before its control law).
    fn reset(&mut self, initial_estimate: &Pose);

    /// With delay estimation ([`ControllerConfig::delay_estimation`]): from the next step on,
    /// use the delay `tau` (s, clamped to the estimator's `[min, max]`) instead of the
    /// estimate: a controller that is *told* the true delay, the reference an estimator is
    /// measured against. Returns `false` (and changes nothing) without estimation.
    fn tell_delay(&mut self, _tau: f32) -> bool {
        false
    }
}

/// The part of a step computed by the shared code before the prediction (steps 1 and 2).
#[derive(Debug, Clone, Copy)]
pub(crate) struct StepStart {
    /// `U(t − τ)` (the observer's, τ̂ with estimation), `None` for `d = 0` (the command of
    /// this step).
    applied: Option<BodyVelocity>,
    /// `U(t − d T_s)` with the imposed delay `d` (the plant's), `None` for `d = 0`.
    imposed: Option<BodyVelocity>,
    /// The measurement of this step, if finite.
    measured: Option<Pose>,
    /// `ξ*(t)`.
    pub(crate) reference_now: ReferenceSample,
    /// `ξ*(t + τ)`.
    pub(crate) reference_ahead: ReferenceSample,
    /// `ξ̂(t)`, or `ξ*(t)` if there is no estimate yet.
    pub(crate) estimate: Pose,
    /// Whether `estimate` comes from the observer.
    pub(crate) estimated: bool,
    /// Whether the observer was advanced in this step (false on the first step after an
    /// initialisation).
    pub(crate) observer_updated: bool,
    /// The pose the previous sample's innovation used: `y_(k−1)`, or `ξ̂(t_(k−1))` without it.
    pub(crate) previous_pose: Pose,
}

/// The state and code shared by the four controllers: observer, delay line, reference, limits.
#[derive(Debug, Clone)]
pub(crate) struct LoopCore<const N: usize> {
    pub(crate) observer: ExtendedStateObserver,
    /// The constant-plus-oscillator observer, with [`PredictorSettings::oscillator`] > 0
    /// (`crate::predictor::PredictorSettings`): advanced with the same measurement and
    /// command as `observer`; [`PredictiveAdrc`] predicts from it.
    pub(crate) oscillator: Option<OscillatorObserver>,
    pub(crate) commands: DelayLine<BodyVelocity, N>,
    pub(crate) reference: Reference,
    /// The start blend of the reference (inactive for [`ReferenceStart::Curve`]).
    pub(crate) blend: StartBlend,
    pub(crate) kinematics: OmniKinematics,
    pub(crate) limits: VelocityLimits,
    pub(crate) gain: Vector3<f32>,
    pub(crate) sample_time: f32,
    pub(crate) delay_samples: usize,
    /// `τ = d T_s` (s).
    pub(crate) delay: f32,
    /// The configured (imposed) delay in samples, [`ControllerConfig::delay_samples`]: the
    /// `applied` output's; equal to `delay_samples` without estimation.
    imposed_samples: usize,
    /// The command applied over the last sample, fed to the next observer update.
    previous_applied: BodyVelocity,
    /// The measurement of the last step, used by the next observer update.
    pending: Option<Pose>,
    /// Whether a step has run since the observer was initialised.
    started: bool,
    /// The online delay estimator, with [`ControllerConfig::delay_estimation`].
    pub(crate) estimator: Option<DelayEstimator<DELAY_CANDIDATES, N>>,
    /// A delay given by [`TrackingController::tell_delay`], used instead of the estimate.
    told: Option<f32>,
    /// The estimator's probing signal (off without estimation).
    probe: Probe,
}

impl<const N: usize> LoopCore<N> {
    pub(crate) fn new(
        config: &ControllerConfig,
        reference: Reference,
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        reference.validate()?;
        if config.delay_samples > N {
            return Err(ConfigError::Delay(DelayError::DelayTooLong {
                delay_samples: config.delay_samples,
                capacity: N,
            }));
        }
        let observer = ExtendedStateObserver::new(
            &config.observer,
            config.sample_time,
            config.discretization,
        )?;
        let oscillator = if config.predictor.oscillator > 0.0 {
            Some(OscillatorObserver::new(
                &config.observer,
                config.predictor.oscillator,
                config.sample_time,
            )?)
        } else {
            None
        };
        let estimator = match &config.delay_estimation {
            Some(settings) => Some(DelayEstimator::new(settings, config.sample_time, N)?),
            None => None,
        };
        let (delay_samples, delay) = match &estimator {
            Some(e) => (
                Self::samples_of(e.estimate(), config.sample_time),
                e.estimate(),
            ),
            None => (config.delay_samples, config.delay()),
        };
        Ok(Self {
            observer,
            oscillator,
            commands: DelayLine::new(BodyVelocity::zeros()),
            reference,
            blend: StartBlend::new(config.reference_start),
            kinematics: config.kinematics,
            limits: config.limits,
            gain: Vector3::from(config.tracking_gain),
            sample_time: config.sample_time,
            delay_samples,
            delay,
            imposed_samples: config.delay_samples,
            previous_applied: BodyVelocity::zeros(),
            pending: None,
            started: false,
            probe: Probe::new(
                config.delay_estimation.map_or(0.0, |e| e.probe_amplitude),
                config.sample_time,
            ),
            estimator,
            told: None,
        })
    }

    /// [`TrackingController::tell_delay`].
    pub(crate) fn tell_delay(&mut self, tau: f32) -> bool {
        match &self.estimator {
            Some(e) if tau.is_finite() => {
                let (min, max) = e.bounds();
                self.told = Some(tau.clamp(min, max));
                true
            }
            _ => false,
        }
    }

    /// `round(τ / T_s)` for an estimate τ (s) already bounded by the delay line.
    fn samples_of(tau: f32, sample_time: f32) -> usize {
        libm::roundf(tau / sample_time) as usize
    }

    /// Step 0 with estimation: τ̂ from `y_k` and the commands up to `U_(k−1)`.
    fn estimate_delay(&mut self, measured: Option<&Pose>) {
        if let Some(e) = &mut self.estimator {
            let tau = match self.told {
                Some(tau) => tau,
                None => e.update(measured, &self.commands),
            };
            self.delay = tau;
            self.delay_samples = Self::samples_of(tau, self.sample_time).min(N);
        }
    }

    /// Steps 1 and 2 of the module documentation.
    pub(crate) fn begin(&mut self, t: f32, measured: Option<&Pose>) -> StepStart {
        let measured = measured.filter(|y| is_finite_pose(y)).copied();
        // (0) With estimation: τ̂ (and so d) from y_k and the commands up to U_(k−1).
        self.estimate_delay(measured.as_ref());
        // (1) U(t − τ) = U_(k−d): d − 1 pushes before the newest (this step's is not pushed yet).
        let line = |d: usize| match d {
            0 => None,
            d => self.commands.get(d - 1).ok(),
        };
        let applied = line(self.delay_samples);
        // What the plant gets: the imposed delay (the same sample without estimation).
        let imposed = if self.estimator.is_some() {
            line(self.imposed_samples)
        } else {
            applied
        };
        // (2) Observer: y_(k−1) and U_(k−1−d) advance ξ̂ from t_(k−1) to t_k.
        let before = self.observer.pose_estimate();
        let previous_pose = self.pending.unwrap_or(before);
        let mut observer_updated = false;
        if self.observer.is_initialized() {
            if self.started {
                self.observer
                    .update(self.pending.as_ref(), &self.previous_applied);
                if let Some(o) = &mut self.oscillator {
                    o.update(self.pending.as_ref(), &self.previous_applied);
                }
                observer_updated = true;
            }
        } else if let Some(y) = measured {
            self.observer.initialize(&y);
            if let Some(o) = &mut self.oscillator {
                o.initialize(&y);
            }
        }
        self.started = self.observer.is_initialized();
        if !self.blend.is_started() {
            if let Some(y) = measured {
                self.blend.begin(t, &y, &self.reference);
            }
        }
        let reference_now = self.blend.apply(t, self.reference.sample(t));
        let ahead = t + self.delay;
        let reference_ahead = self.blend.apply(ahead, self.reference.sample(ahead));
        let estimated = self.observer.is_initialized();
        StepStart {
            applied,
            imposed,
            measured,
            reference_now,
            reference_ahead,
            estimate: if estimated {
                self.observer.pose_estimate()
            } else {
                reference_now.pose
            },
            estimated,
            observer_updated,
            previous_pose,
        }
    }

    /// Steps 5 and 6 of the module documentation.
    pub(crate) fn finish(
        &mut self,
        start: &StepStart,
        command_unsaturated: BodyVelocity,
        predicted_disturbance: Vector3<f32>,
    ) -> ControlOutput {
        // (4b) With estimation: the probing signal, before the saturation.
        let command_unsaturated = if self.estimator.is_some() {
            let v = &start.reference_ahead.velocity;
            let p = self.probe.next(libm::sqrtf(v.x * v.x + v.y * v.y));
            BodyVelocity::new(
                command_unsaturated.x + p[0],
                command_unsaturated.y + p[1],
                command_unsaturated.z,
            )
        } else {
            command_unsaturated
        };
        // (5) Saturation (box, then wheel speeds; non-finite → zero).
        let command = self.limits.saturate(&command_unsaturated, &self.kinematics);
        // (6) Delay line; the applied command feeds the next observer update.
        let observed = start.applied.unwrap_or(command);
        let applied = start.imposed.unwrap_or(command);
        self.commands.push(command);
        self.previous_applied = observed;
        self.pending = start.measured;
        ControlOutput {
            command_unsaturated,
            command,
            applied,
            wheel_speeds: self.kinematics.wheel_speeds(&command),
            pose_estimate: start.estimate,
            disturbance_estimate: self.observer.extended_state(0),
            predicted_disturbance,
            reference: start.reference_now,
            delay_estimate: self.delay,
            delay_confidence: self.estimator.as_ref().map_or(0.0, |e| e.confidence()),
        }
    }

    pub(crate) fn reset(&mut self, initial_estimate: &Pose) {
        self.observer.initialize(initial_estimate);
        if let Some(o) = &mut self.oscillator {
            o.initialize(initial_estimate);
        }
        self.commands.fill(BodyVelocity::zeros());
        self.previous_applied = BodyVelocity::zeros();
        self.pending = None;
        self.started = false;
        self.blend.reset();
        self.probe.reset();
        if let Some(e) = &mut self.estimator {
            e.reset();
            self.delay = e.estimate();
            self.delay_samples = Self::samples_of(self.delay, self.sample_time);
        }
    }

    /// `velocity − K ∘ error − offset`, componentwise (written out per component: the same
    /// IEEE operations as the nalgebra expression, without its iterator overhead on the chip).
    pub(crate) fn feedback(
        velocity: &Vector3<f32>,
        gain: &Vector3<f32>,
        error: &Vector3<f32>,
        offset: &Vector3<f32>,
    ) -> Vector3<f32> {
        Vector3::new(
            (velocity.x - gain.x * error.x) - offset.x,
            (velocity.y - gain.y * error.y) - offset.y,
            (velocity.z - gain.z * error.z) - offset.z,
        )
    }

    /// The tracking error `ε = ξ̂(t) − ξ*(t)` (ψ wrapped).
    pub(crate) fn tracking_error(start: &StepStart) -> Pose {
        pose_error(&start.estimate, &start.reference_now.pose)
    }
}

#[cfg(test)]
pub(crate) mod test_support {
    //! A plant for closed-loop tests, independent of the controllers' internals: its own queue
    //! of commands (the delay) and its own integrator (fine Euler sub-steps of
    //! `ξ̇ = R(ψ) U(t − τ) + F`, in f64).
    use super::*;
    use crate::angle::wrap_angle;
    use crate::kinematics::PAPER_DELTA;
    use crate::metrics::TrackingMetrics;
    use std::collections::VecDeque;

    pub const TS: f32 = 0.005;

    pub fn kinematics() -> OmniKinematics {
        OmniKinematics::new(0.05, 0.2, PAPER_DELTA).unwrap()
    }

    pub fn config(observer: ObserverDesign, delay_samples: usize) -> ControllerConfig {
        ControllerConfig::with_defaults(observer, TS, delay_samples, kinematics())
    }

    /// Result of a closed-loop run.
    pub struct Run {
        /// Metrics over the whole run.
        pub all: TrackingMetrics,
        /// Metrics over the last `tail` seconds.
        pub tail: TrackingMetrics,
        /// Final ρ̂0.
        pub disturbance_estimate: Vector3<f32>,
        /// Largest |command| component seen, per axis, and the largest wheel speed.
        pub peak_command: [f32; 3],
        pub peak_wheel: f32,
    }

    /// Runs `seconds` of closed loop; the plant starts at `x0`, the delay is `delay` samples,
    /// `disturbance(t)` is the world-frame F. Panics if the controller's `applied` differs from
    /// the plant's own delay queue.
    pub fn run<C: TrackingController>(
        controller: &mut C,
        reference: &Reference,
        x0: Pose,
        delay: usize,
        disturbance: impl Fn(f64) -> [f64; 3],
        seconds: f32,
        tail: f32,
    ) -> Run {
        run_checked(
            controller,
            reference,
            x0,
            delay,
            disturbance,
            seconds,
            tail,
            true,
        )
    }

    /// [`run`], with the check of `applied` against the plant's queue optional (off when the
    /// controller does not know the plant's delay).
    #[allow(clippy::too_many_arguments)]
    pub fn run_checked<C: TrackingController>(
        controller: &mut C,
        reference: &Reference,
        x0: Pose,
        delay: usize,
        disturbance: impl Fn(f64) -> [f64; 3],
        seconds: f32,
        tail: f32,
        check_applied: bool,
    ) -> Run {
        let steps = (seconds / TS).round() as usize;
        let tail_start = ((seconds - tail) / TS).round() as usize;
        let mut queue: VecDeque<BodyVelocity> =
            std::iter::repeat_n(BodyVelocity::zeros(), delay).collect();
        let mut x = [f64::from(x0.x), f64::from(x0.y), f64::from(x0.z)];
        let mut all = TrackingMetrics::new();
        let mut tail_m = TrackingMetrics::new();
        let mut peak_command = [0.0f32; 3];
        let mut peak_wheel = 0.0f32;
        let mut last = Vector3::zeros();
        let sub = 10;
        let h = f64::from(TS) / sub as f64;
        for k in 0..steps {
            let t = k as f32 * TS;
            let pose = Vector3::new(x[0] as f32, x[1] as f32, x[2] as f32);
            let out = controller.step(t, Some(&pose));
            queue.push_back(out.command);
            let applied = queue.pop_front().unwrap();
            if check_applied {
                assert_eq!(applied, out.applied, "applied command at step {k}");
            }
            let r = reference.sample(t).pose;
            let e = Vector3::new(pose.x - r.x, pose.y - r.y, wrap_angle(pose.z - r.z));
            all.update(&e, TS);
            if k >= tail_start {
                tail_m.update(&e, TS);
            }
            for (peak, c) in peak_command.iter_mut().zip(out.command.iter()) {
                *peak = peak.max(c.abs());
            }
            peak_wheel = out
                .wheel_speeds
                .iter()
                .fold(peak_wheel, |m, w| m.max(w.abs()));
            last = out.disturbance_estimate;
            let u = [
                f64::from(applied.x),
                f64::from(applied.y),
                f64::from(applied.z),
            ];
            for s in 0..sub {
                let ts = f64::from(t) + s as f64 * h;
                let f = disturbance(ts);
                let (sn, cs) = x[2].sin_cos();
                x[0] += h * (cs * u[0] - sn * u[1] + f[0]);
                x[1] += h * (sn * u[0] + cs * u[1] + f[1]);
                x[2] += h * (u[2] + f[2]);
            }
        }
        Run {
            all,
            tail: tail_m,
            disturbance_estimate: last,
            peak_command,
            peak_wheel,
        }
    }

    pub fn max3(v: [f64; 3]) -> f64 {
        v[0].max(v[1]).max(v[2])
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::*;
    use super::*;

    #[test]
    fn only_an_estimating_controller_can_be_told_a_delay() {
        // The baselines keep the trait's answer: nothing to tell.
        let cfg = config(ObserverDesign::paper_experiment(), 40);
        let r = Reference::paper_experiment();
        assert!(!AdrcNoPrediction::<256>::new(&cfg, r)
            .unwrap()
            .tell_delay(0.3));
        assert!(!StatePredictorController::<256>::new(&cfg, r)
            .unwrap()
            .tell_delay(0.3));
        assert!(!SubPredictorController::<256>::new(&cfg, r)
            .unwrap()
            .tell_delay(0.3));
        // An estimating one takes a finite delay only; a non-finite one changes nothing.
        let mut est = cfg;
        est.delay_estimation = Some(crate::delay_estimator::DelayEstimationSettings::new(
            0.2, 0.05, 1.2,
        ));
        let mut c = PredictiveAdrc::<256>::new(&est, r).unwrap();
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            assert!(!c.tell_delay(bad), "{bad}");
        }
        let x = r.sample(0.0).pose;
        let out = c.step(0.0, Some(&x));
        assert!(
            (out.delay_estimate - 0.2).abs() < 1e-6,
            "{}",
            out.delay_estimate
        );
    }

    #[test]
    fn the_probe_is_added_to_the_unsaturated_command_while_the_reference_moves() {
        // Two estimating controllers, one probing: on their first step (same measurement, no
        // command yet in the observer) their unsaturated commands differ by exactly this
        // step's doublet, drawn by an independent `Probe`. The reference moves along y only,
        // at 0.1 m/s (a doublet starts) or at 5 mm/s (below PROBE_MIN_SPEED: none).
        use crate::delay_estimator::{DelayEstimationSettings, Probe, PROBE_MIN_SPEED};
        let cfg = config(ObserverDesign::paper_experiment(), 40);
        for (speed, probing) in [(0.1f32, true), (0.005, false)] {
            let r = Reference::Lissajous {
                center_x: 0.0,
                center_y: 0.0,
                amplitude_x: 1e-6,
                amplitude_y: speed / 2.0,
                frequency_x: 2.0,
                frequency_y: 2.0,
                phase_x: 0.0,
                phase_y: -2.0 * 0.2,
                heading: crate::reference::Heading::Fixed(0.0),
            };
            // At t + τ = 0.2 s the phase is 0: ẏ* = a·ω = speed, ẋ* ≈ 0.
            let v = r.sample(0.2).velocity;
            assert!((v.y - speed).abs() < 1e-6 && v.x.abs() < 1e-5, "{v:?}");
            assert_eq!(speed > PROBE_MIN_SPEED, probing);
            let mut settings = DelayEstimationSettings::new(0.2, 0.05, 1.2);
            settings.probe_amplitude = 0.02;
            let mut with = cfg;
            with.delay_estimation = Some(settings);
            settings.probe_amplitude = 0.0;
            let mut without = cfg;
            without.delay_estimation = Some(settings);
            let x = Pose::new(0.01, -0.02, 0.0);
            let a = PredictiveAdrc::<256>::new(&with, r)
                .unwrap()
                .step(0.0, Some(&x));
            let b = PredictiveAdrc::<256>::new(&without, r)
                .unwrap()
                .step(0.0, Some(&x));
            let p = Probe::new(0.02, TS).next(speed);
            let d = a.command_unsaturated - b.command_unsaturated;
            assert!(
                (d.x - p[0]).abs() < 1e-6 && (d.y - p[1]).abs() < 1e-6,
                "{d:?} {p:?}"
            );
            assert_eq!(d.z, 0.0);
            assert_eq!(p != [0.0; 2], probing, "{p:?}");
        }
    }

    #[test]
    fn config_errors_name_the_problem() {
        let ok = config(ObserverDesign::paper_simulation(), 40);
        assert!(ok.validate().is_ok());
        assert!((ok.delay() - 0.2).abs() < 1e-7);
        let mut c = ok;
        c.tracking_gain[1] = 0.0;
        let e = PredictiveAdrc::<256>::new(&c, Reference::paper_experiment()).unwrap_err();
        assert_eq!(
            e,
            ConfigError::InvalidTrackingGain {
                axis: 1,
                value: 0.0
            }
        );
        assert!(e.to_string().contains("axis y"));
        // T_s must be finite and > 0: the boundary 0 and NaN are refused too.
        for ts in [-1.0, 0.0, f32::NAN, f32::INFINITY] {
            let mut c = ok;
            c.sample_time = ts;
            assert!(
                matches!(c.validate(), Err(ConfigError::InvalidSampleTime(_))),
                "{ts}"
            );
            assert!(matches!(
                AdrcNoPrediction::<256>::new(&c, Reference::paper_experiment()),
                Err(ConfigError::InvalidSampleTime(_))
            ));
        }
        let mut c = ok;
        c.delay_samples = 257;
        let e =
            StatePredictorController::<256>::new(&c, Reference::paper_experiment()).unwrap_err();
        assert!(
            e.to_string().contains("257") && e.to_string().contains("256"),
            "{e}"
        );
        let mut c = ok;
        c.observer.extended_states = 0;
        assert!(matches!(
            PredictiveAdrc::<256>::new(&c, Reference::paper_experiment()),
            Err(ConfigError::Observer(_))
        ));
        let mut c = ok;
        c.kinematics.wheel_radius = 0.0;
        assert!(matches!(
            PredictiveAdrc::<256>::new(&c, Reference::paper_experiment()),
            Err(ConfigError::Kinematics(
                KinematicsError::InvalidWheelRadius(_)
            ))
        ));
        let mut c = ok;
        c.limits.max_w = -1.0;
        let e = PredictiveAdrc::<256>::new(&c, Reference::paper_experiment()).unwrap_err();
        assert!(e.to_string().contains("max_w"), "{e}");
        let bad_ref = Reference::Constant(Vector3::new(f32::NAN, 0.0, 0.0));
        assert!(matches!(
            PredictiveAdrc::<256>::new(&ok, bad_ref),
            Err(ConfigError::Reference(_))
        ));
        // The full capacity is usable.
        let mut c = ok;
        c.delay_samples = 256;
        assert!(PredictiveAdrc::<256>::new(&c, Reference::paper_experiment()).is_ok());
    }

    fn replay<C: TrackingController>(c: &mut C) -> std::vec::Vec<ControlOutput> {
        let mut outs = std::vec::Vec::new();
        let mut x = Vector3::new(2.1f32, -0.1, 1.4);
        for k in 0..600 {
            let t = k as f32 * TS;
            // Every fifth measurement is missing: the controllers run on their prediction.
            let y = if k % 5 == 4 { None } else { Some(x) };
            let out = c.step(t, y.as_ref());
            assert!(out.command.iter().all(|v| v.is_finite()), "step {k}");
            assert!(out.pose_estimate.iter().all(|v| v.is_finite()), "step {k}");
            x = crate::angle::integrate_body_velocity(&x, &out.applied, TS);
            outs.push(out);
        }
        outs
    }

    fn check_reset_replays<C: TrackingController>(mut c: C) {
        let start = Vector3::new(2.0, 0.0, 1.5);
        c.reset(&start);
        let first = replay(&mut c);
        assert_eq!(first[0].pose_estimate, start);
        c.reset(&start);
        let second = replay(&mut c);
        assert_eq!(first, second, "reset must clear every state");
    }

    #[test]
    fn reset_clears_state_and_missing_measurements_are_handled() {
        let cfg = config(ObserverDesign::paper_simulation(), 40);
        let r = Reference::paper_simulation();
        check_reset_replays(PredictiveAdrc::<64>::new(&cfg, r).unwrap());
        check_reset_replays(AdrcNoPrediction::<64>::new(&cfg, r).unwrap());
        check_reset_replays(StatePredictorController::<64>::new(&cfg, r).unwrap());
        check_reset_replays(SubPredictorController::<64>::new(&cfg, r).unwrap());
    }

    #[test]
    fn controller_names_and_wire_codes_are_the_documented_table() {
        let table = [
            (ControllerKind::Proposed, "proposed"),
            (ControllerKind::NoPrediction, "no-prediction"),
            (ControllerKind::StatePredictor, "state-predictor"),
            (ControllerKind::SubPredictors, "sub-predictors"),
        ];
        for (kind, name) in table {
            assert_eq!(kind.name(), name);
            assert_eq!(ControllerKind::from_name(name), Some(kind));
            assert_eq!(ControllerKind::from_wire_code(kind.wire_code()), Some(kind));
        }
        assert_eq!(ControllerKind::from_name("Proposed"), None);
        assert_eq!(ControllerKind::from_name(""), None);
        assert_eq!(ControllerKind::from_wire_code(0xEE), None);
    }

    #[test]
    fn gain_errors_name_each_axis() {
        for (axis, name) in [(0, "axis x "), (1, "axis y "), (2, "axis psi ")] {
            let e = ConfigError::InvalidTrackingGain { axis, value: -1.0 };
            assert!(e.to_string().contains(name), "{e}");
            let e = ConfigError::InvalidStageGain { axis, value: -1.0 };
            assert!(e.to_string().contains(name), "{e}");
        }
    }

    #[test]
    fn a_blended_start_begins_at_the_first_measured_pose() {
        // With `reference_start = Blend` the reference of the first step is the robot's own
        // pose (at rest), not the curve's start; with `Curve` it is the curve's start.
        let r = Reference::paper_experiment();
        let off = Pose::new(0.55, 0.061, core::f32::consts::FRAC_PI_2);
        let mut cfg = config(ObserverDesign::paper_simulation(), 40);
        cfg.reference_start = ReferenceStart::Blend(crate::reference::BlendLimits::DEFAULT);
        let mut blended = PredictiveAdrc::<256>::new(&cfg, r).unwrap();
        let out = blended.step(0.0, Some(&off));
        assert!(
            (out.reference.pose - off).norm() < 1e-6,
            "{:?}",
            out.reference.pose
        );
        assert!(out.reference.velocity.norm() < 1e-6);
        // Later steps follow the blend, which leaves the robot smoothly.
        let out = blended.step(TS, Some(&off));
        assert!((out.reference.pose - off).norm() < 1e-3);
        cfg.reference_start = ReferenceStart::Curve;
        let mut curve = PredictiveAdrc::<256>::new(&cfg, r).unwrap();
        let out = curve.step(0.0, Some(&off));
        assert!((out.reference.pose - r.sample(0.0).pose).norm() < 1e-6);
    }
}
