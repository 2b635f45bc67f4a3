//! Wheel kinematics of a three-wheel omnidirectional base and command saturation
//! (`docs/method.md` §2).
//!
//! # Geometry
//!
//! Three omni wheels of radius `r` (m) sit at distance `L` (m) from the centre. Measured
//! counterclockwise from the body `+x` axis, wheel 1 sits at `δ`, wheel 2 at `π − δ` (these two
//! are the front pair, `δ` above the body x axis on either side, 30° for the paper's `δ = π/6`)
//! and wheel 3 at `3π/2` (the back), and every wheel drives along the counterclockwise tangent
//! of its mounting circle, so wheel 3 drives along body `+x`. A positive wheel speed `ω_i`
//! (rad/s) moves the contact point along that tangent. This gives the inverse kinematics
//! (body velocity → wheel speeds, what the firmware needs):
//!
//! ```text
//! r ω1 = −sin δ Vx + cos δ Vy + L W
//! r ω2 = −sin δ Vx − cos δ Vy + L W
//! r ω3 =        Vx            + L W
//! ```
//!
//! and its exact inverse, the paper's forward matrix (wheel speeds → body velocity):
//!
//! ```text
//! Vx = (r/2) (−ω1 − ω2 + 2 ω3)          / (1 + sin δ)
//! Vy = (r/2) ( ω1 − ω2)                 / cos δ
//! W  = (r/2) ( ω1 + ω2 + 2 sin δ ω3)    / (L (1 + sin δ))
//! ```
//!
//! The paper gives `δ = π/6` but not `r` and `L`: they are configuration.
//!
//! # Saturation
//!
//! [`VelocityLimits::saturate`] clamps each body component to its box limit (the paper's
//! experiments bound `Vx, Vy ∈ [−0.4, 0.4]` m/s and `W ∈ [−3.5, 3.5]` rad/s) and then, if a
//! wheel-speed limit is set and a wheel would exceed it, scales the whole (clamped) command down
//! uniformly, which keeps its direction. A command with a non-finite component becomes the zero
//! command (stop), so a NaN never reaches the motors.

use crate::angle::BodyVelocity;
use crate::fastmath::sin_cos;
use core::f32::consts::FRAC_PI_2;
use core::fmt;
use nalgebra::Vector3;

/// The paper's wheel mounting angle `δ = π/6` (rad).
pub const PAPER_DELTA: f32 = core::f32::consts::FRAC_PI_6;

/// Smallest accepted `cos δ` and `1 + sin δ`: below it the forward matrix is ill-conditioned.
const MIN_CONDITION: f32 = 1.0e-3;

/// Invalid kinematic parameters or velocity limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KinematicsError {
    /// The wheel radius `r` must be finite and > 0 (m).
    InvalidWheelRadius(f32),
    /// The base radius `L` (centre to wheel) must be finite and > 0 (m).
    InvalidBaseRadius(f32),
    /// `δ` must be finite with `cos δ ≥ 10⁻³` and `1 + sin δ ≥ 10⁻³`, i.e. within (−π/2, π/2).
    InvalidDelta(f32),
    /// A velocity limit must be > 0 (`+∞` means no limit); NaN is rejected.
    InvalidLimit {
        /// Which limit: `max_vx`, `max_vy`, `max_w` or `max_wheel_speed`.
        name: &'static str,
        /// The rejected value.
        value: f32,
    },
}

impl fmt::Display for KinematicsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidWheelRadius(r) => {
                write!(f, "wheel radius must be finite and > 0 m, got {r}")
            }
            Self::InvalidBaseRadius(l) => {
                write!(
                    f,
                    "base radius (centre to wheel) must be finite and > 0 m, got {l}"
                )
            }
            Self::InvalidDelta(d) => write!(
                f,
                "wheel angle delta must be finite and inside (-pi/2, pi/2) rad, got {d}"
            ),
            Self::InvalidLimit { name, value } => write!(
                f,
                "velocity limit {name} must be > 0 (inf for no limit), got {value}"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for KinematicsError {}

/// Kinematic parameters of the three-wheel omni base (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OmniKinematics {
    /// Wheel radius `r` (m), > 0.
    pub wheel_radius: f32,
    /// Distance `L` from the base centre to each wheel (m), > 0.
    pub base_radius: f32,
    /// Mounting angle `δ` of the front wheels (rad), in (−π/2, π/2); the paper uses π/6.
    pub delta: f32,
}

impl OmniKinematics {
    /// Validated parameters: `r > 0` m, `L > 0` m, `δ ∈ (−π/2, π/2)` rad, all finite.
    pub fn new(wheel_radius: f32, base_radius: f32, delta: f32) -> Result<Self, KinematicsError> {
        if !(wheel_radius.is_finite() && wheel_radius > 0.0) {
            return Err(KinematicsError::InvalidWheelRadius(wheel_radius));
        }
        if !(base_radius.is_finite() && base_radius > 0.0) {
            return Err(KinematicsError::InvalidBaseRadius(base_radius));
        }
        let (sin_delta, cos_delta) = sin_cos(delta);
        if !(delta.is_finite() && delta.abs() < FRAC_PI_2)
            || cos_delta < MIN_CONDITION
            || 1.0 + sin_delta < MIN_CONDITION
        {
            return Err(KinematicsError::InvalidDelta(delta));
        }
        Ok(Self {
            wheel_radius,
            base_radius,
            delta,
        })
    }

    /// Re-checks the (public) fields with the rules of [`OmniKinematics::new`].
    pub fn validate(&self) -> Result<(), KinematicsError> {
        Self::new(self.wheel_radius, self.base_radius, self.delta).map(|_| ())
    }

    /// Inverse kinematics: the wheel speeds `[ω1, ω2, ω3]` (rad/s) that realise the body velocity
    /// `u = [Vx, Vy, W]` (m/s, m/s, rad/s): `r ω1 = −sin δ Vx + cos δ Vy + L W`,
    /// `r ω2 = −sin δ Vx − cos δ Vy + L W`, `r ω3 = Vx + L W`.
    pub fn wheel_speeds(&self, u: &BodyVelocity) -> [f32; 3] {
        let (s, c) = sin_cos(self.delta);
        let inv_r = 1.0 / self.wheel_radius;
        let rot = self.base_radius * u.z;
        [
            (-s * u.x + c * u.y + rot) * inv_r,
            (-s * u.x - c * u.y + rot) * inv_r,
            (u.x + rot) * inv_r,
        ]
    }

    /// Forward kinematics (the paper's matrix): the body velocity `[Vx, Vy, W]`
    /// (m/s, m/s, rad/s) produced by the wheel speeds `[ω1, ω2, ω3]` (rad/s):
    /// `Vx = (r/2)(−ω1 − ω2 + 2ω3)/(1 + sin δ)`, `Vy = (r/2)(ω1 − ω2)/cos δ`,
    /// `W = (r/2)(ω1 + ω2 + 2 sin δ ω3)/(L (1 + sin δ))`.
    pub fn body_velocity(&self, wheels: &[f32; 3]) -> BodyVelocity {
        let (s, c) = sin_cos(self.delta);
        let half_r = 0.5 * self.wheel_radius;
        let [w1, w2, w3] = *wheels;
        Vector3::new(
            half_r * (-w1 - w2 + 2.0 * w3) / (1.0 + s),
            half_r * (w1 - w2) / c,
            half_r * (w1 + w2 + 2.0 * s * w3) / (self.base_radius * (1.0 + s)),
        )
    }
}

/// Scales wheel speeds (rad/s) down uniformly so that none exceeds `max` in magnitude.
///
/// Uniform scaling keeps the ratios between the wheels, hence the direction of the body
/// velocity. Nothing changes when all `|ω_i| ≤ max`. If any speed is non-finite, or `max` is NaN
/// or negative, all three become 0 (stop). `max = +∞` means no limit.
pub fn saturate_wheels(wheels: &mut [f32; 3], max: f32) {
    if wheels.iter().any(|w| !w.is_finite()) || max.is_nan() || max < 0.0 {
        *wheels = [0.0; 3];
        return;
    }
    let peak = wheels.iter().fold(0.0f32, |m, w| m.max(w.abs()));
    if peak > max {
        let scale = max / peak;
        for w in wheels.iter_mut() {
            // Clamp too, so rounding of the scaled value can never exceed the limit.
            *w = (*w * scale).clamp(-max, max);
        }
    }
}

/// Box limits on the body command and an optional wheel-speed limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityLimits {
    /// Largest `|Vx|` (m/s), > 0 (`f32::INFINITY` for none).
    pub max_vx: f32,
    /// Largest `|Vy|` (m/s), > 0 (`f32::INFINITY` for none).
    pub max_vy: f32,
    /// Largest `|W|` (rad/s), > 0 (`f32::INFINITY` for none).
    pub max_w: f32,
    /// Largest wheel speed `|ω_i|` (rad/s), `None` for no wheel limit.
    pub max_wheel_speed: Option<f32>,
}

impl VelocityLimits {
    /// The limits of the paper's experiments: `|Vx|, |Vy| ≤ 0.4` m/s, `|W| ≤ 3.5` rad/s, no
    /// wheel-speed limit.
    pub const fn paper_experiment() -> Self {
        Self {
            max_vx: 0.4,
            max_vy: 0.4,
            max_w: 3.5,
            max_wheel_speed: None,
        }
    }

    /// No limit at all (every bound `+∞`); non-finite commands still become zero.
    pub const fn unlimited() -> Self {
        Self {
            max_vx: f32::INFINITY,
            max_vy: f32::INFINITY,
            max_w: f32::INFINITY,
            max_wheel_speed: None,
        }
    }

    /// Checks that every limit is > 0 (or `+∞`) and not NaN.
    pub fn validate(&self) -> Result<(), KinematicsError> {
        let check = |name: &'static str, value: f32| {
            if value > 0.0 {
                Ok(())
            } else {
                Err(KinematicsError::InvalidLimit { name, value })
            }
        };
        check("max_vx", self.max_vx)?;
        check("max_vy", self.max_vy)?;
        check("max_w", self.max_w)?;
        if let Some(m) = self.max_wheel_speed {
            check("max_wheel_speed", m)?;
        }
        Ok(())
    }

    /// Saturates a body command (m/s, m/s, rad/s).
    ///
    /// 1. A command with any non-finite component becomes the zero command.
    /// 2. Each component is clamped to `[−max, max]` independently (box saturation: this step
    ///    may change the direction, as on the paper's robot).
    /// 3. If `max_wheel_speed` is set and the clamped command needs a wheel faster than it, the
    ///    whole command is multiplied by `max_wheel_speed / max_i |ω_i|` (direction-preserving),
    ///    so the fastest wheel runs exactly at the limit (up to f32 rounding).
    ///
    /// The limits are assumed valid ([`VelocityLimits::validate`]); the controllers check them at
    /// configuration.
    pub fn saturate(&self, u: &BodyVelocity, kin: &OmniKinematics) -> BodyVelocity {
        if !(u.x.is_finite() && u.y.is_finite() && u.z.is_finite()) {
            return BodyVelocity::zeros();
        }
        let clamped = Vector3::new(
            u.x.clamp(-self.max_vx, self.max_vx),
            u.y.clamp(-self.max_vy, self.max_vy),
            u.z.clamp(-self.max_w, self.max_w),
        );
        match self.max_wheel_speed {
            None => clamped,
            Some(max) => {
                let wheels = kin.wheel_speeds(&clamped);
                let peak = wheels.iter().fold(0.0f32, |m, w| m.max(w.abs()));
                if peak > max {
                    clamped * (max / peak)
                } else {
                    clamped
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn kin() -> OmniKinematics {
        OmniKinematics::new(0.05, 0.2, PAPER_DELTA).unwrap()
    }

    #[test]
    fn rejects_bad_parameters() {
        assert_eq!(
            OmniKinematics::new(0.0, 0.2, 0.5),
            Err(KinematicsError::InvalidWheelRadius(0.0))
        );
        assert!(matches!(
            OmniKinematics::new(0.05, f32::NAN, 0.5),
            Err(KinematicsError::InvalidBaseRadius(_))
        ));
        assert!(matches!(
            OmniKinematics::new(0.05, 0.2, FRAC_PI_2),
            Err(KinematicsError::InvalidDelta(_))
        ));
        assert!(matches!(
            OmniKinematics::new(0.05, 0.2, -FRAC_PI_2 + 1.0e-4),
            Err(KinematicsError::InvalidDelta(_))
        ));
        let e = OmniKinematics::new(-1.0, 0.2, 0.5).unwrap_err();
        assert!(format!("{e}").contains("wheel radius"));
        let mut l = VelocityLimits::paper_experiment();
        assert!(l.validate().is_ok());
        l.max_vy = f32::NAN;
        assert_eq!(
            l.validate().unwrap_err().to_string(),
            "velocity limit max_vy must be > 0 (inf for no limit), got NaN"
        );
        l.max_vy = 1.0;
        l.max_wheel_speed = Some(0.0);
        assert!(l.validate().is_err());
        assert!(VelocityLimits::unlimited().validate().is_ok());
    }

    #[test]
    fn pure_rotation_gives_equal_wheel_speeds() {
        let k = kin();
        let w = k.wheel_speeds(&Vector3::new(0.0, 0.0, 2.0));
        let expected = 0.2 * 2.0 / 0.05;
        for wi in w {
            assert!((wi - expected).abs() < 1e-5);
        }
    }

    #[test]
    fn velocity_along_wheel3_axle_leaves_it_still() {
        let k = kin();
        let w = k.wheel_speeds(&Vector3::new(0.0, 0.3, 0.0));
        assert_eq!(w[2], 0.0);
        assert!(w[0] > 0.0 && w[1] < 0.0);
        assert!((w[0] + w[1]).abs() < 1e-6);
    }

    #[test]
    fn matches_geometric_model() {
        // Contact-point velocity of a wheel at angle θ (radius L), projected on the tangent.
        let k = kin();
        let u = Vector3::new(0.3, -0.2, 1.1);
        let angles = [
            PAPER_DELTA,
            core::f32::consts::PI - PAPER_DELTA,
            1.5 * core::f32::consts::PI,
        ];
        let w = k.wheel_speeds(&u);
        for (i, th) in angles.iter().enumerate() {
            let (s, c) = (libm::sinf(*th), libm::cosf(*th));
            let contact = (u.x - u.z * k.base_radius * s, u.y + u.z * k.base_radius * c);
            let tangential = -s * contact.0 + c * contact.1;
            assert!(
                (tangential / k.wheel_radius - w[i]).abs() < 1e-4,
                "wheel {i}"
            );
        }
    }

    #[test]
    fn forward_matrix_is_the_spec_formula() {
        // Forward matrix columns against the spec's formula, evaluated independently in f64.
        let k = kin();
        let (r, l, d) = (0.05f64, 0.2f64, core::f64::consts::FRAC_PI_6);
        let wheels = [3.0f32, -1.5, 2.25];
        let (w1, w2, w3) = (3.0f64, -1.5f64, 2.25f64);
        let vx = r / 2.0 * (-w1 - w2 + 2.0 * w3) / (1.0 + d.sin());
        let vy = r / 2.0 * (w1 - w2) / d.cos();
        let om = r / 2.0 * (w1 + w2 + 2.0 * d.sin() * w3) / (l * (1.0 + d.sin()));
        let b = k.body_velocity(&wheels);
        assert!((b.x as f64 - vx).abs() < 1e-6);
        assert!((b.y as f64 - vy).abs() < 1e-6);
        assert!((b.z as f64 - om).abs() < 1e-5);
    }

    #[test]
    fn saturation_box_then_wheels() {
        let k = kin();
        let limits = VelocityLimits::paper_experiment();
        let s = limits.saturate(&Vector3::new(1.0, -0.1, -9.0), &k);
        assert_eq!(s, Vector3::new(0.4, -0.1, -3.5));
        assert_eq!(
            limits.saturate(&Vector3::new(f32::NAN, 0.1, 0.1), &k),
            BodyVelocity::zeros()
        );
        assert_eq!(
            limits.saturate(&Vector3::new(f32::INFINITY, 0.1, 0.1), &k),
            BodyVelocity::zeros()
        );
        let wl = VelocityLimits {
            max_wheel_speed: Some(5.0),
            ..limits
        };
        let u = Vector3::new(0.3, 0.2, 0.5);
        let s = wl.saturate(&u, &k);
        let w = k.wheel_speeds(&s);
        let peak = w.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!((peak - 5.0).abs() < 1e-4, "{peak}");
        // Direction preserved: s is parallel to u.
        assert!(s.cross(&u).norm() < 1e-6);
        // Under the limit: unchanged.
        let small = Vector3::new(0.01, 0.0, 0.0);
        assert_eq!(wl.saturate(&small, &k), small);
    }

    #[test]
    fn wheel_saturation() {
        let mut w = [10.0, -20.0, 5.0];
        saturate_wheels(&mut w, 10.0);
        assert_eq!(w, [5.0, -10.0, 2.5]);
        let mut w = [1.0, -2.0, 0.5];
        saturate_wheels(&mut w, 10.0);
        assert_eq!(w, [1.0, -2.0, 0.5]);
        let mut w = [1.0, f32::NAN, 0.5];
        saturate_wheels(&mut w, 10.0);
        assert_eq!(w, [0.0; 3]);
    }

    proptest! {
        #[test]
        fn round_trip_body_wheel_body(
            vx in -2.0f32..2.0, vy in -2.0f32..2.0, w in -10.0f32..10.0,
            r in 0.01f32..0.2, l in 0.05f32..0.5, d in -1.2f32..1.2,
        ) {
            let k = OmniKinematics::new(r, l, d).unwrap();
            let u = Vector3::new(vx, vy, w);
            let back = k.body_velocity(&k.wheel_speeds(&u));
            prop_assert!((back - u).norm() < 1e-3 * (1.0 + u.norm()), "{:?} {:?}", u, back);
            let wheels = [20.0 * vx, 20.0 * vy, 2.0 * w];
            let again = k.wheel_speeds(&k.body_velocity(&wheels));
            for i in 0..3 {
                prop_assert!((again[i] - wheels[i]).abs() < 1e-3 * 50.0, "{:?} {:?}", wheels, again);
            }
        }

        #[test]
        fn saturation_respects_limits(
            vx in -5.0f32..5.0, vy in -5.0f32..5.0, w in -20.0f32..20.0, m in 0.5f32..50.0,
        ) {
            let k = kin();
            let lim = VelocityLimits { max_wheel_speed: Some(m), ..VelocityLimits::paper_experiment() };
            let s = lim.saturate(&Vector3::new(vx, vy, w), &k);
            prop_assert!(s.x.abs() <= 0.4 && s.y.abs() <= 0.4 && s.z.abs() <= 3.5);
            for wi in k.wheel_speeds(&s) {
                prop_assert!(wi.abs() <= m * (1.0 + 1e-5));
            }
        }
    }
}
