//! Bindings of `omniadrc_core::observer` and `omniadrc_core::predictor`: gain design and the
//! three-axis extended state observer.

use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2};
use omniadrc_core::observer::{self as core_obs, ObserverDesign};
use omniadrc_core::predictor;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::convert::{array3, discretization_name, index_arg, value_error, vec3, ArrayLike1};

/// Builds a validated design; `order` is p (extended states per axis).
pub fn design(order: &Bound<'_, PyAny>, zeta: f64, wn: f64, pd: f64) -> PyResult<ObserverDesign> {
    let p = index_arg(order, "order")?;
    ObserverDesign::new(p, zeta, wn, pd).map_err(value_error)
}

/// The leading `n × n` block of a 7 × 7 matrix as a float64 `ndarray`.
fn square<'py>(py: Python<'py>, m: &[[f64; 7]; 7], n: usize) -> Bound<'py, PyArray2<f64>> {
    PyArray2::from_owned_array(py, Array2::from_shape_fn((n, n), |(i, j)| m[i][j]))
}

/// Observer gains for (p, ζ, ω_n, p_d), and with `ts` the sampled gains.
///
/// Returns a dict: `continuous` (list of p + 1 floats, `[l_ξ, l_0, …, l_(p−1)]`, the
/// coefficients s^p … s^0 of `(s² + 2ζω_n s + ω_n²)(s + p_d)^(p−1)`), `poles` (list of
/// `[re, im]`, rad/s), and when `ts` (s) is given `discrete` (list, the gains `L` of
/// `x_{k+1} = Φ x_k + Γ v_k + L (y_k − C x_k)`), `error_transition` ((p+1)×(p+1) ndarray,
/// `Φ − L C` of one axis), `ts` and `discretization`.
#[pyfunction]
#[pyo3(signature = (order, zeta, wn, pd, ts = None, discretization = "exact"))]
pub fn design_observer_gains<'py>(
    py: Python<'py>,
    order: &Bound<'py, PyAny>,
    zeta: f64,
    wn: f64,
    pd: f64,
    ts: Option<f64>,
    discretization: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let d = design(order, zeta, wn, pd)?;
    let disc = crate::convert::discretization(discretization)?;
    let n = d.order();
    let gains = d.continuous_gains().map_err(value_error)?;
    let poles = d.continuous_poles().map_err(value_error)?;
    let out = PyDict::new(py);
    out.set_item("order", d.extended_states)?;
    out.set_item("continuous", PyList::new(py, gains.as_slice())?)?;
    let pole_list: Vec<[f64; 2]> = poles.iter().take(n).map(|&(re, im)| [re, im]).collect();
    out.set_item("poles", pole_list)?;
    if let Some(ts) = ts {
        let sample_time = ts as f32;
        let discrete = d.discrete_gains(ts, disc).map_err(value_error)?;
        out.set_item("discrete", PyList::new(py, discrete.as_slice())?)?;
        let observer =
            core_obs::ExtendedStateObserver::new(&d, sample_time, disc).map_err(value_error)?;
        let (m, n) = observer.error_transition();
        out.set_item("error_transition", square(py, &m, n))?;
        out.set_item("ts", ts)?;
        out.set_item("discretization", discretization_name(disc))?;
    }
    Ok(out)
}

/// The three-axis extended state observer of the paper (f32 state, fixed size).
///
/// `ExtendedStateObserver(order, zeta, wn, pd, ts, discretization="exact")`: p = `order`
/// extended states per axis (1 … 6), ζ, ω_n (rad/s), p_d (rad/s), sample time `ts` (s).
#[pyclass(module = "omniadrc._native")]
#[derive(Clone)]
pub struct ExtendedStateObserver {
    inner: core_obs::ExtendedStateObserver,
}

#[pymethods]
impl ExtendedStateObserver {
    #[new]
    #[pyo3(signature = (order, zeta, wn, pd, ts, discretization = "exact"))]
    fn new(
        order: &Bound<'_, PyAny>,
        zeta: f64,
        wn: f64,
        pd: f64,
        ts: f64,
        discretization: &str,
    ) -> PyResult<Self> {
        let d = design(order, zeta, wn, pd)?;
        let disc = crate::convert::discretization(discretization)?;
        core_obs::ExtendedStateObserver::new(&d, ts as f32, disc)
            .map(|inner| Self { inner })
            .map_err(value_error)
    }

    /// Sets ξ̂ = pose and ρ̂ = 0.
    fn initialize(&mut self, pose: ArrayLike1<'_>) -> PyResult<()> {
        let pose = vec3(&pose, "pose")?;
        self.inner.initialize(&pose);
        Ok(())
    }

    /// Zeroes the state and marks the observer uninitialised.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// One sample step with the measured pose (or None: open loop) and the body command the
    /// plant receives over this sample. The first measurement initialises the observer.
    #[pyo3(signature = (measured, applied))]
    fn update(
        &mut self,
        measured: Option<ArrayLike1<'_>>,
        applied: ArrayLike1<'_>,
    ) -> PyResult<()> {
        let measured = measured.map(|m| vec3(&m, "measured")).transpose()?;
        let applied = vec3(&applied, "applied")?;
        self.inner.update(measured.as_ref(), &applied);
        Ok(())
    }

    /// Runs `update` over rows: `measured` (n, 3) (NaN rows are dropped samples) and `applied`
    /// (n, 3). Returns a dict of (n, 3) arrays `pose_estimate` and `disturbance_estimate`
    /// (after each step) and, for p ≥ 1, `extended_states` of shape (n, p, 3).
    fn update_many<'py>(
        &mut self,
        py: Python<'py>,
        measured: numpy::PyArrayLike2<'py, f64, numpy::AllowTypeChange>,
        applied: numpy::PyArrayLike2<'py, f64, numpy::AllowTypeChange>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let m = measured.as_array();
        let a = applied.as_array();
        if m.ncols() != 3 || a.ncols() != 3 || m.nrows() != a.nrows() {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "measured and applied must both have shape (n, 3), got {:?} and {:?}",
                m.shape(),
                a.shape()
            )));
        }
        let n = m.nrows();
        let p = self.inner.extended_states();
        let mut pose = Array2::<f64>::zeros((n, 3));
        let mut dist = Array2::<f64>::zeros((n, 3));
        let mut ext = numpy::ndarray::Array3::<f64>::zeros((n, p, 3));
        for k in 0..n {
            let y = nalgebra::Vector3::new(m[(k, 0)] as f32, m[(k, 1)] as f32, m[(k, 2)] as f32);
            let u = nalgebra::Vector3::new(a[(k, 0)] as f32, a[(k, 1)] as f32, a[(k, 2)] as f32);
            let measured = y.iter().all(|v| v.is_finite()).then_some(&y);
            self.inner.update(measured, &u);
            let est = self.inner.pose_estimate();
            for j in 0..3 {
                pose[(k, j)] = f64::from(est[j]);
            }
            for i in 0..p {
                let rho = self.inner.extended_state(i);
                for j in 0..3 {
                    ext[(k, i, j)] = f64::from(rho[j]);
                }
            }
            let rho0 = self.inner.extended_state(0);
            for j in 0..3 {
                dist[(k, j)] = f64::from(rho0[j]);
            }
        }
        let out = PyDict::new(py);
        out.set_item("pose_estimate", PyArray2::from_owned_array(py, pose))?;
        out.set_item("disturbance_estimate", PyArray2::from_owned_array(py, dist))?;
        out.set_item(
            "extended_states",
            numpy::PyArray3::from_owned_array(py, ext),
        )?;
        Ok(out)
    }

    /// The pose estimate ξ̂ (m, m, rad; ψ̂ continuous).
    #[getter]
    fn pose_estimate<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array3(py, &self.inner.pose_estimate())
    }

    /// The disturbance estimate ρ̂0 (world frame, m/s, m/s, rad/s).
    #[getter]
    fn disturbance_estimate<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array3(py, &self.inner.extended_state(0))
    }

    /// The extended state ρ̂i (the i-th derivative of the disturbance); zero for i ≥ p.
    fn extended_state<'py>(
        &self,
        py: Python<'py>,
        i: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let i = index_arg(i, "i")?;
        Ok(array3(py, &self.inner.extended_state(i)))
    }

    /// The Taylor prediction F̂(t + horizon) = Σ ρ̂i horizon^i / i! (horizon in s).
    fn predict_disturbance<'py>(&self, py: Python<'py>, horizon: f64) -> Bound<'py, PyArray1<f64>> {
        array3(
            py,
            &predictor::predict_disturbance(&self.inner, horizon as f32),
        )
    }

    /// Number of extended states p.
    #[getter]
    fn order(&self) -> usize {
        self.inner.extended_states()
    }

    /// Sample time (s).
    #[getter]
    fn ts(&self) -> f64 {
        f64::from(self.inner.sample_time())
    }

    /// "exact" or "euler".
    #[getter]
    fn discretization(&self) -> &'static str {
        discretization_name(self.inner.discretization())
    }

    /// Whether a first measurement (or `initialize`) has set the state.
    #[getter]
    fn is_initialized(&self) -> bool {
        self.inner.is_initialized()
    }

    /// The sampled gains L in use (f64, as designed), `[l_ξ, l_0, …, l_(p−1)]`.
    #[getter]
    fn gains(&self) -> Vec<f64> {
        self.inner.gains().as_slice().to_vec()
    }

    /// The error transition matrix Φ − L C of one axis ((p+1)×(p+1), float64).
    fn error_transition<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let (m, n) = self.inner.error_transition();
        square(py, &m, n)
    }

    fn __repr__(&self) -> String {
        let d = self.inner.design();
        format!(
            "ExtendedStateObserver(order={}, zeta={}, wn={}, pd={}, ts={}, discretization={:?})",
            d.extended_states,
            d.damping,
            d.natural_frequency,
            d.extra_pole,
            self.inner.sample_time(),
            discretization_name(self.inner.discretization())
        )
    }
}
