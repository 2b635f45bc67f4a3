//! The automatic predictor design: how many Taylor terms q and which low-pass ω_f on the
//! higher-derivative terms ([`PredictorSettings`]), chosen per axis from the delay τ, the sample
//! time T_s, the observer design, the tracking gain, the measurement noise and the delay
//! mismatch to tolerate. Configuration time only (f64, no heap, fixed frequency grid of about
//! 30 KB on the stack: a host-side computation, not for the board).
//!
//! # The linear model behind the rule (one axis, heading held)
//!
//! With the ESO polynomial `D(s) = s^(p+1) + l_ξ s^p + l_0 s^(p−1) + … + l_(p−1)` the estimate
//! of the extended state `i` responds to the total disturbance `f` that the observer sees in
//! `ξ̇` (the external one plus any input the model gets wrong) and to the measurement noise `n`
//! as
//!
//! ```text
//! ρ̂i = T_i(s) (f + s n),   T_i(s) = s^i (l_i s^(p−1−i) + … + l_(p−1)) / D(s),   T_0(0) = 1
//! ```
//!
//! so the prediction is `F̂(t+τ) = H(s) (f + s n)` with the predictor's transfer function
//!
//! ```text
//! H(s) = LP_0(s) (T_0(s) + LP_f(s) Σ_(i=1)^(q−1) c_i T_i(s)),   LP_w(s) = (ω / (s + ω))²  (or 1)
//! ```
//!
//! with the predictor's lead coefficients `c_i` ([`lead_coefficients`]: `H = e^(sτ) + O(s^q)`
//! at low frequency, both filters' lags predicted away)
//!
//! (the ideal predictor would be `e^(sτ)`). The command subtracts `F̂` and the plant integrates
//! it, so in the closed tracking loop (effective gain `k' = k e^(−kτ)`, sensitivity
//! `S(s) = s / (s + k' e^(−sτ))`) the position error has three parts:
//!
//! * **noise**: `S(s) H(s) n`. White noise of standard deviation σ_n per sample has the
//!   two-sided density `σ_n² T_s`, so its variance is `σ_n² (T_s/π) ∫_0^(π/T_s) |S H|² dω`.
//!   The terms `τ^i/i! T_i` peak at the observer's fast poles with a gain of about
//!   `(τ p_d)^i / i!`: this is what makes p = 5 worse than p = 3 at τ ≥ 0.3 s, and what the
//!   filter and the truncation remove;
//! * **prediction error of a slow disturbance**: a sinusoid of amplitude `A_r` at `ω_r` (the
//!   part that the derivative terms can predict) leaves
//!   `(A_r²/2) |S (1 − e^(−jω_r τ) H) / (jω_r)|²`;
//! * **random walk** (white-noise rate of intensity σ_w², which nothing can predict beyond its
//!   current value): `(σ_w²/π) ∫ |S (1 − e^(−jωτ) H)|² / ω⁴ dω`.
//!
//! # Robustness to a delay mismatch (the check of the small-gain argument)
//!
//! If the plant's delay is `τ + δ` while the observer is fed `U(t − τ)`, the model error
//! `m = (e^(−s(τ+δ)) − e^(−sτ)) U` enters the observer as a disturbance. It reaches the command
//! through the prediction (`−H m`) **and** through the pose estimate used by the tracking term
//! (`ξ̂ = ξ − E m` with `E(s) = s^p / D(s)`, so `+k' E m`), and the plant's own loop closes
//! around it. The exact characteristic equation of this linear loop is
//!
//! ```text
//! 1 + k' e^(−s(τ+δ)) / s + (H(s) − k' E(s)) e^(−sτ) (e^(−sδ) − 1) = 0
//! ```
//!
//! The nominal part `1 + k' e^(−s(τ+δ))/s` has no right-half-plane zero (`k'(τ+δ) < π/2`), so
//! by the small-gain theorem the loop is stable if, at every ω,
//!
//! ```text
//! |H(jω) − k' E(jω)| · |1 − e^(−jωδ)|  <  |1 + k' e^(−jω(τ+δ)) / (jω)|
//! ```
//!
//! This refines the first reading of the mechanism (`|H| · |1 − e^(−jωδ)| < 1`) in two ways:
//! the tracking term adds `−k'E` (small for small `k'`, but not zero), and the right-hand side
//! is the return difference of the tracking loop, which dips below 1 near its crossover
//! (`ω ≈ k'`) and grows above it at low frequency. The condition is sufficient, not necessary;
//! saturation, jitter and the heading's rotation are outside it. Since `|1 − e^(−jωδ)| ≤ 2`,
//! a design with `|H − k'E| < |1 + …|/2` everywhere tolerates any constant mismatch. The
//! factor `|1 − e^(−jωδ)| ≈ ωδ` is small only below `1/δ`, while the paper's series has a gain
//! of about `(τ p_d)^i / i!` near the fast poles `p_d`: this is why a one-sample error (δ = T_s)
//! already breaks its p = 5 design at τ = 0.2–0.5 s.
//!
//! # The rule
//!
//! The condition above is sufficient only (it ignores phase), so admissibility is decided by
//! the exact test on the same linear loop instead: `L(s)` has
//! one pole, at `s = 0`, and the loop is stable when the phase of `1 + L(jω)` rises by exactly
//! π/2 from ω → 0 (where `L ≈ k'/(jω)`) to the Nyquist frequency ([`is_stable`]).
//!
//! For each axis, the candidates are `q ∈ 1..=p` with a low-pass on the derivative terms
//! `ω_f` and an outer low-pass `ω_0`, each on the grid `{none} ∪ {0.25 · 2^(k/2)}` rad/s
//! (k = 0 … 14, 0.25 … 32 rad/s), the two together included (both lags predicted away, see
//! [`PredictorSettings`]). Each is scored by the predicted position variance
//! `J = noise + sinusoid + random walk` above, and checked for stability with the mismatch
//! path scaled by the gain margin [`PredictorDesignInputs::margin`] at the plant delays
//! `τ ± T_s` (one sample: the link's jitter), `τ (1 ± m/2)` and `τ (1 ± m)`
//! (m = [`PredictorDesignInputs::mismatch`]), in that order. The candidate that stays stable
//! for the most of these cases (counted up to the first failure) wins, ties broken by the
//! least `J`. Frequencies are on a logarithmic grid of [`GRID_POINTS`] points from 0.01 rad/s
//! to `π/T_s`, refined between points so that no delay's phase moves more than 0.3 rad a step.
//!
//! Why these knobs: the truncation alone cannot keep the derivative terms that predict a slow
//! disturbance while removing their noise; the derivative filter alone cannot keep the loop
//! stable under a large mismatch, which needs the whole disturbance path slow against
//! `1/(mτ)`: that is the outer filter. The two are needed together when the observer's
//! estimates are fast: with `ω_n = 2`, `p_d = 20`, p = 5 has four poles at 20 rad/s, its
//! `|T_1|` peaks at 25 near 20 rad/s (3.6 for p = 3) and `|T_0|` at 1.7 (1.2). One outer
//! filter slow enough for both peaks (2 rad/s at τ = 0.2 s) lags the slow disturbance by
//! 1 s; a derivative filter on the `T_1` peak plus a faster outer filter on the `T_0` peak,
//! both lags predicted away, keeps a third term instead. That is what keeps p = 5 within
//! 1.2 × p = 3 on `lab-disturbed` (docs/method.md §4). `q = 1` without filter (the plain ESO
//! estimate) is always a candidate. The price of robustness to a large mismatch is matched
//! accuracy: with `mismatch = 0` the rule keeps more of the series.

use crate::observer::{ObserverDesign, ObserverError, MAX_EXTENDED_STATES};
use crate::predictor::{lead_coefficients, PredictorSettings};

/// Number of frequencies of the design grid.
pub const GRID_POINTS: usize = 240;

/// Candidates per axis: q ∈ 1..=p, each filter (derivative and outer) on [`FILTERS`].
const CANDIDATES: usize = MAX_EXTENDED_STATES * FILTERS.len() * FILTERS.len();

/// The filter bandwidths tried (rad/s; 0 = no filter first).
const FILTERS: [f64; 16] = [
    0.0, 0.25, 0.354, 0.5, 0.707, 1.0, 1.414, 2.0, 2.828, 4.0, 5.657, 8.0, 11.31, 16.0, 22.63, 32.0,
];

/// What the automatic rule needs to know (SI units). Use [`PredictorDesignInputs::new`] for
/// the defaults of the disturbance model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictorDesignInputs {
    /// The observer design (p, ζ, ω_n, p_d).
    pub observer: ObserverDesign,
    /// Sample time T_s (s), > 0.
    pub sample_time: f64,
    /// Delay τ the controller compensates (s), ≥ 0.
    pub delay: f64,
    /// Tracking gain k per axis (1/s), > 0.
    pub tracking_gain: [f64; 3],
    /// Measurement noise standard deviation per sample, per axis (m, m, rad), ≥ 0.
    pub noise: [f64; 3],
    /// Random-walk intensity σ_w of the disturbance per axis (m/s/√s, rad/s/√s), ≥ 0.
    pub random_walk: [f64; 3],
    /// Amplitude A_r of the slow reference disturbance (m/s, rad/s), ≥ 0 (default 0.03).
    pub disturbance_amplitude: f64,
    /// Its angular frequency ω_r (rad/s), > 0 (default 0.3: a period of about 20 s).
    pub disturbance_frequency: f64,
    /// Relative delay mismatch m to tolerate, ≥ 0 (default 0.3); at least one sample is used.
    pub mismatch: f64,
    /// Gain margin asked of the mismatch path, ≥ 1 (default 1.5): a candidate must keep the
    /// loop stable with that path scaled by it.
    pub margin: f64,
}

impl PredictorDesignInputs {
    /// Inputs with the default disturbance model (A_r = 0.03, ω_r = 0.3 rad/s, no random
    /// walk), mismatch 0.3 and gain margin 1.5.
    pub fn new(
        observer: ObserverDesign,
        sample_time: f64,
        delay: f64,
        tracking_gain: [f64; 3],
        noise: [f64; 3],
    ) -> Self {
        Self {
            observer,
            sample_time,
            delay,
            tracking_gain,
            noise,
            random_walk: [0.0; 3],
            disturbance_amplitude: 0.03,
            disturbance_frequency: 0.3,
            mismatch: 0.3,
            margin: 1.5,
        }
    }
}

/// The score of one candidate on one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CandidateScore {
    /// Predicted position variance J (m² or rad²).
    pub variance: f64,
    /// Largest small-gain ratio over the grid and the two signs of δ.
    pub small_gain: f64,
}

#[derive(Clone, Copy)]
struct C {
    re: f64,
    im: f64,
}

impl C {
    const ZERO: C = C { re: 0.0, im: 0.0 };
    fn new(re: f64, im: f64) -> Self {
        Self { re, im }
    }
    fn add(self, o: C) -> C {
        C::new(self.re + o.re, self.im + o.im)
    }
    fn sub(self, o: C) -> C {
        C::new(self.re - o.re, self.im - o.im)
    }
    fn mul(self, o: C) -> C {
        C::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
    fn scale(self, k: f64) -> C {
        C::new(self.re * k, self.im * k)
    }
    fn div(self, o: C) -> C {
        let d = o.re * o.re + o.im * o.im;
        C::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }
    fn abs2(self) -> f64 {
        self.re * self.re + self.im * self.im
    }
    fn abs(self) -> f64 {
        libm::sqrt(self.abs2())
    }
    /// `e^(−jωt)`.
    fn delay(w: f64, t: f64) -> C {
        let (s, c) = (libm::sin(w * t), libm::cos(w * t));
        C::new(c, -s)
    }
}

/// The per-frequency quantities shared by every candidate.
struct Point {
    w: f64,
    /// `T_i(jω)`, i < p.
    t: [C; MAX_EXTENDED_STATES],
    /// `E(jω)`.
    e: C,
}

fn grid(design: &ObserverDesign, ts: f64) -> Result<[Point; GRID_POINTS], ObserverError> {
    let g = design.continuous_gains()?;
    let p = design.extended_states;
    let (lo, hi) = (libm::log(0.01), libm::log(core::f64::consts::PI / ts));
    let mut out = [(); GRID_POINTS].map(|_| Point {
        w: 0.0,
        t: [C::ZERO; MAX_EXTENDED_STATES],
        e: C::ZERO,
    });
    for (k, pt) in out.iter_mut().enumerate() {
        let w = libm::exp(lo + (hi - lo) * k as f64 / (GRID_POINTS - 1) as f64);
        let s = C::new(0.0, w);
        // Powers of s.
        let mut pw = [C::new(1.0, 0.0); MAX_EXTENDED_STATES + 2];
        for i in 1..pw.len() {
            pw[i] = pw[i - 1].mul(s);
        }
        // D(s) = s^(p+1) + Σ_k g[k] s^(p−k).
        let mut d = pw[p + 1];
        for kk in 0..=p {
            d = d.add(pw[p - kk].scale(g.gains[kk]));
        }
        for i in 0..p {
            // N_i(s) = Σ_(k=i)^(p−1) l_k s^(p−1−k), l_k = g[k + 1].
            let mut n = C::ZERO;
            for kk in i..p {
                n = n.add(pw[p - 1 - kk].scale(g.gains[kk + 1]));
            }
            pt.t[i] = pw[i].mul(n).div(d);
        }
        pt.e = pw[p].div(d);
        pt.w = w;
    }
    Ok(out)
}

/// Scores `(q, ω_f)` on one axis (see the module documentation).
fn score(
    points: &[Point; GRID_POINTS],
    inputs: &PredictorDesignInputs,
    axis: usize,
    cand: Candidate,
) -> CandidateScore {
    let tau = inputs.delay;
    let ts = inputs.sample_time;
    let k = inputs.tracking_gain[axis];
    let kp = k * libm::exp(-k * tau);
    let delta = (inputs.mismatch * tau).max(ts);
    let dlog =
        (libm::log(points[GRID_POINTS - 1].w) - libm::log(points[0].w)) / (GRID_POINTS - 1) as f64;
    let coef = coefficients(tau, cand);
    let h_of = |pt: &Point, _w: f64| -> C { predictor_response(pt, &coef, cand) };
    let sens = |w: f64| -> C {
        let s = C::new(0.0, w);
        s.div(s.add(C::delay(w, tau).scale(kp)))
    };
    let (mut noise, mut walk, mut ratio) = (0.0f64, 0.0f64, 0.0f64);
    for pt in points.iter() {
        let w = pt.w;
        let h = h_of(pt, w);
        let sh = sens(w);
        noise += (sh.mul(h)).abs2() * w * dlog;
        let miss = C::new(1.0, 0.0).sub(C::delay(w, tau).mul(h));
        walk += sh.mul(miss).abs2() / (w * w * w * w) * w * dlog;
        // Small gain, plant delay τ ± δ.
        let loop_part = h.sub(pt.e.scale(kp)).abs() * 2.0 * libm::fabs(libm::sin(w * delta / 2.0));
        for plant in [tau + delta, (tau - delta).max(0.0)] {
            let ret = C::new(1.0, 0.0).add(C::delay(w, plant).scale(kp).div(C::new(0.0, w)));
            ratio = ratio.max(loop_part / ret.abs());
        }
    }
    let n = inputs.noise[axis];
    let sw = inputs.random_walk[axis];
    let wr = inputs.disturbance_frequency;
    let ar = inputs.disturbance_amplitude;
    // The sinusoid at ω_r, H evaluated there directly.
    let pr = grid_point_at(&inputs.observer, wr);
    let sinus = match pr {
        Some(pt) => {
            let h = h_of(&pt, wr);
            let miss = C::new(1.0, 0.0).sub(C::delay(wr, tau).mul(h));
            0.5 * ar * ar * sens(wr).mul(miss).abs2() / (wr * wr)
        }
        None => 0.0,
    };
    CandidateScore {
        variance: n * n * ts / core::f64::consts::PI * noise
            + sw * sw / core::f64::consts::PI * walk
            + sinus,
        small_gain: ratio,
    }
}

/// Whether the linear loop of the module documentation is stable with the plant delay
/// `τ + δ` and the mismatch path scaled by `gain` (≥ 1 asks for a gain margin): the Nyquist
/// test on `1 + L(jω)`, `L = k' e^(−s(τ+δ))/s + gain (H − k'E) e^(−sτ) (e^(−sδ) − 1)`. `L`
/// has one pole, at s = 0, so the loop is stable when the phase of `1 + L(jω)` rises by
/// exactly π/2 from ω → 0 (where `L ≈ k'/(jω)`) to the Nyquist frequency.
fn stable(
    points: &[Point; GRID_POINTS],
    inputs: &PredictorDesignInputs,
    axis: usize,
    cand: Candidate,
    delta: f64,
    gain: f64,
) -> bool {
    let tau = inputs.delay;
    let k = inputs.tracking_gain[axis];
    let kp = k * libm::exp(-k * tau);
    let plant = tau + delta;
    if plant < 0.0 {
        return false;
    }
    let coef = coefficients(tau, cand);
    let mut previous: Option<f64> = None;
    let mut total = 0.0;
    // Refine each grid interval so that no term's phase moves more than ~0.3 rad a step.
    for pair in points.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        let spin = (b.w - a.w) * (tau + delta.abs());
        let sub = ((spin / 0.3) as usize).clamp(1, 64);
        for j in 0..sub {
            let f = j as f64 / sub as f64;
            let w = a.w + (b.w - a.w) * f;
            // Interpolate T_i and E linearly between the grid points (smooth, slow).
            let mut pt = Point {
                w,
                t: [C::ZERO; MAX_EXTENDED_STATES],
                e: a.e.scale(1.0 - f).add(b.e.scale(f)),
            };
            for i in 0..MAX_EXTENDED_STATES {
                pt.t[i] = a.t[i].scale(1.0 - f).add(b.t[i].scale(f));
            }
            let h = predictor_response(&pt, &coef, cand);
            let nominal = C::delay(w, plant).scale(kp).div(C::new(0.0, w));
            let mism = h
                .sub(pt.e.scale(kp))
                .mul(C::delay(w, tau))
                .mul(C::delay(w, delta).sub(C::new(1.0, 0.0)))
                .scale(gain);
            let r = C::new(1.0, 0.0).add(nominal).add(mism);
            let phase = libm::atan2(r.im, r.re);
            if let Some(prev) = previous {
                let mut d = phase - prev;
                while d > core::f64::consts::PI {
                    d -= 2.0 * core::f64::consts::PI;
                }
                while d < -core::f64::consts::PI {
                    d += 2.0 * core::f64::consts::PI;
                }
                total += d;
            } else {
                total = phase; // ≈ −π/2 at the lowest frequency
            }
            previous = Some(phase);
        }
    }
    // From about −π/2 (ω → 0) to ≈ 0 (ω = π/T_s): a rise of π/2; each encirclement of −1
    // subtracts 2π.
    libm::fabs(total) < 1.0
}

/// `H(jω)` of the candidate at a grid point: `LP_0 (T_0 + LP_f Σ_(1≤i<q) c_i T_i)` with the
/// predictor's own lead coefficients ([`lead_coefficients`], in f32 as in the loop).
fn predictor_response(pt: &Point, c: &[f32; MAX_EXTENDED_STATES], cand: Candidate) -> C {
    let lp2 = |w: f64| {
        let lp = C::new(w, 0.0).div(C::new(w, pt.w));
        lp.mul(lp)
    };
    let mut higher = C::ZERO;
    for (t, &ci) in pt.t.iter().zip(c).take(cand.terms).skip(1) {
        higher = higher.add(t.scale(f64::from(ci)));
    }
    if cand.filter > 0.0 {
        higher = higher.mul(lp2(cand.filter));
    }
    let g = pt.t[0].add(higher);
    if cand.outer > 0.0 {
        g.mul(lp2(cand.outer))
    } else {
        g
    }
}

/// The lead coefficients of a candidate at delay `tau` (see [`lead_coefficients`]).
fn coefficients(tau: f64, cand: Candidate) -> [f32; MAX_EXTENDED_STATES] {
    let inv = |w: f64| if w > 0.0 { (1.0 / w) as f32 } else { 0.0 };
    lead_coefficients(tau as f32, inv(cand.outer), inv(cand.filter))
}

/// One candidate setting of one axis.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Candidate {
    terms: usize,
    filter: f64,
    outer: f64,
}

/// `T_i` and `E` at one frequency (None for an invalid design).
fn grid_point_at(design: &ObserverDesign, w: f64) -> Option<Point> {
    let g = design.continuous_gains().ok()?;
    let p = design.extended_states;
    let s = C::new(0.0, w);
    let mut pw = [C::new(1.0, 0.0); MAX_EXTENDED_STATES + 2];
    for i in 1..pw.len() {
        pw[i] = pw[i - 1].mul(s);
    }
    let mut d = pw[p + 1];
    for kk in 0..=p {
        d = d.add(pw[p - kk].scale(g.gains[kk]));
    }
    let mut pt = Point {
        w,
        t: [C::ZERO; MAX_EXTENDED_STATES],
        e: pw[p].div(d),
    };
    for i in 0..p {
        let mut n = C::ZERO;
        for kk in i..p {
            n = n.add(pw[p - 1 - kk].scale(g.gains[kk + 1]));
        }
        pt.t[i] = pw[i].mul(n).div(d);
    }
    Some(pt)
}

fn candidate_of(settings: &PredictorSettings, axis: usize, p: usize) -> Candidate {
    let axis = axis.min(2);
    Candidate {
        terms: settings.terms[axis].clamp(1, p),
        filter: f64::from(settings.filter_bandwidth[axis]),
        outer: f64::from(settings.outer_bandwidth[axis]),
    }
}

/// The score of `settings` on `axis` (0 = x, 1 = y, 2 = ψ): predicted position variance and
/// small-gain ratio (see the module documentation). For reports and tests.
pub fn score_settings(
    inputs: &PredictorDesignInputs,
    axis: usize,
    settings: &PredictorSettings,
) -> Result<CandidateScore, ObserverError> {
    let points = grid(&inputs.observer, inputs.sample_time)?;
    let c = candidate_of(settings, axis, inputs.observer.extended_states);
    Ok(score(&points, inputs, axis.min(2), c))
}

/// Whether `settings` keep the linear loop of `axis` stable for a plant delay `τ + δ`
/// (the Nyquist test of the module documentation, mismatch path scaled by `gain`).
pub fn is_stable(
    inputs: &PredictorDesignInputs,
    axis: usize,
    settings: &PredictorSettings,
    delta: f64,
    gain: f64,
) -> Result<bool, ObserverError> {
    let points = grid(&inputs.observer, inputs.sample_time)?;
    let c = candidate_of(settings, axis, inputs.observer.extended_states);
    Ok(stable(&points, inputs, axis.min(2), c, delta, gain))
}

/// The automatic [`PredictorSettings`] (the rule of the module documentation), per axis.
/// Errors only for an invalid observer design.
pub fn automatic_settings(
    inputs: &PredictorDesignInputs,
) -> Result<PredictorSettings, ObserverError> {
    let points = grid(&inputs.observer, inputs.sample_time)?;
    let p = inputs.observer.extended_states;
    let mut settings = PredictorSettings {
        terms: [1; 3],
        filter_bandwidth: [0.0; 3],
        outer_bandwidth: [0.0; 3],
        oscillator: 0.0,
    };
    let tau = inputs.delay;
    let ts = inputs.sample_time;
    let m = inputs.mismatch * tau;
    // In increasing size: a candidate counts the cases it survives before the first failure.
    let deltas = [ts, -ts, 0.5 * m, -0.5 * m, m, -m];
    for axis in 0..3 {
        // An axis with the same gain, noise and random walk as an earlier one gets its choice.
        let same = (0..axis).find(|&j| {
            inputs.tracking_gain[j] == inputs.tracking_gain[axis]
                && inputs.noise[j] == inputs.noise[axis]
                && inputs.random_walk[j] == inputs.random_walk[axis]
        });
        if let Some(j) = same {
            settings.terms[axis] = settings.terms[j];
            settings.filter_bandwidth[axis] = settings.filter_bandwidth[j];
            settings.outer_bandwidth[axis] = settings.outer_bandwidth[j];
            continue;
        }
        // Every candidate scored, then tried for stability in increasing J: the first that
        // survives all the mismatch cases ends the search; before it, the one that survives
        // the most (then the least J) is kept.
        let mut cands = [(
            f64::INFINITY,
            0usize,
            Candidate {
                terms: 1,
                filter: 0.0,
                outer: 0.0,
            },
        ); CANDIDATES];
        let mut n = 0;
        for q in 1..=p {
            for &filter in FILTERS.iter() {
                for &outer in FILTERS.iter() {
                    if q == 1 && filter > 0.0 {
                        continue; // nothing to filter
                    }
                    let cand = Candidate {
                        terms: q,
                        filter,
                        outer,
                    };
                    let sc = score(&points, inputs, axis, cand);
                    if sc.variance.is_finite() {
                        cands[n] = (sc.variance, n, cand);
                        n += 1;
                    }
                }
            }
        }
        let cands = &mut cands[..n];
        cands.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        // (stable mismatch cases, candidate): most cases first, then least J.
        let mut best: Option<(usize, Candidate)> = None;
        for &(_, _, cand) in cands.iter() {
            let n_stable = deltas
                .iter()
                .take_while(|&&d| d == 0.0 || stable(&points, inputs, axis, cand, d, inputs.margin))
                .count();
            if best.is_none_or(|(bn, _)| n_stable > bn) {
                best = Some((n_stable, cand));
            }
            if n_stable == deltas.len() {
                break;
            }
        }
        if let Some((_, c)) = best {
            settings.terms[axis] = c.terms;
            settings.filter_bandwidth[axis] = c.filter as f32;
            settings.outer_bandwidth[axis] = c.outer as f32;
        }
    }
    Ok(settings)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inputs(p: usize, tau: f64) -> PredictorDesignInputs {
        let d = ObserverDesign::new(p, 1.0, 2.0, 20.0).unwrap();
        PredictorDesignInputs::new(d, 0.005, tau, [1.0; 3], [2e-4, 2e-4, 2e-3])
    }

    #[test]
    fn unit_dc_gain_and_the_paper_series_is_fragile_where_the_rule_is_not() {
        // H(0) = T_0(0) = 1: a constant disturbance is predicted exactly.
        let pt = grid_point_at(&ObserverDesign::paper_experiment(), 1e-6).unwrap();
        assert!((pt.t[0].re - 1.0).abs() < 1e-6 && pt.t[0].im.abs() < 1e-6);
        // p = 5, τ = 0.5 s: the paper's series loses stability for one sample of mismatch (the
        // ±5 ms jitter of the lab scenario), which is what the simulation shows (divergence);
        // the automatic choice keeps it, with a gain margin, for ±30 %.
        let i = inputs(5, 0.5);
        let taylor = PredictorSettings::taylor();
        assert!(!is_stable(&i, 0, &taylor, 0.005, 1.0).unwrap());
        assert!(is_stable(
            &i,
            0,
            &PredictorSettings {
                terms: [1; 3],
                ..taylor
            },
            0.005,
            1.0
        )
        .unwrap());
        let auto = automatic_settings(&i).unwrap();
        for d in [0.005, -0.005, 0.15, -0.15] {
            assert!(is_stable(&i, 0, &auto, d, 1.0).unwrap(), "{auto:?} δ = {d}");
        }
        // The matched loop is always stable (δ = 0: no mismatch path).
        assert!(is_stable(&i, 0, &taylor, 0.0, 1.0).unwrap());
    }
}
