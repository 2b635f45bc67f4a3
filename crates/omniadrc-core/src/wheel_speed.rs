//! The per-wheel speed loop between the wheel-speed set-points (rad/s, from the inverse
//! kinematics of the applied command) and the motor outputs (duty, `−limit … limit`, the
//! limit 1 by default), and the encoder counts → wheel speed conversion.
//!
//! # Law
//!
//! Per wheel, with set-point `ω*`, measured speed `ω`, error `e = ω* − ω`, step `dt` (s) and
//! output limit `u_max`:
//!
//! ```text
//! u = clamp(ff · ω* + kp · e + I, −u_max, u_max),      I ← clamp(I + ki · e · dt, −u_max, u_max)
//! ```
//!
//! `kp` in output per rad/s, `ki` in output per rad, `ff` in output per rad/s (≈ 1 / the no-load
//! wheel speed at full duty).
//!
//! **Anti-windup** (conditional integration): the integral moves only when the unclamped output
//! `ff · ω* + kp · e + I_candidate` is within the limit, or when the error drives it back out of
//! saturation (`sign(u) ≠ sign(e)`); it is bounded by `±u_max` in any case.
//!
//! **Open loop**: with `kp = ki = 0`, without a measurement (a board without encoders, the first
//! reading) or with a non-finite one, the output is the feed-forward `clamp(ff · ω*)` and the
//! integral does not move. A non-positive or non-finite `dt` does not integrate either. A NaN
//! output becomes 0 (stop), so a NaN never reaches a motor.
//!
//! # Encoders
//!
//! [`EncoderSpeedMeter`] turns successive readings of 16-bit quadrature counters into speeds:
//! `ω = Δcounts · 2π / (counts_per_rev · dt)` with the wrapping difference of the counters
//! ([`encoder_delta`], valid while a wheel moves fewer than 2¹⁵ counts per reading).

use core::f32::consts::TAU;
use core::fmt;

/// Default output limit: duty in `[−1, 1]`.
pub const DEFAULT_OUTPUT_LIMIT: f32 = 1.0;

/// Gains of the wheel-speed loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelSpeedGains {
    /// Proportional gain, output per rad/s.
    pub kp: f32,
    /// Integral gain, output per rad.
    pub ki: f32,
    /// Feed-forward, output per rad/s (≈ 1 / no-load wheel speed at full duty).
    pub feed_forward: f32,
}

impl WheelSpeedGains {
    /// Feed-forward only (`kp = ki = 0`).
    pub const fn open_loop(feed_forward: f32) -> Self {
        Self {
            kp: 0.0,
            ki: 0.0,
            feed_forward,
        }
    }

    /// `true` when the loop has no feedback (`kp = ki = 0`).
    pub fn is_open_loop(&self) -> bool {
        self.kp == 0.0 && self.ki == 0.0
    }

    /// Checks that every gain is finite.
    pub fn validate(&self) -> Result<(), WheelSpeedError> {
        for (name, value) in [
            ("kp", self.kp),
            ("ki", self.ki),
            ("feed_forward", self.feed_forward),
        ] {
            if !value.is_finite() {
                return Err(WheelSpeedError::NonFiniteGain { name, value });
            }
        }
        Ok(())
    }
}

/// An invalid wheel-speed loop parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WheelSpeedError {
    /// A gain is NaN or infinite.
    NonFiniteGain {
        /// `kp`, `ki` or `feed_forward`.
        name: &'static str,
        /// The rejected value.
        value: f32,
    },
    /// The output limit must be finite and > 0.
    InvalidOutputLimit(f32),
}

impl fmt::Display for WheelSpeedError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFiniteGain { name, value } => {
                write!(f, "wheel speed gain {name} must be finite, got {value}")
            }
            Self::InvalidOutputLimit(v) => {
                write!(
                    f,
                    "wheel speed output limit must be finite and > 0, got {v}"
                )
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for WheelSpeedError {}

/// `value` clamped to `[−limit, limit]`, NaN → 0.
#[inline]
fn clamp_output(value: f32, limit: f32) -> f32 {
    if value.is_nan() {
        0.0
    } else {
        value.clamp(-limit, limit)
    }
}

/// The PI speed loop of one wheel with feed-forward, anti-windup and an output limit (see the
/// module documentation for the law).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelSpeedController {
    gains: WheelSpeedGains,
    output_limit: f32,
    integral: f32,
}

impl WheelSpeedController {
    /// A controller at rest with the [`DEFAULT_OUTPUT_LIMIT`] (the gains are used as given;
    /// [`WheelSpeedGains::validate`] checks them).
    pub const fn new(gains: WheelSpeedGains) -> Self {
        Self {
            gains,
            output_limit: DEFAULT_OUTPUT_LIMIT,
            integral: 0.0,
        }
    }

    /// A controller at rest with validated gains and output limit (finite, > 0).
    pub fn with_output_limit(
        gains: WheelSpeedGains,
        output_limit: f32,
    ) -> Result<Self, WheelSpeedError> {
        gains.validate()?;
        if !(output_limit.is_finite() && output_limit > 0.0) {
            return Err(WheelSpeedError::InvalidOutputLimit(output_limit));
        }
        Ok(Self {
            gains,
            output_limit,
            integral: 0.0,
        })
    }

    /// The gains.
    pub fn gains(&self) -> WheelSpeedGains {
        self.gains
    }

    /// The output limit.
    pub fn output_limit(&self) -> f32 {
        self.output_limit
    }

    /// The integral term `I` (output units, within `±output_limit`).
    pub fn integral(&self) -> f32 {
        self.integral
    }

    /// Forgets the integral.
    pub fn reset(&mut self) {
        self.integral = 0.0;
    }

    /// The output for the set-point `target` (rad/s) and the measured speed (rad/s, `None`
    /// without one) over the step `dt` (s).
    #[inline]
    pub fn update(&mut self, target: f32, measured: Option<f32>, dt: f32) -> f32 {
        let g = self.gains;
        let limit = self.output_limit;
        let feed_forward = g.feed_forward * target;
        let output = match measured {
            Some(speed) if speed.is_finite() && !g.is_open_loop() => {
                let error = target - speed;
                if dt.is_finite() && dt > 0.0 {
                    let candidate = self.integral + g.ki * error * dt;
                    let unclamped = feed_forward + g.kp * error + candidate;
                    // Integrate unless that pushes further into saturation.
                    if unclamped.abs() <= limit || unclamped.signum() != error.signum() {
                        let bounded = clamp_output(candidate, limit);
                        self.integral = bounded;
                    }
                }
                feed_forward + g.kp * error + self.integral
            }
            _ => feed_forward,
        };
        clamp_output(output, limit)
    }
}

/// The wrapping difference `now − before` of a 16-bit encoder counter (counts; correct while
/// the wheel moves fewer than 2¹⁵ counts between the readings).
pub fn encoder_delta(now: u16, before: u16) -> i16 {
    now.wrapping_sub(before) as i16
}

/// Wheel speed (rad/s) of `delta_counts` counted in `dt` seconds:
/// `Δ · 2π / (counts_per_rev · dt)`. `None` unless `dt` and `counts_per_rev` are finite and > 0.
pub fn counts_to_speed(delta_counts: i16, dt: f32, counts_per_rev: f32) -> Option<f32> {
    let valid = |v: f32| v.is_finite() && v > 0.0;
    if !(valid(dt) && valid(counts_per_rev)) {
        return None;
    }
    Some(f32::from(delta_counts) * (TAU / (counts_per_rev * dt)))
}

/// Speeds of the three wheels from successive 16-bit encoder readings.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct EncoderSpeedMeter {
    last_counts: Option<[u16; 3]>,
}

impl EncoderSpeedMeter {
    /// A meter without a previous reading.
    pub const fn new() -> Self {
        Self { last_counts: None }
    }

    /// Forgets the previous reading.
    pub fn reset(&mut self) {
        self.last_counts = None;
    }

    /// Wheel speeds (rad/s) from the counters read `dt` seconds after the previous reading
    /// (see [`counts_to_speed`]). `None` for the first reading, or when `dt` or
    /// `counts_per_rev` is not positive; the reading is stored in any case.
    pub fn measure(&mut self, counts: [u16; 3], dt: f32, counts_per_rev: f32) -> Option<[f32; 3]> {
        let previous = self.last_counts.replace(counts)?;
        let mut speeds = [0.0; 3];
        for ((speed, &now), &before) in speeds.iter_mut().zip(&counts).zip(&previous) {
            *speed = counts_to_speed(encoder_delta(now, before), dt, counts_per_rev)?;
        }
        Some(speeds)
    }
}

/// The three wheel-speed loops of the base (one gain set) and their encoder meter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelSpeedLoop {
    wheels: [WheelSpeedController; 3],
    meter: EncoderSpeedMeter,
}

impl WheelSpeedLoop {
    /// Three loops at rest with the [`DEFAULT_OUTPUT_LIMIT`].
    pub const fn new(gains: WheelSpeedGains) -> Self {
        Self {
            wheels: [WheelSpeedController::new(gains); 3],
            meter: EncoderSpeedMeter::new(),
        }
    }

    /// Three loops at rest with validated gains and output limit.
    pub fn with_output_limit(
        gains: WheelSpeedGains,
        output_limit: f32,
    ) -> Result<Self, WheelSpeedError> {
        let wheel = WheelSpeedController::with_output_limit(gains, output_limit)?;
        Ok(Self {
            wheels: [wheel; 3],
            meter: EncoderSpeedMeter::new(),
        })
    }

    /// The gains.
    pub fn gains(&self) -> WheelSpeedGains {
        self.wheels[0].gains()
    }

    /// The loop of wheel `i` (0, 1, 2).
    pub fn wheel(&self, i: usize) -> Option<&WheelSpeedController> {
        self.wheels.get(i)
    }

    /// Forgets the integrals and the last encoder reading (after a stop or a disarm).
    pub fn reset(&mut self) {
        for w in &mut self.wheels {
            w.reset();
        }
        self.meter.reset();
    }

    /// Wheel speeds (rad/s) from the encoder counters: [`EncoderSpeedMeter::measure`].
    pub fn measure(&mut self, counts: [u16; 3], dt: f32, counts_per_rev: f32) -> Option<[f32; 3]> {
        self.meter.measure(counts, dt, counts_per_rev)
    }

    /// Outputs for the set-points `targets` (rad/s) with the measured speeds (rad/s, `None`
    /// without encoders) over `dt` seconds: [`WheelSpeedController::update`] per wheel.
    pub fn duties(&mut self, targets: [f32; 3], measured: Option<[f32; 3]>, dt: f32) -> [f32; 3] {
        let mut out = [0.0; 3];
        for (i, (o, wheel)) in out.iter_mut().zip(self.wheels.iter_mut()).enumerate() {
            *o = wheel.update(targets[i], measured.map(|m| m[i]), dt);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A first-order motor: `τ_m ω̇ = gain · u − load − ω` (ω rad/s, u duty), Euler with `dt`.
    fn motor_step(w: f32, u: f32, dt: f32) -> f32 {
        let (tau_m, gain, load) = (0.05f32, 20.0f32, 2.0f32);
        w + dt / tau_m * (gain * u - load - w)
    }

    #[test]
    fn step_response_of_a_first_order_motor_converges() {
        let mut pi = WheelSpeedLoop::new(WheelSpeedGains {
            kp: 0.05,
            ki: 0.5,
            feed_forward: 0.05,
        });
        let dt = 0.005f32;
        let target = [12.0f32, -8.0, 0.0];
        let mut w = [0.0f32; 3];
        for _ in 0..2000 {
            let u = pi.duties(target, Some(w), dt);
            assert!(u.iter().all(|v| (-1.0..=1.0).contains(v)));
            for i in 0..3 {
                w[i] = motor_step(w[i], u[i], dt);
            }
        }
        for i in 0..3 {
            assert!((w[i] - target[i]).abs() < 1e-3, "{w:?}");
        }
        // Feed-forward alone leaves the load's steady error; the integral removes it:
        // at rest I = load / gain = 0.1 duty on every wheel.
        for i in 0..3 {
            let integral = pi.wheel(i).unwrap().integral();
            assert!((integral - 0.1).abs() < 1e-3, "wheel {i}: {integral}");
        }
    }

    #[test]
    fn anti_windup_bounds_the_integrator() {
        // An unreachable set-point (the motor saturates at 18 rad/s under load): the output
        // sits at the limit, the integral never exceeds it and unwinds as soon as the set-point
        // becomes reachable again.
        let mut c = WheelSpeedController::with_output_limit(
            WheelSpeedGains {
                kp: 0.02,
                ki: 2.0,
                feed_forward: 0.0,
            },
            0.8,
        )
        .unwrap();
        let dt = 0.005;
        let mut w = 0.0f32;
        for _ in 0..4000 {
            let u = c.update(100.0, Some(w), dt);
            assert_eq!(u, 0.8);
            // Saturated with the error pushing further: the integral does not move (plain
            // integration would reach ki · e · t ≈ 2 · 86 · 20 = 3440).
            assert_eq!(c.integral(), 0.0);
            w = motor_step(w, u, dt);
        }
        assert!((w - 14.0).abs() < 1e-3, "{w}");
        // Reachable again: it leaves saturation at once and settles.
        let mut left = None;
        for k in 0..2000 {
            let u = c.update(5.0, Some(w), dt);
            if left.is_none() && u < 0.8 {
                left = Some(k);
            }
            w = motor_step(w, u, dt);
        }
        assert!(left.is_some_and(|k| k < 50), "{left:?}");
        assert!((w - 5.0).abs() < 1e-3, "{w}");
    }

    #[test]
    fn open_loop_and_invalid_inputs() {
        let mut open = WheelSpeedLoop::new(WheelSpeedGains::open_loop(0.05));
        assert!(open.gains().is_open_loop());
        // Feed-forward only, clamped; NaN becomes 0; measurements are ignored.
        let d = open.duties([10.0, -30.0, f32::NAN], Some([3.0, 1.0, 0.0]), 0.005);
        assert_eq!(d, [0.5, -1.0, 0.0]);
        assert_eq!(open.duties([10.0, 0.0, 0.0], None, 0.005)[0], 0.5);
        // Closed loop without a measurement, with a NaN one or a bad dt: feed-forward, no
        // integration.
        let mut pi = WheelSpeedController::new(WheelSpeedGains {
            kp: 0.1,
            ki: 1.0,
            feed_forward: 0.05,
        });
        assert_eq!(pi.update(4.0, None, 0.01), 0.2);
        assert_eq!(pi.update(4.0, Some(f32::NAN), 0.01), 0.2);
        assert_eq!(pi.integral(), 0.0);
        let u = pi.update(4.0, Some(0.0), f32::NAN);
        assert_eq!(pi.integral(), 0.0);
        assert!((u - (0.2 + 0.4)).abs() < 1e-6);
        // One regular step: I = ki · e · dt = 0.04.
        let u = pi.update(4.0, Some(0.0), 0.01);
        assert!((pi.integral() - 0.04).abs() < 1e-7 && (u - 0.64).abs() < 1e-6);
        pi.reset();
        assert_eq!(pi.integral(), 0.0);
        // Parameter validation.
        let g = WheelSpeedGains {
            kp: f32::INFINITY,
            ki: 0.0,
            feed_forward: 0.0,
        };
        let e = WheelSpeedController::with_output_limit(g, 1.0).unwrap_err();
        assert!(e.to_string().contains("kp"), "{e}");
        assert_eq!(
            WheelSpeedLoop::with_output_limit(WheelSpeedGains::open_loop(0.1), 0.0),
            Err(WheelSpeedError::InvalidOutputLimit(0.0))
        );
    }

    #[test]
    fn encoder_counts_to_speed() {
        let mut meter = EncoderSpeedMeter::new();
        assert_eq!(meter.measure([65_530, 0, 100], 0.01, 1920.0), None);
        // 65530 → 4 is +10 counts, 0 → 65526 is −10.
        let s = meter.measure([4, 65_526, 100], 0.01, 1920.0).unwrap();
        let per_count = TAU / 1920.0 / 0.01;
        assert!((s[0] - 10.0 * per_count).abs() < 1e-4);
        assert!((s[1] + 10.0 * per_count).abs() < 1e-4);
        assert_eq!(s[2], 0.0);
        // One revolution in one second is 2π rad/s.
        assert_eq!(counts_to_speed(1920 / 4, 0.25, 1920.0), Some(TAU));
        assert_eq!(counts_to_speed(5, 0.0, 1920.0), None);
        assert_eq!(counts_to_speed(5, 0.01, f32::NAN), None);
        assert_eq!(meter.measure([4, 65_526, 100], -1.0, 1920.0), None);
        let mut l = WheelSpeedLoop::new(WheelSpeedGains::open_loop(0.1));
        assert_eq!(l.measure([1, 2, 3], 0.01, 1920.0), None);
        assert!(l.measure([1, 2, 3], 0.01, 1920.0).is_some());
        l.reset();
        assert_eq!(l.measure([1, 2, 3], 0.01, 1920.0), None);
    }

    proptest! {
        #[test]
        fn output_and_integral_stay_within_the_limit(
            kp in 0.0f32..1.0, ki in 0.0f32..20.0, ff in -0.2f32..0.2, limit in 0.1f32..2.0,
            targets in proptest::collection::vec(-100.0f32..100.0, 1..50),
            speeds in proptest::collection::vec(-100.0f32..100.0, 1..50),
        ) {
            let mut c = WheelSpeedController::with_output_limit(
                WheelSpeedGains { kp, ki, feed_forward: ff }, limit).unwrap();
            for (t, s) in targets.iter().zip(speeds.iter().cycle()) {
                let u = c.update(*t, Some(*s), 0.005);
                prop_assert!(u.abs() <= limit && c.integral().abs() <= limit);
            }
        }

        #[test]
        fn wrapping_delta_is_the_signed_difference(before in any::<u16>(), step in -32768i32..32768) {
            let now = (i32::from(before) + step).rem_euclid(65536) as u16;
            prop_assert_eq!(i32::from(encoder_delta(now, before)), step);
        }
    }
}
