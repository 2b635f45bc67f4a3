//! The scenario as the board receives it, in one place: a validated [`Scenario`] becomes the
//! `SetConfig` body ([`BoardConfig`]), the `StartTrajectory` trajectory ([`TrajectoryKind`])
//! and the initial estimate, with the same values the simulator uses for the same scenario.
//! The Python session sends exactly this (`_native.board_setup`); it holds no mapping of its
//! own.
//!
//! | scenario | wire |
//! |---|---|
//! | `controller.delay` / `run.sample_time` | `delay_samples` = [`Scenario::delay_samples`] (the simulator's rounding; validation demands a whole number) |
//! | `controller.kind` | `controller` ([`controller_code`]) |
//! | `controller.stages` (absent: [`Scenario::sub_predictor_stages`], the simulator's choice) | `predictor_stages` (sub-predictors; else 0) |
//! | `controller.stage_gain` (absent: the core's `DEFAULT_STAGE_GAIN`) | `stage_gain` (per axis) |
//! | `controller.tracking_gain` | `tracking_gain` (per axis) |
//! | `observer.*` | `extended_states`, `discretization`, `damping`, `natural_frequency`, `extra_pole` |
//! | `limits.max_vx`, `max_vy`, `max_w` (absent: [`UNLIMITED_ON_WIRE`]) | same names |
//! | `limits.max_wheel_speed` (absent: 0 = none) | `max_wheel_speed` |
//! | `robot.wheel_radius`, `base_radius`, `delta` | `wheel_radius`, `base_radius`, `wheel_angle` |
//! | `reference` | paper curves by name, `constant`, every other kind as its Lissajous parameters |
//! | `estimator.initial_estimate` (absent: none, the observer starts at the first valid measurement, as in the simulator) | `initial_estimate` |
//! | `[predictor]` (`mode = auto` resolved by the core's rule, [`Scenario::predictor_settings`]) | `predictor` (terms and filter bandwidths per axis) |
//! | `controller.error_prediction` | `error_prediction` |
//! | `controller.command_filter` (0 = none) | `command_filter` |
//! | `[start]` (`reference = blend` and its limits) | `blend_start` |
//! | `[controller.delay_estimation]` `initial` (absent: `controller.delay`), `min`, `max`, `window`, `max_rate`, `min_confidence`, `probe_amplitude` | `delay_estimation` (the simulator's `DelayEstimationConfig::to_core`) |
//!
//! The wheel-speed loop gains and the telemetry divider are the board's, not the scenario's:
//! [`BoardLinkSettings`]. One setting is the simulator's alone and refused, naming the field
//! ([`host_only_settings`]): `controller.delay_estimation.oracle` (the simulator tells its
//! controller the plant's true delay; nobody tells the board).

use omniadrc_core::controller::{ConfigError, BOARD_DELAY_CAPACITY};
use omniadrc_core::protocol::{
    controller_code, discretization_code, AckReason, BoardConfig, TrajectoryKind,
};
use omniadrc_core::wire_config::{BoardSettings, WireConfigError};

use crate::error::SimError;
use crate::scenario::{ControllerKind, DiscretizationConfig, ReferenceConfig, Scenario};

/// The settings of a scenario that the board cannot run, as `(field, "field = value (hint)")`;
/// empty if none. Only the delay-estimation oracle is left: the simulator tells its controller
/// the plant's true delay, and nobody can tell the board.
pub fn host_only_settings(scenario: &Scenario) -> Vec<(&'static str, String)> {
    let mut found = Vec::new();
    if scenario
        .controller
        .delay_estimation
        .is_some_and(|e| e.oracle)
    {
        found.push((
            "controller.delay_estimation.oracle",
            "controller.delay_estimation.oracle = true (simulation only: the board is not told \
             the plant's delay; drop it to estimate)"
                .to_string(),
        ));
    }
    found
}

/// An error naming the first of the [`host_only_settings`] and listing them all, if the
/// scenario has any: what neither the board nor a controller outside the simulator can run.
pub fn refuse_host_only_settings(scenario: &Scenario) -> Result<(), SimError> {
    let host_only = host_only_settings(scenario);
    match host_only.first() {
        None => Ok(()),
        Some((field, _)) => {
            let texts: Vec<&str> = host_only.iter().map(|(_, t)| t.as_str()).collect();
            Err(SimError::invalid(
                *field,
                format!("simulation-only settings: {}", texts.join("; ")),
            ))
        }
    }
}

/// What an absent box limit (`limits.max_vx`, `max_vy`, `max_w`) is sent as: a bound no
/// command reaches (m/s, rad/s). The wire field must be finite and positive.
pub const UNLIMITED_ON_WIRE: f32 = 1.0e9;

/// The board's own settings that a scenario does not hold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardLinkSettings {
    /// Wheel-speed loop proportional gain (duty per rad/s; 0 with `speed_ki = 0`: open loop).
    pub speed_kp: f32,
    /// Wheel-speed loop integral gain (duty per rad).
    pub speed_ki: f32,
    /// Wheel-speed feed-forward (duty per rad/s).
    pub speed_ff: f32,
    /// Telemetry every n-th step (≥ 1).
    pub telemetry_divider: u8,
}

impl Default for BoardLinkSettings {
    /// Open-loop wheels with feed-forward 0.1, telemetry every step.
    fn default() -> Self {
        Self {
            speed_kp: 0.0,
            speed_ki: 0.0,
            speed_ff: 0.1,
            telemetry_divider: 1,
        }
    }
}

/// A scenario as the board's messages carry it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardSetup {
    /// The `SetConfig` body.
    pub config: BoardConfig,
    /// The `StartTrajectory` trajectory.
    pub trajectory: TrajectoryKind,
    /// The `StartTrajectory` initial estimate `ξ̂(0)` (m, m, rad), `None`: the first measured
    /// pose.
    pub initial_estimate: Option<[f32; 3]>,
}

/// The board's configuration, trajectory and initial estimate for `scenario` (validated here;
/// errors name the scenario field). See the module table.
pub fn board_setup(scenario: &Scenario, link: &BoardLinkSettings) -> Result<BoardSetup, SimError> {
    scenario.validate()?;
    refuse_host_only_settings(scenario)?;
    let s = scenario;
    let c = &s.controller;
    let delay_samples = u16::try_from(s.delay_samples()).map_err(|_| {
        SimError::invalid(
            "controller.delay",
            format!(
                "{} s is more samples than the wire carries (65535)",
                c.delay
            ),
        )
    })?;
    let (controller, predictor_stages) = match c.kind {
        ControllerKind::Proposed => (controller_code::PREDICTIVE_ADRC, 0),
        ControllerKind::NoPrediction => (controller_code::ADRC_NO_PREDICTION, 0),
        ControllerKind::StatePredictor => (controller_code::STATE_PREDICTOR, 0),
        ControllerKind::SubPredictors => {
            let stages = s.sub_predictor_stages();
            let stages = u8::try_from(stages).map_err(|_| {
                SimError::invalid(
                    "controller.stages",
                    format!("{stages} does not fit the wire"),
                )
            })?;
            (controller_code::SUB_PREDICTOR, stages)
        }
    };
    let o = &s.observer;
    let limit = |v: Option<f64>| v.map_or(UNLIMITED_ON_WIRE, |x| x as f32);
    let config = BoardConfig {
        delay_samples,
        extended_states: o.order as u8,
        discretization: match o.discretization {
            DiscretizationConfig::Exact => discretization_code::EXACT,
            DiscretizationConfig::Euler => discretization_code::EULER,
        },
        controller,
        predictor_stages,
        sample_time: s.run.sample_time as f32,
        damping: o.damping as f32,
        natural_frequency: o.natural_frequency as f32,
        extra_pole: o.extra_pole as f32,
        tracking_gain: c.tracking_gain.per_axis().map(|k| k as f32),
        max_vx: limit(s.limits.max_vx),
        max_vy: limit(s.limits.max_vy),
        max_w: limit(s.limits.max_w),
        max_wheel_speed: s.limits.max_wheel_speed.map_or(0.0, |x| x as f32),
        wheel_radius: s.robot.wheel_radius as f32,
        base_radius: s.robot.base_radius as f32,
        wheel_angle: s.robot.delta as f32,
        speed_kp: link.speed_kp,
        speed_ki: link.speed_ki,
        speed_ff: link.speed_ff,
        telemetry_divider: link.telemetry_divider,
        delay_estimation: c.delay_estimation.map(|e| e.to_core(c.delay)),
        stage_gain: c.stage_gain().map(|k| k as f32),
        // `auto` resolved here by the core's rule, as the simulator does.
        predictor: s.predictor_settings()?,
        error_prediction: c.error_prediction.into(),
        blend_start: s.start.to_core().blend_limits(),
        command_filter: c.command_filter as f32,
    };
    // The board's own check (its supervisor runs the same before it acknowledges): what it
    // would refuse with a bare `invalid configuration` is refused here, naming the field.
    if let Err(e) = BoardSettings::from_wire::<BOARD_DELAY_CAPACITY>(&config) {
        let why = match e {
            WireConfigError::Rejected(AckReason::DelayTooLong) => {
                let ts = f64::from(config.sample_time);
                format!(
                    "a delay of {} samples ({:.3} s) is longer than the board's delay line \
                     holds ({BOARD_DELAY_CAPACITY} samples, {:.3} s)",
                    config.delay_samples,
                    f64::from(config.delay_samples) * ts,
                    BOARD_DELAY_CAPACITY as f64 * ts
                )
            }
            _ => format!("the board cannot run it: {e}"),
        };
        return Err(SimError::invalid(board_field(&e), why));
    }
    let trajectory = match s.reference {
        ReferenceConfig::PaperExperiment => TrajectoryKind::PaperExperiment,
        ReferenceConfig::PaperSimulation => TrajectoryKind::PaperSimulation,
        _ => TrajectoryKind::from(&s.reference.to_reference()),
    };
    // The simulator's rule (`Scenario::initial_estimate`): the scenario's estimate, else the
    // first valid measurement (not the plant's true initial pose, which no sensor gives).
    let initial_estimate = s.initial_estimate().map(|e| e.map(|v| v as f32));
    Ok(BoardSetup {
        config,
        trajectory,
        initial_estimate,
    })
}

/// The scenario field behind a refusal of the board's configuration check.
fn board_field(e: &WireConfigError) -> &'static str {
    match e {
        WireConfigError::Rejected(AckReason::DelayTooLong) => "controller.delay",
        WireConfigError::Observer(_) | WireConfigError::UnknownDiscretization(_) => "observer",
        WireConfigError::Kinematics(_) => "robot",
        WireConfigError::Controller(
            ConfigError::Estimation(_) | ConfigError::EstimationUnsupported(_),
        ) => "controller.delay_estimation",
        WireConfigError::Controller(ConfigError::Predictor(_)) => "predictor",
        _ => "controller",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use omniadrc_core::protocol::HeadingSpec;
    use omniadrc_core::wire_config::BoardSettings;

    fn scenario(text: &str) -> Scenario {
        Scenario::from_toml_str(text).unwrap()
    }

    #[test]
    fn paper_experiment_maps_field_by_field() {
        let s = Scenario::builtin("paper-experiment")
            .unwrap()
            .with_delay(0.2)
            .unwrap();
        let link = BoardLinkSettings {
            telemetry_divider: 3,
            ..BoardLinkSettings::default()
        };
        let b = board_setup(&s, &link).unwrap();
        let c = b.config;
        assert_eq!(c.delay_samples, 40);
        assert_eq!((c.extended_states, c.predictor_stages), (5, 0));
        assert_eq!(c.controller, controller_code::PREDICTIVE_ADRC);
        assert_eq!(c.discretization, discretization_code::EXACT);
        assert_eq!((c.sample_time, c.damping), (0.005, 1.0));
        assert_eq!((c.natural_frequency, c.extra_pole), (2.0, 20.0));
        assert_eq!(
            c.tracking_gain,
            s.controller.tracking_gain.per_axis().map(|k| k as f32)
        );
        assert_eq!((c.max_vx, c.max_vy, c.max_w), (0.4, 0.4, 3.5));
        assert_eq!(c.max_wheel_speed, 0.0);
        assert_eq!((c.wheel_radius, c.base_radius), (0.03, 0.15));
        assert_eq!(c.wheel_angle, core::f64::consts::FRAC_PI_6 as f32);
        assert_eq!((c.speed_ff, c.telemetry_divider), (0.1, 3));
        assert_eq!(b.trajectory, TrajectoryKind::PaperExperiment);
        assert_eq!(b.initial_estimate, Some([0.5, 0.0, 0.0]));
        // The board accepts it, and its controller is the simulator's configuration.
        let settings = BoardSettings::from_wire::<256>(&c).unwrap();
        let sim = crate::runner::controller_config(&s).unwrap();
        assert_eq!(settings.controller.observer, sim.observer);
        assert_eq!(settings.controller.delay_samples, sim.delay_samples);
    }

    #[test]
    fn sub_predictor_stages_are_the_simulators_and_the_stage_gain_is_not_dropped() {
        let s = scenario("[controller]\nkind = \"sub-predictors\"\ndelay = 0.5\n");
        let b = board_setup(&s, &BoardLinkSettings::default()).unwrap();
        assert_eq!(b.config.controller, controller_code::SUB_PREDICTOR);
        assert_eq!(
            usize::from(b.config.predictor_stages),
            s.sub_predictor_stages()
        );
        assert_eq!(b.config.predictor_stages, 5);
        assert_eq!(b.config.stage_gain, [3.0; 3], "the core's default");
        let s = scenario(
            "[controller]\nkind = \"sub-predictors\"\ndelay = 0.5\nstage_gain = [2.0, 2.5, 4.0]\n",
        );
        let b = board_setup(&s, &BoardLinkSettings::default()).unwrap();
        assert_eq!(b.config.stage_gain, [2.0, 2.5, 4.0]);
        // The board builds its sub-predictors with that gain.
        let settings = BoardSettings::from_wire::<256>(&b.config).unwrap();
        assert_eq!(settings.stage_gain, [2.0, 2.5, 4.0]);
    }

    #[test]
    fn references_limits_and_estimates() {
        let s = scenario(
            "[predictor]\nmode = \"taylor\"\n[reference]\nkind = \"figure-eight\"\namplitudes = [0.5, 0.25]\n\
             angular_frequency = 0.3\nheading = \"tangent\"\n\
             [limits]\nmax_vx = 0.3\nmax_wheel_speed = 20.0\n\
             [estimator]\ninitial_estimate = [0.1, 0.2, 0.3]\n",
        );
        let b = board_setup(&s, &BoardLinkSettings::default()).unwrap();
        let TrajectoryKind::Lissajous(l) = b.trajectory else {
            panic!("{:?}", b.trajectory)
        };
        assert_eq!((l.ax, l.ay, l.wx, l.wy), (0.5, 0.25, 0.3, 0.6));
        assert_eq!(l.heading, HeadingSpec::Tangent);
        assert_eq!((b.config.max_vx, b.config.max_vy), (0.3, UNLIMITED_ON_WIRE));
        assert_eq!(b.config.max_wheel_speed, 20.0);
        assert_eq!(b.initial_estimate, Some([0.1, 0.2, 0.3]));
        let s = scenario("[predictor]\nmode = \"taylor\"\n[reference]\nkind = \"constant\"\npose = [1.0, 2.0, 0.5]\n");
        let b = board_setup(&s, &BoardLinkSettings::default()).unwrap();
        assert_eq!(
            b.trajectory,
            TrajectoryKind::Constant {
                x: 1.0,
                y: 2.0,
                psi: 0.5
            }
        );
        assert_eq!(b.initial_estimate, None);
    }

    #[test]
    fn delay_estimation_is_sent_and_the_oracle_refused() {
        let text = "[predictor]\nmode = \"taylor\"\n[controller]\ndelay = 0.25\n\
                    [controller.delay_estimation]\nmax = 1.0\nwindow = 2.0\n";
        let s = scenario(text);
        let b = board_setup(&s, &BoardLinkSettings::default()).unwrap();
        let e = b.config.delay_estimation.unwrap();
        assert_eq!((e.initial, e.min, e.max, e.window), (0.25, 0.05, 1.0, 2.0));
        // The board's controller gets the simulator's settings.
        let settings = BoardSettings::from_wire::<256>(&b.config).unwrap();
        let sim = crate::runner::controller_config(&s).unwrap();
        assert_eq!(settings.controller.delay_estimation, sim.delay_estimation);
        let s = scenario(&format!("{text}oracle = true\n"));
        let e = board_setup(&s, &BoardLinkSettings::default()).unwrap_err();
        assert_eq!(e.field(), Some("controller.delay_estimation.oracle"));
        assert!(e.to_string().contains("simulation only"), "{e}");
        // A bound beyond the board's delay line (255 samples, 1.275 s at 200 Hz) is refused
        // here, naming the field, not left to the board's bare acknowledgement.
        let s = scenario(&text.replace("max = 1.0", "max = 1.5"));
        let e = board_setup(&s, &BoardLinkSettings::default()).unwrap_err();
        assert_eq!(e.field(), Some("controller.delay_estimation"), "{e}");
        assert!(e.to_string().contains("1.275"), "{e}");
        // So is a fixed delay beyond it.
        let s = scenario("[predictor]\nmode = \"taylor\"\n[controller]\ndelay = 1.5\n");
        let e = board_setup(&s, &BoardLinkSettings::default()).unwrap_err();
        assert_eq!(e.field(), Some("controller.delay"), "{e}");
        assert!(
            e.to_string()
                .contains("300 samples (1.500 s) is longer than the board's delay line holds (256 samples, 1.280 s)"),
            "{e}"
        );
        // Without the table: none on the wire.
        let s = scenario("[predictor]\nmode = \"taylor\"\n");
        let b = board_setup(&s, &BoardLinkSettings::default()).unwrap();
        assert_eq!(b.config.delay_estimation, None);
    }

    #[test]
    fn the_predictor_the_start_and_the_error_prediction_are_the_simulators() {
        // lab-disturbed: automatic predictor, blended start.
        let s = Scenario::builtin("lab-disturbed").unwrap();
        let b = board_setup(&s, &BoardLinkSettings::default()).unwrap();
        let sim = crate::runner::controller_config(&s).unwrap();
        assert_eq!(b.config.predictor, sim.predictor);
        assert_eq!(b.config.blend_start, sim.reference_start.blend_limits());
        assert!(b.config.blend_start.is_some());
        // The observer starts at the first measurement, as the simulator's does: the plant's
        // true initial pose (which lab-disturbed gives) is not an estimate.
        assert!(s.plant.initial_pose.is_some());
        assert_eq!(b.initial_estimate, None);
        assert_ne!(
            b.config.predictor,
            omniadrc_core::predictor::PredictorSettings::taylor(),
            "auto is resolved, not dropped"
        );
        // The board's controller configuration is the simulator's, field for field.
        let settings = BoardSettings::from_wire::<256>(&b.config).unwrap();
        assert_eq!(settings.controller.predictor, sim.predictor);
        assert_eq!(settings.controller.reference_start, sim.reference_start);
        assert_eq!(settings.controller.error_prediction, sim.error_prediction);
        assert_eq!(settings.controller.command_filter, sim.command_filter);
        let filtered = scenario("[controller]\ndelay = 0.2\ncommand_filter = 40.0\n");
        let b = board_setup(&filtered, &BoardLinkSettings::default()).unwrap();
        assert_eq!(b.config.command_filter, 40.0);
        let settings = BoardSettings::from_wire::<256>(&b.config).unwrap();
        assert_eq!(settings.controller.command_filter, 40.0);
        let s = scenario("[controller]\ndelay = 0.2\nerror_prediction = \"in-flight\"\n");
        let b = board_setup(&s, &BoardLinkSettings::default()).unwrap();
        assert_eq!(
            b.config.error_prediction,
            omniadrc_core::controller::ErrorPrediction::InFlight
        );
    }
}
