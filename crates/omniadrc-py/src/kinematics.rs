//! Bindings of `omniadrc_core::kinematics`: `OmniKinematics` and `VelocityLimits`.

use numpy::PyArray1;
use omniadrc_core::kinematics as core_kin;
use pyo3::prelude::*;

use crate::convert::{array3, array3_from, value_error, vec3, vec3_f64, ArrayLike1};

/// Wheel kinematics of a three-wheel omnidirectional base (docs/method.md §2).
///
/// `OmniKinematics(wheel_radius, base_radius, delta=π/6)`: wheel radius r (m), centre-to-wheel
/// distance L (m), mounting angle δ (rad). Wheel speeds are in rad/s.
#[pyclass(module = "omniadrc._native", frozen)]
#[derive(Clone, Copy)]
pub struct OmniKinematics {
    /// The core value.
    pub inner: core_kin::OmniKinematics,
}

#[pymethods]
impl OmniKinematics {
    #[new]
    #[pyo3(signature = (wheel_radius, base_radius, delta = f64::from(core_kin::PAPER_DELTA)))]
    fn new(wheel_radius: f64, base_radius: f64, delta: f64) -> PyResult<Self> {
        core_kin::OmniKinematics::new(wheel_radius as f32, base_radius as f32, delta as f32)
            .map(|inner| Self { inner })
            .map_err(value_error)
    }

    /// Wheel radius r (m).
    #[getter]
    fn wheel_radius(&self) -> f64 {
        f64::from(self.inner.wheel_radius)
    }

    /// Centre-to-wheel distance L (m).
    #[getter]
    fn base_radius(&self) -> f64 {
        f64::from(self.inner.base_radius)
    }

    /// Wheel mounting angle δ (rad).
    #[getter]
    fn delta(&self) -> f64 {
        f64::from(self.inner.delta)
    }

    /// Wheel speeds `[ω1, ω2, ω3]` (rad/s) for a body velocity `[Vx, Vy, W]`.
    fn wheel_speeds<'py>(
        &self,
        py: Python<'py>,
        body_velocity: ArrayLike1<'py>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let u = vec3(&body_velocity, "body_velocity")?;
        Ok(array3_from(py, &self.inner.wheel_speeds(&u)))
    }

    /// Body velocity `[Vx, Vy, W]` (m/s, m/s, rad/s) for wheel speeds `[ω1, ω2, ω3]`.
    fn body_velocity<'py>(
        &self,
        py: Python<'py>,
        wheel_speeds: ArrayLike1<'py>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let w = vec3_f64(&wheel_speeds, "wheel_speeds")?;
        let w = [w[0] as f32, w[1] as f32, w[2] as f32];
        Ok(array3(py, &self.inner.body_velocity(&w)))
    }

    fn __repr__(&self) -> String {
        format!(
            "OmniKinematics(wheel_radius={}, base_radius={}, delta={})",
            self.inner.wheel_radius, self.inner.base_radius, self.inner.delta
        )
    }
}

/// Box limits on the body command and an optional wheel-speed limit.
///
/// `VelocityLimits(max_vx=inf, max_vy=inf, max_w=inf, max_wheel_speed=None)` in m/s, m/s,
/// rad/s and rad/s; every limit must be > 0.
#[pyclass(module = "omniadrc._native", frozen)]
#[derive(Clone, Copy)]
pub struct VelocityLimits {
    /// The core value.
    pub inner: core_kin::VelocityLimits,
}

#[pymethods]
impl VelocityLimits {
    #[new]
    #[pyo3(signature = (max_vx = f64::INFINITY, max_vy = f64::INFINITY, max_w = f64::INFINITY, max_wheel_speed = None))]
    fn new(max_vx: f64, max_vy: f64, max_w: f64, max_wheel_speed: Option<f64>) -> PyResult<Self> {
        let inner = core_kin::VelocityLimits {
            max_vx: max_vx as f32,
            max_vy: max_vy as f32,
            max_w: max_w as f32,
            max_wheel_speed: max_wheel_speed.map(|v| v as f32),
        };
        inner.validate().map_err(value_error)?;
        Ok(Self { inner })
    }

    /// The limits of the paper's experiments: |Vx|, |Vy| ≤ 0.4 m/s, |W| ≤ 3.5 rad/s.
    #[staticmethod]
    fn paper_experiment() -> Self {
        Self {
            inner: core_kin::VelocityLimits::paper_experiment(),
        }
    }

    /// No limit at all.
    #[staticmethod]
    fn unlimited() -> Self {
        Self {
            inner: core_kin::VelocityLimits::unlimited(),
        }
    }

    /// Largest |Vx| (m/s).
    #[getter]
    fn max_vx(&self) -> f64 {
        f64::from(self.inner.max_vx)
    }

    /// Largest |Vy| (m/s).
    #[getter]
    fn max_vy(&self) -> f64 {
        f64::from(self.inner.max_vy)
    }

    /// Largest |W| (rad/s).
    #[getter]
    fn max_w(&self) -> f64 {
        f64::from(self.inner.max_w)
    }

    /// Largest wheel speed (rad/s), or None.
    #[getter]
    fn max_wheel_speed(&self) -> Option<f64> {
        self.inner.max_wheel_speed.map(f64::from)
    }

    /// The saturated command: non-finite → zero, box clamp per component, then a uniform
    /// scale-down if a wheel would exceed `max_wheel_speed`.
    fn saturate<'py>(
        &self,
        py: Python<'py>,
        body_velocity: ArrayLike1<'py>,
        kinematics: PyRef<'py, OmniKinematics>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let u = vec3(&body_velocity, "body_velocity")?;
        Ok(array3(py, &self.inner.saturate(&u, &kinematics.inner)))
    }

    fn __repr__(&self) -> String {
        format!(
            "VelocityLimits(max_vx={}, max_vy={}, max_w={}, max_wheel_speed={:?})",
            self.inner.max_vx, self.inner.max_vy, self.inner.max_w, self.inner.max_wheel_speed
        )
    }
}
