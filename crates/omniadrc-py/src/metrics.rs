//! Tracking metrics of an error series and the command effort of a command series, computed
//! by the core's streaming `TrackingMetrics` and `CommandEffort` (the accumulators the
//! simulator uses), for series the host records itself, and the dominant oscillation of a
//! recorded disturbance estimate (the simulator's `identify_oscillation`).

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

/// The dominant oscillation of the columns of `signals` ((n, k), e.g. a run's
/// `disturbance_estimate[:, :2]`, m/s) sampled at the times `t` ((n,), s, increasing), with a
/// frequency in `[lo, hi]` rad/s (the simulator's `identify_oscillation`: per column the
/// least-squares fit `a + b (t − t̄) + c cos ωt + s sin ωt`, ω minimising the summed
/// residual): `{"frequency": ω rad/s, "amplitude": [per column], "explained": share 0–1,
/// "prominence": ≥ 2}`, or `None` when there is no clear peak inside the range. The search
/// starts where the record holds three periods. `ValueError` naming the argument for bad input.
#[pyfunction]
pub fn identify_oscillation<'py>(
    py: Python<'py>,
    t: PyArrayLike1<'py, f64>,
    signals: PyArrayLike2<'py, f64>,
    lo: f64,
    hi: f64,
) -> PyResult<Option<Bound<'py, PyDict>>> {
    let t: &PyReadonlyArray1<'py, f64> = &t;
    let signals: &PyReadonlyArray2<'py, f64> = &signals;
    let t: Vec<f64> = t.as_array().iter().copied().collect();
    let s = signals.as_array();
    if s.nrows() != t.len() {
        return Err(PyValueError::new_err(format!(
            "signals must have one row per time, got {} rows for {} times",
            s.nrows(),
            t.len()
        )));
    }
    let columns: Vec<Vec<f64>> = s.columns().into_iter().map(|c| c.to_vec()).collect();
    let refs: Vec<&[f64]> = columns.iter().map(Vec::as_slice).collect();
    let found = omniadrc_sim::identify_oscillation(&t, &refs, lo, hi)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    found
        .map(|o| {
            let d = PyDict::new(py);
            d.set_item("frequency", o.frequency)?;
            d.set_item("amplitude", o.amplitude)?;
            d.set_item("explained", o.explained)?;
            d.set_item("prominence", o.prominence)?;
            Ok(d)
        })
        .transpose()
}
