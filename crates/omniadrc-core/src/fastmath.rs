//! Single-precision trigonometry for the control loop: [`sin_cos`], [`sin`], [`cos`] (and
//! [`atan2`]) in f32 arithmetic only.
//!
//! # Why
//!
//! `libm::sinf` / `libm::cosf` evaluate their kernels and their range reduction in f64. The
//! Cortex-M4F's FPU is single precision, so on the chip every f64 operation is a software
//! routine: one `sinf` costs about 1,800 instructions there, and a control step calls about ten
//! of them. The functions here use f32 operations only (a handful of FPU instructions each)
//! and no fused multiply-add (Rust never contracts `a * b + c`), so the host and the chip
//! execute the same IEEE operations in the same order and get **bit-identical** results.
//!
//! # Method
//!
//! * Range reduction by `π/2` (Cody–Waite): `k = round(x · 2/π)`, `r = x − k·π/2` with `π/2`
//!   split into five f32 constants `C1 + C2 + C3 + C4 + C5` (8, 11, 11, 11 and 24 significant
//!   bits; `π/2 − ΣCi ≈ −2.7·10⁻²⁴`). For `|k| < 2¹³` the products `k·C1 … k·C4` are exact,
//!   `x − k·C1` and then `− k·C2` are exact (Sterbenz, and a granularity argument: both
//!   operands are multiples of `2⁻²⁴` or coarser and the difference is below 1), and the
//!   remaining two subtractions are carried as an unevaluated sum `hi + lo` with Knuth's
//!   TwoSum, so `r` is the correctly reduced argument up to about `2⁻⁶⁰` absolute, then rounded
//!   once to f32. This keeps the relative accuracy even next to the zeros of sin and cos,
//!   where `|r|` is as small as about `10⁻⁸` for f32 inputs.
//! * Kernels on `|r| ≤ π/4`: the minimax polynomials of Cephes' `sinf` / `cosf`
//!   (`sin r = r + r³ P(r²)`, degree 7; `cos r = 1 − r²/2 + r⁴ Q(r²)`, degree 8), evaluated
//!   in Horner form; the quadrant `k mod 4` selects and signs them.
//! * `|x| < π/4` skips the reduction, and below `10⁻⁴` rad the results are `(x, 1)` (correctly
//!   rounded there; keeps the sign of `−0`).
//!
//! # Accuracy and range
//!
//! For `|x| ≤` [`FAST_TRIG_RANGE`] (12,800 rad) both results are within **2 ulp** of the exact
//! value (the f64 `sin` / `cos` of the same input, rounded to f32; ulp of that value, and
//! results below `2⁻¹²⁶` in magnitude within `2⁻¹⁴⁹` absolute). The tests check this on a dense
//! grid over `±10⁴` rad, at the f32 inputs closest to the multiples of `π/2` up to `10⁴` rad
//! (the hardest cases of the reduction) and by proptest; an ignored test checks every f32 in
//! `[0, 10⁴]` (measured worst case there: 1.56 ulp for sin, 1.55 ulp for cos; the odd / even
//! symmetry is exact, so negative inputs behave the same). Beyond `FAST_TRIG_RANGE`, and for NaN and ±∞, the functions fall back to
//! `libm::sinf` / `libm::cosf` (still deterministic, only slow); no loop quantity gets there
//! (headings are kept within a few turns, reference phases `ω t` stay far below it).
//!
//! `atan2` is `libm::atan2f`, whose FreeBSD implementation is already f32-only.

use core::f32::consts::FRAC_PI_4;

/// Largest `|x|` (rad) handled by the f32 reduction; beyond it `libm` is used.
pub const FAST_TRIG_RANGE: f32 = 12_800.0;

/// Below this `|x|` (rad), `sin x` rounds to `x` and `cos x` to 1 (`x²/6 < 2⁻²⁸`,
/// `x²/2 < 2⁻²⁵`).
const TINY: f32 = 1.0e-4;

/// `2/π` rounded to f32.
const FRAC_2_PI: f32 = core::f32::consts::FRAC_2_PI;

/// `1.5 · 2²³`: adding and subtracting it rounds an f32 of magnitude `< 2²²` to an integer
/// (round to nearest, ties to even).
const ROUND_MAGIC: f32 = 12_582_912.0;

/// `π/2 = C1 + C2 + C3 + C4 + C5 + O(2⁻⁷⁸)`; `C1` has 8 significant bits, `C2 … C4` 11, so
/// `k · Ci` is exact for `|k| < 2¹³`. Given as bit patterns (exact).
const PIO2_C1: f32 = f32::from_bits(0x3fc9_0000); // 0x1.92p+0 = 1.5703125
const PIO2_C2: f32 = f32::from_bits(0x39fd_a000); // 0x1.fb4p-12 ≈ 4.8375130e-4
const PIO2_C3: f32 = f32::from_bits(0x33a2_2000); // 0x1.444p-24 ≈ 7.5495336e-8
const PIO2_C4: f32 = f32::from_bits(0x2c34_6000); // 0x1.68cp-39 ≈ 2.5632829e-12
const PIO2_C5: f32 = f32::from_bits(0x248d_3132); // 0x1.1a6264p-54 ≈ 6.1232343e-17

/// `sin r` on `|r| ≤ π/4`: `r + r³ (S1 + r² (S2 + r² S3))` (Cephes `sinf`:
/// −1.6666654611e−1, 8.3321608736e−3, −1.9515295891e−4, rounded to f32).
const S1: f32 = f32::from_bits(0xbe2a_aaa3);
const S2: f32 = f32::from_bits(0x3c08_839e);
const S3: f32 = f32::from_bits(0xb94c_a1f9);

/// `cos r` on `|r| ≤ π/4`: `1 − r²/2 + r⁴ (Q1 + r² (Q2 + r² Q3))` (Cephes `cosf`:
/// 4.166664568298827e−2, −1.388731625493765e−3, 2.443315711809948e−5, rounded to f32).
const Q1: f32 = f32::from_bits(0x3d2a_aaa5);
const Q2: f32 = f32::from_bits(0xbab6_061a);
const Q3: f32 = f32::from_bits(0x37cc_f5ce);

/// `(sin r, cos r)` for `|r| ≤ π/4` (slightly beyond is fine: the reduction can overshoot by
/// an ulp).
#[inline(always)]
fn kernel(r: f32) -> (f32, f32) {
    let z = r * r;
    let s = ((S3 * z + S2) * z + S1) * z * r + r;
    let c = ((Q3 * z + Q2) * z + Q1) * z * z - 0.5 * z + 1.0;
    (s, c)
}

/// `a + b = s + e` exactly (Knuth's TwoSum; round to nearest, no FMA needed).
#[inline(always)]
fn two_sum(a: f32, b: f32) -> (f32, f32) {
    let s = a + b;
    let bb = s - a;
    let e = (a - (s - bb)) + (b - bb);
    (s, e)
}

/// `(sin x, cos x)` in f32 arithmetic only, `x` in rad (see the module documentation for the
/// method and the 2-ulp bound for `|x| ≤ FAST_TRIG_RANGE`).
#[inline]
pub fn sin_cos(x: f32) -> (f32, f32) {
    let ax = if x < 0.0 { -x } else { x };
    if ax < FRAC_PI_4 {
        if ax < TINY {
            // sin x = x and cos x = 1 once rounded (and sin(−0) = −0).
            return (x, 1.0);
        }
        return kernel(x);
    }
    if ax.is_nan() || ax > FAST_TRIG_RANGE {
        // Out of range, NaN or ±∞.
        return (libm::sinf(x), libm::cosf(x));
    }
    let k = (x * FRAC_2_PI + ROUND_MAGIC) - ROUND_MAGIC;
    // Exact steps (see the module documentation), then the tail as hi + lo.
    let r2 = (x - k * PIO2_C1) - k * PIO2_C2;
    let (hi, lo3) = two_sum(r2, -(k * PIO2_C3));
    let (hi, lo4) = two_sum(hi, -(k * PIO2_C4));
    let lo = (lo3 + lo4) - k * PIO2_C5;
    let r = hi + lo;
    let (s, c) = kernel(r);
    match (k as i32) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// `sin x` (rad), f32 only; the first component of [`sin_cos`].
#[inline]
pub fn sin(x: f32) -> f32 {
    sin_cos(x).0
}

/// `cos x` (rad), f32 only; the second component of [`sin_cos`].
#[inline]
pub fn cos(x: f32) -> f32 {
    sin_cos(x).1
}

/// `atan2(y, x)` in `[−π, π]` (rad): `libm::atan2f`, which is f32-only (FreeBSD `e_atan2f`), so
/// it is already cheap on the chip and identical on the host.
#[inline]
pub fn atan2(y: f32, x: f32) -> f32 {
    libm::atan2f(y, x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The error of `got` against the exact `want` in units of the last place of `want`
    /// rounded to f32 (subnormal results: in units of the smallest subnormal).
    fn ulp_error(got: f32, want: f64) -> f64 {
        let w = want as f32;
        let a = w.abs();
        let ulp = if a < f32::MIN_POSITIVE {
            f64::from(f32::from_bits(1))
        } else {
            let e = (a.to_bits() >> 23) as i32 - 127;
            libm::ldexp(1.0, e - 23)
        };
        (f64::from(got) - want).abs() / ulp
    }

    /// Largest (sin, cos) errors in ulp at `x`.
    fn errors(x: f32) -> (f64, f64) {
        let (s, c) = sin_cos(x);
        let xd = f64::from(x);
        (ulp_error(s, xd.sin()), ulp_error(c, xd.cos()))
    }

    const BOUND: f64 = 2.0;

    #[test]
    fn dense_grid_within_two_ulp() {
        let n = 400_000;
        let mut worst = (0.0f64, 0.0f64, 0.0f32);
        for i in -n..=n {
            let x = i as f32 * (1.0e4 / n as f32) + 1.234_567e-3;
            let (es, ec) = errors(x);
            if es.max(ec) > worst.0.max(worst.1) {
                worst = (es, ec, x);
            }
        }
        // And finely near the origin, where most loop angles are.
        for i in -100_000..=100_000 {
            let x = i as f32 * 7.0e-5;
            let (es, ec) = errors(x);
            if es.max(ec) > worst.0.max(worst.1) {
                worst = (es, ec, x);
            }
        }
        std::println!(
            "worst sin {} cos {} ulp at x = {}",
            worst.0,
            worst.1,
            worst.2
        );
        assert!(worst.0 <= BOUND && worst.1 <= BOUND, "{worst:?}");
    }

    #[test]
    fn hardest_reduction_cases_within_two_ulp() {
        // The f32 values nearest to k·π/2 (and their neighbours): there sin or cos is tiny and
        // the reduction cancels almost everything.
        let mut worst = 0.0f64;
        for k in 1..=6400i32 {
            let centre = (f64::from(k) * core::f64::consts::FRAC_PI_2) as f32;
            for d in -4i32..=4 {
                for x in [
                    f32::from_bits((centre.to_bits() as i32 + d) as u32),
                    -f32::from_bits((centre.to_bits() as i32 + d) as u32),
                ] {
                    let (es, ec) = errors(x);
                    worst = worst.max(es).max(ec);
                    assert!(es <= BOUND && ec <= BOUND, "x = {x}: {es} {ec}");
                }
            }
        }
        std::println!("worst near multiples of pi/2: {worst} ulp");
    }

    #[test]
    fn special_values() {
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        let (s, c) = sin_cos(-0.0);
        assert!(s == 0.0 && s.is_sign_negative() && c == 1.0);
        let (s, c) = sin_cos(f32::NAN);
        assert!(s.is_nan() && c.is_nan());
        let (s, c) = sin_cos(f32::INFINITY);
        assert!(s.is_nan() && c.is_nan());
        // Beyond the fast range: libm, still accurate.
        let x = 1.0e6f32;
        assert_eq!(sin_cos(x), (libm::sinf(x), libm::cosf(x)));
        assert_eq!(sin(1.0), sin_cos(1.0).0);
        assert_eq!(cos(1.0), sin_cos(1.0).1);
        assert_eq!(atan2(1.0, -1.0), libm::atan2f(1.0, -1.0));
        // Exact points of the quadrant logic.
        let (s, c) = sin_cos(core::f32::consts::FRAC_PI_2);
        assert!((s - 1.0).abs() <= f32::EPSILON && c.abs() < 1e-7);
        let (s, c) = sin_cos(core::f32::consts::PI);
        assert!(s.abs() < 1e-7 && (c + 1.0).abs() <= f32::EPSILON);
    }

    /// Every f32 in [0, 10⁴] (about 1.1·10⁹ inputs; minutes in a release build):
    /// `cargo test -p omniadrc-core --release fastmath -- --ignored`.
    #[test]
    #[ignore]
    fn exhaustive_up_to_ten_thousand() {
        let end = 1.0e4f32.to_bits();
        let (mut ws, mut wc) = (0.0f64, 0.0f64);
        for bits in (0..=end).step_by(1) {
            let x = f32::from_bits(bits);
            let (es, ec) = errors(x);
            ws = ws.max(es);
            wc = wc.max(ec);
            assert!(
                es <= BOUND && ec <= BOUND,
                "x = {x:e} ({bits:#x}): {es} {ec}"
            );
        }
        std::println!("exhaustive [0, 1e4]: worst sin {ws} ulp, cos {wc} ulp");
    }

    proptest! {
        #[test]
        fn random_inputs_within_two_ulp(x in -FAST_TRIG_RANGE..FAST_TRIG_RANGE) {
            let (es, ec) = errors(x);
            prop_assert!(es <= BOUND && ec <= BOUND, "x = {}: {} {}", x, es, ec);
        }

        #[test]
        fn odd_even_and_pythagoras(x in -1.0e4f32..1.0e4) {
            let (s, c) = sin_cos(x);
            let (sn, cn) = sin_cos(-x);
            prop_assert_eq!(sn, -s);
            prop_assert_eq!(cn, c);
            prop_assert!((s * s + c * c - 1.0).abs() < 4.0 * f32::EPSILON);
            prop_assert!(s.abs() <= 1.0 && c.abs() <= 1.0);
        }
    }
}
