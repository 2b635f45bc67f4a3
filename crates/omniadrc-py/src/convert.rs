//! Argument conversion between Python objects and the core's fixed-size types, and the mapping
//! of core errors to Python exceptions.
//!
//! Rules every binding follows:
//! * vectors come in as anything numpy can turn into float64 (`list`, `tuple`, `ndarray`) and
//!   must have exactly the expected length; they go out as new float64 `ndarray`s;
//! * a wrong type is a `TypeError`, a wrong value (length, range, a core configuration error) a
//!   `ValueError` whose message is the core error's `Display` text, on one line.

use std::fmt::Display;

use nalgebra::Vector3;
use numpy::{AllowTypeChange, PyArray1, PyArrayLike1};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyInt;

/// A float64 array-like argument of any length (`list`, `tuple`, `ndarray`).
pub type ArrayLike1<'py> = PyArrayLike1<'py, f64, AllowTypeChange>;

/// `ValueError(text)` with the `Display` text of a core or simulator error, on one line.
pub fn value_error(err: impl Display) -> PyErr {
    PyValueError::new_err(one_line(&err.to_string()))
}

/// Collapses whitespace runs (newlines included) to single spaces.
pub fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// A non-negative integer argument: `TypeError` if it is not an `int`, `ValueError` if it is
/// negative or too large.
pub fn index_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    if !obj.is_instance_of::<PyInt>() {
        return Err(PyTypeError::new_err(format!(
            "{name} must be an int, not {}",
            obj.get_type().name()?
        )));
    }
    let value: i64 = obj
        .extract()
        .map_err(|_| PyValueError::new_err(format!("{name} is out of range")))?;
    usize::try_from(value)
        .map_err(|_| PyValueError::new_err(format!("{name} must be >= 0, got {value}")))
}

/// Reads exactly three components (m, m, rad or m/s, m/s, rad/s) into an f32 vector.
pub fn vec3(arr: &ArrayLike1<'_>, name: &str) -> PyResult<Vector3<f32>> {
    let view = arr.as_array();
    if view.len() != 3 {
        return Err(PyValueError::new_err(format!(
            "{name} must have 3 components, got {}",
            view.len()
        )));
    }
    Ok(Vector3::new(view[0] as f32, view[1] as f32, view[2] as f32))
}

/// Like [`vec3`] but in f64 (simulator-side quantities).
pub fn vec3_f64(arr: &ArrayLike1<'_>, name: &str) -> PyResult<[f64; 3]> {
    let view = arr.as_array();
    if view.len() != 3 {
        return Err(PyValueError::new_err(format!(
            "{name} must have 3 components, got {}",
            view.len()
        )));
    }
    Ok([view[0], view[1], view[2]])
}

/// A new float64 `ndarray` of shape (3,) from an f32 vector.
pub fn array3<'py>(py: Python<'py>, v: &Vector3<f32>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, &[f64::from(v.x), f64::from(v.y), f64::from(v.z)])
}

/// A new float64 `ndarray` of shape (3,) from three f32 values.
pub fn array3_from<'py>(py: Python<'py>, v: &[f32; 3]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, &[f64::from(v[0]), f64::from(v[1]), f64::from(v[2])])
}

/// Parses a discretisation name (`"exact"` or `"euler"`).
pub fn discretization(name: &str) -> PyResult<omniadrc_core::observer::Discretization> {
    use omniadrc_core::observer::Discretization;
    match name {
        "exact" => Ok(Discretization::Exact),
        "euler" => Ok(Discretization::Euler),
        other => Err(PyValueError::new_err(format!(
            "discretization must be \"exact\" or \"euler\", got {other:?}"
        ))),
    }
}

/// The name of a discretisation, as accepted by [`discretization`].
pub fn discretization_name(d: omniadrc_core::observer::Discretization) -> &'static str {
    use omniadrc_core::observer::Discretization;
    match d {
        Discretization::Exact => "exact",
        Discretization::Euler => "euler",
    }
}
