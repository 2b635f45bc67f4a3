//! Binding of `omniadrc_sim::SimWorld`: the simulated robot of a scenario, stepped one control
//! period at a time by a caller that gets its commands elsewhere (a board over the serial
//! link, in lockstep: `omniadrc stream --source sim`).
//!
//! A thin wrapper: the plant, the disturbance, the measurement noise, the metrics and the
//! divergence rule are the simulator's own, those of `simulate` on the same scenario. The one
//! thing added here is a guard against measuring twice in one step (each call draws the next
//! noise sample, so a second call would shift the noise sequence against `simulate`'s).

use omniadrc_sim::SimWorld;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{value_error, vec3_f64, ArrayLike1};
use crate::sim::metrics_dict;

/// The simulated robot of a scenario, stepped by a caller with its own commands.
///
/// Per step k (t_k = k·T_s), as in `simulate`: `measure()` gives the sensor's sample of ξ(t_k)
/// (noise, ψ wrapped, dropout → None); the caller gets the command the wheels receive;
/// `advance(applied)` records e = ξ(t_k) − ξ*(t_k) (ψ wrapped) in the metrics, stops on
/// divergence, and integrates the plant to t_(k+1) (RK4 sub-steps, the plant's motor clamp).
///
/// `board_delay_samples = None`: `applied` is what the wheels get from t_k on (held); the
/// plant's own delay model is not used. `board_delay_samples = D` (a board whose delay line
/// imposes τ_b = D·T_s, the `applied` of its telemetry): the plant gives the command of step
/// j = k − D its own delay τ_plant(t_j) as `simulate` does, an extra τ_plant − τ_b on top of
/// the board's; a plant delay model that can be shorter than τ_b is refused (ValueError
/// naming `plant.delay`).
#[pyclass(name = "SimWorld", module = "omniadrc._native")]
pub struct PySimWorld {
    world: SimWorld,
    /// The step `measure` was last called at.
    measured_k: Option<usize>,
}

#[pymethods]
impl PySimWorld {
    /// Builds the world of `scenario` (a scenario dict, as for `simulate`).
    #[new]
    #[pyo3(signature = (scenario, board_delay_samples = None))]
    fn new(scenario: &Bound<'_, PyAny>, board_delay_samples: Option<usize>) -> PyResult<Self> {
        let s = crate::sim::scenario(scenario)?;
        let world = match board_delay_samples {
            None => SimWorld::new(&s),
            Some(d) => SimWorld::with_board_delay(&s, d),
        }
        .map_err(|e| value_error(format!("scenario {e}")))?;
        Ok(Self {
            world,
            measured_k: None,
        })
    }

    /// T_s, s.
    #[getter]
    fn sample_time(&self) -> f64 {
        self.world.sample_time()
    }

    /// Number of control steps of the scenario (`round(duration / T_s)`).
    #[getter]
    fn steps(&self) -> usize {
        self.world.steps()
    }

    /// The board's delay D in samples the world was built for, or None.
    #[getter]
    fn board_delay_samples(&self) -> Option<usize> {
        self.world.board_delay_samples()
    }

    /// Index k of the current step.
    #[getter]
    fn k(&self) -> usize {
        self.world.k()
    }

    /// Robot time t_k = k·T_s, s.
    #[getter]
    fn time(&self) -> f64 {
        self.world.time()
    }

    /// The true pose ξ(t_k) (m, m, rad; ψ continuous).
    #[getter]
    fn pose(&self) -> [f64; 3] {
        self.world.pose()
    }

    /// ξ* of the last `advance` (ψ* continuous; NaN before the first).
    #[getter]
    fn reference(&self) -> [f64; 3] {
        self.world.reference()
    }

    /// e = ξ − ξ* of the last `advance` (ψ wrapped; NaN before the first).
    #[getter]
    fn error(&self) -> [f64; 3] {
        self.world.error()
    }

    /// True once the error exceeded the divergence threshold (or went non-finite).
    #[getter]
    fn diverged(&self) -> bool {
        self.world.diverged()
    }

    /// True when every step of the scenario ran, or it diverged.
    #[getter]
    fn done(&self) -> bool {
        self.world.done()
    }

    /// The sensor's sample of ξ(t_k): `[x, y, ψ]` (ψ wrapped) or None (dropped). Once per
    /// step (ValueError on a second call: the noise sequence is the one `simulate` draws).
    fn measure(&mut self) -> PyResult<Option<[f64; 3]>> {
        let k = self.world.k();
        if self.measured_k == Some(k) {
            return Err(PyValueError::new_err(format!(
                "measure() called twice at step {k}"
            )));
        }
        self.measured_k = Some(k);
        Ok(self.world.measure())
    }

    /// What the controller put out at this step, for the effort and delay-estimate metrics
    /// (call it before `advance`; a step without it has no output, e.g. a missing answer):
    /// `command`, the body command it computed (m/s, m/s, rad/s, before the motor clamp; the
    /// telemetry's `command`), and its delay estimate τ̂ (s; scored with
    /// `[controller.delay_estimation]` against the plant's delay, ignored otherwise).
    fn record_controller_output(
        &mut self,
        command: ArrayLike1<'_>,
        delay_estimate: f64,
    ) -> PyResult<()> {
        let u = vec3_f64(&command, "command")?;
        self.world.record_controller_output(u, delay_estimate);
        Ok(())
    }

    /// Records the error at t_k and integrates to t_(k+1) with the body command `applied`
    /// (m/s, m/s, rad/s; see the class for how it reaches the wheels). Returns False (and does
    /// not integrate) once the run diverged or every step ran.
    fn advance(&mut self, applied: ArrayLike1<'_>) -> PyResult<bool> {
        let u = vec3_f64(&applied, "applied")?;
        Ok(self.world.advance(u))
    }

    /// The metrics so far, with the keys of `simulate`'s `metrics`: rmse, iae, peak,
    /// rmse_steady, iae_steady, peak_steady, effort, effort_steady, floor, floor_with_noise
    /// (each {x, y, psi}; the effort from `record_controller_output`), diverged,
    /// divergence_time, horizon_s, steady_start_s, steps, and delay_estimate (None without
    /// `[controller.delay_estimation]`).
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        metrics_dict(py, &self.world.metrics())
    }

    /// The true disturbance F(t_k) (m/s, m/s, rad/s).
    fn disturbance(&self) -> [f64; 3] {
        self.world.disturbance(self.world.time())
    }

    fn __repr__(&self) -> String {
        format!(
            "SimWorld(k={}, steps={}, board_delay_samples={:?}, diverged={})",
            self.world.k(),
            self.world.steps(),
            self.world.board_delay_samples(),
            self.world.diverged()
        )
    }
}
