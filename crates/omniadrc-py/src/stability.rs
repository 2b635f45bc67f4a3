//! Bindings of `omniadrc_core::stability`: Proposition 1's matrix `A0`.

use numpy::ndarray::Array2;
use numpy::{Complex64, PyArray1, PyArray2};
use omniadrc_core::stability;
use pyo3::prelude::*;

use crate::convert::value_error;
use crate::observer::design;

/// The per-axis block of Proposition 1's `A0` ((p+2)×(p+2) float64), state order
/// `[Δ, δ0, …, δ(p−1), ε]`, for the continuous observer gains of (p, ζ, ω_n, p_d) and the
/// tracking gain `k` (1/s) of one axis.
#[pyfunction]
pub fn closed_loop_matrix<'py>(
    py: Python<'py>,
    order: &Bound<'py, PyAny>,
    zeta: f64,
    wn: f64,
    pd: f64,
    k: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let d = design(order, zeta, wn, pd)?;
    let (a, n) = stability::closed_loop_matrix(&d, k).map_err(value_error)?;
    Ok(PyArray2::from_owned_array(
        py,
        Array2::from_shape_fn((n, n), |(i, j)| a[i][j]),
    ))
}

/// The eigenvalues of the per-axis `A0` (complex128 array of length p + 2), computed by the
/// core (balanced real Schur decomposition).
#[pyfunction]
pub fn closed_loop_eigenvalues<'py>(
    py: Python<'py>,
    order: &Bound<'py, PyAny>,
    zeta: f64,
    wn: f64,
    pd: f64,
    k: f64,
) -> PyResult<Bound<'py, PyArray1<Complex64>>> {
    let d = design(order, zeta, wn, pd)?;
    let (eig, n) = stability::closed_loop_eigenvalues(&d, k).map_err(value_error)?;
    let v: Vec<Complex64> = eig
        .iter()
        .take(n)
        .map(|&(re, im)| Complex64::new(re, im))
        .collect();
    Ok(PyArray1::from_vec(py, v))
}

/// Whether the per-axis `A0` is Hurwitz (Proposition 1's hypothesis).
#[pyfunction]
pub fn is_hurwitz(order: &Bound<'_, PyAny>, zeta: f64, wn: f64, pd: f64, k: f64) -> PyResult<bool> {
    let d = design(order, zeta, wn, pd)?;
    stability::is_hurwitz(&d, k).map_err(value_error)
}
