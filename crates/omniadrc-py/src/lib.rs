//! # omniadrc-py
//!
//! The pyo3 module `omniadrc._native`: thin adapters from Python (numpy float64 arrays in and
//! out, SI units, radians) to the core crate `omniadrc-core` and the simulator
//! `omniadrc-sim`. No control math lives here: every number comes from the core's own code, the
//! same that runs on the board.
//!
//! Errors: a core or simulator configuration error becomes `ValueError` carrying the error's
//! `Display` text (one line); a wrong argument type is `TypeError`.

use pyo3::prelude::*;

mod angle;
mod controller;
mod convert;
mod delay_line;
mod host_board;
mod kinematics;
mod metrics;
mod observer;
mod protocol;
mod reference;
mod sim;
mod stability;
mod world;

/// Native core of omniadrc (Rust): observer, predictor, controllers, references, kinematics,
/// delay line, stability test, the closed-loop simulator and the wire protocol.
#[pymodule]
mod _native {
    #[pymodule_export]
    use super::angle::{
        body_to_world, pose_error, rotation, unwrap_near, world_to_body, wrap_angle,
    };
    #[pymodule_export]
    use super::controller::Controller;
    #[pymodule_export]
    use super::delay_line::{delay_samples, DelayLine};
    #[pymodule_export]
    use super::host_board::HostBoard;
    #[pymodule_export]
    use super::kinematics::{OmniKinematics, VelocityLimits};
    #[pymodule_export]
    use super::metrics::{command_effort, identify_oscillation, tracking_metrics};
    #[pymodule_export]
    use super::observer::{design_observer_gains, ExtendedStateObserver};
    #[pymodule_export]
    use super::reference::{scenario_reference_samples, Reference};
    #[pymodule_export]
    use super::sim::{
        board_setup, builtin_scenario_names, builtin_scenario_text, disturbance_preset,
        integrate_plant, largest_tracked_delay, normalize_scenario, predictor_settings,
        scenario_delay_samples, scenario_from_toml, scenario_to_toml, scenario_with_delay,
        simulate, simulate_batch,
    };
    #[pymodule_export]
    use super::stability::{closed_loop_eigenvalues, closed_loop_matrix, is_hurwitz};
    #[pymodule_export]
    use super::world::PySimWorld;

    use pyo3::prelude::*;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        m.add(
            "MAX_EXTENDED_STATES",
            omniadrc_core::observer::MAX_EXTENDED_STATES,
        )?;
        m.add(
            "HOST_DELAY_CAPACITY",
            omniadrc_core::controller::HOST_DELAY_CAPACITY,
        )?;
        m.add(
            "BOARD_DELAY_CAPACITY",
            omniadrc_core::controller::BOARD_DELAY_CAPACITY,
        )?;
        m.add("CONTROLLER_KINDS", super::controller::controller_kinds())?;
        super::protocol::register(m)?;
        Ok(())
    }
}
