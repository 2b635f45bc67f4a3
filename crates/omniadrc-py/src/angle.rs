//! Bindings of `omniadrc_core::angle`: wrapping, unwrapping and the planar rotation.

use numpy::{AllowTypeChange, PyArray2, PyArrayDyn, PyArrayLikeDyn};
use omniadrc_core::angle;
use pyo3::prelude::*;

use crate::convert::{array3, vec3, ArrayLike1};

/// Wraps angles (rad) to `(−π, π]` with the core's f32 `wrap_angle` (a float gives a float,
/// an array an array of the same shape). Non-finite input gives NaN.
#[pyfunction]
pub fn wrap_angle<'py>(py: Python<'py>, angle: &Bound<'py, PyAny>) -> PyResult<Py<PyAny>> {
    if let Ok(a) = angle.extract::<f64>() {
        return Ok(f64::from(angle::wrap_angle(a as f32))
            .into_pyobject(py)?
            .into_any()
            .unbind());
    }
    let arr: PyArrayLikeDyn<'py, f64, AllowTypeChange> = angle.extract()?;
    let out = arr
        .as_array()
        .mapv(|a| f64::from(angle::wrap_angle(a as f32)));
    Ok(PyArrayDyn::from_owned_array(py, out).into_any().unbind())
}

/// `a + 2πk` closest to `previous` (rad), the core's `unwrap_near`.
#[pyfunction]
pub fn unwrap_near(a: f64, previous: f64) -> f64 {
    f64::from(angle::unwrap_near(a as f32, previous as f32))
}

/// The rotation matrix `R(ψ)` (3×3 float64) of the plant `ξ̇ = R(ψ) U + F`.
#[pyfunction]
pub fn rotation(py: Python<'_>, psi: f64) -> Bound<'_, PyArray2<f64>> {
    let r = angle::rotation(psi as f32);
    let m = numpy::ndarray::Array2::from_shape_fn((3, 3), |(i, j)| f64::from(r[(i, j)]));
    PyArray2::from_owned_array(py, m)
}

/// `R(ψ) u`: a body-frame velocity in the world frame.
#[pyfunction]
pub fn body_to_world<'py>(
    py: Python<'py>,
    psi: f64,
    u: crate::convert::ArrayLike1<'py>,
) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
    let u = vec3(&u, "u")?;
    Ok(array3(py, &angle::body_to_world(psi as f32, &u)))
}

/// `R(ψ)ᵀ v`: a world-frame velocity in the body frame.
#[pyfunction]
pub fn world_to_body<'py>(
    py: Python<'py>,
    psi: f64,
    v: ArrayLike1<'py>,
) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
    let v = vec3(&v, "v")?;
    Ok(array3(py, &angle::world_to_body(psi as f32, &v)))
}

/// `a − b` with the ψ component wrapped to `(−π, π]`.
#[pyfunction]
pub fn pose_error<'py>(
    py: Python<'py>,
    a: ArrayLike1<'py>,
    b: ArrayLike1<'py>,
) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
    let a = vec3(&a, "a")?;
    let b = vec3(&b, "b")?;
    Ok(array3(py, &angle::pose_error(&a, &b)))
}
