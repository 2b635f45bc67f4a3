//! Bindings of `omniadrc-sim`: scenarios as Python dicts (the TOML file's structure, via
//! `pythonize`), single runs, batches without the GIL, the delay search, and the bare plant.

use numpy::ndarray::Array2;
use numpy::{AllowTypeChange, PyArray1, PyArray2, PyArrayLike2};
use omniadrc_sim::delay::CommandChannel;
use omniadrc_sim::disturbance::DisturbanceField;
use omniadrc_sim::measurement::wrap_angle;
use omniadrc_sim::plant::Plant;
use omniadrc_sim::runner::{AxisMetrics, RunMetrics, RunResult, TimeSeries};
use omniadrc_sim::scenario::MAX_SUBSTEPS;
use omniadrc_sim::sweep::{DelaySearch, DelaySearchResult, TrackingCriterion};
use omniadrc_sim::{ControllerKind, Disturbance, Scenario, SimError};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use pythonize::{pythonize, Depythonizer};
use serde::de::DeserializeOwned;

use crate::convert::{one_line, value_error, vec3_f64, ArrayLike1};

/// Deserializes a Python object (dict from `tomllib`, JSON, …) into `T`; the error names the
/// dotted path of the field (`what` prefixes it, e.g. "scenario").
fn from_py<T: DeserializeOwned>(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<T> {
    let mut de = Depythonizer::from_object(obj);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        let inner = inner
            .strip_prefix("TypeError: ")
            .unwrap_or(&inner)
            .to_string();
        if path.is_empty() || path == "." {
            PyValueError::new_err(one_line(&format!("{what}: {inner}")))
        } else {
            PyValueError::new_err(one_line(&format!("{what} field {path}: {inner}")))
        }
    })
}

pub(crate) fn sim_error(e: SimError) -> PyErr {
    value_error(format!("scenario {e}"))
}

/// A validated scenario from a dict (errors name the field).
pub fn scenario(obj: &Bound<'_, PyAny>) -> PyResult<Scenario> {
    let s: Scenario = from_py(obj, "scenario")?;
    s.validate().map_err(sim_error)?;
    Ok(s)
}

fn to_py<'py, T: serde::Serialize>(py: Python<'py>, value: &T) -> PyResult<Bound<'py, PyAny>> {
    pythonize(py, value).map_err(|e| PyValueError::new_err(e.to_string()))
}

fn axis_dict<'py>(py: Python<'py>, v: &[f64; 3]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("x", v[0])?;
    d.set_item("y", v[1])?;
    d.set_item("psi", v[2])?;
    Ok(d)
}

/// The metrics dict: `rmse`, `iae`, `peak`, `rmse_steady`, `iae_steady`, `peak_steady`
/// (each `{"x", "y", "psi"}`), `diverged`, `divergence_time`, `horizon_s`, `steady_start_s`,
/// `steps`, `effort`, `effort_steady` (RMS command rate of change), `floor` (`σ √(τ³/3)`) and
/// `floor_with_noise` (`Scenario::prediction_floor_with_noise`), each `{"x", "y", "psi"}`, and `delay_estimate` (`{"final_s", "converged_at_s",
/// "max_error_s"}` with `[controller.delay_estimation]`, else `None`).
pub(crate) fn metrics_dict<'py>(py: Python<'py>, m: &RunMetrics) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let put = |a: &AxisMetrics, suffix: &str| -> PyResult<()> {
        d.set_item(format!("rmse{suffix}"), axis_dict(py, &a.rmse)?)?;
        d.set_item(format!("iae{suffix}"), axis_dict(py, &a.iae)?)?;
        d.set_item(format!("peak{suffix}"), axis_dict(py, &a.peak)?)?;
        Ok(())
    };
    put(&m.overall, "")?;
    put(&m.steady, "_steady")?;
    d.set_item("diverged", m.diverged)?;
    d.set_item("divergence_time", m.divergence_time)?;
    d.set_item("horizon_s", m.horizon_s)?;
    d.set_item("steady_start_s", m.steady_start_s)?;
    d.set_item("steps", m.steps)?;
    d.set_item("effort", axis_dict(py, &m.effort)?)?;
    d.set_item("effort_steady", axis_dict(py, &m.effort_steady)?)?;
    d.set_item("floor", axis_dict(py, &m.floor)?)?;
    d.set_item("floor_with_noise", axis_dict(py, &m.floor_with_noise)?)?;
    match &m.delay_estimate {
        Some(e) => {
            let de = PyDict::new(py);
            de.set_item("final_s", e.final_s)?;
            de.set_item("converged_at_s", e.converged_at_s)?;
            de.set_item("max_error_s", e.max_error_s)?;
            d.set_item("delay_estimate", de)?;
        }
        None => d.set_item("delay_estimate", py.None())?,
    }
    Ok(d)
}

fn series_array<'py>(py: Python<'py>, rows: &[[f64; 3]]) -> Bound<'py, PyArray2<f64>> {
    let flat = rows.as_flattened().to_vec();
    let a = Array2::from_shape_vec((rows.len(), 3), flat).unwrap_or_else(|_| Array2::zeros((0, 3)));
    PyArray2::from_owned_array(py, a)
}

fn result_dict<'py>(py: Python<'py>, r: &RunResult) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let s: &TimeSeries = &r.series;
    d.set_item("t", PyArray1::from_slice(py, &s.t))?;
    for (name, rows) in s.vector_series() {
        d.set_item(name, series_array(py, rows))?;
    }
    d.set_item(
        "delay_estimate",
        PyArray1::from_slice(py, &s.delay_estimate),
    )?;
    d.set_item(
        "delay_confidence",
        PyArray1::from_slice(py, &s.delay_confidence),
    )?;
    // The tracking error e = ξ − ξ* (ψ wrapped), as the metrics use it.
    let error: Vec<[f64; 3]> = s
        .pose
        .iter()
        .zip(&s.reference)
        .map(|(p, r)| [p[0] - r[0], p[1] - r[1], wrap_angle(p[2] - r[2])])
        .collect();
    d.set_item("error", series_array(py, &error))?;
    d.set_item("metrics", metrics_dict(py, &r.metrics)?)?;
    Ok(d)
}

/// Runs one closed loop. `scenario` is a dict with the structure of a scenario TOML file
/// (every table and field optional). Returns the time series as numpy arrays (`t` (n,), and
/// (n, 3) `pose`, `reference`, `reference_velocity`, `measured`, `estimate`, `disturbance`,
/// `disturbance_estimate`, `predicted_disturbance`, `command_unsaturated`, `command`,
/// `applied`, `wheel_speeds`, `error`), (n,) `delay_estimate` (s) and `delay_confidence`
/// (0..1), and `metrics` (dict). Releases the GIL while running.
/// A run longer than `omniadrc_sim::scenario::MAX_STEPS` steps is refused by the scenario's
/// validation (ValueError naming `run.duration`).
#[pyfunction]
pub fn simulate<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let s = self::scenario(scenario)?;
    let result = py.detach(|| omniadrc_sim::run(&s)).map_err(sim_error)?;
    result_dict(py, &result)
}

/// Runs many scenarios in parallel on all cores, without the GIL. With `metrics_only=True`
/// (default) each item is the metrics dict alone, else the full result dict of `simulate`.
/// An invalid scenario raises ValueError naming its index and field.
#[pyfunction]
#[pyo3(signature = (scenarios, metrics_only = true))]
pub fn simulate_batch<'py>(
    py: Python<'py>,
    scenarios: &Bound<'py, PyAny>,
    metrics_only: bool,
) -> PyResult<Bound<'py, PyList>> {
    let items: Vec<Bound<'py, PyAny>> = scenarios
        .try_iter()
        .map_err(|_| PyTypeError::new_err("scenarios must be an iterable of dicts"))?
        .collect::<PyResult<_>>()?;
    let mut parsed = Vec::with_capacity(items.len());
    for (i, obj) in items.iter().enumerate() {
        parsed.push(
            self::scenario(obj)
                .map_err(|e| PyValueError::new_err(format!("scenarios[{i}]: {}", e.value(py))))?,
        );
    }
    let out = PyList::empty(py);
    if metrics_only {
        let results = py.detach(|| omniadrc_sim::run_batch_metrics_only(&parsed));
        for (i, r) in results.into_iter().enumerate() {
            let m = r.map_err(|e| value_error(format!("scenarios[{i}]: scenario {e}")))?;
            out.append(metrics_dict(py, &m)?)?;
        }
    } else {
        let results = py.detach(|| omniadrc_sim::run_batch(&parsed));
        for (i, r) in results.into_iter().enumerate() {
            let r = r.map_err(|e| value_error(format!("scenarios[{i}]: scenario {e}")))?;
            out.append(result_dict(py, &r)?)?;
        }
    }
    Ok(out)
}

/// The scenario with every default filled in, as a dict (validated).
#[pyfunction]
pub fn normalize_scenario<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    to_py(py, &self::scenario(scenario)?)
}

/// The predictor settings the proposed controller of `scenario` uses (the automatic rule
/// resolved): `{"terms": [x, y, psi], "filter": [...], "outer_filter": [...]}` (rad/s, 0 =
/// none), `"oscillator"` (rad/s, 0 = none), plus `"mode"`.
#[pyfunction]
pub fn predictor_settings<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let s = self::scenario(scenario)?;
    let p = s.predictor_settings().map_err(sim_error)?;
    let d = PyDict::new(py);
    let order = s.observer.order;
    d.set_item("mode", to_py(py, &s.predictor.mode)?)?;
    d.set_item("terms", p.terms.map(|q| q.min(order)).to_vec())?;
    d.set_item("filter", p.filter_bandwidth.map(f64::from).to_vec())?;
    d.set_item("outer_filter", p.outer_bandwidth.map(f64::from).to_vec())?;
    d.set_item("oscillator", f64::from(p.oscillator))?;
    Ok(d)
}

/// The scenario (validated) as TOML text that `scenario_from_toml` and the TOML loaders read
/// back to the same scenario.
#[pyfunction]
pub fn scenario_to_toml(scenario: &Bound<'_, PyAny>) -> PyResult<String> {
    self::scenario(scenario)?
        .to_toml_string()
        .map_err(sim_error)
}

/// Parses scenario TOML text with the Rust parser (the same files Python reads with
/// `tomllib`), validated, as a normalised dict.
#[pyfunction]
pub fn scenario_from_toml<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    let s = Scenario::from_toml_str(text).map_err(sim_error)?;
    to_py(py, &s)
}

/// The scenario with controller delay `tau` (s) and the plant's delay moved with it (a
/// constant becomes `tau`, a jitter nominal follows; a trace is an error), normalised. A
/// controller that learns the delay keeps learning it around `tau`: its guess and bounds are
/// scaled by `tau` / the old delay (at `tau` = 0 the delay is fixed instead).
#[pyfunction]
pub fn scenario_with_delay<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
    tau: f64,
) -> PyResult<Bound<'py, PyAny>> {
    let s: Scenario = from_py(scenario, "scenario")?;
    let s = s.with_delay(tau).map_err(sim_error)?;
    s.validate().map_err(sim_error)?;
    to_py(py, &s)
}

/// The disturbance preset `name` (`none`, `constant`, `sinusoid`, `step`, `slope`,
/// `random-walk`) of size `magnitude` (default 0.05 m/s and rad/s), as the scenario's
/// `disturbance` table (dict).
#[pyfunction]
#[pyo3(signature = (name, magnitude = None))]
pub fn disturbance_preset<'py>(
    py: Python<'py>,
    name: &str,
    magnitude: Option<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    let d = Disturbance::preset(name, magnitude).map_err(|e| value_error(e.to_string()))?;
    to_py(py, &d)
}

fn controller_kind(name: &str) -> PyResult<ControllerKind> {
    ControllerKind::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = ControllerKind::ALL.iter().map(|k| k.name()).collect();
        PyValueError::new_err(format!(
            "controller must be one of {}, got {name:?}",
            names.join(", ")
        ))
    })
}

fn search_dict<'py>(py: Python<'py>, r: &DelaySearchResult) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("controller", r.controller.name())?;
    d.set_item("largest_tracked_delay", r.largest_tracked_delay)?;
    d.set_item("first_failed_delay", r.first_failed_delay)?;
    let trials = PyList::empty(py);
    for t in &r.trials {
        let item = PyDict::new(py);
        item.set_item("delay", t.delay)?;
        item.set_item("tracked", t.tracked)?;
        item.set_item("metrics", metrics_dict(py, &t.metrics)?)?;
        trials.append(item)?;
    }
    d.set_item("trials", trials)?;
    Ok(d)
}

/// Searches the largest delay `controller` tracks on `scenario` (GIL released, parallel).
///
/// `search`: `{"kind": "grid", "delays": [...]}` or `{"kind": "bisection", "low": s,
/// "high": s, "tolerance": s}` (default: bisection over [0, 2] s to 0.01 s). `criterion`:
/// `{"max_steady_position_rmse": m, "max_steady_heading_rmse": rad}` (default 0.05 m).
/// Returns `controller`, `largest_tracked_delay`, `first_failed_delay` (s or None) and
/// `trials` (list of `{delay, tracked, metrics}`).
#[pyfunction]
#[pyo3(signature = (scenario, controller, search = None, criterion = None))]
pub fn largest_tracked_delay<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
    controller: &str,
    search: Option<&Bound<'py, PyAny>>,
    criterion: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let s = self::scenario(scenario)?;
    let kind = controller_kind(controller)?;
    let search: DelaySearch = match search {
        Some(obj) => from_py(obj, "search")?,
        None => DelaySearch::Bisection {
            low: 0.0,
            high: 2.0,
            tolerance: 0.01,
        },
    };
    let criterion: TrackingCriterion = match criterion {
        Some(obj) => from_py(obj, "criterion")?,
        None => TrackingCriterion::default(),
    };
    let result = py
        .detach(|| omniadrc_sim::largest_tracked_delay(&s, kind, &search, &criterion))
        .map_err(|e| value_error(e.to_string()))?;
    search_dict(py, &result)
}

/// Integrates the simulator's plant `ξ̇ = R(ψ) U(t − delay) + F(t)` (f64, RK4 on `substeps`
/// sub-steps per period) for a given command sequence: command `k` (row of `commands`,
/// (n, 3), body frame) is sent at `k·ts` and takes effect at `k·ts + delay`; before the first
/// arrival the command is zero. `disturbance` is a scenario `disturbance` table (dict) or
/// None. Returns the poses at `0, ts, …, n·ts` ((n + 1, 3); ψ continuous). For checking the
/// plant against an independent integrator.
#[pyfunction]
#[pyo3(signature = (initial_pose, commands, ts, substeps = 4, delay = 0.0, disturbance = None, seed = 0))]
#[allow(clippy::too_many_arguments)]
pub fn integrate_plant<'py>(
    py: Python<'py>,
    initial_pose: ArrayLike1<'py>,
    commands: PyArrayLike2<'py, f64, AllowTypeChange>,
    ts: f64,
    substeps: usize,
    delay: f64,
    disturbance: Option<&Bound<'py, PyAny>>,
    seed: u64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let p0 = vec3_f64(&initial_pose, "initial_pose")?;
    let u = commands.as_array();
    if u.ncols() != 3 {
        return Err(PyValueError::new_err(format!(
            "commands must have shape (n, 3), got {:?}",
            u.shape()
        )));
    }
    if !(ts.is_finite() && ts > 0.0) {
        return Err(PyValueError::new_err(format!(
            "ts must be finite and > 0 s, got {ts}"
        )));
    }
    if !(delay.is_finite() && delay >= 0.0) {
        return Err(PyValueError::new_err(format!(
            "delay must be finite and >= 0 s, got {delay}"
        )));
    }
    if !(1..=MAX_SUBSTEPS).contains(&substeps) {
        return Err(PyValueError::new_err(format!(
            "substeps must be in 1..={MAX_SUBSTEPS}, got {substeps}"
        )));
    }
    let dist: Disturbance = match disturbance {
        Some(obj) => from_py(obj, "disturbance")?,
        None => Disturbance::default(),
    };
    dist.validate().map_err(|e| value_error(e.to_string()))?;
    let n = u.nrows();
    let rows: Vec<[f64; 3]> = (0..n).map(|k| [u[(k, 0)], u[(k, 1)], u[(k, 2)]]).collect();
    let poses = py.detach(|| {
        let duration = n as f64 * ts;
        let field = DisturbanceField::new(&dist, duration, ts, seed);
        let mut channel = CommandChannel::new([0.0; 3], (delay / ts).ceil() as usize + 2);
        let mut plant = Plant::new(p0);
        let mut out = Vec::with_capacity(n + 1);
        out.push(plant.pose());
        for (k, row) in rows.iter().enumerate() {
            let t = k as f64 * ts;
            channel.send(t + delay, *row);
            channel.deliver_until(t);
            plant.advance(t, ts, substeps, &mut channel, &field);
            out.push(plant.pose());
        }
        out
    });
    Ok(series_array(py, &poses))
}

/// Names of the built-in scenarios (the files of the repository's `scenarios/` folder,
/// compiled into the simulator), sorted.
#[pyfunction]
pub fn builtin_scenario_names() -> Vec<&'static str> {
    omniadrc_sim::scenario::BUILTIN_SCENARIOS
        .iter()
        .map(|(n, _)| *n)
        .collect()
}

/// The TOML text of the built-in scenario `name`, exactly as the file reads (comments
/// included). `ValueError` naming the known scenarios for any other name.
#[pyfunction]
pub fn builtin_scenario_text(name: &str) -> PyResult<&'static str> {
    let files = &omniadrc_sim::scenario::BUILTIN_SCENARIOS;
    files
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| {
            let names: Vec<&str> = files.iter().map(|(n, _)| *n).collect();
            PyValueError::new_err(format!(
                "unknown scenario {name:?}: not one of {}",
                names.join(", ")
            ))
        })
}

/// The scenario as the board receives it: `{"config": …, "trajectory": …,
/// "initial_estimate": [x, y, ψ] | None}`, the `set_config` body, the `start_trajectory`
/// trajectory and its initial estimate in the protocol's dict form (what `encode_host` takes;
/// floats as the shortest decimal of their f32). The one mapping from scenario fields to board
/// fields (`omniadrc_sim::board`, which documents it); `speed_*` and `telemetry_divider` are
/// the board's own. `ValueError` naming the field for what the board cannot run.
#[pyfunction]
#[pyo3(signature = (scenario, *, speed_kp=0.0, speed_ki=0.0, speed_ff=0.1, telemetry_divider=1))]
pub fn board_setup<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
    speed_kp: f32,
    speed_ki: f32,
    speed_ff: f32,
    telemetry_divider: u8,
) -> PyResult<Bound<'py, PyDict>> {
    use crate::protocol::{config_to_dict, tidy, trajectory_to_dict};
    let s = self::scenario(scenario)?;
    let link = omniadrc_sim::BoardLinkSettings {
        speed_kp,
        speed_ki,
        speed_ff,
        telemetry_divider,
    };
    let b = omniadrc_sim::board_setup(&s, &link).map_err(sim_error)?;
    let d = PyDict::new(py);
    d.set_item("config", config_to_dict(py, &b.config, tidy)?)?;
    d.set_item("trajectory", trajectory_to_dict(py, &b.trajectory, tidy)?)?;
    match b.initial_estimate {
        Some(e) => d.set_item("initial_estimate", PyList::new(py, e.map(tidy))?)?,
        None => d.set_item("initial_estimate", py.None())?,
    }
    Ok(d)
}

/// The controller's delay in samples of a (validated) scenario, `round(controller.delay /
/// run.sample_time)`: the one rounding, used by the simulator and sent to the board as
/// `delay_samples`. `ValueError` if the delay is not a whole number of samples.
#[pyfunction]
pub fn scenario_delay_samples(scenario: &Bound<'_, PyAny>) -> PyResult<usize> {
    Ok(self::scenario(scenario)?.delay_samples())
}
