//! The per-wheel speed loop (encoder speed → motor duty in [−1, 1]): the core's
//! [`omniadrc_core::wheel_speed`] (PI with feed-forward, anti-windup, output limit 1, NaN → 0;
//! open loop when `speed_kp = speed_ki = 0` or without encoders). The gains come with
//! `SetConfig` (`speed_kp`, `speed_ki`, `speed_ff`).

pub use omniadrc_core::wheel_speed::{WheelSpeedGains, WheelSpeedLoop};
