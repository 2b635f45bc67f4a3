//! The messages, their type codes and their body layouts (see the tables in the module header
//! of [`protocol`](super)). Encoding and parsing of the bodies only; the envelope (version, type,
//! CRC, COBS) is in [`frame`](super::frame).
//!
//! Parsing rule: numeric fields (integers, `f32` with any bit pattern, NaN included, and the
//! configuration codes that the board interprets) are taken as they are; range checks are the
//! receiver's job ([`validate_pose`](super::validate_pose), [`BoardConfig::check`]). Bytes that
//! select the structure of a message (trajectory kind, heading mode, `bool`/option flags, ack
//! reason) must hold a defined code, and unused parameter slots must be all-zero bits, else
//! [`ProtocolError::BadField`]. So every accepted body is the one encoding of its message.

use super::ProtocolError;
use crate::controller::ErrorPrediction;
use crate::delay_estimator::DelayEstimationSettings;
use crate::predictor::PredictorSettings;
use crate::reference::BlendLimits;

/// Message type codes (second payload byte). Host → board codes are below `0x80`, board → host
/// codes at or above, so a frame sent the wrong way is [`ProtocolError::UnknownType`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageType {
    /// Host → board: [`PoseSample`].
    Pose = 0x01,
    /// Host → board: `Heartbeat { seq, host_time_us }`.
    Heartbeat = 0x02,
    /// Host → board: `Hello { host_nonce, virtual_time }`, the session handshake.
    Hello = 0x03,
    /// Host → board: `StatusRequest { seq }`.
    StatusRequest = 0x04,
    /// Host → board: `Arm { cmd_seq }`.
    Arm = 0x10,
    /// Host → board: `Disarm { cmd_seq }`.
    Disarm = 0x11,
    /// Host → board: `StartTrajectory { … }`.
    StartTrajectory = 0x12,
    /// Host → board: `Stop { cmd_seq }`.
    Stop = 0x13,
    /// Host → board: `SetConfig { cmd_seq, config }`.
    SetConfig = 0x14,
    /// Board → host: [`Telemetry`].
    Telemetry = 0x81,
    /// Board → host: `HeartbeatEcho { … }`.
    HeartbeatEcho = 0x82,
    /// Board → host: `Ack { … }`.
    Ack = 0x83,
    /// Board → host: `SessionReply { … }`, the answer to `Hello`.
    SessionReply = 0x84,
    /// Board → host: [`BoardStatus`], the answer to `StatusRequest`.
    StatusReport = 0x85,
}

impl MessageType {
    /// All types, host → board first.
    pub const ALL: [MessageType; 14] = [
        Self::Pose,
        Self::Heartbeat,
        Self::Hello,
        Self::StatusRequest,
        Self::Arm,
        Self::Disarm,
        Self::StartTrajectory,
        Self::Stop,
        Self::SetConfig,
        Self::Telemetry,
        Self::HeartbeatEcho,
        Self::Ack,
        Self::SessionReply,
        Self::StatusReport,
    ];

    /// The type of a wire code, if it is one.
    pub const fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            0x01 => Self::Pose,
            0x02 => Self::Heartbeat,
            0x03 => Self::Hello,
            0x04 => Self::StatusRequest,
            0x10 => Self::Arm,
            0x11 => Self::Disarm,
            0x12 => Self::StartTrajectory,
            0x13 => Self::Stop,
            0x14 => Self::SetConfig,
            0x81 => Self::Telemetry,
            0x82 => Self::HeartbeatEcho,
            0x83 => Self::Ack,
            0x84 => Self::SessionReply,
            0x85 => Self::StatusReport,
            _ => return None,
        })
    }

    /// The wire code.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// Exact body length in bytes (the payload is this + 2 header bytes + 4 CRC bytes).
    pub const fn body_len(self) -> usize {
        match self {
            Self::Pose => POSE_BODY_LEN,
            Self::Heartbeat => 12,
            Self::Hello => 9,
            Self::StatusRequest => 4,
            Self::Arm | Self::Disarm | Self::Stop => 2,
            Self::StartTrajectory => START_TRAJECTORY_BODY_LEN,
            Self::SetConfig => SET_CONFIG_BODY_LEN,
            Self::Telemetry => TELEMETRY_BODY_LEN,
            Self::HeartbeatEcho => 14,
            Self::Ack => 4,
            Self::SessionReply => SESSION_REPLY_BODY_LEN,
            Self::StatusReport => STATUS_REPORT_BODY_LEN,
        }
    }

    /// True for host → board messages.
    pub const fn is_host_to_board(self) -> bool {
        (self as u8) < 0x80
    }

    /// True for the host → board commands that carry a `cmd_seq` (first two body bytes) and
    /// are answered by an [`BoardMessage::Ack`]: arm, disarm, start, stop, set-config.
    pub const fn is_command(self) -> bool {
        matches!(
            self,
            Self::Arm | Self::Disarm | Self::StartTrajectory | Self::Stop | Self::SetConfig
        )
    }
}

/// Body length of [`MessageType::Pose`].
pub const POSE_BODY_LEN: usize = 25;
/// Body length of [`MessageType::StartTrajectory`].
pub const START_TRAJECTORY_BODY_LEN: usize = 61;
/// Body length of [`MessageType::SetConfig`].
pub const SET_CONFIG_BODY_LEN: usize = 167;
/// Body length of [`MessageType::Telemetry`] (the largest message).
pub const TELEMETRY_BODY_LEN: usize = 130;
/// Body length of [`MessageType::StatusReport`].
pub const STATUS_REPORT_BODY_LEN: usize = 67;
/// Body length of [`MessageType::SessionReply`] (the last 8 bytes are its tag).
pub const SESSION_REPLY_BODY_LEN: usize = 32;

/// One motion-capture sample sent by the host (host → board, type `0x01`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseSample {
    /// Sequence number, +1 per sample sent; the board uses only strictly newer samples.
    pub seq: u32,
    /// Host monotonic clock at the capture, µs (same clock as
    /// `HostMessage::StartTrajectory::start_time_us`).
    pub host_time_us: u64,
    /// World x, m.
    pub x: f32,
    /// World y, m.
    pub y: f32,
    /// Heading ψ, rad (wrapped or continuous; the observer wraps the innovation).
    pub psi: f32,
    /// False when the subject is occluded: x, y, ψ are then meaningless (may be NaN) and the
    /// board runs the step on the observer's prediction alone.
    pub valid: bool,
}

/// Heading of a Lissajous reference on the wire.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HeadingSpec {
    /// ψ* constant, rad.
    Fixed(f32),
    /// ψ* = atan2(ẏ*, ẋ*), continuous.
    Tangent,
}

/// Parameters of `reference::Reference::Lissajous`, same names and units (m, rad/s, rad);
/// the curve itself is defined there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LissajousParams {
    /// Centre x, m.
    pub cx: f32,
    /// Centre y, m.
    pub cy: f32,
    /// Amplitude along x, m.
    pub ax: f32,
    /// Amplitude along y, m.
    pub ay: f32,
    /// Angular frequency along x, rad/s.
    pub wx: f32,
    /// Angular frequency along y, rad/s.
    pub wy: f32,
    /// Phase along x, rad.
    pub phx: f32,
    /// Phase along y, rad.
    pub phy: f32,
    /// Heading mode.
    pub heading: HeadingSpec,
}

/// Which reference trajectory `StartTrajectory` starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrajectoryKind {
    /// `Reference::paper_experiment()` (sec. 4.2 of the paper). Wire code 0.
    PaperExperiment,
    /// `Reference::paper_simulation()` (sec. 4.1). Wire code 1.
    PaperSimulation,
    /// A Lissajous curve (ellipses and figure-eights are special cases). Wire code 2.
    Lissajous(LissajousParams),
    /// Hold a constant pose (m, m, rad). Wire code 3.
    Constant {
        /// x*, m.
        x: f32,
        /// y*, m.
        y: f32,
        /// ψ*, rad.
        psi: f32,
    },
}

/// Controller selection codes of [`BoardConfig::controller`].
pub mod controller_code {
    /// The proposed predictive ADRC (`PredictiveAdrc`).
    pub const PREDICTIVE_ADRC: u8 = 0;
    /// ADRC without prediction, baseline B0 (`AdrcNoPrediction`).
    pub const ADRC_NO_PREDICTION: u8 = 1;
    /// State predictor, baseline B1 (`StatePredictorController`).
    pub const STATE_PREDICTOR: u8 = 2;
    /// Chain of sub-predictors, baseline B2 (`SubPredictorController`; uses `predictor_stages`).
    pub const SUB_PREDICTOR: u8 = 3;
}

/// Discretisation codes of [`BoardConfig::discretization`] (`observer::Discretization`).
pub mod discretization_code {
    /// `Discretization::Exact` (the default).
    pub const EXACT: u8 = 0;
    /// `Discretization::Euler` (forward Euler with the continuous gains).
    pub const EULER: u8 = 1;
}

/// The board's configuration, sent with `SetConfig` (host → board, type `0x14`). Field meanings
/// are those of `controller::ControllerConfig`, `observer::ObserverDesign`,
/// `kinematics::{OmniKinematics, VelocityLimits}` plus the board's wheel speed loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardConfig {
    /// Imposed input delay τ in samples (τ = `delay_samples` · `sample_time`).
    pub delay_samples: u16,
    /// Observer extended states p (1 ..= `MAX_EXTENDED_STATES`).
    pub extended_states: u8,
    /// Observer discretisation, a [`discretization_code`].
    pub discretization: u8,
    /// Controller, a [`controller_code`].
    pub controller: u8,
    /// Sub-predictor stages (only for [`controller_code::SUB_PREDICTOR`], else 0).
    pub predictor_stages: u8,
    /// Control period T_s, s (the nominal pose period; 0.005 at 200 Hz).
    pub sample_time: f32,
    /// Observer damping ζ.
    pub damping: f32,
    /// Observer natural frequency ω_n, rad/s.
    pub natural_frequency: f32,
    /// Observer extra pole p_d, rad/s.
    pub extra_pole: f32,
    /// K = diag(k_x, k_y, k_ψ), 1/s.
    pub tracking_gain: [f32; 3],
    /// |Vx| limit, m/s.
    pub max_vx: f32,
    /// |Vy| limit, m/s.
    pub max_vy: f32,
    /// |W| limit, rad/s.
    pub max_w: f32,
    /// Wheel speed limit, rad/s; 0 = none.
    pub max_wheel_speed: f32,
    /// Wheel radius r, m.
    pub wheel_radius: f32,
    /// Centre-to-wheel distance L, m.
    pub base_radius: f32,
    /// Wheel mounting angle δ, rad (π/6 for the paper's robot).
    pub wheel_angle: f32,
    /// Wheel speed loop proportional gain, duty per rad/s (duty in [−1, 1]).
    pub speed_kp: f32,
    /// Wheel speed loop integral gain, duty per rad.
    pub speed_ki: f32,
    /// Wheel speed feed-forward, duty per rad/s. `speed_kp = speed_ki = 0` = open loop:
    /// duty = `speed_ff` · ω*.
    pub speed_ff: f32,
    /// Telemetry every n-th control step (≥ 1). See the bandwidth note in the module header.
    pub telemetry_divider: u8,
    /// Online delay estimation (`ControllerConfig::delay_estimation`, the core's
    /// [`DelayEstimationSettings`] in s, s/s, m/s; proposed controller only), `None`: the
    /// delay is `delay_samples`, fixed. On the wire a flag and seven `f32`, all-zero bits when
    /// absent. Its values are checked by the core (`ControllerConfig::validate`, the delay
    /// line's capacity by the controller), which names the field.
    pub delay_estimation: Option<DelayEstimationSettings>,
    /// Sub-predictor stage gain per axis, 1/s (`SubPredictorDesign::stage_gain`; used by
    /// [`controller_code::SUB_PREDICTOR`] only, where the core demands finite and > 0; the
    /// other controllers ignore it). Three `f32`.
    pub stage_gain: [f32; 3],
    /// The disturbance predictor's settings (`ControllerConfig::predictor`): Taylor terms q
    /// per axis (three `u8`, 1 ..= `MAX_EXTENDED_STATES`, clamped to p), then the filter and
    /// outer-filter bandwidths, rad/s (3 + 3 `f32`, ≥ 0, 0 = none). The host resolves
    /// `predictor.mode = auto` with the core's rule (`predictor_design::automatic_settings`)
    /// and sends the result, so board and simulator run the same predictor.
    pub predictor: PredictorSettings,
    /// How the tracking error is predicted over the delay (`ControllerConfig::error_prediction`);
    /// on the wire a code byte: 0 exponential, 1 in-flight.
    pub error_prediction: ErrorPrediction,
    /// Where the reference starts (`ControllerConfig::reference_start`): `Some` = blend from
    /// the first measured pose with these limits, `None` = the curve from t = 0. On the wire a
    /// flag and the five [`BlendLimits`] `f32` (s, m/s, m/s², rad/s, rad/s²), all-zero bits
    /// for the curve.
    pub blend_start: Option<BlendLimits>,
}

/// Bits of `state_flags` in [`Telemetry`] and `HeartbeatEcho`. Unknown bits are reserved
/// (sent as 0, ignored on reception).
pub mod state_flags {
    /// Armed: the motors may move.
    pub const ARMED: u16 = 1 << 0;
    /// A reference trajectory is running.
    pub const RUNNING: u16 = 1 << 1;
    /// A valid pose arrived within the link timeout (50 ms).
    pub const LINK_OK: u16 = 1 << 2;
    /// The command is forced to zero (no valid pose for ≥ 50 ms, or not running).
    pub const ZERO_COMMAND: u16 = 1 << 3;
    /// A fault stopped the motors (see the firmware's README for the causes).
    pub const FAULT: u16 = 1 << 4;
    /// A configuration was accepted since reset.
    pub const CONFIGURED: u16 = 1 << 5;
    /// This step ran without a measurement (occluded sample).
    pub const OCCLUDED: u16 = 1 << 6;
    /// The command was saturated this step (`command ≠ command_unsaturated`).
    pub const SATURATED: u16 = 1 << 7;
    /// The board disarmed itself after a link loss (≥ 150 ms); needs an explicit `Arm`.
    pub const LINK_LOST_DISARMED: u16 = 1 << 8;
    /// The wheel speed loop runs open loop (`speed_kp = speed_ki = 0`).
    pub const OPEN_LOOP: u16 = 1 << 9;
    /// Running on the emulator image (QEMU), not a real board.
    pub const EMULATOR: u16 = 1 << 10;
    /// The last reset was caused by the independent watchdog.
    pub const WATCHDOG_RESET: u16 = 1 << 11;
    /// `step_cost` counts executed instructions (emulator, `-icount`); clear: CPU cycles.
    pub const STEP_COST_INSTRUCTIONS: u16 = 1 << 12;
    /// Set on a [`Telemetry`](super::Telemetry) frame the board sends on its own when it zeroes
    /// the command or disarms (no control step ran; `pose_seq` repeats the newest accepted
    /// pose, already answered); `step_cost` then carries the time since the last valid pose,
    /// µs (`u32::MAX`: no valid pose to measure from).
    pub const SAFETY_REPORT: u16 = 1 << 13;
    /// The board holds a link key (its key sector is programmed): every host frame is checked
    /// against it ([`auth`](super::super::auth)).
    pub const KEYED: u16 = 1 << 14;
    /// The board was started insecure on purpose (the key sector holds the insecure marker):
    /// frames are checked against the public all-zero key and the board arms. Neither
    /// `KEYED` nor `INSECURE`: no key, the board refuses to arm ([`AckReason::NoKey`](super::AckReason::NoKey)).
    pub const INSECURE: u16 = 1 << 15;
}

/// Error counters reported in [`Telemetry`], all since board reset, wrapping at 2³².
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct LinkCounters {
    /// Frames with a CRC mismatch ([`DecoderCounters::crc_errors`](super::DecoderCounters)).
    pub crc_errors: u32,
    /// Other undecodable frames: COBS, overflow, too short, version, type, length, field
    /// ([`DecoderCounters::decode_errors`](super::DecoderCounters::decode_errors)).
    pub decode_errors: u32,
    /// Poses rejected for non-finite or out-of-range fields.
    pub rejected_poses: u32,
    /// Poses not used because duplicate or older than the last used one.
    pub stale_poses: u32,
    /// Received bytes discarded outside verified frames
    /// ([`DecoderCounters::dropped_bytes`](super::DecoderCounters)).
    pub dropped_bytes: u32,
    /// Board → host frames not sent because the transmit ring was full (the link is slower
    /// than what the board had to send).
    pub tx_dropped: u32,
    /// Host frames refused by the link authentication (bad tag, replayed counter, no
    /// session; [`AuthError`](super::AuthError)), none of them acted on.
    pub unauthenticated_frames: u32,
}

/// The kind of the last safety event (the board zeroed its command or disarmed on its own).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SafetyEventKind {
    /// Zero command (link silence for 50 ms, or an occlusion longer than 100 ms).
    ZeroCommand,
    /// Disarmed (150 ms without a measured pose).
    Disarm,
}

/// A safety event: what the board did, and how long after the last measured pose (µs, on
/// its safety clock; `u32::MAX` when it had none).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SafetyEvent {
    /// What happened.
    pub kind: SafetyEventKind,
    /// Time since the last measured pose when it happened, µs.
    pub since_valid_us: u32,
}

/// The board's answer to `StatusRequest` (type `0x85`): how it is, without changing anything.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardStatus {
    /// `seq` of the request answered.
    pub seq: u32,
    /// Board clock, µs since reset.
    pub board_time_us: u64,
    /// [`state_flags`] bits.
    pub state_flags: u16,
    /// `host_nonce` of the current session, 0 when none was opened since reset.
    pub session_nonce: u64,
    /// This boot's nonce (see `SessionReply`).
    pub boot_nonce: u64,
    /// Sessions opened since reset.
    pub sessions: u32,
    /// The link counters since reset.
    pub counters: LinkCounters,
    /// The last safety event since reset, if any.
    pub last_safety_event: Option<SafetyEvent>,
}

/// One control step's report (board → host, type `0x81`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Telemetry {
    /// `seq` of the pose sample this step used (or the newest received, if occluded/none).
    pub pose_seq: u32,
    /// Control step index k since the trajectory started (t = k · T_s).
    pub step: u32,
    /// Board clock at the end of the step, µs since board reset.
    pub board_time_us: u64,
    /// ξ̂(t): x m, y m, ψ rad.
    pub estimate: [f32; 3],
    /// F̂(t + τ), world frame (m/s, m/s, rad/s); zero for controllers without prediction.
    pub predicted_disturbance: [f32; 3],
    /// U(t) before saturation, body frame (m/s, m/s, rad/s).
    pub command_unsaturated: [f32; 3],
    /// U(t) after saturation (what enters the delay line).
    pub command: [f32; 3],
    /// U(t − τ), what the wheels receive now.
    pub applied: [f32; 3],
    /// Wheel speed set-points of `applied`, rad/s.
    pub wheel_speeds: [f32; 3],
    /// [`state_flags`] bits.
    pub state_flags: u16,
    /// Error counters.
    pub counters: LinkCounters,
    /// Cost of this control step: CPU cycles, or instructions when
    /// [`state_flags::STEP_COST_INSTRUCTIONS`] is set; 0 = not measured. On a safety report
    /// ([`state_flags::SAFETY_REPORT`]) instead: µs since the last valid pose.
    pub step_cost: u32,
    /// The delay τ this step compensated, s: the estimate τ̂ with delay estimation, else the
    /// configured `delay_samples · sample_time`; 0 on a frame without a control step (before
    /// the trajectory runs, a safety report).
    pub delay_estimate: f32,
    /// The delay estimator's confidence in `[0, 1]`; 0 without estimation and on a frame
    /// without a control step.
    pub delay_confidence: f32,
}

/// Why a command was refused (or [`AckReason::Ok`]). Wire codes in parentheses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum AckReason {
    /// Accepted (0).
    Ok = 0,
    /// The frame's protocol version is not [`PROTOCOL_VERSION`](super::PROTOCOL_VERSION) (1).
    BadVersion = 1,
    /// Unknown message type (2).
    UnknownType = 2,
    /// Body length wrong for the type (3).
    BadLength = 3,
    /// A structural field holds an undefined code (4).
    BadField = 4,
    /// The command needs the board armed (5).
    NotArmed = 5,
    /// `Arm` while armed (6).
    AlreadyArmed = 6,
    /// No configuration accepted yet (7).
    NotConfigured = 7,
    /// The configuration is invalid (non-finite, out of range, unknown code) (8).
    InvalidConfig = 8,
    /// `delay_samples` exceeds the board's delay-line capacity (9).
    DelayTooLong = 9,
    /// Not allowed while a trajectory runs (e.g. `SetConfig`) (10).
    Busy = 10,
    /// `Stop` while no trajectory runs (11).
    NotRunning = 11,
    /// The board is in a fault state (12).
    Fault = 12,
    /// `Arm` refused: no valid pose within the link timeout (13).
    LinkDown = 13,
    /// A command before any session was opened with `Hello` (14).
    NoSession = 14,
    /// `Hello` refused: the board is armed under another session (15).
    SessionBusy = 15,
    /// A different command reused the `cmd_seq` of the last one (16): refused, never
    /// answered with the old command's acknowledgement.
    CmdSeqReused = 16,
    /// `Hello` refused: its tag does not verify under the board's key (a wrong key, or no
    /// key given to a keyed board) (17).
    Unauthenticated = 17,
    /// `Arm` refused: the board has no link key and was not started insecure (18).
    NoKey = 18,
}

impl AckReason {
    /// All reasons in code order.
    pub const ALL: [AckReason; 19] = [
        Self::Ok,
        Self::BadVersion,
        Self::UnknownType,
        Self::BadLength,
        Self::BadField,
        Self::NotArmed,
        Self::AlreadyArmed,
        Self::NotConfigured,
        Self::InvalidConfig,
        Self::DelayTooLong,
        Self::Busy,
        Self::NotRunning,
        Self::Fault,
        Self::LinkDown,
        Self::NoSession,
        Self::SessionBusy,
        Self::CmdSeqReused,
        Self::Unauthenticated,
        Self::NoKey,
    ];

    /// The reason of a wire code, if defined.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code)).copied()
    }

    /// The wire code.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// The reason to acknowledge a command frame with when decoding it failed after its CRC
    /// was verified (see `Rejection::cmd_seq`).
    pub const fn for_error(error: &ProtocolError) -> Self {
        match error {
            ProtocolError::BadVersion { .. } => Self::BadVersion,
            ProtocolError::UnknownType { .. } => Self::UnknownType,
            ProtocolError::BadLength { .. } | ProtocolError::TooShort { .. } => Self::BadLength,
            _ => Self::BadField,
        }
    }
}

impl core::fmt::Display for AckReason {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Ok => "ok",
            Self::BadVersion => "bad protocol version",
            Self::UnknownType => "unknown message type",
            Self::BadLength => "bad body length",
            Self::BadField => "undefined code in a field",
            Self::NotArmed => "not armed",
            Self::AlreadyArmed => "already armed",
            Self::NotConfigured => "not configured",
            Self::InvalidConfig => "invalid configuration",
            Self::DelayTooLong => "delay longer than the delay line",
            Self::Busy => "busy (trajectory running)",
            Self::NotRunning => "no trajectory running",
            Self::Fault => "board in fault state",
            Self::LinkDown => "no valid pose recently",
            Self::NoSession => "no session (send Hello first)",
            Self::SessionBusy => "armed under another session",
            Self::CmdSeqReused => "cmd_seq reused by a different command",
            Self::Unauthenticated => "frame not signed with the board's key",
            Self::NoKey => "the board has no link key (flash one, or start it insecure)",
        })
    }
}

/// Everything the host sends to the board.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HostMessage {
    /// A motion-capture sample; each valid one triggers one control step.
    Pose(PoseSample),
    /// Link keep-alive, answered by `BoardMessage::HeartbeatEcho` with the same `seq`. It is
    /// also the host's *time-only frame*: `host_time_us` is the host's clock now, on the same
    /// time base as [`PoseSample::host_time_us`]. A board whose safety clock is the host's
    /// (the emulator) advances its clock by it, so that time passes while no pose arrives
    /// (a blackout); a board with its own timer ignores it. It never counts as a pose.
    Heartbeat {
        /// Echoed back.
        seq: u32,
        /// The host's clock when it sent the heartbeat, µs (pose time base).
        host_time_us: u64,
    },
    /// Opens a session (answered by `BoardMessage::SessionReply`). Accepted while the board
    /// is disarmed (it then forgets the previous session's pose gate and command history), or
    /// when `host_nonce` is the current session's (a repeated `Hello`); refused while armed
    /// under another session. Commands need a session.
    Hello {
        /// A random number the host draws for the session (not 0).
        host_nonce: u64,
        /// The host's timestamps are a simulation's time, not real time (a lockstep run):
        /// an emulated board then judges the link rules on them alone (see the supervisor's
        /// `SafetyClock::HostTime`). A real board ignores it: its own timer is the only clock
        /// it trusts.
        virtual_time: bool,
    },
    /// Asks the board how it is (answered by `BoardMessage::StatusReport`); changes nothing.
    StatusRequest {
        /// Echoed back.
        seq: u32,
    },
    /// Arm the board (motors enabled, zero command until a trajectory runs).
    Arm {
        /// Command sequence number, echoed in the ack.
        cmd_seq: u16,
    },
    /// Disarm: motors disabled, trajectory stopped.
    Disarm {
        /// Command sequence number.
        cmd_seq: u16,
    },
    /// Start a reference trajectory.
    StartTrajectory {
        /// Command sequence number.
        cmd_seq: u16,
        /// The reference.
        kind: TrajectoryKind,
        /// Host clock (as `PoseSample::host_time_us`) at which the reference's t = 0: the
        /// first step uses the first valid pose with `host_time_us ≥ start_time_us`
        /// (0 = the next pose).
        start_time_us: u64,
        /// ξ̂(0) (x m, y m, ψ rad); `None` = the first measured pose.
        initial_estimate: Option<[f32; 3]>,
    },
    /// Stop the trajectory (command to zero; stays armed).
    Stop {
        /// Command sequence number.
        cmd_seq: u16,
    },
    /// Replace the configuration (refused while running).
    SetConfig {
        /// Command sequence number.
        cmd_seq: u16,
        /// The configuration.
        config: BoardConfig,
    },
}

/// Everything the board sends to the host.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BoardMessage {
    /// Report of one control step.
    Telemetry(Telemetry),
    /// Answer to `Hello`: whether a session with `host_nonce` is now the board's.
    SessionReply {
        /// The `host_nonce` of the `Hello` answered.
        host_nonce: u64,
        /// A number the board draws once per boot: a host sees a reboot as a new one.
        boot_nonce: u64,
        /// True exactly when `reason` is [`AckReason::Ok`].
        accepted: bool,
        /// Why refused ([`AckReason::SessionBusy`]).
        reason: AckReason,
        /// [`state_flags`] bits.
        state_flags: u16,
        /// This boot's session index (sessions opened since reset, this one included): with
        /// the two nonces it selects the session key ([`auth::session_key`](super::auth::session_key)).
        session: u32,
        /// SipHash-2-4 tag of the payload before it: under the session key when accepted,
        /// under the static key when refused, 0 when refused as
        /// [`AckReason::Unauthenticated`] (see [`auth`](super::auth)).
        tag: u64,
    },
    /// Answer to `StatusRequest`.
    StatusReport(BoardStatus),
    /// Answer to a heartbeat.
    HeartbeatEcho {
        /// `seq` of the heartbeat answered.
        seq: u32,
        /// Board clock, µs since reset.
        board_time_us: u64,
        /// [`state_flags`] bits.
        state_flags: u16,
    },
    /// Answer to a command.
    Ack {
        /// `cmd_seq` of the command answered.
        cmd_seq: u16,
        /// True exactly when `reason` is [`AckReason::Ok`] (sent so by the board).
        accepted: bool,
        /// Why refused.
        reason: AckReason,
    },
}

impl HostMessage {
    /// The message's type code.
    pub const fn message_type(&self) -> MessageType {
        match self {
            Self::Pose(_) => MessageType::Pose,
            Self::Heartbeat { .. } => MessageType::Heartbeat,
            Self::Hello { .. } => MessageType::Hello,
            Self::StatusRequest { .. } => MessageType::StatusRequest,
            Self::Arm { .. } => MessageType::Arm,
            Self::Disarm { .. } => MessageType::Disarm,
            Self::StartTrajectory { .. } => MessageType::StartTrajectory,
            Self::Stop { .. } => MessageType::Stop,
            Self::SetConfig { .. } => MessageType::SetConfig,
        }
    }

    /// `cmd_seq` of a command (None for `Pose`, `Heartbeat`, `Hello` and `StatusRequest`).
    pub const fn cmd_seq(&self) -> Option<u16> {
        match self {
            Self::Arm { cmd_seq }
            | Self::Disarm { cmd_seq }
            | Self::Stop { cmd_seq }
            | Self::StartTrajectory { cmd_seq, .. }
            | Self::SetConfig { cmd_seq, .. } => Some(*cmd_seq),
            Self::Pose(_)
            | Self::Heartbeat { .. }
            | Self::Hello { .. }
            | Self::StatusRequest { .. } => None,
        }
    }
}

impl BoardMessage {
    /// The message's type code.
    pub const fn message_type(&self) -> MessageType {
        match self {
            Self::Telemetry(_) => MessageType::Telemetry,
            Self::HeartbeatEcho { .. } => MessageType::HeartbeatEcho,
            Self::Ack { .. } => MessageType::Ack,
            Self::SessionReply { .. } => MessageType::SessionReply,
            Self::StatusReport(_) => MessageType::StatusReport,
        }
    }
}

impl BoardConfig {
    /// Wire-level sanity check a board can answer with directly: known codes, finite values,
    /// positive T_s, ζ, ω_n, p_d, K, limits, r, L, `telemetry_divider ≥ 1`, `max_wheel_speed ≥ 0`,
    /// p in 1 ..= `max_extended_states`, and `delay_samples` ≤ `delay_capacity`
    /// ([`AckReason::DelayTooLong`]). The core's constructors stay authoritative (they check
    /// more, e.g. the discretisation); a board maps their errors to
    /// [`AckReason::InvalidConfig`].
    pub fn check(
        &self,
        delay_capacity: usize,
        max_extended_states: usize,
    ) -> Result<(), AckReason> {
        let positive = |v: f32| v.is_finite() && v > 0.0;
        let all_positive = [
            self.sample_time,
            self.damping,
            self.natural_frequency,
            self.extra_pole,
            self.tracking_gain[0],
            self.tracking_gain[1],
            self.tracking_gain[2],
            self.max_vx,
            self.max_vy,
            self.max_w,
            self.wheel_radius,
            self.base_radius,
        ]
        .iter()
        .all(|&v| positive(v));
        let all_finite = [
            self.wheel_angle,
            self.speed_kp,
            self.speed_ki,
            self.speed_ff,
            self.max_wheel_speed,
        ]
        .iter()
        .all(|v| v.is_finite());
        let codes_ok = self.discretization <= discretization_code::EULER
            && self.controller <= controller_code::SUB_PREDICTOR
            && (self.controller == controller_code::SUB_PREDICTOR) == (self.predictor_stages > 0);
        let p_ok =
            self.extended_states >= 1 && usize::from(self.extended_states) <= max_extended_states;
        if !(all_positive
            && all_finite
            && codes_ok
            && p_ok
            && self.max_wheel_speed >= 0.0
            && self.telemetry_divider >= 1)
        {
            return Err(AckReason::InvalidConfig);
        }
        if usize::from(self.delay_samples) > delay_capacity {
            return Err(AckReason::DelayTooLong);
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Little-endian body writer and reader.

/// Writes little-endian fields into a fixed slice; never panics (sets `overflow` instead).
pub(super) struct Writer<'a> {
    buf: &'a mut [u8],
    pos: usize,
    overflow: bool,
}

impl<'a> Writer<'a> {
    pub(super) fn new(buf: &'a mut [u8]) -> Self {
        Self {
            buf,
            pos: 0,
            overflow: false,
        }
    }

    fn bytes(&mut self, b: &[u8]) {
        match self.buf.get_mut(self.pos..self.pos.saturating_add(b.len())) {
            Some(dst) => {
                dst.copy_from_slice(b);
                self.pos += b.len();
            }
            None => self.overflow = true,
        }
    }

    pub(super) fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.u32(v.to_bits());
    }
    fn f32x3(&mut self, v: &[f32; 3]) {
        for &x in v {
            self.f32(x);
        }
    }
    fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }
    fn counters(&mut self, c: &LinkCounters) {
        for v in [
            c.crc_errors,
            c.decode_errors,
            c.rejected_poses,
            c.stale_poses,
            c.dropped_bytes,
            c.tx_dropped,
            c.unauthenticated_frames,
        ] {
            self.u32(v);
        }
    }

    /// Bytes written, or None if the buffer was too small.
    pub(super) fn finish(&self) -> Option<usize> {
        (!self.overflow).then_some(self.pos)
    }
}

/// Reads little-endian fields from a body whose exact length was checked beforehand.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    message_type: u8,
}

impl<'a> Reader<'a> {
    fn array<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        if let Some(src) = self.buf.get(self.pos..self.pos.saturating_add(N)) {
            a.copy_from_slice(src);
        }
        self.pos = self.pos.saturating_add(N);
        a
    }
    fn u8(&mut self) -> u8 {
        self.array::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.array())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.array())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.array())
    }
    fn f32(&mut self) -> f32 {
        f32::from_bits(self.u32())
    }
    fn f32x3(&mut self) -> [f32; 3] {
        [self.f32(), self.f32(), self.f32()]
    }
    fn bad_field(&self, offset: usize) -> ProtocolError {
        ProtocolError::BadField {
            message_type: self.message_type,
            offset,
        }
    }
    /// A byte that must be < `limit`.
    fn code(&mut self, limit: u8) -> Result<u8, ProtocolError> {
        let at = self.pos;
        let v = self.u8();
        if v < limit {
            Ok(v)
        } else {
            Err(self.bad_field(at))
        }
    }
    fn bool(&mut self) -> Result<bool, ProtocolError> {
        Ok(self.code(2)? == 1)
    }
    fn counters(&mut self) -> LinkCounters {
        LinkCounters {
            crc_errors: self.u32(),
            decode_errors: self.u32(),
            rejected_poses: self.u32(),
            stale_poses: self.u32(),
            dropped_bytes: self.u32(),
            tx_dropped: self.u32(),
            unauthenticated_frames: self.u32(),
        }
    }
    /// An `f32` slot that must hold all-zero bits (unused parameter).
    fn zero_f32(&mut self) -> Result<(), ProtocolError> {
        let at = self.pos;
        if self.u32() == 0 {
            Ok(())
        } else {
            Err(self.bad_field(at))
        }
    }
    fn done(&self) -> Result<(), ProtocolError> {
        if self.pos == self.buf.len() {
            Ok(())
        } else {
            Err(ProtocolError::BadLength {
                message_type: self.message_type,
                expected: self.pos,
                actual: self.buf.len(),
            })
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Bodies.

const TRAJ_PAPER_EXPERIMENT: u8 = 0;
const TRAJ_PAPER_SIMULATION: u8 = 1;
const TRAJ_LISSAJOUS: u8 = 2;
const TRAJ_CONSTANT: u8 = 3;
const HEADING_FIXED: u8 = 0;
const HEADING_TANGENT: u8 = 1;
const SAFETY_NONE: u8 = 0;
const SAFETY_ZERO_COMMAND: u8 = 1;
const SAFETY_DISARM: u8 = 2;
const ERROR_PREDICTION_EXPONENTIAL: u8 = 0;
const ERROR_PREDICTION_IN_FLIGHT: u8 = 1;

pub(super) fn write_host_body(m: &HostMessage, w: &mut Writer<'_>) {
    match m {
        HostMessage::Pose(p) => {
            w.u32(p.seq);
            w.u64(p.host_time_us);
            w.f32(p.x);
            w.f32(p.y);
            w.f32(p.psi);
            w.bool(p.valid);
        }
        HostMessage::Heartbeat { seq, host_time_us } => {
            w.u32(*seq);
            w.u64(*host_time_us);
        }
        HostMessage::Hello {
            host_nonce,
            virtual_time,
        } => {
            w.u64(*host_nonce);
            w.bool(*virtual_time);
        }
        HostMessage::StatusRequest { seq } => w.u32(*seq),
        HostMessage::Arm { cmd_seq }
        | HostMessage::Disarm { cmd_seq }
        | HostMessage::Stop { cmd_seq } => w.u16(*cmd_seq),
        HostMessage::StartTrajectory {
            cmd_seq,
            kind,
            start_time_us,
            initial_estimate,
        } => {
            w.u16(*cmd_seq);
            w.u64(*start_time_us);
            let mut params = [0.0f32; 9];
            let (code, heading) = match kind {
                TrajectoryKind::PaperExperiment => (TRAJ_PAPER_EXPERIMENT, HEADING_FIXED),
                TrajectoryKind::PaperSimulation => (TRAJ_PAPER_SIMULATION, HEADING_FIXED),
                TrajectoryKind::Lissajous(l) => {
                    params[..8]
                        .copy_from_slice(&[l.cx, l.cy, l.ax, l.ay, l.wx, l.wy, l.phx, l.phy]);
                    match l.heading {
                        HeadingSpec::Fixed(psi) => {
                            params[8] = psi;
                            (TRAJ_LISSAJOUS, HEADING_FIXED)
                        }
                        HeadingSpec::Tangent => (TRAJ_LISSAJOUS, HEADING_TANGENT),
                    }
                }
                TrajectoryKind::Constant { x, y, psi } => {
                    params[..3].copy_from_slice(&[*x, *y, *psi]);
                    (TRAJ_CONSTANT, HEADING_FIXED)
                }
            };
            w.u8(code);
            w.u8(heading);
            for p in params {
                w.f32(p);
            }
            w.bool(initial_estimate.is_some());
            w.f32x3(&initial_estimate.unwrap_or([0.0; 3]));
        }
        HostMessage::SetConfig { cmd_seq, config: c } => {
            w.u16(*cmd_seq);
            w.u16(c.delay_samples);
            w.u8(c.extended_states);
            w.u8(c.discretization);
            w.u8(c.controller);
            w.u8(c.predictor_stages);
            w.f32(c.sample_time);
            w.f32(c.damping);
            w.f32(c.natural_frequency);
            w.f32(c.extra_pole);
            w.f32x3(&c.tracking_gain);
            w.f32(c.max_vx);
            w.f32(c.max_vy);
            w.f32(c.max_w);
            w.f32(c.max_wheel_speed);
            w.f32(c.wheel_radius);
            w.f32(c.base_radius);
            w.f32(c.wheel_angle);
            w.f32(c.speed_kp);
            w.f32(c.speed_ki);
            w.f32(c.speed_ff);
            w.u8(c.telemetry_divider);
            w.bool(c.delay_estimation.is_some());
            let e = c.delay_estimation.map_or([0.0; 7], |e| {
                [
                    e.initial,
                    e.min,
                    e.max,
                    e.window,
                    e.max_rate,
                    e.min_confidence,
                    e.probe_amplitude,
                ]
            });
            for v in e {
                w.f32(v);
            }
            w.f32x3(&c.stage_gain);
            for q in c.predictor.terms {
                w.u8(u8::try_from(q).unwrap_or(u8::MAX));
            }
            w.f32x3(&c.predictor.filter_bandwidth);
            w.f32x3(&c.predictor.outer_bandwidth);
            w.u8(match c.error_prediction {
                ErrorPrediction::Exponential => ERROR_PREDICTION_EXPONENTIAL,
                ErrorPrediction::InFlight => ERROR_PREDICTION_IN_FLIGHT,
            });
            let blend = c.blend_start;
            w.bool(blend.is_some());
            let b = blend.map_or([0.0; 5], |b| {
                [
                    b.duration,
                    b.max_speed,
                    b.max_acceleration,
                    b.max_turn_rate,
                    b.max_angular_acceleration,
                ]
            });
            for v in b {
                w.f32(v);
            }
        }
    }
}

pub(super) fn write_board_body(m: &BoardMessage, w: &mut Writer<'_>) {
    match m {
        BoardMessage::Telemetry(t) => {
            w.u32(t.pose_seq);
            w.u32(t.step);
            w.u64(t.board_time_us);
            w.f32x3(&t.estimate);
            w.f32x3(&t.predicted_disturbance);
            w.f32x3(&t.command_unsaturated);
            w.f32x3(&t.command);
            w.f32x3(&t.applied);
            w.f32x3(&t.wheel_speeds);
            w.u16(t.state_flags);
            w.counters(&t.counters);
            w.u32(t.step_cost);
            w.f32(t.delay_estimate);
            w.f32(t.delay_confidence);
        }
        BoardMessage::SessionReply {
            host_nonce,
            boot_nonce,
            accepted,
            reason,
            state_flags,
            session,
            tag,
        } => {
            w.u64(*host_nonce);
            w.u64(*boot_nonce);
            w.bool(*accepted);
            w.u8(reason.code());
            w.u16(*state_flags);
            w.u32(*session);
            w.u64(*tag);
        }
        BoardMessage::StatusReport(st) => {
            w.u32(st.seq);
            w.u64(st.board_time_us);
            w.u16(st.state_flags);
            w.u64(st.session_nonce);
            w.u64(st.boot_nonce);
            w.u32(st.sessions);
            w.counters(&st.counters);
            let (kind, since) = match st.last_safety_event {
                None => (SAFETY_NONE, 0),
                Some(e) => (
                    match e.kind {
                        SafetyEventKind::ZeroCommand => SAFETY_ZERO_COMMAND,
                        SafetyEventKind::Disarm => SAFETY_DISARM,
                    },
                    e.since_valid_us,
                ),
            };
            w.u8(kind);
            w.u32(since);
        }
        BoardMessage::HeartbeatEcho {
            seq,
            board_time_us,
            state_flags,
        } => {
            w.u32(*seq);
            w.u64(*board_time_us);
            w.u16(*state_flags);
        }
        BoardMessage::Ack {
            cmd_seq,
            accepted,
            reason,
        } => {
            w.u16(*cmd_seq);
            w.bool(*accepted);
            w.u8(reason.code());
        }
    }
}

/// Checks that `body` has the exact length of `message_type`.
fn check_len(message_type: MessageType, body: &[u8]) -> Result<(), ProtocolError> {
    if body.len() == message_type.body_len() {
        Ok(())
    } else {
        Err(ProtocolError::BadLength {
            message_type: message_type.code(),
            expected: message_type.body_len(),
            actual: body.len(),
        })
    }
}

/// Parses a host → board body of type code `code`.
pub(super) fn parse_host_body(code: u8, body: &[u8]) -> Result<HostMessage, ProtocolError> {
    let message_type = match MessageType::from_code(code) {
        Some(t) if t.is_host_to_board() => t,
        _ => return Err(ProtocolError::UnknownType { message_type: code }),
    };
    check_len(message_type, body)?;
    let mut r = Reader {
        buf: body,
        pos: 0,
        message_type: code,
    };
    let m = match message_type {
        MessageType::Pose => HostMessage::Pose(PoseSample {
            seq: r.u32(),
            host_time_us: r.u64(),
            x: r.f32(),
            y: r.f32(),
            psi: r.f32(),
            valid: r.bool()?,
        }),
        MessageType::Heartbeat => HostMessage::Heartbeat {
            seq: r.u32(),
            host_time_us: r.u64(),
        },
        MessageType::Hello => HostMessage::Hello {
            host_nonce: r.u64(),
            virtual_time: r.bool()?,
        },
        MessageType::StatusRequest => HostMessage::StatusRequest { seq: r.u32() },
        MessageType::Arm => HostMessage::Arm { cmd_seq: r.u16() },
        MessageType::Disarm => HostMessage::Disarm { cmd_seq: r.u16() },
        MessageType::Stop => HostMessage::Stop { cmd_seq: r.u16() },
        MessageType::StartTrajectory => parse_start(&mut r)?,
        MessageType::SetConfig => {
            let cmd_seq = r.u16();
            let mut config = BoardConfig {
                delay_samples: r.u16(),
                extended_states: r.u8(),
                discretization: r.u8(),
                controller: r.u8(),
                predictor_stages: r.u8(),
                sample_time: r.f32(),
                damping: r.f32(),
                natural_frequency: r.f32(),
                extra_pole: r.f32(),
                tracking_gain: r.f32x3(),
                max_vx: r.f32(),
                max_vy: r.f32(),
                max_w: r.f32(),
                max_wheel_speed: r.f32(),
                wheel_radius: r.f32(),
                base_radius: r.f32(),
                wheel_angle: r.f32(),
                speed_kp: r.f32(),
                speed_ki: r.f32(),
                speed_ff: r.f32(),
                telemetry_divider: r.u8(),
                delay_estimation: None,
                stage_gain: [0.0; 3],
                predictor: PredictorSettings::taylor(),
                error_prediction: ErrorPrediction::Exponential,
                blend_start: None,
            };
            if r.bool()? {
                let mut v = [0.0f32; 7];
                for x in &mut v {
                    *x = r.f32();
                }
                config.delay_estimation = Some(DelayEstimationSettings {
                    initial: v[0],
                    min: v[1],
                    max: v[2],
                    window: v[3],
                    max_rate: v[4],
                    min_confidence: v[5],
                    probe_amplitude: v[6],
                });
            } else {
                for _ in 0..7 {
                    r.zero_f32()?;
                }
            }
            config.stage_gain = r.f32x3();
            config.predictor.terms = [r.u8(), r.u8(), r.u8()].map(usize::from);
            config.predictor.filter_bandwidth = r.f32x3();
            config.predictor.outer_bandwidth = r.f32x3();
            config.error_prediction =
                if r.code(ERROR_PREDICTION_IN_FLIGHT + 1)? == ERROR_PREDICTION_IN_FLIGHT {
                    ErrorPrediction::InFlight
                } else {
                    ErrorPrediction::Exponential
                };
            if r.bool()? {
                let mut v = [0.0f32; 5];
                for x in &mut v {
                    *x = r.f32();
                }
                config.blend_start = Some(BlendLimits {
                    duration: v[0],
                    max_speed: v[1],
                    max_acceleration: v[2],
                    max_turn_rate: v[3],
                    max_angular_acceleration: v[4],
                });
            } else {
                for _ in 0..5 {
                    r.zero_f32()?;
                }
            }
            HostMessage::SetConfig { cmd_seq, config }
        }
        MessageType::Telemetry
        | MessageType::HeartbeatEcho
        | MessageType::Ack
        | MessageType::SessionReply
        | MessageType::StatusReport => {
            return Err(ProtocolError::UnknownType { message_type: code })
        }
    };
    r.done()?;
    Ok(m)
}

fn parse_start(r: &mut Reader<'_>) -> Result<HostMessage, ProtocolError> {
    let cmd_seq = r.u16();
    let start_time_us = r.u64();
    let kind_at = r.pos;
    let code = r.code(TRAJ_CONSTANT + 1)?;
    let heading_at = r.pos;
    let heading = r.code(HEADING_TANGENT + 1)?;
    if heading == HEADING_TANGENT && code != TRAJ_LISSAJOUS {
        return Err(r.bad_field(heading_at));
    }
    // Number of parameter slots in use; the rest must be zero bits.
    let used = match code {
        TRAJ_LISSAJOUS if heading == HEADING_FIXED => 9,
        TRAJ_LISSAJOUS => 8,
        TRAJ_CONSTANT => 3,
        _ => 0,
    };
    let mut params = [0.0f32; 9];
    for (i, p) in params.iter_mut().enumerate() {
        if i < used {
            *p = r.f32();
        } else {
            r.zero_f32()?;
        }
    }
    let kind = match code {
        TRAJ_PAPER_EXPERIMENT => TrajectoryKind::PaperExperiment,
        TRAJ_PAPER_SIMULATION => TrajectoryKind::PaperSimulation,
        TRAJ_LISSAJOUS => TrajectoryKind::Lissajous(LissajousParams {
            cx: params[0],
            cy: params[1],
            ax: params[2],
            ay: params[3],
            wx: params[4],
            wy: params[5],
            phx: params[6],
            phy: params[7],
            heading: if heading == HEADING_TANGENT {
                HeadingSpec::Tangent
            } else {
                HeadingSpec::Fixed(params[8])
            },
        }),
        TRAJ_CONSTANT => TrajectoryKind::Constant {
            x: params[0],
            y: params[1],
            psi: params[2],
        },
        _ => return Err(r.bad_field(kind_at)),
    };
    let has_estimate = r.bool()?;
    let initial_estimate = if has_estimate {
        Some(r.f32x3())
    } else {
        for _ in 0..3 {
            r.zero_f32()?;
        }
        None
    };
    Ok(HostMessage::StartTrajectory {
        cmd_seq,
        kind,
        start_time_us,
        initial_estimate,
    })
}

/// Parses a board → host body of type code `code`.
pub(super) fn parse_board_body(code: u8, body: &[u8]) -> Result<BoardMessage, ProtocolError> {
    let message_type = match MessageType::from_code(code) {
        Some(t) if !t.is_host_to_board() => t,
        _ => return Err(ProtocolError::UnknownType { message_type: code }),
    };
    check_len(message_type, body)?;
    let mut r = Reader {
        buf: body,
        pos: 0,
        message_type: code,
    };
    let m = match message_type {
        MessageType::Telemetry => BoardMessage::Telemetry(Telemetry {
            pose_seq: r.u32(),
            step: r.u32(),
            board_time_us: r.u64(),
            estimate: r.f32x3(),
            predicted_disturbance: r.f32x3(),
            command_unsaturated: r.f32x3(),
            command: r.f32x3(),
            applied: r.f32x3(),
            wheel_speeds: r.f32x3(),
            state_flags: r.u16(),
            counters: r.counters(),
            step_cost: r.u32(),
            delay_estimate: r.f32(),
            delay_confidence: r.f32(),
        }),
        MessageType::SessionReply => {
            let host_nonce = r.u64();
            let boot_nonce = r.u64();
            let accepted = r.bool()?;
            let at = r.pos;
            let reason = AckReason::from_code(r.u8()).ok_or(r.bad_field(at))?;
            BoardMessage::SessionReply {
                host_nonce,
                boot_nonce,
                accepted,
                reason,
                state_flags: r.u16(),
                session: r.u32(),
                tag: r.u64(),
            }
        }
        MessageType::StatusReport => {
            let seq = r.u32();
            let board_time_us = r.u64();
            let state_flags = r.u16();
            let session_nonce = r.u64();
            let boot_nonce = r.u64();
            let sessions = r.u32();
            let counters = r.counters();
            let at = r.pos;
            let kind = r.code(SAFETY_DISARM + 1)?;
            let since_valid_us = r.u32();
            let last_safety_event = match kind {
                SAFETY_NONE if since_valid_us == 0 => None,
                SAFETY_NONE => return Err(r.bad_field(at + 1)),
                SAFETY_ZERO_COMMAND => Some(SafetyEvent {
                    kind: SafetyEventKind::ZeroCommand,
                    since_valid_us,
                }),
                _ => Some(SafetyEvent {
                    kind: SafetyEventKind::Disarm,
                    since_valid_us,
                }),
            };
            BoardMessage::StatusReport(BoardStatus {
                seq,
                board_time_us,
                state_flags,
                session_nonce,
                boot_nonce,
                sessions,
                counters,
                last_safety_event,
            })
        }
        MessageType::HeartbeatEcho => BoardMessage::HeartbeatEcho {
            seq: r.u32(),
            board_time_us: r.u64(),
            state_flags: r.u16(),
        },
        MessageType::Ack => {
            let cmd_seq = r.u16();
            let accepted = r.bool()?;
            let at = r.pos;
            let reason = AckReason::from_code(r.u8()).ok_or(r.bad_field(at))?;
            BoardMessage::Ack {
                cmd_seq,
                accepted,
                reason,
            }
        }
        _ => return Err(ProtocolError::UnknownType { message_type: code }),
    };
    r.done()?;
    Ok(m)
}
