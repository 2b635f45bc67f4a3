//! The plant's input delay: how long each command takes from the controller to the wheels.
//!
//! The plant keeps its own record of the commands in flight, separate from the controller's
//! delay line, so the delay the plant really has (`τ_plant`) can differ from the one the
//! controller assumes (`controller.delay`, mismatch) and can change in time.
//!
//! **Rule (documented decision).** Each command `U_k`, sent at `t_k = k·T_s`, is given its own
//! delay `τ_k = τ_plant(t_k)` when it is sent (the delay is evaluated at the *send* time, as a
//! packet gets its latency when it enters the link) and arrives at `a_k = t_k + τ_k`. At any
//! time `t` the plant applies the **newest command (largest k) whose arrival time has passed**,
//! `a_k ≤ t`; before the first arrival it applies zero (the robot is at rest, commands before
//! `t = 0` are zero, like a delay line filled with zeros). A command that arrives after a newer
//! one was already applied is stale and is never applied (a receiver that checks sequence
//! numbers does the same). With a constant delay this is exactly `U(t − τ)` with zero-order
//! hold: the command sent at the latest send time `≤ t − τ`. When the delay shrinks quickly
//! (jitter), commands may overtake each other; the rule keeps the applied command's age
//! monotone.
//!
//! Arrivals are exact in time: the plant integrator splits a sub-step at an arrival that falls
//! inside it, so a delay that is not a multiple of the sub-step is integrated exactly.
//! An arrival within [`ARRIVAL_TOLERANCE`] of an instant counts as arrived at that instant
//! (so that `k·T_s + τ` and `(k + D)·T_s` that differ by rounding do not create a sliver step).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::error::{check_non_negative, check_table, interpolate_scalar, SimError};
use crate::rng::{stream, SimRng};

/// Two instants closer than this (seconds) are the same instant for command arrivals.
pub const ARRIVAL_TOLERANCE: f64 = 1e-9;

/// Distribution of the jitter around the nominal delay.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JitterDistribution {
    /// Uniform on `[nominal − spread, nominal + spread]` (the default).
    #[default]
    Uniform,
    /// Gaussian `N(nominal, spread²)`, clipped to `[nominal − 3·spread, nominal + 3·spread]`.
    Gaussian,
}

/// How the plant's input delay `τ_plant` behaves (TOML table `[plant.delay]`, tagged by
/// `kind`). Every drawn or interpolated delay is clamped at zero: a command never arrives
/// before it was sent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DelayModel {
    /// The same delay for every command, seconds.
    Constant {
        /// Delay τ_plant, s (≥ 0).
        value: f64,
    },
    /// A nominal delay plus an independent random draw per command, seeded from `run.seed`.
    Jitter {
        /// Nominal delay, s (≥ 0). Absent: `controller.delay` (so `--tau` moves it too).
        #[serde(default)]
        nominal: Option<f64>,
        /// Half-width (uniform) or standard deviation (gaussian), s (≥ 0).
        spread: f64,
        /// `"uniform"` (default) or `"gaussian"`.
        #[serde(default)]
        distribution: JitterDistribution,
    },
    /// A given delay trace: `τ_plant(t)` is the piecewise-linear interpolation of the
    /// `(times, delays)` table, the end values held outside it.
    Trace {
        /// Send times, s, strictly increasing.
        times: Vec<f64>,
        /// Delays at those times, s (≥ 0).
        delays: Vec<f64>,
    },
}

impl DelayModel {
    /// Checks the parameters; `field` is the model's path (e.g. `plant.delay`).
    pub fn validate(&self, field: &str) -> Result<(), SimError> {
        match self {
            Self::Constant { value } => check_non_negative(&format!("{field}.value"), *value),
            Self::Jitter {
                nominal, spread, ..
            } => {
                if let Some(n) = nominal {
                    check_non_negative(&format!("{field}.nominal"), *n)?;
                }
                check_non_negative(&format!("{field}.spread"), *spread)
            }
            Self::Trace { times, delays } => {
                check_table(field, times, delays.len(), "delays")?;
                for (i, &d) in delays.iter().enumerate() {
                    check_non_negative(&format!("{field}.delays[{i}]"), d)?;
                }
                Ok(())
            }
        }
    }

    /// The same model with an absent jitter nominal replaced by `controller_delay`.
    pub fn resolved(&self, controller_delay: f64) -> Self {
        match self {
            Self::Jitter {
                nominal: None,
                spread,
                distribution,
            } => Self::Jitter {
                nominal: Some(controller_delay),
                spread: *spread,
                distribution: *distribution,
            },
            other => other.clone(),
        }
    }

    /// The model's delay for a command sent at `send_time` (s) without its random part: the
    /// constant, the jitter's nominal (absent: 0; call it on a [`DelayModel::resolved`]
    /// model), or the trace interpolated; clamped at zero. What a delay estimate is compared
    /// with.
    pub fn nominal_at(&self, send_time: f64) -> f64 {
        match self {
            Self::Constant { value } => *value,
            Self::Jitter { nominal, .. } => nominal.unwrap_or(0.0),
            Self::Trace { times, delays } => interpolate_scalar(times, delays, send_time),
        }
        .max(0.0)
    }

    /// The largest delay this model can produce, s (an absent jitter nominal counts as 0:
    /// call it on a [`DelayModel::resolved`] model).
    pub fn max_delay(&self) -> f64 {
        match self {
            Self::Constant { value } => *value,
            Self::Jitter {
                nominal,
                spread,
                distribution,
            } => {
                let nominal = nominal.unwrap_or(0.0);
                match distribution {
                    JitterDistribution::Uniform => nominal + spread,
                    JitterDistribution::Gaussian => nominal + 3.0 * spread,
                }
            }
            Self::Trace { delays, .. } => delays.iter().copied().fold(0.0, f64::max),
        }
    }

    /// The smallest delay this model can produce, s (draws are clamped at zero; an absent
    /// jitter nominal counts as 0: call it on a [`DelayModel::resolved`] model).
    pub fn min_delay(&self) -> f64 {
        let d = match self {
            Self::Constant { value } => *value,
            Self::Jitter {
                nominal,
                spread,
                distribution,
            } => {
                let nominal = nominal.unwrap_or(0.0);
                match distribution {
                    JitterDistribution::Uniform => nominal - spread,
                    JitterDistribution::Gaussian => nominal - 3.0 * spread,
                }
            }
            Self::Trace { delays, .. } => delays.iter().copied().fold(f64::INFINITY, f64::min),
        };
        d.max(0.0)
    }

    /// The nominal delay: the constant value, the jitter's nominal, or the trace's mean over
    /// its table points.
    pub fn nominal_delay(&self) -> f64 {
        match self {
            Self::Constant { value } => *value,
            Self::Jitter { nominal, .. } => nominal.unwrap_or(0.0),
            Self::Trace { delays, .. } => delays.iter().sum::<f64>() / delays.len().max(1) as f64,
        }
    }
}

/// Draws the delay of each command in send order (runtime side of [`DelayModel`]).
#[derive(Clone, Debug)]
pub struct DelaySampler {
    model: DelayModel,
    rng: SimRng,
}

impl DelaySampler {
    /// Sampler for a validated, [resolved](DelayModel::resolved) `model`; jitter draws come
    /// from the run's `seed`.
    pub fn new(model: &DelayModel, seed: u64) -> Self {
        Self {
            model: model.clone(),
            rng: SimRng::new(seed, stream::DELAY_JITTER),
        }
    }

    /// Delay of the command sent at `send_time`, s, never negative.
    pub fn delay_at(&mut self, send_time: f64) -> f64 {
        let d = match &self.model {
            DelayModel::Constant { value } => *value,
            DelayModel::Jitter {
                nominal,
                spread,
                distribution,
            } => {
                let nominal = nominal.unwrap_or(0.0);
                match distribution {
                    JitterDistribution::Uniform => {
                        nominal + spread * (2.0 * self.rng.uniform() - 1.0)
                    }
                    JitterDistribution::Gaussian => {
                        nominal + spread * self.rng.normal().clamp(-3.0, 3.0)
                    }
                }
            }
            DelayModel::Trace { times, delays } => interpolate_scalar(times, delays, send_time),
        };
        d.max(0.0)
    }
}

/// The commands in flight between controller and plant, and the one the plant applies now
/// (see the module header for the rule).
///
/// Pending commands are kept in send order with strictly increasing arrival times: when a
/// command is sent, every pending older command that would arrive at the same time or later
/// is dropped at once, since it could never be applied. The front is then always the next
/// command to take effect, so sending and delivering are O(1) amortised and, once the
/// capacity is reserved, never allocate.
#[derive(Clone, Debug)]
pub struct CommandChannel {
    pending: VecDeque<(f64, [f64; 3])>,
    current: [f64; 3],
}

impl CommandChannel {
    /// An empty channel applying `initial` until the first arrival, with room reserved for
    /// `capacity` commands in flight (`max_delay / T_s + 2` suffices).
    pub fn new(initial: [f64; 3], capacity: usize) -> Self {
        Self {
            pending: VecDeque::with_capacity(capacity.max(2)),
            current: initial,
        }
    }

    /// Sends `command`, which arrives at `arrival` (s).
    pub fn send(&mut self, arrival: f64, command: [f64; 3]) {
        while let Some(&(a, _)) = self.pending.back() {
            if a >= arrival - ARRIVAL_TOLERANCE {
                self.pending.pop_back();
            } else {
                break;
            }
        }
        self.pending.push_back((arrival, command));
    }

    /// Applies every command that has arrived by `t` (within [`ARRIVAL_TOLERANCE`]).
    pub fn deliver_until(&mut self, t: f64) {
        while let Some(&(a, u)) = self.pending.front() {
            if a <= t + ARRIVAL_TOLERANCE {
                self.current = u;
                self.pending.pop_front();
            } else {
                break;
            }
        }
    }

    /// Arrival time of the next command to take effect, if one is in flight.
    pub fn next_arrival(&self) -> Option<f64> {
        self.pending.front().map(|&(a, _)| a)
    }

    /// The command the plant applies now (body frame, m/s and rad/s).
    pub fn current(&self) -> [f64; 3] {
        self.current
    }

    /// Number of commands in flight.
    pub fn in_flight(&self) -> usize {
        self.pending.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TS: f64 = 0.005;

    /// Sends command `[k, 0, 0]` at every `k·T_s` through `model` and returns, for each step,
    /// the index of the command applied at the start of the step (−1 for the initial zero).
    fn applied_indices(model: &DelayModel, steps: usize, seed: u64) -> Vec<i64> {
        let mut sampler = DelaySampler::new(model, seed);
        let mut ch = CommandChannel::new([-1.0, 0.0, 0.0], 16);
        let mut out = Vec::new();
        for k in 0..steps {
            let t = k as f64 * TS;
            ch.send(t + sampler.delay_at(t), [k as f64, 0.0, 0.0]);
            ch.deliver_until(t);
            out.push(ch.current()[0] as i64);
        }
        out
    }

    #[test]
    fn constant_delay_is_a_shift_by_whole_samples() {
        let idx = applied_indices(&DelayModel::Constant { value: 0.1 }, 100, 0);
        for (k, &i) in idx.iter().enumerate() {
            let expected = k as i64 - 20;
            assert_eq!(i, expected.max(-1), "step {k}");
        }
        let zero = applied_indices(&DelayModel::Constant { value: 0.0 }, 10, 0);
        assert_eq!(zero, (0..10).collect::<Vec<i64>>());
    }

    #[test]
    fn fractional_constant_delay_arrives_between_samples() {
        let mut ch = CommandChannel::new([0.0; 3], 4);
        ch.send(0.0123, [1.0, 2.0, 3.0]);
        assert_eq!(ch.next_arrival(), Some(0.0123));
        ch.deliver_until(0.0122);
        assert_eq!(ch.current(), [0.0; 3]);
        ch.deliver_until(0.0123);
        assert_eq!(ch.current(), [1.0, 2.0, 3.0]);
        assert_eq!(ch.next_arrival(), None);
    }

    #[test]
    fn overtaken_commands_are_dropped_and_age_is_monotone() {
        let mut ch = CommandChannel::new([0.0; 3], 4);
        ch.send(0.30, [1.0, 0.0, 0.0]); // sent at 0.0 with 0.3 s
        ch.send(0.105, [2.0, 0.0, 0.0]); // sent at 0.005 with 0.1 s: overtakes the first
        assert_eq!(ch.in_flight(), 1);
        ch.deliver_until(0.2);
        assert_eq!(ch.current(), [2.0, 0.0, 0.0]);
        ch.deliver_until(1.0);
        assert_eq!(
            ch.current(),
            [2.0, 0.0, 0.0],
            "the stale command never applies"
        );
    }

    #[test]
    fn jitter_stays_within_bounds_and_is_seeded() {
        for distribution in [JitterDistribution::Uniform, JitterDistribution::Gaussian] {
            let model = DelayModel::Jitter {
                nominal: Some(0.02),
                spread: 0.01,
                distribution,
            };
            let mut s = DelaySampler::new(&model, 5);
            let draws: Vec<f64> = (0..5000).map(|k| s.delay_at(k as f64 * TS)).collect();
            let (lo, hi) = match distribution {
                JitterDistribution::Uniform => (0.01, 0.03),
                JitterDistribution::Gaussian => (0.0, 0.05),
            };
            assert!(draws.iter().all(|&d| (lo..=hi).contains(&d) && d >= 0.0));
            assert!(draws.iter().all(|&d| d <= model.max_delay()));
            let mean = draws.iter().sum::<f64>() / draws.len() as f64;
            assert!((mean - 0.02).abs() < 5e-4, "mean {mean}");
            let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / 5000.0;
            let expected_sd = match distribution {
                JitterDistribution::Uniform => 0.01 / 3f64.sqrt(),
                JitterDistribution::Gaussian => 0.01 * 0.986, // N(0,1) clipped at ±3
            };
            assert!(
                (var.sqrt() / expected_sd - 1.0).abs() < 0.05,
                "sd {}",
                var.sqrt()
            );
            let mut same = DelaySampler::new(&model, 5);
            let mut other = DelaySampler::new(&model, 6);
            let again: Vec<f64> = (0..5000).map(|k| same.delay_at(k as f64 * TS)).collect();
            let diff: Vec<f64> = (0..5000).map(|k| other.delay_at(k as f64 * TS)).collect();
            assert_eq!(draws, again);
            assert_ne!(draws, diff);
        }
        // A spread larger than the nominal value is clamped at zero, never negative.
        let wide = DelayModel::Jitter {
            nominal: Some(0.005),
            spread: 0.02,
            distribution: JitterDistribution::Uniform,
        };
        let mut s = DelaySampler::new(&wide, 1);
        let draws: Vec<f64> = (0..2000).map(|k| s.delay_at(k as f64 * TS)).collect();
        assert!(draws.iter().all(|&d| d >= 0.0));
        assert!(draws.contains(&0.0));
        // Jittered arrivals still apply commands in send order.
        let idx = applied_indices(&wide, 2000, 3);
        assert!(idx.windows(2).all(|w| w[1] >= w[0]));
    }

    #[test]
    fn trace_interpolates_and_holds_its_ends() {
        let model = DelayModel::Trace {
            times: vec![1.0, 2.0],
            delays: vec![0.1, 0.3],
        };
        model.validate("plant.delay").unwrap();
        let mut s = DelaySampler::new(&model, 0);
        assert_eq!(s.delay_at(0.0), 0.1);
        assert!((s.delay_at(1.5) - 0.2).abs() < 1e-15);
        assert_eq!(s.delay_at(9.0), 0.3);
        assert!((model.max_delay() - 0.3).abs() < 1e-15);
        // A growing delay holds the applied command (age grows), never goes back in time.
        let idx = applied_indices(&model, 600, 0);
        assert!(idx.windows(2).all(|w| w[1] >= w[0]));
        // t = 0.5 s: τ = 0.1 s held before the table, the command sent at 0.4 s applies.
        assert_eq!(idx[100], 80);
        // t = 2 s: the latest send time s with s + 0.1 + 0.2 (s − 1) ≤ 2 is s = 1.75 s.
        assert_eq!(idx[400], 350);
    }

    #[test]
    fn validation_names_fields() {
        let bad = DelayModel::Constant { value: -0.1 };
        assert_eq!(
            bad.validate("plant.delay").unwrap_err().field(),
            Some("plant.delay.value")
        );
        let bad = DelayModel::Jitter {
            nominal: Some(0.1),
            spread: f64::NAN,
            distribution: JitterDistribution::Gaussian,
        };
        assert_eq!(
            bad.validate("plant.delay").unwrap_err().field(),
            Some("plant.delay.spread")
        );
        let bad = DelayModel::Trace {
            times: vec![0.0, 1.0],
            delays: vec![0.1, -0.2],
        };
        assert_eq!(
            bad.validate("plant.delay").unwrap_err().field(),
            Some("plant.delay.delays[1]")
        );
    }
}
