//! # omniadrc-sim
//!
//! The closed-loop simulator of omniadrc: the core crate's own controllers (the same code that
//! runs on the board) against a simulated omnidirectional robot,
//!
//! ```text
//! ξ̇(t) = R(ψ) U(t − τ_plant(t)) + F(t)
//! ```
//!
//! integrated in f64 with RK4 ([`plant`]), with a plant delay of its own that may differ from
//! the controller's and vary in time ([`delay`]), external disturbances ([`disturbance`]),
//! motion-capture noise and dropouts ([`measurement`]), all described by a [`Scenario`] read
//! from TOML ([`scenario`]). [`run`] returns the time series and metrics of one run,
//! [`run_metrics_only`] the metrics alone, [`run_batch`] many runs in parallel (rayon),
//! [`largest_tracked_delay`] searches the largest delay a controller tracks ([`sweep`]), and
//! [`identify_oscillation`] finds the dominant oscillation of a recorded disturbance estimate
//! ([`identify`]), where `omniadrc tune` starts its oscillator model.
//!
//! Every random source is seeded from `run.seed`: a run is a pure function of its scenario.

pub mod board;
pub mod delay;
pub mod disturbance;
pub mod error;
pub mod identify;
pub mod measurement;
pub mod plant;
pub mod rng;
pub mod runner;
pub mod scenario;
pub mod sweep;

pub use board::{board_setup, BoardLinkSettings, BoardSetup};
pub use delay::{DelayModel, JitterDistribution};
pub use disturbance::{Disturbance, DisturbanceTerm};
pub use error::SimError;
pub use identify::{identify_oscillation, Oscillation};
pub use measurement::MeasurementConfig;
pub use runner::{run, run_metrics_only, AxisMetrics, RunMetrics, RunResult, SimWorld, TimeSeries};
pub use scenario::{ControllerKind, Scenario};
pub use sweep::{
    largest_tracked_delay, run_batch, run_batch_metrics_only, DelaySearch, DelaySearchResult,
    TrackingCriterion,
};
