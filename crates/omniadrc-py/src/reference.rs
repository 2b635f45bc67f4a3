//! Bindings of `omniadrc_core::reference`: reference trajectories with exact derivatives.

use numpy::ndarray::Array2;
use numpy::{AllowTypeChange, PyArray1, PyArray2, PyArrayLike1};
use omniadrc_core::reference::{Heading, Reference as CoreReference, ReferenceSampler, StartBlend};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyString;

use crate::convert::{array3, value_error, vec3, ArrayLike1};

/// Parses a heading argument: the string `"tangent"` or a fixed angle (float, rad).
pub fn heading(obj: &Bound<'_, PyAny>) -> PyResult<Heading> {
    if let Ok(s) = obj.cast::<PyString>() {
        let s = s.to_str()?;
        return if s == "tangent" {
            Ok(Heading::Tangent)
        } else {
            Err(PyValueError::new_err(format!(
                "heading must be \"tangent\" or an angle in rad, got {s:?}"
            )))
        };
    }
    match obj.extract::<f64>() {
        Ok(v) => Ok(Heading::Fixed(v as f32)),
        Err(_) => Err(PyTypeError::new_err(
            "heading must be \"tangent\" or an angle in rad (float)",
        )),
    }
}

/// A reference trajectory ξ*(t) with its exact derivative ξ̇*(t) (world frame, m and rad).
///
/// Build one with the static constructors: `paper_simulation()`, `paper_experiment()`,
/// `lissajous(...)`, `ellipse(...)`, `circle(...)`, `figure_eight(...)`, `constant(pose)`.
/// `heading` is `"tangent"` (ψ* = atan2(ẏ*, ẋ*)) or a fixed angle in rad.
#[pyclass(module = "omniadrc._native", frozen)]
#[derive(Clone, Copy)]
pub struct Reference {
    /// The core value.
    pub inner: CoreReference,
}

fn checked(r: CoreReference) -> PyResult<Reference> {
    r.validate().map_err(value_error)?;
    Ok(Reference { inner: r })
}

#[pymethods]
impl Reference {
    /// The paper's simulation curve: x* = 2 cos(πt/20), y* = sin(πt/10), ψ* tangent.
    #[staticmethod]
    fn paper_simulation() -> Self {
        Self {
            inner: CoreReference::paper_simulation(),
        }
    }

    /// The reference of a scenario (its `[reference]` table, as the simulator and the board
    /// run it). `ValueError` naming the field for an invalid scenario.
    #[staticmethod]
    fn of_scenario(scenario: &Bound<'_, PyAny>) -> PyResult<Self> {
        checked(crate::sim::scenario(scenario)?.reference.to_reference())
    }

    /// The reference of a wire trajectory dict (the `trajectory` of a `start_trajectory`
    /// message, e.g. from a session log): the board's own mapping
    /// (`omniadrc_core::wire_config`). `ValueError` naming the field if it is not one.
    #[staticmethod]
    fn from_trajectory(trajectory: &Bound<'_, PyAny>) -> PyResult<Self> {
        let kind = crate::protocol::trajectory_from_dict(trajectory)?;
        checked(CoreReference::from(&kind))
    }

    /// The paper's experiment curve: x* = 0.5 cos(2πt/25), y* = 0.5 sin(4πt/25), ψ* = 0.
    #[staticmethod]
    fn paper_experiment() -> Self {
        Self {
            inner: CoreReference::paper_experiment(),
        }
    }

    /// x* = cx + ax cos(ωx t + φx), y* = cy + ay sin(ωy t + φy) (m, rad/s, rad).
    #[staticmethod]
    #[pyo3(signature = (amplitude_x, amplitude_y, frequency_x, frequency_y, *, center_x = 0.0, center_y = 0.0, phase_x = 0.0, phase_y = 0.0, heading = None))]
    #[allow(clippy::too_many_arguments)]
    fn lissajous(
        amplitude_x: f64,
        amplitude_y: f64,
        frequency_x: f64,
        frequency_y: f64,
        center_x: f64,
        center_y: f64,
        phase_x: f64,
        phase_y: f64,
        heading: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let heading = heading
            .map(self::heading)
            .transpose()?
            .unwrap_or(Heading::Tangent);
        checked(CoreReference::Lissajous {
            center_x: center_x as f32,
            center_y: center_y as f32,
            amplitude_x: amplitude_x as f32,
            amplitude_y: amplitude_y as f32,
            frequency_x: frequency_x as f32,
            frequency_y: frequency_y as f32,
            phase_x: phase_x as f32,
            phase_y: phase_y as f32,
            heading,
        })
    }

    /// Ellipse x* = cx + a cos(ωt + φ), y* = cy + b sin(ωt + φ) (m, rad/s, rad).
    #[staticmethod]
    #[pyo3(signature = (semi_axis_x, semi_axis_y, frequency, *, center_x = 0.0, center_y = 0.0, phase = 0.0, heading = None))]
    fn ellipse(
        semi_axis_x: f64,
        semi_axis_y: f64,
        frequency: f64,
        center_x: f64,
        center_y: f64,
        phase: f64,
        heading: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let heading = heading
            .map(self::heading)
            .transpose()?
            .unwrap_or(Heading::Tangent);
        checked(CoreReference::ellipse(
            center_x as f32,
            center_y as f32,
            semi_axis_x as f32,
            semi_axis_y as f32,
            frequency as f32,
            phase as f32,
            heading,
        ))
    }

    /// Circle of `radius` (m) at angular rate `frequency` (rad/s).
    #[staticmethod]
    #[pyo3(signature = (radius, frequency, *, center_x = 0.0, center_y = 0.0, phase = 0.0, heading = None))]
    fn circle(
        radius: f64,
        frequency: f64,
        center_x: f64,
        center_y: f64,
        phase: f64,
        heading: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let heading = heading
            .map(self::heading)
            .transpose()?
            .unwrap_or(Heading::Tangent);
        checked(CoreReference::circle(
            center_x as f32,
            center_y as f32,
            radius as f32,
            frequency as f32,
            phase as f32,
            heading,
        ))
    }

    /// Figure-eight x* = cx + ax cos(ωt), y* = cy + ay sin(2ωt) (m, rad/s).
    #[staticmethod]
    #[pyo3(signature = (amplitude_x, amplitude_y, frequency, *, center_x = 0.0, center_y = 0.0, heading = None))]
    fn figure_eight(
        amplitude_x: f64,
        amplitude_y: f64,
        frequency: f64,
        center_x: f64,
        center_y: f64,
        heading: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let heading = heading
            .map(self::heading)
            .transpose()?
            .unwrap_or(Heading::Tangent);
        checked(CoreReference::figure_eight(
            center_x as f32,
            center_y as f32,
            amplitude_x as f32,
            amplitude_y as f32,
            frequency as f32,
            heading,
        ))
    }

    /// Stand still at `pose` = [x, y, ψ].
    #[staticmethod]
    fn constant(pose: ArrayLike1<'_>) -> PyResult<Self> {
        checked(CoreReference::Constant(vec3(&pose, "pose")?))
    }

    /// (ξ*(t), ξ̇*(t)) as two (3,) arrays; a tangent heading is wrapped to (−π, π].
    fn sample<'py>(
        &self,
        py: Python<'py>,
        t: f64,
    ) -> (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>) {
        let s = self.inner.sample(t as f32);
        (array3(py, &s.pose), array3(py, &s.velocity))
    }

    /// Samples at the times `ts` (s): (poses (n, 3), velocities (n, 3)). With
    /// `continuous=True` (default) the heading is unwrapped along the series.
    #[pyo3(signature = (ts, continuous = true))]
    fn sample_many<'py>(
        &self,
        py: Python<'py>,
        ts: PyArrayLike1<'py, f64, AllowTypeChange>,
        continuous: bool,
    ) -> (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>) {
        let ts = ts.as_array();
        let n = ts.len();
        let mut pose = Array2::<f64>::zeros((n, 3));
        let mut vel = Array2::<f64>::zeros((n, 3));
        let mut sampler = ReferenceSampler::new(self.inner);
        for (k, &t) in ts.iter().enumerate() {
            let s = if continuous {
                sampler.sample(t as f32)
            } else {
                self.inner.sample(t as f32)
            };
            for j in 0..3 {
                pose[(k, j)] = f64::from(s.pose[j]);
                vel[(k, j)] = f64::from(s.velocity[j]);
            }
        }
        (
            PyArray2::from_owned_array(py, pose),
            PyArray2::from_owned_array(py, vel),
        )
    }

    fn __repr__(&self) -> String {
        format!("Reference({:?})", self.inner)
    }
}

/// Poses (n, 3) and velocities (n, 3) of a sampled reference.
type PoseVelocitySeries<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// The reference a controller of `scenario` tracks, sampled at the times `ts` (s): (poses
/// (n, 3), velocities (n, 3)), heading continuous along the series. That is the scenario's
/// curve, and with `[start] reference = "blend"` the blend from `start_pose` (x m, y m, ψ rad:
/// the first measured pose the controller used) taken at `start_time` (s), the core's
/// `StartBlend` as the board and the simulator run it. Without `start_pose`, the curve.
/// `ValueError` naming the field for an invalid scenario or pose.
#[pyfunction]
#[pyo3(signature = (scenario, ts, start_pose = None, start_time = 0.0))]
pub fn scenario_reference_samples<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
    ts: PyArrayLike1<'py, f64, AllowTypeChange>,
    start_pose: Option<ArrayLike1<'py>>,
    start_time: f64,
) -> PyResult<PoseVelocitySeries<'py>> {
    let s = crate::sim::scenario(scenario)?;
    let reference = s.reference.to_reference();
    let mut blend = StartBlend::new(s.start.to_core());
    if let Some(p) = start_pose {
        let pose = vec3(&p, "start_pose")?;
        if !pose.iter().all(|v| v.is_finite()) || !start_time.is_finite() {
            return Err(PyValueError::new_err(
                "start_pose and start_time must be finite",
            ));
        }
        blend.begin(start_time as f32, &pose, &reference);
    }
    let ts = ts.as_array();
    let n = ts.len();
    let mut pose = Array2::<f64>::zeros((n, 3));
    let mut vel = Array2::<f64>::zeros((n, 3));
    let mut previous: Option<f32> = None;
    for (k, &t) in ts.iter().enumerate() {
        let mut sample = blend.apply(t as f32, reference.sample(t as f32));
        if let Some(prev) = previous {
            sample.pose.z = omniadrc_core::angle::unwrap_near(sample.pose.z, prev);
        }
        previous = Some(sample.pose.z);
        for j in 0..3 {
            pose[(k, j)] = f64::from(sample.pose[j]);
            vel[(k, j)] = f64::from(sample.velocity[j]);
        }
    }
    Ok((
        PyArray2::from_owned_array(py, pose),
        PyArray2::from_owned_array(py, vel),
    ))
}
