//! Identification of a disturbance's dominant oscillation from a recorded series.
//!
//! The oscillator model of the predictor (`[predictor] oscillator = ω`, docs/method.md §4)
//! predicts a periodic disturbance by a rotation, and it only pays off when `ω` is close to the
//! disturbance's own frequency: on `lab-disturbed` at τ = 0.5 s a model 3.5 % off costs 3–4 %
//! of the steady error, 5 % off about 8 % (docs/method.md §7). A random search over a factor-3
//! range rarely lands that close, so `omniadrc tune` starts its search from the frequency this
//! module finds in a run's disturbance *estimate* (the series a board's telemetry carries
//! too), not from the scenario's rough `predictor.disturbance_frequency`.
//!
//! The fit: for each signal `y_j(t)` (one per axis), the least-squares model
//!
//! ```text
//! y_j(t) ≈ a_j + b_j (t − t̄) + c_j cos ω t + s_j sin ω t
//! ```
//!
//! and `ω` (rad/s) minimises the residual summed over the signals, searched on a geometric grid
//! of [`GRID_POINTS`] frequencies over `[lo, hi]` and refined by golden-section search between
//! the grid neighbours of the best point. The line takes the constant and the slow drift (a
//! random walk's wander over the record) that would otherwise leak into the lowest
//! frequencies. The answer is `None`, not a guess, when the best frequency is an end of the
//! range (no peak inside it), when the peak does not stand out (it explains less than
//! [`MIN_PROMINENCE`] times what any frequency outside its neighbourhood explains: white
//! noise's flat spectrum has no such peak, and two oscillations of a size have no dominant
//! one), or when it explains less than [`MIN_EXPLAINED_FRACTION`] of what the line leaves. A
//! random walk's broad low-frequency spectrum has chance bumps that stand out by 2–3 × but
//! explain a few per cent; an oscillation that small is of no use to the predictor either.

use nalgebra::{Matrix4, Vector4};

use crate::error::SimError;

/// Frequencies of the coarse search, geometric over `[lo, hi]`: over a factor 9 a spacing of
/// 0.55 %, against a peak width (the resolution `2π / T`) of 0.063 rad/s, 21 % at 0.3 rad/s,
/// for a 100 s record, so the peak is bracketed by grid points and the golden-section search
/// finds its bottom.
pub const GRID_POINTS: usize = 400;
/// The least share of the line fit's residual that the oscillation must explain for a
/// frequency to be reported (dimensionless, 0–1).
pub const MIN_EXPLAINED_FRACTION: f64 = 0.2;
/// The least prominence of the peak (module doc; dimensionless): the oscillation must explain
/// at least this many times what any frequency outside its neighbourhood explains.
pub const MIN_PROMINENCE: f64 = 2.0;
/// The fewest periods of an oscillation the record must hold for it to be identified: the
/// search range starts at `MIN_PERIODS · 2π / span` (slower "oscillations" are a random walk's
/// excursions as often as not).
pub const MIN_PERIODS: f64 = 3.0;
/// The golden-section refinement stops at this relative width of the bracket.
const REFINE_TOLERANCE: f64 = 1e-6;

/// A disturbance oscillation found in a series.
#[derive(Clone, Debug, PartialEq)]
pub struct Oscillation {
    /// The frequency `ω`, rad/s.
    pub frequency: f64,
    /// The oscillation's amplitude `√(c_j² + s_j²)` per signal, in the signal's unit.
    pub amplitude: Vec<f64>,
    /// The share of the line fit's residual (summed over the signals) that the oscillation
    /// explains, 0–1.
    pub explained: f64,
    /// What the oscillation explains over the most that any frequency more than two
    /// resolution cells (`2π / span`) away explains (≥ [`MIN_PROMINENCE`]; infinite when the
    /// range holds no such frequency).
    pub prominence: f64,
}

/// The line fit, computed once, and the sums that do not depend on `ω`.
struct Fit<'a> {
    /// Times relative to their mean, s.
    t: Vec<f64>,
    /// The signals as given (the line is re-fitted with the oscillation at each `ω`).
    signals: &'a [&'a [f64]],
    /// Number of samples, and Σ (t − t̄)² (s²): the line's normal equations, diagonal after
    /// centring.
    n: f64,
    sum_tt: f64,
    /// Σ y_j and Σ (t − t̄) y_j per signal.
    sum_y: Vec<f64>,
    sum_ty: Vec<f64>,
    /// Σ y_j² summed over the signals.
    sum_yy: f64,
    /// The residual of the line fit summed over the signals.
    line_residual: f64,
}

impl<'a> Fit<'a> {
    fn new(t: &[f64], signals: &'a [&'a [f64]]) -> Self {
        let n = t.len() as f64;
        let t_mean = t.iter().sum::<f64>() / n;
        let t: Vec<f64> = t.iter().map(|ti| ti - t_mean).collect();
        let sum_tt: f64 = t.iter().map(|ti| ti * ti).sum();
        let mut sum_y = Vec::new();
        let mut sum_ty = Vec::new();
        let mut sum_yy = 0.0;
        let mut line_residual = 0.0;
        for y in signals {
            let sy: f64 = y.iter().sum();
            let sty: f64 = t.iter().zip(y.iter()).map(|(ti, yi)| ti * yi).sum();
            let syy: f64 = y.iter().map(|yi| yi * yi).sum();
            // Centred times: the line's normal equations are diagonal.
            line_residual += syy - sy * sy / n - sty * sty / sum_tt;
            sum_yy += syy;
            sum_y.push(sy);
            sum_ty.push(sty);
        }
        Self {
            t,
            signals,
            n,
            sum_tt,
            sum_y,
            sum_ty,
            sum_yy,
            line_residual,
        }
    }

    /// The residual of the line-plus-oscillation fit at `omega`, summed over the signals, and
    /// the oscillation's amplitude per signal (`None` when the regressors are degenerate).
    fn residual(&self, omega: f64) -> Option<(f64, Vec<f64>)> {
        let k = self.signals.len();
        // Σ of cos, sin, t cos, t sin, cos², sin cos, sin², and Σ y cos, Σ y sin per signal.
        let mut g = [0.0f64; 7];
        let mut yc = vec![0.0f64; k];
        let mut ys = vec![0.0f64; k];
        for (i, &ti) in self.t.iter().enumerate() {
            let (s, c) = (omega * ti).sin_cos();
            g[0] += c;
            g[1] += s;
            g[2] += ti * c;
            g[3] += ti * s;
            g[4] += c * c;
            g[5] += s * c;
            g[6] += s * s;
            for j in 0..k {
                let yi = self.signals[j][i];
                yc[j] += yi * c;
                ys[j] += yi * s;
            }
        }
        let gram = Matrix4::new(
            self.n,
            0.0,
            g[0],
            g[1], //
            0.0,
            self.sum_tt,
            g[2],
            g[3], //
            g[0],
            g[2],
            g[4],
            g[5], //
            g[1],
            g[3],
            g[5],
            g[6],
        );
        let chol = gram.cholesky()?;
        let mut explained = 0.0;
        let mut amplitude = Vec::with_capacity(k);
        for j in 0..k {
            let rhs = Vector4::new(self.sum_y[j], self.sum_ty[j], yc[j], ys[j]);
            let coef = chol.solve(&rhs);
            explained += rhs.dot(&coef);
            amplitude.push(coef[2].hypot(coef[3]));
        }
        Some((self.sum_yy - explained, amplitude))
    }
}

/// The dominant oscillation of `signals` (each sampled at the times `t`, s) with a frequency in
/// `[lo, hi]` rad/s, or `None` when there is none (module doc: no peak inside the range, one
/// that does not stand out, or one explaining less than [`MIN_EXPLAINED_FRACTION`]).
///
/// The search starts at `max(lo, MIN_PERIODS · 2π / span)` ([`MIN_PERIODS`]).
///
/// Errors (naming the argument): fewer than 8 samples, a record too short to hold
/// [`MIN_PERIODS`] periods of any frequency up to `hi`, a signal whose length differs from
/// `t`'s, no signal, a non-finite value, times not increasing, `lo` not positive, `hi` not
/// above `lo`, or a range whose top reaches the Nyquist frequency of the samples.
pub fn identify_oscillation(
    t: &[f64],
    signals: &[&[f64]],
    lo: f64,
    hi: f64,
) -> Result<Option<Oscillation>, SimError> {
    if t.len() < 8 {
        return Err(SimError::invalid(
            "t",
            format!("needs at least 8 samples, got {}", t.len()),
        ));
    }
    if signals.is_empty() {
        return Err(SimError::invalid("signals", "needs at least one signal"));
    }
    for (j, y) in signals.iter().enumerate() {
        if y.len() != t.len() {
            return Err(SimError::invalid(
                format!("signals[{j}]"),
                format!("has {} samples, t has {}", y.len(), t.len()),
            ));
        }
        if let Some(i) = y.iter().position(|v| !v.is_finite()) {
            return Err(SimError::invalid(
                format!("signals[{j}]"),
                format!("sample {i} is not finite ({})", y[i]),
            ));
        }
    }
    if let Some(i) = t.iter().position(|v| !v.is_finite()) {
        return Err(SimError::invalid("t", format!("sample {i} is not finite")));
    }
    if let Some(i) = t.windows(2).position(|w| w[1] <= w[0]) {
        return Err(SimError::invalid(
            "t",
            format!("must increase, but t[{}] <= t[{i}]", i + 1),
        ));
    }
    if !(lo.is_finite() && lo > 0.0) {
        return Err(SimError::invalid(
            "lo",
            format!("must be a positive frequency in rad/s, got {lo}"),
        ));
    }
    if !(hi.is_finite() && hi > lo) {
        return Err(SimError::invalid(
            "hi",
            format!("must be a finite frequency above lo = {lo} rad/s, got {hi}"),
        ));
    }
    let span = t[t.len() - 1] - t[0];
    let nyquist = core::f64::consts::PI * (t.len() - 1) as f64 / span;
    if hi >= nyquist {
        return Err(SimError::invalid(
            "hi",
            format!("must be below the samples' Nyquist frequency {nyquist:.6} rad/s, got {hi}"),
        ));
    }

    // Fewer than MIN_PERIODS periods over the record cannot be told from a random walk's
    // excursion: the search starts above them.
    let slowest = MIN_PERIODS * 2.0 * core::f64::consts::PI / span;
    if slowest >= hi {
        return Err(SimError::invalid(
            "t",
            format!(
                "a record of {span} s holds fewer than {MIN_PERIODS} periods of every frequency \
                 up to hi = {hi} rad/s (it needs at least {:.3} s)",
                MIN_PERIODS * 2.0 * core::f64::consts::PI / hi
            ),
        ));
    }
    let lo = lo.max(slowest);
    let fit = Fit::new(t, signals);
    let grid: Vec<f64> = (0..GRID_POINTS)
        .map(|i| lo * (hi / lo).powf(i as f64 / (GRID_POINTS - 1) as f64))
        .collect();
    let cost = |w: f64| fit.residual(w).map_or(f64::INFINITY, |r| r.0);
    let costs: Vec<f64> = grid.iter().map(|&w| cost(w)).collect();
    let best = costs
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .unwrap_or(0);
    if best == 0 || best == GRID_POINTS - 1 || !costs[best].is_finite() {
        return Ok(None);
    }
    // The peak must stand out: what the best frequency explains against the most that any
    // frequency outside its neighbourhood (two resolution cells 2π / span either side)
    // explains. A random walk's broad low-frequency spectrum has no such peak.
    let share = |c: f64| (fit.line_residual - c).max(0.0);
    let cell = 2.0 * core::f64::consts::PI / span;
    let rival = grid
        .iter()
        .zip(&costs)
        .filter(|(w, _)| (**w - grid[best]).abs() > 2.0 * cell)
        .map(|(_, &c)| share(c))
        .fold(0.0, f64::max);
    let prominence = if rival > 0.0 {
        share(costs[best]) / rival
    } else {
        f64::INFINITY
    };
    if prominence < MIN_PROMINENCE {
        return Ok(None);
    }
    // Golden-section search on the bracket [grid[best − 1], grid[best + 1]].
    let golden = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (grid[best - 1], grid[best + 1]);
    let mut x1 = b - golden * (b - a);
    let mut x2 = a + golden * (b - a);
    let (mut f1, mut f2) = (cost(x1), cost(x2));
    while (b - a) > REFINE_TOLERANCE * grid[best] {
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - golden * (b - a);
            f1 = cost(x1);
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + golden * (b - a);
            f2 = cost(x2);
        }
    }
    let frequency = 0.5 * (a + b);
    let Some((residual, amplitude)) = fit.residual(frequency) else {
        return Ok(None);
    };
    let explained = if fit.line_residual > 0.0 {
        ((fit.line_residual - residual) / fit.line_residual).clamp(0.0, 1.0)
    } else {
        0.0
    };
    if explained < MIN_EXPLAINED_FRACTION {
        return Ok(None);
    }
    Ok(Some(Oscillation {
        frequency,
        amplitude,
        explained,
        prominence,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SimRng;

    /// 90 s at 200 Hz: a constant, a drift, a sinusoid of `omega` (amplitude 0.03) and white
    /// noise of standard deviation `noise`, on two signals with different phases.
    fn record(omega: f64, amplitude: f64, noise: f64, seed: u64) -> (Vec<f64>, [Vec<f64>; 2]) {
        let mut rng = SimRng::new(seed, 0);
        let t: Vec<f64> = (0..18_000).map(|i| 10.0 + i as f64 * 0.005).collect();
        let mut walk = [0.0f64; 2];
        let mut signals = [Vec::new(), Vec::new()];
        for &ti in &t {
            for (j, y) in signals.iter_mut().enumerate() {
                walk[j] += 0.003 * 0.005f64.sqrt() * rng.normal();
                let phase = j as f64 * 1.3;
                y.push(
                    0.02 - 0.01 * j as f64
                        + walk[j]
                        + amplitude * (omega * ti + phase).sin()
                        + noise * rng.normal(),
                );
            }
        }
        (t, signals)
    }

    #[test]
    fn finds_the_frequency_of_a_sinusoid_under_a_walk_and_noise() {
        for (seed, omega, tolerance) in [(1, 0.314159, 0.01), (2, 0.5, 0.01), (3, 0.25, 0.02)] {
            let (t, [x, y]) = record(omega, 0.03, 0.005, seed);
            let found = identify_oscillation(&t, &[&x, &y], 0.1, 0.9)
                .unwrap()
                .expect("an oscillation");
            assert!(
                (found.frequency / omega - 1.0).abs() < tolerance,
                "{} against {omega}",
                found.frequency
            );
            for a in &found.amplitude {
                assert!((a / 0.03 - 1.0).abs() < 0.15, "amplitude {a}");
            }
            assert!(found.explained > 0.5, "{}", found.explained);
            assert!(found.prominence >= MIN_PROMINENCE);
        }
    }

    #[test]
    fn uneven_times_and_a_gap_are_fitted_at_the_times_given() {
        // Telemetry loses samples: 20 s, a 30 s gap, 40 s, and the sinusoid's phase such that
        // the sums over the record do not cancel by symmetry. No noise: the fit is exact.
        let omega = 0.4;
        let t: Vec<f64> = (0..4000)
            .map(|i| i as f64 * 0.005)
            .chain((0..8000).map(|i| 50.0 + i as f64 * 0.005))
            .collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&ti| 0.01 + 0.002 * ti + 0.03 * (omega * ti + 0.3).sin())
            .collect();
        let z: Vec<f64> = t.iter().map(|&ti| 0.02 * (omega * ti).cos()).collect();
        let found = identify_oscillation(&t, &[&y, &z], 0.2, 2.0)
            .unwrap()
            .expect("an oscillation");
        assert!(
            (found.frequency / omega - 1.0).abs() < 1e-5,
            "{}",
            found.frequency
        );
        assert!(
            (found.amplitude[0] - 0.03).abs() < 1e-6,
            "{:?}",
            found.amplitude
        );
        assert!(
            (found.amplitude[1] - 0.02).abs() < 1e-6,
            "{:?}",
            found.amplitude
        );
        assert!(found.explained > 0.999_999, "{}", found.explained);
    }

    /// 90 s at 200 Hz of `Σ a_i sin(ω_i t + i)` plus white noise of standard deviation
    /// `noise`.
    fn tones(parts: &[(f64, f64)], noise: f64) -> (Vec<f64>, Vec<f64>) {
        let mut rng = SimRng::new(7, 0);
        let t: Vec<f64> = (0..18_000).map(|i| i as f64 * 0.005).collect();
        let y = t
            .iter()
            .map(|&ti| {
                parts
                    .iter()
                    .enumerate()
                    .map(|(i, (w, a))| a * (w * ti + i as f64).sin())
                    .sum::<f64>()
                    + noise * rng.normal()
            })
            .collect();
        (t, y)
    }

    #[test]
    fn two_oscillations_of_a_size_have_no_dominant_one() {
        let (t, y) = tones(&[(0.3, 0.03), (0.6, 0.03)], 0.0);
        assert_eq!(identify_oscillation(&t, &[&y], 0.1, 0.9).unwrap(), None);
        // Twice the amplitude explains four times as much: that one dominates.
        let (t, y) = tones(&[(0.3, 0.03), (0.6, 0.06)], 0.0);
        let found = identify_oscillation(&t, &[&y], 0.1, 0.9).unwrap().unwrap();
        assert!(
            (found.frequency / 0.6 - 1.0).abs() < 0.01,
            "{}",
            found.frequency
        );
        assert!(
            (3.0..5.0).contains(&found.prominence),
            "{}",
            found.prominence
        );
    }

    #[test]
    fn white_noise_has_no_peak_and_a_tone_must_be_a_fifth_of_the_record() {
        let (t, y) = tones(&[], 0.05);
        assert_eq!(identify_oscillation(&t, &[&y], 0.1, 0.9).unwrap(), None);
        // 1 cm/s under 5 cm/s of noise is 2 % of the record: not reported. 3 cm/s under
        // 4 cm/s is 22 %: reported, and it stands out by far.
        let (t, y) = tones(&[(0.45, 0.01)], 0.05);
        assert_eq!(identify_oscillation(&t, &[&y], 0.1, 0.9).unwrap(), None);
        let (t, y) = tones(&[(0.45, 0.03)], 0.04);
        let found = identify_oscillation(&t, &[&y], 0.1, 0.9).unwrap().unwrap();
        assert!(
            (found.frequency / 0.45 - 1.0).abs() < 0.01,
            "{}",
            found.frequency
        );
        assert!((0.2..0.3).contains(&found.explained), "{}", found.explained);
        assert!(found.prominence > 20.0, "{}", found.prominence);
    }

    #[test]
    fn a_peak_at_the_end_of_the_range_is_not_reported() {
        // 0.92 rad/s lies just above the range: its peak's flank reaches in, highest at 0.9.
        let (t, y) = tones(&[(0.92, 0.03)], 0.0);
        assert_eq!(identify_oscillation(&t, &[&y], 0.1, 0.9).unwrap(), None);
        assert!(identify_oscillation(&t, &[&y], 0.1, 0.95)
            .unwrap()
            .is_some());
    }

    #[test]
    fn the_range_may_reach_just_below_the_nyquist_frequency() {
        // 200 Hz: π / 0.005 s = 628.3 rad/s.
        let (t, y) = tones(&[(0.3, 0.03)], 0.0);
        assert!(identify_oscillation(&t, &[&y], 0.1, 620.0).is_ok());
        let e = identify_oscillation(&t, &[&y], 0.1, 630.0).unwrap_err();
        assert_eq!(e.field(), Some("hi"));
        // Seven samples are too few however long they span; eight are enough to be read.
        let sparse: Vec<f64> = (0..8).map(|i| i as f64 * 100.0).collect();
        let flat = [0.0; 8];
        // (700 s: three periods from 0.0269 rad/s, the Nyquist frequency 0.0314 rad/s.)
        let e = identify_oscillation(&sparse[..7], &[&flat[..7]], 0.001, 0.03).unwrap_err();
        assert!(e.to_string().contains("at least 8 samples, got 7"), "{e}");
        assert!(identify_oscillation(&sparse, &[&flat], 0.001, 0.03).is_ok());
    }

    #[test]
    fn a_record_without_an_oscillation_gives_none() {
        for seed in 1..6 {
            let (t, [x, y]) = record(0.3, 0.0, 0.005, seed);
            assert_eq!(identify_oscillation(&t, &[&x, &y], 0.1, 0.9).unwrap(), None);
        }
    }

    #[test]
    fn an_oscillation_outside_the_range_gives_none() {
        let (t, [x, y]) = record(2.0, 0.03, 0.0, 1);
        assert_eq!(identify_oscillation(&t, &[&x, &y], 0.1, 0.9).unwrap(), None);
    }

    #[test]
    fn bad_input_is_refused_naming_the_argument() {
        let (t, [x, y]) = record(0.3, 0.03, 0.0, 1);
        let field =
            |r: Result<Option<Oscillation>, SimError>| r.unwrap_err().field().unwrap().to_string();
        assert_eq!(
            field(identify_oscillation(&t[..4], &[&x[..4]], 0.1, 0.9)),
            "t"
        );
        assert_eq!(field(identify_oscillation(&t, &[], 0.1, 0.9)), "signals");
        assert_eq!(
            field(identify_oscillation(&t, &[&x, &y[1..]], 0.1, 0.9)),
            "signals[1]"
        );
        let mut bad = x.clone();
        bad[7] = f64::NAN;
        assert_eq!(
            field(identify_oscillation(&t, &[&bad], 0.1, 0.9)),
            "signals[0]"
        );
        let mut back = t.clone();
        back[9] = back[8];
        assert_eq!(field(identify_oscillation(&back, &[&x], 0.1, 0.9)), "t");
        assert_eq!(field(identify_oscillation(&t, &[&x], 0.0, 0.9)), "lo");
        assert_eq!(field(identify_oscillation(&t, &[&x], 0.5, 0.5)), "hi");
        assert_eq!(field(identify_oscillation(&t, &[&x], 0.5, 1000.0)), "hi");
        // 10 s hold fewer than three periods of anything up to 0.9 rad/s.
        assert_eq!(
            field(identify_oscillation(&t[..2000], &[&x[..2000]], 0.1, 0.9)),
            "t"
        );
    }
}
