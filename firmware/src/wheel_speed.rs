//! The per-wheel speed loop between the wheel-speed set-points (rad/s, from the core's inverse
//! kinematics of the applied command) and the motor duties (−1 … 1).
//!
//! Per wheel i, with set-point ω*ᵢ, encoder speed ωᵢ, error eᵢ = ω*ᵢ − ωᵢ and step dt:
//!
//! ```text
//! duty_i = clamp(ff · ω*ᵢ + kp · eᵢ + Iᵢ, −1, 1),   Iᵢ ← Iᵢ + ki · eᵢ · dt
//! ```
//!
//! with conditional integration (anti-windup): the integral only moves when the duty is not
//! saturated, or when the error drives it back out of saturation. Open loop (`kp = ki = 0`,
//! or a board without encoders): `duty_i = clamp(ff · ω*ᵢ, −1, 1)`. The gains come with
//! `SetConfig` (`speed_kp`, `speed_ki`, `speed_ff`).

/// Gains of the wheel-speed loop (duty per rad/s, duty per rad, duty per rad/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelSpeedGains {
    /// Proportional gain, duty per rad/s.
    pub kp: f32,
    /// Integral gain, duty per rad.
    pub ki: f32,
    /// Feed-forward, duty per rad/s (≈ 1 / no-load wheel speed at full duty).
    pub feed_forward: f32,
}

impl WheelSpeedGains {
    /// `true` when the loop has no feedback (`kp = ki = 0`).
    pub fn is_open_loop(&self) -> bool {
        self.kp == 0.0 && self.ki == 0.0
    }
}

/// State of the three wheel-speed loops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelSpeedLoop {
    gains: WheelSpeedGains,
    integral: [f32; 3],
    last_counts: Option<[u16; 3]>,
}

impl WheelSpeedLoop {
    /// A loop at rest.
    pub const fn new(gains: WheelSpeedGains) -> Self {
        WheelSpeedLoop {
            gains,
            integral: [0.0; 3],
            last_counts: None,
        }
    }

    /// The gains.
    pub fn gains(&self) -> WheelSpeedGains {
        self.gains
    }

    /// Forgets the integral and the last encoder reading (after a stop or a disarm).
    pub fn reset(&mut self) {
        self.integral = [0.0; 3];
        self.last_counts = None;
    }

    /// Wheel speeds (rad/s) from 16-bit encoder counters read `dt` seconds after the previous
    /// reading: Δcounts (wrapping, < 2¹⁵ per step) · 2π / `counts_per_rev` / dt. `None` for the
    /// first reading, or when `dt` is not positive.
    pub fn measure(&mut self, counts: [u16; 3], dt: f32, counts_per_rev: f32) -> Option<[f32; 3]> {
        let previous = self.last_counts.replace(counts)?;
        if !(dt > 0.0) {
            return None;
        }
        let scale = core::f32::consts::TAU / (counts_per_rev * dt);
        let mut speeds = [0.0; 3];
        for i in 0..3 {
            speeds[i] = f32::from(counts[i].wrapping_sub(previous[i]) as i16) * scale;
        }
        Some(speeds)
    }

    /// Duties for the set-points `targets` (rad/s). With `measured` speeds and feedback gains,
    /// the PI law of the module header over `dt` seconds; otherwise feed-forward only.
    pub fn duties(&mut self, targets: [f32; 3], measured: Option<[f32; 3]>, dt: f32) -> [f32; 3] {
        let g = self.gains;
        let mut duties = [0.0; 3];
        for i in 0..3 {
            let feed_forward = g.feed_forward * targets[i];
            duties[i] = match measured {
                Some(speeds) if !g.is_open_loop() => {
                    let error = targets[i] - speeds[i];
                    let candidate = self.integral[i] + g.ki * error * dt;
                    let unclamped = feed_forward + g.kp * error + candidate;
                    // Integrate unless that pushes further into saturation.
                    if unclamped.abs() <= 1.0 || unclamped.signum() != error.signum() {
                        self.integral[i] = candidate.clamp(-1.0, 1.0);
                    }
                    feed_forward + g.kp * error + self.integral[i]
                }
                _ => feed_forward,
            };
            duties[i] = crate::board::clamp_duty(duties[i]);
        }
        duties
    }
}
