//! Tracking metrics of an error series and the command effort of a command series, computed
//! by the core's streaming `TrackingMetrics` and `CommandEffort` (the accumulators the
//! simulator uses), for series the host records itself.

use numpy::{PyArrayLike1, PyArrayLike2, PyReadonlyArray1, PyReadonlyArray2};
use omniadrc_core::angle::Pose;
use omniadrc_core::metrics::{CommandEffort, TrackingMetrics};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// `ValueError` unless `sample_time` is a positive number of seconds.
fn check_sample_time(sample_time: f64) -> PyResult<()> {
    if sample_time.is_finite() && sample_time > 0.0 {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!(
            "sample_time must be a positive number of seconds, got {sample_time}"
        )))
    }
}

fn axes<'py>(py: Python<'py>, v: [f64; 3]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("x", v[0])?;
    d.set_item("y", v[1])?;
    d.set_item("psi", v[2])?;
    Ok(d)
}

/// RMSE, IAE and peak |e| per axis of an error series `errors` ((n, 3): m, m, rad, ψ already
/// wrapped) sampled every `sample_time` s: `{"rmse": {x, y, psi}, "iae": …, "peak": …,
/// "samples": n}` (RMSE = sqrt(mean e²), IAE = Σ|e|·T_s, peak = max|e|; NaN with no samples).
#[pyfunction]
pub fn tracking_metrics<'py>(
    py: Python<'py>,
    errors: PyArrayLike2<'py, f64>,
    sample_time: f64,
) -> PyResult<Bound<'py, PyDict>> {
    check_sample_time(sample_time)?;
    let errors: &PyReadonlyArray2<'py, f64> = &errors;
    let e = errors.as_array();
    if e.ncols() != 3 {
        return Err(PyValueError::new_err(format!(
            "errors must have shape (n, 3), got (n, {})",
            e.ncols()
        )));
    }
    let mut m = TrackingMetrics::new();
    for row in e.rows() {
        m.update(
            &Pose::new(row[0] as f32, row[1] as f32, row[2] as f32),
            sample_time as f32,
        );
    }
    let out = PyDict::new(py);
    out.set_item("rmse", axes(py, m.rmse())?)?;
    out.set_item("iae", axes(py, m.iae())?)?;
    out.set_item("peak", axes(py, m.peak())?)?;
    out.set_item("samples", m.samples())?;
    Ok(out)
}

/// The command effort (the core's `CommandEffort`: RMS of `(U_k − U_(k−1)) / T_s` per axis over
/// the pairs of consecutive steps) of the commands `commands` ((n, 3): m/s, m/s, rad/s) of the
/// control steps `steps` (n step indices, increasing; a missing step breaks the series),
/// `sample_time` s apart; the steady window is the steps from `steady_from`:
/// `{"effort": {x, y, psi}, "effort_steady": {x, y, psi}, "pairs": n}` (m/s², rad/s²; `None`
/// without a pair, e.g. telemetry of every n-th step only).
#[pyfunction]
pub fn command_effort<'py>(
    py: Python<'py>,
    steps: PyArrayLike1<'py, i64>,
    commands: PyArrayLike2<'py, f64>,
    sample_time: f64,
    steady_from: i64,
) -> PyResult<Bound<'py, PyDict>> {
    check_sample_time(sample_time)?;
    let steps: &PyReadonlyArray1<'py, i64> = &steps;
    let commands: &PyReadonlyArray2<'py, f64> = &commands;
    let (k, u) = (steps.as_array(), commands.as_array());
    if u.ncols() != 3 || u.nrows() != k.len() {
        return Err(PyValueError::new_err(format!(
            "commands must have shape (n, 3) with n = len(steps) = {}, got ({}, {})",
            k.len(),
            u.nrows(),
            u.ncols()
        )));
    }
    let mut effort = CommandEffort::new();
    let mut last: Option<i64> = None;
    for (step, row) in k.iter().zip(u.rows()) {
        if *step < 0 || last.is_some_and(|l| *step <= l) {
            return Err(PyValueError::new_err(format!(
                "steps must be increasing step indices >= 0, got {step} after {last:?}"
            )));
        }
        last = Some(*step);
        effort.update(
            *step as u64,
            [row[0], row[1], row[2]],
            sample_time,
            *step >= steady_from,
        );
    }
    let (pairs, steady_pairs) = effort.pairs();
    let out = PyDict::new(py);
    for (key, n, value) in [
        ("effort", pairs, effort.rms()),
        ("effort_steady", steady_pairs, effort.rms_steady()),
    ] {
        // None, not 0, without a pair
        if n > 0 {
            out.set_item(key, axes(py, value)?)?;
        } else {
            out.set_item(key, py.None())?;
        }
    }
    out.set_item("pairs", pairs)?;
    Ok(out)
}
