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

use crate::observer::ExtendedStateObserver;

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
    use crate::observer::{Discretization, ObserverDesign, MAX_EXTENDED_STATES};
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
