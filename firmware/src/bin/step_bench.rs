//! Step-cost benchmark image for the emulator: drives the real firmware state machine
//! ([`App`], the same code as the `omniadrc` image) with protocol frames built on the chip
//! (SetConfig, a pose, Arm, StartTrajectory, then poses), and reports the `step_cost` of the
//! control steps: instructions per step when QEMU runs with `-icount shift=0`
//! (`scripts/firmware.sh bench`). The configuration is the paper's experiment (τ = 0.2 s,
//! exact discretisation) with p = 3 and p = 5; the poses follow the reference, so the cost is
//! that of a tracking robot. Every frame is signed (the board holds a key, as it must to arm).
//! Prints `fw_instructions_per_step_p3: N`, `fw_instructions_per_step_p5: N`,
//! `fw_instructions_per_step: N` (p = 5, the mean) and the largest step, then
//! `fw_verify_instructions_per_frame: N`: the mean cost of the link authentication of one
//! signed pose frame on the board (`BoardAuth::verify`: SipHash-2-4 tag and counter check, the
//! supervisor's call for every frame). Then the online delay estimator
//! (`docs/delay-estimation.md`): the whole supervisor step again at p = 5 with
//! `delay_estimation` in the `SetConfig` (bank of 48 candidates, probing on, guess 0.2 s),
//! `fw_instructions_per_step_with_estimator: N` (mean) and `…_max: N`; and, measured directly
//! on the core on the same poses, `fw_estimating_controller_instructions_per_step: N` (the
//! controller's step alone, without the supervisor) and `fw_estimator_instructions_per_step: N`
//! (the estimator's update alone). Then it exits QEMU with 0.
#![no_std]
#![no_main]

use core::fmt::Write;

use cortex_m_rt::entry;
use omniadrc_core::angle::BodyVelocity;
use omniadrc_core::controller::{
    ControllerConfig, ErrorPrediction, PredictiveAdrc, TrackingController, BOARD_DELAY_CAPACITY,
};
use omniadrc_core::delay_estimator::{DelayEstimationSettings, DelayEstimator, DELAY_CANDIDATES};
use omniadrc_core::delay_line::DelayLine;
use omniadrc_core::protocol::{
    controller_code, discretization_code, encode_host_payload_signed, encode_host_signed,
    BoardAuth, BoardConfig, Frame, HostAuth, HostMessage, LinkKey, PoseSample, TrajectoryKind,
    MAX_FRAME, MAX_PAYLOAD,
};
use omniadrc_core::reference::Reference;
use omniadrc_core::supervisor::Clock;
use omniadrc_firmware::app::Supervisor as App;
use omniadrc_firmware::board::{semihosting, ActiveBoard, Board, StaticSlot};

/// The benchmark's link key (the emulator's key sector is not programmed here).
const KEY: [u8; 32] = [0xB7; 32];
/// Signed pose frames whose verification is measured.
const VERIFY_FRAMES: u32 = 1_000;

/// Control steps measured per configuration (after the warm-up).
const STEPS: u32 = 2_000;
/// Steps run before measuring (the delay line fills, the observer settles).
const WARM_UP: u32 = 200;
/// Sample time, s.
const TS: f32 = 0.005;

static APP_P3: StaticSlot<App> = StaticSlot::new();
static APP_P5: StaticSlot<App> = StaticSlot::new();
static ESTIMATING: StaticSlot<PredictiveAdrc<BOARD_DELAY_CAPACITY>> = StaticSlot::new();
static ESTIMATOR: StaticSlot<DelayEstimator<DELAY_CANDIDATES, BOARD_DELAY_CAPACITY>> =
    StaticSlot::new();
static LINE: StaticSlot<DelayLine<BodyVelocity, BOARD_DELAY_CAPACITY>> = StaticSlot::new();

/// The p = 5 controller with online delay estimation, stepped on the reference poses
/// directly: (mean cost of the controller's step, mean cost of the estimator's update alone).
fn run_estimating(board: &mut ActiveBoard) -> (u32, u32) {
    let reference = Reference::paper_experiment();
    let mut config = match ControllerConfig::try_from(&self::config(5)) {
        Ok(c) => c,
        Err(_) => ActiveBoard::exit(2),
    };
    let settings = estimation();
    config.delay_estimation = Some(settings);
    let controller = match PredictiveAdrc::<BOARD_DELAY_CAPACITY>::new(&config, reference) {
        Ok(c) => ESTIMATING.put(c),
        Err(_) => ActiveBoard::exit(3),
    };
    controller.reset(&reference.sample(0.0).pose);
    let estimator = match DelayEstimator::<DELAY_CANDIDATES, BOARD_DELAY_CAPACITY>::new(
        &settings,
        TS,
        BOARD_DELAY_CAPACITY,
    ) {
        Ok(e) => ESTIMATOR.put(e),
        Err(_) => ActiveBoard::exit(4),
    };
    let line = LINE.put(DelayLine::new(BodyVelocity::zeros()));
    let (mut step_sum, mut est_sum) = (0u64, 0u64);
    for k in 0..WARM_UP + STEPS {
        let t = k as f32 * TS;
        let mut pose = reference.sample(t).pose;
        pose.x += 0.002;
        pose.y -= 0.001;
        let t0 = board.ticks();
        let out = controller.step(t, Some(&pose));
        let t1 = board.ticks();
        estimator.update(Some(&pose), line);
        let t2 = board.ticks();
        line.push(out.command);
        if k >= WARM_UP {
            step_sum += u64::from(ActiveBoard::step_cost(t1 - t0));
            est_sum += u64::from(ActiveBoard::step_cost(t2 - t1));
        }
    }
    (
        (step_sum / u64::from(STEPS)) as u32,
        (est_sum / u64::from(STEPS)) as u32,
    )
}

/// The wire configuration's delay estimation of the benchmark (guess = the true 0.2 s).
fn estimation() -> DelayEstimationSettings {
    DelayEstimationSettings::new(0.2, 0.05, 1.2)
}

fn config(p: u8) -> BoardConfig {
    let (damping, wn, pd) = if p == 3 {
        (1.5, 5.0, 130.0)
    } else {
        (1.0, 2.0, 20.0)
    };
    BoardConfig {
        delay_samples: 40,
        extended_states: p,
        discretization: discretization_code::EXACT,
        controller: controller_code::PREDICTIVE_ADRC,
        predictor_stages: 0,
        sample_time: TS,
        damping,
        natural_frequency: wn,
        extra_pole: pd,
        tracking_gain: [1.5; 3],
        max_vx: 0.4,
        max_vy: 0.4,
        max_w: 3.5,
        max_wheel_speed: 0.0,
        wheel_radius: 0.05,
        base_radius: 0.15,
        wheel_angle: core::f32::consts::FRAC_PI_6,
        speed_kp: 0.0,
        speed_ki: 0.0,
        speed_ff: 0.05,
        telemetry_divider: 1,
        delay_estimation: None,
        stage_gain: omniadrc_core::controller::DEFAULT_STAGE_GAIN,
        predictor: omniadrc_core::predictor::PredictorSettings::taylor(),
        error_prediction: omniadrc_core::controller::ErrorPrediction::Exponential,
        blend_start: None,
        command_filter: 0.0,
    }
}

fn feed(app: &mut App, board: &mut ActiveBoard, host: &mut HostAuth, message: &HostMessage) {
    let mut frame = [0u8; MAX_FRAME];
    if let Ok(n) = encode_host_signed(message, host, &mut frame) {
        for &b in &frame[..n] {
            app.receive(board, b);
        }
    }
}

/// The error prediction of a benchmarked configuration.
#[derive(Clone, Copy)]
enum Prediction {
    /// `e^(−Kτ) ε(t)`, the paper's (the default).
    Exponential,
    /// Over the commands in flight (`ErrorPrediction::InFlight`: one sine/cosine pair per
    /// delay sample).
    InFlight,
}

/// Runs one configuration (`config(p)`, with `estimating` its delay estimation, and
/// `prediction` its error prediction); (mean, max) step cost over the measured steps.
fn run(
    app: &mut App,
    board: &mut ActiveBoard,
    p: u8,
    estimating: bool,
    prediction: Prediction,
) -> (u32, u32) {
    let reference = Reference::paper_experiment();
    let mut seq = 0u32;
    let pose = |seq: &mut u32, k: u32| {
        *seq += 1;
        let r = reference.sample(k as f32 * TS).pose;
        HostMessage::Pose(PoseSample {
            seq: *seq,
            host_time_us: u64::from(k) * 5_000,
            x: r.x + 0.002,
            y: r.y - 0.001,
            psi: r.z,
            valid: true,
        })
    };
    // A session on the host's (virtual) time: the poses below are stamped 5 ms apart and fed
    // as fast as the chip takes them.
    let mut host = HostAuth::new(&KEY);
    let host_nonce = u64::from(p)
        + 1
        + u64::from(estimating) * 16
        + u64::from(matches!(prediction, Prediction::InFlight)) * 32;
    feed(
        app,
        board,
        &mut host,
        &HostMessage::Hello {
            host_nonce,
            virtual_time: true,
        },
    );
    // The board's reply is not read here: the host takes the session key it names.
    let st = app.status();
    host.set_session(host_nonce, st.boot_nonce, st.sessions);
    let host = &mut host;
    feed(
        app,
        board,
        host,
        &HostMessage::SetConfig {
            cmd_seq: 1,
            config: BoardConfig {
                delay_estimation: estimating.then(estimation),
                error_prediction: match prediction {
                    Prediction::Exponential => ErrorPrediction::Exponential,
                    Prediction::InFlight => ErrorPrediction::InFlight,
                },
                ..config(p)
            },
        },
    );
    let first = pose(&mut seq, 0);
    feed(app, board, host, &first);
    feed(app, board, host, &HostMessage::Arm { cmd_seq: 2 });
    feed(
        app,
        board,
        host,
        &HostMessage::StartTrajectory {
            cmd_seq: 3,
            kind: TrajectoryKind::PaperExperiment,
            start_time_us: 0,
            initial_estimate: Some([0.5, 0.0, 0.0]),
        },
    );
    let (mut sum, mut max) = (0u64, 0u32);
    for k in 1..=WARM_UP + STEPS {
        let m = pose(&mut seq, k);
        feed(app, board, host, &m);
        let status = app.status();
        if !status.running {
            let _ = writeln!(
                semihosting::Console,
                "step_bench: p = {p} not running at k = {k}"
            );
            ActiveBoard::exit(1);
        }
        if k > WARM_UP {
            sum += u64::from(status.last_step_cost);
            max = max.max(status.last_step_cost);
        }
    }
    // Leave the board disarmed (trajectory stopped), so that it can take another session.
    feed(app, board, host, &HostMessage::Disarm { cmd_seq: 4 });
    if app.status().running {
        let _ = writeln!(semihosting::Console, "step_bench: p = {p} did not disarm");
        ActiveBoard::exit(1);
    }
    ((sum / u64::from(STEPS)) as u32, max)
}

/// Mean cost of `BoardAuth::verify` over signed pose frames (instructions under -icount).
fn verify_cost(board: &ActiveBoard) -> u32 {
    let mut verifier = BoardAuth::new(LinkKey::Key(KEY));
    verifier.open_session(7, 8, 1);
    let mut host = HostAuth::new(&KEY);
    host.set_session(7, 8, 1);
    let mut ticks = 0u64;
    for seq in 1..=VERIFY_FRAMES {
        let m = HostMessage::Pose(PoseSample {
            seq,
            host_time_us: u64::from(seq) * 5_000,
            x: 0.5,
            y: -0.25,
            psi: 1.0,
            valid: true,
        });
        let mut payload = [0u8; MAX_PAYLOAD];
        let Ok(n) = encode_host_payload_signed(&m, &mut host, &mut payload) else {
            ActiveBoard::exit(1)
        };
        let Ok(frame) = Frame::verify(&payload[..n]) else {
            ActiveBoard::exit(1)
        };
        let before = board.ticks();
        let verdict = verifier.verify(core::hint::black_box(&frame));
        ticks += board.ticks().saturating_sub(before);
        if verdict.is_err() {
            let _ = writeln!(semihosting::Console, "step_bench: frame {seq} refused");
            ActiveBoard::exit(1);
        }
    }
    ActiveBoard::step_cost(ticks / u64::from(VERIFY_FRAMES))
}

#[entry]
fn main() -> ! {
    let mut board = ActiveBoard::init();
    let mut out = semihosting::Console;
    let _ = writeln!(
        out,
        "step_bench: {} steps per configuration, paper experiment, tau = 0.2 s (run under -icount shift=0)",
        STEPS
    );
    let app3 = APP_P3.put(App::new());
    app3.start_with_key(&mut board, LinkKey::Key(KEY));
    let (mean3, max3) = run(app3, &mut board, 3, false, Prediction::Exponential);
    let app5 = APP_P5.put(App::new());
    app5.start_with_key(&mut board, LinkKey::Key(KEY));
    let (mean5, max5) = run(app5, &mut board, 5, false, Prediction::Exponential);
    let _ = writeln!(out, "fw_instructions_per_step_p3: {mean3}");
    let _ = writeln!(out, "fw_instructions_per_step_p3_max: {max3}");
    let _ = writeln!(out, "fw_instructions_per_step_p5: {mean5}");
    let _ = writeln!(out, "fw_instructions_per_step_p5_max: {max5}");
    let _ = writeln!(out, "fw_instructions_per_step: {mean5}");
    let verify = verify_cost(&board);
    let _ = writeln!(out, "fw_verify_instructions_per_frame: {verify}");
    // The p = 5 board again (disarmed after its run; a new session): the image keeps two
    // boards' RAM, and the stack its room.
    let (mean_est, max_est) = run(app5, &mut board, 5, true, Prediction::Exponential);
    let (controller_step, estimator) = run_estimating(&mut board);
    let _ = writeln!(
        out,
        "fw_estimating_controller_instructions_per_step: {controller_step}"
    );
    let _ = writeln!(out, "fw_estimator_instructions_per_step: {estimator}");
    let _ = writeln!(out, "fw_instructions_per_step_with_estimator: {mean_est}");
    let _ = writeln!(
        out,
        "fw_instructions_per_step_with_estimator_max: {max_est}"
    );
    // The p = 3 board again (disarmed after its run; a new session).
    let (mean_in_flight, max_in_flight) = run(app3, &mut board, 5, false, Prediction::InFlight);
    let _ = writeln!(out, "fw_instructions_per_step_in_flight: {mean_in_flight}");
    let _ = writeln!(
        out,
        "fw_instructions_per_step_in_flight_max: {max_in_flight}"
    );
    ActiveBoard::exit(0)
}
