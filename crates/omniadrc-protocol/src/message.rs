//! The messages, their type codes and their body layouts (see the tables in the module header
//! of [`protocol`](super)). Encoding and parsing of the bodies only; the envelope (version, type,
//! CRC, COBS) is in [`frame`](super::frame).
//!
//! Each body is declared once, below the types ("The body declarations"): `message_schema!`
//! lists the variants of [`HostMessage`] and [`BoardMessage`], `schema!` the structs, each with
//! its fields in wire order and their kind (a [`Visitor`] method). The little-endian `Writer`
//! and `Reader` here, the [`Layout`] of the tests and the Python bindings' dict writer and
//! reader all walk these declarations; none lists a field of its own.
//!
//! Parsing rule: numeric fields (integers, `f32` with any bit pattern, NaN included, and the
//! configuration codes that the board interprets) are taken as they are; range checks are the
//! receiver's job ([`validate_pose`](super::validate_pose), [`BoardConfig::check`]). Bytes that
//! select the structure of a message (trajectory kind, heading mode, `bool`/option flags, ack
//! reason) must hold a defined code, and unused parameter slots must be all-zero bits, else
//! [`ProtocolError::BadField`]. So every accepted body is the one encoding of its message.

use super::schema::{width_of, Code, FieldLayout, Layout, Schema, Visitor, Zeroed};
use super::ProtocolError;
use crate::settings::{
    BlendLimits, ControllerKind, DelayEstimationSettings, ErrorPrediction, PredictorSettings,
};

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

    /// The snake_case name (the `"type"` of a message dict in Python).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Pose => "pose",
            Self::Heartbeat => "heartbeat",
            Self::Hello => "hello",
            Self::StatusRequest => "status_request",
            Self::Arm => "arm",
            Self::Disarm => "disarm",
            Self::StartTrajectory => "start_trajectory",
            Self::Stop => "stop",
            Self::SetConfig => "set_config",
            Self::Telemetry => "telemetry",
            Self::HeartbeatEcho => "heartbeat_echo",
            Self::Ack => "ack",
            Self::SessionReply => "session",
            Self::StatusReport => "status",
        }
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

    /// Walks the declared layout of the body ([`schema`](super::schema)): calls `out` per
    /// field, in wire order, and returns the body length it adds up to (the tests check it
    /// against [`body_len`](Self::body_len) and the module header's tables).
    pub fn layout(self, out: impl FnMut(FieldLayout)) -> usize {
        let mut l = Layout::new(out);
        if let Some(mut m) = HostMessage::zeroed(self) {
            let Ok(()) = m.visit_body(&mut l);
        } else if let Some(mut m) = BoardMessage::zeroed(self) {
            let Ok(()) = m.visit_body(&mut l);
        }
        l.len()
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
pub const SET_CONFIG_BODY_LEN: usize = 175;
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

/// Parameter slots of `StartTrajectory` (`params`, 9 × f32).
pub const TRAJECTORY_SLOTS: usize = 9;
/// Codes of the `heading` byte of `StartTrajectory` ([`HeadingSpec`]).
pub mod heading_code {
    /// [`HeadingSpec::Fixed`](super::HeadingSpec::Fixed): ψ* in the slot after the parameters.
    pub const FIXED: u8 = 0;
    /// [`HeadingSpec::Tangent`](super::HeadingSpec::Tangent) (the slot stays zero).
    pub const TANGENT: u8 = 1;
}
use heading_code::{FIXED as HEADING_FIXED, TANGENT as HEADING_TANGENT};

/// How a [`TrajectoryKind`] fills the `StartTrajectory` body: its wire `code` (the `kind`
/// byte), its `name` (Python's `"kind"`), the names of its parameters in slot order and whether
/// a heading follows them (`heading` byte 0 = fixed, its ψ in the next slot; 1 = tangent, slot
/// unused). Every slot past those is all-zero bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrajectoryShape {
    /// Wire code of the `kind` byte.
    pub code: u8,
    /// snake_case name.
    pub name: &'static str,
    /// Parameter names, in slot order (m, rad/s, rad as in [`LissajousParams`]).
    pub params: &'static [&'static str],
    /// A heading follows (only Lissajous: fixed ψ or tangent); without, `heading` must be 0.
    pub heading: bool,
}

/// The trajectory kinds on the wire, in code order.
pub const TRAJECTORY_SHAPES: [TrajectoryShape; 4] = [
    TrajectoryShape {
        code: 0,
        name: "paper_experiment",
        params: &[],
        heading: false,
    },
    TrajectoryShape {
        code: 1,
        name: "paper_simulation",
        params: &[],
        heading: false,
    },
    TrajectoryShape {
        code: 2,
        name: "lissajous",
        params: &["cx", "cy", "ax", "ay", "wx", "wy", "phx", "phy"],
        heading: true,
    },
    TrajectoryShape {
        code: 3,
        name: "constant",
        params: &["x", "y", "psi"],
        heading: false,
    },
];

impl TrajectoryShape {
    /// The shape of a wire code.
    pub fn of_code(code: u8) -> Option<&'static Self> {
        TRAJECTORY_SHAPES.get(usize::from(code))
    }
}

impl TrajectoryKind {
    /// The wire `kind` code, `heading` code and parameter slots (unused ones 0.0), as laid
    /// out by [`TRAJECTORY_SHAPES`].
    pub fn wire_slots(&self) -> (u8, u8, [f32; TRAJECTORY_SLOTS]) {
        let mut p = [0.0f32; TRAJECTORY_SLOTS];
        match *self {
            Self::PaperExperiment => (0, HEADING_FIXED, p),
            Self::PaperSimulation => (1, HEADING_FIXED, p),
            Self::Lissajous(l) => {
                p[..8].copy_from_slice(&[l.cx, l.cy, l.ax, l.ay, l.wx, l.wy, l.phx, l.phy]);
                match l.heading {
                    HeadingSpec::Fixed(psi) => {
                        p[8] = psi;
                        (2, HEADING_FIXED, p)
                    }
                    HeadingSpec::Tangent => (2, HEADING_TANGENT, p),
                }
            }
            Self::Constant { x, y, psi } => {
                p[..3].copy_from_slice(&[x, y, psi]);
                (3, HEADING_FIXED, p)
            }
        }
    }

    /// The trajectory of wire codes and slots ([`wire_slots`](Self::wire_slots)'s inverse);
    /// an undefined `kind` code gives `PaperExperiment` (the reader refuses it before), a
    /// `heading` code other than 1 is fixed.
    pub fn from_wire_slots(kind: u8, heading: u8, p: &[f32; TRAJECTORY_SLOTS]) -> Self {
        match kind {
            1 => Self::PaperSimulation,
            2 => Self::Lissajous(LissajousParams {
                cx: p[0],
                cy: p[1],
                ax: p[2],
                ay: p[3],
                wx: p[4],
                wy: p[5],
                phx: p[6],
                phy: p[7],
                heading: if heading == HEADING_TANGENT {
                    HeadingSpec::Tangent
                } else {
                    HeadingSpec::Fixed(p[8])
                },
            }),
            3 => Self::Constant {
                x: p[0],
                y: p[1],
                psi: p[2],
            },
            _ => Self::PaperExperiment,
        }
    }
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

/// Names of the [`controller_code`]s (the core's one controller table, [`ControllerKind`]).
pub const CONTROLLER_NAMES: [(&str, u8); 4] = {
    let k = ControllerKind::ALL;
    [
        (k[0].name(), k[0].wire_code()),
        (k[1].name(), k[1].wire_code()),
        (k[2].name(), k[2].wire_code()),
        (k[3].name(), k[3].wire_code()),
    ]
};

/// Names of the [`discretization_code`]s.
pub const DISCRETIZATION_NAMES: [(&str, u8); 2] = [
    ("exact", discretization_code::EXACT),
    ("euler", discretization_code::EULER),
];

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
    /// per axis (three `u8`, 1 ..= `MAX_EXTENDED_STATES`, clamped to p; a count above 255 is
    /// sent as 255), then the filter and outer-filter bandwidths, rad/s (3 + 3 `f32`, ≥ 0,
    /// 0 = none), then the oscillator model's frequency ω, rad/s (`f32`, 0 = off). The host resolves `predictor.mode = auto` with the core's rule
    /// (`predictor_design::automatic_settings`) and sends the result, so board and simulator
    /// run the same predictor.
    pub predictor: PredictorSettings,
    /// How the tracking error is predicted over the delay (`ControllerConfig::error_prediction`);
    /// on the wire a code byte: 0 exponential, 1 in-flight.
    pub error_prediction: ErrorPrediction,
    /// Where the reference starts (`ControllerConfig::reference_start`): `Some` = blend from
    /// the first measured pose with these limits, `None` = the curve from t = 0. On the wire a
    /// flag and the five [`BlendLimits`] `f32` (s, m/s, m/s², rad/s, rad/s²), all-zero bits
    /// for the curve.
    pub blend_start: Option<BlendLimits>,
    /// Cut-off of the proposed controller's command filter, rad/s
    /// (`ControllerConfig::command_filter`: a first-order low-pass on the feedback part of
    /// the command, `K ε(t + τ) + F̂(t + τ)`); 0 = no filter. One `f32`, checked by the core
    /// (finite and ≥ 0).
    pub command_filter: f32,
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
    /// against it ([`auth`](crate::auth)).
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

    /// The snake_case name (the `"reason"` of an `ack` dict in Python).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::BadVersion => "bad_version",
            Self::UnknownType => "unknown_type",
            Self::BadLength => "bad_length",
            Self::BadField => "bad_field",
            Self::NotArmed => "not_armed",
            Self::AlreadyArmed => "already_armed",
            Self::NotConfigured => "not_configured",
            Self::InvalidConfig => "invalid_config",
            Self::DelayTooLong => "delay_too_long",
            Self::Busy => "busy",
            Self::NotRunning => "not_running",
            Self::Fault => "fault",
            Self::LinkDown => "link_down",
            Self::NoSession => "no_session",
            Self::SessionBusy => "session_busy",
            Self::CmdSeqReused => "cmd_seq_reused",
            Self::Unauthenticated => "unauthenticated",
            Self::NoKey => "no_key",
        }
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

impl Zeroed for AckReason {
    fn zeroed() -> Self {
        Self::Ok
    }
}

impl Code for AckReason {
    const ALL: &'static [Self] = &Self::ALL;
    fn code(self) -> u8 {
        self as u8
    }
    fn name(self) -> &'static str {
        AckReason::name(self)
    }
    fn from_code(code: u8) -> Option<Self> {
        AckReason::from_code(code)
    }
}

impl Zeroed for SafetyEventKind {
    fn zeroed() -> Self {
        Self::ZeroCommand
    }
}

/// Wire codes 1 and 2 (`last_safety_kind`; 0 is "no event", see [`BoardStatus`]).
impl Code for SafetyEventKind {
    const ALL: &'static [Self] = &[Self::ZeroCommand, Self::Disarm];
    fn code(self) -> u8 {
        match self {
            Self::ZeroCommand => 1,
            Self::Disarm => 2,
        }
    }
    fn name(self) -> &'static str {
        match self {
            Self::ZeroCommand => "zero_command",
            Self::Disarm => "disarm",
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
// The body declarations: every body's fields, once, in wire order (see [`schema`](super::schema)).

/// The name of a field: its identifier, or the string given with `as`.
macro_rules! field_name {
    ($field:ident) => {
        stringify!($field)
    };
    ($field:ident $key:literal) => {
        $key
    };
}

/// Declares the wire layout of a struct: `Type { field: kind, field as "key": kind(arg), … }`
/// in wire order, `kind` a [`Visitor`] method. Implements [`Schema`] and [`Zeroed`]; both
/// destructure the struct exhaustively, so a declaration that misses a field does not compile.
macro_rules! schema {
    ($ty:ty { $($field:ident $(as $key:literal)? : $kind:ident $(($($arg:expr),*))?),* $(,)? }) => {
        impl Schema for $ty {
            #[inline]
            fn visit<V: Visitor>(&mut self, v: &mut V) -> Result<(), V::Error> {
                let Self { $($field),* } = self;
                $( v.$kind(field_name!($field $($key)?), $field $(, $($arg),*)?)?; )*
                Ok(())
            }
        }
        impl Zeroed for $ty {
            #[inline]
            fn zeroed() -> Self {
                Self { $($field: Zeroed::zeroed()),* }
            }
        }
    };
}

/// Declares the bodies of a message enum whose variant names are the [`MessageType`] names:
/// `Variant(inner)` for a variant that wraps a [`Schema`] struct, `Variant { field: kind, … }`
/// for one with inline fields (as in [`schema!`]). Generates `visit_body` (encode, dicts),
/// `read_body` (the reader builds the message field by field) and `zeroed`.
macro_rules! message_schema {
    ($enum:ident { $($variant:ident $body:tt),* $(,)? }) => {
        impl $enum {
            /// Visits the fields of the message's body, in wire order.
            #[inline]
            pub fn visit_body<V: Visitor>(&mut self, v: &mut V) -> Result<(), V::Error> {
                match self {
                    $( message_schema!(@pattern $enum $variant $body) => {
                        message_schema!(@visit v $body);
                    } )*
                }
                Ok(())
            }

            /// The message of type `message_type` built field by field by a reading visitor
            /// (in wire order); `other` is the error for a type of the other direction.
            #[inline]
            pub fn read_body<V: Visitor>(
                message_type: MessageType,
                v: &mut V,
                other: V::Error,
            ) -> Result<Self, V::Error> {
                Ok(match message_type {
                    $( MessageType::$variant => message_schema!(@read v $enum $variant $body), )*
                    #[allow(unreachable_patterns)]
                    _ => return Err(other),
                })
            }

            /// The message of type `message_type` with all-zero fields (what a reader fills),
            /// `None` for a type of the other direction.
            #[inline]
            pub fn zeroed(message_type: MessageType) -> Option<Self> {
                match message_type {
                    $( MessageType::$variant => Some(message_schema!(@zero $enum $variant $body)), )*
                    #[allow(unreachable_patterns)]
                    _ => None,
                }
            }
        }
    };
    (@pattern $enum:ident $variant:ident ($inner:ident)) => { $enum::$variant($inner) };
    (@pattern $enum:ident $variant:ident { $($field:ident $(as $key:literal)? : $kind:ident $(($($arg:expr),*))?),* $(,)? }) => {
        $enum::$variant { $($field),* }
    };
    (@visit $v:ident ($inner:ident)) => { $inner.visit($v)? };
    (@visit $v:ident { $($field:ident $(as $key:literal)? : $kind:ident $(($($arg:expr),*))?),* $(,)? }) => {
        $( $v.$kind(field_name!($field $($key)?), $field $(, $($arg),*)?)?; )*
    };
    (@read $v:ident $enum:ident $variant:ident ($inner:ident)) => {{
        let mut $inner = Zeroed::zeroed();
        Schema::visit(&mut $inner, $v)?;
        $enum::$variant($inner)
    }};
    (@read $v:ident $enum:ident $variant:ident { $($field:ident $(as $key:literal)? : $kind:ident $(($($arg:expr),*))?),* $(,)? }) => {{
        $( let mut $field = Zeroed::zeroed(); )*
        $( $v.$kind(field_name!($field $($key)?), &mut $field $(, $($arg),*)?)?; )*
        $enum::$variant { $($field),* }
    }};
    (@zero $enum:ident $variant:ident ($inner:ident)) => { $enum::$variant(Zeroed::zeroed()) };
    (@zero $enum:ident $variant:ident { $($field:ident $(as $key:literal)? : $kind:ident $(($($arg:expr),*))?),* $(,)? }) => {
        $enum::$variant { $($field: Zeroed::zeroed()),* }
    };
}

message_schema!(HostMessage {
    Pose(pose),
    Heartbeat { seq: u32, host_time_us: u64 },
    Hello { host_nonce: u64, virtual_time: bool },
    StatusRequest { seq: u32 },
    Arm { cmd_seq: u16 },
    Disarm { cmd_seq: u16 },
    StartTrajectory {
        cmd_seq: u16,
        start_time_us: u64,
        kind as "trajectory": trajectory,
        initial_estimate: option_f32x3("has_initial_estimate"),
    },
    Stop { cmd_seq: u16 },
    SetConfig { cmd_seq: u16, config: nested },
});

message_schema!(BoardMessage {
    Telemetry(telemetry),
    HeartbeatEcho { seq: u32, board_time_us: u64, state_flags: u16 },
    Ack { cmd_seq: u16, accepted: bool, reason: code },
    SessionReply {
        host_nonce: u64,
        boot_nonce: u64,
        accepted: bool,
        reason: code,
        state_flags: u16,
        session: u32,
        tag: u64,
    },
    StatusReport(status),
});

schema!(PoseSample {
    seq: u32,
    host_time_us: u64,
    x: f32,
    y: f32,
    psi: f32,
    valid: bool,
});

schema!(BoardConfig {
    delay_samples: u16,
    extended_states: u8,
    discretization: named_u8(&DISCRETIZATION_NAMES),
    controller: named_u8(&CONTROLLER_NAMES),
    predictor_stages: u8,
    sample_time: f32,
    damping: f32,
    natural_frequency: f32,
    extra_pole: f32,
    tracking_gain: f32x3,
    max_vx: f32,
    max_vy: f32,
    max_w: f32,
    max_wheel_speed: f32,
    wheel_radius: f32,
    base_radius: f32,
    wheel_angle: f32,
    speed_kp: f32,
    speed_ki: f32,
    speed_ff: f32,
    telemetry_divider: u8,
    delay_estimation: option("has_delay_estimation"),
    stage_gain: f32x3,
    predictor: nested,
    error_prediction: code,
    blend_start: option("has_blend_start"),
    command_filter: f32,
});

schema!(BlendLimits {
    duration: f32,
    max_speed: f32,
    max_acceleration: f32,
    max_turn_rate: f32,
    max_angular_acceleration: f32,
});

impl Zeroed for PredictorSettings {
    fn zeroed() -> Self {
        Self {
            terms: [0; 3],
            filter_bandwidth: [0.0; 3],
            outer_bandwidth: [0.0; 3],
            oscillator: 0.0,
        }
    }
}

impl Schema for PredictorSettings {
    /// `terms` (three `u8`; a count above 255, which validation refuses anyway, as 255),
    /// `filter_bandwidth`, `outer_bandwidth` (three `f32` each), `oscillator` (`f32`, rad/s).
    #[inline]
    fn visit<V: Visitor>(&mut self, v: &mut V) -> Result<(), V::Error> {
        let mut terms = self.terms.map(|q| u8::try_from(q).unwrap_or(u8::MAX));
        v.u8x3("terms", &mut terms)?;
        self.terms = terms.map(usize::from);
        v.f32x3("filter_bandwidth", &mut self.filter_bandwidth)?;
        v.f32x3("outer_bandwidth", &mut self.outer_bandwidth)?;
        v.f32("oscillator", &mut self.oscillator)
    }
}

impl Zeroed for ErrorPrediction {
    fn zeroed() -> Self {
        Self::Exponential
    }
}

impl Code for ErrorPrediction {
    const ALL: &'static [Self] = &[Self::Exponential, Self::InFlight];
    fn code(self) -> u8 {
        match self {
            Self::Exponential => 0,
            Self::InFlight => 1,
        }
    }
    /// The scenario's spelling (`controller.error_prediction`).
    fn name(self) -> &'static str {
        match self {
            Self::Exponential => "exponential",
            Self::InFlight => "in-flight",
        }
    }
}

schema!(DelayEstimationSettings {
    initial: f32,
    min: f32,
    max: f32,
    window: f32,
    max_rate: f32,
    min_confidence: f32,
    probe_amplitude: f32,
});

schema!(Telemetry {
    pose_seq: u32,
    step: u32,
    board_time_us: u64,
    estimate: f32x3,
    predicted_disturbance: f32x3,
    command_unsaturated: f32x3,
    command: f32x3,
    applied: f32x3,
    wheel_speeds: f32x3,
    state_flags: u16,
    counters: nested,
    step_cost: u32,
    delay_estimate: f32,
    delay_confidence: f32,
});

schema!(LinkCounters {
    crc_errors: u32,
    decode_errors: u32,
    rejected_poses: u32,
    stale_poses: u32,
    dropped_bytes: u32,
    tx_dropped: u32,
    unauthenticated_frames: u32,
});

schema!(BoardStatus {
    seq: u32,
    board_time_us: u64,
    state_flags: u16,
    session_nonce: u64,
    boot_nonce: u64,
    sessions: u32,
    counters: nested,
    last_safety_event: tagged_option,
});

schema!(SafetyEvent {
    kind: code,
    since_valid_us: u32,
});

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

    #[inline]
    fn bytes(&mut self, b: &[u8]) {
        match self.buf.get_mut(self.pos..self.pos.saturating_add(b.len())) {
            Some(dst) => {
                dst.copy_from_slice(b);
                self.pos += b.len();
            }
            None => self.overflow = true,
        }
    }

    #[inline]
    pub(super) fn put_u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }

    #[inline]
    fn put_f32(&mut self, v: f32) {
        self.bytes(&v.to_bits().to_le_bytes());
    }

    /// `n` zero bytes (an absent option's fields).
    fn zeros(&mut self, n: usize) {
        for _ in 0..n {
            self.put_u8(0);
        }
    }

    /// Bytes written, or None if the buffer was too small.
    pub(super) fn finish(&self) -> Option<usize> {
        (!self.overflow).then_some(self.pos)
    }
}

/// The fixed-width little-endian kinds of a visitor: `$body` with `$v: &mut $t`.
macro_rules! fixed_width_kinds {
    ($($t:ident),* => |$s:ident, $v:ident| $body:expr) => {
        $(
            #[inline]
            fn $t(&mut self, _: &'static str, $v: &mut $t) -> Result<(), Self::Error> {
                let $s = self;
                $body;
                Ok(())
            }
        )*
    };
}

impl Visitor for Writer<'_> {
    type Error = core::convert::Infallible;
    fixed_width_kinds!(u8, u16, u32, u64, f32 => |w, v| w.bytes(&v.to_le_bytes()));
    #[inline]
    fn f32x3(&mut self, _: &'static str, v: &mut [f32; 3]) -> Result<(), Self::Error> {
        for &x in v.iter() {
            self.put_f32(x);
        }
        Ok(())
    }
    #[inline]
    fn bool(&mut self, _: &'static str, v: &mut bool) -> Result<(), Self::Error> {
        self.put_u8(u8::from(*v));
        Ok(())
    }
    #[inline]
    fn code<C: Code>(&mut self, _: &'static str, v: &mut C) -> Result<(), Self::Error> {
        self.put_u8(v.code());
        Ok(())
    }
    fn option<T: Schema>(
        &mut self,
        _: &'static str,
        v: &mut Option<T>,
        _: &'static str,
    ) -> Result<(), Self::Error> {
        self.put_u8(u8::from(v.is_some()));
        match v {
            Some(t) => t.visit(self),
            None => {
                self.zeros(width_of::<T>());
                Ok(())
            }
        }
    }
    fn option_f32x3(
        &mut self,
        name: &'static str,
        v: &mut Option<[f32; 3]>,
        _: &'static str,
    ) -> Result<(), Self::Error> {
        self.put_u8(u8::from(v.is_some()));
        self.f32x3(name, &mut v.unwrap_or([0.0; 3]))
    }
    fn tagged_option<T: Schema>(
        &mut self,
        _: &'static str,
        v: &mut Option<T>,
    ) -> Result<(), Self::Error> {
        match v {
            Some(t) => t.visit(self),
            None => {
                self.zeros(width_of::<T>());
                Ok(())
            }
        }
    }
    fn trajectory(&mut self, _: &'static str, v: &mut TrajectoryKind) -> Result<(), Self::Error> {
        let (code, heading, params) = v.wire_slots();
        self.put_u8(code);
        self.put_u8(heading);
        for p in params {
            self.put_f32(p);
        }
        Ok(())
    }
}

/// `from_le_bytes` of the fixed-width kinds, for the reader's one generic body.
trait FromLe<const N: usize> {
    fn from_le(b: [u8; N]) -> Self;
}

macro_rules! from_le {
    ($($t:ident),*) => {
        $(impl FromLe<{ core::mem::size_of::<$t>() }> for $t {
            #[inline]
            fn from_le(b: [u8; core::mem::size_of::<$t>()]) -> Self {
                $t::from_le_bytes(b)
            }
        })*
    };
}
from_le!(u8, u16, u32, u64, f32);

/// Reads little-endian fields from a body whose exact length was checked beforehand.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    message_type: u8,
}

impl<'a> Reader<'a> {
    #[inline]
    fn array<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        if let Some(src) = self.buf.get(self.pos..self.pos.saturating_add(N)) {
            a.copy_from_slice(src);
        }
        self.pos = self.pos.saturating_add(N);
        a
    }
    #[inline]
    fn get_u8(&mut self) -> u8 {
        self.array::<1>()[0]
    }
    #[inline]
    fn get_f32(&mut self) -> f32 {
        f32::from_bits(u32::from_le_bytes(self.array()))
    }
    #[cold]
    #[inline(never)]
    fn bad_field(&self, offset: usize) -> ProtocolError {
        ProtocolError::BadField {
            message_type: self.message_type,
            offset,
        }
    }
    /// A byte that must be < `limit`.
    #[inline]
    fn limited(&mut self, limit: u8) -> Result<u8, ProtocolError> {
        let at = self.pos;
        let v = self.get_u8();
        if v < limit {
            Ok(v)
        } else {
            Err(self.bad_field(at))
        }
    }
    /// An `f32` slot that must hold all-zero bits (unused parameter).
    fn zero_f32(&mut self) -> Result<(), ProtocolError> {
        let at = self.pos;
        if u32::from_le_bytes(self.array()) == 0 {
            Ok(())
        } else {
            Err(self.bad_field(at))
        }
    }
    /// The fields of an absent `T`: all-zero bits, else a `BadField` at the first field (the
    /// first element of an array) that is not.
    fn zero_fields<T: Schema>(&mut self) -> Result<(), ProtocolError> {
        let start = self.pos;
        let buf = self.buf;
        let mut bad = None;
        let mut layout = Layout::new(|f: FieldLayout| {
            if f.group || bad.is_some() {
                return;
            }
            let mut at = start + f.offset;
            while at < start + f.offset + f.width {
                let nonzero = buf
                    .get(at..at + f.element)
                    .is_none_or(|b| b.iter().any(|&x| x != 0));
                if nonzero {
                    bad = Some(at);
                    return;
                }
                at += f.element;
            }
        });
        let _ = T::zeroed().visit(&mut layout);
        self.pos = start + layout.len();
        match bad {
            Some(at) => Err(self.bad_field(at)),
            None => Ok(()),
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

impl Visitor for Reader<'_> {
    type Error = ProtocolError;
    fixed_width_kinds!(u8, u16, u32, u64, f32 => |r, v| *v = FromLe::from_le(r.array()));
    #[inline]
    fn f32x3(&mut self, _: &'static str, v: &mut [f32; 3]) -> Result<(), Self::Error> {
        for x in v.iter_mut() {
            *x = self.get_f32();
        }
        Ok(())
    }
    #[inline]
    fn bool(&mut self, _: &'static str, v: &mut bool) -> Result<(), Self::Error> {
        *v = self.limited(2)? == 1;
        Ok(())
    }
    #[inline]
    fn code<C: Code>(&mut self, _: &'static str, v: &mut C) -> Result<(), Self::Error> {
        let at = self.pos;
        *v = C::from_code(self.get_u8()).ok_or(self.bad_field(at))?;
        Ok(())
    }
    fn option<T: Schema>(
        &mut self,
        _: &'static str,
        v: &mut Option<T>,
        _: &'static str,
    ) -> Result<(), Self::Error> {
        *v = if self.limited(2)? == 1 {
            let mut t = T::zeroed();
            t.visit(self)?;
            Some(t)
        } else {
            self.zero_fields::<T>()?;
            None
        };
        Ok(())
    }
    fn option_f32x3(
        &mut self,
        name: &'static str,
        v: &mut Option<[f32; 3]>,
        _: &'static str,
    ) -> Result<(), Self::Error> {
        *v = if self.limited(2)? == 1 {
            let mut x = [0.0; 3];
            self.f32x3(name, &mut x)?;
            Some(x)
        } else {
            for _ in 0..3 {
                self.zero_f32()?;
            }
            None
        };
        Ok(())
    }
    fn tagged_option<T: Schema>(
        &mut self,
        _: &'static str,
        v: &mut Option<T>,
    ) -> Result<(), Self::Error> {
        *v = if self.buf.get(self.pos) == Some(&0) {
            self.zero_fields::<T>()?;
            None
        } else {
            let mut t = T::zeroed();
            t.visit(self)?;
            Some(t)
        };
        Ok(())
    }
    fn trajectory(&mut self, _: &'static str, v: &mut TrajectoryKind) -> Result<(), Self::Error> {
        let kind_at = self.pos;
        let code = self.limited(TRAJECTORY_SHAPES.len() as u8)?;
        let heading_at = self.pos;
        let heading = self.limited(HEADING_TANGENT + 1)?;
        let Some(shape) = TrajectoryShape::of_code(code) else {
            return Err(self.bad_field(kind_at));
        };
        if heading == HEADING_TANGENT && !shape.heading {
            return Err(self.bad_field(heading_at));
        }
        // Slots in use: the parameters, then the fixed heading; the rest must be zero bits.
        let used = shape.params.len() + usize::from(shape.heading && heading == HEADING_FIXED);
        let mut params = [0.0f32; TRAJECTORY_SLOTS];
        for (i, p) in params.iter_mut().enumerate() {
            if i < used {
                *p = self.get_f32();
            } else {
                self.zero_f32()?;
            }
        }
        *v = TrajectoryKind::from_wire_slots(code, heading, &params);
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Bodies.

pub(super) fn write_host_body(m: &HostMessage, w: &mut Writer<'_>) {
    let mut m = *m;
    let Ok(()) = m.visit_body(w);
}

pub(super) fn write_board_body(m: &BoardMessage, w: &mut Writer<'_>) {
    let mut m = *m;
    let Ok(()) = m.visit_body(w);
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
    let unknown = ProtocolError::UnknownType { message_type: code };
    let message_type = MessageType::from_code(code).ok_or(unknown)?;
    if !message_type.is_host_to_board() {
        return Err(unknown);
    }
    check_len(message_type, body)?;
    let mut r = Reader {
        buf: body,
        pos: 0,
        message_type: code,
    };
    let m = HostMessage::read_body(message_type, &mut r, unknown)?;
    r.done()?;
    Ok(m)
}

/// Parses a board → host body of type code `code`.
pub(super) fn parse_board_body(code: u8, body: &[u8]) -> Result<BoardMessage, ProtocolError> {
    let unknown = ProtocolError::UnknownType { message_type: code };
    let message_type = MessageType::from_code(code).ok_or(unknown)?;
    if message_type.is_host_to_board() {
        return Err(unknown);
    }
    check_len(message_type, body)?;
    let mut r = Reader {
        buf: body,
        pos: 0,
        message_type: code,
    };
    let m = BoardMessage::read_body(message_type, &mut r, unknown)?;
    r.done()?;
    Ok(m)
}
