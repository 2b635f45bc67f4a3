//! # omniadrc-core
//!
//! Trajectory tracking for omnidirectional robots whose commands arrive late: the active
//! disturbance rejection controller with a Taylor forward disturbance predictor of
//! Luviano-Juárez, Ramírez-Neria and González-Sierra (Mathematics 2026, 14(2), 266), the
//! baseline controllers it is compared with, and the wire protocol between host and board.
//!
//! The crate is `no_std` and never allocates: observer order and delay-line capacity are fixed
//! upper bounds or const generics, so the same code runs on the STM32F4 (f32, Cortex-M4F FPU)
//! and on the host (simulator, Python bindings). The loop's trigonometry is the f32-only
//! [`fastmath`] (`libm::sinf` computes in f64, which the chip's single-precision FPU does in
//! software); the other transcendental functions come from `libm`. The same code runs on the
//! chip and on the host, so both give the same numbers.
//!
//! Data flows one way: pose in, command out.
#![cfg_attr(not(any(test, feature = "std")), no_std)]

pub mod angle;
pub mod controller;
pub mod delay_estimator;
pub mod delay_line;
pub mod fastmath;
pub mod kinematics;
pub mod metrics;
pub mod observer;
pub mod predictor;
pub mod predictor_design;
pub mod reference;
pub mod stability;
pub mod supervisor;
pub mod wheel_speed;
pub mod wire_config;

/// The wire protocol between host and board (the `omniadrc-protocol` crate, re-exported: one
/// implementation for the firmware, the simulator and the Python bindings).
pub use omniadrc_protocol as protocol;
