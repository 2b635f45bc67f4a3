//! The board's supervisor: link frames in, one control step per pose, motors and telemetry
//! out, and the safety rules. It is the firmware's decision logic (arming, the safety rules,
//! the time grid, command de-duplication, telemetry), kept here so that it runs, and is
//! tested, on the host exactly as on the chip. The board reaches it through three narrow
//! traits ([`Clock`], [`MotorDriver`] with [`Motors`], [`LinkOut`]; [`BoardIo`] names the
//! three together); the firmware's main loop only moves bytes, feeds the watchdog and shows
//! [`Supervisor::leds`].
//!
//! # States
//!
//! ```text
//!   Disarmed ──Arm──▶ Armed (zero command) ──StartTrajectory──▶ Running ──Stop──▶ Armed
//!       ▲                 │                                        │
//!       └─ Disarm, or no valid pose for 150 ms (LINK_LOST_DISARMED) ┘
//! ```
//!
//! A board fault (clock set-up failed) refuses `Arm`. `Arm` also needs a configuration and a
//! valid pose within the last 50 ms; it resets the pose gate. `StartTrajectory` needs the
//! board armed and not running; the trajectory's first step is the first measured pose with
//! `host_time_us ≥ start_time_us`, at t = 0. Each later pose runs step k at t = k·T_s, with
//! k = round((host_time_us − host_time_us of step 0) / T_s): the pose's own timestamp on the
//! sample grid, so a lost frame does not put the reference behind. A pose that rounds to a k
//! already run (jitter) takes the next k; the steps of lost frames in between are run first on
//! the observer's prediction (as occluded samples, at most [`MAX_CATCH_UP_STEPS`]), so the
//! observer and the delay line stay on the time grid.
//! `SetConfig` is refused while running. A repeated command (`cmd_seq` equal to the last one)
//! is answered with the same ack and not executed again.
//!
//! # One step per pose
//!
//! Every pose sample accepted by the core's [`PoseGate`] (strictly newer `seq`, finite,
//! within range; occluded samples run the step without a measurement) triggers one
//! [`TrackingController::step`] while running. Its `applied` command, U(t − τ) from the
//! controller's delay line (the imposed input delay lives there), goes through the core's
//! inverse kinematics and the wheel-speed loop to the motors. Then one telemetry frame
//! (every `telemetry_divider`-th accepted pose; idle poses are answered too, with zero
//! commands and the last measured pose as the estimate).
//!
//! # Safety
//!
//! Nothing moves unless armed and running. The rules, on the board's [`SafetyClock`] (SysTick
//! on the real board; on the emulator the host's clock, read from the pose and heartbeat
//! timestamps, with a 1 s silence backstop on QEMU's clock, [`HOST_SILENCE_BACKSTOP_US`]):
//!
//! - **link silence**: no pose frame accepted by the gate (measured or occluded) for 50 ms
//!   ([`ZERO_COMMAND_AFTER_US`]): zero command (`ZERO_COMMAND`);
//! - **occlusion**: occluded samples arriving on schedule are ridden through on the observer's
//!   prediction (the controller stepped with `None`) for up to 100 ms after the last measured
//!   pose ([`OCCLUSION_RIDE_THROUGH_US`]); longer: zero command;
//! - in both cases, 150 ms without a measured pose ([`DISARM_AFTER_US`]): motors disabled,
//!   trajectory stopped, disarmed (`LINK_LOST_DISARMED` until the next `Arm`). A pose that
//!   arrives after such a gap finds the board disarmed: the rule is applied at its arrival,
//!   before the pose counts as valid.
//!
//! The silence and disarm rules act [`RULE_LEAD_US`] (2 ms) before their limits, at 48 and
//! 148 ms, so that checking them once per millisecond still stops the board within the limit.
//!
//! When the board zeroes the command or disarms on its own it sends a **safety report**, a
//! [`Telemetry`] frame that answers no pose, marked by `SAFETY_REPORT` in its state flags:
//! `pose_seq` = the newest accepted pose, `step` = the last step run (0 when no trajectory
//! runs any more), `board_time_us` = now, zero commands and wheel speeds (what the motors
//! get), the state flags (`SAFETY_REPORT`, `ZERO_COMMAND` with `LINK_OK` clear; `ARMED` clear
//! and `LINK_LOST_DISARMED` on a disarm) and, in `step_cost` (no control step ran), the time
//! since the last measured pose on the safety clock, µs. When the event happens at a pose's
//! arrival (occlusion, or a pose after a gap), that pose's telemetry is the report (sent
//! whatever `telemetry_divider` says); it answers that pose, so it carries no
//! `SAFETY_REPORT` and its `step_cost` is the step's cost. Duplicate and older poses are
//! not used (`stale_poses`), non-finite or out-of-range ones neither (`rejected_poses`).
//!
//! A heartbeat is answered by a `HeartbeatEcho`. On [`SafetyClock::HostTime`] it is also the
//! host's time-only frame: its `host_time_us` moves the clock on, and the rules run (with any
//! report they cause) before the echo goes out.
//!
//! # Authentication
//!
//! Every CRC-verified frame passes the link authentication ([`BoardAuth`], see
//! [`protocol::auth`](crate::protocol::auth)) before it is decoded: a frame with a bad tag, a
//! replayed counter, or a session frame before any session is counted
//! (`unauthenticated_frames`) and dropped, never acted on nor answered; only a `Hello` that
//! fails is answered, refused as [`AckReason::Unauthenticated`]. An accepted `Hello` opens
//! the session key of its nonces. The key comes from [`BoardIo::link_key`] at
//! [`Supervisor::start`]: a board without one refuses `Arm` ([`AckReason::NoKey`]) unless it
//! was started insecure on purpose; the state flags say which (`KEYED`, `INSECURE`).
//!
//! # Main loop
//!
//! The firmware's main loop, per pass: hand each received byte to [`Supervisor::receive`]
//! (a bounded number per pass), call [`Supervisor::update`], then feed the independent
//! watchdog (only after the rules ran, so a loop that hangs before them is reset), show
//! [`Supervisor::leds`], and sleep until the next interrupt when nothing arrived.
//!
//! # Step cost
//!
//! SysTick ticks from just before `step` to the motor update, converted by
//! [`Clock::step_cost`] (cycles on the board, instructions on QEMU with `-icount shift=0`).

mod io;
#[cfg(test)]
mod tests;

pub use io::{
    clamp_duty, BoardFault, BoardIo, Clock, Leds, LinkErrors, LinkOut, MemoryMotors, MotorDriver,
    Motors, SafetyClock,
};

use crate::angle::Pose;
use crate::controller::{ControlOutput, TrackingController, BOARD_DELAY_CAPACITY};
use crate::protocol::auth::{BoardAuth, LinkKey};
use crate::protocol::{
    crc, encode_board, encode_host_payload, state_flags, AckReason, BoardConfig, BoardMessage,
    BoardStatus, HostMessage, LinkCounters, PayloadDecoder, PoseGate, PoseLimits, PoseSample,
    PoseUse, Rejection, SafetyEvent, SafetyEventKind, Telemetry, TrajectoryKind, MAX_FRAME,
    MAX_PAYLOAD,
};
use crate::reference::Reference;
use crate::wheel_speed::{WheelSpeedGains, WheelSpeedLoop};
use crate::wire_config::{AnyController, BoardSettings};

/// One of the core's four controllers with the board's delay-line capacity
/// ([`BOARD_DELAY_CAPACITY`] = 256 samples, 1.28 s at 200 Hz).
pub type BoardController = AnyController<BOARD_DELAY_CAPACITY>;

/// Checks and converts a received `SetConfig` for the board ([`BoardSettings::from_wire`]
/// with the board's capacity); the refusal reason is the one to acknowledge with.
pub fn settings_from_wire(config: &BoardConfig) -> Result<BoardSettings, AckReason> {
    BoardSettings::from_wire::<BOARD_DELAY_CAPACITY>(config).map_err(|e| e.ack_reason())
}

/// The reference of a `StartTrajectory` kind (the core's `From<&TrajectoryKind>`).
pub fn reference_of(kind: &TrajectoryKind) -> Reference {
    Reference::from(kind)
}

/// No pose frame (measured or occluded) for this long (µs of the safety clock): zero command.
/// Also the `LINK_OK` window (a measured pose within it) and `Arm`'s precondition.
pub const ZERO_COMMAND_AFTER_US: u64 = 50_000;
/// Occluded samples keep arriving: ridden through on the observer's prediction while the last
/// measured pose is at most this old (µs); older: zero command.
pub const OCCLUSION_RIDE_THROUGH_US: u64 = 100_000;
/// No measured pose for this long (µs): motors disabled, disarmed.
pub const DISARM_AFTER_US: u64 = 150_000;
/// The link rules act this much before their limits (µs): the main loop checks them at least
/// once per SysTick period (1 ms), so acting 2 ms early leaves 1 ms for a late wake-up (an
/// interrupt handler, QEMU's host timer) and the board is stopped *within* 50 / 150 ms.
pub const RULE_LEAD_US: u64 = 2_000;
/// [`SafetyClock::HostTime`] (the emulator) in a virtual-time session: a host that sent no
/// pose and no heartbeat for this long on QEMU's clock (µs) is taken as gone; the safety clock
/// then runs on QEMU's time from the newest frame, so the disarm rule fires at once. Long
/// against any stall of a loaded machine (a lockstep run must not depend on how fast anything
/// runs: stalls of over a second were seen with two busy loops beside the tests), yet an
/// emulated board whose lockstep host was killed still disarms.
pub const HOST_SILENCE_BACKSTOP_US: u64 = 10_000_000;
/// How much the pose latency (board clock at arrival − the pose's `host_time_us`) may grow
/// beyond the session's own latency, µs. Poses that queue up in a Bluetooth or ESP32 buffer
/// arrive late but in order; past this bound a pose is not taken as a measurement (counted in
/// `stale_poses`), so the board acts as on a lost link: zero command 50 ms after the last
/// timely pose, disarm at 150 ms. Not applied in a virtual-time session (its timestamps are
/// not real time).
pub const MAX_LATENCY_GROWTH_US: u64 = 50_000;
/// Clock drift between host and board that the latency bound tolerates, parts per million of
/// the time since the session's best latency (crystals are within ±50 ppm; 200 leaves room):
/// the reference latency creeps up by this much, so hours of drift never look like a backlog.
pub const LATENCY_DRIFT_PPM: u64 = 200;
/// Lost pose frames replaced by prediction steps before a step, at most.
pub const MAX_CATCH_UP_STEPS: u32 = 32;
/// Heartbeat LED half period (µs of the board clock).
const HEARTBEAT_HALF_PERIOD_US: u64 = 500_000;

/// Trajectory state.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Run {
    /// No trajectory.
    Idle,
    /// Started, waiting for the first measured pose at or after `start_time_us`.
    Waiting {
        start_time_us: u64,
        initial_estimate: Option<[f32; 3]>,
    },
    /// Running: `start_us` is the `host_time_us` of step 0, `next` the smallest k the next
    /// step may have (the number of steps run).
    Running { start_us: u64, next: u32 },
}

/// The board's state and decision logic (one instance, in static RAM on the chip).
pub struct Supervisor {
    decoder: PayloadDecoder,
    /// The link authentication (the board's key, the session key, the last counter); set by
    /// [`start`](Self::start), no key before.
    auth: Option<BoardAuth>,
    gate: PoseGate,
    settings: Option<BoardSettings>,
    controller: Option<BoardController>,
    run: Run,
    armed: bool,
    link_lost_disarmed: bool,
    fault: Option<BoardFault>,
    watchdog_reset: bool,
    wheels: WheelSpeedLoop,
    /// The last command: (`cmd_seq`, CRC-32 of its payload, the reason it was answered with).
    last_ack: Option<(u16, u32, AckReason)>,
    /// `host_nonce` of the current session.
    session: Option<u64>,
    /// [`SafetyClock::HostTime`]: the session's timestamps are a simulation's time (see
    /// [`SafetyClock`]).
    virtual_time: bool,
    /// This boot's nonce.
    boot_nonce: u64,
    /// Sessions opened since reset.
    sessions: u32,
    /// The last safety event since reset.
    last_safety: Option<SafetyEvent>,
    /// The session's best pose latency: (board µs − host µs at that pose, board µs then).
    best_latency: Option<(i128, u64)>,
    /// Board time (µs) of step 0 of the running trajectory (the controller's time bound).
    step0_board_us: Option<u64>,
    /// The safety clock's newest reading, µs.
    clock_us: u64,
    /// [`SafetyClock::HostTime`]: (the clock as the host last set it, board time of the frame
    /// that set it), for the silence backstop.
    anchor: Option<(u64, u64)>,
    /// [`SafetyClock::HostTime`]: `host_time_us` of the newest pose accepted by the gate.
    last_pose_host_us: Option<u64>,
    /// Safety clock at the last measured pose.
    last_valid_us: Option<u64>,
    /// Safety clock at the last pose accepted by the gate (measured or occluded).
    last_pose_us: Option<u64>,
    /// `seq` of the newest pose accepted by the gate.
    last_pose_seq: u32,
    /// The link rules force a zero command now (armed).
    zeroed: bool,
    /// A safety report is due (the board zeroed the command or disarmed on its own).
    report_due: bool,
    /// The last measured pose (reported as the estimate while idle).
    last_measured: [f32; 3],
    rejected_poses: u32,
    stale_poses: u32,
    accepted_poses: u32,
    /// Board time (µs) of the previous step (encoder speed interval).
    last_step_board_us: Option<u64>,
    /// `step_cost` of the last control step.
    last_step_cost: u32,
}

/// A snapshot of the application state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Status {
    /// Armed.
    pub armed: bool,
    /// A trajectory is running.
    pub running: bool,
    /// Steps run in the current trajectory.
    pub steps: u32,
    /// Cost of the last control step (see [`Clock::step_cost`]).
    pub last_step_cost: u32,
    /// This boot's nonce.
    pub boot_nonce: u64,
    /// Sessions opened since reset (the current one's index).
    pub sessions: u32,
}

impl Supervisor {
    /// A fresh state: disarmed, not configured.
    pub const fn new() -> Self {
        Supervisor {
            decoder: PayloadDecoder::new(),
            auth: None,
            gate: PoseGate::new(PoseLimits::DEFAULT),
            settings: None,
            controller: None,
            run: Run::Idle,
            armed: false,
            link_lost_disarmed: false,
            fault: None,
            watchdog_reset: false,
            wheels: WheelSpeedLoop::new(WheelSpeedGains::open_loop(0.0)),
            last_ack: None,
            session: None,
            virtual_time: false,
            boot_nonce: 0,
            sessions: 0,
            last_safety: None,
            best_latency: None,
            step0_board_us: None,
            clock_us: 0,
            anchor: None,
            last_pose_host_us: None,
            last_valid_us: None,
            last_pose_us: None,
            last_pose_seq: 0,
            zeroed: false,
            report_due: false,
            last_measured: [0.0; 3],
            rejected_poses: 0,
            stale_poses: 0,
            accepted_poses: 0,
            last_step_board_us: None,
            last_step_cost: 0,
        }
    }

    /// Takes the board's start-up state (fault, reset cause) and disables the motors.
    pub fn start<B: BoardIo>(&mut self, board: &mut B) {
        let key = board.link_key();
        self.start_with_key(board, key);
    }

    /// [`start`](Self::start) with a link key given by the caller instead of the board's
    /// (the on-chip benchmark, which has no key sector programmed).
    pub fn start_with_key<B: BoardIo>(&mut self, board: &mut B, key: LinkKey) {
        self.auth = Some(BoardAuth::new(key));
        self.fault = board.fault();
        self.watchdog_reset = board.reset_by_watchdog();
        self.boot_nonce = board.boot_nonce();
        board.motors().set_enabled(false);
    }

    /// After the received bytes of a main-loop pass: reads the safety clock, applies the link
    /// rules (sending a safety report when they act). Call it at least once per millisecond
    /// of the board's clock (the rules act [`RULE_LEAD_US`] before their limits).
    pub fn update<B: BoardIo>(&mut self, board: &mut B) {
        self.clock_us = self.read_clock(board);
        self.apply_link_rules(board);
        if self.report_due {
            self.send_safety_report(board);
        }
    }

    /// Handles one received link byte.
    ///
    /// Every CRC-verified frame is authenticated ([`BoardAuth::verify`]) before it is decoded;
    /// a refused one is counted (`unauthenticated_frames`) and not acted on. A refused `Hello`
    /// is answered (`SessionReply`, [`AckReason::Unauthenticated`]) so that a host with the
    /// wrong key learns it at once.
    pub fn receive<B: BoardIo>(&mut self, board: &mut B, byte: u8) {
        let auth = self
            .auth
            .get_or_insert_with(|| BoardAuth::new(LinkKey::Missing));
        let mut refused_hello = None;
        let result = self.decoder.push_host_verified(byte, |frame| {
            let verdict = auth.verify(frame);
            if verdict.is_err() {
                if let Ok(HostMessage::Hello { host_nonce, .. }) = frame.decode_host() {
                    refused_hello = Some(host_nonce);
                }
            }
            verdict
        });
        if let Some(host_nonce) = refused_hello {
            self.send_session_reply(board, host_nonce, AckReason::Unauthenticated);
            return;
        }
        if let Some(result) = result {
            match result {
                Ok(message) => self.on_message(board, message),
                Err(rejection) => self.on_rejection(board, rejection),
            }
        }
    }

    /// The key state of the link authentication.
    fn link_key(&self) -> LinkKey {
        self.auth.as_ref().map_or(LinkKey::Missing, BoardAuth::key)
    }

    /// Sends a signed `SessionReply` to `host_nonce` with `reason`.
    fn send_session_reply<B: BoardIo>(
        &mut self,
        board: &mut B,
        host_nonce: u64,
        reason: AckReason,
    ) {
        let mut reply = BoardMessage::SessionReply {
            host_nonce,
            boot_nonce: self.boot_nonce,
            accepted: reason == AckReason::Ok,
            reason,
            state_flags: self.flags::<B>(),
            session: self.sessions,
            tag: 0,
        };
        if let Some(auth) = self.auth.as_ref() {
            auth.sign_reply(&mut reply);
        }
        send(board, &reply);
    }

    /// A snapshot of the state (diagnostics and the step-cost benchmark).
    pub fn status(&self) -> Status {
        Status {
            armed: self.armed,
            running: matches!(self.run, Run::Running { .. }),
            steps: match self.run {
                Run::Running { next, .. } => next,
                _ => 0,
            },
            last_step_cost: self.last_step_cost,
            boot_nonce: self.boot_nonce,
            sessions: self.sessions,
        }
    }

    fn on_message<B: BoardIo>(&mut self, board: &mut B, message: HostMessage) {
        match message {
            HostMessage::Pose(pose) => self.on_pose(board, &pose),
            HostMessage::Heartbeat { seq, host_time_us } => {
                // The host's time-only frame: time passes on a host-driven clock, and the
                // rules (and a report they cause) go before the echo, so a host that waits
                // for the echo has seen everything the board did up to its time.
                if B::SAFETY_CLOCK == SafetyClock::HostTime {
                    self.clock_us = self.read_clock(board).max(host_time_us);
                    self.anchor = Some((self.clock_us, board.micros()));
                    self.apply_link_rules(board);
                    if self.report_due {
                        self.send_safety_report(board);
                    }
                }
                let echo = BoardMessage::HeartbeatEcho {
                    seq,
                    board_time_us: board.micros(),
                    state_flags: self.flags::<B>(),
                };
                send(board, &echo);
            }
            HostMessage::Hello {
                host_nonce,
                virtual_time,
            } => self.on_hello(board, host_nonce, virtual_time),
            HostMessage::StatusRequest { seq } => {
                let report = BoardMessage::StatusReport(BoardStatus {
                    seq,
                    board_time_us: board.micros(),
                    state_flags: self.flags::<B>(),
                    session_nonce: self.session.unwrap_or(0),
                    boot_nonce: self.boot_nonce,
                    sessions: self.sessions,
                    counters: self.counters(board),
                    last_safety_event: self.last_safety,
                });
                send(board, &report);
            }
            command => {
                // Every other message is a command with a cmd_seq. A repeat (same cmd_seq,
                // same content) is answered with the same ack and not executed again; another
                // command that reuses the cmd_seq is refused.
                let Some(cmd_seq) = command.cmd_seq() else {
                    return;
                };
                let digest = command_digest(&command);
                let reason = match self.last_ack {
                    Some((seq, d, reason)) if seq == cmd_seq && d == digest => reason,
                    Some((seq, _, _)) if seq == cmd_seq => AckReason::CmdSeqReused,
                    _ => {
                        let reason = if self.session.is_none()
                            && !matches!(command, HostMessage::Disarm { .. })
                        {
                            AckReason::NoSession
                        } else {
                            self.execute(board, &command)
                        };
                        self.last_ack = Some((cmd_seq, digest, reason));
                        reason
                    }
                };
                send_ack(board, cmd_seq, reason);
            }
        }
    }

    /// `Hello`: a new session while disarmed (the previous session's pose gate, command
    /// history, configuration and, on the host's clock, time base are forgotten), the current
    /// one again (nothing changes), or a refusal while armed under another session.
    fn on_hello<B: BoardIo>(&mut self, board: &mut B, host_nonce: u64, virtual_time: bool) {
        let reason = if host_nonce == 0 {
            AckReason::BadField
        } else if self.session == Some(host_nonce) {
            AckReason::Ok
        } else if self.armed {
            AckReason::SessionBusy
        } else {
            self.stop(board);
            self.session = Some(host_nonce);
            self.sessions = self.sessions.saturating_add(1);
            let (boot, sessions) = (self.boot_nonce, self.sessions);
            self.auth
                .get_or_insert_with(|| BoardAuth::new(LinkKey::Missing))
                .open_session(host_nonce, boot, sessions);
            self.gate.reset();
            self.last_ack = None;
            self.settings = None;
            self.controller = None;
            self.last_valid_us = None;
            self.last_pose_us = None;
            self.best_latency = None;
            if B::SAFETY_CLOCK == SafetyClock::HostTime {
                self.anchor = None;
                self.last_pose_host_us = None;
                self.clock_us = 0;
                self.virtual_time = virtual_time;
            }
            AckReason::Ok
        };
        self.send_session_reply(board, host_nonce, reason);
    }

    fn on_rejection<B: BoardIo>(&mut self, board: &mut B, rejection: Rejection) {
        // Only CRC-verified command frames are answered; the rest cannot be trusted.
        if let Some(cmd_seq) = rejection.cmd_seq {
            send_ack(board, cmd_seq, AckReason::for_error(&rejection.error));
        }
    }

    /// Runs a command; the reason to acknowledge it with.
    fn execute<B: BoardIo>(&mut self, board: &mut B, command: &HostMessage) -> AckReason {
        match *command {
            HostMessage::Arm { .. } => {
                if self.fault.is_some() {
                    AckReason::Fault
                } else if !self.link_key().allows_arming() {
                    AckReason::NoKey
                } else if self.armed {
                    AckReason::AlreadyArmed
                } else if self.settings.is_none() {
                    AckReason::NotConfigured
                } else if !self.link_ok() {
                    AckReason::LinkDown
                } else {
                    self.armed = true;
                    self.link_lost_disarmed = false;
                    self.zeroed = false;
                    self.report_due = false;
                    self.gate.reset();
                    self.wheels.reset();
                    board.motors().set_enabled(true);
                    board.motors().set_duties([0.0; 3]);
                    AckReason::Ok
                }
            }
            HostMessage::Disarm { .. } => {
                self.disarm(board);
                AckReason::Ok
            }
            HostMessage::StartTrajectory {
                kind,
                start_time_us,
                initial_estimate,
                ..
            } => self.start_trajectory(&kind, start_time_us, initial_estimate),
            HostMessage::Stop { .. } => {
                if self.run == Run::Idle {
                    AckReason::NotRunning
                } else {
                    self.stop(board);
                    AckReason::Ok
                }
            }
            HostMessage::SetConfig { config, .. } => {
                if self.run != Run::Idle {
                    return AckReason::Busy;
                }
                match settings_from_wire(&config) {
                    Ok(settings) => {
                        self.wheels = WheelSpeedLoop::new(settings.wheel);
                        self.settings = Some(settings);
                        self.controller = None;
                        AckReason::Ok
                    }
                    Err(reason) => reason,
                }
            }
            HostMessage::Pose(_)
            | HostMessage::Heartbeat { .. }
            | HostMessage::Hello { .. }
            | HostMessage::StatusRequest { .. } => AckReason::Ok,
        }
    }

    fn start_trajectory(
        &mut self,
        kind: &TrajectoryKind,
        start_time_us: u64,
        initial_estimate: Option<[f32; 3]>,
    ) -> AckReason {
        if self.fault.is_some() {
            return AckReason::Fault;
        }
        let Some(settings) = self.settings else {
            return AckReason::NotConfigured;
        };
        if !self.armed {
            return AckReason::NotArmed;
        }
        if self.run != Run::Idle {
            return AckReason::Busy;
        }
        if initial_estimate.is_some_and(|e| !e.iter().all(|v| v.is_finite())) {
            return AckReason::InvalidConfig;
        }
        // Drop the previous controller first: at most one lives in RAM.
        self.controller = None;
        match BoardController::new(&settings, reference_of(kind)) {
            Ok(controller) => {
                self.controller = Some(controller);
                self.run = Run::Waiting {
                    start_time_us,
                    initial_estimate,
                };
                self.wheels.reset();
                AckReason::Ok
            }
            Err(_) => AckReason::InvalidConfig,
        }
    }

    fn stop<B: BoardIo>(&mut self, board: &mut B) {
        self.run = Run::Idle;
        self.controller = None;
        self.wheels.reset();
        board.motors().set_duties([0.0; 3]);
    }

    fn disarm<B: BoardIo>(&mut self, board: &mut B) {
        self.stop(board);
        self.armed = false;
        board.motors().set_enabled(false);
    }

    /// A measured pose within the 50 ms window (`LINK_OK`, the green LED, `Arm`), on the
    /// same 2 ms lead as the rules.
    fn link_ok(&self) -> bool {
        self.since_valid_us()
            .is_some_and(|since| since < ZERO_COMMAND_AFTER_US - RULE_LEAD_US)
    }

    fn since_valid_us(&self) -> Option<u64> {
        self.last_valid_us
            .map(|at| self.clock_us.saturating_sub(at))
    }

    /// The safety clock now (µs): SysTick; or the host's time as its frames last set it,
    /// run on by the board's timer since that frame (real-time session) or, in a
    /// virtual-time session, only once the host has been silent for
    /// [`HOST_SILENCE_BACKSTOP_US`] (see [`SafetyClock`]).
    fn read_clock<B: BoardIo>(&self, board: &B) -> u64 {
        match (B::SAFETY_CLOCK, self.anchor) {
            (SafetyClock::BoardTimer, _) => board.micros(),
            (SafetyClock::HostTime, Some((host_us, at))) => {
                let silent = board.micros().saturating_sub(at);
                if !self.virtual_time || silent >= HOST_SILENCE_BACKSTOP_US {
                    self.clock_us.max(host_us.saturating_add(silent))
                } else {
                    self.clock_us
                }
            }
            (SafetyClock::HostTime, None) => self.clock_us,
        }
    }

    /// The link rules force a zero command: no measured pose yet, link silence for 50 ms, or
    /// an occlusion longer than 100 ms.
    fn zero_rule(&self) -> bool {
        let since_pose = self.last_pose_us.map(|at| self.clock_us.saturating_sub(at));
        match (self.since_valid_us(), since_pose) {
            (Some(valid), Some(pose)) => {
                valid > OCCLUSION_RIDE_THROUGH_US || pose >= ZERO_COMMAND_AFTER_US - RULE_LEAD_US
            }
            _ => true,
        }
    }

    /// 150 ms without a measured pose while armed: disarm (and report). True when disarmed.
    fn apply_disarm_rule<B: BoardIo>(&mut self, board: &mut B) -> bool {
        let lost = self
            .since_valid_us()
            .is_none_or(|since| since >= DISARM_AFTER_US - RULE_LEAD_US);
        if self.armed && lost {
            self.disarm(board);
            self.link_lost_disarmed = true;
            self.zeroed = false;
            self.report_due = true;
        }
        !self.armed
    }

    /// The disarm rule, then the zero-command rule while armed (reported when it starts).
    fn apply_link_rules<B: BoardIo>(&mut self, board: &mut B) {
        if self.apply_disarm_rule(board) {
            return;
        }
        let zero = self.zero_rule();
        if zero {
            board.motors().set_duties([0.0; 3]);
            self.wheels.reset();
            self.last_step_board_us = None;
            if !self.zeroed {
                self.report_due = true;
            }
        }
        self.zeroed = zero;
    }

    /// The safety report (see the module documentation).
    fn send_safety_report<B: BoardIo>(&mut self, board: &mut B) {
        self.report_due = false;
        let mut t =
            self.telemetry::<B>(board, self.last_pose_seq, PoseUse::Measured, &Report::Idle);
        t.step = self.status().steps.saturating_sub(1);
        t.state_flags |= state_flags::SAFETY_REPORT;
        t.step_cost = self
            .since_valid_us()
            .map_or(u32::MAX, |us| us.min(u64::from(u32::MAX)) as u32);
        self.last_safety = Some(SafetyEvent {
            kind: if self.armed {
                SafetyEventKind::ZeroCommand
            } else {
                SafetyEventKind::Disarm
            },
            since_valid_us: t.step_cost,
        });
        send(board, &BoardMessage::Telemetry(t));
    }

    /// True when `pose` arrives more than [`MAX_LATENCY_GROWTH_US`] later than the session's
    /// best latency allows (see there); updates the best latency.
    fn arrives_late<B: BoardIo>(&mut self, board: &B, pose: &PoseSample) -> bool {
        if self.virtual_time && B::SAFETY_CLOCK == SafetyClock::HostTime {
            return false;
        }
        let now = board.micros();
        let offset = i128::from(now) - i128::from(pose.host_time_us);
        let reference = self.best_latency.map(|(best, at)| {
            best + i128::from(now.saturating_sub(at)) * i128::from(LATENCY_DRIFT_PPM) / 1_000_000
        });
        match reference {
            Some(r) if offset > r + i128::from(MAX_LATENCY_GROWTH_US) => true,
            Some(r) if offset >= r => false,
            _ => {
                self.best_latency = Some((offset, now));
                false
            }
        }
    }

    /// Whether step `step` would run the controller ahead of the board's own clock: at most
    /// one step per sample time of board time since step 0, plus one (a host source faster
    /// than 1/T_s, or a backlog drained in a burst, does not speed the reference up). Not
    /// applied in a virtual-time session.
    fn ahead_of_board_clock<B: BoardIo>(&self, board: &B, step: u32, sample_time: f64) -> bool {
        if self.virtual_time && B::SAFETY_CLOCK == SafetyClock::HostTime {
            return false;
        }
        self.step0_board_us.is_some_and(|at| {
            let elapsed = board.micros().saturating_sub(at) as f64 * 1e-6;
            f64::from(step) > libm::floor(elapsed / sample_time) + 1.0
        })
    }

    fn on_pose<B: BoardIo>(&mut self, board: &mut B, pose: &PoseSample) {
        let mut checked = self.gate.check(pose);
        if checked.is_ok() && self.arrives_late(board, pose) {
            // Late: not a measurement, no time from it (counted as stale).
            checked = Err(crate::protocol::PoseRejection::Older);
        }
        self.clock_us = self.read_clock(board);
        let used = match checked {
            Ok(used) => used,
            Err(rejection) => {
                // Not used, and no time from it: the rules run on the clock as it is (a
                // report they cause goes out at the end of this main-loop pass).
                if rejection.is_stale() {
                    self.stale_poses = self.stale_poses.wrapping_add(1);
                } else {
                    self.rejected_poses = self.rejected_poses.wrapping_add(1);
                }
                self.apply_link_rules(board);
                return;
            }
        };
        if B::SAFETY_CLOCK == SafetyClock::HostTime {
            // The gate passed it, so its time is not older than the previous pose's, except
            // after `Arm` reset the gate: a host clock that went back (a new host) restarts
            // the clock from this pose and is treated as a lost link. Otherwise the clock
            // never goes back (a heartbeat may have carried it a little past this pose).
            if self
                .last_pose_host_us
                .is_some_and(|at| pose.host_time_us < at)
            {
                self.last_valid_us = None;
                self.last_pose_us = None;
                self.clock_us = pose.host_time_us;
            }
            self.clock_us = self.clock_us.max(pose.host_time_us);
            self.anchor = Some((self.clock_us, board.micros()));
            self.last_pose_host_us = Some(pose.host_time_us);
        }
        // The gap before this pose first: after 150 ms without a measured pose it finds the
        // board disarmed, whatever it carries.
        self.apply_disarm_rule(board);
        self.last_pose_us = Some(self.clock_us);
        self.last_pose_seq = pose.seq;
        if used == PoseUse::Measured {
            self.last_valid_us = Some(self.clock_us);
            self.last_measured = [pose.x, pose.y, pose.psi];
        }
        self.apply_link_rules(board);
        self.accepted_poses = self.accepted_poses.wrapping_add(1);

        if let Run::Waiting {
            start_time_us,
            initial_estimate,
        } = self.run
        {
            if used == PoseUse::Measured && pose.host_time_us >= start_time_us {
                if let (Some(e), Some(c)) = (initial_estimate, self.controller.as_mut()) {
                    c.reset(&Pose::new(e[0], e[1], e[2]));
                }
                self.run = Run::Running {
                    start_us: pose.host_time_us,
                    next: 0,
                };
                self.step0_board_us = Some(board.micros());
            }
        }

        let measured = (used == PoseUse::Measured).then(|| Pose::new(pose.x, pose.y, pose.psi));
        // The host's time ran ahead of the board's: the pose counted for the link rules, but
        // runs no step (answered as idle).
        let ahead = match (self.run, self.settings) {
            (Run::Running { start_us, next }, Some(settings)) => {
                let sample_time = f64::from(settings.controller.sample_time);
                let step =
                    grid_step(pose.host_time_us.saturating_sub(start_us), sample_time).max(next);
                self.ahead_of_board_clock(board, step, sample_time)
            }
            _ => false,
        };
        let report = match (self.run, self.controller.as_mut(), self.settings) {
            (Run::Running { start_us, next }, Some(controller), Some(settings)) if !ahead => {
                let sample_time = f64::from(settings.controller.sample_time);
                let step =
                    grid_step(pose.host_time_us.saturating_sub(start_us), sample_time).max(next);

                let at = |k: u32| (f64::from(k) * sample_time) as f32;
                // Lost frames: their steps on the observer's prediction alone.
                for k in step - (step - next).min(MAX_CATCH_UP_STEPS)..step {
                    controller.step(at(k), None);
                }
                let t = at(step);
                let ticks_before = board.ticks();
                let output = controller.step(t, measured.as_ref());
                let zero = self.zero_rule();
                let applied = if zero {
                    [0.0; 3]
                } else {
                    [output.applied.x, output.applied.y, output.applied.z]
                };
                let targets = settings
                    .controller
                    .kinematics
                    .wheel_speeds(&crate::angle::BodyVelocity::from(applied));
                if zero {
                    // A zero command is zero duty: no speed loop (a stalled wheel's wound-up
                    // integral must not keep pushing), and its integrals start afresh.
                    self.wheels.reset();
                    self.last_step_board_us = None;
                    board.motors().set_duties([0.0; 3]);
                } else {
                    self.drive_wheels(board, targets, settings.controller.sample_time);
                }
                let cost = B::step_cost(board.ticks().saturating_sub(ticks_before));
                self.last_step_cost = cost;
                self.run = Run::Running {
                    start_us,
                    next: step.saturating_add(1),
                };
                Report::Step {
                    step,
                    output,
                    applied,
                    targets,
                    zero,
                    cost,
                }
            }
            _ => Report::Idle,
        };

        let divider = self
            .settings
            .map_or(1, |s| u32::from(s.telemetry_divider.max(1)));
        if self.accepted_poses % divider == 0 || self.report_due {
            // A safety event at this pose's arrival: its telemetry is the report.
            self.report_due = false;
            let telemetry = self.telemetry::<B>(board, pose.seq, used, &report);
            send(board, &BoardMessage::Telemetry(telemetry));
        }
    }

    /// Wheel-speed loop and motor outputs for the set-points `targets` (rad/s).
    fn drive_wheels<B: BoardIo>(&mut self, board: &mut B, targets: [f32; 3], sample_time: f32) {
        let now = board.micros();
        // Encoder speed over the time since the previous step (the board's own clock), or the
        // nominal period for the first one.
        let dt = self.last_step_board_us.map_or(sample_time, |before| {
            now.saturating_sub(before) as f32 * 1e-6
        });
        self.last_step_board_us = Some(now);
        let measured = board.encoder_counts().and_then(|counts| {
            let cpr = B::ENCODER_COUNTS_PER_REV as f32;
            self.wheels.measure(counts, dt, cpr)
        });
        let duties = self.wheels.duties(targets, measured, dt);
        if self.armed {
            board.motors().set_duties(duties);
        }
    }

    fn flags<B: BoardIo>(&self) -> u16 {
        let mut f = 0;
        let mut set = |bit: u16, on: bool| {
            if on {
                f |= bit;
            }
        };
        set(state_flags::ARMED, self.armed);
        set(
            state_flags::RUNNING,
            matches!(self.run, Run::Running { .. }),
        );
        set(state_flags::LINK_OK, self.link_ok());
        set(
            state_flags::ZERO_COMMAND,
            !matches!(self.run, Run::Running { .. }) || self.zero_rule(),
        );
        set(state_flags::FAULT, self.fault.is_some());
        set(state_flags::CONFIGURED, self.settings.is_some());
        set(state_flags::LINK_LOST_DISARMED, self.link_lost_disarmed);
        set(
            state_flags::OPEN_LOOP,
            B::EMULATED || self.wheels.gains().is_open_loop(),
        );
        set(state_flags::EMULATOR, B::EMULATED);
        set(state_flags::WATCHDOG_RESET, self.watchdog_reset);
        set(state_flags::STEP_COST_INSTRUCTIONS, B::EMULATED);
        let key = self.link_key();
        set(state_flags::KEYED, matches!(key, LinkKey::Key(_)));
        set(state_flags::INSECURE, key == LinkKey::Insecure);
        f
    }

    fn counters<B: BoardIo>(&self, board: &B) -> LinkCounters {
        let d = self.decoder.counters();
        let uart = board.link_errors();
        LinkCounters {
            crc_errors: d.crc_errors,
            decode_errors: d.decode_errors(),
            rejected_poses: self.rejected_poses,
            stale_poses: self.stale_poses,
            // Bytes lost before the decoder (ring full, framing/noise errors, overruns) too.
            dropped_bytes: d
                .dropped_bytes
                .wrapping_add(uart.rx_dropped)
                .wrapping_add(uart.rx_framing)
                .wrapping_add(uart.rx_overruns),
            tx_dropped: uart.tx_dropped,
            unauthenticated_frames: d.unauthenticated,
        }
    }

    fn telemetry<B: BoardIo>(
        &self,
        board: &B,
        pose_seq: u32,
        used: PoseUse,
        report: &Report,
    ) -> Telemetry {
        let mut flags = self.flags::<B>();
        if used == PoseUse::Occluded {
            flags |= state_flags::OCCLUDED;
        }
        let v = |v: &nalgebra::Vector3<f32>| [v.x, v.y, v.z];
        let mut t = Telemetry {
            pose_seq,
            step: 0,
            board_time_us: board.micros(),
            estimate: self.last_measured,
            predicted_disturbance: [0.0; 3],
            command_unsaturated: [0.0; 3],
            command: [0.0; 3],
            applied: [0.0; 3],
            wheel_speeds: [0.0; 3],
            state_flags: flags,
            counters: self.counters(board),
            step_cost: 0,
            delay_estimate: 0.0,
            delay_confidence: 0.0,
        };
        if let Report::Step {
            step,
            output,
            applied,
            targets,
            zero,
            cost,
        } = report
        {
            t.step = *step;
            t.estimate = v(&output.pose_estimate);
            t.predicted_disturbance = v(&output.predicted_disturbance);
            t.command_unsaturated = v(&output.command_unsaturated);
            t.command = v(&output.command);
            t.applied = *applied;
            t.wheel_speeds = *targets;
            t.step_cost = *cost;
            t.delay_estimate = output.delay_estimate;
            t.delay_confidence = output.delay_confidence;
            if output.command != output.command_unsaturated {
                t.state_flags |= state_flags::SATURATED;
            }
            if *zero {
                t.state_flags |= state_flags::ZERO_COMMAND;
            }
        }
        t
    }

    /// What the four LEDs show now: link (a measured pose within the 50 ms window), armed,
    /// fault (board fault or link-loss disarm), and the heartbeat (toggled every 0.5 s of
    /// `board_time_us`, the board's own clock).
    pub fn leds(&self, board_time_us: u64) -> Leds {
        Leds {
            link_ok: self.link_ok(),
            armed: self.armed,
            fault: self.fault.is_some() || self.link_lost_disarmed,
            heartbeat: (board_time_us / HEARTBEAT_HALF_PERIOD_US) % 2 == 1,
        }
    }
}

impl Default for Supervisor {
    fn default() -> Self {
        Self::new()
    }
}

/// What a pose produced, for its telemetry.
enum Report {
    /// No trajectory running.
    Idle,
    /// One control step.
    Step {
        step: u32,
        output: ControlOutput,
        /// What the wheels got (the controller's `applied`, or zero after a link timeout).
        applied: [f32; 3],
        /// Wheel-speed set-points of `applied`, rad/s.
        targets: [f32; 3],
        zero: bool,
        cost: u32,
    },
}

/// The step index of a pose `elapsed_us` after step 0: the nearest point of the sample grid
/// (k = round(elapsed / T_s), saturating).
fn grid_step(elapsed_us: u64, sample_time: f64) -> u32 {
    let k = libm::round(elapsed_us as f64 / (sample_time * 1e6));
    if k >= f64::from(u32::MAX) {
        u32::MAX
    } else {
        k as u32
    }
}

/// Encodes and queues one board → host frame (dropped and counted when the link's transmit
/// ring is full).
fn send<B: BoardIo>(board: &mut B, message: &BoardMessage) {
    let mut frame = [0u8; MAX_FRAME];
    if let Ok(n) = encode_board(message, &mut frame) {
        board.link_write(&frame[..n]);
    }
}

/// The CRC-32 of a command's payload (version, type and body; the payload's own CRC field,
/// which it is): what tells a repeated command from another one that reuses its `cmd_seq`.
/// (A CRC over the whole payload would be the same constant for every frame: the CRC of a
/// message followed by its CRC is the CRC's residue.)
fn command_digest(command: &HostMessage) -> u32 {
    let mut payload = [0u8; MAX_PAYLOAD];
    match encode_host_payload(command, &mut payload) {
        Ok(n) if n >= 4 => crc::crc32(&payload[..n - 4]),
        _ => 0,
    }
}

fn send_ack<B: BoardIo>(board: &mut B, cmd_seq: u16, reason: AckReason) {
    send(
        board,
        &BoardMessage::Ack {
            cmd_seq,
            accepted: reason == AckReason::Ok,
            reason,
        },
    );
}
