//! Bindings of `omniadrc_core::controller`: the four tracking controllers behind one Python
//! class, configured by keywords.

use omniadrc_core::controller::{
    ControlOutput, ControllerConfig, ControllerKind, ErrorPrediction, SubPredictorDesign,
    TrackingController, DEFAULT_STAGE_GAIN, DEFAULT_TRACKING_GAIN, HOST_DELAY_CAPACITY,
};
use omniadrc_core::delay_line::delay_samples;
use omniadrc_core::kinematics as core_kin;
use omniadrc_core::protocol::Code;
use omniadrc_core::wire_config::AnyController;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{array3, array3_from, discretization_name, value_error, vec3, ArrayLike1};
use crate::kinematics::{OmniKinematics, VelocityLimits};
use crate::observer::design;
use crate::reference::Reference;

/// Controller names accepted by `Controller(kind=…)`, as on the command line: the core's one
/// table (`ControllerKind::ALL`), exported to Python as `CONTROLLER_KINDS`.
pub fn controller_kinds() -> Vec<&'static str> {
    ControllerKind::ALL.iter().map(|k| k.name()).collect()
}

/// Default wheel radius r (m) when no kinematics are given (the paper does not state it).
pub const DEFAULT_WHEEL_RADIUS: f64 = 0.03;
/// Default centre-to-wheel distance L (m) when no kinematics are given.
pub const DEFAULT_BASE_RADIUS: f64 = 0.15;

/// A gain given as one float (all axes) or three floats `[k_x, k_y, k_ψ]`.
fn gain3(obj: Option<&Bound<'_, PyAny>>, default: [f32; 3], name: &str) -> PyResult<[f32; 3]> {
    let Some(obj) = obj else {
        return Ok(default);
    };
    if let Ok(k) = obj.extract::<f64>() {
        return Ok([k as f32; 3]);
    }
    let arr: ArrayLike1<'_> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a float or three floats")))?;
    let v = vec3(&arr, name)?;
    Ok([v.x, v.y, v.z])
}

/// One of the four tracking controllers of the project (the core's code, f32, host delay-line
/// capacity 2048 samples), stepped once per sample time.
///
/// `Controller(kind="proposed", reference=None, *, order=5, zeta=1.0, wn=2.0, pd=20.0,
/// ts=0.005, tau=0.0, k=1.5, discretization="exact", limits=None, kinematics=None,
/// stages=None, stage_gain=None)`:
///
/// * `kind`: `"proposed"`, `"no-prediction"` (B0), `"state-predictor"` (B1) or
///   `"sub-predictors"` (B2);
/// * `reference`: a `Reference` (default: the paper's experiment curve);
/// * observer (p = `order`, ζ, ω_n, p_d), sample time `ts` (s), delay `tau` (s, rounded to
///   samples), tracking gain `k` (1/s, one float or three);
/// * `limits`: `VelocityLimits` (default: the paper's experimental limits), `kinematics`:
///   `OmniKinematics` (default r = 0.03 m, L = 0.15 m, δ = π/6);
/// * B2 only: `stages` m (default: h = τ/m ≤ 0.1 s), `stage_gain` (1/s, default 3);
/// * the proposed controller only: `error_prediction` (`"exponential"`, the paper's
///   `e^(−Kτ) ε(t)`, or `"in-flight"`, over the commands in flight) and `command_filter`
///   ω_c (rad/s, the cut-off of the low-pass on the feedback part of the command; 0 = none).
///
/// The predictor settings, the blended start and a delay learnt online come from a scenario:
/// `Controller.from_scenario`.
#[pyclass(module = "omniadrc._native")]
pub struct Controller {
    inner: Box<AnyController<HOST_DELAY_CAPACITY>>,
    kind: ControllerKind,
    config: ControllerConfig,
}

#[pymethods]
impl Controller {
    #[new]
    #[pyo3(signature = (kind = "proposed", reference = None, *, order = None, zeta = 1.0, wn = 2.0, pd = 20.0, ts = 0.005, tau = 0.0, k = None, discretization = "exact", limits = None, kinematics = None, stages = None, stage_gain = None, error_prediction = "exponential", command_filter = 0.0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        kind: &str,
        reference: Option<PyRef<'_, Reference>>,
        order: Option<&Bound<'_, PyAny>>,
        zeta: f64,
        wn: f64,
        pd: f64,
        ts: f64,
        tau: f64,
        k: Option<&Bound<'_, PyAny>>,
        discretization: &str,
        limits: Option<PyRef<'_, VelocityLimits>>,
        kinematics: Option<PyRef<'_, OmniKinematics>>,
        stages: Option<usize>,
        stage_gain: Option<&Bound<'_, PyAny>>,
        error_prediction: &str,
        command_filter: f64,
    ) -> PyResult<Self> {
        let kind = ControllerKind::from_name(kind).ok_or_else(|| {
            PyValueError::new_err(format!(
                "controller kind must be one of {}, got {kind:?}",
                controller_kinds().join(", ")
            ))
        })?;
        // The names are the protocol's (`Code::name`, the scenario's spelling).
        let error_prediction = *ErrorPrediction::ALL
            .iter()
            .find(|e| e.name() == error_prediction)
            .ok_or_else(|| {
                let names: Vec<String> = ErrorPrediction::ALL
                    .iter()
                    .map(|e| format!("{:?}", e.name()))
                    .collect();
                PyValueError::new_err(format!(
                    "error_prediction must be {}, got {error_prediction:?}",
                    names.join(" or ")
                ))
            })?;
        if kind != ControllerKind::Proposed
            && (error_prediction != ErrorPrediction::Exponential || command_filter != 0.0)
        {
            return Err(PyValueError::new_err(
                "error_prediction and command_filter apply to the proposed controller only",
            ));
        }
        let default_order = 5usize.into_pyobject(py)?.into_any();
        let observer = design(order.unwrap_or(&default_order), zeta, wn, pd)?;
        let disc = crate::convert::discretization(discretization)?;
        let sample_time = ts as f32;
        let d = delay_samples(tau as f32, sample_time, HOST_DELAY_CAPACITY).map_err(value_error)?;
        let kin = match kinematics {
            Some(k) => k.inner,
            None => core_kin::OmniKinematics::new(
                DEFAULT_WHEEL_RADIUS as f32,
                DEFAULT_BASE_RADIUS as f32,
                core_kin::PAPER_DELTA,
            )
            .map_err(value_error)?,
        };
        let config = ControllerConfig {
            observer,
            discretization: disc,
            sample_time,
            delay_samples: d,
            tracking_gain: gain3(k, DEFAULT_TRACKING_GAIN, "k")?,
            limits: limits
                .map(|l| l.inner)
                .unwrap_or_else(core_kin::VelocityLimits::paper_experiment),
            kinematics: kin,
            predictor: omniadrc_core::predictor::PredictorSettings::taylor(),
            reference_start: omniadrc_core::reference::ReferenceStart::Curve,
            error_prediction,
            delay_estimation: None,
            command_filter: command_filter as f32,
        };
        let reference = reference
            .map(|r| r.inner)
            .unwrap_or_else(omniadrc_core::reference::Reference::paper_experiment);
        if kind != ControllerKind::SubPredictors && (stages.is_some() || stage_gain.is_some()) {
            return Err(PyValueError::new_err(
                "stages and stage_gain apply to the sub-predictors controller only",
            ));
        }
        let mut design = SubPredictorDesign::for_delay(d, sample_time);
        if let Some(m) = stages {
            design.stages = m;
        }
        design.stage_gain = gain3(stage_gain, DEFAULT_STAGE_GAIN, "stage_gain")?;
        // The core's one controller factory (the board and the simulator use it too).
        let inner =
            Box::new(AnyController::build(kind, &config, &design, reference).map_err(value_error)?);
        Ok(Self {
            inner,
            kind,
            config,
        })
    }

    /// The controller of a scenario dict (TOML structure, as `load_scenario` returns it),
    /// exactly as `simulate` steps it: every `[controller]`, `[observer]`, `[predictor]`,
    /// `[start]`, `[limits]` and `[robot]` setting (the automatic predictor resolved, the
    /// command filter, a delay learnt online), the scenario's reference and its initial
    /// estimate if it gives one. For a host script that drives its own robot with a tuned
    /// design (`omniadrc tune`'s `tuned.toml`). Refused, naming the field: an invalid
    /// scenario, and the settings only a simulation can have (the board's rule,
    /// `refuse_host_only_settings`: the delay-estimation oracle, told the plant's true delay).
    #[staticmethod]
    fn from_scenario(scenario: &Bound<'_, PyAny>) -> PyResult<Self> {
        use crate::sim::sim_error;
        let s = crate::sim::scenario(scenario)?;
        omniadrc_sim::board::refuse_host_only_settings(&s).map_err(sim_error)?;
        let config = omniadrc_sim::runner::controller_config(&s).map_err(sim_error)?;
        let inner = Box::new(omniadrc_sim::runner::scenario_controller(&s).map_err(sim_error)?);
        Ok(Self {
            inner,
            kind: s.controller.kind,
            config,
        })
    }

    /// One control step at time `t` (s, `k·ts`) with the measured pose (or None: no
    /// measurement). Returns a dict of float64 (3,) arrays: `command_unsaturated`, `command`,
    /// `applied`, `wheel_speeds`, `pose_estimate`, `disturbance_estimate`,
    /// `predicted_disturbance`, `reference_pose`, `reference_velocity` and the floats
    /// `delay_estimate` (s, the delay compensated) and `delay_confidence` (0 without estimation).
    #[pyo3(signature = (t, measured = None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        t: f64,
        measured: Option<ArrayLike1<'py>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let measured = measured.map(|m| vec3(&m, "measured")).transpose()?;
        let out = self.inner.step(t as f32, measured.as_ref());
        output_dict(py, &out)
    }

    /// Restarts the controller with ξ̂ = `initial_estimate`, ρ̂ = 0 and zero past commands.
    fn reset(&mut self, initial_estimate: ArrayLike1<'_>) -> PyResult<()> {
        let pose = vec3(&initial_estimate, "initial_estimate")?;
        self.inner.reset(&pose);
        Ok(())
    }

    /// The controller kind.
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind.name()
    }

    /// The delay compensated, `d·ts` (s).
    #[getter]
    fn tau(&self) -> f64 {
        f64::from(self.config.delay())
    }

    /// The delay in samples d.
    #[getter]
    fn delay_samples(&self) -> usize {
        self.config.delay_samples
    }

    /// Sample time (s).
    #[getter]
    fn ts(&self) -> f64 {
        f64::from(self.config.sample_time)
    }

    /// Observer extended states p.
    #[getter]
    fn order(&self) -> usize {
        self.config.observer.extended_states
    }

    /// Tracking gain [k_x, k_y, k_ψ] (1/s).
    #[getter]
    fn k(&self) -> [f64; 3] {
        self.config.tracking_gain.map(f64::from)
    }

    /// Observer discretisation, "exact" or "euler".
    #[getter]
    fn discretization(&self) -> &'static str {
        discretization_name(self.config.discretization)
    }

    /// How the tracking error is predicted over τ: `"exponential"` or `"in-flight"`.
    #[getter]
    fn error_prediction(&self) -> &'static str {
        self.config.error_prediction.name()
    }

    /// The command filter's cut-off ω_c, rad/s (0 = none).
    #[getter]
    fn command_filter(&self) -> f64 {
        f64::from(self.config.command_filter)
    }

    /// Number of sub-predictor stages m (None for the other controllers).
    #[getter]
    fn stages(&self) -> Option<usize> {
        match self.inner.as_ref() {
            AnyController::SubPredictor(c) => Some(c.design().stages),
            _ => None,
        }
    }

    /// Sub-predictor stage gains K_i per axis, 1/s (None for the other controllers).
    #[getter]
    fn stage_gain(&self) -> Option<[f64; 3]> {
        match self.inner.as_ref() {
            AnyController::SubPredictor(c) => Some(c.design().stage_gain.map(f64::from)),
            _ => None,
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "Controller(kind={:?}, order={}, ts={}, tau={}, k={:?})",
            self.kind.name(),
            self.config.observer.extended_states,
            self.config.sample_time,
            self.config.delay(),
            self.config.tracking_gain
        )
    }
}

fn output_dict<'py>(py: Python<'py>, out: &ControlOutput) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("command_unsaturated", array3(py, &out.command_unsaturated))?;
    d.set_item("command", array3(py, &out.command))?;
    d.set_item("applied", array3(py, &out.applied))?;
    d.set_item("wheel_speeds", array3_from(py, &out.wheel_speeds))?;
    d.set_item("pose_estimate", array3(py, &out.pose_estimate))?;
    d.set_item(
        "disturbance_estimate",
        array3(py, &out.disturbance_estimate),
    )?;
    d.set_item(
        "predicted_disturbance",
        array3(py, &out.predicted_disturbance),
    )?;
    d.set_item("reference_pose", array3(py, &out.reference.pose))?;
    d.set_item("reference_velocity", array3(py, &out.reference.velocity))?;
    d.set_item("delay_estimate", out.delay_estimate)?;
    d.set_item("delay_confidence", out.delay_confidence)?;
    Ok(d)
}
