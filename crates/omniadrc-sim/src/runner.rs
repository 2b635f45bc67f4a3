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
    ConfigError, ControlOutput, ControllerConfig, SubPredictorDesign, TrackingController,
    HOST_DELAY_CAPACITY,
};
use omniadrc_core::kinematics::OmniKinematics;
use omniadrc_core::metrics::{CommandEffort, DelayTracking, TrackingMetrics};
use omniadrc_core::wire_config::AnyController;
use serde::{Deserialize, Serialize};

use crate::delay::{CommandChannel, DelayModel, DelaySampler};
use crate::disturbance::DisturbanceField;
use crate::error::SimError;
use crate::measurement::{wrap_angle, PoseSensor};
use crate::plant::Plant;
use crate::scenario::Scenario;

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
    /// RMS of the command's rate of change per axis, `√(mean ((U_k − U_(k−1)) / T_s)²)` over
    /// the run (body frame, m/s², m/s², rad/s²; the command as sent, after saturation); 0 when
    /// the commands are not known (a world driven from outside).
    pub effort: [f64; 3],
    /// The same over the steady window.
    pub effort_steady: [f64; 3],
    /// The scenario's physical floor `σ √(τ³/3)` per axis ([`Scenario::prediction_floor`]).
    pub floor: [f64; 3],
    /// The floor with the measurement noise counted
    /// ([`Scenario::prediction_floor_with_noise`]), per axis.
    pub floor_with_noise: [f64; 3],
    /// With `[controller.delay_estimation]`: how the estimate followed the plant's delay.
    pub delay_estimate: Option<DelayEstimateMetrics>,
}

/// How the controller's delay estimate followed the plant's nominal delay
/// (`DelayModel::nominal_at` of the send time), from the core's [`DelayTracking`] with a
/// tolerance of two samples.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DelayEstimateMetrics {
    /// The last estimate, s.
    pub final_s: f64,
    /// First time after which the estimate stays within two samples of the plant's delay up
    /// to the end, s; `None` if it ends outside.
    pub converged_at_s: Option<f64>,
    /// Largest `|τ̂ − τ_plant|` over the steady window (from `steady_start_s`), s.
    pub max_error_s: f64,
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
    /// The delay the controller compensated at `t_k`, s (the estimate τ̂ with delay
    /// estimation, else the fixed `controller.delay`).
    pub delay_estimate: Vec<f64>,
    /// The estimator's confidence, 0..1 (0 without estimation).
    pub delay_confidence: Vec<f64>,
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
            delay_estimate: Vec::with_capacity(n),
            delay_confidence: Vec::with_capacity(n),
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
        self.delay_estimate.push(f64::from(s.out.delay_estimate));
        self.delay_confidence
            .push(f64::from(s.out.delay_confidence));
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
        ConfigError::Predictor(_) => "predictor",
        ConfigError::Estimation(_) | ConfigError::EstimationUnsupported(_) => {
            "controller.delay_estimation"
        }
        ConfigError::InvalidSampleTime(_) => "run.sample_time",
        ConfigError::InvalidTrackingGain { .. } => "controller.tracking_gain",
        ConfigError::InvalidCommandFilter(_) => "controller.command_filter",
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
    OmniKinematics::new(r.wheel_radius as f32, r.base_radius as f32, r.delta as f32)
        .map_err(|e| SimError::invalid("robot", e.to_string()))
}

/// The core controller configuration of a validated scenario.
pub fn controller_config(scenario: &Scenario) -> Result<ControllerConfig, SimError> {
    Ok(ControllerConfig {
        observer: scenario.observer.design(),
        discretization: scenario.observer.discretization.into(),
        sample_time: scenario.run.sample_time as f32,
        delay_samples: scenario.delay_samples(),
        tracking_gain: scenario
            .controller
            .tracking_gain
            .per_axis()
            .map(|k| k as f32),
        limits: scenario.limits.to_limits(),
        kinematics: kinematics(scenario)?,
        predictor: scenario.predictor_settings()?,
        reference_start: scenario.start.to_core(),
        error_prediction: scenario.controller.error_prediction.into(),
        command_filter: scenario.controller.command_filter as f32,
        delay_estimation: scenario
            .controller
            .delay_estimation
            .map(|e| e.to_core(scenario.controller.delay)),
    })
}

/// Builds the scenario's controller (capacity [`HOST_DELAY_CAPACITY`]) and resets it to the
/// initial estimate if the scenario gives one (else the observer starts at the first valid
/// measurement). The scenario must be valid. The simulator's: [`scenario_controller`], boxed.
pub fn build_controller(scenario: &Scenario) -> Result<BoxedController, SimError> {
    Ok(Box::new(scenario_controller(scenario)?))
}

/// The scenario's controller as the core builds it (one of the four, capacity
/// [`HOST_DELAY_CAPACITY`]), reset to the scenario's initial estimate if it gives one: what
/// the simulator steps, and what the bindings' `Controller.from_scenario` returns. The
/// scenario must be valid.
pub fn scenario_controller(
    scenario: &Scenario,
) -> Result<AnyController<HOST_DELAY_CAPACITY>, SimError> {
    const N: usize = HOST_DELAY_CAPACITY;
    let config = controller_config(scenario)?;
    let reference = scenario.reference.to_reference();
    // B2's design (used by the sub-predictor controller only).
    let design = SubPredictorDesign {
        stages: scenario.sub_predictor_stages(),
        stage_gain: scenario.controller.stage_gain().map(|k| k as f32),
    };
    // The core's one controller factory (the board and the bindings use it too).
    let mut controller =
        AnyController::<N>::build(scenario.controller.kind, &config, &design, reference)
            .map_err(config_error)?;
    if let Some(e) = scenario.initial_estimate() {
        controller.reset(&Pose::new(e[0] as f32, e[1] as f32, e[2] as f32));
    }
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

/// `v` seconds for a message: at most 6 decimals, trailing zeros dropped.
fn seconds(v: f64) -> String {
    let text = format!("{v:.6}");
    text.trim_end_matches('0').trim_end_matches('.').to_owned()
}

/// `a` unwrapped to be within π of `previous`.
fn unwrap_near(a: f64, previous: f64) -> f64 {
    previous + wrap_angle(a - previous)
}

/// The simulated world of a scenario (plant, disturbance, sensor, metrics), stepped one
/// control period at a time. [`run`] drives it with the scenario's controller and the
/// plant's delay model; a caller with its own commands (a board over the serial link, in
/// lockstep) drives it with [`SimWorld::measure`] and [`SimWorld::advance`], and gets exactly
/// the plant, disturbance, noise sequence, metrics and divergence rule of [`run`].
///
/// Per step `k` (`t_k = k·T_s`): [`SimWorld::measure`] once (the sensor's sample of
/// `ξ(t_k)`), then [`SimWorld::advance`] with the command the wheels receive from `t_k` on:
/// it records `e = ξ(t_k) − ξ*(t_k)` (ψ wrapped) in the metrics, stops the world if the run
/// diverged, and integrates to `t_(k+1)` with that command held (after the plant's motor
/// clamp).
///
/// Two ways of handing over the caller's commands:
///
/// * [`SimWorld::new`]: the command of `advance` is what the wheels get from `t_k` on; the
///   plant's own delay model is not used (the caller's commands are already delayed).
/// * [`SimWorld::with_board_delay`] (a board in lockstep, whose delay line imposes
///   `τ_b = D·T_s`): the command of `advance` at step `k` is the board's `applied`, i.e. the
///   command the board computed at step `j = k − D`. The world gives it the plant's delay as
///   `run` does, arrival `t_j + τ_plant(t_j)`: an **extra** delay `τ_plant(t_j) − τ_b` on top of
///   the board's, drawn from the plant's delay model with the run's seed (mismatch, jitter,
///   trace). Then the plant, its delay model included, is exactly that of [`run`]. The
///   commands of the first `D` steps (the board's delay-line fill, zero) are not sent: before
///   the first arrival the plant applies zero, as in `run`. A model that can go below `τ_b`
///   would need a negative extra delay and is refused.
#[derive(Clone, Debug)]
pub struct SimWorld {
    plant: Plant,
    sensor: PoseSensor,
    field: DisturbanceField,
    reference: omniadrc_core::reference::Reference,
    /// The scenario's `[start]`: the reference [`SimWorld::advance`] measures the error
    /// against begins at the first pose [`SimWorld::measure`] hands out, as the controller's
    /// does (the core's [`StartBlend`](omniadrc_core::reference::StartBlend)).
    blend: omniadrc_core::reference::StartBlend,
    kinematics: OmniKinematics,
    motor_limit: Option<f32>,
    sample_time: f64,
    substeps: usize,
    steps: usize,
    threshold_squared: f64,
    k: usize,
    previous_reference_psi: Option<f64>,
    overall: TrackingMetrics,
    steady: TrackingMetrics,
    divergence_time: Option<f64>,
    last_error: [f64; 3],
    last_reference: [f64; 3],
    /// The commands of [`SimWorld::advance`] on their way to the wheels.
    hold: CommandChannel,
    /// Set by [`SimWorld::with_board_delay`]: the board's delay and the plant's delay model.
    board: Option<BoardDelay>,
    /// [`Scenario::prediction_floor`].
    floor: [f64; 3],
    /// [`Scenario::prediction_floor_with_noise`].
    floor_with_noise: [f64; 3],
    /// The controller's command effort (the core's rule), from
    /// [`SimWorld::record_controller_output`].
    effort: CommandEffort,
    /// With `[controller.delay_estimation]`: the plant's delay model (the truth) and how the
    /// controller's estimate followed it.
    delay_tracking: Option<(DelayModel, DelayTracking)>,
}

/// The lockstep hand-over of [`SimWorld::with_board_delay`].
#[derive(Clone, Debug)]
struct BoardDelay {
    /// `D`: the board's delay line, samples.
    samples: usize,
    /// The plant's delay model, drawn once per command in send order (as [`run`] does).
    delays: DelaySampler,
}

impl SimWorld {
    /// The world of `scenario` (validated here).
    pub fn new(scenario: &Scenario) -> Result<Self, SimError> {
        scenario.validate()?;
        Self::new_validated(scenario)
    }

    fn new_validated(scenario: &Scenario) -> Result<Self, SimError> {
        let ts = scenario.run.sample_time;
        let seed = scenario.run.seed;
        Ok(Self {
            plant: Plant::new(scenario.initial_pose()),
            sensor: PoseSensor::new(&scenario.measurement, seed),
            field: DisturbanceField::new(&scenario.disturbance, scenario.run.duration, ts, seed),
            reference: scenario.reference.to_reference(),
            blend: omniadrc_core::reference::StartBlend::new(scenario.start.to_core()),
            kinematics: kinematics(scenario)?,
            motor_limit: scenario.plant.max_wheel_speed.map(|m| m as f32),
            sample_time: ts,
            substeps: scenario.plant.substeps,
            steps: scenario.steps(),
            threshold_squared: scenario.run.divergence_threshold.powi(2),
            k: 0,
            previous_reference_psi: None,
            overall: TrackingMetrics::new(),
            steady: TrackingMetrics::new(),
            divergence_time: None,
            last_error: [f64::NAN; 3],
            last_reference: [f64::NAN; 3],
            hold: CommandChannel::new([0.0; 3], 2),
            board: None,
            floor: scenario.prediction_floor(),
            floor_with_noise: scenario.prediction_floor_with_noise(),
            effort: CommandEffort::new(),
            delay_tracking: scenario
                .controller
                .delay_estimation
                .map(|_| (scenario.plant_delay(), DelayTracking::new(2.0 * ts))),
        })
    }

    /// The world of `scenario` (validated here) for a board in lockstep whose delay line
    /// imposes `board_delay_samples · T_s` (see the type's documentation): the plant adds
    /// `τ_plant(t) − τ_b` to the board's `applied` commands. Error (naming `plant.delay`) when
    /// the plant's delay model can be shorter than the board's delay.
    pub fn with_board_delay(
        scenario: &Scenario,
        board_delay_samples: usize,
    ) -> Result<Self, SimError> {
        scenario.validate()?;
        let ts = scenario.run.sample_time;
        let model = scenario.plant_delay();
        let board = board_delay_samples as f64 * ts;
        let shortest = model.min_delay();
        if shortest < board - crate::delay::ARRIVAL_TOLERANCE {
            return Err(SimError::invalid(
                "plant.delay",
                format!(
                    "the plant's delay can be as short as {} s, less than the {} s \
                     ({board_delay_samples} samples) the board imposes; in lockstep the plant \
                     can only add to the board's delay (extra delay τ_plant − τ_board ≥ 0): \
                     use a plant delay of at least {} s, or leave plant.delay out so that \
                     the board's delay is the plant's",
                    seconds(shortest),
                    seconds(board),
                    seconds(board)
                ),
            ));
        }
        let mut world = Self::new_validated(scenario)?;
        let in_flight = ((model.max_delay() - board).max(0.0) / ts).ceil() as usize + 2;
        world.hold = CommandChannel::new([0.0; 3], in_flight);
        world.board = Some(BoardDelay {
            samples: board_delay_samples,
            delays: DelaySampler::new(&model, scenario.run.seed),
        });
        Ok(world)
    }

    /// The board's delay `D` in samples of [`SimWorld::with_board_delay`] (`None` for
    /// [`SimWorld::new`]).
    pub fn board_delay_samples(&self) -> Option<usize> {
        self.board.as_ref().map(|b| b.samples)
    }

    /// `T_s`, s.
    pub fn sample_time(&self) -> f64 {
        self.sample_time
    }

    /// Control steps of the scenario, `round(duration / T_s)`.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Index `k` of the current step (steps completed so far).
    pub fn k(&self) -> usize {
        self.k
    }

    /// `t_k = k·T_s`, s.
    pub fn time(&self) -> f64 {
        self.k as f64 * self.sample_time
    }

    /// The true pose `ξ(t_k)` (ψ continuous).
    pub fn pose(&self) -> [f64; 3] {
        self.plant.pose()
    }

    /// `ξ*` of the last recorded step (ψ* continuous); NaN before the first.
    pub fn reference(&self) -> [f64; 3] {
        self.last_reference
    }

    /// `e = ξ − ξ*` of the last recorded step (ψ wrapped); NaN before the first.
    pub fn error(&self) -> [f64; 3] {
        self.last_error
    }

    /// Whether the run diverged (then the world no longer advances).
    pub fn diverged(&self) -> bool {
        self.divergence_time.is_some()
    }

    /// Whether every step ran or the run diverged.
    pub fn done(&self) -> bool {
        self.k >= self.steps || self.diverged()
    }

    /// The true disturbance `F(t)`.
    pub fn disturbance(&self, t: f64) -> [f64; 3] {
        self.field.eval(t)
    }

    /// The sensor's sample of `ξ(t_k)`: `None` if lost, else noisy with ψ wrapped. Call it
    /// once per step: each call draws the next noise sample.
    pub fn measure(&mut self) -> Option<[f64; 3]> {
        let m = self.sensor.measure(&self.plant.pose());
        if let Some(y) = m {
            // What a controller given this sample receives (f32 on the board's wire too).
            let y = Pose::new(y[0] as f32, y[1] as f32, y[2] as f32);
            self.blend.begin(self.time() as f32, &y, &self.reference);
        }
        m
    }

    /// The body command the wheels really produce for `u`: each wheel clamped to the plant's
    /// `max_wheel_speed` on its own; `u` unchanged without a limit.
    pub fn motor_clamp(&self, u: [f64; 3]) -> [f64; 3] {
        match self.motor_limit {
            None => u,
            Some(limit) => {
                let v = Pose::new(u[0] as f32, u[1] as f32, u[2] as f32);
                let wheels = self
                    .kinematics
                    .wheel_speeds(&v)
                    .map(|w| w.clamp(-limit, limit));
                v3(&self.kinematics.body_velocity(&wheels))
            }
        }
    }

    /// Records the error at `t_k` against the reference sample `r` (ψ* possibly wrapped);
    /// `finite` says whether the caller's own values (command, estimate) are finite. Returns
    /// `false`, and marks the run diverged at `t_k`, if the position error exceeds the
    /// threshold or anything is non-finite; the step then counts as run.
    fn record(&mut self, r: &Pose, finite: bool) -> bool {
        let t = self.time();
        let pose = self.plant.pose();
        let psi_ref = match self.previous_reference_psi {
            None => f64::from(r.z),
            Some(prev) => unwrap_near(f64::from(r.z), prev),
        };
        self.previous_reference_psi = Some(psi_ref);
        let reference = [f64::from(r.x), f64::from(r.y), psi_ref];
        let e = [
            pose[0] - reference[0],
            pose[1] - reference[1],
            wrap_angle(pose[2] - reference[2]),
        ];
        self.last_error = e;
        self.last_reference = reference;
        let error = Pose::new(e[0] as f32, e[1] as f32, e[2] as f32);
        let ts = self.sample_time as f32;
        self.overall.update(&error, ts);
        if self.k >= self.steps / 2 {
            self.steady.update(&error, ts);
        }
        let finite = finite && pose.iter().all(|v| v.is_finite());
        let distance_squared = e[0] * e[0] + e[1] * e[1];
        if !finite || distance_squared.is_nan() || distance_squared > self.threshold_squared {
            self.divergence_time = Some(t);
            self.k += 1;
            return false;
        }
        true
    }

    /// Integrates from `t_k` to `t_(k+1)` with the commands of `channel`.
    fn integrate(&mut self, channel: &mut CommandChannel) {
        let t = self.time();
        self.plant
            .advance(t, self.sample_time, self.substeps, channel, &self.field);
        self.k += 1;
    }

    /// One step driven from outside: records the error at `t_k` and integrates to `t_(k+1)`
    /// with the body command `applied` (m/s, m/s, rad/s), after the motor clamp: held from
    /// `t_k` on, or, with [`SimWorld::with_board_delay`], arriving after the plant's extra
    /// delay. Returns `false` (and does not integrate) once the run diverged or is done.
    pub fn advance(&mut self, applied: [f64; 3]) -> bool {
        if self.done() {
            return false;
        }
        let t = self.time() as f32;
        let r = self.blend.apply(t, self.reference.sample(t)).pose;
        if !self.record(&r, applied.iter().all(|v| v.is_finite())) {
            return false;
        }
        let t = self.time();
        let u = self.motor_clamp(applied);
        match &mut self.board {
            None => self.hold.send(t, u),
            Some(board) => {
                if let Some(j) = self.k.checked_sub(board.samples) {
                    // The same send time and delay draw as `run` gives command j.
                    let sent = j as f64 * self.sample_time;
                    self.hold.send(sent + board.delays.delay_at(sent), u);
                }
            }
        }
        self.plant.advance(
            t,
            self.sample_time,
            self.substeps,
            &mut self.hold,
            &self.field,
        );
        self.k += 1;
        true
    }

    /// What the controller put out at step `k` (call it before [`SimWorld::advance`] of the
    /// step; a step without a call has no output), for the metrics beside the tracking error:
    /// `command`, the body command it computed (m/s, m/s, rad/s; before the motor clamp), for
    /// the command effort (RMS rate of change, `RunMetrics::effort`), and its delay estimate
    /// τ̂ (s), which with `[controller.delay_estimation]` is scored against the plant's
    /// nominal delay at `t_k` (`RunMetrics::delay_estimate`; ignored otherwise). `simulate`
    /// calls it with its own controller's output; in lockstep the caller passes the board's
    /// (its telemetry's `command` and `delay_estimate`), so both report the same figures.
    pub fn record_controller_output(&mut self, command: [f64; 3], delay_estimate: f64) {
        if self.done() {
            return;
        }
        let steady = self.k >= self.steps / 2;
        self.effort
            .update(self.k as u64, command, self.sample_time, steady);
        let t = self.time();
        if let Some((model, tracking)) = &mut self.delay_tracking {
            tracking.update(t, delay_estimate, model.nominal_at(t), steady);
        }
    }

    /// The metrics of the steps run so far.
    pub fn metrics(&self) -> RunMetrics {
        let steps = self.k.min(self.steps);
        let (effort, effort_steady) = (self.effort.rms(), self.effort.rms_steady());
        RunMetrics {
            overall: AxisMetrics::from_core(&self.overall),
            steady: AxisMetrics::from_core(&self.steady),
            diverged: self.diverged(),
            divergence_time: self.divergence_time,
            horizon_s: steps as f64 * self.sample_time,
            steady_start_s: (self.steps / 2) as f64 * self.sample_time,
            steps,
            effort,
            effort_steady,
            floor: self.floor,
            floor_with_noise: self.floor_with_noise,
            delay_estimate: self.delay_tracking.as_ref().map(|(_, tracking)| {
                DelayEstimateMetrics {
                    final_s: tracking.final_estimate(),
                    converged_at_s: tracking.converged_at(),
                    max_error_s: tracking.max_error(),
                }
            }),
        }
    }
}

fn simulate<R: Recorder>(scenario: &Scenario, recorder: &mut R) -> Result<RunMetrics, SimError> {
    let ts = scenario.run.sample_time;
    let seed = scenario.run.seed;
    let mut world = SimWorld::new_validated(scenario)?;
    let mut controller = build_controller(scenario)?;
    let delay_model = scenario.plant_delay();
    let mut delays = DelaySampler::new(&delay_model, seed);
    let in_flight = (delay_model.max_delay() / ts).ceil() as usize + 2;
    let mut channel = CommandChannel::new([0.0; 3], in_flight);
    let estimation = scenario.controller.delay_estimation;
    let oracle = estimation.is_some_and(|e| e.oracle);

    while !world.done() {
        let t = world.time();
        let pose = world.pose();
        let measured = world.measure();
        let measured_f32 = measured.map(|m| Pose::new(m[0] as f32, m[1] as f32, m[2] as f32));
        if oracle {
            controller.tell_delay(delay_model.nominal_at(t) as f32);
        }
        let out = controller.step(t as f32, measured_f32.as_ref());
        // The effort and the delay estimate's tracking, as for a board in lockstep.
        world.record_controller_output(v3(&out.command), f64::from(out.delay_estimate));

        // Send: the command reaches the wheels after its delay, through the motor clamp.
        let sent = world.motor_clamp(v3(&out.command));
        channel.send(t + delays.delay_at(t), sent);
        channel.deliver_until(t);

        let finite = out.command.iter().all(|v| v.is_finite())
            && out.pose_estimate.iter().all(|v| v.is_finite());
        let running = world.record(&out.reference.pose, finite);
        recorder.record(&Sample {
            t,
            pose,
            reference: world.reference(),
            measured,
            out: &out,
            applied: channel.current(),
            kinematics: &world.kinematics,
            disturbance: &world.field,
        });
        if !running {
            break;
        }
        world.integrate(&mut channel);
    }
    Ok(world.metrics())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::delay::{DelayModel, JitterDistribution};
    use crate::disturbance::Disturbance;
    use crate::scenario::{AxisGain, ControllerKind};

    fn scenario(name: &str) -> Scenario {
        Scenario::builtin(name).unwrap()
    }

    fn with(base: &Scenario, kind: ControllerKind, tau: f64) -> Scenario {
        let mut s = base.with_delay(tau).unwrap();
        s.controller.kind = kind;
        s
    }

    #[test]
    fn plant_receives_the_commands_delayed_by_its_own_delay() {
        let mut s = scenario("paper-experiment");
        s.run.duration = 2.0;
        for (plant_delay, shift) in [(None, 20usize), (Some(0.15), 30), (Some(0.0), 0)] {
            s.plant.delay = plant_delay.map(|value| DelayModel::Constant { value });
            let r = run(&s).unwrap();
            let c = &r.series.command;
            let a = &r.series.applied;
            for k in 0..r.series.len() {
                let expected = if k >= shift { c[k - shift] } else { [0.0; 3] };
                assert_eq!(a[k], expected, "delay {plant_delay:?}, step {k}");
            }
        }
    }

    #[test]
    fn matched_delay_agrees_with_the_controllers_delay_line() {
        // The core's ControlOutput::applied (its own delay line) and the plant's channel
        // deliver the same command at every step when the delays match.
        let mut s = scenario("paper-experiment");
        s.run.duration = 2.0;
        let mut controller = build_controller(&s).unwrap();
        let r = run(&s).unwrap();
        for k in 0..r.series.len() {
            let m = r.series.measured[k];
            let y = Pose::new(m[0] as f32, m[1] as f32, m[2] as f32);
            let out = controller.step(r.series.t[k] as f32, Some(&y));
            assert_eq!(v3(&out.command), r.series.command[k], "step {k}");
            assert_eq!(v3(&out.applied), r.series.applied[k], "step {k}");
        }
    }

    #[test]
    fn same_seed_same_run_other_seed_other_run() {
        let mut s = scenario("paper-experiment-disturbed");
        s.run.duration = 3.0;
        let a = run(&s).unwrap();
        let b = run(&s).unwrap();
        // Bitwise (lost samples are NaN rows, and NaN != NaN).
        let bits = |r: &RunResult| -> Vec<u64> {
            r.series
                .vector_series()
                .iter()
                .flat_map(|(_, v)| v.iter().flatten().map(|x| x.to_bits()))
                .collect()
        };
        assert!(bits(&a) == bits(&b), "same seed, different series");
        assert_eq!(a.metrics, b.metrics);
        assert_eq!(run_metrics_only(&s).unwrap(), a.metrics);
        s.run.seed += 1;
        let c = run(&s).unwrap();
        assert!(bits(&a) != bits(&c), "other seed, same series");
        assert_ne!(a.series.pose, c.series.pose);
        assert_ne!(a.series.disturbance, c.series.disturbance);
        assert_ne!(a.metrics, c.metrics);
    }

    #[test]
    fn measurement_noise_dropout_and_wrapping_reach_the_controller() {
        let mut s = scenario("paper-experiment");
        s.run.duration = 20.0;
        s.measurement.position_noise = 0.001;
        s.measurement.heading_noise = 0.01;
        s.measurement.dropout_probability = 0.1;
        s.reference = crate::scenario::ReferenceConfig::Circle {
            center: [0.0, 0.0],
            radius: 0.5,
            angular_frequency: 0.5,
            phase: 0.0,
            heading: crate::scenario::HeadingRule::Tangent,
            heading_angle: 0.0,
        };
        s.plant.initial_pose = None;
        s.estimator.initial_estimate = None;
        let r = run(&s).unwrap();
        let n = r.series.len();
        let lost = r.series.measured.iter().filter(|m| m[0].is_nan()).count();
        assert!(
            (lost as f64 / n as f64 - 0.1).abs() < 0.02,
            "lost {lost} of {n}"
        );
        let (mut sx, mut count) = (0.0, 0);
        for (m, p) in r.series.measured.iter().zip(&r.series.pose) {
            if m[0].is_nan() {
                continue;
            }
            assert!(m[2] > -core::f64::consts::PI && m[2] <= core::f64::consts::PI);
            sx += (m[0] - p[0]).powi(2);
            count += 1;
        }
        assert!(((sx / count as f64).sqrt() / 0.001 - 1.0).abs() < 0.05);
        // The tangent heading turns by more than 2π: the true pose is continuous, the
        // measurement wrapped, and the loop still tracks.
        let last = r.series.pose[n - 1][2];
        assert!(last > 1.2 * core::f64::consts::TAU, "ψ = {last}");
        assert!(!r.metrics.diverged);
        assert!(r.metrics.steady.position_rmse() < 0.01);
    }

    #[test]
    fn plant_motor_limit_clamps_each_wheel() {
        let mut s = scenario("paper-experiment");
        s.run.duration = 5.0;
        s.plant.max_wheel_speed = Some(8.0);
        let r = run(&s).unwrap();
        let peak = r
            .series
            .wheel_speeds
            .iter()
            .flatten()
            .fold(0.0f64, |m, w| m.max(w.abs()));
        assert!(peak <= 8.0 + 1e-4 && peak > 7.9, "peak wheel speed {peak}");
        let free = run(&Scenario {
            plant: crate::scenario::PlantConfig {
                max_wheel_speed: None,
                ..s.plant.clone()
            },
            ..s.clone()
        })
        .unwrap();
        let free_peak = free
            .series
            .wheel_speeds
            .iter()
            .flatten()
            .fold(0.0f64, |m, w| m.max(w.abs()));
        assert!(
            free_peak > 9.0,
            "without the clamp the wheels exceed it: {free_peak}"
        );
    }

    #[test]
    fn delay_estimation_is_configured_reported_and_refused_where_it_cannot_run() {
        let s = Scenario::builtin("unknown-delay").unwrap();
        let mut short = s.clone();
        short.run.duration = 20.0;
        let r = run(&short).unwrap();
        let e = r.metrics.delay_estimate.unwrap();
        assert!((e.final_s - 0.5).abs() <= 0.01, "{e:?}");
        assert!(e.converged_at_s.is_some_and(|t| t <= 10.0), "{e:?}");
        assert_eq!(r.series.delay_estimate.len(), r.series.len());
        assert!((r.series.delay_estimate[0] - 0.25).abs() < 1e-6);
        // The oracle is told the plant's delay from the first step on.
        let mut oracle = short.clone();
        oracle.controller.delay_estimation.as_mut().unwrap().oracle = true;
        let o = run(&oracle).unwrap();
        assert!((o.series.delay_estimate[0] - 0.5).abs() < 1e-6);
        // Without the table: no estimate metrics, the fixed delay.
        let mut fixed = short.clone();
        fixed.controller.delay_estimation = None;
        let f = run(&fixed).unwrap();
        assert!(f.metrics.delay_estimate.is_none());
        assert!(f.series.delay_estimate.iter().all(|&d| d == 0.25));
        // Errors name the field.
        let mut bad = short.clone();
        bad.controller.kind = ControllerKind::NoPrediction;
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("controller.delay_estimation"));
        let mut bad = short.clone();
        bad.controller.delay_estimation.as_mut().unwrap().max = 20.0;
        let msg = bad.validate().unwrap_err().to_string();
        assert!(
            msg.contains("controller.delay_estimation") && msg.contains("max"),
            "{msg}"
        );
        let text = "[controller.delay_estimation]\nwindow = 1.0\nbogus = 1\n";
        assert!(Scenario::from_toml_str(text)
            .unwrap_err()
            .to_string()
            .contains("bogus"));
    }

    #[test]
    fn divergence_stops_the_run_and_is_reported() {
        // B0 ignores the delay: ė = −K e(t − τ) is unstable for K τ > π/2.
        let mut s = with(
            &scenario("paper-simulation"),
            ControllerKind::NoPrediction,
            1.0,
        );
        s.controller.tracking_gain = AxisGain::Uniform(4.0);
        let r = run(&s).unwrap();
        let m = r.metrics;
        assert!(m.diverged);
        let t = m.divergence_time.unwrap();
        assert!(t > 0.0 && t < 40.0);
        assert_eq!(r.series.len(), m.steps);
        assert!((m.horizon_s - m.steps as f64 * 0.005).abs() < 1e-9);
        let e = r.series.pose[m.steps - 1];
        let rf = r.series.reference[m.steps - 1];
        assert!((e[0] - rf[0]).hypot(e[1] - rf[1]) > 3.0);
        // The same gain with the proposed scheme is fine (K τ e^(−K τ) ≤ 1/e).
        s.controller.kind = ControllerKind::Proposed;
        assert!(!run_metrics_only(&s).unwrap().diverged);
    }

    #[test]
    fn disturbance_series_is_the_true_disturbance() {
        let mut s = scenario("paper-experiment");
        s.run.duration = 1.0;
        s.disturbance = Disturbance::preset("step", Some(0.03)).unwrap();
        s.disturbance.terms[0] = crate::disturbance::DisturbanceTerm::Step {
            time: 0.5,
            size: [0.03, -0.01, 0.0],
        };
        let r = run(&s).unwrap();
        assert_eq!(r.series.disturbance[99], [0.0; 3]);
        assert_eq!(r.series.disturbance[100], [0.03, -0.01, 0.0]);
        let _ = JitterDistribution::Uniform;
    }

    /// A world driven from outside does not see the commands: its effort is zero.
    /// Steps `world` to its end with the scenario's controller, as a board in lockstep does:
    /// each step's measurement in, the controller's delayed `applied` out. `each` sees the
    /// world after the step, the controller's output and whether the world advanced. Returns
    /// the steps run.
    fn drive(
        s: &Scenario,
        world: &mut SimWorld,
        mut each: impl FnMut(&SimWorld, &ControlOutput, bool),
    ) -> usize {
        let mut controller = build_controller(s).unwrap();
        let mut steps = 0;
        while !world.done() {
            let m = world
                .measure()
                .map(|m| Pose::new(m[0] as f32, m[1] as f32, m[2] as f32));
            let out = controller.step(world.time() as f32, m.as_ref());
            world.record_controller_output(v3(&out.command), f64::from(out.delay_estimate));
            let advanced = world.advance(v3(&out.applied));
            each(world, &out, advanced);
            steps += 1;
        }
        steps
    }

    #[test]
    fn world_stepped_from_outside_reproduces_run() {
        // A caller that applies the controller's own delayed command (ControlOutput::applied,
        // from the core's delay line) gets the run's metrics exactly, noise and clamp included.
        let mut s = scenario("paper-experiment");
        s.run.duration = 8.0;
        s.measurement.position_noise = 0.0005;
        s.measurement.dropout_probability = 0.05;
        s.plant.max_wheel_speed = Some(12.0);
        let expected = run_metrics_only(&s).unwrap();
        let mut world = SimWorld::new(&s).unwrap();
        let steps = drive(&s, &mut world, |_, _, advanced| assert!(advanced));
        assert_eq!(steps, s.steps());
        assert!(
            !world.advance([0.0; 3]),
            "a finished world does not advance"
        );
        assert_eq!(world.metrics(), expected);
        // With a blended start (lab-disturbed), the world measures against the reference the
        // controller tracks: the blend from the first pose it handed out.
        let mut lab = scenario("lab-disturbed");
        lab.run.duration = 8.0;
        assert!(matches!(
            lab.start.to_core(),
            omniadrc_core::reference::ReferenceStart::Blend(_)
        ));
        let mut world = SimWorld::new(&lab).unwrap();
        drive(&lab, &mut world, |world, out, advanced| {
            assert!(advanced);
            let r = world.reference();
            assert_eq!(
                [r[0] as f32, r[1] as f32],
                [out.reference.pose.x, out.reference.pose.y]
            );
            let heading = omniadrc_core::angle::wrap_angle(r[2] as f32 - out.reference.pose.z);
            assert!(heading.abs() < 1e-6, "{heading}");
        });
        let first = world.metrics();
        // Against the bare curve instead, the start (5 cm and π/2 rad away) would dominate.
        assert!(first.overall.rmse[0] < 0.01, "{:?}", first.overall);
        // Divergence: a command that drives away stops the world.
        let mut w = SimWorld::new(&s).unwrap();
        while w.advance([0.4, 0.0, 0.0]) {}
        assert!(w.diverged());
        let m = w.metrics();
        assert!(m.diverged && m.steps < s.steps());
        assert!(w.error()[0].hypot(w.error()[1]) > 1.0);
    }

    #[test]
    fn world_reports_the_effort_and_delay_estimate_of_the_outputs_it_is_given() {
        // The effort by hand: a command alternating between 0 and 0.01 m/s changes by
        // 0.01 m/s every T_s = 5 ms, a rate of 2 m/s² at every pair of steps.
        let mut s = scenario("paper-experiment");
        s.run.duration = 1.0;
        let mut world = SimWorld::new(&s).unwrap();
        for k in 0..s.steps() {
            // step 60 without an output: the pairs (59, 60) and (60, 61) do not count, and
            // (59, 61) is not one (two samples apart)
            if k != 60 {
                let x = if k % 2 == 0 { 0.0 } else { 0.01 };
                world.record_controller_output([x, 0.0, -2.0 * x], 0.1);
            }
            assert!(world.advance([0.0; 3]));
        }
        let m = world.metrics();
        for (effort, expected) in [
            (m.effort, [2.0, 0.0, 4.0]),
            (m.effort_steady, [2.0, 0.0, 4.0]),
        ] {
            for a in 0..3 {
                assert!((effort[a] - expected[a]).abs() < 1e-9, "{effort:?}");
            }
        }
        assert_eq!(m.delay_estimate, None, "no estimation in the scenario");
        // Nothing recorded: no effort (not a made-up value).
        let mut idle = SimWorld::new(&s).unwrap();
        while idle.advance([0.0; 3]) {}
        assert_eq!(idle.metrics().effort, [0.0; 3]);
        // With [controller.delay_estimation] the estimate is scored against the plant's delay,
        // here as the core's DelayTracking does with a two-sample tolerance: 0.4 s until
        // t = 0.5 s, then the truth (0.5 s) to the end.
        let mut est = scenario("unknown-delay");
        est.run.duration = 1.0;
        let mut world = SimWorld::new(&est).unwrap();
        let truth = est.plant_delay().nominal_at(0.0);
        assert!((truth - 0.5).abs() < 1e-12, "{truth}");
        for k in 0..est.steps() {
            let t = k as f64 * est.run.sample_time;
            world.record_controller_output([0.0; 3], if t < 0.5 - 1e-9 { 0.4 } else { truth });
            assert!(world.advance([0.0; 3]));
        }
        let d = world.metrics().delay_estimate.unwrap();
        assert_eq!(d.final_s, truth);
        assert!((d.converged_at_s.unwrap() - 0.5).abs() < 1e-9, "{d:?}");
        assert_eq!(d.max_error_s, 0.0);
    }

    #[test]
    fn lockstep_world_reports_simulates_delay_estimate() {
        let mut s = scenario("unknown-delay");
        s.run.duration = 12.0;
        let expected = run_metrics_only(&s).unwrap();
        assert!(expected.delay_estimate.unwrap().converged_at_s.is_some());
        let mut world = SimWorld::with_board_delay(&s, s.delay_samples()).unwrap();
        drive(&s, &mut world, |_, _, _| {});
        assert_eq!(world.metrics(), expected);
    }

    #[test]
    fn lockstep_world_adds_the_plants_extra_delay_to_the_boards() {
        // A board in lockstep applies U(t − τ) from its delay line (the controller's own
        // `applied`); the world adds τ_plant − τ and so reproduces `run` with the plant's delay
        // model: none (τ_plant = τ), a longer constant (mismatch), jitter above τ, a trace.
        let mut base = scenario("paper-experiment-disturbed");
        base.run.duration = 6.0;
        let models = [
            None,
            Some(DelayModel::Constant { value: 0.13 }),
            Some(DelayModel::Jitter {
                nominal: Some(0.11),
                spread: 0.01,
                distribution: JitterDistribution::Uniform,
            }),
            Some(DelayModel::Trace {
                times: vec![0.0, 3.0, 6.0],
                delays: vec![0.1, 0.2, 0.12],
            }),
        ];
        for model in models {
            let mut s = base.clone();
            s.plant.delay = model.clone();
            let expected = run_metrics_only(&s).unwrap();
            let mut world = SimWorld::with_board_delay(&s, s.delay_samples()).unwrap();
            assert_eq!(world.board_delay_samples(), Some(20));
            drive(&s, &mut world, |_, _, _| {});
            assert_eq!(world.metrics(), expected, "plant delay {model:?}");
            // Applied at once instead (SimWorld::new), the plant's own model is lost.
            if model.is_some() {
                let mut held = SimWorld::new(&s).unwrap();
                drive(&s, &mut held, |_, _, _| {});
                assert_ne!(held.metrics(), expected, "plant delay {model:?}");
            }
        }
    }

    #[test]
    fn lockstep_world_refuses_a_plant_delay_shorter_than_the_boards() {
        // The shipped disturbed scenario jitters ±5 ms around τ: half of the commands would
        // need a negative extra delay.
        let s = scenario("paper-experiment-disturbed");
        let e = SimWorld::with_board_delay(&s, s.delay_samples()).unwrap_err();
        assert_eq!(e.field(), Some("plant.delay"));
        assert!(e.to_string().contains("0.095"), "{e}");
        let mut shorter = scenario("paper-experiment");
        shorter.plant.delay = Some(DelayModel::Constant { value: 0.15 });
        assert!(SimWorld::with_board_delay(&shorter, 40).is_err());
        assert!(SimWorld::with_board_delay(&shorter, 30).is_ok());
    }

    // Closed loop: the qualitative picture of the paper and of the baselines.

    fn steady_position(s: &Scenario) -> f64 {
        let m = run_metrics_only(s).unwrap();
        assert!(
            !m.diverged,
            "{} diverged at {:?}",
            s.controller.kind.name(),
            m.divergence_time
        );
        m.steady.position_rmse()
    }

    #[test]
    fn proposed_stays_bounded_at_one_second_delay() {
        let s = with(&scenario("paper-simulation"), ControllerKind::Proposed, 1.0);
        let m = run_metrics_only(&s).unwrap();
        assert!(!m.diverged);
        assert!(m.steady.position_rmse() < 0.005, "{:?}", m.steady);
        assert!(
            m.steady.peak[0] < 0.01 && m.steady.peak[1] < 0.01,
            "{:?}",
            m.steady
        );
        assert!(m.steady.rmse[2] < 0.01, "{:?}", m.steady);
    }

    #[test]
    fn sub_predictors_track_at_half_a_second_and_beat_the_proposed_without_disturbance() {
        let base = scenario("paper-simulation");
        let b2 = run_metrics_only(&with(&base, ControllerKind::SubPredictors, 0.5)).unwrap();
        let proposed = run_metrics_only(&with(&base, ControllerKind::Proposed, 0.5)).unwrap();
        assert!(!b2.diverged);
        assert!(b2.steady.position_rmse() < 0.005, "{:?}", b2.steady);
        // Paper, Fig. 3: without disturbance the comparison scheme follows the curve better.
        assert!(
            b2.overall.position_rmse() < proposed.overall.position_rmse(),
            "B2 {:?} vs proposed {:?}",
            b2.overall,
            proposed.overall
        );
    }

    #[test]
    fn sub_predictors_designed_for_half_a_second_lose_the_trajectory_at_one_second() {
        // Paper, Fig. 4. A sub-predictor chain fixed at its τ = 0.5 s design (one stage, gain
        // 3 1/s: K_i h = 1.5 < π/2) tracks at 0.5 s; at 1 s the same stage bridges h = 1 s,
        // K_i h = 3 > π/2, and the loop diverges. The proposed scheme tracks both.
        let base = scenario("paper-simulation");
        let fixed = |tau: f64| {
            let mut s = with(&base, ControllerKind::SubPredictors, tau);
            s.controller.stages = Some(1);
            s.controller.stage_gain = Some(AxisGain::Uniform(3.0));
            run_metrics_only(&s).unwrap()
        };
        let at_half = fixed(0.5);
        assert!(!at_half.diverged && at_half.steady.position_rmse() < 0.005);
        let at_one = fixed(1.0);
        assert!(at_one.diverged, "{at_one:?}");
        assert!(steady_position(&with(&base, ControllerKind::Proposed, 1.0)) < 0.005);
        // With the automatic design (stages of at most 0.1 s: m = 10 at 1 s) the chain still
        // tracks at 1 s in this noise- and disturbance-free simulation.
        assert!(steady_position(&with(&base, ControllerKind::SubPredictors, 1.0)) < 0.005);
    }

    #[test]
    fn under_a_persistent_disturbance_the_proposed_scheme_beats_the_baselines() {
        let base = scenario("paper-experiment-disturbed");
        let proposed = steady_position(&with(&base, ControllerKind::Proposed, 0.1));
        let b0 = steady_position(&with(&base, ControllerKind::NoPrediction, 0.1));
        let b1 = steady_position(&with(&base, ControllerKind::StatePredictor, 0.1));
        let b2 = steady_position(&with(&base, ControllerKind::SubPredictors, 0.1));
        assert!(b0 > 4.0 * proposed, "B0 {b0} vs proposed {proposed}");
        // B1 and B2 have no disturbance estimate: a steady error of the disturbance's size.
        assert!(b1 > 10.0 * proposed, "B1 {b1} vs proposed {proposed}");
        assert!(b2 > 10.0 * proposed, "B2 {b2} vs proposed {proposed}");
        // The same with a pure slow sinusoid and nothing else (no noise, no jitter).
        let mut clean = with(&scenario("paper-experiment"), ControllerKind::Proposed, 0.2);
        clean.disturbance = Disturbance::preset("sinusoid", None).unwrap();
        let proposed = steady_position(&clean);
        clean.controller.kind = ControllerKind::NoPrediction;
        let b0 = steady_position(&clean);
        assert!(b0 > 4.0 * proposed, "B0 {b0} vs proposed {proposed}");
    }
}
