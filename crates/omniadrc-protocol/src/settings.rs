//! The controller settings a configuration message carries ([`HostMessage::SetConfig`]'s
//! [`BoardConfig`]): which controller, how it predicts the tracking error and the disturbance,
//! how its reference starts and how it learns the delay, with the ranges each must respect.
//!
//! They are defined here, with the wire format, so that the protocol stands on its own (a
//! program that only talks to the board needs no control code); `omniadrc-core` re-exports
//! each one where it is used (`omniadrc_core::predictor::PredictorSettings`, …), and its
//! modules document what the controllers do with them.
//!
//! [`HostMessage::SetConfig`]: crate::HostMessage::SetConfig
//! [`BoardConfig`]: crate::BoardConfig

use core::fmt;

/// Largest number of extended states `p` per axis (the observer's order is `p + 1 ≤ 7`): the
/// bound of the observer's fixed-size state and of the configuration's `extended_states`
/// field.
pub const MAX_EXTENDED_STATES: usize = 6;

/// Which of the four controllers: the one table of their names (command line, scenario files,
/// Python) and wire codes (`protocol::controller_code`), used by the simulator, the bindings
/// and the board alike.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ControllerKind {
    /// The paper's predictive ADRC (`omniadrc_core::controller::PredictiveAdrc`), `proposed`.
    #[default]
    Proposed,
    /// B0, the same ADRC without prediction (`AdrcNoPrediction`), `no-prediction`.
    NoPrediction,
    /// B1, the model-based state predictor (`StatePredictorController`), `state-predictor`.
    StatePredictor,
    /// B2, sequential sub-predictors (`SubPredictorController`), `sub-predictors`.
    SubPredictors,
}

impl ControllerKind {
    /// All kinds, in the order of the reports.
    pub const ALL: [ControllerKind; 4] = [
        Self::Proposed,
        Self::NoPrediction,
        Self::StatePredictor,
        Self::SubPredictors,
    ];

    /// The name on the command line, in scenario files and in Python (`"sub-predictors"`).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Proposed => "proposed",
            Self::NoPrediction => "no-prediction",
            Self::StatePredictor => "state-predictor",
            Self::SubPredictors => "sub-predictors",
        }
    }

    /// The kind of a [`name`](Self::name), `None` for any other text.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The wire code (`protocol::controller_code`).
    pub const fn wire_code(self) -> u8 {
        use crate::controller_code;
        match self {
            Self::Proposed => controller_code::PREDICTIVE_ADRC,
            Self::NoPrediction => controller_code::ADRC_NO_PREDICTION,
            Self::StatePredictor => controller_code::STATE_PREDICTOR,
            Self::SubPredictors => controller_code::SUB_PREDICTOR,
        }
    }

    /// The kind of a wire code, `None` for an unknown code.
    pub fn from_wire_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.wire_code() == code)
    }
}

/// How the predictive ADRC (`omniadrc_core::controller::PredictiveAdrc`) predicts the tracking error `ε(t + τ)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum ErrorPrediction {
    /// `ε(t + τ) = e^(−Kτ) ε(t)` (the spec's decision for the paper's law; the default). The
    /// ideal loop is `ė = −K e^(−Kτ) e(t − τ)`: its effective gain is at most `1/(eτ)`.
    #[default]
    Exponential,
    /// `ε(t + τ) = ξ̂(t + τ) − ξ*(t + τ)` with `ξ̂(t + τ)` integrated from `ξ̂(t)` over the `d`
    /// commands in flight (the nominal model, as baseline B1) plus the predicted disturbance's
    /// integral (`omniadrc_core::predictor::DisturbancePredictor::integral`:
    /// `Σ_(i<q) ρ̂i τ^(i+1)/(i+1)!` without filters, through the predictor's filters with their
    /// lags predicted away otherwise). The ideal loop is `ė = −K e` without delay, so K is
    /// not limited by `1/τ`; cost: `d` sine/cosine pairs per step (on the board a few hundred
    /// instructions per delay sample, against a 5 ms step).
    InFlight,
}

/// Settings of the delay estimator (`[controller.delay_estimation]` in scenario files).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DelayEstimationSettings {
    /// The initial guess of τ, s, in `[min, max]`.
    pub initial: f32,
    /// Smallest delay the estimate can take, s, ≥ 0.
    pub min: f32,
    /// Largest delay the estimate can take, s, > `min`; at most `capacity − 1` samples of the
    /// delay line.
    pub max: f32,
    /// Averaging time constant of the scores, s, > 0 (default 1 s).
    pub window: f32,
    /// Largest rate of change of the estimate (and so of the prediction horizon), s/s, in
    /// `(0, 1]` (default 0.5): the delay in samples then moves by at most one per step.
    pub max_rate: f32,
    /// Contrast below which the estimate is held, in `[0, 1)` (default 0.7).
    pub min_confidence: f32,
    /// Amplitude of the probing signal added to the command, m/s, ≥ 0 (default 0.02; 0 = none;
    /// see `omniadrc_core::delay_estimator::Probe`).
    pub probe_amplitude: f32,
}

impl DelayEstimationSettings {
    /// Settings with the given guess and bounds and the default window, rate and threshold.
    pub fn new(initial: f32, min: f32, max: f32) -> Self {
        Self {
            initial,
            min,
            max,
            window: 1.0,
            max_rate: 0.5,
            min_confidence: 0.7,
            probe_amplitude: 0.02,
        }
    }

    /// Checks the settings for a sample time `T_s` (s) and a delay line of `capacity` samples.
    pub fn validate(&self, sample_time: f32, capacity: usize) -> Result<(), EstimationError> {
        if !(self.min.is_finite() && self.min >= 0.0) {
            return Err(EstimationError::InvalidMin(self.min));
        }
        if !(self.max.is_finite() && self.max > self.min) {
            return Err(EstimationError::InvalidMax {
                min: self.min,
                max: self.max,
            });
        }
        let longest = (capacity.saturating_sub(1)) as f32 * sample_time;
        if self.max > longest * (1.0 + 1e-6) {
            return Err(EstimationError::MaxBeyondCapacity {
                max: self.max,
                longest,
            });
        }
        if !(self.initial.is_finite() && self.initial >= self.min && self.initial <= self.max) {
            return Err(EstimationError::InitialOutOfRange {
                initial: self.initial,
                min: self.min,
                max: self.max,
            });
        }
        if !(self.window.is_finite() && self.window > 0.0) {
            return Err(EstimationError::InvalidWindow(self.window));
        }
        if !(self.max_rate.is_finite() && self.max_rate > 0.0 && self.max_rate <= 1.0) {
            return Err(EstimationError::InvalidMaxRate(self.max_rate));
        }
        if !(self.min_confidence >= 0.0 && self.min_confidence < 1.0) {
            return Err(EstimationError::InvalidMinConfidence(self.min_confidence));
        }
        if !(self.probe_amplitude.is_finite() && self.probe_amplitude >= 0.0) {
            return Err(EstimationError::InvalidProbeAmplitude(self.probe_amplitude));
        }
        Ok(())
    }
}

/// Delay-estimation settings that cannot run; each variant names the field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EstimationError {
    /// `min` (s) is not finite and ≥ 0.
    InvalidMin(f32),
    /// `max` (s) is not finite and > `min`.
    InvalidMax {
        /// The lower bound, s.
        min: f32,
        /// The rejected upper bound, s.
        max: f32,
    },
    /// `max` (s) is longer than the delay line can hold.
    MaxBeyondCapacity {
        /// The rejected upper bound, s.
        max: f32,
        /// The longest delay the line holds, s.
        longest: f32,
    },
    /// `initial` (s) is outside `[min, max]`.
    InitialOutOfRange {
        /// The rejected guess, s.
        initial: f32,
        /// The lower bound, s.
        min: f32,
        /// The upper bound, s.
        max: f32,
    },
    /// `window` (s) is not finite and > 0.
    InvalidWindow(f32),
    /// `max_rate` (s/s) is not finite and > 0.
    InvalidMaxRate(f32),
    /// `min_confidence` is not in `[0, 1)`.
    InvalidMinConfidence(f32),
    /// `probe_amplitude` (m/s) is not finite and ≥ 0.
    InvalidProbeAmplitude(f32),
}

impl fmt::Display for EstimationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidMin(v) => write!(f, "min must be finite and >= 0 s, got {v}"),
            Self::InvalidMax { min, max } => {
                write!(f, "max must be finite and > min ({min} s), got {max}")
            }
            Self::MaxBeyondCapacity { max, longest } => write!(
                f,
                "max of {max} s is longer than the delay line holds ({longest} s)"
            ),
            Self::InitialOutOfRange { initial, min, max } => {
                write!(f, "initial must be in [{min}, {max}] s, got {initial}")
            }
            Self::InvalidWindow(v) => write!(f, "window must be finite and > 0 s, got {v}"),
            Self::InvalidMaxRate(v) => write!(f, "max_rate must be in (0, 1] s/s, got {v}"),
            Self::InvalidMinConfidence(v) => {
                write!(f, "min_confidence must be in [0, 1), got {v}")
            }
            Self::InvalidProbeAmplitude(v) => {
                write!(f, "probe_amplitude must be finite and >= 0 m/s, got {v}")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for EstimationError {}

/// How the disturbance prediction is formed from the observer's extended states: how many
/// Taylor terms, and the low-pass filters on the higher-derivative part and on the whole
/// prediction (per axis x, y, ψ).
///
/// ```text
/// T_q(t)    = Σ_(i=1)^(q−1) c_i ρ̂i(t)                  (the derivative terms, q ≤ p)
/// G(t)      = ρ̂0(t) + [ω_f² / (s + ω_f)²] T_q(t)        (low-pass on the derivative terms)
/// F̂(t + τ)  = [ω_0² / (s + ω_0)²] G(t)                  (outer low-pass, or G when ω_0 = 0)
/// c_i       = [s^i] ( (e^(sτ) (1 + s/ω_0)² − 1) (1 + s/ω_f)² )      (lead_coefficients)
/// ```
///
/// (a factor `(1 + s/ω)²` is 1 when that filter is off). Each low-pass is two cascaded
/// first-order stages (unit DC gain). The outer one slows the whole disturbance path, which
/// is what makes the loop tolerate a delay mismatch (see `omniadrc_core::predictor_design`); the
/// derivative one removes the noise of the derivative estimates. The coefficients `c_i`
/// predict both filters' low-frequency lag away: with `ρ̂i = f^(i)` the whole operator is
/// `e^(sτ) + O(s^q)`, so in steady state `F̂(t + τ) = f(t + τ)` exactly for a disturbance
/// polynomial of degree `< q`. Without filters `c_i = τ^i / i!` (the paper's series); with
/// the outer filter only and q = 2, `c_1 = τ + 2/ω_0` (predicting `2/ω_0` further ahead).
///
/// `terms` = q ∈ `1..=MAX_EXTENDED_STATES` (clamped to the observer's p when used: q = 1 is
/// `F̂ = ρ̂0`, q = p the paper's full series); `filter_bandwidth` = ω_f and
/// `outer_bandwidth` = ω_0 in rad/s, 0 = no filter.
/// [`PredictorSettings::taylor`] is the paper's predictor (every term, no filter). The
/// automatic choice from τ, T_s, the observer design and the noise level is
/// `omniadrc_core::predictor_design::automatic_settings`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictorSettings {
    /// Taylor terms q per axis, `1..=MAX_EXTENDED_STATES` (clamped to p).
    pub terms: [usize; 3],
    /// ω_f per axis, rad/s, finite and ≥ 0 (0 = no filter).
    pub filter_bandwidth: [f32; 3],
    /// ω_0 per axis, rad/s, finite and ≥ 0 (0 = no outer filter).
    pub outer_bandwidth: [f32; 3],
    /// ω of an oscillator mode in the disturbance model (rad/s; 0 = none, the default).
    /// When > 0, the predictive ADRC runs an
    /// oscillator observer (`omniadrc_core::observer::OscillatorObserver`: a constant plus a
    /// rotation at ω, with the observer design's poles) beside the ESO and takes `F̂(t + τ)`,
    /// the drift over the delay and the in-flight law's pose from it (exact over τ for that
    /// model); `terms` and the filters are then unused. Finite, ≥ 0 and below `π / T_s`.
    pub oscillator: f32,
}

impl PredictorSettings {
    /// The paper's predictor (method.md §4): all p terms, no filter.
    pub const fn taylor() -> Self {
        Self {
            terms: [MAX_EXTENDED_STATES; 3],
            filter_bandwidth: [0.0; 3],
            outer_bandwidth: [0.0; 3],
            oscillator: 0.0,
        }
    }

    /// Checks the ranges (see the fields).
    pub fn validate(&self) -> Result<(), PredictorError> {
        if !(self.oscillator.is_finite() && self.oscillator >= 0.0) {
            return Err(PredictorError::InvalidOscillator {
                value: self.oscillator,
            });
        }
        for axis in 0..3 {
            let q = self.terms[axis];
            if !(1..=MAX_EXTENDED_STATES).contains(&q) {
                return Err(PredictorError::InvalidTerms { axis, terms: q });
            }
            for w in [self.filter_bandwidth[axis], self.outer_bandwidth[axis]] {
                if !(w.is_finite() && w >= 0.0) {
                    return Err(PredictorError::InvalidFilter { axis, value: w });
                }
            }
        }
        Ok(())
    }
}

impl Default for PredictorSettings {
    /// [`PredictorSettings::taylor`].
    fn default() -> Self {
        Self::taylor()
    }
}

/// An invalid [`PredictorSettings`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PredictorError {
    /// `terms` must be in `1..=MAX_EXTENDED_STATES`.
    InvalidTerms {
        /// 0 = x, 1 = y, 2 = ψ.
        axis: usize,
        /// The rejected value.
        terms: usize,
    },
    /// `filter_bandwidth` and `outer_bandwidth` must be finite and ≥ 0 rad/s.
    InvalidFilter {
        /// 0 = x, 1 = y, 2 = ψ.
        axis: usize,
        /// The rejected value.
        value: f32,
    },
    /// `oscillator` must be finite and ≥ 0 rad/s.
    InvalidOscillator {
        /// The rejected value.
        value: f32,
    },
}

impl core::fmt::Display for PredictorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let name = |a: usize| ["x", "y", "psi"].get(a).copied().unwrap_or("?");
        match self {
            Self::InvalidTerms { axis, terms } => write!(
                f,
                "predictor terms on axis {} must be in 1..={MAX_EXTENDED_STATES}, got {terms}",
                name(*axis)
            ),
            Self::InvalidFilter { axis, value } => write!(
                f,
                "predictor filter on axis {} must be finite and >= 0 rad/s, got {value}",
                name(*axis)
            ),
            Self::InvalidOscillator { value } => write!(
                f,
                "predictor oscillator frequency must be finite and >= 0 rad/s, got {value}"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for PredictorError {}

/// Invalid reference parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferenceError {
    /// A parameter is not finite.
    NonFinite {
        /// Which parameter.
        name: &'static str,
        /// Its value.
        value: f32,
    },
    /// A start-blend limit (duration, speed, acceleration) is not finite and > 0.
    InvalidBlend(f32),
}

impl fmt::Display for ReferenceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFinite { name, value } => {
                write!(f, "reference parameter {name} must be finite, got {value}")
            }
            Self::InvalidBlend(v) => {
                write!(
                    f,
                    "reference start blend limits must be finite and > 0, got {v}"
                )
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ReferenceError {}

/// The join of a blended reference start (`omniadrc_core::reference::ReferenceStart::Blend`): a nominal (shortest) join time and the limits that
/// the blended reference must respect (total speed and acceleration, the curve's included).
/// Every field finite and > 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlendLimits {
    /// Shortest join time T (s).
    pub duration: f32,
    /// Largest planar speed of the blended reference (m/s).
    pub max_speed: f32,
    /// Largest planar acceleration of the blended reference (m/s²).
    pub max_acceleration: f32,
    /// Largest heading rate of the blended reference (rad/s).
    pub max_turn_rate: f32,
    /// Largest heading acceleration of the blended reference (rad/s²).
    pub max_angular_acceleration: f32,
}

impl BlendLimits {
    /// Defaults: T ≥ 5 s, 0.35 m/s, 0.3 m/s², 1.5 rad/s, 2 rad/s² (under the experiment's
    /// command limits 0.4 m/s and 3.5 rad/s, with a margin for the feedback).
    pub const DEFAULT: Self = Self {
        duration: 5.0,
        max_speed: 0.35,
        max_acceleration: 0.3,
        max_turn_rate: 1.5,
        max_angular_acceleration: 2.0,
    };

    /// Every field finite and > 0.
    pub fn validate(&self) -> Result<(), ReferenceError> {
        for v in [
            self.duration,
            self.max_speed,
            self.max_acceleration,
            self.max_turn_rate,
            self.max_angular_acceleration,
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ReferenceError::InvalidBlend(v));
            }
        }
        Ok(())
    }
}
