//! Forward disturbance prediction by a truncated Taylor series (docs/method.md §4, paper eq. (6)):
//!
//! ```text
//! F̂(t + τ) = Σ_(i=0)^(p−1) ρ̂i(t) τ^i / i!
//! ```
//!
//! where `ρ̂i` are the observer's extended states (the disturbance and its derivatives). The
//! sum is evaluated in Horner form, `ρ̂0 + τ(ρ̂1 + τ/2 (ρ̂2 + τ/3 (…)))`. It is exact for a
//! disturbance that is a polynomial of degree `< p` in time.

use nalgebra::Vector3;

use crate::observer::{ExtendedStateObserver, MAX_EXTENDED_STATES};

/// How the prediction is formed (the equations above) and its errors, defined with the wire
/// format that carries them (`omniadrc_protocol::settings`).
pub use omniadrc_protocol::settings::{PredictorError, PredictorSettings};

/// `F̂(t + τ) = Σ_(i=0)^(p−1) ρ̂i τ^i / i!` from the observer's current extended states
/// (world frame). `horizon` is `τ` in seconds (the input delay, `τ ≥ 0`; `τ = 0` returns `ρ̂0`).
pub fn predict_disturbance(observer: &ExtendedStateObserver, horizon: f32) -> Vector3<f32> {
    let [rx, ry, rp] = observer.extended_rows();
    let (mut sx, mut sy, mut sp) = (0.0f32, 0.0f32, 0.0f32);
    // Per axis, the same operations as `taylor_extrapolate`: S_i = ρ̂i + τ/(i+1) · S_(i+1).
    let rows = rx.iter().zip(ry).zip(rp).enumerate().rev();
    for (i, ((&x, &y), &p)) in rows {
        let factor = horizon / (i + 1) as f32;
        sx = x + sx * factor;
        sy = y + sy * factor;
        sp = p + sp * factor;
    }
    Vector3::new(sx, sy, sp)
}

/// The disturbance predictor in the loop: [`PredictorSettings`] applied to an observer, with
/// the filter's state (f32, fixed size). The filter is the exact discretisation of each
/// first-order stage at `T_s`: `y ← y + α (x − y)`, `α = 1 − e^(−ω_f T_s)`; it starts at its
/// input on the first call after [`reset`](Self::reset) (no start-up transient).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbancePredictor {
    settings: PredictorSettings,
    /// `α` per axis (0 = no filter).
    alpha: [f32; 3],
    /// `α` of the outer filter per axis (0 = none).
    outer_alpha: [f32; 3],
    /// `1/ω_0` per axis (s, 0 without the outer filter).
    outer_lag: [f32; 3],
    /// `1/ω_f` per axis (s, 0 without the derivative filter).
    filter_lag: [f32; 3],
    stage1: [f32; 3],
    stage2: [f32; 3],
    outer1: [f32; 3],
    outer2: [f32; 3],
    primed: bool,
    /// The same two filters' states for the drift ([`integral`](Self::integral)).
    drift_stage: [[f32; 3]; 4],
    drift_primed: bool,
}

impl DisturbancePredictor {
    /// The predictor for `settings` at `sample_time` (s, > 0); `α` is computed in f64.
    pub fn new(settings: &PredictorSettings, sample_time: f32) -> Result<Self, PredictorError> {
        settings.validate()?;
        let inverse = |w: f32| {
            if w > 0.0 {
                (1.0 / f64::from(w)) as f32
            } else {
                0.0
            }
        };
        let alpha_of = |w: f32| {
            if w > 0.0 {
                (1.0 - libm::exp(-f64::from(w) * f64::from(sample_time))) as f32
            } else {
                0.0
            }
        };
        Ok(Self {
            settings: *settings,
            alpha: settings.filter_bandwidth.map(alpha_of),
            outer_alpha: settings.outer_bandwidth.map(alpha_of),
            outer_lag: settings.outer_bandwidth.map(inverse),
            filter_lag: settings.filter_bandwidth.map(inverse),
            stage1: [0.0; 3],
            stage2: [0.0; 3],
            outer1: [0.0; 3],
            outer2: [0.0; 3],
            primed: false,
            drift_stage: [[0.0; 3]; 4],
            drift_primed: false,
        })
    }

    /// The settings in use.
    pub fn settings(&self) -> &PredictorSettings {
        &self.settings
    }

    /// Clears the filter (the next call starts it at its input).
    pub fn reset(&mut self) {
        self.primed = false;
        self.stage1 = [0.0; 3];
        self.stage2 = [0.0; 3];
        self.outer1 = [0.0; 3];
        self.outer2 = [0.0; 3];
        self.drift_stage = [[0.0; 3]; 4];
        self.drift_primed = false;
    }

    /// `∫_0^τ F̂(t + s) ds` (world frame): the drift the predicted disturbance adds over the
    /// delay, through the same filters as [`predict`](Self::predict) with their own states,
    /// advanced by one sample (call once per control step):
    ///
    /// ```text
    /// D(t) = [ω_0²/(s + ω_0)²] ( τ ρ̂0 + [ω_f²/(s + ω_f)²] Σ_(1≤i<q) d_i ρ̂i )
    /// d_i  = [s^i] ( (E(s) (1 + s/ω_0)² − τ) (1 + s/ω_f)² ),   E(s) = (e^(sτ) − 1)/s
    /// ```
    ///
    /// (drift_coefficients): at low frequency the operator is `E(s) + O(s^q)`, the integral
    /// of the prediction `e^(sτ)`. Without filters `D = Σ_(i<q) ρ̂i τ^(i+1)/(i+1)!` (the same
    /// operations as before the filters existed). `horizon` is τ (s, ≥ 0).
    pub fn integral(&mut self, observer: &ExtendedStateObserver, horizon: f32) -> Vector3<f32> {
        let rows = observer.extended_rows();
        let mut out = [0.0f32; 3];
        for axis in 0..3 {
            let row = rows[axis];
            let q = self.settings.terms[axis].min(row.len());
            let a = self.alpha[axis];
            let outer = self.outer_alpha[axis];
            if a == 0.0 && outer == 0.0 {
                let mut sum = 0.0f32;
                for i in (0..q).rev() {
                    sum = row[i] + sum * (horizon / (i + 2) as f32);
                }
                out[axis] = sum * horizon;
                continue;
            }
            let d = drift_coefficients(horizon, self.outer_lag[axis], self.filter_lag[axis]);
            let mut higher = 0.0f32;
            for (&di, &r) in d.iter().zip(row).take(q).skip(1) {
                higher += di * r;
            }
            let primed = self.drift_primed;
            let [s1, s2, o1, o2] = &mut self.drift_stage;
            if a > 0.0 {
                higher = two_stages(&mut s1[axis], &mut s2[axis], a, higher, primed);
            }
            let mut value = horizon * row.first().copied().unwrap_or(0.0) + higher;
            if outer > 0.0 {
                value = two_stages(&mut o1[axis], &mut o2[axis], outer, value, primed);
            }
            out[axis] = value;
        }
        self.drift_primed = true;
        Vector3::from(out)
    }

    /// `F̂(t + τ)` (world frame) from the observer's extended states now, advancing the filter
    /// by one sample; `horizon` is τ (s, ≥ 0). Call once per control step.
    pub fn predict(&mut self, observer: &ExtendedStateObserver, horizon: f32) -> Vector3<f32> {
        let rows = observer.extended_rows();
        let mut out = [0.0f32; 3];
        for axis in 0..3 {
            let row = rows[axis];
            let q = self.settings.terms[axis].min(row.len());
            let a = self.alpha[axis];
            let outer = self.outer_alpha[axis];
            if a == 0.0 && outer == 0.0 {
                // Unfiltered: the same operations as `predict_disturbance` (q = p: same bits).
                let mut sum = 0.0f32;
                for i in (0..q).rev() {
                    sum = row[i] + sum * (horizon / (i + 1) as f32);
                }
                out[axis] = sum;
                continue;
            }
            let c = lead_coefficients(horizon, self.outer_lag[axis], self.filter_lag[axis]);
            let mut higher = 0.0f32;
            for (&ci, &r) in c.iter().zip(row).take(q).skip(1) {
                higher += ci * r;
            }
            if a > 0.0 {
                if !self.primed {
                    self.stage1[axis] = higher;
                    self.stage2[axis] = higher;
                }
                self.stage1[axis] += a * (higher - self.stage1[axis]);
                self.stage2[axis] += a * (self.stage1[axis] - self.stage2[axis]);
                higher = self.stage2[axis];
            }
            let mut value = row.first().copied().unwrap_or(0.0) + higher;
            if outer > 0.0 {
                if !self.primed {
                    self.outer1[axis] = value;
                    self.outer2[axis] = value;
                }
                self.outer1[axis] += outer * (value - self.outer1[axis]);
                self.outer2[axis] += outer * (self.outer1[axis] - self.outer2[axis]);
                value = self.outer2[axis];
            }
            out[axis] = value;
        }
        self.primed = true;
        Vector3::from(out)
    }
}

/// The coefficients `c_i` of [`PredictorSettings`]' derivative terms, `i < MAX_EXTENDED_STATES`
/// (`c_0 = 0`): `c_i = [s^i] ((e^(sτ) (1 + a s)² − 1) (1 + b s)²)` with `τ = horizon` (s, ≥ 0),
/// `a = 1/ω_0` and `b = 1/ω_f` (s, ≥ 0; 0 = that filter off). The two-stage low-pass
/// `(1 + a s)^(−2)` lags by `2a` at low frequency; multiplying the series by `(1 + a s)²`
/// predicts that lag away to every order used.
pub fn lead_coefficients(
    horizon: f32,
    outer_lag: f32,
    filter_lag: f32,
) -> [f32; MAX_EXTENDED_STATES] {
    // e^(sτ) = Σ τ^i/i! s^i, truncated.
    let mut c = [0.0f32; MAX_EXTENDED_STATES];
    let mut term = 1.0f32;
    for (i, ci) in c.iter_mut().enumerate() {
        if i > 0 {
            term *= horizon / i as f32;
        }
        *ci = term;
    }
    compensate(c, outer_lag, filter_lag)
}

/// The coefficients `d_i` of the drift [`DisturbancePredictor::integral`], `i <
/// MAX_EXTENDED_STATES` (`d_0 = 0`): `d_i = [s^i] ((E(s) (1 + a s)² − τ) (1 + b s)²)`,
/// `E(s) = (e^(sτ) − 1)/s = Σ τ^(i+1)/(i+1)! s^i`; arguments as [`lead_coefficients`].
pub fn drift_coefficients(
    horizon: f32,
    outer_lag: f32,
    filter_lag: f32,
) -> [f32; MAX_EXTENDED_STATES] {
    let mut c = [0.0f32; MAX_EXTENDED_STATES];
    let mut term = horizon;
    for (i, ci) in c.iter_mut().enumerate() {
        if i > 0 {
            term *= horizon / (i + 1) as f32;
        }
        *ci = term;
    }
    compensate(c, outer_lag, filter_lag)
}

/// `((series · (1 + a s)²) − series_0) · (1 + b s)²`, truncated (a, b ≥ 0; 0 = factor 1).
fn compensate(
    mut c: [f32; MAX_EXTENDED_STATES],
    outer_lag: f32,
    filter_lag: f32,
) -> [f32; MAX_EXTENDED_STATES] {
    let times_square = |c: &mut [f32; MAX_EXTENDED_STATES], a: f32| {
        if a > 0.0 {
            for i in (0..MAX_EXTENDED_STATES).rev() {
                let one = if i >= 1 { c[i - 1] } else { 0.0 };
                let two = if i >= 2 { c[i - 2] } else { 0.0 };
                c[i] += 2.0 * a * one + a * a * two;
            }
        }
    };
    let c0 = c[0];
    times_square(&mut c, outer_lag);
    c[0] -= c0;
    times_square(&mut c, filter_lag);
    c
}

/// One two-stage low-pass step, `y ← y + α (x − y)` twice; started at `x` when not `primed`.
fn two_stages(s1: &mut f32, s2: &mut f32, alpha: f32, x: f32, primed: bool) -> f32 {
    if !primed {
        *s1 = x;
        *s2 = x;
    }
    *s1 += alpha * (x - *s1);
    *s2 += alpha * (*s1 - *s2);
    *s2
}

/// The same Taylor extrapolation on raw values: `Σ_i derivatives[i] · τ^i / i!`, where
/// `derivatives[i]` is the `i`-th time derivative of the signal now and `horizon` is `τ` (s).
/// An empty slice gives zero. For the baselines and any scalar signal.
pub fn taylor_extrapolate(derivatives: &[f32], horizon: f32) -> f32 {
    let mut sum = 0.0f32;
    for (i, &d) in derivatives.iter().enumerate().rev() {
        sum = d + sum * (horizon / (i + 1) as f32);
    }
    sum
}

/// [`taylor_extrapolate`] on three-axis values: `Σ_i derivatives[i] · τ^i / i!`.
pub fn taylor_extrapolate_vector(derivatives: &[Vector3<f32>], horizon: f32) -> Vector3<f32> {
    let mut sum = Vector3::zeros();
    for (i, d) in derivatives.iter().enumerate().rev() {
        sum = d + sum * (horizon / (i + 1) as f32);
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observer::{Discretization, ObserverDesign};
    use proptest::prelude::*;

    /// `F(t) = Σ a_i t^i` and its derivatives, f64.
    fn poly_derivative(a: &[f64], d: usize, t: f64) -> f64 {
        let mut out = 0.0;
        for (i, &ai) in a.iter().enumerate().skip(d) {
            let mut c = ai;
            for k in 0..d {
                c *= (i - k) as f64;
            }
            out += c * t.powi((i - d) as i32);
        }
        out
    }

    fn observer(p: usize) -> ExtendedStateObserver {
        let d = ObserverDesign::new(p, 1.0, 2.0, 20.0).unwrap();
        ExtendedStateObserver::new(&d, 0.005, Discretization::Exact).unwrap()
    }

    #[test]
    fn zero_horizon_returns_the_disturbance_estimate() {
        let mut obs = observer(3);
        obs.set_extended_state(0, &Vector3::new(0.1, -0.2, 0.3));
        obs.set_extended_state(1, &Vector3::new(5.0, 6.0, 7.0));
        assert_eq!(predict_disturbance(&obs, 0.0), Vector3::new(0.1, -0.2, 0.3));
    }

    #[test]
    fn known_values_for_p3() {
        // F̂ = ρ0 + τ ρ1 + τ²/2 ρ2 with τ = 0.5: 1 + 0.5·2 + 0.125·4 = 2.5.
        let mut obs = observer(3);
        obs.set_extended_state(0, &Vector3::new(1.0, 0.0, -1.0));
        obs.set_extended_state(1, &Vector3::new(2.0, 1.0, 0.0));
        obs.set_extended_state(2, &Vector3::new(4.0, 0.0, 8.0));
        let f = predict_disturbance(&obs, 0.5);
        assert!((f - Vector3::new(2.5, 0.5, 0.0)).norm() < 1e-6, "{f}");
        // Only p terms are used: ρ̂3 does not exist for p = 3.
        assert_eq!(obs.extended_state(3), Vector3::zeros());
    }

    #[test]
    fn exact_for_polynomials_of_degree_below_p() {
        // For every p and a polynomial of degree p − 1 per axis, feeding ρ̂i = F^(i)(t) gives
        // F(t + τ) exactly (up to f32 rounding).
        for p in 1..=MAX_EXTENDED_STATES {
            let mut obs = observer(p);
            let coeffs: [[f64; 6]; 3] = [
                [0.3, -0.5, 0.2, 0.1, -0.05, 0.02],
                [-0.1, 0.4, -0.3, 0.05, 0.03, -0.01],
                [0.05, 0.2, 0.1, -0.2, 0.04, 0.015],
            ];
            for &t in &[0.0f64, 0.7, 2.0] {
                for i in 0..p {
                    let v: [f32; 3] =
                        core::array::from_fn(|j| poly_derivative(&coeffs[j][..p], i, t) as f32);
                    obs.set_extended_state(i, &Vector3::from(v));
                }
                for &tau in &[0.0f32, 0.1, 0.2, 0.5, 1.0] {
                    let got = predict_disturbance(&obs, tau);
                    for j in 0..3 {
                        let want = poly_derivative(&coeffs[j][..p], 0, t + f64::from(tau));
                        let scale = 1.0 + want.abs();
                        assert!(
                            (f64::from(got[j]) - want).abs() <= 2e-6 * scale * 10.0,
                            "p={p} t={t} τ={tau} axis {j}: {} vs {want}",
                            got[j]
                        );
                    }
                }
            }
            // A polynomial of degree p is not reproduced (the truncation is real): t^p.
            let mut obs = observer(p);
            let t = 1.0f64;
            let tau = 0.5f32;
            for i in 0..p {
                // d^i/dt^i t^p = p!/(p−i)! t^(p−i)
                let mut c = 1.0;
                for k in 0..i {
                    c *= (p - k) as f64;
                }
                let v = (c * t.powi((p - i) as i32)) as f32;
                obs.set_extended_state(i, &Vector3::new(v, v, v));
            }
            let got = f64::from(predict_disturbance(&obs, tau)[0]);
            let want = (t + f64::from(tau)).powi(p as i32);
            let missing = f64::from(tau).powi(p as i32); // the dropped τ^p/p! · p! term
            assert!(
                (want - got - missing).abs() < 1e-4 * want,
                "p={p}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn raw_versions_agree() {
        assert_eq!(taylor_extrapolate(&[], 1.0), 0.0);
        assert_eq!(taylor_extrapolate(&[3.0], 7.0), 3.0);
        // 1 + 2·0.5 + 6·0.25/2 + 24·0.125/6 = 1 + 1 + 0.75 + 0.5
        assert!((taylor_extrapolate(&[1.0, 2.0, 6.0, 24.0], 0.5) - 3.25).abs() < 1e-6);
        let mut obs = observer(4);
        let d = [
            Vector3::new(1.0, 0.5, -0.3),
            Vector3::new(-2.0, 0.1, 0.2),
            Vector3::new(0.7, -0.4, 1.0),
            Vector3::new(3.0, 2.0, -1.0),
        ];
        for (i, v) in d.iter().enumerate() {
            obs.set_extended_state(i, v);
        }
        let a = predict_disturbance(&obs, 0.3);
        let b = taylor_extrapolate_vector(&d, 0.3);
        assert_eq!(a, b);
        for j in 0..3 {
            let c = taylor_extrapolate(&[d[0][j], d[1][j], d[2][j], d[3][j]], 0.3);
            assert!((a[j] - c).abs() < 1e-6);
        }
    }

    #[test]
    fn settings_predictor_reproduces_the_paper_and_filters_with_lag_compensation() {
        let mut obs = observer(5);
        for (i, v) in [0.3f32, -0.2, 0.7, 1.5, -3.0].iter().enumerate() {
            obs.set_extended_state(i, &Vector3::new(*v, -*v, 0.5 * v));
        }
        // The paper's settings: bit for bit the plain series.
        let mut paper = DisturbancePredictor::new(&PredictorSettings::taylor(), 0.005).unwrap();
        assert_eq!(paper.predict(&obs, 0.4), predict_disturbance(&obs, 0.4));
        // q = 2 unfiltered: ρ̂0 + τ ρ̂1.
        let two = PredictorSettings {
            terms: [2; 3],
            ..PredictorSettings::taylor()
        };
        let mut p2 = DisturbancePredictor::new(&two, 0.005).unwrap();
        assert!((p2.predict(&obs, 0.4).x - (0.3 - 0.2 * 0.4)).abs() < 1e-6);
        // A ramp (ρ̂0 = a + b t, ρ̂1 = b): the outer filter's lag 2/ω_0 is predicted away, so in
        // steady state F̂ = a + b (t + τ) exactly; without the lead it would lag by 2b/ω_0.
        let outer = PredictorSettings {
            terms: [2; 3],
            filter_bandwidth: [0.0; 3],
            outer_bandwidth: [4.0; 3],
            oscillator: 0.0,
        };
        let mut p = DisturbancePredictor::new(&outer, 0.005).unwrap();
        let mut obs = observer(2);
        let (a, b, tau) = (0.1f32, 0.02f32, 0.5f32);
        let mut last = 0.0;
        for k in 0..4000 {
            let t = k as f32 * 0.005;
            obs.set_extended_state(0, &Vector3::new(a + b * t, 0.0, 0.0));
            obs.set_extended_state(1, &Vector3::new(b, 0.0, 0.0));
            last = p.predict(&obs, tau).x - (a + b * (t + tau));
        }
        assert!(last.abs() < 2e-4, "ramp error {last}");
        // A parabola (ρ̂0 = f = a + c (t − 20)², ρ̂1 = f', ρ̂2 = 2c) through both filters, q = 3:
        // the lead coefficients predict both lags away, F̂ = f(t + τ) in steady state. (The
        // discrete stages lag T_s/2 less than 1/ω each, a first-order error that vanishes at
        // the vertex, t = 20 s, where it is checked. The former lead, 2/ω_0 further ahead and
        // the derivative filter uncompensated, is off there by 2c (1/ω_0² + 2 (τ + 2/ω_0)/ω_f)
        // = 5e-3.)
        let both = PredictorSettings {
            terms: [3; 3],
            filter_bandwidth: [3.0; 3],
            outer_bandwidth: [5.0; 3],
            oscillator: 0.0,
        };
        let mut p = DisturbancePredictor::new(&both, 0.005).unwrap();
        let mut obs = observer(3);
        let c = -0.004f32;
        let f = |t: f32| a + c * (t - 20.0) * (t - 20.0);
        for k in 0..=4000 {
            let t = k as f32 * 0.005;
            obs.set_extended_state(0, &Vector3::new(f(t), 0.0, 0.0));
            obs.set_extended_state(1, &Vector3::new(2.0 * c * (t - 20.0), 0.0, 0.0));
            obs.set_extended_state(2, &Vector3::new(2.0 * c, 0.0, 0.0));
            last = p.predict(&obs, tau).x - f(t + tau);
        }
        assert!(last.abs() < 2e-4, "parabola error {last}");
        // The drift through the same filters: ∫_0^τ f(t + s) ds, exact at the vertex too.
        let mut p = DisturbancePredictor::new(&both, 0.005).unwrap();
        let integral_f =
            |t: f32| a * tau + c * ((t + tau - 20.0).powi(3) - (t - 20.0).powi(3)) / 3.0;
        for k in 0..=4000 {
            let t = k as f32 * 0.005;
            obs.set_extended_state(0, &Vector3::new(f(t), 0.0, 0.0));
            obs.set_extended_state(1, &Vector3::new(2.0 * c * (t - 20.0), 0.0, 0.0));
            obs.set_extended_state(2, &Vector3::new(2.0 * c, 0.0, 0.0));
            last = p.integral(&obs, tau).x - integral_f(t);
        }
        assert!(last.abs() < 1e-4, "drift error {last}");
        let lead = lead_coefficients(tau, 0.2, 0.0);
        assert!((lead[1] - (tau + 0.4)).abs() < 1e-6);
        assert!((lead[2] - (tau * tau / 2.0 + 2.0 * tau * 0.2 + 0.04)).abs() < 1e-6);
        // Invalid settings are refused with the axis named.
        let bad = PredictorSettings {
            terms: [1, 0, 1],
            ..PredictorSettings::taylor()
        };
        let e = DisturbancePredictor::new(&bad, 0.005).unwrap_err();
        assert!(e.to_string().contains("axis y"), "{e}");
    }

    proptest! {
        #[test]
        fn horner_matches_the_direct_sum(
            coeffs in proptest::collection::vec(-10.0f32..10.0, 0..=6),
            tau in 0.0f32..2.0,
        ) {
            let mut direct = 0.0f64;
            let mut fact = 1.0f64;
            for (i, &c) in coeffs.iter().enumerate() {
                if i > 0 {
                    fact *= i as f64;
                }
                direct += f64::from(c) * f64::from(tau).powi(i as i32) / fact;
            }
            let got = f64::from(taylor_extrapolate(&coeffs, tau));
            let scale: f64 = 1.0 + coeffs.iter().map(|c| f64::from(c.abs())).sum::<f64>()
                * (1.0 + f64::from(tau)).powi(6);
            prop_assert!((got - direct).abs() <= 1e-6 * scale, "{got} vs {direct}");
        }
    }
}
