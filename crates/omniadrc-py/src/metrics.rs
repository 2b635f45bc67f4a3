//! Tracking metrics of an error series, computed by the core's streaming `TrackingMetrics`
//! (the same accumulator the simulator uses), for series the host records itself.

use numpy::{PyArrayLike2, PyReadonlyArray2};
use omniadrc_core::angle::Pose;
use omniadrc_core::metrics::TrackingMetrics;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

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
    if !(sample_time.is_finite() && sample_time > 0.0) {
        return Err(PyValueError::new_err(format!(
            "sample_time must be a positive number of seconds, got {sample_time}"
        )));
    }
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
