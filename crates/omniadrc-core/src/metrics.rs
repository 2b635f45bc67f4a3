//! Streaming tracking metrics per axis (`docs/method.md` §7).
//!
//! For the error `e = ξ − ξ*` (ψ wrapped to `(−π, π]` by the caller, e.g. with
//! [`crate::angle::pose_error`]) and each axis `j ∈ {x, y, ψ}`:
//!
//! ```text
//! RMSE_j = sqrt( (1/n) Σ_k e_j,k² )         (the paper calls it MSE; the formula is RMSE)
//! IAE_j  = Σ_k |e_j,k| Δt_k                 (rectangle rule for ∫|e_j| dt)
//! peak_j = max_k |e_j,k|
//! ```
//!
//! Units: m for x and y, rad for ψ (IAE: m·s and rad·s). RMSE weighs every sample equally (the
//! runs are uniformly sampled); IAE uses the `dt` given with each sample. The metrics are not
//! part of the control loop, so they accumulate in f64 for accuracy over long runs. A
//! non-finite error makes all three metrics of its axis NaN, so a diverged run never looks good.
//! The paper does not state its horizon: always report [`TrackingMetrics::duration`] with them.

use crate::angle::Pose;

/// Streaming RMSE, IAE and peak absolute error per axis (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackingMetrics {
    samples: u64,
    duration: f64,
    sum_squares: [f64; 3],
    integral_abs: [f64; 3],
    peak: [f64; 3],
}

impl TrackingMetrics {
    /// Empty metrics.
    pub const fn new() -> Self {
        Self {
            samples: 0,
            duration: 0.0,
            sum_squares: [0.0; 3],
            integral_abs: [0.0; 3],
            peak: [0.0; 3],
        }
    }

    /// Adds one error sample `e = [e_x, e_y, e_ψ]` (m, m, rad; ψ already wrapped) that holds for
    /// `dt` seconds (the IAE weight, ≥ 0).
    pub fn update(&mut self, error: &Pose, dt: f32) {
        let dt = f64::from(dt);
        self.samples += 1;
        self.duration += dt;
        for j in 0..3 {
            let e = f64::from(error[j]);
            self.sum_squares[j] += e * e;
            self.integral_abs[j] += e.abs() * dt;
            // f64::max ignores NaN; propagate it explicitly.
            if e.is_nan() || self.peak[j].is_nan() {
                self.peak[j] = f64::NAN;
            } else {
                self.peak[j] = self.peak[j].max(e.abs());
            }
        }
    }

    /// `sqrt(mean e_j²)` per axis; NaN for every axis before the first sample.
    pub fn rmse(&self) -> [f64; 3] {
        if self.samples == 0 {
            return [f64::NAN; 3];
        }
        let n = self.samples as f64;
        self.sum_squares.map(|s| libm::sqrt(s / n))
    }

    /// `Σ |e_j| Δt` per axis (m·s, m·s, rad·s); 0 before the first sample.
    pub fn iae(&self) -> [f64; 3] {
        self.integral_abs
    }

    /// `max |e_j|` per axis (m, m, rad); 0 before the first sample.
    pub fn peak(&self) -> [f64; 3] {
        self.peak
    }

    /// Number of samples added.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Sum of the `dt` of all samples (s).
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// Forgets everything.
    pub fn reset(&mut self) {
        *self = Self::new();
    }
}

/// How an online delay estimate followed the plant's delay (`docs/delay-estimation.md`):
/// fed `(t, τ̂(t), τ(t))` once per step, it reports
///
/// * `final_s`: the last estimate τ̂, s;
/// * `converged_at_s`: the first time `t_c` after which `|τ̂ − τ| ≤ tolerance` at every
///   step up to the end (`None` if the last step is outside the tolerance);
/// * `max_error_s`: `max |τ̂ − τ|` over the steps flagged `steady` (the run's steady window;
///   NaN if none was, or if an estimate was not finite).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DelayTracking {
    tolerance: f64,
    last: f64,
    /// First time of the current run of in-tolerance steps.
    inside_since: Option<f64>,
    max_error: f64,
    steady_samples: u64,
}

impl DelayTracking {
    /// A tracker with the tolerance (s, ≥ 0; the issue's goal: two samples).
    pub const fn new(tolerance: f64) -> Self {
        Self {
            tolerance,
            last: f64::NAN,
            inside_since: None,
            max_error: 0.0,
            steady_samples: 0,
        }
    }

    /// One step at `t` (s) with the estimate and the true delay (s).
    pub fn update(&mut self, t: f64, estimate: f64, truth: f64, steady: bool) {
        let error = (estimate - truth).abs();
        self.last = estimate;
        if error <= self.tolerance {
            if self.inside_since.is_none() {
                self.inside_since = Some(t);
            }
        } else {
            self.inside_since = None;
        }
        if steady {
            self.steady_samples += 1;
            self.max_error = if error.is_nan() || self.max_error.is_nan() {
                f64::NAN
            } else {
                self.max_error.max(error)
            };
        }
    }

    /// The last estimate, s (NaN before the first step).
    pub fn final_estimate(&self) -> f64 {
        self.last
    }

    /// See the type's documentation.
    pub fn converged_at(&self) -> Option<f64> {
        self.inside_since
    }

    /// See the type's documentation.
    pub fn max_error(&self) -> f64 {
        if self.steady_samples == 0 {
            f64::NAN
        } else {
            self.max_error
        }
    }
}

/// The command effort: the RMS rate of change of a command series per axis,
///
/// ```text
/// effort_j = sqrt( (1/n) Σ ((U_j,k − U_j,k−1) / T_s)² )
/// ```
///
/// over the `n` pairs of consecutive steps `(k − 1, k)` fed (`docs/method.md` §7, "the
/// command effort"), and the same over the pairs whose later step is in the steady window.
/// Units: m/s² for x and y when `U` is in m/s, rad/s² for ψ. A step without a command (not
/// fed) breaks the series: the pairs on either side of it do not count, and no rate is taken
/// across it. Zero until a pair was fed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandEffort {
    /// The step and command of the last update.
    previous: Option<(u64, [f64; 3])>,
    sum_all: [f64; 3],
    sum_steady: [f64; 3],
    pairs: u64,
    steady_pairs: u64,
}

impl CommandEffort {
    /// No command yet.
    pub const fn new() -> Self {
        Self {
            previous: None,
            sum_all: [0.0; 3],
            sum_steady: [0.0; 3],
            pairs: 0,
            steady_pairs: 0,
        }
    }

    /// The command of step `step` (body frame; `sample_time` s after step `step − 1`);
    /// `steady`: whether the step is in the steady window. Steps must come in increasing
    /// order; a step that does not follow the previous one starts a new series.
    pub fn update(&mut self, step: u64, command: [f64; 3], sample_time: f64, steady: bool) {
        if let Some((previous_step, previous)) = self.previous {
            if previous_step.checked_add(1) == Some(step) {
                self.pairs += 1;
                if steady {
                    self.steady_pairs += 1;
                }
                for axis in 0..3 {
                    let rate = (command[axis] - previous[axis]) / sample_time;
                    self.sum_all[axis] += rate * rate;
                    if steady {
                        self.sum_steady[axis] += rate * rate;
                    }
                }
            }
        }
        self.previous = Some((step, command));
    }

    /// The effort over every pair fed, per axis (0 without a pair).
    pub fn rms(&self) -> [f64; 3] {
        rms_of(self.sum_all, self.pairs)
    }

    /// The effort over the steady window's pairs, per axis (0 without one).
    pub fn rms_steady(&self) -> [f64; 3] {
        rms_of(self.sum_steady, self.steady_pairs)
    }

    /// The pairs of consecutive steps fed: (all, in the steady window).
    pub fn pairs(&self) -> (u64, u64) {
        (self.pairs, self.steady_pairs)
    }
}

fn rms_of(sum: [f64; 3], n: u64) -> [f64; 3] {
    sum.map(|v| if n > 0 { libm::sqrt(v / n as f64) } else { 0.0 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    #[test]
    fn command_effort_by_hand() {
        // A command alternating 0, 0.01 m/s every T_s = 5 ms: a rate of 2 m/s² at each pair.
        let mut e = CommandEffort::new();
        assert_eq!(e.rms(), [0.0; 3]);
        for k in 0..10u64 {
            let x = if k % 2 == 0 { 0.0 } else { 0.01 };
            e.update(k, [x, 0.0, -2.0 * x], 0.005, k >= 6);
        }
        for (got, want) in [
            (e.rms(), [2.0, 0.0, 4.0]),
            (e.rms_steady(), [2.0, 0.0, 4.0]),
        ] {
            for a in 0..3 {
                assert!((got[a] - want[a]).abs() < 1e-12, "{got:?}");
            }
        }
        // 9 pairs, 4 of them steady (later step 6..9); a ramp in the steady part only.
        let mut r = CommandEffort::new();
        for k in 0..10u64 {
            let x = if k >= 6 { 0.001 * (k - 5) as f64 } else { 0.0 };
            r.update(k, [x, 0.0, 0.0], 0.01, k >= 6);
        }
        // 4 pairs at 0.1 m/s² (steps 6..9), 5 at 0 (steps 1..5).
        assert!((r.rms_steady()[0] - 0.1).abs() < 1e-12);
        assert!((r.rms()[0] - libm::sqrt(4.0 * 0.01 / 9.0)).abs() < 1e-12);
        // A missing step: (3, 5) is not a pair; (5, 6) is.
        let mut g = CommandEffort::new();
        g.update(3, [0.0; 3], 0.1, false);
        g.update(5, [1.0, 0.0, 0.0], 0.1, false);
        assert_eq!(g.rms(), [0.0; 3]);
        assert_eq!(g.pairs(), (0, 0));
        g.update(6, [1.1, 0.0, 0.0], 0.1, false);
        assert!((g.rms()[0] - 1.0).abs() < 1e-12);
        assert_eq!(g.rms_steady(), [0.0; 3]);
        assert_eq!(g.pairs(), (1, 0));
    }

    #[test]
    fn empty() {
        let m = TrackingMetrics::new();
        assert!(m.rmse().iter().all(|v| v.is_nan()));
        assert_eq!(m.iae(), [0.0; 3]);
        assert_eq!(m.peak(), [0.0; 3]);
        assert_eq!(m.samples(), 0);
    }

    #[test]
    fn small_example_by_hand() {
        let mut m = TrackingMetrics::new();
        m.update(&Vector3::new(3.0, 0.0, -1.0), 0.5);
        m.update(&Vector3::new(-4.0, 0.0, 1.0), 0.5);
        let r = m.rmse();
        assert!((r[0] - (12.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(r[1], 0.0);
        assert!((r[2] - 1.0).abs() < 1e-12);
        assert_eq!(m.iae(), [3.5, 0.0, 1.0]);
        assert_eq!(m.peak(), [4.0, 0.0, 1.0]);
        assert_eq!(m.duration(), 1.0);
        m.update(&Vector3::new(f32::NAN, 0.0, 0.0), 0.5);
        assert!(m.rmse()[0].is_nan() && m.iae()[0].is_nan() && m.peak()[0].is_nan());
        assert_eq!(m.peak()[2], 1.0);
        m.reset();
        assert_eq!(m.samples(), 0);
    }

    proptest! {
        #[test]
        fn matches_direct_computation(
            errs in proptest::collection::vec((-2.0f32..2.0, -2.0f32..2.0, -3.0f32..3.0), 1..300),
            dt in 0.001f32..0.1,
        ) {
            let mut m = TrackingMetrics::new();
            for (a, b, c) in &errs {
                m.update(&Vector3::new(*a, *b, *c), dt);
            }
            let n = errs.len() as f64;
            for j in 0..3 {
                let col: Vec<f64> = errs.iter().map(|e| f64::from([e.0, e.1, e.2][j])).collect();
                let rmse = (col.iter().map(|v| v * v).sum::<f64>() / n).sqrt();
                let iae: f64 = col.iter().map(|v| v.abs() * f64::from(dt)).sum();
                let peak = col.iter().fold(0.0f64, |p, v| p.max(v.abs()));
                prop_assert!((m.rmse()[j] - rmse).abs() < 1e-9);
                prop_assert!((m.iae()[j] - iae).abs() < 1e-9);
                prop_assert_eq!(m.peak()[j], peak);
            }
            prop_assert_eq!(m.samples(), errs.len() as u64);
            prop_assert!((m.duration() - n * f64::from(dt)).abs() < 1e-9);
        }
    }

    #[test]
    fn delay_tracking_reports_the_last_entry_into_the_tolerance() {
        let mut d = DelayTracking::new(0.01);
        // 0.25 → 0.5 by 0.05 per step, then one excursion at t = 8, then inside.
        let estimates = [
            0.25, 0.3, 0.35, 0.4, 0.45, 0.495, 0.5, 0.5, 0.52, 0.505, 0.5,
        ];
        for (k, e) in estimates.iter().enumerate() {
            d.update(k as f64, *e, 0.5, k >= 6);
        }
        assert_eq!(d.converged_at(), Some(9.0));
        assert!((d.max_error() - 0.02).abs() < 1e-12);
        assert_eq!(d.final_estimate(), 0.5);
        d.update(11.0, 0.6, 0.5, false);
        assert_eq!(d.converged_at(), None);
        assert!(DelayTracking::new(0.01).max_error().is_nan());
    }
}
