//! One closed-loop run: the core controller of the scenario against the simulated plant.
//!
//! Per control step `k` (`t_k = k·T_s`), in this order:
//!
//! 1. the sensor measures the true pose `ξ(t_k)` (noise, ψ wrapped, maybe lost);
//! 2. the controller steps (`TrackingController::step(t_k, measurement)`);
//! 3. its saturated `command` is sent to the plant with the delay drawn for it
//!    (plant `max_wheel_speed` clamp applied to the command as it will reach the motors);
//! 4. the sample is recorded and the metrics updated with `e = ξ(t_k) − ξ*(t_k)` (ψ wrapped);
//!    if `√(e_x² + e_y²) > run.divergence_threshold` or anything is non-finite the run stops
//!    here, marked diverged at `t_k`;
//! 5. the plant is integrated to `t_(k+1)` (RK4 sub-steps, commands applied as they arrive).
//!
//! The series hold one row per control step (`steps` rows, fewer if the run diverged). Each
//! 3-vector series is a `Vec<[f64; 3]>`: row-major `n × 3`, so `series.as_flattened()` is a
//! contiguous `&[f64]` of length `3n` that binds to a numpy `(n, 3)` array with one copy.

use omniadrc_core::angle::Pose;
use omniadrc_core::controller::{
    AdrcNoPrediction, ConfigError, ControlOutput, ControllerConfig, PredictiveAdrc,
    StatePredictorController, SubPredictorController, SubPredictorDesign, TrackingController,
    HOST_DELAY_CAPACITY,
};
use omniadrc_core::kinematics::OmniKinematics;
use omniadrc_core::metrics::TrackingMetrics;
use serde::{Deserialize, Serialize};

use crate::delay::{CommandChannel, DelaySampler};
use crate::disturbance::DisturbanceField;
use crate::error::SimError;
use crate::measurement::{wrap_angle, PoseSensor};
use crate::plant::Plant;
use crate::scenario::{ControllerKind, Scenario};

/// RMSE, IAE and peak absolute error per axis `[x, y, ψ]` (m, m, rad; IAE in m·s, rad·s).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisMetrics {
    /// `√(mean e_j²)`.
    pub rmse: [f64; 3],
    /// `Σ |e_j| T_s`.
    pub iae: [f64; 3],
    /// `max |e_j|`.
    pub peak: [f64; 3],
}

impl AxisMetrics {
    fn from_core(m: &TrackingMetrics) -> Self {
        Self {
            rmse: m.rmse(),
            iae: m.iae(),
            peak: m.peak(),
        }
    }

    /// Position RMSE `√(rmse_x² + rmse_y²)`, m.
    pub fn position_rmse(&self) -> f64 {
        self.rmse[0].hypot(self.rmse[1])
    }
}

/// The metrics of one run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Over every step that ran.
    pub overall: AxisMetrics,
    /// Over the steps from `steady_start_s` on (the second half of the planned run); NaN
    /// RMSE (and zero IAE, peak) if the run diverged before.
    pub steady: AxisMetrics,
    /// Whether the run stopped early (error above the threshold or non-finite).
    pub diverged: bool,
    /// Time of the divergence, s.
    pub divergence_time: Option<f64>,
    /// The time the metrics cover, `steps_run · T_s`, s (the paper never states its horizon).
    pub horizon_s: f64,
    /// Start of the steady window, s (`⌊steps/2⌋ · T_s`).
    pub steady_start_s: f64,
    /// Control steps that ran.
    pub steps: usize,
}

/// The time series of one run (see the module header for the layout). Frames: world for
/// poses, disturbances and their estimates; body for commands; rad/s for wheel speeds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeSeries {
    /// `t_k`, s.
    pub t: Vec<f64>,
    /// True pose `ξ(t_k)`, ψ continuous.
    pub pose: Vec<[f64; 3]>,
    /// Reference `ξ*(t_k)`, ψ* continuous.
    pub reference: Vec<[f64; 3]>,
    /// Reference velocity `ξ̇*(t_k)`.
    pub reference_velocity: Vec<[f64; 3]>,
    /// Measured pose as delivered (ψ wrapped to (−π, π]); NaN rows for lost samples.
    pub measured: Vec<[f64; 3]>,
    /// Controller estimate `ξ̂(t_k)`.
    pub estimate: Vec<[f64; 3]>,
    /// True disturbance `F(t_k)`.
    pub disturbance: Vec<[f64; 3]>,
    /// ESO disturbance estimate `ρ̂0(t_k)`.
    pub disturbance_estimate: Vec<[f64; 3]>,
    /// `F̂(t_k + τ)` (zero for controllers without disturbance prediction).
    pub predicted_disturbance: Vec<[f64; 3]>,
    /// Command before saturation.
    pub command_unsaturated: Vec<[f64; 3]>,
    /// Command after saturation (what was sent).
    pub command: Vec<[f64; 3]>,
    /// The command the plant applies from `t_k` on (what the wheels got), after the plant's
    /// wheel clamp.
    pub applied: Vec<[f64; 3]>,
    /// Wheel speeds of `applied`, rad/s.
    pub wheel_speeds: Vec<[f64; 3]>,
}

impl TimeSeries {
    fn with_capacity(n: usize) -> Self {
        Self {
            t: Vec::with_capacity(n),
            pose: Vec::with_capacity(n),
            reference: Vec::with_capacity(n),
            reference_velocity: Vec::with_capacity(n),
            measured: Vec::with_capacity(n),
            estimate: Vec::with_capacity(n),
            disturbance: Vec::with_capacity(n),
            disturbance_estimate: Vec::with_capacity(n),
            predicted_disturbance: Vec::with_capacity(n),
            command_unsaturated: Vec::with_capacity(n),
            command: Vec::with_capacity(n),
            applied: Vec::with_capacity(n),
            wheel_speeds: Vec::with_capacity(n),
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// `true` when no step was recorded.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The 3-vector series by name (`"pose"`, `"reference"`, …, as the field names), for
    /// bindings that export them in a loop.
    pub fn vector_series(&self) -> [(&'static str, &Vec<[f64; 3]>); 12] {
        [
            ("pose", &self.pose),
            ("reference", &self.reference),
            ("reference_velocity", &self.reference_velocity),
            ("measured", &self.measured),
            ("estimate", &self.estimate),
            ("disturbance", &self.disturbance),
            ("disturbance_estimate", &self.disturbance_estimate),
            ("predicted_disturbance", &self.predicted_disturbance),
            ("command_unsaturated", &self.command_unsaturated),
            ("command", &self.command),
            ("applied", &self.applied),
            ("wheel_speeds", &self.wheel_speeds),
        ]
    }
}

/// A run's series and metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// Time series, one row per control step.
    pub series: TimeSeries,
    /// Metrics.
    pub metrics: RunMetrics,
}

/// One recorded step.
struct Sample<'a> {
    t: f64,
    pose: [f64; 3],
    reference: [f64; 3],
    measured: Option<[f64; 3]>,
    out: &'a ControlOutput,
    applied: [f64; 3],
    kinematics: &'a OmniKinematics,
    disturbance: &'a DisturbanceField,
}

/// Where the samples go: the full series, or nowhere (metrics-only fast path).
trait Recorder {
    fn record(&mut self, sample: &Sample<'_>);
}

struct NoRecord;

impl Recorder for NoRecord {
    #[inline]
    fn record(&mut self, _: &Sample<'_>) {}
}

fn v3(v: &nalgebra::Vector3<f32>) -> [f64; 3] {
    [f64::from(v.x), f64::from(v.y), f64::from(v.z)]
}

impl Recorder for TimeSeries {
    fn record(&mut self, s: &Sample<'_>) {
        self.t.push(s.t);
        self.pose.push(s.pose);
        self.reference.push(s.reference);
        self.reference_velocity.push(v3(&s.out.reference.velocity));
        self.measured.push(s.measured.unwrap_or([f64::NAN; 3]));
        self.estimate.push(v3(&s.out.pose_estimate));
        self.disturbance.push(s.disturbance.eval(s.t));
        self.disturbance_estimate
            .push(v3(&s.out.disturbance_estimate));
        self.predicted_disturbance
            .push(v3(&s.out.predicted_disturbance));
        self.command_unsaturated
            .push(v3(&s.out.command_unsaturated));
        self.command.push(v3(&s.out.command));
        self.applied.push(s.applied);
        let a = s.applied;
        let applied = Pose::new(a[0] as f32, a[1] as f32, a[2] as f32);
        self.wheel_speeds
            .push(s.kinematics.wheel_speeds(&applied).map(f64::from));
    }
}

/// A controller of any of the four kinds, behind one interface.
pub type BoxedController = Box<dyn TrackingController + Send>;

fn config_error(e: ConfigError) -> SimError {
    let field = match e {
        ConfigError::Observer(_) => "observer",
        ConfigError::Delay(_) => "controller.delay",
        ConfigError::Kinematics(_) => "robot",
        ConfigError::Reference(_) => "reference",
        ConfigError::InvalidSampleTime(_) => "run.sample_time",
        ConfigError::InvalidTrackingGain { .. } => "controller.tracking_gain",
        ConfigError::InvalidStageGain { .. } => "controller.stage_gain",
        ConfigError::InvalidStageCount { .. } | ConfigError::StagesDoNotDivideDelay { .. } => {
            "controller.stages"
        }
    };
    SimError::invalid(field, e.to_string())
}

/// The wheel kinematics of the scenario.
pub fn kinematics(scenario: &Scenario) -> Result<OmniKinematics, SimError> {
    let r = &scenario.robot;
    OmniKinematics::new(
        r.wheel_radius as f32,
        r.base_radius as f32,
        r.delta as f32,
    )
    .map_err(|e| SimError::invalid("robot", e.to_string()))
}

/// The core controller configuration of a validated scenario.
pub fn controller_config(scenario: &Scenario) -> Result<ControllerConfig, SimError> {
    Ok(ControllerConfig {
        observer: scenario.observer.design(),
        discretization: scenario.observer.discretization.into(),
        sample_time: scenario.run.sample_time as f32,
        delay_samples: scenario.delay_samples(),
        tracking_gain: scenario.controller.tracking_gain.per_axis().map(|k| k as f32),
        limits: scenario.limits.to_limits(),
        kinematics: kinematics(scenario)?,
    })
}

/// Builds the scenario's controller (capacity [`HOST_DELAY_CAPACITY`]) and resets it to the
/// initial estimate. The scenario must be valid.
pub fn build_controller(scenario: &Scenario) -> Result<BoxedController, SimError> {
    const N: usize = HOST_DELAY_CAPACITY;
    let config = controller_config(scenario)?;
    let reference = scenario.reference.to_reference();
    let mut controller: BoxedController = match scenario.controller.kind {
        ControllerKind::Proposed => {
            Box::new(PredictiveAdrc::<N>::new(&config, reference).map_err(config_error)?)
        }
        ControllerKind::NoPrediction => {
            Box::new(AdrcNoPrediction::<N>::new(&config, reference).map_err(config_error)?)
        }
        ControllerKind::StatePredictor => Box::new(
            StatePredictorController::<N>::new(&config, reference).map_err(config_error)?,
        ),
        ControllerKind::SubPredictors => {
            let design = SubPredictorDesign {
                stages: scenario.sub_predictor_stages(),
                stage_gain: scenario.controller.stage_gain().map(|k| k as f32),
            };
            Box::new(
                SubPredictorController::<N>::with_design(&config, &design, reference)
                    .map_err(config_error)?,
            )
        }
    };
    let e = scenario.initial_estimate();
    controller.reset(&Pose::new(e[0] as f32, e[1] as f32, e[2] as f32));
    Ok(controller)
}

/// Runs the scenario and returns its time series and metrics.
pub fn run(scenario: &Scenario) -> Result<RunResult, SimError> {
    scenario.validate()?;
    let mut series = TimeSeries::with_capacity(scenario.steps());
    let metrics = simulate(scenario, &mut series)?;
    Ok(RunResult { series, metrics })
}

/// Runs the scenario and returns its metrics only (no series: the fast path for sweeps).
pub fn run_metrics_only(scenario: &Scenario) -> Result<RunMetrics, SimError> {
    scenario.validate()?;
    simulate(scenario, &mut NoRecord)
}

/// `a` unwrapped to be within π of `previous`.
fn unwrap_near(a: f64, previous: f64) -> f64 {
    previous + wrap_angle(a - previous)
}

fn simulate<R: Recorder>(scenario: &Scenario, recorder: &mut R) -> Result<RunMetrics, SimError> {
    let steps = scenario.steps();
    let ts = scenario.run.sample_time;
    let substeps = scenario.plant.substeps;
    let threshold_squared = scenario.run.divergence_threshold.powi(2);
    let seed = scenario.run.seed;
    let kin = kinematics(scenario)?;
    let mut controller = build_controller(scenario)?;

    let delay_model = scenario.plant_delay();
    let mut delays = DelaySampler::new(&delay_model, seed);
    let in_flight = (delay_model.max_delay() / ts).ceil() as usize + 2;
    let mut channel = CommandChannel::new([0.0; 3], in_flight);
    let field = DisturbanceField::new(&scenario.disturbance, scenario.run.duration, ts, seed);
    let mut sensor = PoseSensor::new(&scenario.measurement, seed);
    let mut plant = Plant::new(scenario.initial_pose());
    let motor_limit = scenario.plant.max_wheel_speed.map(|m| m as f32);

    let steady_from = steps / 2;
    let mut overall = TrackingMetrics::new();
    let mut steady = TrackingMetrics::new();
    let mut divergence_time = None;
    let mut previous_reference_psi: Option<f64> = None;
    let mut steps_run = 0;

    for k in 0..steps {
        let t = k as f64 * ts;
        let pose = plant.pose();
        let measured = sensor.measure(&pose);
        let measured_f32 = measured.map(|m| Pose::new(m[0] as f32, m[1] as f32, m[2] as f32));
        let out = controller.step(t as f32, measured_f32.as_ref());

        // Send: the motors clamp each wheel on its own when a limit is set.
        let mut sent = out.command;
        if let Some(limit) = motor_limit {
            let wheels = kin.wheel_speeds(&sent).map(|w| w.clamp(-limit, limit));
            sent = kin.body_velocity(&wheels);
        }
        channel.send(t + delays.delay_at(t), v3(&sent));
        channel.deliver_until(t);
        let applied = channel.current();

        let r = &out.reference.pose;
        let psi_ref = match previous_reference_psi {
            None => f64::from(r.z),
            Some(prev) => unwrap_near(f64::from(r.z), prev),
        };
        previous_reference_psi = Some(psi_ref);
        let reference = [f64::from(r.x), f64::from(r.y), psi_ref];
        let e = [
            pose[0] - reference[0],
            pose[1] - reference[1],
            wrap_angle(pose[2] - reference[2]),
        ];
        let error = Pose::new(e[0] as f32, e[1] as f32, e[2] as f32);
        overall.update(&error, ts as f32);
        if k >= steady_from {
            steady.update(&error, ts as f32);
        }
        recorder.record(&Sample {
            t,
            pose,
            reference,
            measured,
            out: &out,
            applied,
            kinematics: &kin,
            disturbance: &field,
        });
        steps_run = k + 1;

        let finite = pose.iter().all(|v| v.is_finite())
            && out.command.iter().all(|v| v.is_finite())
            && out.pose_estimate.iter().all(|v| v.is_finite());
        if !finite || !(e[0] * e[0] + e[1] * e[1] <= threshold_squared) {
            divergence_time = Some(t);
            break;
        }
        plant.advance(t, ts, substeps, &mut channel, &field);
    }

    Ok(RunMetrics {
        overall: AxisMetrics::from_core(&overall),
        steady: AxisMetrics::from_core(&steady),
        diverged: divergence_time.is_some(),
        divergence_time,
        horizon_s: steps_run as f64 * ts,
        steady_start_s: steady_from as f64 * ts,
        steps: steps_run,
    })
}
