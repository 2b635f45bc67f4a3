//! Reference trajectories `ξ*(t)` with exact analytic first derivatives `ξ̇*(t)`
//! (`docs/method.md` §5, §6).
//!
//! The controllers need the reference ahead of time (`ξ*(t + τ)`, `ξ̇*(t + τ)`), so a reference
//! is a closed-form function of time, evaluated in f32 with [`crate::fastmath`].
//!
//! The Lissajous family
//!
//! ```text
//! x*(t) = c_x + a_x cos(ω_x t + φ_x)       ẋ* = −a_x ω_x sin(ω_x t + φ_x)
//! y*(t) = c_y + a_y sin(ω_y t + φ_y)       ẏ* =  a_y ω_y cos(ω_y t + φ_y)
//! ```
//!
//! covers the ellipse and the circle (`ω_x = ω_y`, `φ_x = φ_y`) and the figure-eight
//! (`ω_y = 2 ω_x`), among them both curves of the paper.
//!
//! # Heading
//!
//! [`Heading::Fixed`] keeps `ψ*` constant (`ψ̇* = 0`). [`Heading::Tangent`] points the robot
//! along the path: `ψ* = atan2(ẏ*, ẋ*)` and, exactly, `ψ̇* = (ẋ* ÿ* − ẏ* ẍ*) / (ẋ*² + ẏ*²)`;
//! where the planar speed is (nearly) zero (`ẋ*² + ẏ*² < 10⁻¹²` m²/s²) the tangent is undefined
//! and the sample gives `ψ* = atan2(ẏ*, ẋ*)` (whatever `libm` returns, 0 at rest) with `ψ̇* = 0`.
//!
//! [`Reference::sample`] returns the tangent heading wrapped to `(−π, π]`: a single sample has no
//! history. That is safe for the controllers, which use `ψ*` only through `R(ψ*)` and through
//! wrapped differences. For a continuous series (plots, logs, metrics against an unwrapped
//! pose) use [`ReferenceSampler`] or [`Reference::sample_continuous`], which add the multiple of
//! `2π` that keeps `ψ*` within `π` of the previous value.

/// The start blend's limits and the reference's errors, defined with the wire format that
/// carries the limits (`omniadrc_protocol::settings`).
pub use omniadrc_protocol::settings::{BlendLimits, ReferenceError};

use crate::angle::{unwrap_near, Pose};
use crate::fastmath::{atan2, sin_cos};
use core::f32::consts::PI;
use nalgebra::Vector3;

/// Below this squared planar speed (m²/s²) the tangent heading is treated as undefined.
const MIN_TANGENT_SPEED_SQUARED: f32 = 1.0e-12;

/// One sample of the reference: world-frame pose and velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceSample {
    /// `ξ* = [x*, y*, ψ*]` (m, m, rad).
    pub pose: Pose,
    /// `ξ̇* = [ẋ*, ẏ*, ψ̇*]` (m/s, m/s, rad/s), the exact derivative of `pose`.
    pub velocity: Vector3<f32>,
}

/// How the reference heading `ψ*` is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Heading {
    /// A constant heading (rad).
    Fixed(f32),
    /// Tangent to the path: `ψ* = atan2(ẏ*, ẋ*)`.
    Tangent,
}

/// A reference trajectory, evaluated at any time `t` (s) by [`Reference::sample`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reference {
    /// Stand still at a pose (m, m, rad); zero velocity.
    Constant(Pose),
    /// `x* = c_x + a_x cos(ω_x t + φ_x)`, `y* = c_y + a_y sin(ω_y t + φ_y)`, heading per
    /// [`Heading`].
    Lissajous {
        /// `c_x` (m).
        center_x: f32,
        /// `c_y` (m).
        center_y: f32,
        /// `a_x` (m).
        amplitude_x: f32,
        /// `a_y` (m).
        amplitude_y: f32,
        /// `ω_x` (rad/s).
        frequency_x: f32,
        /// `ω_y` (rad/s).
        frequency_y: f32,
        /// `φ_x` (rad).
        phase_x: f32,
        /// `φ_y` (rad).
        phase_y: f32,
        /// Heading rule.
        heading: Heading,
    },
}

impl Reference {
    /// The simulation curve of the paper (sec. 4.1): `x* = 2 cos(πt/20)`, `y* = sin(πt/10)`,
    /// `ψ*` tangent to the path (period 40 s).
    pub fn paper_simulation() -> Self {
        Self::figure_eight(0.0, 0.0, 2.0, 1.0, PI / 20.0, Heading::Tangent)
    }

    /// The experiment curve of the paper (sec. 4.2): `x* = 0.5 cos(2πt/25)`,
    /// `y* = 0.5 sin(4πt/25)`, `ψ* = 0` (period 25 s).
    pub fn paper_experiment() -> Self {
        Self::figure_eight(0.0, 0.0, 0.5, 0.5, 2.0 * PI / 25.0, Heading::Fixed(0.0))
    }

    /// Ellipse `x* = c_x + a cos(ωt + φ)`, `y* = c_y + b sin(ωt + φ)` (m, m, rad/s, rad);
    /// counterclockwise for `ω > 0`.
    pub fn ellipse(
        center_x: f32,
        center_y: f32,
        semi_axis_x: f32,
        semi_axis_y: f32,
        frequency: f32,
        phase: f32,
        heading: Heading,
    ) -> Self {
        Self::Lissajous {
            center_x,
            center_y,
            amplitude_x: semi_axis_x,
            amplitude_y: semi_axis_y,
            frequency_x: frequency,
            frequency_y: frequency,
            phase_x: phase,
            phase_y: phase,
            heading,
        }
    }

    /// Circle of radius `radius` (m) about `(c_x, c_y)`, angular rate `ω` (rad/s), phase `φ`.
    pub fn circle(
        center_x: f32,
        center_y: f32,
        radius: f32,
        frequency: f32,
        phase: f32,
        heading: Heading,
    ) -> Self {
        Self::ellipse(
            center_x, center_y, radius, radius, frequency, phase, heading,
        )
    }

    /// Figure-eight `x* = c_x + a_x cos(ωt)`, `y* = c_y + a_y sin(2ωt)` (m, rad/s).
    pub fn figure_eight(
        center_x: f32,
        center_y: f32,
        amplitude_x: f32,
        amplitude_y: f32,
        frequency: f32,
        heading: Heading,
    ) -> Self {
        Self::Lissajous {
            center_x,
            center_y,
            amplitude_x,
            amplitude_y,
            frequency_x: frequency,
            frequency_y: 2.0 * frequency,
            phase_x: 0.0,
            phase_y: 0.0,
            heading,
        }
    }

    /// Checks that every parameter is finite.
    pub fn validate(&self) -> Result<(), ReferenceError> {
        let check = |name: &'static str, value: f32| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(ReferenceError::NonFinite { name, value })
            }
        };
        match *self {
            Self::Constant(p) => {
                check("x", p.x)?;
                check("y", p.y)?;
                check("psi", p.z)
            }
            Self::Lissajous {
                center_x,
                center_y,
                amplitude_x,
                amplitude_y,
                frequency_x,
                frequency_y,
                phase_x,
                phase_y,
                heading,
            } => {
                check("center_x", center_x)?;
                check("center_y", center_y)?;
                check("amplitude_x", amplitude_x)?;
                check("amplitude_y", amplitude_y)?;
                check("frequency_x", frequency_x)?;
                check("frequency_y", frequency_y)?;
                check("phase_x", phase_x)?;
                check("phase_y", phase_y)?;
                if let Heading::Fixed(psi) = heading {
                    check("heading", psi)?;
                }
                Ok(())
            }
        }
    }

    /// `ξ*(t)` and `ξ̇*(t)` at time `t` (s); a tangent heading is wrapped to `(−π, π]` (see the
    /// module documentation).
    pub fn sample(&self, t: f32) -> ReferenceSample {
        match *self {
            Self::Constant(pose) => ReferenceSample {
                pose,
                velocity: Vector3::zeros(),
            },
            Self::Lissajous {
                center_x,
                center_y,
                amplitude_x,
                amplitude_y,
                frequency_x,
                frequency_y,
                phase_x,
                phase_y,
                heading,
            } => {
                let ax = frequency_x * t + phase_x;
                let ay = frequency_y * t + phase_y;
                let (sx, cx) = sin_cos(ax);
                let (sy, cy) = sin_cos(ay);
                let x = center_x + amplitude_x * cx;
                let y = center_y + amplitude_y * sy;
                let dx = -amplitude_x * frequency_x * sx;
                let dy = amplitude_y * frequency_y * cy;
                let (psi, dpsi) = match heading {
                    Heading::Fixed(psi) => (psi, 0.0),
                    Heading::Tangent => {
                        let ddx = -amplitude_x * frequency_x * frequency_x * cx;
                        let ddy = -amplitude_y * frequency_y * frequency_y * sy;
                        let speed2 = dx * dx + dy * dy;
                        let psi = atan2(dy, dx);
                        if speed2 < MIN_TANGENT_SPEED_SQUARED {
                            (psi, 0.0)
                        } else {
                            (psi, (dx * ddy - dy * ddx) / speed2)
                        }
                    }
                };
                ReferenceSample {
                    pose: Vector3::new(x, y, psi),
                    velocity: Vector3::new(dx, dy, dpsi),
                }
            }
        }
    }

    /// Like [`Reference::sample`], with `ψ*` shifted by the multiple of `2π` that brings it
    /// closest to `previous_psi` (rad), so that a series sampled finely enough is continuous.
    pub fn sample_continuous(&self, t: f32, previous_psi: f32) -> ReferenceSample {
        let mut s = self.sample(t);
        s.pose.z = unwrap_near(s.pose.z, previous_psi);
        s
    }
}

/// Samples a [`Reference`] as a series with a continuous heading: each `ψ*` is unwrapped
/// against the previous sample's (the first sample is taken as is).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceSampler {
    reference: Reference,
    previous_psi: Option<f32>,
}

impl ReferenceSampler {
    /// A sampler with no history.
    pub fn new(reference: Reference) -> Self {
        Self {
            reference,
            previous_psi: None,
        }
    }

    /// The sample at `t` (s), heading continuous with the previous call.
    pub fn sample(&mut self, t: f32) -> ReferenceSample {
        let s = match self.previous_psi {
            None => self.reference.sample(t),
            Some(p) => self.reference.sample_continuous(t, p),
        };
        self.previous_psi = Some(s.pose.z);
        s
    }

    /// The reference being sampled.
    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    /// Forgets the heading history.
    pub fn reset(&mut self) {
        self.previous_psi = None;
    }
}

/// How the reference starts (see [`StartBlend`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferenceStart {
    /// The curve as it is from `t = 0` (the paper's).
    Curve,
    /// Begin at the robot's first measured pose and join the curve smoothly.
    Blend(BlendLimits),
}

impl ReferenceStart {
    /// Checks the blend's limits.
    pub fn validate(&self) -> Result<(), ReferenceError> {
        match self {
            Self::Curve => Ok(()),
            Self::Blend(l) => l.validate(),
        }
    }

    /// The blend's limits, `None` for [`ReferenceStart::Curve`] (the wire's `blend_start`).
    pub const fn blend_limits(&self) -> Option<BlendLimits> {
        match self {
            Self::Curve => None,
            Self::Blend(l) => Some(*l),
        }
    }
}

impl From<Option<BlendLimits>> for ReferenceStart {
    /// `Some`: [`ReferenceStart::Blend`]; `None`: [`ReferenceStart::Curve`].
    fn from(limits: Option<BlendLimits>) -> Self {
        limits.map_or(Self::Curve, Self::Blend)
    }
}

/// Candidate join times: `T · 1.25^k`, k < this (T … 87 T).
const BLEND_STRETCHES: usize = 21;
/// Samples of σ ∈ [0, 1] on which a candidate join is checked against the limits.
const BLEND_CHECKS: usize = 48;

/// The start blend of a reference: from the first measured pose `ξ_m` at `t_0`,
///
/// ```text
/// ξ*_b(t)  = ξ*(t) + w(σ) (ξ_m − ξ*(t)),       σ = (t − t_0) / T_b ∈ [0, 1]  (ξ*_b = ξ* after)
/// ξ̇*_b(t)  = (1 − w(σ)) ξ̇*(t) + w'(σ) (ξ_m − ξ*(t)) / T_b      (exact: the controllers use
///                                                                 ξ̇*(t + τ))
/// w(σ)     = 1 − (10σ³ − 15σ⁴ + 6σ⁵)         (w(0) = 1, w(1) = 0; w', w'' zero at both ends)
/// ```
///
/// so the reference starts at the robot, **at rest** (the robot cannot move before its first
/// command arrives, τ later), and meets the curve at `t_0 + T_b` with the curve's velocity and
/// acceleration. The heading difference is wrapped, then kept continuous from its value at
/// `t_0` (valid while the curve turns by less than π during the join). The join time `T_b`
/// is the first of `T · 1.25^k` (k = 0 … 20) for which the blended reference, sampled at 48
/// points of the join, keeps its planar speed and acceleration and its heading rate and
/// acceleration within the [`BlendLimits`] (acceleration by differences of the exact
/// velocity); the last one if none does (a curve that itself exceeds the limits). It is
/// computed once, at the first measurement. f32, no heap: the same code on the board and in
/// the simulator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartBlend {
    start: ReferenceStart,
    measured: Pose,
    /// `ψ_m − ψ*(t_0)`, wrapped: the branch the heading difference is kept on.
    heading_offset: f32,
    t0: f32,
    inverse_duration: f32,
    started: bool,
}

impl StartBlend {
    /// A blend waiting for its first measurement ([`ReferenceStart::Curve`]: never active).
    pub fn new(start: ReferenceStart) -> Self {
        Self {
            start,
            measured: Pose::zeros(),
            heading_offset: 0.0,
            t0: 0.0,
            inverse_duration: 0.0,
            started: false,
        }
    }

    /// Forgets the start (the next [`begin`](Self::begin) sets it again).
    pub fn reset(&mut self) {
        *self = Self::new(self.start);
    }

    /// Whether the start has been set.
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// The join time `T_b` (s), 0 before the start or for [`ReferenceStart::Curve`].
    pub fn join_time(&self) -> f32 {
        if self.inverse_duration > 0.0 {
            1.0 / self.inverse_duration
        } else {
            0.0
        }
    }

    /// Sets the start: the robot measured at `measured` at `t0` (s) on the curve `reference`.
    /// Only the first call after construction or [`reset`](Self::reset) counts.
    pub fn begin(&mut self, t0: f32, measured: &Pose, reference: &Reference) {
        if self.started {
            return;
        }
        self.started = true;
        let ReferenceStart::Blend(limits) = self.start else {
            return;
        };
        self.measured = *measured;
        self.heading_offset = crate::angle::wrap_angle(measured.z - reference.sample(t0).pose.z);
        self.t0 = t0;
        let mut t = limits.duration;
        for k in 0..BLEND_STRETCHES {
            self.inverse_duration = 1.0 / t;
            if k + 1 == BLEND_STRETCHES || self.within(&limits, reference) {
                break;
            }
            t *= 1.25;
        }
    }

    /// Whether the blend with the current `inverse_duration` respects `limits`.
    fn within(&self, limits: &BlendLimits, reference: &Reference) -> bool {
        let t_b = 1.0 / self.inverse_duration;
        let h = t_b / BLEND_CHECKS as f32;
        let mut previous: Option<Vector3<f32>> = None;
        for i in 0..=BLEND_CHECKS {
            let t = self.t0 + h * i as f32;
            let v = self.apply(t, reference.sample(t)).velocity;
            if v.x * v.x + v.y * v.y > limits.max_speed * limits.max_speed
                || v.z.abs() > limits.max_turn_rate
            {
                return false;
            }
            if let Some(p) = previous {
                let a = (v - p) / h;
                if a.x * a.x + a.y * a.y > limits.max_acceleration * limits.max_acceleration
                    || a.z.abs() > limits.max_angular_acceleration
                {
                    return false;
                }
            }
            previous = Some(v);
        }
        true
    }

    /// `ξ*_b(t)`, `ξ̇*_b(t)` from the curve's sample at `t` (s).
    pub fn apply(&self, t: f32, curve: ReferenceSample) -> ReferenceSample {
        if self.inverse_duration == 0.0 {
            return curve;
        }
        let sigma = ((t - self.t0) * self.inverse_duration).max(0.0);
        if sigma >= 1.0 {
            return curve;
        }
        let s2 = sigma * sigma;
        let w = 1.0 - s2 * sigma * (10.0 + sigma * (-15.0 + 6.0 * sigma));
        let one = 1.0 - sigma;
        let dw = -30.0 * s2 * one * one * self.inverse_duration;
        let heading = unwrap_near(
            crate::angle::wrap_angle(self.measured.z - curve.pose.z),
            self.heading_offset,
        );
        let d = Vector3::new(
            self.measured.x - curve.pose.x,
            self.measured.y - curve.pose.y,
            heading,
        );
        ReferenceSample {
            pose: curve.pose + d * w,
            velocity: curve.velocity * (1.0 - w) + d * dw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::angle::wrap_angle;

    #[test]
    fn start_blend_begins_at_rest_at_the_robot_and_joins_the_curve_within_limits() {
        let r = Reference::paper_experiment();
        let limits = BlendLimits::DEFAULT;
        let mut b = StartBlend::new(ReferenceStart::Blend(limits));
        let measured = Pose::new(0.55, 0.061, core::f32::consts::FRAC_PI_2);
        assert_eq!(
            b.apply(0.0, r.sample(0.0)),
            r.sample(0.0),
            "inactive before begin"
        );
        b.begin(0.0, &measured, &r);
        let t_b = b.join_time();
        assert!(t_b >= limits.duration, "{t_b}");
        let s0 = b.apply(0.0, r.sample(0.0));
        assert!((s0.pose - measured).norm() < 1e-6, "{:?}", s0.pose);
        assert!(
            s0.velocity.norm() < 1e-6,
            "starts at rest: {:?}",
            s0.velocity
        );
        // Exact derivative (central differences), limits respected, curve joined.
        let h = 1e-3f32;
        let mut previous: Option<Vector3<f32>> = None;
        for k in 1..400 {
            let t = k as f32 * (t_b + 2.0) / 400.0;
            let v = b.apply(t, r.sample(t)).velocity;
            let fd = (b.apply(t + h, r.sample(t + h)).pose - b.apply(t - h, r.sample(t - h)).pose)
                / (2.0 * h);
            assert!((fd - v).abs().max() < 2e-3, "t = {t}: {fd:?} vs {v:?}");
            assert!(v.x.hypot(v.y) <= limits.max_speed * 1.01 && v.z.abs() <= limits.max_turn_rate);
            if let Some(p) = previous {
                let a = (v - p) / ((t_b + 2.0) / 400.0);
                assert!(
                    a.x.hypot(a.y) <= limits.max_acceleration * 1.1,
                    "t = {t}: {a:?}"
                );
            }
            previous = Some(v);
            if t >= t_b {
                assert_eq!(b.apply(t, r.sample(t)), r.sample(t));
            }
        }
        // The curve start is never active, and begin counts once.
        let mut c = StartBlend::new(ReferenceStart::Curve);
        c.begin(0.0, &measured, &r);
        assert_eq!(c.apply(1.0, r.sample(1.0)), r.sample(1.0));
        let mut again = b;
        again.begin(3.0, &Pose::zeros(), &r);
        assert_eq!(again, b);
        assert!(BlendLimits {
            max_speed: 0.0,
            ..limits
        }
        .validate()
        .is_err());
    }

    fn check_derivatives(r: &Reference, t0: f32, t1: f32) {
        // Central differences in f32 with h = 1e-3 s; the heading difference wrapped.
        let h = 1.0e-3f32;
        let n = 400;
        for k in 0..=n {
            let t = t0 + (t1 - t0) * k as f32 / n as f32;
            let a = r.sample(t - h);
            let b = r.sample(t + h);
            let s = r.sample(t);
            let fd = Vector3::new(
                (b.pose.x - a.pose.x) / (2.0 * h),
                (b.pose.y - a.pose.y) / (2.0 * h),
                wrap_angle(b.pose.z - a.pose.z) / (2.0 * h),
            );
            let err = (fd - s.velocity).abs();
            let tol = 2.0e-3 * (1.0 + s.velocity.norm());
            assert!(err.max() < tol, "t={t}: fd {fd:?} vs {:?}", s.velocity);
        }
    }

    #[test]
    fn paper_curves_values() {
        let s = Reference::paper_simulation().sample(5.0);
        assert!((s.pose.x - 2.0 * libm::cosf(PI / 4.0)).abs() < 1e-6);
        assert!((s.pose.y - libm::sinf(PI / 2.0)).abs() < 1e-6);
        let e = Reference::paper_experiment().sample(25.0 / 8.0);
        assert!((e.pose.x - 0.5 * libm::cosf(PI / 4.0)).abs() < 1e-6);
        assert!((e.pose.y - 0.5).abs() < 1e-6);
        assert_eq!(e.pose.z, 0.0);
        assert_eq!(e.velocity.z, 0.0);
        // At t = 0 the simulation curve moves along +y: ẋ = 0, ẏ = π/10.
        let s0 = Reference::paper_simulation().sample(0.0);
        assert!((s0.pose.z - PI / 2.0).abs() < 1e-6);
        assert!((s0.velocity.y - PI / 10.0).abs() < 1e-6);
    }

    #[test]
    fn derivatives_match_finite_differences() {
        check_derivatives(&Reference::paper_simulation(), 0.0, 40.0);
        check_derivatives(&Reference::paper_experiment(), 0.0, 25.0);
        check_derivatives(
            &Reference::ellipse(1.0, -0.5, 1.5, 0.7, 0.4, 0.3, Heading::Tangent),
            0.0,
            20.0,
        );
        check_derivatives(
            &Reference::circle(0.0, 0.0, 1.0, -0.5, 1.0, Heading::Fixed(0.7)),
            0.0,
            20.0,
        );
        check_derivatives(
            &Reference::figure_eight(0.0, 0.0, 1.0, 0.5, 0.3, Heading::Tangent),
            0.0,
            25.0,
        );
        let c = Reference::Constant(Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(c.sample(12.0).velocity, Vector3::zeros());
        assert_eq!(c.sample(12.0).pose, Vector3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn tangent_heading_points_along_velocity() {
        let r = Reference::paper_simulation();
        for k in 0..200 {
            let s = r.sample(0.2 * k as f32);
            let dir = Vector3::new(libm::cosf(s.pose.z), libm::sinf(s.pose.z), 0.0);
            let v = Vector3::new(s.velocity.x, s.velocity.y, 0.0);
            assert!((dir.cross(&v)).norm() < 1e-5 && dir.dot(&v) > 0.0);
        }
    }

    #[test]
    fn tangent_heading_is_continuous_over_a_period() {
        let r = Reference::paper_simulation();
        let mut sampler = ReferenceSampler::new(r);
        let dt = 0.005f32;
        let mut prev = sampler.sample(0.0);
        let mut total_turn = 0.0f32;
        for k in 1..=8000 {
            let t = k as f32 * dt;
            let s = sampler.sample(t);
            let step = s.pose.z - prev.pose.z;
            // Continuous: the step matches ψ̇* dt, no 2π jumps.
            assert!(
                (step - 0.5 * (s.velocity.z + prev.velocity.z) * dt).abs() < 1e-3,
                "t={t}: step {step}"
            );
            total_turn += step;
            prev = s;
        }
        // A figure-eight turns one way and then back: net heading change over a period is 0.
        assert!(total_turn.abs() < 1e-3, "{total_turn}");
        let direct = r.sample_continuous(40.0, prev.pose.z);
        assert!((direct.pose.z - prev.pose.z).abs() < 1e-6);
    }

    #[test]
    fn zero_speed_tangent_is_defined() {
        let r = Reference::circle(0.0, 0.0, 0.0, 1.0, 0.0, Heading::Tangent);
        let s = r.sample(1.0);
        assert!(s.pose.z.is_finite());
        assert_eq!(s.velocity.z, 0.0);
    }

    #[test]
    fn validation() {
        assert!(Reference::paper_simulation().validate().is_ok());
        let bad = Reference::circle(0.0, 0.0, f32::NAN, 1.0, 0.0, Heading::Tangent);
        let e = bad.validate().unwrap_err();
        assert!(e.to_string().contains("amplitude_x"));
        assert!(Reference::Constant(Vector3::new(0.0, f32::INFINITY, 0.0))
            .validate()
            .is_err());
        assert!(
            Reference::circle(0.0, 0.0, 1.0, 1.0, 0.0, Heading::Fixed(f32::NAN))
                .validate()
                .is_err()
        );
    }
}
