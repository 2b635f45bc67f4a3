//! Online estimation of the input delay τ (`docs/delay-estimation.md`).
//!
//! The plant is `ξ̇(t) = R(ψ) U(t − τ) + F(t)`. Over one sample the measured increment,
//! turned into the body frame at the mid-sample heading, is
//!
//! ```text
//! v_k = R(ψ̄_k)ᵀ (y_k − y_(k−1)) / T_s  ≈  U_(k−1−d) + R(ψ̄_k)ᵀ F  + noise,   d = τ / T_s
//! ```
//!
//! so the command that explains `v_k` best tells the delay. [`DelayEstimator`] keeps a bank of
//! `C` candidate delays `d_i = d_min + i s` on the sample grid (stride `s ≥ 1` so that the bank
//! spans `[min, max]`) and, for each, the residual `r_i = v_k − U_(k−1−d_i)`:
//!
//! 1. **Band-pass.** `r_i` is first low-passed (time constant [`RESIDUAL_LOW_PASS_S`]: the
//!    per-sample increment is dominated by the measurement noise, `√2 σ / T_s`) and then the
//!    slow part is removed by subtracting a second, slower low-pass (time constant
//!    [`RESIDUAL_HIGH_PASS_S`]). The disturbance `F` (drift, slow sinusoid, random walk) and the
//!    slow part of a delay mismatch look alike, but `F` is slow: without this high-pass the
//!    constant drift alone would make every candidate's residual biased by the same large
//!    amount and the contrast between them vanish.
//! 2. **Score.** `S_i` is the exponentially weighted mean (time constant
//!    [`DelayEstimationSettings::window`]) of the squared band-passed residual (x and y, m²/s²;
//!    the heading, noisier and in other units, is left out).
//! 3. **Estimate.** The best candidate `i* = argmin S_i` is refined below one stride by the
//!    parabola through `S_(i*−1), S_i*, S_(i*+1)`; the confidence is the contrast
//!    `c = 1 − S_min / mean(S)` (0: every candidate explains the motion equally well, 1: one
//!    explains it perfectly). The estimate moves toward the refined argmin only when
//!    `c ≥ min_confidence`, by a first-order step of gain `c T_s / TRACKING_TIME_S`, rate-limited
//!    to `max_rate` (s/s) and clamped to `[min, max]`. With too little excitation (standing
//!    still, or a loop that already tracks well: the commands are smooth and every candidate
//!    looks alike) the contrast falls and the estimate is **held**.
//!
//! A lost (or non-finite) measurement drops the two increments that need it; nothing else
//! changes. Cost per step: one sine/cosine pair and about 20 flops per candidate; state:
//! `7 C` floats. Everything is f32 and fixed-size (no heap).

/// The estimator's settings and their errors, defined with the wire format that carries them
/// (`omniadrc_protocol::settings`).
pub use omniadrc_protocol::settings::{DelayEstimationSettings, EstimationError};

use crate::angle::{wrap_angle, BodyVelocity, Pose};
use crate::delay_line::DelayLine;
use crate::fastmath::sin_cos;

/// Candidates of the controllers' estimator bank ([`DelayEstimator`] with `C = 48`).
pub const DELAY_CANDIDATES: usize = 48;

/// Time constant of the residuals' low-pass, s (the noise filter of step 1).
pub const RESIDUAL_LOW_PASS_S: f32 = 0.02;

/// Time constant of the slow low-pass subtracted from the residuals, s (the high-pass of
/// step 1, against the disturbance).
pub const RESIDUAL_HIGH_PASS_S: f32 = 0.25;

/// The slow score bank averages over this many times [`DelayEstimationSettings::window`]
/// (and the estimate follows its argmin with a time constant of `4 TRACKING_TIME_S`).
pub const SLOW_WINDOW_FACTOR: u32 = 8;

/// How long (s) the fast bank must keep pointing at a far target before it is acquired.
pub const ACQUISITION_PERSIST_S: f32 = 0.5;

/// How far (s) the fast bank's argmin must be from the estimate to be acquired directly;
/// closer, the slow bank refines.
pub const ACQUISITION_DISTANCE_S: f32 = 0.005;

/// How close (s) the fast bank's successive far targets must stay to count as one.
pub const ACQUISITION_AGREEMENT_S: f32 = 0.02;

/// Time constant with which the estimate follows the refined argmin at full confidence, s.
pub const TRACKING_TIME_S: f32 = 0.5;

/// Half-period of one probing doublet, s.
pub const PROBE_HALF_PERIOD_S: f32 = 0.1;

/// Reference speed (m/s) below which no probing doublet starts (standing still: no probing).
pub const PROBE_MIN_SPEED: f32 = 0.01;

/// A small probing signal for the estimator: a closed loop that tracks well sends smooth
/// commands, in which a delay error looks like the slow disturbance and cannot be told from
/// it. Each body axis x, y gets doublets `±a` for [`PROBE_HALF_PERIOD_S`], then `∓a` for as
/// long, of random sign (a xorshift sequence, the same after every reset): zero mean, a
/// position excursion of at most `a · PROBE_HALF_PERIOD_S` (2 mm at 0.02 m/s), a spectrum
/// around 2.5 Hz, above the disturbance's, and aperiodic, so that no two candidate delays look
/// alike. A doublet only starts while the reference moves faster than [`PROBE_MIN_SPEED`].
/// It is added before the saturation, so the limits hold.
#[derive(Debug, Clone)]
pub struct Probe {
    amplitude: f32,
    half: u32,
    phase: u32,
    sign: [f32; 2],
    state: u32,
}

impl Probe {
    const SEED: u32 = 0x9E37_79B9;

    /// A probe of `amplitude` (m/s, 0 = off) at sample time `T_s` (s).
    pub fn new(amplitude: f32, sample_time: f32) -> Self {
        Self {
            amplitude,
            half: (libm::roundf(PROBE_HALF_PERIOD_S / sample_time) as u32).max(1),
            phase: 0,
            sign: [0.0; 2],
            state: Self::SEED,
        }
    }

    /// Back to the start of the sequence.
    pub fn reset(&mut self) {
        self.phase = 0;
        self.sign = [0.0; 2];
        self.state = Self::SEED;
    }

    fn next_sign(&mut self) -> f32 {
        let mut x = self.state;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.state = x;
        if x & 0x100 != 0 {
            1.0
        } else {
            -1.0
        }
    }

    /// This step's probe `[vx, vy]` (m/s, body frame); `reference_speed` in m/s.
    pub fn next(&mut self, reference_speed: f32) -> [f32; 2] {
        if self.amplitude == 0.0 {
            return [0.0; 2];
        }
        if self.phase == 0 {
            self.sign = if reference_speed > PROBE_MIN_SPEED {
                [self.next_sign(), self.next_sign()]
            } else {
                [0.0; 2]
            };
        }
        let s = if self.phase < self.half { 1.0 } else { -1.0 };
        self.phase += 1;
        if self.phase == 2 * self.half {
            self.phase = 0;
        }
        [
            s * self.sign[0] * self.amplitude,
            s * self.sign[1] * self.amplitude,
        ]
    }
}

/// The online delay estimator (see the module documentation). `C ≥ 3` candidates.
#[derive(Debug, Clone)]
pub struct DelayEstimator<const C: usize, const H: usize> {
    sample_time: f32,
    min: f32,
    max: f32,
    initial: f32,
    /// First candidate, samples.
    first: usize,
    /// Spacing of the candidates, samples.
    stride: usize,
    /// Candidates in use (≤ C).
    count: usize,
    a_low: f32,
    a_high: f32,
    a_score: f32,
    a_slow: f32,
    max_step: f32,
    min_confidence: f32,
    /// Increments needed before the scores are trusted.
    warm_up: u32,
    /// Band-pass state of the measured velocity and of the newest command (low, high; x, y).
    v_filter: [[f32; 2]; 2],
    u_filter: [[f32; 2]; 2],
    /// The measured velocity of the last valid increment (held over a dropout), m/s.
    v_last: [f32; 2],
    /// Band-passed commands, newest at `head`: `history[head − j] = bp(U)_(k−1−j)`.
    history: [[f32; 2]; H],
    head: usize,
    score: [f32; C],
    slow: [f32; C],
    previous: Option<Pose>,
    updates: u32,
    /// The far target being confirmed, s, and for how many steps it has held.
    acquiring: f32,
    persist: u32,
    persist_needed: u32,
    estimate: f32,
    confidence: f32,
}

impl<const C: usize, const H: usize> DelayEstimator<C, H> {
    const AT_LEAST_THREE: () = assert!(
        C >= 3 && H >= 2,
        "a DelayEstimator needs C >= 3 candidates and H >= 2 samples of history"
    );

    /// An estimator for sample time `T_s` (s) reading a delay line of `capacity` samples.
    pub fn new(
        settings: &DelayEstimationSettings,
        sample_time: f32,
        capacity: usize,
    ) -> Result<Self, EstimationError> {
        #[allow(clippy::let_unit_value)]
        let () = Self::AT_LEAST_THREE;
        let capacity = capacity.min(H);
        settings.validate(sample_time, capacity)?;
        let ts = f64::from(sample_time);
        let first = libm::floor(f64::from(settings.min) / ts + 1e-6) as usize;
        let last = (libm::ceil(f64::from(settings.max) / ts - 1e-6) as usize).min(capacity - 1);
        let span = last.saturating_sub(first);
        let stride = span.div_ceil(C - 1).max(1);
        let count = (span.div_ceil(stride) + 1).clamp(3, C);
        let a = |tc: f32| (sample_time / tc).min(1.0);
        Ok(Self {
            sample_time,
            min: settings.min,
            max: settings.max,
            initial: settings.initial,
            first,
            stride,
            count,
            a_low: a(RESIDUAL_LOW_PASS_S),
            a_high: a(RESIDUAL_HIGH_PASS_S),
            a_score: a(settings.window),
            a_slow: a(settings.window * SLOW_WINDOW_FACTOR as f32),
            max_step: settings.max_rate * sample_time,
            min_confidence: settings.min_confidence,
            warm_up: libm::ceilf(settings.window / sample_time) as u32,
            v_filter: [[0.0; 2]; 2],
            u_filter: [[0.0; 2]; 2],
            v_last: [0.0; 2],
            history: [[0.0; 2]; H],
            head: 0,
            score: [0.0; C],
            slow: [0.0; C],
            previous: None,
            updates: 0,
            acquiring: f32::NAN,
            persist: 0,
            persist_needed: libm::ceilf(ACQUISITION_PERSIST_S / sample_time) as u32,
            estimate: settings.initial,
            confidence: 0.0,
        })
    }

    /// The candidate delays `d_i` (samples): `first + i · stride` for `i < count`.
    pub fn candidates(&self) -> (usize, usize, usize) {
        (self.first, self.stride, self.count)
    }

    /// The current estimate τ̂, s, in `[min, max]`.
    pub fn estimate(&self) -> f32 {
        self.estimate
    }

    /// `[min, max]`, s.
    pub fn bounds(&self) -> (f32, f32) {
        (self.min, self.max)
    }

    /// The contrast of the last scores, in `[0, 1]` (0 before the scores have settled).
    pub fn confidence(&self) -> f32 {
        self.confidence
    }

    /// The scores `S_i` (m²/s²) of the candidates in use.
    pub fn scores(&self) -> &[f32] {
        &self.score[..self.count]
    }

    /// Back to the initial guess, scores and filters cleared.
    pub fn reset(&mut self) {
        self.v_filter = [[0.0; 2]; 2];
        self.u_filter = [[0.0; 2]; 2];
        self.v_last = [0.0; 2];
        self.history = [[0.0; 2]; H];
        self.head = 0;
        self.score = [0.0; C];
        self.slow = [0.0; C];
        self.previous = None;
        self.updates = 0;
        self.acquiring = f32::NAN;
        self.persist = 0;
        self.estimate = self.initial;
        self.confidence = 0.0;
    }

    /// One sample: `measured = y_k` (or `None`), `commands.get(j) = U_(k−1−j)` (the newest
    /// entry is the command computed at the previous step). Returns the estimate τ̂ (s).
    pub fn update<const N: usize>(
        &mut self,
        measured: Option<&Pose>,
        commands: &DelayLine<BodyVelocity, N>,
    ) -> f32 {
        // The band-pass is linear and time-invariant, so bp(v − U_(k−1−d)) = bp(v) − bp(U)
        // delayed by d: the newest command is filtered once and kept in `history`.
        let u = commands.get(0).unwrap_or_else(|_| BodyVelocity::zeros());
        let bu = Self::band_pass(&mut self.u_filter, [u.x, u.y], self.a_low, self.a_high);
        self.head = if self.head + 1 == H { 0 } else { self.head + 1 };
        self.history[self.head] = bu;
        let y = measured
            .filter(|y| y.iter().all(|v| v.is_finite()))
            .copied();
        let valid = match (y, self.previous) {
            (Some(y), Some(prev)) => {
                let dx = y.x - prev.x;
                let dy = y.y - prev.y;
                let (s, c) = sin_cos(prev.z + 0.5 * wrap_angle(y.z - prev.z));
                let inv = 1.0 / self.sample_time;
                self.v_last = [(c * dx + s * dy) * inv, (c * dy - s * dx) * inv];
                true
            }
            _ => false,
        };
        self.previous = y;
        // Over a dropout the filter is fed the last measured velocity, and nothing is scored.
        let bv = Self::band_pass(&mut self.v_filter, self.v_last, self.a_low, self.a_high);
        if !valid {
            return self.estimate;
        }
        let mut sum = 0.0f32;
        let mut sum_slow = 0.0f32;
        let mut best = 0usize;
        let mut best_slow = 0usize;
        let mut index = self.head + H - self.first;
        for i in 0..self.count {
            let b = self.history[index % H];
            let (ex, ey) = (bv[0] - b[0], bv[1] - b[1]);
            let e2 = ex * ex + ey * ey;
            self.score[i] += self.a_score * (e2 - self.score[i]);
            self.slow[i] += self.a_slow * (e2 - self.slow[i]);
            sum += self.score[i];
            sum_slow += self.slow[i];
            if self.score[i] < self.score[best] {
                best = i;
            }
            if self.slow[i] < self.slow[best_slow] {
                best_slow = i;
            }
            index += H - self.stride;
        }
        self.updates = self.updates.saturating_add(1);
        if self.updates < self.warm_up {
            return self.estimate;
        }
        let contrast = |min: f32, sum: f32, count: usize| {
            let mean = sum / count as f32;
            if mean > 0.0 {
                (1.0 - min / mean).clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        let fast = contrast(self.score[best], sum, self.count);
        let slow = contrast(self.slow[best_slow], sum_slow, self.count);
        let slow_ready = self.updates >= SLOW_WINDOW_FACTOR * self.warm_up;
        // Acquisition: the fast bank is sure and points far away (a start from a wrong guess,
        // a step of the delay).
        let fast_target = self.refined(&self.score, best);
        if fast >= self.min_confidence
            && (fast_target - self.estimate).abs() > ACQUISITION_DISTANCE_S
        {
            // ... and keeps pointing there for ACQUISITION_PERSIST_S (a burst of correlated
            // disturbance does not).
            if (fast_target - self.acquiring).abs() <= ACQUISITION_AGREEMENT_S {
                self.persist = self.persist.saturating_add(1);
            } else {
                self.acquiring = fast_target;
                self.persist = 1;
            }
            if self.persist >= self.persist_needed {
                // The slow bank remembers the old delay: restart it from the fast one.
                self.slow = self.score;
                self.confidence = fast;
                return self.approach(fast_target, fast, TRACKING_TIME_S);
            }
        } else {
            self.persist = 0;
        }
        // Refinement: the slow bank, averaged over the bias bursts of the closed loop.
        self.confidence = if slow_ready { slow } else { fast };
        if !slow_ready || slow < self.min_confidence {
            return self.estimate;
        }
        let slow_target = self.refined(&self.slow, best_slow);
        self.approach(
            slow_target,
            slow,
            SLOW_WINDOW_FACTOR as f32 * TRACKING_TIME_S,
        )
    }

    /// One step of the band-pass `low += a_l (x − low)`, `high += a_h (low − high)`, returning
    /// `low − high`, per axis.
    fn band_pass(state: &mut [[f32; 2]; 2], x: [f32; 2], a_low: f32, a_high: f32) -> [f32; 2] {
        let mut out = [0.0; 2];
        for (j, o) in out.iter_mut().enumerate() {
            state[0][j] += a_low * (x[j] - state[0][j]);
            state[1][j] += a_high * (state[0][j] - state[1][j]);
            *o = state[0][j] - state[1][j];
        }
        out
    }

    /// The delay (s) of candidate `best`, refined by the parabola through its neighbours'
    /// scores (an end of the bank stays at the end).
    fn refined(&self, scores: &[f32; C], best: usize) -> f32 {
        let mut offset = 0.0f32;
        if best > 0 && best + 1 < self.count {
            let (l, m, r) = (scores[best - 1], scores[best], scores[best + 1]);
            let curvature = l - 2.0 * m + r;
            if curvature > 0.0 {
                offset = (0.5 * (l - r) / curvature).clamp(-0.5, 0.5);
            }
        }
        ((self.first + best * self.stride) as f32 + offset * self.stride as f32) * self.sample_time
    }

    /// One first-order step toward `target` (gain `confidence · T_s / time`), rate-limited and
    /// bounded.
    fn approach(&mut self, target: f32, confidence: f32, time: f32) -> f32 {
        let gain = confidence * self.sample_time / time;
        let step = (gain * (target - self.estimate)).clamp(-self.max_step, self.max_step);
        self.estimate = (self.estimate + step).clamp(self.min, self.max);
        self.estimate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::angle::integrate_body_velocity;
    use crate::fastmath;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    const TS: f32 = 0.005;

    /// Open-loop plant: commands `u(t)`, delay `d` samples, disturbance, noise and dropouts
    /// from a small LCG. Returns the estimator after `seconds`.
    #[allow(clippy::too_many_arguments)]
    fn drive(
        settings: &DelayEstimationSettings,
        d: impl Fn(f32) -> usize,
        command: impl Fn(f32, u32) -> BodyVelocity,
        disturbance: Vector3<f32>,
        noise: f32,
        dropout: f32,
        seconds: f32,
        mut probe: impl FnMut(f32, &DelayEstimator<DELAY_CANDIDATES, 512>),
    ) -> DelayEstimator<DELAY_CANDIDATES, 512> {
        let mut est = DelayEstimator::<DELAY_CANDIDATES, 512>::new(settings, TS, 512).unwrap();
        let mut line: DelayLine<BodyVelocity, 512> = DelayLine::new(BodyVelocity::zeros());
        let mut x = Vector3::new(0.5f32, 0.0, 0.3);
        let mut seed = 12345u32;
        let mut rnd = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32
        };
        for k in 0..(seconds / TS) as usize {
            let t = k as f32 * TS;
            let n = Vector3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5) * (noise * 3.46);
            let y = if rnd() < dropout { None } else { Some(x + n) };
            est.update(y.as_ref(), &line);
            probe(t, &est);
            let u = command(t, (rnd() * 1000.0) as u32);
            line.push(u);
            let applied = line.get(d(t)).unwrap();
            let (s, c) = fastmath::sin_cos(x.z);
            let world = Vector3::new(
                c * applied.x - s * applied.y,
                s * applied.x + c * applied.y,
                applied.z,
            );
            let _ = integrate_body_velocity; // the plant below is the exact one-sample Euler step
            x += (world + disturbance) * TS;
        }
        est
    }

    /// A command with content well above the disturbance's band: a slow curve plus a small
    /// telegraph signal that switches every 0.3 s on average.
    fn excited(amplitude: f32) -> impl Fn(f32, u32) -> BodyVelocity {
        move |t, _| {
            let sq = if fastmath::sin(7.3 * t) + fastmath::sin(3.1 * t + 1.0) > 0.0 {
                amplitude
            } else {
                -amplitude
            };
            Vector3::new(
                0.1 * fastmath::sin(0.3 * t) + sq,
                0.1 * fastmath::cos(0.3 * t) - sq,
                0.2,
            )
        }
    }

    #[test]
    fn finds_a_constant_delay_under_drift_noise_and_dropouts() {
        for (truth, guess) in [(100usize, 0.25f32), (100, 1.0), (40, 0.6)] {
            let s = DelayEstimationSettings::new(guess, 0.05, 1.2);
            let est = drive(
                &s,
                |_| truth,
                excited(0.03),
                Vector3::new(0.02, -0.015, 0.02),
                0.0002,
                0.01,
                20.0,
                |_, _| {},
            );
            let err = (est.estimate() - truth as f32 * TS).abs();
            std::println!(
                "truth {truth} guess {guess}: {} conf {}",
                est.estimate(),
                est.confidence()
            );
            assert!(
                err <= 2.0 * TS,
                "truth {truth}: estimate {}",
                est.estimate()
            );
            assert!(est.confidence() > 0.5);
        }
    }

    #[test]
    fn holds_while_standing_still() {
        // Zero command: nothing to learn from; the estimate stays at the guess.
        let s = DelayEstimationSettings::new(0.3, 0.05, 1.2);
        let est = drive(
            &s,
            |_| 100,
            |_, _| BodyVelocity::zeros(),
            Vector3::new(0.02, -0.01, 0.0),
            0.0002,
            0.01,
            20.0,
            |_, e| assert_eq!(e.estimate(), 0.3),
        );
        assert!(est.confidence() < 0.5, "{}", est.confidence());
    }

    #[test]
    fn follows_a_delay_step_at_the_rate_limit() {
        let s = DelayEstimationSettings::new(0.2, 0.05, 1.2);
        let mut last = 0.2f32;
        let mut converged_after_step = None;
        let est = drive(
            &s,
            |t| if t < 20.0 { 40 } else { 100 },
            excited(0.03),
            Vector3::new(0.02, -0.015, 0.02),
            0.0002,
            0.01,
            40.0,
            |t, e| {
                assert!((e.estimate() - last).abs() <= s.max_rate * TS * 1.0001 + 1e-7);
                last = e.estimate();
                if t > 20.0
                    && converged_after_step.is_none()
                    && (e.estimate() - 0.5).abs() < 2.0 * TS
                {
                    converged_after_step = Some(t - 20.0);
                }
            },
        );
        std::println!("step: re-converged after {converged_after_step:?} s");
        assert!(
            (est.estimate() - 0.5).abs() <= 2.0 * TS,
            "{}",
            est.estimate()
        );
        assert!(converged_after_step.unwrap() < 5.0);
    }

    #[test]
    fn settings_errors_name_the_field() {
        let ok = DelayEstimationSettings::new(0.3, 0.1, 1.0);
        assert!(ok.validate(TS, 256).is_ok());
        let cases: [(DelayEstimationSettings, &str); 7] = [
            (DelayEstimationSettings { min: -0.1, ..ok }, "min"),
            (DelayEstimationSettings { max: 0.1, ..ok }, "max"),
            (DelayEstimationSettings { max: 2.0, ..ok }, "delay line"),
            (DelayEstimationSettings { initial: 1.1, ..ok }, "initial"),
            (DelayEstimationSettings { window: 0.0, ..ok }, "window"),
            (
                DelayEstimationSettings {
                    max_rate: f32::NAN,
                    ..ok
                },
                "max_rate",
            ),
            (
                DelayEstimationSettings {
                    min_confidence: 1.0,
                    ..ok
                },
                "min_confidence",
            ),
        ];
        for (s, word) in cases {
            let e = s.validate(TS, 256).unwrap_err().to_string();
            assert!(e.contains(word), "{e}");
        }
        let est = DelayEstimator::<16, 256>::new(&ok, TS, 256).unwrap();
        let (first, stride, count) = est.candidates();
        assert_eq!(first, 20);
        assert!(
            first + (count - 1) * stride >= 200 && count <= 16,
            "{first} {stride} {count}"
        );
    }

    #[test]
    fn probe_doublets_have_zero_mean_bounded_excursion_and_stop_when_still() {
        let mut p = Probe::new(0.02, TS);
        let (mut sum, mut worst) = ([0.0f32; 2], 0.0f32);
        let mut nonzero = 0;
        for k in 0..4000 {
            let v = p.next(0.2);
            for j in 0..2 {
                sum[j] += v[j] * TS;
                worst = worst.max(sum[j].abs());
                assert!(v[j].abs() == 0.02 || v[j] == 0.0);
            }
            if v[0] != 0.0 {
                nonzero += 1;
            }
            if (k + 1) % 40 == 0 {
                assert!(sum[0].abs() < 1e-6 && sum[1].abs() < 1e-6, "{sum:?}");
            }
        }
        assert!(worst <= 0.02 * PROBE_HALF_PERIOD_S * 1.001, "{worst}");
        assert_eq!(nonzero, 4000);
        // Standing still: no new doublet; the sequence restarts after a reset.
        assert!((0..400).all(|_| p.next(0.0) == [0.0; 2]));
        p.reset();
        let a: std::vec::Vec<_> = (0..200).map(|_| p.next(0.2)).collect();
        p.reset();
        let b: std::vec::Vec<_> = (0..200).map(|_| p.next(0.2)).collect();
        assert_eq!(a, b);
        assert!(Probe::new(0.0, TS).next(1.0) == [0.0; 2]);
    }

    proptest! {
        #[test]
        fn estimate_stays_in_bounds_and_rate_limited(
            min in 0.0f32..0.5, span in 0.05f32..0.7, frac in 0.0f32..1.0,
            truth in 0usize..255, amp in 0.0f32..0.2, seed in 0u32..1000,
        ) {
            let max = min + span;
            let s = DelayEstimationSettings::new(min + frac * span, min, max);
            let mut est = DelayEstimator::<8, 256>::new(&s, TS, 256).unwrap();
            let mut line: DelayLine<BodyVelocity, 256> = DelayLine::new(BodyVelocity::zeros());
            let mut x = Vector3::zeros();
            let mut last = est.estimate();
            for k in 0..1500u32 {
                let y = if (k + seed) % 37 == 0 { None } else { Some(x) };
                let tau = est.update(y.as_ref(), &line);
                prop_assert!(tau >= min && tau <= max);
                prop_assert!((tau - last).abs() <= s.max_rate * TS * 1.0001 + 1e-7);
                prop_assert!((0.0..=1.0).contains(&est.confidence()));
                last = tau;
                let u = Vector3::new(amp * fastmath::sin((k * (seed + 1)) as f32 * 0.01), 0.0, 0.1);
                line.push(u);
                x += line.get(truth).unwrap() * TS;
            }
        }
    }
}
