//! An extended state observer whose disturbance model is a constant plus one oscillator
//! (`[predictor] oscillator`, `docs/method.md` §4): f32 state, fixed size, no heap.
//!
//! Per axis (decoupled, world frame) the state is `x = [ξ̂, b̂, ĉ, ŝ]` and the model
//!
//! ```text
//! ξ̇ = v + b + c        b = constant part of the disturbance (m/s or rad/s)
//! ḃ = 0                c = oscillating part, F = b + c
//! ċ =  ω s
//! ṡ = −ω c             (c, s) = a rotation at ω (rad/s, the oscillator's frequency)
//! ```
//!
//! sampled exactly at `T_s` (`Φ = e^{AT}` in closed form, input held over the sample) and
//! corrected by `L (y − ξ̂)`, with `L` placing the error poles at `e^{s_k T}` for the four
//! continuous poles `(s² + 2ζω_n s + ω_n²)(s + p_d)²` of the observer design (Ackermann's
//! formula, f64, once). Over a horizon `τ` the model predicts exactly
//!
//! ```text
//! F̂(t + τ)           = b̂ + ĉ cos ωτ + ŝ sin ωτ
//! ∫_0^τ F̂(t + u) du  = b̂ τ + (ĉ sin ωτ + ŝ (1 − cos ωτ)) / ω
//! ```
//!
//! so a disturbance made of a slow sinusoid and a random walk is predicted without
//! differentiating the random walk (the Taylor series needs derivative estimates for the
//! sinusoid, which also differentiate the walk's noise).

use nalgebra::{Matrix4, Vector3, Vector4};

use super::design::{ObserverDesign, ObserverError};
use super::eso::{innovation, is_finite_pose};
use crate::angle::{body_to_world, BodyVelocity, Pose};

/// The constant-plus-oscillator observer of the [module documentation](self), three axes.
#[derive(Debug, Clone, PartialEq)]
pub struct OscillatorObserver {
    /// ω (rad/s), > 0.
    frequency: f32,
    /// `Φ` (f32, loop), row-major.
    transition: [[f32; 4]; 4],
    /// `L` (f32, loop), ordered `[l_ξ, l_b, l_c, l_s]`.
    gains: [f32; 4],
    /// The same in f64, as designed.
    gains_f64: [f64; 4],
    transition_f64: [[f64; 4]; 4],
    sample_time: f32,
    /// `state[axis] = [ξ̂, b̂, ĉ, ŝ]`.
    state: [[f32; 4]; 3],
    initialized: bool,
}

/// `e^{AT}` of the module's model, in closed form.
fn transition(frequency: f64, ts: f64) -> Matrix4<f64> {
    let (s, c) = (libm::sin(frequency * ts), libm::cos(frequency * ts));
    Matrix4::new(
        1.0,
        ts,
        s / frequency,
        (1.0 - c) / frequency,
        0.0,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        c,
        s,
        0.0,
        0.0,
        -s,
        c,
    )
}

impl OscillatorObserver {
    /// The observer for the oscillator frequency `frequency` (ω, rad/s, finite, > 0 and below
    /// the Nyquist frequency `π / T_s`), the poles of `design` (its ζ, ω_n and p_d; its `p` is
    /// not used: this observer always has four states) and the sample time `sample_time` (s, > 0).
    pub fn new(
        design: &ObserverDesign,
        frequency: f32,
        sample_time: f32,
    ) -> Result<Self, ObserverError> {
        let ts = f64::from(sample_time);
        if !(ts.is_finite() && ts > 0.0) {
            return Err(ObserverError::InvalidSampleTime { value: ts });
        }
        let w = f64::from(frequency);
        if !(w.is_finite() && w > 0.0 && w * ts < core::f64::consts::PI) {
            return Err(ObserverError::InvalidOscillatorFrequency { value: w });
        }
        let four = ObserverDesign::new(
            3,
            design.damping,
            design.natural_frequency,
            design.extra_pole,
        )?;
        let poles = four.continuous_poles()?;
        let phi = transition(w, ts);
        let eye = Matrix4::<f64>::identity();
        // α(Φ) = Π (Φ − z_k I), z_k = e^{s_k T}; a complex pair as one real quadratic.
        let mut alpha = eye;
        for &(re, im) in poles.iter().take(4) {
            if im > 0.0 {
                let r = libm::exp(re * ts);
                alpha *= phi * phi - phi * (2.0 * r * libm::cos(im * ts)) + eye * (r * r);
            } else if im == 0.0 {
                alpha *= phi - eye * libm::exp(re * ts);
            }
        }
        // O = [C; CΦ; CΦ²; CΦ³], C = e1ᵀ.
        let mut o = Matrix4::<f64>::zeros();
        let mut row = Matrix4::<f64>::identity();
        for k in 0..4 {
            for j in 0..4 {
                o[(k, j)] = row[(0, j)];
            }
            row *= phi;
        }
        let e4 = Vector4::new(0.0, 0.0, 0.0, 1.0);
        let w_col = o.lu().solve(&e4).ok_or(ObserverError::NonFiniteGains)?;
        let l = alpha * w_col;
        let mut gains_f64 = [0.0f64; 4];
        let mut gains = [0.0f32; 4];
        for k in 0..4 {
            gains_f64[k] = l[k];
            gains[k] = l[k] as f32;
            if !(l[k].is_finite() && gains[k].is_finite()) {
                return Err(ObserverError::NonFiniteGains);
            }
        }
        let mut transition_f64 = [[0.0f64; 4]; 4];
        let mut transition32 = [[0.0f32; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                transition_f64[i][j] = phi[(i, j)];
                transition32[i][j] = phi[(i, j)] as f32;
            }
        }
        Ok(Self {
            frequency,
            transition: transition32,
            gains,
            gains_f64,
            transition_f64,
            sample_time,
            state: [[0.0; 4]; 3],
            initialized: false,
        })
    }

    /// Sets `ξ̂ = pose`, the disturbance states to zero, and marks the observer initialised.
    pub fn initialize(&mut self, pose: &Pose) {
        self.state = [[0.0; 4]; 3];
        for (axis, row) in self.state.iter_mut().enumerate() {
            row[0] = pose[axis];
        }
        self.initialized = true;
    }

    /// Whether the state has been set by [`initialize`](Self::initialize) or a measurement.
    pub fn is_initialized(&self) -> bool {
        self.initialized
    }

    /// One sample `x ← Φ x + Γ v + L (y − ξ̂)` per axis, `v = R(ψ̂) U` (the same contract as
    /// [`ExtendedStateObserver::update`](super::ExtendedStateObserver::update): `None` or a
    /// non-finite measurement runs open loop; the ψ innovation is wrapped).
    pub fn update(&mut self, measured: Option<&Pose>, applied: &BodyVelocity) {
        let measured = measured.filter(|y| is_finite_pose(y));
        if !self.initialized {
            match measured {
                Some(y) => self.initialize(y),
                None => return,
            }
        }
        let v = body_to_world(self.state[2][0], applied);
        let innovation = innovation(
            [self.state[0][0], self.state[1][0], self.state[2][0]],
            measured,
        );
        let input = [v.x, v.y, v.z];
        for axis in 0..3 {
            let x = self.state[axis];
            let mut next = [0.0f32; 4];
            for (i, n) in next.iter_mut().enumerate() {
                let row = &self.transition[i];
                *n = row[0] * x[0]
                    + row[1] * x[1]
                    + row[2] * x[2]
                    + row[3] * x[3]
                    + self.gains[i] * innovation[axis];
            }
            next[0] += self.sample_time * input[axis];
            self.state[axis] = next;
        }
    }

    /// The pose estimate `ξ̂` (m, m, rad; ψ̂ continuous).
    pub fn pose_estimate(&self) -> Pose {
        Vector3::new(self.state[0][0], self.state[1][0], self.state[2][0])
    }

    /// The disturbance estimate now, `F̂ = b̂ + ĉ` (world frame).
    pub fn disturbance(&self) -> Vector3<f32> {
        self.predict(0.0)
    }

    /// `F̂(t + τ) = b̂ + ĉ cos ωτ + ŝ sin ωτ` (world frame) for `horizon` = τ (s, ≥ 0).
    pub fn predict(&self, horizon: f32) -> Vector3<f32> {
        let (s, c) = libm::sincosf(self.frequency * horizon);
        Vector3::from(core::array::from_fn(|axis| {
            let x = &self.state[axis];
            x[1] + c * x[2] + s * x[3]
        }))
    }

    /// `∫_0^τ F̂(t + u) du = b̂ τ + (ĉ sin ωτ + ŝ (1 − cos ωτ)) / ω` (world frame; m, m, rad)
    /// for `horizon` = τ (s, ≥ 0).
    pub fn integral(&self, horizon: f32) -> Vector3<f32> {
        let s = libm::sinf(self.frequency * horizon);
        // 1 − cos ωτ = 2 sin²(ωτ/2): no cancellation at small ωτ.
        let half = libm::sinf(0.5 * self.frequency * horizon);
        let one_minus_cos = 2.0 * half * half;
        Vector3::from(core::array::from_fn(|axis| {
            let x = &self.state[axis];
            x[1] * horizon + (s * x[2] + one_minus_cos * x[3]) / self.frequency
        }))
    }

    /// ω (rad/s).
    pub fn frequency(&self) -> f32 {
        self.frequency
    }

    /// The designed gains `[l_ξ, l_b, l_c, l_s]` (f64).
    pub fn gains(&self) -> [f64; 4] {
        self.gains_f64
    }

    /// The f64 error transition `Φ − L C` of one axis (test oracle).
    pub fn error_transition(&self) -> [[f64; 4]; 4] {
        let mut m = self.transition_f64;
        for (i, row) in m.iter_mut().enumerate() {
            row[0] -= self.gains_f64[i];
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const TS: f32 = 0.005;

    fn design() -> ObserverDesign {
        ObserverDesign::new(5, 1.0, 2.0, 20.0).unwrap()
    }

    /// det(z I − M) of a 4 × 4 matrix.
    fn char_poly(m: &[[f64; 4]; 4], z: f64) -> f64 {
        let mm = Matrix4::from_fn(|i, j| if i == j { z } else { 0.0 } - m[i][j]);
        mm.determinant()
    }

    #[test]
    fn error_poles_are_the_sampled_design_poles() {
        let o = OscillatorObserver::new(&design(), 0.314, TS).unwrap();
        let m = o.error_transition();
        // Poles e^{−2T} (double: ζ = 1, ω_n = 2) and e^{−20T} (double).
        for s in [-2.0f64, -20.0] {
            let z = libm::exp(s * f64::from(TS));
            let value = char_poly(&m, z);
            let scale = char_poly(&m, 1.0).abs();
            assert!(
                value.abs() < 1e-9 * scale,
                "det at {z}: {value} (scale {scale})"
            );
            // Double root: the derivative vanishes too.
            let h = 1e-6;
            let slope = (char_poly(&m, z + h) - char_poly(&m, z - h)) / (2.0 * h);
            assert!(slope.abs() < 1e-5 * scale, "slope {slope}");
        }
    }

    #[test]
    fn bad_frequency_is_rejected_by_name() {
        for w in [0.0f32, -1.0, f32::NAN, 700.0] {
            let err = OscillatorObserver::new(&design(), w, TS).unwrap_err();
            assert!(
                matches!(err, ObserverError::InvalidOscillatorFrequency { .. }),
                "{w}"
            );
            assert!(std::format!("{err}").contains("oscillator"));
        }
    }

    /// Simulates a pure-integrator axis under `F = b + A sin(ω t + φ)` with a zero command and
    /// returns the observer after `t_end` s together with the true disturbance function.
    fn converge(w: f32, b: f32, a: f32, phase: f32) -> (OscillatorObserver, impl Fn(f32) -> f32) {
        let f = move |t: f32| b + a * libm::sinf(w * t + phase);
        let mut o = OscillatorObserver::new(&design(), w, TS).unwrap();
        let mut x = [0.1f32, -0.2, 0.0];
        o.initialize(&Vector3::from(x));
        let steps = (30.0 / TS) as usize;
        for k in 0..steps {
            let t0 = k as f32 * TS;
            // Exact integral of F over the sample (the plant).
            let i =
                b * TS + a * (libm::cosf(w * t0 + phase) - libm::cosf(w * (t0 + TS) + phase)) / w;
            for v in x.iter_mut() {
                *v += i;
            }
            o.update(Some(&Vector3::from(x)), &BodyVelocity::zeros());
        }
        (o, f)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// For any constant plus sinusoid at the model's frequency, the estimate converges and
        /// the prediction and its integral over τ match the true disturbance.
        #[test]
        fn predicts_a_constant_plus_sinusoid_exactly(
            w in 0.1f32..3.0,
            b in -0.05f32..0.05,
            a in 0.0f32..0.05,
            phase in -3.1f32..3.1,
            tau in 0.0f32..2.0,
        ) {
            let (o, f) = converge(w, b, a, phase);
            // The last update used y(30 s): the state is the estimate at 30 s + T_s.
            let t = 30.0f32 + TS;
            let p = o.predict(tau);
            // f32: the positions reach |b|·30 s, so their rounding (and the estimate's, which
            // differences them) grows with |b| as the sinusoid's part grows with a.
            let tol = 2e-4 + 2e-3 * (a + b.abs());
            prop_assert!((p.x - f(t + tau)).abs() < tol, "F̂ {} vs {}", p.x, f(t + tau));
            let exact = b * tau
                + a * (libm::cosf(w * t + phase) - libm::cosf(w * (t + tau) + phase)) / w;
            let i = o.integral(tau);
            prop_assert!((i.x - exact).abs() < tol * (1.0 + tau), "∫ {} vs {}", i.x, exact);
            prop_assert!((o.disturbance().y - f(t)).abs() < tol);
        }
    }

    #[test]
    fn missing_measurements_run_open_loop() {
        let mut o = OscillatorObserver::new(&design(), 0.5, TS).unwrap();
        o.update(None, &BodyVelocity::new(1.0, 0.0, 0.0));
        assert!(!o.is_initialized());
        o.initialize(&Vector3::zeros());
        o.update(None, &BodyVelocity::new(1.0, 0.0, 0.0));
        assert!((o.pose_estimate().x - TS).abs() < 1e-7);
        o.update(
            Some(&Vector3::new(f32::NAN, 0.0, 0.0)),
            &BodyVelocity::zeros(),
        );
        assert!((o.pose_estimate().x - TS).abs() < 1e-7);
    }
}
