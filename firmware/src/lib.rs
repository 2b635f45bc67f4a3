//! # omniadrc-firmware
//!
//! Firmware of the omnidirectional robot of Luviano-Juárez et al. (Mathematics 2026, 14(2),
//! 266) on the STM32F4 Discovery, and the same firmware for QEMU's `netduinoplus2` model.
//!
//! - [`board`]: everything that differs between the two boards (clocks, link UART, time base,
//!   LEDs, motor outputs, encoders, watchdog, semihosting), behind the [`board::Board`] trait.
//! - [`app`]: the main loop's state machine (frames in, one control step per pose, motors and
//!   telemetry out, safety rules).
//! - [`config`]: `SetConfig` / `StartTrajectory` on the wire → the core's configuration types
//!   and controllers.
//! - [`wheel_speed`]: the per-wheel speed loop (encoder speed → motor duty).
//!
//! The control maths are the core crate's (`omniadrc_core`); the firmware only adapts it.
#![no_std]

pub mod app;
pub mod board;
pub mod config;
pub mod wheel_speed;
