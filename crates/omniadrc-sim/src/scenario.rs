//! The scenario: everything one closed-loop run needs, as read from a TOML file (Python:
//! `tomllib` → dict → `pythonize::depythonize`; Rust: [`Scenario::from_toml_str`]).
//!
//! Keys are `snake_case`; enumerated values (`kind`, `discretization`, …) are `kebab-case`,
//! the same spelling as the command line (`--controller sub-predictors`). Every table and every
//! field has a default (documented on the field), so an empty file is a valid scenario: the
//! paper's experiment settings with no delay, no disturbance and no noise. An unknown field is
//! a parse error naming it (`deny_unknown_fields`); a value out of range is a
//! [`SimError::Invalid`] naming its dotted path (`observer.order: must be in 1..=6, got 0`),
//! see [`Scenario::validate`].
//!
//! | table | fields (default) |
//! |---|---|
//! | top level | `name` (""), `description` ("") |
//! | `[robot]` | `wheel_radius` (0.03 m), `base_radius` (0.15 m), `delta` (π/6 rad) |
//! | `[reference]` | `kind` (`paper-experiment`) + the kind's parameters, see [`ReferenceConfig`] |
//! | `[observer]` | `order` p (5), `damping` ζ (1), `natural_frequency` ω_n (2 rad/s), `extra_pole` p_d (20 rad/s), `discretization` (`exact`) |
//! | `[controller]` | `kind` (`proposed`), `tracking_gain` (1.5 1/s, scalar or `[kx, ky, kpsi]`), `delay` τ (0 s), `stages` m (automatic), `stage_gain` (3 1/s), `error_prediction` (`exponential`; `in-flight`), `command_filter` ω_c (0 rad/s = none) |
//! | `[limits]` | `max_vx`, `max_vy` (m/s), `max_w` (rad/s), `max_wheel_speed` (rad/s): all absent = unlimited |
//! | `[plant]` | `delay` (absent = constant, equal to `controller.delay`; else a [`DelayModel`] table), `substeps` (4), `initial_pose` (absent = `ξ*(0)`), `max_wheel_speed` (absent = no motor clamp) |
//! | `[estimator]` | `initial_estimate` (absent = the observer starts at the first valid measurement, extended states zero) |
//! | `[start]` | `reference` (`curve`; `blend`: from the first measured pose, see the core's `StartBlend`), `duration` (shortest join, 5 s), limits of the blended reference `max_speed` (0.35 m/s), `max_acceleration` (0.3 m/s²), `max_turn_rate` (1.5 rad/s), `max_angular_acceleration` (2 rad/s²) |
//! | `[predictor]` | `mode` (`auto`: the core's rule `predictor_design`; `taylor`: the paper's series; `fixed`), `terms`, `filter`, `outer_filter` (rad/s, `fixed`), `noise` (absent = `[measurement]`'s), `mismatch` (0.3), `margin` (1.5), `disturbance_amplitude` (0.03), `disturbance_frequency` (0.3 rad/s) |
//! | `[disturbance]` | `terms` (none): `[[disturbance.terms]]` tables, see [`DisturbanceTerm`](crate::disturbance::DisturbanceTerm) |
//! | `[measurement]` | `position_noise` (0 m), `heading_noise` (0 rad), `dropout_probability` (0) |
//! | `[run]` | `duration` (50 s), `sample_time` (0.005 s), `seed` (0), `divergence_threshold` (1.0 m) |
//!
//! The **robot constants** `r = 0.03 m` and `L = 0.15 m` are not in the paper: they are
//! assumptions for a small three-wheel omni base with 60 mm omni wheels on Pololu 37D gear
//! motors. The closed loop does not depend on them unless a wheel-speed limit is set.

use core::f64::consts::FRAC_PI_6;

use omniadrc_core::controller::{
    ErrorPrediction, SubPredictorDesign, DEFAULT_STAGE_GAIN, DEFAULT_TRACKING_GAIN,
    HOST_DELAY_CAPACITY, MAX_SUB_PREDICTOR_STAGES,
};
use omniadrc_core::delay_estimator::DelayEstimationSettings;
use omniadrc_core::kinematics::{OmniKinematics, VelocityLimits};
use omniadrc_core::observer::{Discretization, ObserverDesign, MAX_EXTENDED_STATES};
use omniadrc_core::predictor::PredictorSettings;
use omniadrc_core::predictor_design::{automatic_settings, PredictorDesignInputs};
use omniadrc_core::reference::{BlendLimits, Heading, Reference, ReferenceStart};
use serde::{Deserialize, Serialize};

use crate::delay::DelayModel;
use crate::disturbance::Disturbance;
use crate::error::{check_finite, check_positive, SimError};
use crate::measurement::MeasurementConfig;

/// Largest number of RK4 sub-steps per control period.
pub const MAX_SUBSTEPS: usize = 1000;

/// Largest number of control steps of one run, `round(run.duration / run.sample_time)`
/// (about 28 h of robot time at 200 Hz). A run's time series hold 13 `n × 3` float64 series,
/// about 6 GB at this size; beyond it the allocation itself would fail.
pub const MAX_STEPS: usize = 20_000_000;

/// One closed-loop experiment (see the module documentation for the tables and defaults).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Short name (reports, plots). Default "".
    pub name: String,
    /// What the scenario is for. Default "".
    pub description: String,
    /// Wheel geometry.
    pub robot: RobotConfig,
    /// The trajectory to track.
    pub reference: ReferenceConfig,
    /// Extended-state observer design.
    pub observer: ObserverConfig,
    /// Which controller, its gain and its assumed delay.
    pub controller: ControllerSettings,
    /// The controller's saturation.
    pub limits: LimitsConfig,
    /// The simulated robot: true delay, integration, initial pose, motor clamp.
    pub plant: PlantConfig,
    /// The controller's initial pose estimate.
    pub estimator: EstimatorConfig,
    /// How the reference starts (`[start]`).
    pub start: StartConfig,
    /// How the disturbance prediction is formed (`[predictor]`).
    pub predictor: PredictorConfig,
    /// External disturbance `F(t)`.
    pub disturbance: Disturbance,
    /// Measurement noise and dropout.
    pub measurement: MeasurementConfig,
    /// Horizon, sample time, seed, divergence threshold.
    pub run: RunConfig,
}

/// `[robot]`: the three-wheel omni base (docs/method.md §2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Wheel radius r, m (default 0.03, an assumption: not in the paper).
    pub wheel_radius: f64,
    /// Centre-to-wheel distance L, m (default 0.15, an assumption: not in the paper).
    pub base_radius: f64,
    /// Wheel mounting angle δ, rad (default π/6, the paper's).
    pub delta: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            wheel_radius: 0.03,
            base_radius: 0.15,
            delta: FRAC_PI_6,
        }
    }
}

/// How the reference heading is chosen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HeadingRule {
    /// `ψ* = heading_angle`, constant (the default).
    #[default]
    Fixed,
    /// `ψ* = atan2(ẏ*, ẋ*)`, tangent to the path.
    Tangent,
}

/// `[reference]`: the trajectory `ξ*(t)` (TOML: `kind` plus the kind's fields). Angular
/// frequencies are in rad/s (`2π / period`), positions in m, angles in rad. `center` defaults
/// to `[0, 0]`, phases to 0, `heading` to `fixed` with `heading_angle = 0`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ReferenceConfig {
    /// The paper's simulation curve: `x* = 2 cos(πt/20)`, `y* = sin(πt/10)`, tangent heading.
    PaperSimulation,
    /// The paper's experiment curve: `x* = 0.5 cos(2πt/25)`, `y* = 0.5 sin(4πt/25)`, `ψ* = 0`
    /// (the default).
    #[default]
    PaperExperiment,
    /// Stand still at `pose`.
    Constant {
        /// `[x, y, ψ]`, m, m, rad.
        pose: [f64; 3],
    },
    /// `x* = c_x + a_x cos(ω_x t + φ_x)`, `y* = c_y + a_y sin(ω_y t + φ_y)`.
    Lissajous {
        /// `[c_x, c_y]`, m.
        #[serde(default)]
        center: [f64; 2],
        /// `[a_x, a_y]`, m.
        amplitudes: [f64; 2],
        /// `[ω_x, ω_y]`, rad/s.
        angular_frequencies: [f64; 2],
        /// `[φ_x, φ_y]`, rad.
        #[serde(default)]
        phases: [f64; 2],
        /// Heading rule.
        #[serde(default)]
        heading: HeadingRule,
        /// ψ* for `heading = "fixed"`, rad.
        #[serde(default)]
        heading_angle: f64,
    },
    /// Ellipse `x* = c_x + a cos(ωt + φ)`, `y* = c_y + b sin(ωt + φ)`.
    Ellipse {
        /// `[c_x, c_y]`, m.
        #[serde(default)]
        center: [f64; 2],
        /// `[a, b]`, m.
        semi_axes: [f64; 2],
        /// ω, rad/s (counterclockwise for ω > 0).
        angular_frequency: f64,
        /// φ, rad.
        #[serde(default)]
        phase: f64,
        /// Heading rule.
        #[serde(default)]
        heading: HeadingRule,
        /// ψ* for `heading = "fixed"`, rad.
        #[serde(default)]
        heading_angle: f64,
    },
    /// Circle of `radius` about `center`.
    Circle {
        /// `[c_x, c_y]`, m.
        #[serde(default)]
        center: [f64; 2],
        /// Radius, m.
        radius: f64,
        /// ω, rad/s.
        angular_frequency: f64,
        /// φ, rad.
        #[serde(default)]
        phase: f64,
        /// Heading rule.
        #[serde(default)]
        heading: HeadingRule,
        /// ψ* for `heading = "fixed"`, rad.
        #[serde(default)]
        heading_angle: f64,
    },
    /// Figure-eight `x* = c_x + a_x cos(ωt)`, `y* = c_y + a_y sin(2ωt)`.
    FigureEight {
        /// `[c_x, c_y]`, m.
        #[serde(default)]
        center: [f64; 2],
        /// `[a_x, a_y]`, m.
        amplitudes: [f64; 2],
        /// ω, rad/s (the x period is 2π/ω).
        angular_frequency: f64,
        /// Heading rule.
        #[serde(default)]
        heading: HeadingRule,
        /// ψ* for `heading = "fixed"`, rad.
        #[serde(default)]
        heading_angle: f64,
    },
}

fn heading(rule: HeadingRule, angle: f64) -> Heading {
    match rule {
        HeadingRule::Fixed => Heading::Fixed(angle as f32),
        HeadingRule::Tangent => Heading::Tangent,
    }
}

impl ReferenceConfig {
    /// The core reference this configuration describes (parameters cast to f32).
    pub fn to_reference(&self) -> Reference {
        match *self {
            Self::PaperSimulation => Reference::paper_simulation(),
            Self::PaperExperiment => Reference::paper_experiment(),
            Self::Constant { pose } => Reference::Constant(nalgebra::Vector3::new(
                pose[0] as f32,
                pose[1] as f32,
                pose[2] as f32,
            )),
            Self::Lissajous {
                center,
                amplitudes,
                angular_frequencies,
                phases,
                heading: rule,
                heading_angle,
            } => Reference::Lissajous {
                center_x: center[0] as f32,
                center_y: center[1] as f32,
                amplitude_x: amplitudes[0] as f32,
                amplitude_y: amplitudes[1] as f32,
                frequency_x: angular_frequencies[0] as f32,
                frequency_y: angular_frequencies[1] as f32,
                phase_x: phases[0] as f32,
                phase_y: phases[1] as f32,
                heading: heading(rule, heading_angle),
            },
            Self::Ellipse {
                center,
                semi_axes,
                angular_frequency,
                phase,
                heading: rule,
                heading_angle,
            } => Reference::ellipse(
                center[0] as f32,
                center[1] as f32,
                semi_axes[0] as f32,
                semi_axes[1] as f32,
                angular_frequency as f32,
                phase as f32,
                heading(rule, heading_angle),
            ),
            Self::Circle {
                center,
                radius,
                angular_frequency,
                phase,
                heading: rule,
                heading_angle,
            } => Reference::circle(
                center[0] as f32,
                center[1] as f32,
                radius as f32,
                angular_frequency as f32,
                phase as f32,
                heading(rule, heading_angle),
            ),
            Self::FigureEight {
                center,
                amplitudes,
                angular_frequency,
                heading: rule,
                heading_angle,
            } => Reference::figure_eight(
                center[0] as f32,
                center[1] as f32,
                amplitudes[0] as f32,
                amplitudes[1] as f32,
                angular_frequency as f32,
                heading(rule, heading_angle),
            ),
        }
    }

    fn validate(&self) -> Result<(), SimError> {
        let f = |name: &str, v: f64| check_finite(&format!("reference.{name}"), v);
        let pair = |name: &str, v: &[f64; 2]| -> Result<(), SimError> {
            for (i, &x) in v.iter().enumerate() {
                check_finite(&format!("reference.{name}[{i}]"), x)?;
            }
            Ok(())
        };
        match self {
            Self::PaperSimulation | Self::PaperExperiment => Ok(()),
            Self::Constant { pose } => {
                for (i, &x) in pose.iter().enumerate() {
                    check_finite(&format!("reference.pose[{i}]"), x)?;
                }
                Ok(())
            }
            Self::Lissajous {
                center,
                amplitudes,
                angular_frequencies,
                phases,
                heading_angle,
                ..
            } => {
                pair("center", center)?;
                pair("amplitudes", amplitudes)?;
                pair("angular_frequencies", angular_frequencies)?;
                pair("phases", phases)?;
                f("heading_angle", *heading_angle)
            }
            Self::Ellipse {
                center,
                semi_axes,
                angular_frequency,
                phase,
                heading_angle,
                ..
            } => {
                pair("center", center)?;
                pair("semi_axes", semi_axes)?;
                f("angular_frequency", *angular_frequency)?;
                f("phase", *phase)?;
                f("heading_angle", *heading_angle)
            }
            Self::Circle {
                center,
                radius,
                angular_frequency,
                phase,
                heading_angle,
                ..
            } => {
                pair("center", center)?;
                f("radius", *radius)?;
                f("angular_frequency", *angular_frequency)?;
                f("phase", *phase)?;
                f("heading_angle", *heading_angle)
            }
            Self::FigureEight {
                center,
                amplitudes,
                angular_frequency,
                heading_angle,
                ..
            } => {
                pair("center", center)?;
                pair("amplitudes", amplitudes)?;
                f("angular_frequency", *angular_frequency)?;
                f("heading_angle", *heading_angle)
            }
        }
    }
}

/// Observer discretisation (docs/method.md §3): `exact` (default) or `euler` (the paper's).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DiscretizationConfig {
    /// Exact discretisation, discrete poles at `e^(s T_s)`.
    #[default]
    Exact,
    /// Forward Euler with the continuous gains.
    Euler,
}

impl From<DiscretizationConfig> for Discretization {
    fn from(d: DiscretizationConfig) -> Self {
        match d {
            DiscretizationConfig::Exact => Discretization::Exact,
            DiscretizationConfig::Euler => Discretization::Euler,
        }
    }
}

/// `[observer]`: the ESO's error poles are those of `(s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)`.
/// Defaults: the paper's experiment observer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverConfig {
    /// Number of extended states p, `1..=6` (default 5).
    pub order: usize,
    /// Damping ζ > 0 (default 1).
    pub damping: f64,
    /// Natural frequency ω_n > 0, rad/s (default 2).
    pub natural_frequency: f64,
    /// Extra pole p_d > 0, rad/s (default 20).
    pub extra_pole: f64,
    /// `exact` (default) or `euler`.
    pub discretization: DiscretizationConfig,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            order: 5,
            damping: 1.0,
            natural_frequency: 2.0,
            extra_pole: 20.0,
            discretization: DiscretizationConfig::Exact,
        }
    }
}

impl ObserverConfig {
    /// The core design.
    pub fn design(&self) -> ObserverDesign {
        ObserverDesign {
            extended_states: self.order,
            damping: self.damping,
            natural_frequency: self.natural_frequency,
            extra_pole: self.extra_pole,
        }
    }
}

/// Which controller runs: the core's one table of controller names (`proposed`,
/// `no-prediction`, `state-predictor`, `sub-predictors`), read and written by name
/// ([`controller_kind_name`]).
pub use omniadrc_core::controller::ControllerKind;

/// serde of a [`ControllerKind`] as its name (`#[serde(with = "controller_kind_name")]`); an
/// unknown name is serde's "unknown variant" error listing the names.
pub mod controller_kind_name {
    use super::ControllerKind;
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serializer};

    const NAMES: [&str; 4] = [
        ControllerKind::ALL[0].name(),
        ControllerKind::ALL[1].name(),
        ControllerKind::ALL[2].name(),
        ControllerKind::ALL[3].name(),
    ];

    /// Writes the name.
    pub fn serialize<S: Serializer>(kind: &ControllerKind, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(kind.name())
    }

    /// Reads a name.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<ControllerKind, D::Error> {
        let name = String::deserialize(d)?;
        ControllerKind::from_name(&name).ok_or_else(|| D::Error::unknown_variant(&name, &NAMES))
    }
}

/// A gain given as one number for the three axes or as `[kx, ky, kpsi]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged, expecting = "a gain in 1/s: a number or [kx, ky, kpsi]")]
pub enum AxisGain {
    /// The same gain on x, y and ψ.
    Uniform(f64),
    /// `[kx, ky, kpsi]`.
    PerAxis([f64; 3]),
}

impl AxisGain {
    /// The three gains.
    pub fn per_axis(self) -> [f64; 3] {
        match self {
            Self::Uniform(k) => [k; 3],
            Self::PerAxis(k) => k,
        }
    }
}

impl Default for AxisGain {
    /// The core's [`DEFAULT_TRACKING_GAIN`] (1.5 1/s on every axis).
    fn default() -> Self {
        Self::Uniform(f64::from(DEFAULT_TRACKING_GAIN[0]))
    }
}

/// `[controller]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSettings {
    /// `proposed` (default), `no-prediction`, `state-predictor` or `sub-predictors`.
    #[serde(with = "controller_kind_name")]
    pub kind: ControllerKind,
    /// Tracking gain K = diag(kx, ky, kψ) > 0, 1/s (default 1.5, the core's
    /// `DEFAULT_TRACKING_GAIN`; not given in the paper).
    pub tracking_gain: AxisGain,
    /// The delay τ the controller assumes, s (default 0): a multiple of `run.sample_time`, at
    /// most `HOST_DELAY_CAPACITY` samples (10.24 s at 200 Hz).
    pub delay: f64,
    /// Sub-predictor stages m (only `sub-predictors`), `1..=32`, must divide the delay in
    /// samples. Absent: chosen automatically (see [`Scenario::sub_predictor_stages`]).
    pub stages: Option<usize>,
    /// Sub-predictor stage gain K_i > 0, 1/s (only `sub-predictors`; scalar or per axis).
    /// Absent: the core's `DEFAULT_STAGE_GAIN` (3 1/s).
    pub stage_gain: Option<AxisGain>,
    /// How the proposed controller predicts the tracking error τ ahead: `exponential` (the
    /// paper's `e^(−Kτ) ε(t)`, default) or `in-flight` (over the commands in flight, plus the
    /// predicted disturbance's drift; the board runs it too).
    pub error_prediction: ErrorPredictionConfig,
    /// `[controller.delay_estimation]`: learn the delay online (proposed controller only).
    /// Absent: the delay is `controller.delay`, fixed.
    pub delay_estimation: Option<DelayEstimationConfig>,
    /// Cut-off of the proposed controller's command filter, rad/s, finite and ≥ 0 (default 0
    /// = none, the paper's law): a first-order low-pass on the feedback part of the command,
    /// `K ε(t + τ) + F̂(t + τ)` (the core's `CommandFilter`; the board runs it too). Proposed
    /// controller only.
    pub command_filter: f64,
}

/// `[controller.delay_estimation]` (`docs/delay-estimation.md`): the core's
/// `DelayEstimationSettings`, in seconds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DelayEstimationConfig {
    /// The initial guess, s, in `[min, max]`. Absent: `controller.delay`.
    pub initial: Option<f64>,
    /// Smallest estimate, s, ≥ 0 (default 0.05).
    pub min: f64,
    /// Largest estimate, s, > `min` (default 1.2; at most the delay line, 10.235 s at 200 Hz).
    pub max: f64,
    /// Averaging time constant of the candidates' scores, s (default 1).
    pub window: f64,
    /// Largest rate of change of the estimate, s/s, in (0, 1] (default 0.5).
    pub max_rate: f64,
    /// Contrast of the slow scores below which the estimate is held, in [0, 1) (default 0.7).
    pub min_confidence: f64,
    /// Amplitude of the probing doublets added to the command, m/s, ≥ 0 (default 0.02; 0 =
    /// none).
    pub probe_amplitude: f64,
    /// Instead of estimating, the controller is told the plant's (nominal) delay at every
    /// step, through the same bounds and horizon code (default false): the reference the
    /// estimator is measured against.
    pub oracle: bool,
}

impl Default for DelayEstimationConfig {
    fn default() -> Self {
        let d = DelayEstimationSettings::new(0.0, 0.05, 1.2);
        Self {
            initial: None,
            min: f64::from(d.min),
            max: f64::from(d.max),
            window: f64::from(d.window),
            max_rate: f64::from(d.max_rate),
            min_confidence: f64::from(d.min_confidence),
            probe_amplitude: f64::from(d.probe_amplitude),
            oracle: false,
        }
    }
}

impl DelayEstimationConfig {
    /// The core's settings, the guess defaulting to `controller_delay` (s).
    pub fn to_core(&self, controller_delay: f64) -> DelayEstimationSettings {
        DelayEstimationSettings {
            initial: self.initial.unwrap_or(controller_delay) as f32,
            min: self.min as f32,
            max: self.max as f32,
            window: self.window as f32,
            max_rate: self.max_rate as f32,
            min_confidence: self.min_confidence as f32,
            probe_amplitude: self.probe_amplitude as f32,
        }
    }
}

/// `[controller] error_prediction`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorPredictionConfig {
    /// `e^(−Kτ) ε(t)`.
    #[default]
    Exponential,
    /// Over the commands in flight.
    InFlight,
}

impl From<ErrorPredictionConfig> for ErrorPrediction {
    fn from(e: ErrorPredictionConfig) -> Self {
        match e {
            ErrorPredictionConfig::Exponential => ErrorPrediction::Exponential,
            ErrorPredictionConfig::InFlight => ErrorPrediction::InFlight,
        }
    }
}

impl ControllerSettings {
    /// The stage gain in use: `stage_gain` or the core's default.
    pub fn stage_gain(&self) -> [f64; 3] {
        self.stage_gain
            .map_or(DEFAULT_STAGE_GAIN.map(f64::from), AxisGain::per_axis)
    }
}

/// `[limits]`: the controller's saturation. Absent fields are unlimited. The experiment
/// limits are `max_vx = max_vy = 0.4`, `max_w = 3.5`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Largest |Vx|, m/s.
    pub max_vx: Option<f64>,
    /// Largest |Vy|, m/s.
    pub max_vy: Option<f64>,
    /// Largest |W|, rad/s.
    pub max_w: Option<f64>,
    /// Largest wheel speed, rad/s (the command is scaled down uniformly to meet it).
    pub max_wheel_speed: Option<f64>,
}

impl LimitsConfig {
    /// The core limits (absent = `+∞`).
    pub fn to_limits(&self) -> VelocityLimits {
        let inf = |v: Option<f64>| v.map_or(f32::INFINITY, |x| x as f32);
        VelocityLimits {
            max_vx: inf(self.max_vx),
            max_vy: inf(self.max_vy),
            max_w: inf(self.max_w),
            max_wheel_speed: self.max_wheel_speed.map(|x| x as f32),
        }
    }
}

/// `[plant]`: the simulated robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// The plant's true input delay (`[plant.delay]` with `kind = "constant" | "jitter" |
    /// "trace"`). Absent (default): constant and equal to `controller.delay`, no mismatch.
    pub delay: Option<DelayModel>,
    /// RK4 sub-steps per control period, `1..=1000` (default 4).
    pub substeps: usize,
    /// True initial pose `[x, y, ψ]` (m, m, rad). Absent: the reference at `t = 0`.
    pub initial_pose: Option<[f64; 3]>,
    /// Motor limit, rad/s: each wheel of the arriving command is clamped to `±max` on its
    /// own (a motor saturates by itself; this may change the direction of motion). Absent
    /// (default): no clamp in the plant, only the controller's `[limits]`.
    pub max_wheel_speed: Option<f64>,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            delay: None,
            substeps: 4,
            initial_pose: None,
            max_wheel_speed: None,
        }
    }
}

/// `[estimator]`: the controller's initial state.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Initial pose estimate ξ̂(0) (extended states start at zero), the paper's way of
    /// starting. Absent (default): the observer starts at the first valid measurement
    /// (`ξ̂ = y`, extended states zero).
    pub initial_estimate: Option<[f64; 3]>,
}

/// `[start]`: how the reference starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StartConfig {
    /// `curve` (default: the reference as it is, the paper's) or `blend` (begin at the first
    /// measured pose, join the curve smoothly; see the core's `StartBlend`).
    pub reference: StartKind,
    /// Shortest join time, s (default 5; lengthened until the limits below hold).
    pub duration: f64,
    /// Largest planar speed of the blended reference, m/s (default 0.35).
    pub max_speed: f64,
    /// Largest planar acceleration of the blended reference, m/s² (default 0.3).
    pub max_acceleration: f64,
    /// Largest heading rate of the blended reference, rad/s (default 1.5).
    pub max_turn_rate: f64,
    /// Largest heading acceleration of the blended reference, rad/s² (default 2).
    pub max_angular_acceleration: f64,
}

/// `[start] reference`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartKind {
    /// The curve from t = 0.
    #[default]
    Curve,
    /// Blend from the first measured pose.
    Blend,
}

impl Default for StartConfig {
    fn default() -> Self {
        let d = BlendLimits::DEFAULT;
        Self {
            reference: StartKind::Curve,
            duration: f64::from(d.duration),
            max_speed: f64::from(d.max_speed),
            max_acceleration: f64::from(d.max_acceleration),
            max_turn_rate: f64::from(d.max_turn_rate),
            max_angular_acceleration: f64::from(d.max_angular_acceleration),
        }
    }
}

impl StartConfig {
    /// The core's reference start.
    pub fn to_core(&self) -> ReferenceStart {
        match self.reference {
            StartKind::Curve => ReferenceStart::Curve,
            StartKind::Blend => ReferenceStart::Blend(BlendLimits {
                duration: self.duration as f32,
                max_speed: self.max_speed as f32,
                max_acceleration: self.max_acceleration as f32,
                max_turn_rate: self.max_turn_rate as f32,
                max_angular_acceleration: self.max_angular_acceleration as f32,
            }),
        }
    }
}

/// `[predictor] mode`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PredictorMode {
    /// The core's automatic rule (`predictor_design::automatic_settings`) from τ, T_s, the
    /// observer, K, the noise level and the mismatch to tolerate (the default).
    #[default]
    Auto,
    /// The paper's series: all p terms, no filter.
    Taylor,
    /// `terms` and `filter` as given.
    Fixed,
}

/// A count given as one number for the three axes or as `[x, y, psi]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged, expecting = "a count: a number or [x, y, psi]")]
pub enum AxisCount {
    /// The same on the three axes.
    Uniform(usize),
    /// `[x, y, psi]`.
    PerAxis([usize; 3]),
}

impl AxisCount {
    /// The three counts.
    pub fn per_axis(self) -> [usize; 3] {
        match self {
            Self::Uniform(k) => [k; 3],
            Self::PerAxis(k) => k,
        }
    }
}

/// `[predictor]`: how `F̂(t + τ)` is formed from the extended states (proposed controller).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictorConfig {
    /// `auto` (default), `taylor` (the paper's) or `fixed`.
    pub mode: PredictorMode,
    /// Taylor terms q (`fixed`), `1..=6`, clamped to p; absent = p.
    pub terms: Option<AxisCount>,
    /// Low-pass ω_f on the derivative terms (`fixed`), rad/s, ≥ 0 (0 = none); absent = 0.
    pub filter: Option<AxisGain>,
    /// Outer low-pass ω_0 on the whole prediction, its lag 2/ω_0 predicted away (`fixed`),
    /// rad/s, ≥ 0 (0 = none); absent = 0.
    pub outer_filter: Option<AxisGain>,
    /// Noise level the rule assumes (`auto`), per axis (m, m, rad). Absent: the scenario's
    /// `measurement.position_noise` (x, y) and `heading_noise` (ψ).
    pub noise: Option<[f64; 3]>,
    /// Relative delay mismatch the rule makes the loop tolerate (`auto`), ≥ 0 (default 0.3).
    pub mismatch: f64,
    /// Gain margin the rule asks of the mismatch path (`auto`), ≥ 1 (default 1.5).
    pub margin: f64,
    /// Amplitude of the slow disturbance the rule predicts for (`auto`), m/s (default 0.03).
    pub disturbance_amplitude: f64,
    /// Its angular frequency (`auto`), rad/s, > 0 (default 0.3).
    pub disturbance_frequency: f64,
    /// ω of an oscillator mode in the disturbance model (every mode), rad/s, ≥ 0 and below
    /// `π / sample_time` (default 0 = none). When > 0 the proposed controller predicts from a
    /// constant-plus-oscillator observer, exactly over τ for that model
    /// (`omniadrc_core::observer::OscillatorObserver`); `terms` and the filters are unused.
    #[serde(skip_serializing_if = "is_zero")]
    pub oscillator: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl Default for PredictorConfig {
    fn default() -> Self {
        Self {
            mode: PredictorMode::Auto,
            terms: None,
            filter: None,
            outer_filter: None,
            noise: None,
            mismatch: 0.3,
            margin: 1.5,
            disturbance_amplitude: 0.03,
            disturbance_frequency: 0.3,
            oscillator: 0.0,
        }
    }
}

/// `[run]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Simulated time, s (default 50: two periods of the experiment curve). The run has
    /// `round(duration / sample_time)` control steps.
    pub duration: f64,
    /// Control / measurement period T_s, s (default 0.005, the paper's 200 Hz).
    pub sample_time: f64,
    /// Seed of every random source (noise, dropout, jitter, random walks). Default 0.
    pub seed: u64,
    /// The run stops and is marked diverged when the position error `√(e_x² + e_y²)`
    /// exceeds this, m (default 1.0), or when any state becomes non-finite.
    pub divergence_threshold: f64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            duration: 50.0,
            sample_time: 0.005,
            seed: 0,
            divergence_threshold: 1.0,
        }
    }
}

include!(concat!(env!("OUT_DIR"), "/builtin_scenarios.rs"));

/// The built-in scenario files, `(name, TOML text)`: every `*.toml` of the repository's
/// top-level `scenarios/` folder (name = file stem), sorted by name, compiled in by the
/// crate's build script. The Python package reads the same texts through the native module
/// (`_native.builtin_scenario_text`), so there is one copy of each file.
pub const BUILTIN_SCENARIOS: [(&str, &str); SCENARIO_FILES.len()] = SCENARIO_FILES;

impl Scenario {
    /// Parses and validates TOML text. Unknown or ill-typed fields give
    /// [`SimError::Parse`] with the parser's message (which names the field).
    pub fn from_toml_str(text: &str) -> Result<Self, SimError> {
        let s: Self = toml::from_str(text).map_err(|e| SimError::Parse(e.to_string()))?;
        s.validate()?;
        Ok(s)
    }

    /// The built-in scenario `name` (`paper-simulation`, `paper-experiment`,
    /// `paper-experiment-disturbed`).
    pub fn builtin(name: &str) -> Result<Self, SimError> {
        let (_, text) = BUILTIN_SCENARIOS
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| {
                let names: Vec<&str> = BUILTIN_SCENARIOS.iter().map(|(n, _)| *n).collect();
                SimError::invalid(
                    "scenario",
                    format!(
                        "no built-in scenario {name:?}; expected one of {}",
                        names.join(", ")
                    ),
                )
            })?;
        Self::from_toml_str(text)
    }

    /// The scenario as TOML text (round-trips through [`Scenario::from_toml_str`]).
    pub fn to_toml_string(&self) -> Result<String, SimError> {
        toml::to_string(self).map_err(|e| SimError::Parse(e.to_string()))
    }

    /// Number of control steps, `round(duration / sample_time)`.
    pub fn steps(&self) -> usize {
        (self.run.duration / self.run.sample_time).round() as usize
    }

    /// The controller's delay in samples, `round(τ / T_s)`.
    pub fn delay_samples(&self) -> usize {
        (self.controller.delay / self.run.sample_time).round() as usize
    }

    /// The plant's delay model: `plant.delay` (an absent jitter nominal replaced by
    /// `controller.delay`), or a constant equal to `controller.delay`.
    pub fn plant_delay(&self) -> DelayModel {
        match &self.plant.delay {
            Some(model) => model.resolved(self.controller.delay),
            None => DelayModel::Constant {
                value: self.controller.delay,
            },
        }
    }

    /// Sub-predictor stages m: `controller.stages`, or the core's automatic choice
    /// ([`SubPredictorDesign::for_delay`]: the smallest divisor of the delay in samples whose
    /// stage horizon `τ/m` is at most 0.1 s; at 200 Hz 0.5 s → 5, 1 s → 10, 0 s → 1).
    pub fn sub_predictor_stages(&self) -> usize {
        self.controller.stages.unwrap_or_else(|| {
            SubPredictorDesign::for_delay(self.delay_samples(), self.run.sample_time as f32).stages
        })
    }

    /// The true initial pose: `plant.initial_pose` or `ξ*(0)`.
    pub fn initial_pose(&self) -> [f64; 3] {
        self.plant.initial_pose.unwrap_or_else(|| {
            let p = self.reference.to_reference().sample(0.0).pose;
            [f64::from(p.x), f64::from(p.y), f64::from(p.z)]
        })
    }

    /// The controller's initial estimate `estimator.initial_estimate`; `None` = the observer
    /// starts at the first valid measurement.
    pub fn initial_estimate(&self) -> Option<[f64; 3]> {
        self.estimator.initial_estimate
    }

    /// Random-walk intensity per axis, `√(Σ σ²)` over the disturbance's `random-walk` terms
    /// (0 without one).
    pub fn random_walk_sigma(&self) -> [f64; 3] {
        let mut v = [0.0f64; 3];
        for term in &self.disturbance.terms {
            if let crate::disturbance::DisturbanceTerm::RandomWalk { sigma, .. } = term {
                for j in 0..3 {
                    v[j] += sigma[j] * sigma[j];
                }
            }
        }
        v.map(f64::sqrt)
    }

    /// The physical floor of the tracking error over the controller's delay τ: the part of a
    /// random-walk disturbance (rate of intensity σ² per axis) that arrives after the command
    /// was computed cannot be predicted, and integrates to a position error of RMS
    /// `σ √(τ³/3)` (`∫_0^τ (W(s) − W(0)) ds` has variance `σ² τ³/3`). Per axis (m, m, rad); 0
    /// without a random walk.
    pub fn prediction_floor(&self) -> [f64; 3] {
        let tau = self.controller.delay;
        self.random_walk_sigma()
            .map(|s| s * (tau * tau * tau / 3.0).sqrt())
    }

    /// The floor once the sensor is counted too: the RMS of the best possible prediction of
    /// the position `τ` ahead from noisy measurements, per axis (m, m, rad; 0 without a random
    /// walk). See [`noisy_prediction_floor`]; the noise is the scenario's measurement noise
    /// (position for x and y, heading for ψ) at its sample time. Always ≥
    /// [`prediction_floor`](Self::prediction_floor).
    pub fn prediction_floor_with_noise(&self) -> [f64; 3] {
        let sigma = self.random_walk_sigma();
        let m = &self.measurement;
        let noise = [m.position_noise, m.position_noise, m.heading_noise];
        let (ts, tau) = (self.run.sample_time, self.controller.delay);
        core::array::from_fn(|axis| noisy_prediction_floor(sigma[axis], noise[axis], ts, tau))
    }

    /// The noise level the automatic predictor rule assumes (see [`PredictorConfig::noise`]).
    pub fn predictor_noise(&self) -> [f64; 3] {
        self.predictor.noise.unwrap_or([
            self.measurement.position_noise,
            self.measurement.position_noise,
            self.measurement.heading_noise,
        ])
    }

    /// The predictor settings the proposed controller uses: the paper's series, the fixed
    /// values, or the core's automatic rule for this scenario's τ, T_s, observer, K, noise,
    /// random walk and mismatch. The scenario must be valid.
    pub fn predictor_settings(&self) -> Result<PredictorSettings, SimError> {
        let p = &self.predictor;
        let order = self.observer.order;
        let mut settings = match p.mode {
            PredictorMode::Taylor => PredictorSettings::taylor(),
            PredictorMode::Fixed => PredictorSettings {
                terms: p
                    .terms
                    .map_or([order; 3], AxisCount::per_axis)
                    .map(|q| q.min(order)),
                filter_bandwidth: p
                    .filter
                    .map_or([0.0; 3], AxisGain::per_axis)
                    .map(|w| w as f32),
                outer_bandwidth: p
                    .outer_filter
                    .map_or([0.0; 3], AxisGain::per_axis)
                    .map(|w| w as f32),
                oscillator: 0.0,
            },
            PredictorMode::Auto => {
                let mut inputs = PredictorDesignInputs::new(
                    self.observer.design(),
                    self.run.sample_time,
                    self.controller.delay,
                    self.controller.tracking_gain.per_axis(),
                    self.predictor_noise(),
                );
                inputs.random_walk = self.random_walk_sigma();
                inputs.mismatch = p.mismatch;
                inputs.margin = p.margin;
                inputs.disturbance_amplitude = p.disturbance_amplitude;
                inputs.disturbance_frequency = p.disturbance_frequency;
                automatic_settings(&inputs)
                    .map_err(|e| SimError::invalid("observer", e.to_string()))?
            }
        };
        settings.oscillator = p.oscillator as f32;
        Ok(settings)
    }

    /// The same scenario with controller delay τ, and the plant's delay moved with it: a
    /// constant plant delay becomes τ, a jitter model's nominal becomes τ, an absent one
    /// (or a jitter model without nominal) follows the controller anyway. A trace cannot be moved (error naming `plant.delay`).
    ///
    /// A controller that learns the delay (`[controller.delay_estimation]`) goes on learning it
    /// around τ: its guess and bounds belong to the old delay τ₀ (`controller.delay`; a design
    /// of `omniadrc tune` learns within `[τ₀(1 − m)/1.25, τ₀(1 + m)·1.25]`), so they are scaled
    /// by τ/τ₀, the upper bound at most the `HOST_DELAY_CAPACITY − 1` samples an estimate can
    /// reach. At τ = 0 there is nothing to learn (the commands act at once): the table is
    /// dropped and the delay is fixed. With τ₀ = 0 the bounds stay as they are.
    pub fn with_delay(&self, tau: f64) -> Result<Self, SimError> {
        let mut s = self.clone();
        let tau0 = s.controller.delay;
        s.controller.delay = tau;
        if tau == 0.0 {
            s.controller.delay_estimation = None;
        } else if let Some(e) = &mut s.controller.delay_estimation {
            if tau0 > 0.0 && tau != tau0 {
                let ratio = tau / tau0;
                let longest = (HOST_DELAY_CAPACITY - 1) as f64 * s.run.sample_time;
                e.initial = e.initial.map(|guess| guess * ratio);
                e.min *= ratio;
                e.max = (e.max * ratio).min(longest);
            }
        }
        match &mut s.plant.delay {
            None => {}
            Some(DelayModel::Constant { value }) => *value = tau,
            Some(DelayModel::Jitter {
                nominal: Some(n), ..
            }) => *n = tau,
            Some(DelayModel::Jitter { nominal: None, .. }) => {}
            Some(DelayModel::Trace { .. }) => return Err(SimError::invalid(
                "plant.delay",
                "a delay trace cannot be moved to another delay; use a constant or jitter model",
            )),
        }
        Ok(s)
    }

    /// Checks every value beyond its type; the error names the dotted field path.
    pub fn validate(&self) -> Result<(), SimError> {
        // [run]
        check_positive("run.sample_time", self.run.sample_time)?;
        check_positive("run.duration", self.run.duration)?;
        if self.steps() == 0 {
            return Err(SimError::invalid(
                "run.duration",
                format!(
                    "must cover at least one sample of {} s, got {}",
                    self.run.sample_time, self.run.duration
                ),
            ));
        }
        // f64 → usize saturates, so a huge duration shows up here as a huge count.
        if (self.run.duration / self.run.sample_time).round() > MAX_STEPS as f64 {
            return Err(SimError::invalid(
                "run.duration",
                format!(
                    "{} s is more than {MAX_STEPS} steps of {} s (at most {} s)",
                    self.run.duration,
                    self.run.sample_time,
                    MAX_STEPS as f64 * self.run.sample_time
                ),
            ));
        }
        check_positive("run.divergence_threshold", self.run.divergence_threshold)?;

        // [robot]
        check_positive("robot.wheel_radius", self.robot.wheel_radius)?;
        check_positive("robot.base_radius", self.robot.base_radius)?;
        check_finite("robot.delta", self.robot.delta)?;
        OmniKinematics::new(
            self.robot.wheel_radius as f32,
            self.robot.base_radius as f32,
            self.robot.delta as f32,
        )
        .map_err(|e| SimError::invalid("robot", e.to_string()))?;

        // [reference]
        self.reference.validate()?;

        // [observer]
        let o = &self.observer;
        if !(1..=MAX_EXTENDED_STATES).contains(&o.order) {
            return Err(SimError::invalid(
                "observer.order",
                format!("must be in 1..={MAX_EXTENDED_STATES}, got {}", o.order),
            ));
        }
        check_positive("observer.damping", o.damping)?;
        check_positive("observer.natural_frequency", o.natural_frequency)?;
        check_positive("observer.extra_pole", o.extra_pole)?;
        o.design()
            .discrete_gains(self.run.sample_time, o.discretization.into())
            .map_err(|e| SimError::invalid("observer", e.to_string()))?;

        // [controller]
        let c = &self.controller;
        for (i, k) in c.tracking_gain.per_axis().iter().enumerate() {
            let field = match c.tracking_gain {
                AxisGain::Uniform(_) => "controller.tracking_gain".to_string(),
                AxisGain::PerAxis(_) => format!("controller.tracking_gain[{i}]"),
            };
            check_positive(&field, *k)?;
        }
        if !(c.delay.is_finite() && c.delay >= 0.0) {
            return Err(SimError::invalid(
                "controller.delay",
                format!("must be a finite number of seconds >= 0, got {}", c.delay),
            ));
        }
        let d = self.delay_samples();
        if (d as f64 * self.run.sample_time - c.delay).abs() > 1e-9 * (1.0 + c.delay) {
            return Err(SimError::invalid(
                "controller.delay",
                format!(
                    "must be a multiple of run.sample_time ({} s), got {} s; the plant's own \
                     delay (plant.delay) may take any value",
                    self.run.sample_time, c.delay
                ),
            ));
        }
        if d > HOST_DELAY_CAPACITY {
            return Err(SimError::invalid(
                "controller.delay",
                format!(
                    "{} s is {d} samples, more than the delay line holds ({HOST_DELAY_CAPACITY} \
                     samples = {} s)",
                    c.delay,
                    HOST_DELAY_CAPACITY as f64 * self.run.sample_time
                ),
            ));
        }
        if !(c.command_filter.is_finite() && c.command_filter >= 0.0) {
            return Err(SimError::invalid(
                "controller.command_filter",
                format!(
                    "must be a finite cut-off >= 0 rad/s (0 = none), got {}",
                    c.command_filter
                ),
            ));
        }
        if c.command_filter > 0.0 && c.kind != ControllerKind::Proposed {
            return Err(SimError::invalid(
                "controller.command_filter",
                format!(
                    "is available for the proposed controller only, not {}",
                    c.kind.name()
                ),
            ));
        }
        if let Some(e) = &c.delay_estimation {
            if c.kind != ControllerKind::Proposed {
                return Err(SimError::invalid(
                    "controller.delay_estimation",
                    format!(
                        "is available for the proposed controller only, not {}",
                        c.kind.name()
                    ),
                ));
            }
            e.to_core(c.delay)
                .validate(self.run.sample_time as f32, HOST_DELAY_CAPACITY)
                .map_err(|err| SimError::invalid("controller.delay_estimation", err.to_string()))?;
        }
        if let Some(m) = c.stages {
            if !(1..=MAX_SUB_PREDICTOR_STAGES).contains(&m) || d % m != 0 {
                return Err(SimError::invalid(
                    "controller.stages",
                    format!(
                        "must be in 1..={MAX_SUB_PREDICTOR_STAGES} and divide the delay in \
                         samples ({d}), got {m}"
                    ),
                ));
            }
        }
        if let Some(g) = c.stage_gain {
            for (i, k) in g.per_axis().iter().enumerate() {
                let field = match g {
                    AxisGain::Uniform(_) => "controller.stage_gain".to_string(),
                    AxisGain::PerAxis(_) => format!("controller.stage_gain[{i}]"),
                };
                check_positive(&field, *k)?;
            }
        }

        // [limits]
        let l = &self.limits;
        for (name, v) in [
            ("limits.max_vx", l.max_vx),
            ("limits.max_vy", l.max_vy),
            ("limits.max_w", l.max_w),
            ("limits.max_wheel_speed", l.max_wheel_speed),
        ] {
            if let Some(v) = v {
                if v.is_nan() || v <= 0.0 {
                    return Err(SimError::invalid(
                        name,
                        format!("must be positive (omit it for no limit), got {v}"),
                    ));
                }
            }
        }

        // [plant]
        let p = &self.plant;
        if let Some(model) = &p.delay {
            model.validate("plant.delay")?;
        }
        let max_plant_delay = self.plant_delay().max_delay();
        if max_plant_delay > 3600.0 {
            return Err(SimError::invalid(
                "plant.delay",
                format!("delays above 3600 s are not simulated, got {max_plant_delay} s"),
            ));
        }
        if !(1..=MAX_SUBSTEPS).contains(&p.substeps) {
            return Err(SimError::invalid(
                "plant.substeps",
                format!("must be in 1..={MAX_SUBSTEPS}, got {}", p.substeps),
            ));
        }
        if let Some(pose) = p.initial_pose {
            for (i, &x) in pose.iter().enumerate() {
                check_finite(&format!("plant.initial_pose[{i}]"), x)?;
            }
        }
        if let Some(m) = p.max_wheel_speed {
            check_positive("plant.max_wheel_speed", m)?;
        }

        // [estimator]
        if let Some(pose) = self.estimator.initial_estimate {
            for (i, &x) in pose.iter().enumerate() {
                check_finite(&format!("estimator.initial_estimate[{i}]"), x)?;
            }
        }

        // [start]
        let st = &self.start;
        for (name, v) in [
            ("start.duration", st.duration),
            ("start.max_speed", st.max_speed),
            ("start.max_acceleration", st.max_acceleration),
            ("start.max_turn_rate", st.max_turn_rate),
            (
                "start.max_angular_acceleration",
                st.max_angular_acceleration,
            ),
        ] {
            check_positive(name, v)?;
        }

        // [predictor]
        let pr = &self.predictor;
        if let Some(t) = pr.terms {
            for (i, q) in t.per_axis().iter().enumerate() {
                if !(1..=MAX_EXTENDED_STATES).contains(q) {
                    return Err(SimError::invalid(
                        "predictor.terms",
                        format!("must be in 1..={MAX_EXTENDED_STATES}, got {q} (axis {i})"),
                    ));
                }
            }
        }
        for (name, f) in [
            ("predictor.filter", pr.filter),
            ("predictor.outer_filter", pr.outer_filter),
        ] {
            let Some(f) = f else { continue };
            for w in f.per_axis() {
                if !(w.is_finite() && w >= 0.0) {
                    return Err(SimError::invalid(
                        name,
                        format!("must be finite and >= 0 rad/s (0 = no filter), got {w}"),
                    ));
                }
            }
        }
        if let Some(n) = pr.noise {
            for (i, &v) in n.iter().enumerate() {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(SimError::invalid(
                        format!("predictor.noise[{i}]"),
                        format!("must be finite and >= 0, got {v}"),
                    ));
                }
            }
        }
        if !(pr.mismatch.is_finite() && (0.0..1.0).contains(&pr.mismatch)) {
            return Err(SimError::invalid(
                "predictor.mismatch",
                format!("must be in [0, 1), got {}", pr.mismatch),
            ));
        }
        if !(pr.margin.is_finite() && pr.margin >= 1.0) {
            return Err(SimError::invalid(
                "predictor.margin",
                format!("must be a finite gain >= 1, got {}", pr.margin),
            ));
        }
        if !(pr.disturbance_amplitude.is_finite() && pr.disturbance_amplitude >= 0.0) {
            return Err(SimError::invalid(
                "predictor.disturbance_amplitude",
                format!("must be finite and >= 0, got {}", pr.disturbance_amplitude),
            ));
        }
        check_positive("predictor.disturbance_frequency", pr.disturbance_frequency)?;
        let nyquist = core::f64::consts::PI / self.run.sample_time;
        if !(pr.oscillator.is_finite() && pr.oscillator >= 0.0 && pr.oscillator < nyquist) {
            return Err(SimError::invalid(
                "predictor.oscillator",
                format!(
                    "must be finite, >= 0 and below pi / sample_time = {nyquist} rad/s, got {}",
                    pr.oscillator
                ),
            ));
        }

        // [disturbance], [measurement]
        self.disturbance.validate()?;
        self.measurement.validate()?;
        Ok(())
    }
}

/// The RMS error of the best possible prediction of a position `tau` (s, ≥ 0) ahead, when its
/// rate carries a random walk of intensity `sigma²` (`sigma` ≥ 0, per √s) and the position is
/// measured every `sample_time` (s, > 0) with white noise of standard deviation `noise` (≥ 0):
/// a lower bound of the tracking error of any controller whose commands take `tau` to act.
///
/// Model per axis: `ξ̇ = u + d`, `ḋ = w` (white, intensity `σ²`), `y_k = ξ_k + v_k`,
/// `v_k ~ N(0, r²)`; the known input `u` drops out. Sampled exactly,
/// `Φ = [[1, T], [0, 1]]` and `Q = σ² [[T³/3, T²/2], [T²/2, T]]`. The steady-state Kalman
/// filter (the Riccati recursion `P ← Φ (P − P Cᵀ (C P Cᵀ + r²)⁻¹ C P) Φᵀ + Q`, `C = [1, 0]`,
/// iterated to its fixed point) is the minimum-variance estimator for this linear Gaussian
/// model, so its posterior covariance `P⁺` of `(ξ, d)` bounds every estimator's. Then
/// `ξ(t + τ) = ξ(t) + τ d(t) + ∫_0^τ W + (known input)` and the best prediction leaves
///
/// ```text
/// e² = P⁺_ξξ + 2τ P⁺_ξd + τ² P⁺_dd + σ² τ³/3
/// ```
///
/// With `noise = 0` this is [`Scenario::prediction_floor`]'s `σ √(τ³/3)` plus the little the
/// last sample leaves unknown about `d`. What the model leaves out (a walk's limit, dropouts,
/// link jitter, the slow parts of the disturbance, which a controller must also learn) only
/// makes the real task harder, so the bound holds for them too.
pub fn noisy_prediction_floor(sigma: f64, noise: f64, sample_time: f64, tau: f64) -> f64 {
    let q = sigma * sigma;
    if q == 0.0 || !q.is_finite() {
        return 0.0;
    }
    let (t, r) = (sample_time, noise * noise);
    let (q11, q12, q22) = (q * t * t * t / 3.0, q * t * t / 2.0, q * t);
    // Prior covariance (p11, p12, p22) and the posterior of the last iteration.
    let (mut p11, mut p12, mut p22) = (q11, q12, q22);
    let mut post = (0.0, 0.0, 0.0);
    for _ in 0..1_000_000 {
        let s = p11 + r;
        post = if s > 0.0 {
            (
                p11 - p11 * p11 / s,
                p12 - p11 * p12 / s,
                p22 - p12 * p12 / s,
            )
        } else {
            (p11, p12, p22)
        };
        let (a11, a12, a22) = post;
        let n11 = a11 + 2.0 * t * a12 + t * t * a22 + q11;
        let n12 = a12 + t * a22 + q12;
        let n22 = a22 + q22;
        let change = (n11 - p11).abs() / n11 + (n22 - p22).abs() / n22;
        (p11, p12, p22) = (n11, n12, n22);
        if change < 1e-14 {
            break;
        }
    }
    let (a11, a12, a22) = post;
    (a11 + 2.0 * tau * a12 + tau * tau * a22 + q * tau * tau * tau / 3.0)
        .max(0.0)
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::delay::JitterDistribution;
    use crate::disturbance::DisturbanceTerm;
    use proptest::prelude::*;

    proptest! {
        /// The noisy floor is never below the walk's own `σ √(τ³/3)`, grows with the noise,
        /// and without noise exceeds it only by what one sample leaves unknown about `d`
        /// (of order `σ √T τ`, the walk over one sample carried over τ).
        #[test]
        fn noisy_floor_bounds(
            sigma in 1e-4f64..0.1,
            noise in 0.0f64..0.01,
            ts in 1e-3f64..0.05,
            tau in 0.0f64..3.0,
        ) {
            let bare = sigma * (tau * tau * tau / 3.0).sqrt();
            let noisy = noisy_prediction_floor(sigma, noise, ts, tau);
            prop_assert!(noisy >= bare * (1.0 - 1e-9), "{noisy} < {bare}");
            let more = noisy_prediction_floor(sigma, 2.0 * noise + 1e-4, ts, tau);
            prop_assert!(more >= noisy * (1.0 - 1e-9), "{more} < {noisy}");
            let clean = noisy_prediction_floor(sigma, 0.0, ts, tau);
            let slack = sigma * (ts * ts * ts).sqrt() + sigma * ts.sqrt() * tau;
            prop_assert!(clean <= bare + 2.0 * slack, "{clean} vs {bare} + {slack}");
        }
    }

    fn field_of(text: &str) -> Option<String> {
        match Scenario::from_toml_str(text) {
            Err(SimError::Invalid { field, .. }) => Some(field),
            Err(SimError::Parse(m)) => panic!("parse error for {text:?}: {m}"),
            Ok(_) => None,
        }
    }

    #[test]
    fn builtin_files_parse_validate_and_round_trip() {
        for (name, _) in BUILTIN_SCENARIOS {
            let s = Scenario::builtin(name).unwrap();
            assert_eq!(s.name, name);
            let text = s.to_toml_string().unwrap();
            assert_eq!(Scenario::from_toml_str(&text).unwrap(), s, "{name}");
        }
        let sim = Scenario::builtin("paper-simulation").unwrap();
        assert_eq!(sim.reference, ReferenceConfig::PaperSimulation);
        assert_eq!(sim.observer.order, 3);
        assert_eq!(sim.observer.extra_pole, 130.0);
        assert_eq!(sim.plant.initial_pose, Some([0.2, 0.1, 0.0]));
        assert_eq!(sim.run.duration, 40.0);
        let exp = Scenario::builtin("paper-experiment").unwrap();
        assert_eq!(exp.observer.order, 5);
        assert_eq!(exp.limits.max_vx, Some(0.4));
        assert_eq!(exp.limits.max_w, Some(3.5));
        assert_eq!(exp.delay_samples(), 20);
        assert_eq!(exp.initial_estimate(), Some([0.5, 0.0, 0.0]));
        assert_eq!(exp.predictor.mode, PredictorMode::Taylor);
        let lab = Scenario::builtin("lab-disturbed").unwrap();
        assert_eq!(lab.initial_estimate(), None);
        assert_eq!(lab.start.reference, StartKind::Blend);
        assert_eq!(lab.predictor.mode, PredictorMode::Auto);
        assert_eq!(lab.run.duration, 100.0);
        // The floor σ √(τ³/3): σ = 0.003, τ = 1 s → 1.732 mm.
        let floor = lab.with_delay(1.0).unwrap().prediction_floor();
        assert!((floor[0] - 0.003 / 3f64.sqrt()).abs() < 1e-12, "{floor:?}");
        assert_eq!(Scenario::default().prediction_floor(), [0.0; 3]);
        assert_eq!(Scenario::default().prediction_floor_with_noise(), [0.0; 3]);
        // With the sensor counted the floor is higher, by less as τ grows (the walk's own
        // τ³ term dominates); at τ = 1 s, 0.2 mm of noise at 200 Hz: 1.145 × (a figure of the
        // discrete Riccati equation solved independently, scipy's solve_discrete_are, in
        // tests/test_oracles.py).
        let noisy = lab.with_delay(1.0).unwrap().prediction_floor_with_noise();
        assert!((noisy[0] / floor[0] - 1.145).abs() < 0.002, "{noisy:?}");
        let short = lab.with_delay(0.5).unwrap();
        let ratio = short.prediction_floor_with_noise()[0] / short.prediction_floor()[0];
        assert!(ratio > noisy[0] / floor[0], "{ratio}");
        let dist = Scenario::builtin("paper-experiment-disturbed").unwrap();
        assert_eq!(dist.measurement.position_noise, 0.0002);
        assert!(dist.disturbance.terms.len() >= 2);
        assert!(matches!(
            dist.plant_delay(),
            DelayModel::Jitter {
                nominal: Some(n),
                ..
            } if (n - 0.1).abs() < 1e-12
        ));
        assert!(Scenario::builtin("nope").is_err());
    }

    #[test]
    fn empty_file_is_the_documented_default() {
        let s = Scenario::from_toml_str("").unwrap();
        assert_eq!(s, Scenario::default());
        assert_eq!(s.robot.wheel_radius, 0.03);
        assert_eq!(s.robot.base_radius, 0.15);
        assert_eq!(s.reference, ReferenceConfig::PaperExperiment);
        assert_eq!(s.observer.order, 5);
        assert_eq!(s.observer.discretization, DiscretizationConfig::Exact);
        assert_eq!(s.controller.kind, ControllerKind::Proposed);
        assert_eq!(s.controller.tracking_gain.per_axis(), [1.5; 3]);
        assert_eq!(s.controller.delay, 0.0);
        assert_eq!(s.controller.stage_gain(), [3.0; 3]);
        assert_eq!(s.limits.to_limits().max_vx, f32::INFINITY);
        assert_eq!(s.plant.substeps, 4);
        assert_eq!(s.plant_delay(), DelayModel::Constant { value: 0.0 });
        assert_eq!(s.run.duration, 50.0);
        assert_eq!(s.run.sample_time, 0.005);
        assert_eq!(s.run.divergence_threshold, 1.0);
        assert_eq!(s.steps(), 10_000);
        // Initial pose defaults to the reference at t = 0; no initial estimate: the observer
        // starts at the first valid measurement.
        let p = s.initial_pose();
        assert!((p[0] - 0.5).abs() < 1e-7 && p[1].abs() < 1e-7);
        assert_eq!(s.initial_estimate(), None);
        assert_eq!(s.predictor.mode, PredictorMode::Auto);
        assert_eq!(s.start.reference, StartKind::Curve);
    }

    #[test]
    fn unknown_and_ill_typed_fields_are_parse_errors_naming_them() {
        for (text, name) in [
            ("[observer]\nordr = 3\n", "ordr"),
            ("colour = 1\n", "colour"),
            ("[observer]\norder = \"three\"\n", "order"),
            ("[controller]\nkind = \"pid\"\n", "pid"),
            ("[run]\nduration = [1]\n", "duration"),
            (
                "[[disturbance.terms]]\nkind = \"constant\"\nvalue = [1, 2, 3]\nextra = 1\n",
                "extra",
            ),
            ("[plant.delay]\nkind = \"constant\"\nvalu = 0.1\n", "valu"),
        ] {
            match Scenario::from_toml_str(text) {
                Err(SimError::Parse(m)) => assert!(m.contains(name), "{text:?}: {m}"),
                other => panic!("{text:?}: expected a parse error, got {other:?}"),
            }
        }
    }

    #[test]
    fn validation_errors_name_the_field() {
        let e = Scenario::from_toml_str("[observer]\norder = 0\n").unwrap_err();
        assert_eq!(e.to_string(), "observer.order: must be in 1..=6, got 0");
        for (text, field) in [
            ("[observer]\norder = 7\n", "observer.order"),
            ("[observer]\ndamping = -1.0\n", "observer.damping"),
            ("[controller]\ndelay = -0.1\n", "controller.delay"),
            ("[controller]\ndelay = 20.0\n", "controller.delay"),
            ("[controller]\ndelay = 0.0123\n", "controller.delay"),
            (
                "[controller]\ntracking_gain = [1.0, 0.0, 1.0]\n",
                "controller.tracking_gain[1]",
            ),
            (
                "[controller]\ntracking_gain = -2\n",
                "controller.tracking_gain",
            ),
            (
                "[controller]\ncommand_filter = -1.0\n",
                "controller.command_filter",
            ),
            (
                "[controller]\ncommand_filter = inf\n",
                "controller.command_filter",
            ),
            (
                "[controller]\nkind = \"no-prediction\"\ncommand_filter = 30.0\n",
                "controller.command_filter",
            ),
            (
                "[controller]\ndelay = 0.1\nstages = 3\n",
                "controller.stages",
            ),
            ("[controller]\nstages = 0\n", "controller.stages"),
            ("[limits]\nmax_vx = 0.0\n", "limits.max_vx"),
            ("[plant]\nsubsteps = 0\n", "plant.substeps"),
            (
                "[plant]\ninitial_pose = [0.0, nan, 0.0]\n",
                "plant.initial_pose[1]",
            ),
            (
                "[plant.delay]\nkind = \"jitter\"\nspread = -0.01\n",
                "plant.delay.spread",
            ),
            (
                "[plant.delay]\nkind = \"trace\"\ntimes = [0.0, 1.0]\ndelays = [0.1]\n",
                "plant.delay.delays",
            ),
            ("[run]\nsample_time = 0.0\n", "run.sample_time"),
            ("[run]\nduration = 0.001\n", "run.duration"),
            ("[run]\nduration = 1e300\n", "run.duration"),
            ("[run]\nduration = 100000.01\n", "run.duration"),
            (
                "[measurement]\ndropout_probability = 1.5\n",
                "measurement.dropout_probability",
            ),
            (
                "[measurement]\nposition_noise = -1.0\n",
                "measurement.position_noise",
            ),
            ("[robot]\nwheel_radius = 0.0\n", "robot.wheel_radius"),
            ("[robot]\ndelta = 1.6\n", "robot"),
            (
                "[[disturbance.terms]]\nkind = \"step\"\ntime = inf\nsize = [0.0, 0.0, 0.0]\n",
                "disturbance.terms[0].time",
            ),
            (
                "[reference]\nkind = \"circle\"\nradius = nan\nangular_frequency = 1.0\n",
                "reference.radius",
            ),
        ] {
            assert_eq!(field_of(text).as_deref(), Some(field), "{text:?}");
        }
        // Delay beyond capacity says how much the line holds.
        let e = Scenario::from_toml_str("[controller]\ndelay = 20.0\n").unwrap_err();
        assert!(e.to_string().contains("2048"), "{e}");
        // Valid corner cases.
        assert_eq!(field_of("[controller]\ndelay = 10.24\n"), None);
        assert_eq!(field_of("[controller]\ndelay = 0.5\nstages = 5\n"), None);
    }

    #[test]
    fn references_delays_and_disturbances_parse_in_every_form() {
        let text = r#"
            [reference]
            kind = "lissajous"
            amplitudes = [1.0, 0.5]
            angular_frequencies = [0.2, 0.4]
            heading = "tangent"

            [controller]
            tracking_gain = [1.0, 2.0, 3.0]
            delay = 0.2

            [plant]
            delay = { kind = "trace", times = [0.0, 10.0], delays = [0.2, 0.3] }

            [[disturbance.terms]]
            kind = "none"
            [[disturbance.terms]]
            kind = "sinusoid"
            amplitude = [0.01, 0.0, 0.0]
            frequency = 0.5
            [[disturbance.terms]]
            kind = "slope"
            rate = [0.001, 0.0, 0.0]
            limit = [0.01, 0.0, 0.0]
            [[disturbance.terms]]
            kind = "random-walk"
            sigma = [0.001, 0.001, 0.0]
            [[disturbance.terms]]
            kind = "sampled"
            times = [0.0, 1.0]
            values = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]
        "#;
        let s = Scenario::from_toml_str(text).unwrap();
        assert_eq!(s.controller.tracking_gain.per_axis(), [1.0, 2.0, 3.0]);
        assert_eq!(s.disturbance.terms.len(), 5);
        assert!(matches!(
            s.disturbance.terms[3],
            DisturbanceTerm::RandomWalk { limit: None, .. }
        ));
        assert!(matches!(s.plant_delay(), DelayModel::Trace { .. }));
        let r = s.reference.to_reference().sample(0.0);
        assert!((r.pose.x - 1.0).abs() < 1e-6 && r.pose.y.abs() < 1e-6);
        for kind in [
            "kind = \"paper-simulation\"",
            "kind = \"constant\"\npose = [1.0, 2.0, 0.5]",
            "kind = \"ellipse\"\nsemi_axes = [1.0, 0.5]\nangular_frequency = 0.3",
            "kind = \"circle\"\nradius = 1.0\nangular_frequency = 0.3\nheading = \"fixed\"\nheading_angle = 1.0",
            "kind = \"figure-eight\"\namplitudes = [1.0, 0.5]\nangular_frequency = 0.3\ncenter = [1.0, 1.0]",
        ] {
            Scenario::from_toml_str(&format!("[reference]\n{kind}\n")).unwrap();
        }
    }

    #[test]
    fn run_length_limit_is_inclusive() {
        let mut s = Scenario::default();
        s.run.duration = MAX_STEPS as f64 * s.run.sample_time;
        s.validate().unwrap();
        assert_eq!(s.steps(), MAX_STEPS);
        s.run.duration += s.run.sample_time;
        let e = s.validate().unwrap_err();
        assert_eq!(e.field(), Some("run.duration"));
        assert!(e.to_string().contains("20000000 steps"), "{e}");
    }

    #[test]
    fn with_delay_moves_a_learnt_delays_guess_and_bounds_with_it() {
        let mut s = Scenario::default().with_delay(1.0).unwrap();
        s.controller.delay_estimation = Some(DelayEstimationConfig {
            initial: Some(0.9),
            min: 0.56,
            max: 1.625,
            ..DelayEstimationConfig::default()
        });
        let half = s.with_delay(0.5).unwrap();
        let e = half.controller.delay_estimation.unwrap();
        assert_eq!(half.controller.delay, 0.5);
        assert_eq!(half.plant_delay(), DelayModel::Constant { value: 0.5 });
        assert!((e.initial.unwrap() - 0.45).abs() < 1e-12);
        assert!((e.min - 0.28).abs() < 1e-12 && (e.max - 0.8125).abs() < 1e-12);
        // The other settings stay.
        assert_eq!(e.window, DelayEstimationConfig::default().window);
        half.validate().unwrap();
        // The upper bound at most what the host's delay line lets an estimate reach.
        let long = s.with_delay(8.0).unwrap();
        let e = long.controller.delay_estimation.unwrap();
        let longest = (HOST_DELAY_CAPACITY - 1) as f64 * s.run.sample_time;
        assert!((e.min - 4.48).abs() < 1e-12 && e.max == longest);
        long.validate().unwrap();
        // Nothing to learn at τ = 0; the same delay changes nothing.
        let zero = s.with_delay(0.0).unwrap();
        assert!(zero.controller.delay_estimation.is_none());
        zero.validate().unwrap();
        assert_eq!(s.with_delay(1.0).unwrap(), s);
        // A guess left to default follows the controller's delay; τ₀ = 0 keeps the bounds.
        let mut from_zero = s.with_delay(0.0).unwrap();
        from_zero.controller.delay_estimation = Some(DelayEstimationConfig::default());
        let moved = from_zero.with_delay(0.4).unwrap();
        assert_eq!(
            moved.controller.delay_estimation,
            Some(DelayEstimationConfig::default())
        );
        moved.validate().unwrap();
    }

    #[test]
    fn with_delay_moves_controller_and_plant() {
        let s = Scenario::default().with_delay(0.3).unwrap();
        assert_eq!(s.controller.delay, 0.3);
        assert_eq!(s.plant_delay(), DelayModel::Constant { value: 0.3 });
        let mut j = Scenario::default();
        j.plant.delay = Some(DelayModel::Jitter {
            nominal: Some(0.1),
            spread: 0.01,
            distribution: JitterDistribution::Gaussian,
        });
        let moved = j.with_delay(0.25).unwrap();
        assert!(matches!(
            moved.plant_delay(),
            DelayModel::Jitter { nominal: Some(n), .. } if n == 0.25
        ));
        // A jitter model without nominal follows the controller's delay.
        j.plant.delay = Some(DelayModel::Jitter {
            nominal: None,
            spread: 0.01,
            distribution: JitterDistribution::Uniform,
        });
        let follows = j.with_delay(0.4).unwrap();
        assert!(matches!(
            follows.plant_delay(),
            DelayModel::Jitter { nominal: Some(n), .. } if n == 0.4
        ));
        j.plant.delay = Some(DelayModel::Trace {
            times: vec![0.0],
            delays: vec![0.1],
        });
        assert_eq!(j.with_delay(0.2).unwrap_err().field(), Some("plant.delay"));
    }

    #[test]
    fn automatic_sub_predictor_stages() {
        let s = |tau: f64| Scenario::default().with_delay(tau).unwrap();
        assert_eq!(s(0.0).sub_predictor_stages(), 1);
        assert_eq!(s(0.2).sub_predictor_stages(), 2);
        assert_eq!(s(0.5).sub_predictor_stages(), 5);
        assert_eq!(s(1.0).sub_predictor_stages(), 10);
        let mut fixed = s(1.0);
        fixed.controller.stages = Some(4);
        assert_eq!(fixed.sub_predictor_stages(), 4);
        assert_eq!(
            ControllerKind::from_name("sub-predictors"),
            Some(ControllerKind::SubPredictors)
        );
        for k in ControllerKind::ALL {
            assert_eq!(ControllerKind::from_name(k.name()), Some(k));
        }
    }
}
