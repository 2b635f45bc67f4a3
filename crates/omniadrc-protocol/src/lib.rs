//! The wire protocol between the host and the board: framing, integrity check, messages.
//!
//! This header is the protocol reference. One implementation serves the firmware (`no_std`,
//! no heap) and, through the pyo3 module, Python; there is no second implementation.
//!
//! # Frame
//!
//! ```text
//! payload = [version u8][type u8][body …][crc u32 LE]      (board → host: 6 + body bytes)
//! payload = [version u8][type u8][body …][counter u32 LE][tag u64 LE][crc u32 LE]
//!                                                          (host → board: 18 + body bytes)
//! frame   = COBS(payload) 0x00                             (payload + 2 bytes, ≤ MAX_FRAME)
//! ```
//!
//! Host → board frames carry the link authentication's trailer ([`auth`]: a SipHash-2-4 tag
//! under a key derived from the pre-shared key, and a counter that must increase within a
//! session); the board acts on none that does not verify (`unauthenticated_frames`).
//!
//! | field | bytes | meaning |
//! |---|---|---|
//! | version | 1 | [`PROTOCOL_VERSION`] = 7 |
//! | type | 1 | [`MessageType`] code; host → board `< 0x80`, board → host `≥ 0x80` |
//! | body | fixed per type | little-endian fields, tables below |
//! | counter, tag | 4 + 8 | host → board only: [`auth`] |
//! | crc | 4 | CRC-32/ISO-HDLC of everything before it, little-endian |
//!
//! - **COBS** ([`cobs`]) removes every zero from the payload; `0x00` only ever delimits frames.
//!   Payloads of at most 254 bytes cost exactly one byte of overhead. The decoder accepts only
//!   the canonical encoding, so decoding is injective.
//! - **CRC** ([`crc`]): CRC-32/ISO-HDLC, poly `0x04C11DB7` (reflected `0xEDB88320`), init
//!   `0xFFFFFFFF`, refin = refout = true, xorout `0xFFFFFFFF`, check("123456789") =
//!   `0xCBF43926`; 256-entry const table. Chosen over CRC-16 because a flipped COBS code byte
//!   re-parses the rest of the frame into an arbitrary error pattern, which a CRC-16 lets
//!   through with probability 2⁻¹⁶ (a long fuzz campaign would eventually hit one); with
//!   CRC-32 it is 2⁻³², on top of the exact length check. Errors inside the payload of up to
//!   4 bits, and bursts of up to 32 bits, are always detected (Hamming distance 5 up to 2974
//!   data bits).
//! - **Sizes**: [`MAX_PAYLOAD`] = 193 bytes (largest message: a signed SetConfig, 193;
//!   telemetry 136), [`MAX_FRAME`] = 195 bytes; [`MIN_PAYLOAD`] = 6. Every message has one exact body length.
//! - **Delimiters**: the encoder writes only the trailing `0x00`. Extra zeros are idle fill and
//!   are ignored, so a sender may also send a leading `0x00` after opening the port to close any
//!   garbage the receiver holds.
//!
//! # Messages
//!
//! | type | code | direction | body | payload | frame | acked |
//! |---|---|---|---|---|---|---|
//! | Pose | `0x01` | host → board | 25 | 43 | 45 | no (telemetry answers) |
//! | Heartbeat | `0x02` | host → board | 12 | 30 | 32 | HeartbeatEcho |
//! | Hello | `0x03` | host → board | 9 | 27 | 29 | SessionReply |
//! | StatusRequest | `0x04` | host → board | 4 | 22 | 24 | StatusReport |
//! | Arm | `0x10` | host → board | 2 | 20 | 22 | Ack |
//! | Disarm | `0x11` | host → board | 2 | 20 | 22 | Ack |
//! | StartTrajectory | `0x12` | host → board | 61 | 79 | 81 | Ack |
//! | Stop | `0x13` | host → board | 2 | 20 | 22 | Ack |
//! | SetConfig | `0x14` | host → board | 175 | 193 | 195 | Ack |
//! | Telemetry | `0x81` | board → host | 130 | 136 | 138 | — |
//! | HeartbeatEcho | `0x82` | board → host | 14 | 20 | 22 | — |
//! | Ack | `0x83` | board → host | 4 | 10 | 12 | — |
//! | SessionReply | `0x84` | board → host | 32 | 38 | 40 | — |
//! | StatusReport | `0x85` | board → host | 67 | 73 | 75 | — |
//!
//! Body layouts (offsets in the body, i.e. payload offset − 2; all little-endian; `f32` is
//! IEEE 754 binary32 bits; `bool` is one byte 0 or 1). Each body is declared once, in
//! [`schema`] terms (its fields in wire order with their kinds, in `message.rs`); the encoder,
//! the decoder and the Python dicts all walk that declaration, and the unit tests of
//! [`schema`] check every offset and name below, and the table above, against it:
//!
//! **Pose** ([`PoseSample`]): 0 `seq` u32 · 4 `host_time_us` u64 · 12 `x` f32 m · 16 `y` f32 m ·
//! 20 `psi` f32 rad · 24 `valid` bool.
//!
//! **Heartbeat**: 0 `seq` u32 · 4 `host_time_us` u64 (the host's clock, pose time base: the
//! time-only frame that drives a board whose safety clock is the host's). **Arm / Disarm / Stop**: 0 `cmd_seq` u16.
//!
//! **StartTrajectory**: 0 `cmd_seq` u16 · 2 `start_time_us` u64 · 10 `kind` u8
//! (0 paper_experiment, 1 paper_simulation, 2 lissajous, 3 constant) · 11 `heading` u8
//! (0 fixed, 1 tangent; 1 only for lissajous) · 12 `params` 9 × f32 · 48 `has_initial_estimate`
//! bool · 49 `initial_estimate` 3 × f32 (x m, y m, ψ rad). `params`: lissajous = `cx, cy, ax,
//! ay, wx, wy, phx, phy, ψ_fixed` (m, m, m, m, rad/s, rad/s, rad, rad, rad); constant =
//! `x, y, ψ`; the paper kinds none. Unused slots (and the estimate when absent) must be
//! all-zero bits.
//!
//! **SetConfig** ([`BoardConfig`]): 0 `cmd_seq` u16 · 2 `delay_samples` u16 · 4
//! `extended_states` u8 · 5 `discretization` u8 ([`discretization_code`]) · 6 `controller` u8
//! ([`controller_code`]) · 7 `predictor_stages` u8 · 8 `sample_time` f32 s · 12 `damping` f32 ·
//! 16 `natural_frequency` f32 rad/s · 20 `extra_pole` f32 rad/s · 24 `tracking_gain` 3 × f32 1/s
//! · 36 `max_vx` f32 m/s · 40 `max_vy` f32 m/s · 44 `max_w` f32 rad/s · 48 `max_wheel_speed` f32
//! rad/s (0 = none) · 52 `wheel_radius` f32 m · 56 `base_radius` f32 m · 60 `wheel_angle` f32 rad
//! · 64 `speed_kp` f32 · 68 `speed_ki` f32 · 72 `speed_ff` f32 · 76 `telemetry_divider` u8 ·
//! 77 `has_delay_estimation` bool · 78 `initial` f32 s · 82 `min` f32 s · 86 `max` f32 s · 90
//! `window` f32 s · 94 `max_rate` f32 s/s · 98 `min_confidence` f32 · 102 `probe_amplitude` f32
//! m/s (the seven `DelayEstimationSettings`, `docs/delay-estimation.md`; all-zero bits when
//! `has_delay_estimation` is 0) · 106 `stage_gain` 3 × f32 1/s (sub-predictors) · 118
//! `predictor` (`PredictorSettings`: `terms` 3 × u8, `filter_bandwidth` and `outer_bandwidth`
//! 3 × f32 rad/s each, 0 = no filter, `oscillator` f32 rad/s, 0 = off) · 149 `error_prediction`
//! u8 (0 exponential, 1 in-flight) · 150 `has_blend_start` bool · 151 `blend_start`
//! (`BlendLimits`: `duration` f32 s,
//! `max_speed` m/s, `max_acceleration` m/s², `max_turn_rate` rad/s, `max_angular_acceleration`
//! rad/s²; all-zero bits when `has_blend_start` is 0) · 171 `command_filter` f32 rad/s (0 = no
//! filter).
//!
//! **Telemetry** ([`Telemetry`]): 0 `pose_seq` u32 · 4 `step` u32 · 8 `board_time_us` u64 ·
//! 16 `estimate` · 28 `predicted_disturbance` · 40 `command_unsaturated` · 52 `command` ·
//! 64 `applied` · 76 `wheel_speeds` (each 3 × f32) · 88 `state_flags` u16 ([`state_flags`]) ·
//! 90 `counters` ([`LinkCounters`]: `crc_errors` · `decode_errors` · `rejected_poses` ·
//! `stale_poses` · `dropped_bytes` · `tx_dropped` · `unauthenticated_frames`, each u32) ·
//! 118 `step_cost` u32 · 122 `delay_estimate` f32 s (τ̂, or the configured delay without
//! estimation) · 126 `delay_confidence` f32 (in [0, 1], 0 without estimation). A board's safety report (a telemetry frame
//! it sends on its own when it zeroes the command or disarms) sets
//! [`state_flags::SAFETY_REPORT`]; its `step_cost` is then the µs since the last valid pose; it and every frame without a
//! control step (before the trajectory runs) carry `delay_estimate = delay_confidence = 0`.
//!
//! **HeartbeatEcho**: 0 `seq` u32 · 4 `board_time_us` u64 · 12 `state_flags` u16.
//!
//! **Ack**: 0 `cmd_seq` u16 · 2 `accepted` bool · 3 `reason` u8 ([`AckReason`] code).
//!
//! **Hello**: 0 `host_nonce` u64 · 8 `virtual_time` bool. **StatusRequest**: 0 `seq` u32.
//!
//! **SessionReply**: 0 `host_nonce` u64 · 8 `boot_nonce` u64 · 16 `accepted` bool · 17 `reason`
//! u8 · 18 `state_flags` u16 · 20 `session` u32 (this boot's session index) · 24 `tag` u64
//! ([`auth`]: SipHash-2-4 of the payload before it).
//!
//! **StatusReport** ([`BoardStatus`]): 0 `seq` u32 · 4 `board_time_us` u64 · 12 `state_flags`
//! u16 · 14 `session_nonce` u64 (0 = none) · 22 `boot_nonce` u64 · 30 `sessions` u32 · 34
//! `counters` (7 × u32, as in telemetry) · 62 `last_safety_event` ([`SafetyEvent`], all-zero
//! bits when none): 62 `kind` u8 (1 zero command, 2 disarm; 0 none) · 63 `since_valid_us` u32.
//!
//! # Sessions
//!
//! A host opens a session with `Hello { host_nonce, virtual_time }` (a random non-zero number
//! of its own; `virtual_time` when its timestamps are a simulation's time, see the supervisor);
//! the board answers `SessionReply` with its `boot_nonce` (drawn once per boot). The pose
//! gate, the command history (de-duplication) and the configuration belong to the session: a
//! new session forgets them, so a host that restarted (Ctrl-C, `kill -9`, a lost link) starts
//! afresh. A new session is accepted only while the board is disarmed (a second host cannot
//! take over a moving robot; if the old host is gone, the 150 ms rule disarms the board
//! first); the current session's nonce is accepted again at any time. Every command but
//! `Disarm` needs a session (without one no frame but `Hello`, `StatusRequest` and `Disarm`
//! passes the authentication, see [`auth`]). `StatusRequest` changes nothing. The session key
//! of [`auth`] is bound to both nonces and the session index.
//!
//! # Decoding rules
//!
//! Checked in this order; the first failure is the error and the counter
//! ([`DecoderCounters`]): COBS ([`ProtocolError::Cobs`]), capacity ([`ProtocolError::Overflow`]),
//! minimum length ([`ProtocolError::TooShort`]), CRC ([`ProtocolError::Crc`]), version
//! ([`ProtocolError::BadVersion`]), room for the trailer of a host frame
//! ([`ProtocolError::TooShort`]), on the board the authentication
//! ([`ProtocolError::Unauthenticated`], [`FrameDecoder::push_host_verified`]), type of the
//! expected direction
//! ([`ProtocolError::UnknownType`]), exact body length ([`ProtocolError::BadLength`]),
//! structural codes ([`ProtocolError::BadField`]). Numeric fields take any bit pattern (NaN
//! too): range checks are separate, [`validate_pose`] / [`PoseGate`] for poses (the board
//! counts rejections in `rejected_poses` and `stale_poses`) and [`BoardConfig::check`] for a
//! configuration. Every accepted payload re-encodes to the same bytes.
//!
//! The [`FrameDecoder`] takes one byte at a time (O(1) per byte, O(frame) at the delimiter),
//! holds at most `CAP` decoded bytes, never allocates, never panics, and after any error
//! discards up to the next `0x00`, then decodes the following frame normally.
//!
//! # Commands and acknowledgements
//!
//! Arm, Disarm, StartTrajectory, Stop and SetConfig carry a `cmd_seq: u16`: the host takes a
//! new one (+1) for each new command and reuses it when it retries the same command after a
//! lost answer. Each received command is answered by exactly one
//! `Ack { cmd_seq, accepted, reason }`; the board should remember the last `cmd_seq` and its
//! ack, and answer a repeat of it with the same ack without executing it again (so a retried
//! `Arm` is not refused as `AlreadyArmed`); a *different* command that reuses the last
//! `cmd_seq` is refused with [`AckReason::CmdSeqReused`], never answered with the old ack (the
//! board compares the payloads' CRC). A command frame that passes the CRC but fails to decode
//! is refused with the reason [`AckReason::for_error`] (its `cmd_seq` is in
//! [`Rejection::cmd_seq`]); a frame that fails COBS or CRC is never answered (nothing in it
//! can be trusted): the host retries after a timeout. Poses are answered by telemetry, whose
//! `pose_seq` names the pose used; heartbeats by `HeartbeatEcho` with the same `seq`.
//!
//! # Link budget (UART 8N1: 10 bits per byte)
//!
//! At 200 Hz the signed poses need 45 × 200 = 9.0 kB/s (78 % of 115200 baud). Telemetry after
//! every step needs 138 × 200 = 27.6 kB/s, more than 115200 baud carries (11.5 kB/s): use ≥
//! 460800 baud (≥ 921600 within the host's 60 % budget) for telemetry at every step, or a [`BoardConfig::telemetry_divider`] (the host
//! picks 5 at 115200 baud, see `docs/link.md`). The emulator's serial port is not paced by the baud
//! rate unless a link model paces it (`omniadrc emulate --link-model`).
//!
//! # Versioning
//!
//! Any change of a layout, a code or a meaning increments [`PROTOCOL_VERSION`]; a frame of
//! another version is refused as a whole ([`AckReason::BadVersion`]).

#![cfg_attr(not(any(test, feature = "std")), no_std)]

#[cfg(any(test, feature = "arbitrary"))]
pub mod arbitrary;
pub mod auth;
pub mod cobs;
pub mod crc;
mod decoder;
mod frame;
mod message;
pub mod schema;
pub mod settings;
mod validate;

pub use auth::{AuthError, BoardAuth, HostAuth, LinkKey};
pub use decoder::{
    BoardMessages, DecoderCounters, FrameDecoder, HostMessages, PayloadDecoder, Rejection,
};
pub use frame::{
    decode_board, decode_board_frame, decode_host, decode_host_frame, encode_board,
    encode_board_payload, encode_frame, encode_host, encode_host_payload,
    encode_host_payload_signed, encode_host_signed, Frame,
};
pub use message::{
    controller_code, discretization_code, heading_code, state_flags, AckReason, BoardConfig,
    BoardMessage, BoardStatus, HeadingSpec, HostMessage, LinkCounters, LissajousParams,
    MessageType, PoseSample, SafetyEvent, SafetyEventKind, Telemetry, TrajectoryKind,
    TrajectoryShape, CONTROLLER_NAMES, DISCRETIZATION_NAMES, POSE_BODY_LEN, SESSION_REPLY_BODY_LEN,
    SET_CONFIG_BODY_LEN, START_TRAJECTORY_BODY_LEN, STATUS_REPORT_BODY_LEN, TELEMETRY_BODY_LEN,
    TRAJECTORY_SHAPES, TRAJECTORY_SLOTS,
};
pub use schema::{Code, FieldLayout, Layout, Schema, Visitor, Zeroed};
pub use validate::{
    validate_pose, PoseGate, PoseLimits, PoseRejection, PoseUse, MAX_SEQ_STEP, MAX_TIME_STEP_US,
};

/// Protocol version, first byte of every payload.
pub const PROTOCOL_VERSION: u8 = 7;
/// Header bytes before the body: version and type.
pub const HEADER_LEN: usize = 2;
/// Smallest possible payload: header and CRC, empty body (no message is that short).
pub const MIN_PAYLOAD: usize = HEADER_LEN + crc::CRC_LEN;
/// Largest payload in bytes (version … CRC). The largest message, a signed `SetConfig`, has
/// 193 (telemetry, the largest board → host message, 136).
pub const MAX_PAYLOAD: usize = 193;
/// Largest frame in bytes: COBS of [`MAX_PAYLOAD`] bytes (one overhead byte) plus the `0x00`.
pub const MAX_FRAME: usize = cobs::max_encoded_len(MAX_PAYLOAD) + 1;

const _: () = assert!(HEADER_LEN + TELEMETRY_BODY_LEN + crc::CRC_LEN <= MAX_PAYLOAD);
const _: () =
    assert!(HEADER_LEN + SET_CONFIG_BODY_LEN + auth::AUTH_LEN + crc::CRC_LEN == MAX_PAYLOAD);
const _: () = assert!(MAX_FRAME == MAX_PAYLOAD + 2);

/// Everything that can go wrong encoding or decoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ProtocolError {
    /// The output buffer is too small.
    BufferTooSmall {
        /// Bytes required.
        needed: usize,
        /// Bytes given.
        available: usize,
    },
    /// Invalid COBS encoding.
    Cobs(cobs::CobsError),
    /// The frame is longer than the decoder's capacity (bytes of decoded payload).
    Overflow {
        /// The capacity.
        capacity: usize,
    },
    /// Payload shorter than [`MIN_PAYLOAD`].
    TooShort {
        /// Its length.
        len: usize,
    },
    /// CRC mismatch.
    Crc {
        /// CRC in the frame.
        received: u32,
        /// CRC computed over the frame.
        computed: u32,
    },
    /// Valid CRC, other protocol version.
    BadVersion {
        /// The version byte.
        version: u8,
    },
    /// Unknown type code, or a type of the other direction.
    UnknownType {
        /// The type byte.
        message_type: u8,
    },
    /// Body length wrong for the type.
    BadLength {
        /// The type byte.
        message_type: u8,
        /// Length the type requires.
        expected: usize,
        /// Length received.
        actual: usize,
    },
    /// A structural byte holds an undefined code, or an unused slot is not zero.
    BadField {
        /// The type byte.
        message_type: u8,
        /// Offset of the field in the body.
        offset: usize,
    },
    /// A CRC-verified host frame refused by the link authentication ([`auth`]).
    Unauthenticated(AuthError),
}

impl core::fmt::Display for ProtocolError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::BufferTooSmall { needed, available } => {
                write!(
                    f,
                    "buffer too small: {needed} bytes needed, {available} given"
                )
            }
            Self::Cobs(e) => write!(f, "bad frame: {e}"),
            Self::Overflow { capacity } => {
                write!(
                    f,
                    "frame longer than the decoder's {capacity}-byte capacity"
                )
            }
            Self::TooShort { len } => {
                write!(f, "payload of {len} bytes is shorter than {MIN_PAYLOAD}")
            }
            Self::Crc { received, computed } => write!(
                f,
                "CRC mismatch: frame says {received:#010x}, computed {computed:#010x}"
            ),
            Self::BadVersion { version } => {
                write!(f, "protocol version {version}, expected {PROTOCOL_VERSION}")
            }
            Self::UnknownType { message_type } => {
                write!(
                    f,
                    "unknown message type {message_type:#04x} for this direction"
                )
            }
            Self::BadLength {
                message_type,
                expected,
                actual,
            } => write!(
                f,
                "message type {message_type:#04x}: body of {actual} bytes, expected {expected}"
            ),
            Self::BadField {
                message_type,
                offset,
            } => write!(
                f,
                "message type {message_type:#04x}: undefined value at body offset {offset}"
            ),
            Self::Unauthenticated(e) => write!(f, "unauthenticated frame: {e}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ProtocolError {}

#[cfg(feature = "std")]
impl std::error::Error for cobs::CobsError {}

#[cfg(test)]
mod tests;
