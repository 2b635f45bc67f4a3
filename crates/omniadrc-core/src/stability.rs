//! Proposition 1 of the paper (docs/method.md §5): the closed-loop error matrix `A0` of observer
//! plus tracking error, its eigenvalues, and Hurwitz tests.
//!
//! # How the blocks are read
//!
//! The paper (text garbled by extraction) states, for `z = [Δ, δ, ε]` with the state estimation
//! error `Δ = ξ − ξ̂`, the extended state estimation error `δ = ρ − ρ̂` and the tracking error of
//! the estimate `ε = ξ̂ − ξ*`:
//!
//! ```text
//! Δ̇ = −L1 Δ + Φ1 δ + F̃2          A0 = [[−L1, Φ1, 0 ],
//! δ̇ = −L2 Δ + Φ δ                      [−L2, Φ,  0 ],
//! ε̇ = L1 Δ − K ε + (bounded)            [ L1, 0, −K ]]
//! ```
//!
//! Here `L1 = l_ξ I3` (the gain on `ξ̂`), `Φ1 = [I3, 0, …, 0]` (`ξ̂̇` contains `ρ̂0`),
//! `L2 = [l_0 I3; …; l_(p−1) I3]` and `Φ` is the block shift matrix of the integrator chain
//! (`ρ̇i = ρ(i+1)`), so `δ` has `3p` entries (the paper prints `3(p+1)`, which counts `ξ̂` too).
//! The `ε` row follows from `ε̇ = ξ̂̇ − ξ̇*` with the control law cancelling the feedforward and
//! `ρ̂0`: what is left is `−K ε` plus the output injection `L1 Δ`.
//!
//! All blocks are diagonal in the axes and the gains are identical on the three axes, so `A0` is
//! (after a permutation) block diagonal with three copies of the per-axis matrix of size `p + 2`:
//!
//! ```text
//! [ −l_ξ      1 0 … 0 | 0 ]
//! [ −l_0      0 1 … 0 | 0 ]
//! [  ⋮              ⋱   | ⋮ ]
//! [ −l_(p−1)  0 0 … 0 | 0 ]
//! [  l_ξ      0 0 … 0 | −k ]
//! ```
//!
//! (the continuous observer error dynamics `A − L_c C`, a companion matrix with the
//! characteristic polynomial `(s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)`, plus the tracking error).
//! It is block lower triangular, so its eigenvalues are the observer poles and `−k`; the
//! functions here compute them numerically from the matrix, as an independent check of the
//! gain design. With a per-axis `K = diag(k_x, k_y, k_ψ)` call the functions once per axis.

use nalgebra::balancing::balance_parlett_reinsch;
use nalgebra::{Const, SMatrix, Schur};

use crate::observer::{ObserverDesign, ObserverError, MAX_EXTENDED_STATES};

/// Largest per-axis size of `A0`: `p + 2` with `p ≤ MAX_EXTENDED_STATES`.
pub const MAX_CLOSED_LOOP_ORDER: usize = MAX_EXTENDED_STATES + 2;

/// Why the stability analysis could not be carried out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StabilityError {
    /// The observer design is invalid.
    Observer(ObserverError),
    /// The tracking gain `k` is not finite.
    NonFiniteTrackingGain {
        /// The rejected value.
        value: f64,
    },
    /// The eigenvalue iteration (Schur decomposition) did not converge.
    EigenvaluesDidNotConverge,
}

impl core::fmt::Display for StabilityError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Observer(e) => write!(f, "invalid observer design: {e}"),
            Self::NonFiniteTrackingGain { value } => {
                write!(f, "tracking_gain (k) must be finite, got {value}")
            }
            Self::EigenvaluesDidNotConverge => {
                write!(f, "the eigenvalue computation of A0 did not converge")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for StabilityError {}

impl From<ObserverError> for StabilityError {
    fn from(e: ObserverError) -> Self {
        Self::Observer(e)
    }
}

/// The per-axis block of Proposition 1's `A0` (see the module documentation), for the
/// continuous observer gains of `design` and the tracking gain `k` (1/s; the paper's `K` entry
/// of this axis). Returns the matrix (leading `size × size` block valid, rest zero) and
/// `size = p + 2`. State order: `[Δ, δ0, …, δ(p−1), ε]`.
pub fn closed_loop_matrix(
    design: &ObserverDesign,
    tracking_gain: f64,
) -> Result<([[f64; 8]; 8], usize), StabilityError> {
    if !tracking_gain.is_finite() {
        return Err(StabilityError::NonFiniteTrackingGain {
            value: tracking_gain,
        });
    }
    let gains = design.continuous_gains()?;
    let n = gains.len; // observer order p + 1
    let size = n + 1;
    let mut a = [[0.0f64; MAX_CLOSED_LOOP_ORDER]; MAX_CLOSED_LOOP_ORDER];
    for (i, row) in a.iter_mut().enumerate().take(n) {
        // −L1 (i = 0) or −L2 block (i ≥ 1) in column Δ.
        row[0] = -gains.gains[i];
        // Φ1 (i = 0) / Φ (i ≥ 1): the shift of the chain, δ(i−1)' = δi.
        if i + 1 < n {
            row[i + 1] = 1.0;
        }
    }
    // ε̇ = L1 Δ − k ε.
    a[n][0] = gains.gains[0];
    a[n][n] = -tracking_gain;
    Ok((a, size))
}

/// Eigenvalues `(re, im)` of the per-axis `A0` ([`closed_loop_matrix`]), computed numerically
/// (nalgebra's real Schur decomposition on a fixed-size matrix, no heap). The first `size`
/// entries are valid. Repeated poles (the `(s + p_d)^(p−1)` factor) are intrinsically
/// ill-conditioned: they come out split by about `p_d · ε^(1/(p−1))` (ε = 2.2e−16), which does
/// not change the sign of their real parts.
pub fn closed_loop_eigenvalues(
    design: &ObserverDesign,
    tracking_gain: f64,
) -> Result<([(f64, f64); 8], usize), StabilityError> {
    let (a, size) = closed_loop_matrix(design, tracking_gain)?;
    let eig = eigenvalues(&a, size).ok_or(StabilityError::EigenvaluesDidNotConverge)?;
    Ok((eig, size))
}

/// Whether the per-axis `A0` is Hurwitz (every eigenvalue has a negative real part): the
/// hypothesis of Proposition 1. Based on [`closed_loop_eigenvalues`].
pub fn is_hurwitz(design: &ObserverDesign, tracking_gain: f64) -> Result<bool, StabilityError> {
    let (eig, size) = closed_loop_eigenvalues(design, tracking_gain)?;
    Ok(eig.iter().take(size).all(|&(re, _)| re < 0.0))
}

/// The same question answered without eigenvalues: the Routh–Hurwitz criterion
/// ([`routh_hurwitz`]) on the characteristic polynomial of the per-axis `A0`, computed from the
/// matrix by [`characteristic_polynomial`].
pub fn is_hurwitz_routh(
    design: &ObserverDesign,
    tracking_gain: f64,
) -> Result<bool, StabilityError> {
    let (a, size) = closed_loop_matrix(design, tracking_gain)?;
    let (c, degree) = characteristic_polynomial(&a, size);
    Ok(routh_hurwitz(c.get(..=degree).unwrap_or(&c)))
}

/// Characteristic polynomial `det(sI − M)` of the leading `n × n` block of `m` (n ≤ 8) by the
/// Faddeev–LeVerrier recursion. Returns descending coefficients `[1, c1, …, cn]` (entries after
/// `n` are zero) and the degree `n`.
pub fn characteristic_polynomial(
    m: &[[f64; MAX_CLOSED_LOOP_ORDER]; MAX_CLOSED_LOOP_ORDER],
    n: usize,
) -> ([f64; MAX_CLOSED_LOOP_ORDER + 1], usize) {
    const N: usize = MAX_CLOSED_LOOP_ORDER;
    let n = n.min(N);
    let mut c = [0.0f64; N + 1];
    c[0] = 1.0;
    // M_0 = 0; for k = 1..n: M_k = M M_(k−1) + c_(k−1) I; c_k = −tr(M M_k) / k.
    let mut mk = [[0.0f64; N]; N];
    for k in 1..=n {
        let mut next = [[0.0f64; N]; N];
        for i in 0..n {
            for j in 0..n {
                let mut acc = 0.0;
                for l in 0..n {
                    acc += m[i][l] * mk[l][j];
                }
                next[i][j] = acc;
            }
            next[i][i] += c[k - 1];
        }
        mk = next;
        let mut trace = 0.0;
        for i in 0..n {
            for l in 0..n {
                trace += m[i][l] * mk[l][i];
            }
        }
        c[k] = -trace / k as f64;
    }
    (c, n)
}

/// Routh–Hurwitz criterion: whether every root of the polynomial with descending real
/// coefficients `coefficients = [a0, a1, …, an]` (`a0 ≠ 0`, degree ≤ 8) has a negative real
/// part. A zero in the first column of the Routh array (a root on, or a pair symmetric about,
/// the imaginary axis) counts as not Hurwitz. Empty input or degree > 8 gives `false`.
pub fn routh_hurwitz(coefficients: &[f64]) -> bool {
    const W: usize = MAX_CLOSED_LOOP_ORDER / 2 + 1;
    let len = coefficients.len();
    if len == 0 || len > MAX_CLOSED_LOOP_ORDER + 1 {
        return false;
    }
    let sign = if coefficients[0] < 0.0 { -1.0 } else { 1.0 };
    if coefficients[0] == 0.0 || coefficients.iter().any(|c| !c.is_finite()) {
        return false;
    }
    // Necessary condition: all coefficients of the same sign, none zero.
    if coefficients.iter().any(|&c| c * sign <= 0.0) {
        return false;
    }
    let mut upper = [0.0f64; W];
    let mut lower = [0.0f64; W];
    for (k, &c) in coefficients.iter().enumerate() {
        if k % 2 == 0 {
            upper[k / 2] = c * sign;
        } else {
            lower[k / 2] = c * sign;
        }
    }
    // Rows s^(len−1) and s^(len−2) are `upper` and `lower`; each further row from the two above.
    for _ in 2..len {
        if lower[0] <= 0.0 {
            return false;
        }
        let mut next = [0.0f64; W];
        for j in 0..W - 1 {
            next[j] = (lower[0] * upper[j + 1] - upper[0] * lower[j + 1]) / lower[0];
        }
        upper = lower;
        lower = next;
    }
    len == 1 || lower[0] > 0.0
}

/// Eigenvalues `(re, im)` of the leading `n × n` block of `a` (1 ≤ n ≤ 8): Parlett–Reinsch
/// balancing, then nalgebra's fixed-size real Schur decomposition (no heap). `None` if `n` is
/// out of range, an entry is not finite, or the iteration does not converge.
pub fn eigenvalues(
    a: &[[f64; MAX_CLOSED_LOOP_ORDER]; MAX_CLOSED_LOOP_ORDER],
    n: usize,
) -> Option<[(f64, f64); 8]> {
    // One arm per fixed size (nalgebra's Schur needs concrete dimensions for `D − 1`).
    macro_rules! solve {
        ($d:literal) => {{
            let mut m = SMatrix::<f64, $d, $d>::from_fn(|i, j| a[i][j]);
            // Diagonal similarity (Parlett–Reinsch): the companion block's entries span many
            // orders of magnitude; balancing keeps the eigenvalues accurate.
            let _ = balance_parlett_reinsch(&mut m);
            let schur = Schur::<f64, Const<$d>>::try_new(m, f64::EPSILON, 10_000)?;
            let (_, t) = schur.unpack();
            quasi_triangular_eigenvalues(|i, j| t[(i, j)], $d)
        }};
    }
    if a.iter().flatten().any(|v| !v.is_finite()) {
        return None;
    }
    match n {
        1 => {
            let mut out = [(0.0, 0.0); MAX_CLOSED_LOOP_ORDER];
            out[0] = (a[0][0], 0.0);
            Some(out)
        }
        2 => solve!(2),
        3 => solve!(3),
        4 => solve!(4),
        5 => solve!(5),
        6 => solve!(6),
        7 => solve!(7),
        8 => solve!(8),
        _ => None,
    }
}

/// Eigenvalues of a real quasi-upper-triangular (real Schur) matrix `t` of size `n`: 1 × 1
/// diagonal blocks are real eigenvalues, 2 × 2 blocks (non-zero subdiagonal) give a real pair or
/// a complex-conjugate pair. (nalgebra's own `complex_eigenvalues` assumes every 2 × 2 block has
/// a negative discriminant and returns NaN when rounding makes it zero or positive, which
/// happens for the repeated poles here.) `None` if a result is not finite.
fn quasi_triangular_eigenvalues(
    t: impl Fn(usize, usize) -> f64,
    n: usize,
) -> Option<[(f64, f64); MAX_CLOSED_LOOP_ORDER]> {
    let n = n.min(MAX_CLOSED_LOOP_ORDER);
    let mut out = [(0.0f64, 0.0f64); MAX_CLOSED_LOOP_ORDER];
    let mut m = 0;
    while m < n {
        if m + 1 < n && t(m + 1, m) != 0.0 {
            let (a, b, c, d) = (t(m, m), t(m, m + 1), t(m + 1, m), t(m + 1, m + 1));
            let half_trace = 0.5 * (a + d);
            let half_diff = 0.5 * (a - d);
            let disc = half_diff * half_diff + b * c;
            if disc >= 0.0 {
                let r = libm::sqrt(disc);
                out[m] = (half_trace + r, 0.0);
                out[m + 1] = (half_trace - r, 0.0);
            } else {
                let r = libm::sqrt(-disc);
                out[m] = (half_trace, r);
                out[m + 1] = (half_trace, -r);
            }
            m += 2;
        } else {
            out[m] = (t(m, m), 0.0);
            m += 1;
        }
    }
    if out.iter().all(|&(re, im)| re.is_finite() && im.is_finite()) {
        Some(out)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DESIGNS: [(f64, f64, f64); 5] = [
        (1.5, 5.0, 130.0),
        (1.0, 2.0, 20.0),
        (0.7, 3.0, 15.0),
        (0.3, 10.0, 40.0),
        (2.0, 1.0, 5.0),
    ];

    /// Requested poles plus −k, as (re, im).
    fn expected(d: &ObserverDesign, k: f64) -> ([(f64, f64); 8], usize) {
        let poles = d.continuous_poles().unwrap();
        let n = d.extended_states + 1;
        let mut out = [(0.0, 0.0); 8];
        out[..n].copy_from_slice(&poles[..n]);
        out[n] = (-k, 0.0);
        (out, n + 1)
    }

    fn matches(got: &[(f64, f64)], want: &[(f64, f64)], rel: f64) -> bool {
        want.iter().all(|w| {
            let scale = (w.0 * w.0 + w.1 * w.1).sqrt().max(1e-9);
            got.iter()
                .any(|g| ((g.0 - w.0).powi(2) + (g.1 - w.1).powi(2)).sqrt() <= rel * scale)
        })
    }

    #[test]
    fn paper_simulation_matrix_layout() {
        let (a, size) = closed_loop_matrix(&ObserverDesign::paper_simulation(), 2.0).unwrap();
        assert_eq!(size, 5);
        let want = [
            [-275.0, 1.0, 0.0, 0.0, 0.0],
            [-20825.0, 0.0, 1.0, 0.0, 0.0],
            [-260000.0, 0.0, 0.0, 1.0, 0.0],
            [-422500.0, 0.0, 0.0, 0.0, 0.0],
            [275.0, 0.0, 0.0, 0.0, -2.0],
        ];
        for i in 0..8 {
            for j in 0..8 {
                let w = if i < 5 && j < 5 { want[i][j] } else { 0.0 };
                assert_eq!(a[i][j], w, "({i},{j})");
            }
        }
    }

    #[test]
    fn eigenvalues_are_observer_poles_and_minus_k() {
        for p in 1..=MAX_EXTENDED_STATES {
            for &(z, wn, pd) in &DESIGNS {
                for &k in &[0.5, 3.0, 50.0] {
                    let d = ObserverDesign::new(p, z, wn, pd).unwrap();
                    let (eig, size) = closed_loop_eigenvalues(&d, k).unwrap();
                    assert_eq!(size, p + 2);
                    let (want, n) = expected(&d, k);
                    // Repeated poles split by ≈ ε^(1/m): a relative tolerance of 1e−2 covers
                    // m ≤ 5; simple poles are much more accurate (checked next).
                    assert!(
                        matches(&eig[..size], &want[..n], 1e-2),
                        "p={p} ({z},{wn},{pd}) k={k}: {:?} vs {:?}",
                        &eig[..size],
                        &want[..n]
                    );
                    assert!(is_hurwitz(&d, k).unwrap());
                    assert!(is_hurwitz_routh(&d, k).unwrap());
                }
            }
        }
        // Simple poles only (p = 2: the pair and one p_d): tight.
        let d = ObserverDesign::new(2, 0.5, 4.0, 30.0).unwrap();
        let (eig, size) = closed_loop_eigenvalues(&d, 7.0).unwrap();
        let (want, n) = expected(&d, 7.0);
        assert!(matches(&eig[..size], &want[..n], 1e-9));
    }

    #[test]
    fn negative_or_zero_tracking_gain_is_not_hurwitz() {
        let d = ObserverDesign::paper_experiment();
        assert!(!is_hurwitz(&d, -1.0).unwrap());
        assert!(!is_hurwitz_routh(&d, -1.0).unwrap());
        assert!(!is_hurwitz_routh(&d, 0.0).unwrap());
        assert!(is_hurwitz(&d, 1.0).unwrap());
        let (eig, size) = closed_loop_eigenvalues(&d, -1.0).unwrap();
        assert!(eig[..size]
            .iter()
            .any(|e| (e.0 - 1.0).abs() < 1e-9 && e.1 == 0.0));
    }

    #[test]
    fn errors() {
        let d = ObserverDesign::paper_simulation();
        assert!(matches!(
            closed_loop_matrix(&d, f64::NAN),
            Err(StabilityError::NonFiniteTrackingGain { .. })
        ));
        let bad = ObserverDesign { damping: -1.0, ..d };
        assert_eq!(
            is_hurwitz(&bad, 1.0),
            Err(StabilityError::Observer(ObserverError::InvalidDamping {
                value: -1.0
            }))
        );
        let msg = format!(
            "{}",
            StabilityError::NonFiniteTrackingGain { value: 1.0 / 0.0 }
        );
        assert!(msg.contains("tracking_gain"));
    }

    #[test]
    fn characteristic_polynomial_of_a0() {
        // det(sI − A0) = observer polynomial · (s + k).
        let d = ObserverDesign::paper_experiment();
        let k = 3.0;
        let (a, size) = closed_loop_matrix(&d, k).unwrap();
        let (c, deg) = characteristic_polynomial(&a, size);
        assert_eq!(deg, 7);
        let g = [1.0, 84.0, 2724.0, 41920.0, 297600.0, 768000.0, 640000.0];
        let mut want = [0.0; 8];
        for i in 0..7 {
            want[i] += g[i];
            want[i + 1] += k * g[i];
        }
        for i in 0..8 {
            assert!(
                (c[i] - want[i]).abs() <= 1e-9 * want[i].abs().max(1.0),
                "{i}"
            );
        }
    }

    #[test]
    fn routh_hurwitz_known_polynomials() {
        assert!(routh_hurwitz(&[1.0, 1.0])); // s + 1
        assert!(!routh_hurwitz(&[1.0, -1.0])); // s − 1
        assert!(routh_hurwitz(&[1.0, 2.0, 1.0])); // (s + 1)²
        assert!(!routh_hurwitz(&[1.0, 0.0, 1.0])); // s² + 1 (marginal)
        assert!(routh_hurwitz(&[-1.0, -3.0, -2.0])); // −(s + 1)(s + 2)
        assert!(routh_hurwitz(&[1.0, 6.0, 11.0, 6.0])); // (s+1)(s+2)(s+3)
                                                        // s³ + s² + 2 s + 8 = (s + 2)(s² − s + 4): positive coefficients, unstable pair.
        assert!(!routh_hurwitz(&[1.0, 1.0, 2.0, 8.0]));
        assert!(!routh_hurwitz(&[]));
        assert!(!routh_hurwitz(&[1.0, f64::NAN]));
        assert!(routh_hurwitz(&[5.0]));
    }

    /// Descending coefficients of Π (s − r_k) for real roots.
    fn from_real_roots(roots: &[f64]) -> [f64; 9] {
        let mut c = [0.0; 9];
        c[0] = 1.0;
        for (k, &r) in roots.iter().enumerate() {
            for i in (1..=k + 1).rev() {
                c[i] -= r * c[i - 1];
            }
        }
        c
    }

    proptest! {
        #[test]
        fn routh_agrees_with_root_signs(
            roots in proptest::collection::vec(-10.0f64..10.0, 1..=8),
        ) {
            prop_assume!(roots.iter().all(|r| r.abs() > 0.05));
            let c = from_real_roots(&roots);
            let want = roots.iter().all(|&r| r < 0.0);
            prop_assert_eq!(routh_hurwitz(&c[..=roots.len()]), want);
        }

        #[test]
        fn random_designs_are_hurwitz_both_ways(
            p in 1usize..=MAX_EXTENDED_STATES,
            z in 0.1f64..3.0,
            wn in 0.5f64..60.0,
            pd in 1.0f64..300.0,
            k in 0.1f64..20.0,
        ) {
            let d = ObserverDesign::new(p, z, wn, pd).unwrap();
            prop_assert!(is_hurwitz(&d, k).unwrap());
            prop_assert!(is_hurwitz_routh(&d, k).unwrap());
            prop_assert!(!is_hurwitz(&d, -k).unwrap());
            prop_assert!(!is_hurwitz_routh(&d, -k).unwrap());
        }
    }
}
