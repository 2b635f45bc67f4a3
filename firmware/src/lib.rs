//! # omniadrc-firmware
//!
//! Firmware of the omnidirectional robot of Luviano-Juárez et al. (Mathematics 2026, 14(2),
//! 266) on the STM32F4 Discovery, and the same firmware for QEMU's `netduinoplus2` model.
//!
//! - [`board`]: everything that differs between the two boards (clocks, link UART, time base,
//!   LEDs, motor outputs, encoders, watchdog, semihosting), behind the [`board::Board`] trait.
//! - [`app`]: the main loop around the core's board supervisor
//!   (`omniadrc_core::supervisor`: frames in, one control step per pose, motors and telemetry
//!   out, the safety rules), which runs and is unit-tested on the host too.
//!
//! The control maths and the decision logic are the core crate's (`omniadrc_core`); the
//! firmware only wires them to the board.
#![no_std]

pub mod app;
pub mod board;
