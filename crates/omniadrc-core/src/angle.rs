//! Angles, the planar rotation `R(ψ)` and body ↔ world conversions (`docs/method.md` §1).
//!
//! The pose of the robot is `ξ = [x, y, ψ]` in the world frame (metres, metres, radians) and the
//! command is the body-frame velocity `U = [Vx, Vy, W]` (m/s, m/s, rad/s). The plant is
//! `ξ̇ = R(ψ) U(t − τ) + F(t)` with
//!
//! ```text
//! R(ψ) = [[cos ψ, −sin ψ, 0],
//!         [sin ψ,  cos ψ, 0],
//!         [0,      0,     1]]        R(ψ)⁻¹ = R(ψ)ᵀ
//! ```
//!
//! Headings are kept *continuous* where they are states (observer estimates, tangent
//! references through [`unwrap_near`] / [`AngleUnwrapper`]) and *wrapped* to `(−π, π]` where
//! they are differences (errors, innovations: [`wrap_angle`], [`pose_error`]).
//!
//! All trigonometry goes through [`crate::fastmath`] (f32 only, bit-identical on host and chip).

use crate::fastmath::{sin, sin_cos};
use core::f32::consts::{PI, TAU};
use nalgebra::{Matrix3, Vector3};

/// A pose `ξ = [x, y, ψ]` in the world frame: metres, metres, radians.
pub type Pose = Vector3<f32>;

/// A body-frame velocity command `U = [Vx, Vy, W]`: m/s, m/s, rad/s.
pub type BodyVelocity = Vector3<f32>;

/// Wraps an angle (rad) to the half-open interval `(−π, π]`.
///
/// Exactly: the result is `a − 2πk` (with `2π` the f32 value [`TAU`]) for the integer `k` that
/// puts it in `(−π, π]`; `π` stays `π` and `−π` maps to `π`. The reduction uses the IEEE
/// remainder, which is exact in f32, so the result is in range for every finite input, however
/// large. Non-finite input (NaN, ±∞) returns NaN. An angle already in `(−π, π]` (the common
/// case: differences of nearby headings) is returned as is without the remainder (the same
/// result, cheaper).
pub fn wrap_angle(a: f32) -> f32 {
    if a > -PI && a <= PI {
        return a;
    }
    if !a.is_finite() {
        return f32::NAN;
    }
    // remainderf is exact and lies in [−π, π] (|r| ≤ TAU / 2 = PI exactly in f32).
    let r = libm::remainderf(a, TAU);
    if r <= -PI {
        PI
    } else {
        r
    }
}

/// Returns `a + 2πk` for the integer `k` that makes it closest to `previous` (rad).
///
/// `unwrap_near(a, previous) = previous + wrap_angle(a − previous)`, so the result differs from
/// `previous` by at most `π`. Use it to turn a wrapped heading series into a continuous one.
/// Non-finite input returns NaN.
pub fn unwrap_near(a: f32, previous: f32) -> f32 {
    previous + wrap_angle(a - previous)
}

/// Stateful unwrapping of a heading series: every output is the input plus a multiple of `2π`,
/// and consecutive outputs differ by at most `π` (rad).
///
/// The first value passes through unchanged; later values go through [`unwrap_near`] with the
/// previous output. A non-finite input returns NaN and leaves the state untouched.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AngleUnwrapper {
    previous: Option<f32>,
}

impl AngleUnwrapper {
    /// An unwrapper with no history: the next value passes through unchanged.
    pub const fn new() -> Self {
        Self { previous: None }
    }

    /// Unwraps `a` (rad) against the previous output.
    pub fn unwrap(&mut self, a: f32) -> f32 {
        if !a.is_finite() {
            return f32::NAN;
        }
        let out = match self.previous {
            None => a,
            Some(p) => unwrap_near(a, p),
        };
        self.previous = Some(out);
        out
    }

    /// The last output, if any (rad).
    pub fn previous(&self) -> Option<f32> {
        self.previous
    }

    /// Forgets the history.
    pub fn reset(&mut self) {
        self.previous = None;
    }
}

/// The rotation matrix `R(ψ)` of the plant (body frame → world frame), `ψ` in rad.
pub fn rotation(psi: f32) -> Matrix3<f32> {
    let (s, c) = sin_cos(psi);
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// `R(ψ) u`: a body-frame velocity (m/s, m/s, rad/s) expressed in the world frame.
pub fn body_to_world(psi: f32, u: &BodyVelocity) -> Vector3<f32> {
    let (s, c) = sin_cos(psi);
    Vector3::new(c * u.x - s * u.y, s * u.x + c * u.y, u.z)
}

/// `R(ψ)ᵀ v`: a world-frame velocity (m/s, m/s, rad/s) expressed in the body frame.
pub fn world_to_body(psi: f32, v: &Vector3<f32>) -> BodyVelocity {
    let (s, c) = sin_cos(psi);
    Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)
}

/// `a − b` with the heading component wrapped to `(−π, π]` (m, m, rad).
pub fn pose_error(a: &Pose, b: &Pose) -> Pose {
    Vector3::new(a.x - b.x, a.y - b.y, wrap_angle(a.z - b.z))
}

/// The pose after holding the body velocity `u` (m/s, m/s, rad/s) constant for `dt` seconds,
/// starting from `pose`: the exact solution of `ξ̇ = R(ψ) u` over one zero-order-hold sample.
///
/// The heading moves linearly, `ψ(s) = ψ0 + W s`, and the position integral is closed-form:
///
/// ```text
/// ∫_0^dt R(ψ0 + W s) ds [Vx, Vy]ᵀ = dt · sinc(W dt / 2) · R(ψ0 + W dt / 2) [Vx, Vy]ᵀ
/// ```
///
/// with `sinc(a) = sin(a) / a` (its series `1 − a²/6` below `|a| < 10⁻³`, where that is exact
/// in f32). The heading of the result is continuous (not wrapped).
pub fn integrate_body_velocity(pose: &Pose, u: &BodyVelocity, dt: f32) -> Pose {
    let half_turn = 0.5 * u.z * dt;
    let sinc = if half_turn.abs() < 1.0e-3 {
        1.0 - half_turn * half_turn / 6.0
    } else {
        sin(half_turn) / half_turn
    };
    let planar = Vector3::new(u.x, u.y, 0.0) * (dt * sinc);
    let moved = body_to_world(pose.z + half_turn, &planar);
    Vector3::new(pose.x + moved.x, pose.y + moved.y, pose.z + u.z * dt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn wrap_boundaries() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert_eq!(wrap_angle(0.0), 0.0);
        assert_eq!(wrap_angle(TAU), 0.0);
        assert!((wrap_angle(3.0 * PI).abs() - PI).abs() < 1e-6);
        assert!(wrap_angle(-3.0 * PI) > -PI);
        assert!((wrap_angle(1.5 * PI) + 0.5 * PI).abs() < 1e-6);
        assert!(wrap_angle(f32::NAN).is_nan());
        assert!(wrap_angle(f32::INFINITY).is_nan());
        assert!(wrap_angle(1.0e30).abs() <= PI);
    }

    #[test]
    fn rotation_matches_helpers_and_is_orthogonal() {
        for k in 0..50 {
            let psi = -7.0 + 0.3 * k as f32;
            let r = rotation(psi);
            let u = Vector3::new(0.3, -1.2, 0.7);
            let w = body_to_world(psi, &u);
            assert!((r * u - w).norm() < 1e-6);
            assert!((r.transpose() * w - world_to_body(psi, &w)).norm() < 1e-6);
            assert!((world_to_body(psi, &w) - u).norm() < 1e-5);
            assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-6);
        }
        // R(π/2) turns body +x into world +y.
        let w = body_to_world(PI / 2.0, &Vector3::new(1.0, 0.0, 0.0));
        assert!((w - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-6);
    }

    #[test]
    fn zoh_integral_matches_fine_euler() {
        let start = Vector3::new(0.3, -0.2, 2.5);
        for u in [
            Vector3::new(0.4, -0.1, 3.5),
            Vector3::new(0.2, 0.3, 0.0),
            Vector3::new(-0.3, 0.1, -1.0e-5),
        ] {
            let dt = 0.05f32;
            let exact = integrate_body_velocity(&start, &u, dt);
            // Independent oracle: 20 000 f64 Euler sub-steps.
            let (mut x, mut y, mut psi) = (0.3f64, -0.2f64, 2.5f64);
            let n = 20_000;
            let h = dt as f64 / n as f64;
            for _ in 0..n {
                x += h * (psi.cos() * u.x as f64 - psi.sin() * u.y as f64);
                y += h * (psi.sin() * u.x as f64 + psi.cos() * u.y as f64);
                psi += h * u.z as f64;
            }
            assert!((exact.x as f64 - x).abs() < 2e-6, "{exact:?} {x}");
            assert!((exact.y as f64 - y).abs() < 2e-6);
            assert!((exact.z as f64 - psi).abs() < 2e-6);
        }
    }

    #[test]
    fn pose_error_wraps_heading_only() {
        let e = pose_error(&Vector3::new(1.0, 2.0, 3.0), &Vector3::new(0.5, -1.0, -3.0));
        assert_eq!(e.x, 0.5);
        assert_eq!(e.y, 3.0);
        assert!((e.z - (6.0 - TAU)).abs() < 1e-6);
    }

    #[test]
    fn unwrapper_makes_series_continuous() {
        let mut u = AngleUnwrapper::new();
        let mut prev = u.unwrap(wrap_angle(0.0));
        for k in 1..2000 {
            let truth = 0.01 * k as f32;
            let out = u.unwrap(wrap_angle(truth));
            assert!((out - prev).abs() <= PI);
            assert!((out - truth).abs() < 1e-3, "{out} vs {truth}");
            prev = out;
        }
        assert!(u.unwrap(f32::NAN).is_nan());
        assert_eq!(u.previous(), Some(prev));
        u.reset();
        assert_eq!(u.unwrap(10.0), 10.0);
    }

    proptest! {
        #[test]
        fn wrap_in_range_and_idempotent(a in -1.0e6f32..1.0e6) {
            let w = wrap_angle(a);
            prop_assert!(w > -PI && w <= PI);
            prop_assert_eq!(wrap_angle(w), w);
            // a − w is exactly a multiple of the f32 2π (checked in f64, where it is exact).
            let k = (f64::from(a) - f64::from(w)) / f64::from(TAU);
            prop_assert!((k - libm::round(k)).abs() < 1e-9);
        }

        #[test]
        fn wrap_fast_path_is_the_remainder(a in -PI..=PI) {
            // In range, the early return gives exactly what the IEEE remainder gives.
            let r = libm::remainderf(a, TAU);
            let slow = if r <= -PI { PI } else { r };
            prop_assert_eq!(wrap_angle(a).to_bits(), slow.to_bits());
        }

        #[test]
        fn wrap_is_2pi_periodic(a in -100.0f32..100.0, k in -20i32..20) {
            let shifted = a + k as f32 * TAU;
            let d = wrap_angle(wrap_angle(shifted) - wrap_angle(a));
            prop_assert!(d.abs() < 1e-4, "{} {}", a, k);
        }

        #[test]
        fn unwrap_near_is_closest(a in -50.0f32..50.0, p in -50.0f32..50.0) {
            let u = unwrap_near(a, p);
            prop_assert!((u - p).abs() <= PI + 1e-4);
            prop_assert!(wrap_angle(u - a).abs() < 1e-3);
        }
    }
}
