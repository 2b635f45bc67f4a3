//! Bindings of `omniadrc_core::delay_line`: a fixed-capacity line of float64 3-vectors.

use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2};
use omniadrc_core::delay_line::{self as core_dl, DelayLine as CoreDelayLine};
use pyo3::prelude::*;

use crate::convert::{index_arg, value_error, vec3_f64, ArrayLike1};

/// Capacity (samples) of the Python `DelayLine`: the host controllers' capacity (10.24 s at
/// 200 Hz).
pub const PY_DELAY_CAPACITY: usize = omniadrc_core::controller::HOST_DELAY_CAPACITY;

/// A ring buffer of the last `CAPACITY` pushed 3-vectors (commands `U`), the core's
/// `DelayLine<[f64; 3], 2048>`.
///
/// `DelayLine(fill=(0, 0, 0))`: every slot starts at `fill`. `get(0)` is the newest push.
#[pyclass(module = "omniadrc._native")]
#[derive(Clone)]
pub struct DelayLine {
    inner: CoreDelayLine<[f64; 3], PY_DELAY_CAPACITY>,
}

#[pymethods]
impl DelayLine {
    /// Capacity (samples).
    #[classattr]
    const CAPACITY: usize = PY_DELAY_CAPACITY;

    #[new]
    #[pyo3(signature = (fill = None))]
    fn new(fill: Option<ArrayLike1<'_>>) -> PyResult<Self> {
        let fill = fill.map(|f| vec3_f64(&f, "fill")).transpose()?;
        Ok(Self {
            inner: CoreDelayLine::new(fill.unwrap_or([0.0; 3])),
        })
    }

    /// Appends `value` as the newest sample (the oldest is dropped).
    fn push(&mut self, value: ArrayLike1<'_>) -> PyResult<()> {
        let v = vec3_f64(&value, "value")?;
        self.inner.push(v);
        Ok(())
    }

    /// The value pushed `samples_ago` pushes before the newest (0 = newest); ValueError beyond
    /// the capacity.
    fn get<'py>(
        &self,
        py: Python<'py>,
        samples_ago: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let k = index_arg(samples_ago, "samples_ago")?;
        let v = self.inner.get(k).map_err(value_error)?;
        Ok(PyArray1::from_slice(py, &v))
    }

    /// Overwrites every slot with `value`.
    fn fill(&mut self, value: ArrayLike1<'_>) -> PyResult<()> {
        let v = vec3_f64(&value, "value")?;
        self.inner.fill(v);
        Ok(())
    }

    /// The last `count` values as a (count, 3) array, oldest first.
    fn recent<'py>(
        &self,
        py: Python<'py>,
        count: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let count = index_arg(count, "count")?;
        let it = self.inner.recent(count).map_err(value_error)?;
        let mut out = Array2::<f64>::zeros((count, 3));
        for (i, v) in it.enumerate() {
            for j in 0..3 {
                out[(i, j)] = v[j];
            }
        }
        Ok(PyArray2::from_owned_array(py, out))
    }

    fn __len__(&self) -> usize {
        PY_DELAY_CAPACITY
    }

    fn __repr__(&self) -> String {
        format!("DelayLine(capacity={PY_DELAY_CAPACITY})")
    }
}

/// A delay `tau` (s) in samples of `ts` (s), `round(tau / ts)`; ValueError if negative, not
/// finite, or longer than `capacity` (default: the host capacity, 2048).
#[pyfunction]
#[pyo3(signature = (tau, ts, capacity = PY_DELAY_CAPACITY))]
pub fn delay_samples(tau: f64, ts: f64, capacity: usize) -> PyResult<usize> {
    core_dl::delay_samples(tau as f32, ts as f32, capacity).map_err(value_error)
}
