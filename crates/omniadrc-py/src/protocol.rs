//! Bindings of `omniadrc_core::protocol`: the host ↔ board wire format, from the one Rust
//! implementation that the firmware runs too (there is no second implementation in Python).
//!
//! Messages are plain dicts with a `"type"` key (every layout is in `_native.pyi`):
//!
//! * host → board: `pose`, `heartbeat`, `arm`, `disarm`, `stop`, `start_trajectory`,
//!   `set_config`;
//! * board → host: `telemetry`, `heartbeat_echo`, `ack`.
//!
//! `encode_host` / `encode_board` return a whole frame (COBS + `0x00` delimiter);
//! `decode_host` / `decode_board` take one frame (with or without its delimiter). A
//! [`PyFrameDecoder`] splits a byte stream into messages and error records and keeps the
//! core's counters. [`PyPoseGate`] is the board's pose acceptance rule.
//!
//! Errors: a dict with a missing, unknown or out-of-range field is a `ValueError`, a field of
//! the wrong Python type a `TypeError`; a frame that does not decode is a `ValueError` whose
//! text is the core's `ProtocolError` `Display`. Nothing else is raised.

use std::borrow::Cow;

use omniadrc_core::controller::{ControllerKind, ErrorPrediction};
use omniadrc_core::delay_estimator::DelayEstimationSettings;
use omniadrc_core::predictor::PredictorSettings;
use omniadrc_core::protocol::{
    self as proto, discretization_code, state_flags, AckReason, BoardConfig, BoardMessage,
    BoardStatus, HeadingSpec, HostMessage, LinkCounters, LissajousParams, PayloadDecoder, PoseGate,
    PoseLimits, PoseRejection, PoseSample, PoseUse, ProtocolError, SafetyEvent, SafetyEventKind,
    Telemetry, TrajectoryKind,
};
use omniadrc_core::reference::BlendLimits;
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyInt, PyList, PyString};

use crate::convert::value_error;

// ---------------------------------------------------------------------------------------------
// Names of codes.

/// Controller names (as in `omniadrc simulate --controller`) and their wire codes: the core's
/// one table (`ControllerKind`).
const CONTROLLERS: [(&str, u8); 4] = {
    let k = ControllerKind::ALL;
    [
        (k[0].name(), k[0].wire_code()),
        (k[1].name(), k[1].wire_code()),
        (k[2].name(), k[2].wire_code()),
        (k[3].name(), k[3].wire_code()),
    ]
};

/// Discretisation names and their wire codes.
const DISCRETIZATIONS: [(&str, u8); 2] = [
    ("exact", discretization_code::EXACT),
    ("euler", discretization_code::EULER),
];

/// State flag names and bits (the module's `STATE_FLAGS`).
const STATE_FLAGS: [(&str, u16); 16] = [
    ("armed", state_flags::ARMED),
    ("running", state_flags::RUNNING),
    ("link_ok", state_flags::LINK_OK),
    ("zero_command", state_flags::ZERO_COMMAND),
    ("fault", state_flags::FAULT),
    ("configured", state_flags::CONFIGURED),
    ("occluded", state_flags::OCCLUDED),
    ("saturated", state_flags::SATURATED),
    ("link_lost_disarmed", state_flags::LINK_LOST_DISARMED),
    ("open_loop", state_flags::OPEN_LOOP),
    ("emulator", state_flags::EMULATOR),
    ("watchdog_reset", state_flags::WATCHDOG_RESET),
    (
        "step_cost_instructions",
        state_flags::STEP_COST_INSTRUCTIONS,
    ),
    ("safety_report", state_flags::SAFETY_REPORT),
    ("keyed", state_flags::KEYED),
    ("insecure", state_flags::INSECURE),
];

/// Trajectory kind names (`"kind"` of a `trajectory` dict).
const TRAJECTORY_KINDS: [(&str, u8); 4] = [
    ("paper_experiment", 0),
    ("paper_simulation", 1),
    ("lissajous", 2),
    ("constant", 3),
];

/// The snake_case name of an ack reason (the `"reason"` of an `ack` dict).
fn reason_name(reason: AckReason) -> &'static str {
    match reason {
        AckReason::Ok => "ok",
        AckReason::BadVersion => "bad_version",
        AckReason::UnknownType => "unknown_type",
        AckReason::BadLength => "bad_length",
        AckReason::BadField => "bad_field",
        AckReason::NotArmed => "not_armed",
        AckReason::AlreadyArmed => "already_armed",
        AckReason::NotConfigured => "not_configured",
        AckReason::InvalidConfig => "invalid_config",
        AckReason::DelayTooLong => "delay_too_long",
        AckReason::Busy => "busy",
        AckReason::NotRunning => "not_running",
        AckReason::Fault => "fault",
        AckReason::LinkDown => "link_down",
        AckReason::NoSession => "no_session",
        AckReason::SessionBusy => "session_busy",
        AckReason::CmdSeqReused => "cmd_seq_reused",
        AckReason::Unauthenticated => "unauthenticated",
        AckReason::NoKey => "no_key",
    }
}

/// The short name of a decoding error (the `"error"` of an error record).
fn error_kind(error: &ProtocolError) -> &'static str {
    match error {
        ProtocolError::BufferTooSmall { .. } => "buffer",
        ProtocolError::Cobs(_) => "cobs",
        ProtocolError::Overflow { .. } => "overflow",
        ProtocolError::TooShort { .. } => "too_short",
        ProtocolError::Crc { .. } => "crc",
        ProtocolError::BadVersion { .. } => "version",
        ProtocolError::UnknownType { .. } => "type",
        ProtocolError::BadLength { .. } => "length",
        ProtocolError::BadField { .. } => "field",
        ProtocolError::Unauthenticated(_) => "unauthenticated",
    }
}

/// The name of a pose gate outcome.
fn pose_check_name(outcome: Result<PoseUse, PoseRejection>) -> &'static str {
    match outcome {
        Ok(PoseUse::Measured) => "measured",
        Ok(PoseUse::Occluded) => "occluded",
        Err(PoseRejection::Duplicate) => "duplicate",
        Err(PoseRejection::Older) => "older",
        Err(PoseRejection::NonFinite) => "non_finite",
        Err(PoseRejection::OutOfRange) => "out_of_range",
        Err(PoseRejection::Implausible) => "implausible",
    }
}

fn name_of<T: PartialEq + Copy>(table: &[(&'static str, T)], code: T) -> Option<&'static str> {
    table.iter().find(|(_, c)| *c == code).map(|(n, _)| *n)
}

fn code_of<T: Copy>(table: &[(&'static str, T)], name: &str, what: &str) -> PyResult<T> {
    table
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, c)| *c)
        .ok_or_else(|| {
            let names: Vec<_> = table.iter().map(|(n, _)| format!("{n:?}")).collect();
            PyValueError::new_err(format!(
                "{what} must be one of {}, got {name:?}",
                names.join(", ")
            ))
        })
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".to_owned())
}

fn repr(obj: &Bound<'_, PyAny>) -> String {
    obj.repr().map(|r| r.to_string()).unwrap_or_default()
}

// ---------------------------------------------------------------------------------------------
// Reading a message dict.

/// Strict reader of one message dict: every field must be present with the right type, and no
/// key may be left unread (a misspelt field is an error, never silently ignored).
struct Fields<'py> {
    dict: Bound<'py, PyDict>,
    what: String,
    read: usize,
}

impl<'py> Fields<'py> {
    fn new(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Self> {
        let dict = obj.cast::<PyDict>().map_err(|_| {
            PyTypeError::new_err(format!("{what} must be a dict, not {}", type_name(obj)))
        })?;
        Ok(Self {
            dict: dict.clone(),
            what: what.to_owned(),
            read: 0,
        })
    }

    fn item(&mut self, key: &str) -> PyResult<Bound<'py, PyAny>> {
        match self.dict.get_item(key)? {
            Some(v) => {
                self.read += 1;
                Ok(v)
            }
            None => Err(PyValueError::new_err(format!(
                "{}: missing field {key:?}",
                self.what
            ))),
        }
    }

    fn type_error(&self, key: &str, expected: &str, got: &Bound<'py, PyAny>) -> PyErr {
        PyTypeError::new_err(format!(
            "{}: field {key:?} must be {expected}, not {}",
            self.what,
            type_name(got)
        ))
    }

    /// An integer in `0..=max` (a `bool` is not accepted as an integer).
    fn uint(&mut self, key: &str, max: u64) -> PyResult<u64> {
        let v = self.item(key)?;
        if v.is_instance_of::<PyBool>() || !v.is_instance_of::<PyInt>() {
            return Err(self.type_error(key, "an int", &v));
        }
        match v.extract::<u64>() {
            Ok(n) if n <= max => Ok(n),
            _ => Err(PyValueError::new_err(format!(
                "{}: field {key:?} must be in 0..={max}, got {}",
                self.what,
                repr(&v)
            ))),
        }
    }

    fn u8(&mut self, key: &str) -> PyResult<u8> {
        Ok(self.uint(key, u64::from(u8::MAX))? as u8)
    }
    fn u16(&mut self, key: &str) -> PyResult<u16> {
        Ok(self.uint(key, u64::from(u16::MAX))? as u16)
    }
    fn u32(&mut self, key: &str) -> PyResult<u32> {
        Ok(self.uint(key, u64::from(u32::MAX))? as u32)
    }
    fn u64(&mut self, key: &str) -> PyResult<u64> {
        self.uint(key, u64::MAX)
    }

    /// Any real number (int or float; NaN and infinities pass, they are the receiver's to
    /// reject), rounded to f32.
    fn f32(&mut self, key: &str) -> PyResult<f32> {
        let v = self.item(key)?;
        self.float_of(key, &v)
    }

    fn float_of(&self, key: &str, v: &Bound<'py, PyAny>) -> PyResult<f32> {
        if v.is_instance_of::<PyBool>() || v.is_instance_of::<PyString>() {
            return Err(self.type_error(key, "a float", v));
        }
        v.extract::<f64>()
            .map(|x| x as f32)
            .map_err(|_| self.type_error(key, "a float", v))
    }

    /// Exactly three numbers (list, tuple or array).
    fn f32x3(&mut self, key: &str) -> PyResult<[f32; 3]> {
        let v = self.item(key)?;
        self.f32x3_of(key, &v)
    }

    fn f32x3_of(&self, key: &str, v: &Bound<'py, PyAny>) -> PyResult<[f32; 3]> {
        if v.is_instance_of::<PyString>() || v.is_instance_of::<PyBytes>() {
            return Err(self.type_error(key, "a sequence of 3 floats", v));
        }
        let Ok(iter) = v.try_iter() else {
            return Err(self.type_error(key, "a sequence of 3 floats", v));
        };
        let mut out = [0.0f32; 3];
        let mut n = 0usize;
        for item in iter {
            let item = item?;
            if n < 3 {
                out[n] = self.float_of(key, &item)?;
            }
            n += 1;
            if n > 3 {
                break;
            }
        }
        if n != 3 {
            return Err(PyValueError::new_err(format!(
                "{}: field {key:?} must have 3 components, got {}",
                self.what,
                if n > 3 {
                    "more".to_owned()
                } else {
                    n.to_string()
                }
            )));
        }
        Ok(out)
    }

    /// `None` or three numbers.
    fn optional_f32x3(&mut self, key: &str) -> PyResult<Option<[f32; 3]>> {
        let v = self.item(key)?;
        if v.is_none() {
            Ok(None)
        } else {
            self.f32x3_of(key, &v).map(Some)
        }
    }

    fn bool(&mut self, key: &str) -> PyResult<bool> {
        let v = self.item(key)?;
        if !v.is_instance_of::<PyBool>() {
            return Err(self.type_error(key, "a bool", &v));
        }
        v.extract::<bool>()
    }

    fn string(&mut self, key: &str) -> PyResult<String> {
        let v = self.item(key)?;
        let s = v
            .cast::<PyString>()
            .map_err(|_| self.type_error(key, "a str", &v))?;
        Ok(s.to_str()?.to_owned())
    }

    /// A code given by name (from `table`) or, for codes outside the table, as its integer.
    fn code(&mut self, key: &str, table: &[(&'static str, u8)]) -> PyResult<u8> {
        let v = self.item(key)?;
        if let Ok(s) = v.cast::<PyString>() {
            return code_of(table, s.to_str()?, &format!("{}: {key:?}", self.what));
        }
        if v.is_instance_of::<PyInt>() && !v.is_instance_of::<PyBool>() {
            if let Ok(n) = v.extract::<u8>() {
                return Ok(n);
            }
            return Err(PyValueError::new_err(format!(
                "{}: field {key:?} must be in 0..=255, got {}",
                self.what,
                repr(&v)
            )));
        }
        Err(self.type_error(key, "a str", &v))
    }

    fn nested(&mut self, key: &str) -> PyResult<Fields<'py>> {
        let v = self.item(key)?;
        let what = format!("{}.{key}", self.what);
        Fields::new(&v, &what)
    }

    /// Every key must have been read.
    fn finish(self) -> PyResult<()> {
        if self.read == self.dict.len() {
            return Ok(());
        }
        let keys: Vec<String> = self.dict.keys().iter().map(|k| repr(&k)).collect();
        Err(PyValueError::new_err(format!(
            "{}: unknown field (keys given: {})",
            self.what,
            keys.join(", ")
        )))
    }
}

fn message_type(fields: &mut Fields<'_>) -> PyResult<String> {
    fields.string("type")
}

fn parse_pose(f: &mut Fields<'_>) -> PyResult<PoseSample> {
    Ok(PoseSample {
        seq: f.u32("seq")?,
        host_time_us: f.u64("host_time_us")?,
        x: f.f32("x")?,
        y: f.f32("y")?,
        psi: f.f32("psi")?,
        valid: f.bool("valid")?,
    })
}

fn parse_trajectory(f: &mut Fields<'_>) -> PyResult<TrajectoryKind> {
    let kind = f.string("kind")?;
    let code = code_of(&TRAJECTORY_KINDS, &kind, &format!("{}: \"kind\"", f.what))?;
    Ok(match code {
        0 => TrajectoryKind::PaperExperiment,
        1 => TrajectoryKind::PaperSimulation,
        2 => {
            let mut l = LissajousParams {
                cx: f.f32("cx")?,
                cy: f.f32("cy")?,
                ax: f.f32("ax")?,
                ay: f.f32("ay")?,
                wx: f.f32("wx")?,
                wy: f.f32("wy")?,
                phx: f.f32("phx")?,
                phy: f.f32("phy")?,
                heading: HeadingSpec::Tangent,
            };
            let heading = f.item("heading")?;
            if let Ok(s) = heading.cast::<PyString>() {
                if s.to_str()? != "tangent" {
                    return Err(PyValueError::new_err(format!(
                        "{}: \"heading\" must be \"tangent\" or a fixed heading in rad, got {}",
                        f.what,
                        repr(&heading)
                    )));
                }
            } else {
                l.heading = HeadingSpec::Fixed(f.float_of("heading", &heading)?);
            }
            TrajectoryKind::Lissajous(l)
        }
        _ => TrajectoryKind::Constant {
            x: f.f32("x")?,
            y: f.f32("y")?,
            psi: f.f32("psi")?,
        },
    })
}

/// A wire trajectory from its dict (the `trajectory` of a `start_trajectory` message).
pub(crate) fn trajectory_from_dict(obj: &Bound<'_, PyAny>) -> PyResult<TrajectoryKind> {
    let mut f = Fields::new(obj, "trajectory")?;
    let kind = parse_trajectory(&mut f)?;
    f.finish()?;
    Ok(kind)
}

fn parse_config(f: &mut Fields<'_>) -> PyResult<BoardConfig> {
    let delay_samples = f.u16("delay_samples")?;
    let extended_states = f.u8("extended_states")?;
    let discretization = f.code("discretization", &DISCRETIZATIONS)?;
    let controller = f.code("controller", &CONTROLLERS)?;
    Ok(BoardConfig {
        delay_samples,
        extended_states,
        discretization,
        controller,
        predictor_stages: f.u8("predictor_stages")?,
        sample_time: f.f32("sample_time")?,
        damping: f.f32("damping")?,
        natural_frequency: f.f32("natural_frequency")?,
        extra_pole: f.f32("extra_pole")?,
        tracking_gain: f.f32x3("tracking_gain")?,
        max_vx: f.f32("max_vx")?,
        max_vy: f.f32("max_vy")?,
        max_w: f.f32("max_w")?,
        max_wheel_speed: f.f32("max_wheel_speed")?,
        wheel_radius: f.f32("wheel_radius")?,
        base_radius: f.f32("base_radius")?,
        wheel_angle: f.f32("wheel_angle")?,
        speed_kp: f.f32("speed_kp")?,
        speed_ki: f.f32("speed_ki")?,
        speed_ff: f.f32("speed_ff")?,
        telemetry_divider: f.u8("telemetry_divider")?,
        delay_estimation: parse_delay_estimation(f)?,
        stage_gain: f.f32x3("stage_gain")?,
        predictor: parse_predictor(f)?,
        error_prediction: match f.code("error_prediction", &ERROR_PREDICTIONS)? {
            0 => ErrorPrediction::Exponential,
            _ => ErrorPrediction::InFlight,
        },
        blend_start: parse_blend_start(f)?,
    })
}

/// Error-prediction names (as in the scenario's `controller.error_prediction`) and their wire
/// codes.
const ERROR_PREDICTIONS: [(&str, u8); 2] = [("exponential", 0), ("in-flight", 1)];

/// The names of the blend-start limits, in wire order (s, m/s, m/s², rad/s, rad/s²).
const BLEND_KEYS: [&str; 5] = [
    "duration",
    "max_speed",
    "max_acceleration",
    "max_turn_rate",
    "max_angular_acceleration",
];

/// `predictor`: a dict of `terms` (three ints), `filter_bandwidth` and `outer_bandwidth`
/// (three floats each, rad/s).
fn parse_predictor(f: &mut Fields<'_>) -> PyResult<PredictorSettings> {
    let mut p = f.nested("predictor")?;
    let terms = p.item("terms")?;
    let what = format!("{}.predictor: \"terms\"", f.what);
    let terms: Vec<Bound<'_, PyAny>> = terms
        .try_iter()
        .map_err(|_| PyTypeError::new_err(format!("{what} must be a list of 3 ints")))?
        .collect::<PyResult<_>>()?;
    if terms.len() != 3 {
        return Err(PyValueError::new_err(format!(
            "{what} must have 3 entries, got {}",
            terms.len()
        )));
    }
    let mut q = [0usize; 3];
    for (slot, t) in q.iter_mut().zip(&terms) {
        let v: u8 = t.extract().map_err(|_| {
            PyValueError::new_err(format!("{what} must hold ints in 0..=255, got {}", repr(t)))
        })?;
        *slot = usize::from(v);
    }
    let settings = PredictorSettings {
        terms: q,
        filter_bandwidth: p.f32x3("filter_bandwidth")?,
        outer_bandwidth: p.f32x3("outer_bandwidth")?,
    };
    p.finish()?;
    Ok(settings)
}

/// `blend_start`: `None` (the curve from t = 0), or a dict of the five [`BLEND_KEYS`].
fn parse_blend_start(f: &mut Fields<'_>) -> PyResult<Option<BlendLimits>> {
    let v = f.item("blend_start")?;
    if v.is_none() {
        return Ok(None);
    }
    let mut e = Fields::new(&v, &format!("{}.blend_start", f.what))?;
    let mut x = [0.0f32; 5];
    for (slot, key) in x.iter_mut().zip(BLEND_KEYS) {
        *slot = e.f32(key)?;
    }
    e.finish()?;
    Ok(Some(BlendLimits {
        duration: x[0],
        max_speed: x[1],
        max_acceleration: x[2],
        max_turn_rate: x[3],
        max_angular_acceleration: x[4],
    }))
}

/// The names of the delay-estimation settings, in wire order.
const DELAY_ESTIMATION_KEYS: [&str; 7] = [
    "initial",
    "min",
    "max",
    "window",
    "max_rate",
    "min_confidence",
    "probe_amplitude",
];

/// `delay_estimation`: `None`, or a dict of the seven [`DELAY_ESTIMATION_KEYS`] (s, s/s, m/s).
fn parse_delay_estimation(f: &mut Fields<'_>) -> PyResult<Option<DelayEstimationSettings>> {
    let v = f.item("delay_estimation")?;
    if v.is_none() {
        return Ok(None);
    }
    let mut e = Fields::new(&v, &format!("{}.delay_estimation", f.what))?;
    let mut x = [0.0f32; 7];
    for (slot, key) in x.iter_mut().zip(DELAY_ESTIMATION_KEYS) {
        *slot = e.f32(key)?;
    }
    e.finish()?;
    Ok(Some(DelayEstimationSettings {
        initial: x[0],
        min: x[1],
        max: x[2],
        window: x[3],
        max_rate: x[4],
        min_confidence: x[5],
        probe_amplitude: x[6],
    }))
}

/// A host → board message from its dict.
fn host_from_dict(obj: &Bound<'_, PyAny>) -> PyResult<HostMessage> {
    let mut f = Fields::new(obj, "host message")?;
    let kind = message_type(&mut f)?;
    f.what = kind.clone();
    let m = match kind.as_str() {
        "pose" => HostMessage::Pose(parse_pose(&mut f)?),
        "heartbeat" => HostMessage::Heartbeat {
            seq: f.u32("seq")?,
            host_time_us: f.u64("host_time_us")?,
        },
        "hello" => HostMessage::Hello {
            host_nonce: f.u64("host_nonce")?,
            virtual_time: f.bool("virtual_time")?,
        },
        "status_request" => HostMessage::StatusRequest { seq: f.u32("seq")? },
        "arm" => HostMessage::Arm {
            cmd_seq: f.u16("cmd_seq")?,
        },
        "disarm" => HostMessage::Disarm {
            cmd_seq: f.u16("cmd_seq")?,
        },
        "stop" => HostMessage::Stop {
            cmd_seq: f.u16("cmd_seq")?,
        },
        "start_trajectory" => {
            let cmd_seq = f.u16("cmd_seq")?;
            let start_time_us = f.u64("start_time_us")?;
            let mut t = f.nested("trajectory")?;
            let kind = parse_trajectory(&mut t)?;
            t.finish()?;
            HostMessage::StartTrajectory {
                cmd_seq,
                kind,
                start_time_us,
                initial_estimate: f.optional_f32x3("initial_estimate")?,
            }
        }
        "set_config" => {
            let cmd_seq = f.u16("cmd_seq")?;
            let mut c = f.nested("config")?;
            let config = parse_config(&mut c)?;
            c.finish()?;
            HostMessage::SetConfig { cmd_seq, config }
        }
        other => {
            return Err(PyValueError::new_err(format!(
                "unknown host message type {other:?} (pose, heartbeat, hello, status_request, \
                 arm, disarm, stop, start_trajectory, set_config)"
            )))
        }
    };
    f.finish()?;
    Ok(m)
}

fn parse_counters(f: &mut Fields<'_>) -> PyResult<LinkCounters> {
    Ok(LinkCounters {
        crc_errors: f.u32("crc_errors")?,
        decode_errors: f.u32("decode_errors")?,
        rejected_poses: f.u32("rejected_poses")?,
        stale_poses: f.u32("stale_poses")?,
        dropped_bytes: f.u32("dropped_bytes")?,
        tx_dropped: f.u32("tx_dropped")?,
        unauthenticated_frames: f.u32("unauthenticated_frames")?,
    })
}

fn ack_reason_of(f: &mut Fields<'_>, key: &str) -> PyResult<AckReason> {
    let name = f.string(key)?;
    AckReason::ALL
        .iter()
        .copied()
        .find(|r| reason_name(*r) == name)
        .ok_or_else(|| {
            let names: Vec<_> = AckReason::ALL.iter().map(|r| reason_name(*r)).collect();
            PyValueError::new_err(format!(
                "{}: \"{key}\" must be one of {}, got {name:?}",
                f.what,
                names.join(", ")
            ))
        })
}

/// The name of a safety event kind (`"zero_command"`, `"disarm"`).
fn safety_kind_name(kind: SafetyEventKind) -> &'static str {
    match kind {
        SafetyEventKind::ZeroCommand => "zero_command",
        SafetyEventKind::Disarm => "disarm",
    }
}

/// A board → host message from its dict.
fn board_from_dict(obj: &Bound<'_, PyAny>) -> PyResult<BoardMessage> {
    let mut f = Fields::new(obj, "board message")?;
    let kind = message_type(&mut f)?;
    f.what = kind.clone();
    let m = match kind.as_str() {
        "telemetry" => {
            let pose_seq = f.u32("pose_seq")?;
            let step = f.u32("step")?;
            let board_time_us = f.u64("board_time_us")?;
            let estimate = f.f32x3("estimate")?;
            let predicted_disturbance = f.f32x3("predicted_disturbance")?;
            let command_unsaturated = f.f32x3("command_unsaturated")?;
            let command = f.f32x3("command")?;
            let applied = f.f32x3("applied")?;
            let wheel_speeds = f.f32x3("wheel_speeds")?;
            let state_flags = f.u16("state_flags")?;
            let mut c = f.nested("counters")?;
            let counters = parse_counters(&mut c)?;
            c.finish()?;
            BoardMessage::Telemetry(Telemetry {
                pose_seq,
                step,
                board_time_us,
                estimate,
                predicted_disturbance,
                command_unsaturated,
                command,
                applied,
                wheel_speeds,
                state_flags,
                counters,
                step_cost: f.u32("step_cost")?,
                delay_estimate: f.f32("delay_estimate")?,
                delay_confidence: f.f32("delay_confidence")?,
            })
        }
        "heartbeat_echo" => BoardMessage::HeartbeatEcho {
            seq: f.u32("seq")?,
            board_time_us: f.u64("board_time_us")?,
            state_flags: f.u16("state_flags")?,
        },
        "ack" => {
            let cmd_seq = f.u16("cmd_seq")?;
            let accepted = f.bool("accepted")?;
            let reason = ack_reason_of(&mut f, "reason")?;
            BoardMessage::Ack {
                cmd_seq,
                accepted,
                reason,
            }
        }
        "session" => {
            let host_nonce = f.u64("host_nonce")?;
            let boot_nonce = f.u64("boot_nonce")?;
            let accepted = f.bool("accepted")?;
            let reason = ack_reason_of(&mut f, "reason")?;
            BoardMessage::SessionReply {
                host_nonce,
                boot_nonce,
                accepted,
                reason,
                state_flags: f.u16("state_flags")?,
                session: f.u32("session")?,
                tag: f.u64("tag")?,
            }
        }
        "status" => {
            let seq = f.u32("seq")?;
            let board_time_us = f.u64("board_time_us")?;
            let state_flags = f.u16("state_flags")?;
            let session_nonce = f.u64("session_nonce")?;
            let boot_nonce = f.u64("boot_nonce")?;
            let sessions = f.u32("sessions")?;
            let mut c = f.nested("counters")?;
            let counters = parse_counters(&mut c)?;
            c.finish()?;
            let event = f.item("last_safety_event")?;
            let last_safety_event = if event.is_none() {
                None
            } else {
                let mut e = Fields::new(&event, "status.last_safety_event")?;
                let kind = match e.string("kind")?.as_str() {
                    "zero_command" => SafetyEventKind::ZeroCommand,
                    "disarm" => SafetyEventKind::Disarm,
                    other => {
                        return Err(PyValueError::new_err(format!(
                            "status.last_safety_event: \"kind\" must be zero_command or \
                             disarm, got {other:?}"
                        )))
                    }
                };
                let since_valid_us = e.u32("since_valid_us")?;
                e.finish()?;
                Some(SafetyEvent {
                    kind,
                    since_valid_us,
                })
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
        other => {
            return Err(PyValueError::new_err(format!(
                "unknown board message type {other:?} (telemetry, heartbeat_echo, ack, session, \
                 status)"
            )))
        }
    };
    f.finish()?;
    Ok(m)
}

// ---------------------------------------------------------------------------------------------
// Writing a message dict.

fn list3<'py>(py: Python<'py>, v: &[f32; 3]) -> PyResult<Bound<'py, PyList>> {
    PyList::new(py, v.iter().map(|&x| f64::from(x)))
}

/// The dict of a wire trajectory (`decode_host`'s `trajectory`); floats through `num`.
pub(crate) fn trajectory_to_dict<'py>(
    py: Python<'py>,
    kind: &TrajectoryKind,
    num: fn(f32) -> f64,
) -> PyResult<Bound<'py, PyDict>> {
    let t = PyDict::new(py);
    match *kind {
        TrajectoryKind::PaperExperiment => t.set_item("kind", "paper_experiment")?,
        TrajectoryKind::PaperSimulation => t.set_item("kind", "paper_simulation")?,
        TrajectoryKind::Lissajous(l) => {
            t.set_item("kind", "lissajous")?;
            for (k, v) in [
                ("cx", l.cx),
                ("cy", l.cy),
                ("ax", l.ax),
                ("ay", l.ay),
                ("wx", l.wx),
                ("wy", l.wy),
                ("phx", l.phx),
                ("phy", l.phy),
            ] {
                t.set_item(k, num(v))?;
            }
            match l.heading {
                HeadingSpec::Tangent => t.set_item("heading", "tangent")?,
                HeadingSpec::Fixed(psi) => t.set_item("heading", num(psi))?,
            }
        }
        TrajectoryKind::Constant { x, y, psi } => {
            t.set_item("kind", "constant")?;
            t.set_item("x", num(x))?;
            t.set_item("y", num(y))?;
            t.set_item("psi", num(psi))?;
        }
    }
    Ok(t)
}

/// The dict of a `SetConfig` body (`decode_host`'s `config`); floats through `num`.
pub(crate) fn config_to_dict<'py>(
    py: Python<'py>,
    c: &BoardConfig,
    num: fn(f32) -> f64,
) -> PyResult<Bound<'py, PyDict>> {
    let cd = PyDict::new(py);
    cd.set_item("delay_samples", c.delay_samples)?;
    cd.set_item("extended_states", c.extended_states)?;
    // Codes outside the tables can be decoded (the board then refuses them); they are
    // given as their integer code.
    match name_of(&DISCRETIZATIONS, c.discretization) {
        Some(n) => cd.set_item("discretization", n)?,
        None => cd.set_item("discretization", c.discretization)?,
    }
    match name_of(&CONTROLLERS, c.controller) {
        Some(n) => cd.set_item("controller", n)?,
        None => cd.set_item("controller", c.controller)?,
    }
    cd.set_item("predictor_stages", c.predictor_stages)?;
    for (k, v) in [
        ("sample_time", c.sample_time),
        ("damping", c.damping),
        ("natural_frequency", c.natural_frequency),
        ("extra_pole", c.extra_pole),
    ] {
        cd.set_item(k, num(v))?;
    }
    cd.set_item("tracking_gain", PyList::new(py, c.tracking_gain.map(num))?)?;
    for (k, v) in [
        ("max_vx", c.max_vx),
        ("max_vy", c.max_vy),
        ("max_w", c.max_w),
        ("max_wheel_speed", c.max_wheel_speed),
        ("wheel_radius", c.wheel_radius),
        ("base_radius", c.base_radius),
        ("wheel_angle", c.wheel_angle),
        ("speed_kp", c.speed_kp),
        ("speed_ki", c.speed_ki),
        ("speed_ff", c.speed_ff),
    ] {
        cd.set_item(k, num(v))?;
    }
    cd.set_item("telemetry_divider", c.telemetry_divider)?;
    match &c.delay_estimation {
        None => cd.set_item("delay_estimation", py.None())?,
        Some(e) => {
            let ed = PyDict::new(py);
            let values = [
                e.initial,
                e.min,
                e.max,
                e.window,
                e.max_rate,
                e.min_confidence,
                e.probe_amplitude,
            ];
            for (k, v) in DELAY_ESTIMATION_KEYS.iter().zip(values) {
                ed.set_item(*k, num(v))?;
            }
            cd.set_item("delay_estimation", ed)?;
        }
    }
    cd.set_item("stage_gain", PyList::new(py, c.stage_gain.map(num))?)?;
    let pd = PyDict::new(py);
    pd.set_item("terms", PyList::new(py, c.predictor.terms)?)?;
    pd.set_item(
        "filter_bandwidth",
        PyList::new(py, c.predictor.filter_bandwidth.map(num))?,
    )?;
    pd.set_item(
        "outer_bandwidth",
        PyList::new(py, c.predictor.outer_bandwidth.map(num))?,
    )?;
    cd.set_item("predictor", pd)?;
    let code = match c.error_prediction {
        ErrorPrediction::Exponential => 0,
        ErrorPrediction::InFlight => 1,
    };
    cd.set_item("error_prediction", name_of(&ERROR_PREDICTIONS, code))?;
    match &c.blend_start {
        None => cd.set_item("blend_start", py.None())?,
        Some(b) => {
            let bd = PyDict::new(py);
            let values = [
                b.duration,
                b.max_speed,
                b.max_acceleration,
                b.max_turn_rate,
                b.max_angular_acceleration,
            ];
            for (k, v) in BLEND_KEYS.iter().zip(values) {
                bd.set_item(*k, num(v))?;
            }
            cd.set_item("blend_start", bd)?;
        }
    }
    Ok(cd)
}

/// `v` as the shortest decimal that reads back as the same f32 (0.005f32 → 0.005), for dicts
/// a person reads; encoding it again gives the same f32.
pub(crate) fn tidy(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(f64::from(v))
}

fn host_to_dict<'py>(py: Python<'py>, m: &HostMessage) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match m {
        HostMessage::Pose(p) => {
            d.set_item("type", "pose")?;
            d.set_item("seq", p.seq)?;
            d.set_item("host_time_us", p.host_time_us)?;
            d.set_item("x", f64::from(p.x))?;
            d.set_item("y", f64::from(p.y))?;
            d.set_item("psi", f64::from(p.psi))?;
            d.set_item("valid", p.valid)?;
        }
        HostMessage::Heartbeat { seq, host_time_us } => {
            d.set_item("type", "heartbeat")?;
            d.set_item("seq", *seq)?;
            d.set_item("host_time_us", *host_time_us)?;
        }
        HostMessage::Hello {
            host_nonce,
            virtual_time,
        } => {
            d.set_item("type", "hello")?;
            d.set_item("host_nonce", *host_nonce)?;
            d.set_item("virtual_time", *virtual_time)?;
        }
        HostMessage::StatusRequest { seq } => {
            d.set_item("type", "status_request")?;
            d.set_item("seq", *seq)?;
        }
        HostMessage::Arm { cmd_seq } => {
            d.set_item("type", "arm")?;
            d.set_item("cmd_seq", *cmd_seq)?;
        }
        HostMessage::Disarm { cmd_seq } => {
            d.set_item("type", "disarm")?;
            d.set_item("cmd_seq", *cmd_seq)?;
        }
        HostMessage::Stop { cmd_seq } => {
            d.set_item("type", "stop")?;
            d.set_item("cmd_seq", *cmd_seq)?;
        }
        HostMessage::StartTrajectory {
            cmd_seq,
            kind,
            start_time_us,
            initial_estimate,
        } => {
            d.set_item("type", "start_trajectory")?;
            d.set_item("cmd_seq", *cmd_seq)?;
            d.set_item("start_time_us", *start_time_us)?;
            let t = trajectory_to_dict(py, kind, f64::from)?;
            d.set_item("trajectory", t)?;
            match initial_estimate {
                Some(e) => d.set_item("initial_estimate", list3(py, e)?)?,
                None => d.set_item("initial_estimate", py.None())?,
            }
        }
        HostMessage::SetConfig { cmd_seq, config: c } => {
            d.set_item("type", "set_config")?;
            d.set_item("cmd_seq", *cmd_seq)?;
            let cd = config_to_dict(py, c, f64::from)?;
            d.set_item("config", cd)?;
        }
    }
    Ok(d)
}

fn counters_dict<'py>(py: Python<'py>, c: &LinkCounters) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("crc_errors", c.crc_errors)?;
    d.set_item("decode_errors", c.decode_errors)?;
    d.set_item("rejected_poses", c.rejected_poses)?;
    d.set_item("stale_poses", c.stale_poses)?;
    d.set_item("dropped_bytes", c.dropped_bytes)?;
    d.set_item("tx_dropped", c.tx_dropped)?;
    d.set_item("unauthenticated_frames", c.unauthenticated_frames)?;
    Ok(d)
}

fn board_to_dict<'py>(py: Python<'py>, m: &BoardMessage) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match m {
        BoardMessage::Telemetry(t) => {
            d.set_item("type", "telemetry")?;
            d.set_item("pose_seq", t.pose_seq)?;
            d.set_item("step", t.step)?;
            d.set_item("board_time_us", t.board_time_us)?;
            d.set_item("estimate", list3(py, &t.estimate)?)?;
            d.set_item(
                "predicted_disturbance",
                list3(py, &t.predicted_disturbance)?,
            )?;
            d.set_item("command_unsaturated", list3(py, &t.command_unsaturated)?)?;
            d.set_item("command", list3(py, &t.command)?)?;
            d.set_item("applied", list3(py, &t.applied)?)?;
            d.set_item("wheel_speeds", list3(py, &t.wheel_speeds)?)?;
            d.set_item("state_flags", t.state_flags)?;
            d.set_item("counters", counters_dict(py, &t.counters)?)?;
            d.set_item("step_cost", t.step_cost)?;
            d.set_item("delay_estimate", f64::from(t.delay_estimate))?;
            d.set_item("delay_confidence", f64::from(t.delay_confidence))?;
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
            d.set_item("type", "session")?;
            d.set_item("host_nonce", *host_nonce)?;
            d.set_item("boot_nonce", *boot_nonce)?;
            d.set_item("accepted", *accepted)?;
            d.set_item("reason", reason_name(*reason))?;
            d.set_item("state_flags", *state_flags)?;
            d.set_item("session", *session)?;
            d.set_item("tag", *tag)?;
        }
        BoardMessage::StatusReport(st) => {
            d.set_item("type", "status")?;
            d.set_item("seq", st.seq)?;
            d.set_item("board_time_us", st.board_time_us)?;
            d.set_item("state_flags", st.state_flags)?;
            d.set_item("session_nonce", st.session_nonce)?;
            d.set_item("boot_nonce", st.boot_nonce)?;
            d.set_item("sessions", st.sessions)?;
            d.set_item("counters", counters_dict(py, &st.counters)?)?;
            match st.last_safety_event {
                None => d.set_item("last_safety_event", py.None())?,
                Some(e) => {
                    let ev = PyDict::new(py);
                    ev.set_item("kind", safety_kind_name(e.kind))?;
                    ev.set_item("since_valid_us", e.since_valid_us)?;
                    d.set_item("last_safety_event", ev)?;
                }
            }
        }
        BoardMessage::HeartbeatEcho {
            seq,
            board_time_us,
            state_flags,
        } => {
            d.set_item("type", "heartbeat_echo")?;
            d.set_item("seq", *seq)?;
            d.set_item("board_time_us", *board_time_us)?;
            d.set_item("state_flags", *state_flags)?;
        }
        BoardMessage::Ack {
            cmd_seq,
            accepted,
            reason,
        } => {
            d.set_item("type", "ack")?;
            d.set_item("cmd_seq", *cmd_seq)?;
            d.set_item("accepted", *accepted)?;
            d.set_item("reason", reason_name(*reason))?;
        }
    }
    Ok(d)
}

fn error_record<'py>(
    py: Python<'py>,
    error: &ProtocolError,
    cmd_seq: Option<u16>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("type", "error")?;
    d.set_item("error", error_kind(error))?;
    d.set_item("message", error.to_string())?;
    d.set_item("cmd_seq", cmd_seq)?;
    Ok(d)
}

// ---------------------------------------------------------------------------------------------
// One-shot encode / decode.

fn frame_bytes<'py>(py: Python<'py>, buf: &[u8]) -> Bound<'py, PyBytes> {
    PyBytes::new(py, buf)
}

/// Encodes a host → board message dict as a whole frame (COBS, `0x00` delimiter included),
/// **unsigned** (counter and tag zero: a board refuses it as unauthenticated). What the host
/// sends is signed by a `LinkAuth`.
///
/// Float fields are rounded to f32 and may be NaN or infinite (the board rejects those; this
/// is how a test sends them). `ValueError` for a missing, unknown or out-of-range field,
/// `TypeError` for a field of the wrong type.
#[pyfunction]
pub fn encode_host<'py>(
    py: Python<'py>,
    message: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyBytes>> {
    let m = host_from_dict(message)?;
    let mut out = [0u8; proto::MAX_FRAME];
    let n = proto::encode_host(&m, &mut out).map_err(value_error)?;
    Ok(frame_bytes(py, &out[..n]))
}

/// The host's link authentication (the core's `HostAuth`, see `docs/security.md`): signs
/// every frame it encodes (counter and SipHash tag), and takes the board's `SessionReply`.
///
/// `key`: the 32-byte pre-shared key, or None for a board without one (the public all-zero
/// key: such a board refuses to arm unless started insecure).
#[pyclass(name = "LinkAuth", module = "omniadrc._native")]
pub struct PyLinkAuth {
    auth: proto::HostAuth,
    keyed: bool,
}

#[pymethods]
impl PyLinkAuth {
    #[new]
    #[pyo3(signature = (key = None))]
    fn new(key: Option<Cow<'_, [u8]>>) -> PyResult<Self> {
        let (psk, keyed) = match key {
            None => ([0u8; proto::auth::KEY_LEN], false),
            Some(k) => {
                let psk: [u8; proto::auth::KEY_LEN] = k.as_ref().try_into().map_err(|_| {
                    PyValueError::new_err(format!(
                        "a link key has {} bytes, got {}",
                        proto::auth::KEY_LEN,
                        k.len()
                    ))
                })?;
                (psk, true)
            }
        };
        Ok(Self {
            auth: proto::HostAuth::new(&psk),
            keyed,
        })
    }

    /// Encodes a host → board message dict as a whole signed frame (the next counter; the
    /// static key for `hello` and `status_request`, and for everything before a session).
    fn encode<'py>(
        &mut self,
        py: Python<'py>,
        message: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let m = host_from_dict(message)?;
        let mut out = [0u8; proto::MAX_FRAME];
        let n = proto::encode_host_signed(&m, &mut self.auth, &mut out).map_err(value_error)?;
        Ok(frame_bytes(py, &out[..n]))
    }

    /// Checks a `session` reply dict's tag with this key: True when it verifies (an accepted
    /// reply then gives the session key that signs every later frame), False when it does not
    /// (the board holds another key, or none).
    fn accept_reply(&mut self, reply: &Bound<'_, PyAny>) -> PyResult<bool> {
        let m = board_from_dict(reply)?;
        match self.auth.accept_reply(&m) {
            Ok(()) => Ok(true),
            Err(proto::auth::ReplyError::BadTag) => Ok(false),
            Err(proto::auth::ReplyError::NotAReply) => Err(PyValueError::new_err(
                "LinkAuth.accept_reply needs a session reply",
            )),
        }
    }

    /// True once a session key is in force.
    #[getter]
    fn has_session(&self) -> bool {
        self.auth.has_session()
    }

    /// The counter of the last frame signed.
    #[getter]
    fn counter(&self) -> u32 {
        self.auth.counter()
    }

    /// True when a key was given (False: the public all-zero key).
    #[getter]
    fn keyed(&self) -> bool {
        self.keyed
    }

    fn __repr__(&self) -> String {
        format!(
            "LinkAuth(keyed={}, session={}, counter={})",
            self.keyed,
            self.auth.has_session(),
            self.auth.counter()
        )
    }
}

/// What a board makes of 32 key-sector bytes: `"missing"` (erased, all 0xFF, or all zero),
/// `"insecure"` (the insecure marker) or `"key"`. `ValueError` for another length.
#[pyfunction]
pub fn link_key_kind(sector: Cow<'_, [u8]>) -> PyResult<&'static str> {
    let bytes: [u8; proto::auth::KEY_LEN] = sector.as_ref().try_into().map_err(|_| {
        PyValueError::new_err(format!(
            "a link key has {} bytes, got {}",
            proto::auth::KEY_LEN,
            sector.len()
        ))
    })?;
    Ok(match proto::LinkKey::from_sector(&bytes) {
        proto::LinkKey::Missing => "missing",
        proto::LinkKey::Insecure => "insecure",
        proto::LinkKey::Key(_) => "key",
    })
}

/// Encodes a board → host message dict as a whole frame (what the board sends).
#[pyfunction]
pub fn encode_board<'py>(
    py: Python<'py>,
    message: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyBytes>> {
    let m = board_from_dict(message)?;
    let mut out = [0u8; proto::MAX_FRAME];
    let n = proto::encode_board(&m, &mut out).map_err(value_error)?;
    Ok(frame_bytes(py, &out[..n]))
}

/// Decodes one host → board frame (with or without its trailing `0x00`, nothing else) into a
/// message dict. `ValueError` with the core's error text if it does not decode.
#[pyfunction]
pub fn decode_host<'py>(py: Python<'py>, frame: Cow<'_, [u8]>) -> PyResult<Bound<'py, PyDict>> {
    let m = proto::decode_host_frame(&frame).map_err(value_error)?;
    host_to_dict(py, &m)
}

/// Decodes one board → host frame into a message dict. `ValueError` if it does not decode.
#[pyfunction]
pub fn decode_board<'py>(py: Python<'py>, frame: Cow<'_, [u8]>) -> PyResult<Bound<'py, PyDict>> {
    let m = proto::decode_board_frame(&frame).map_err(value_error)?;
    board_to_dict(py, &m)
}

/// The names of the state flag bits set in `flags` (unknown bits are ignored).
#[pyfunction]
pub fn state_flag_names(flags: u16) -> Vec<&'static str> {
    STATE_FLAGS
        .iter()
        .filter(|(_, bit)| flags & bit != 0)
        .map(|(n, _)| *n)
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Streaming decoder.

/// Splits a byte stream into messages: the core's `FrameDecoder` (resynchronises at the next
/// `0x00` after any corruption, bounded work per byte, no allocation in the core).
///
/// `direction` is the direction of the messages decoded: `"board"` (board → host, what the
/// host receives; the default) or `"host"` (host → board, what a board receives).
/// `replay_check` (host direction): refuse, as the board does, a session frame whose counter
/// is not above the last one seen (error kind `unauthenticated`); the tag is not checked (the
/// host's shadow of the board's decoder: its own frames, duplicated or reordered by a fault).
#[pyclass(name = "FrameDecoder", module = "omniadrc._native")]
pub struct PyFrameDecoder {
    decoder: PayloadDecoder,
    board: bool,
    replay_check: bool,
    last_counter: Option<u32>,
}

#[pymethods]
impl PyFrameDecoder {
    #[new]
    #[pyo3(signature = (direction = "board", replay_check = false))]
    fn new(direction: &str, replay_check: bool) -> PyResult<Self> {
        let board = match direction {
            "board" => true,
            "host" => false,
            other => {
                return Err(PyValueError::new_err(format!(
                    "direction must be \"board\" or \"host\", got {other:?}"
                )))
            }
        };
        Ok(Self {
            decoder: PayloadDecoder::new(),
            board,
            replay_check,
            last_counter: None,
        })
    }

    /// The direction decoded (`"board"` or `"host"`).
    #[getter]
    fn direction(&self) -> &'static str {
        if self.board {
            "board"
        } else {
            "host"
        }
    }

    /// Feeds received bytes; returns, in order, a dict per complete frame: the decoded message,
    /// or an error record `{"type": "error", "error": kind, "message": text, "cmd_seq": int |
    /// None}` (kind: cobs, overflow, too_short, crc, version, type, length, field). A frame left
    /// incomplete stays in the decoder for the next call. Never raises for any input.
    fn feed<'py>(&mut self, py: Python<'py>, data: Cow<'_, [u8]>) -> PyResult<Bound<'py, PyList>> {
        let out = PyList::empty(py);
        if self.board {
            for r in self.decoder.board_messages(&data) {
                match r {
                    Ok(m) => out.append(board_to_dict(py, &m)?)?,
                    Err(rej) => out.append(error_record(py, &rej.error, rej.cmd_seq)?)?,
                }
            }
        } else {
            let check = self.replay_check;
            for &b in data.iter() {
                let last = &mut self.last_counter;
                let r = self.decoder.push_host_verified(b, |frame| {
                    if !check
                        || proto::auth::key_use(frame.type_code()) != proto::auth::KeyUse::Session
                    {
                        return Ok(());
                    }
                    let counter = frame.counter();
                    match *last {
                        Some(l) if counter <= l => {
                            Err(proto::AuthError::Replayed { counter, last: l })
                        }
                        _ => {
                            *last = Some(counter);
                            Ok(())
                        }
                    }
                });
                match r {
                    None => {}
                    Some(Ok(m)) => out.append(host_to_dict(py, &m)?)?,
                    Some(Err(rej)) => out.append(error_record(py, &rej.error, rej.cmd_seq)?)?,
                }
            }
        }
        Ok(out)
    }

    /// Forgets the last counter seen (`replay_check`): a new session's counters start at 1.
    fn reset_replay(&mut self) {
        self.last_counter = None;
    }

    /// The core's counters since construction or `reset_counters()`: frames, cobs_errors,
    /// overflow_errors, too_short_errors, crc_errors, version_errors, type_errors,
    /// length_errors, field_errors, dropped_bytes, decode_errors (all but CRC and
    /// unauthenticated), and unauthenticated (`replay_check`).
    #[getter]
    fn counters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self.decoder.counters();
        let d = PyDict::new(py);
        d.set_item("frames", c.frames)?;
        d.set_item("cobs_errors", c.cobs_errors)?;
        d.set_item("overflow_errors", c.overflow_errors)?;
        d.set_item("too_short_errors", c.too_short_errors)?;
        d.set_item("crc_errors", c.crc_errors)?;
        d.set_item("version_errors", c.version_errors)?;
        d.set_item("type_errors", c.type_errors)?;
        d.set_item("length_errors", c.length_errors)?;
        d.set_item("field_errors", c.field_errors)?;
        d.set_item("dropped_bytes", c.dropped_bytes)?;
        d.set_item("decode_errors", c.decode_errors())?;
        d.set_item("unauthenticated", c.unauthenticated)?;
        Ok(d)
    }

    /// True while bytes of an unfinished frame are held.
    #[getter]
    fn in_frame(&self) -> bool {
        self.decoder.in_frame()
    }

    /// Drops the partial frame (after a reconnect); its bytes count as dropped.
    fn reset(&mut self) {
        self.decoder.reset();
    }

    /// Zeroes the counters.
    fn reset_counters(&mut self) {
        self.decoder.reset_counters();
    }

    fn __repr__(&self) -> String {
        format!(
            "FrameDecoder(direction={:?}, frames={})",
            self.direction(),
            self.decoder.counters().frames
        )
    }
}

// ---------------------------------------------------------------------------------------------
// The board's pose acceptance rule.

/// The board's pose gate (the core's `PoseGate`): strictly increasing `seq`, non-decreasing
/// `host_time_us`, finite fields within the limits (m, m, rad). The host uses it to know which
/// of the poses it sent the board will use, with the board's own rule.
#[pyclass(name = "PoseGate", module = "omniadrc._native")]
pub struct PyPoseGate {
    gate: PoseGate,
}

#[pymethods]
impl PyPoseGate {
    #[new]
    #[pyo3(signature = (max_abs_x = None, max_abs_y = None, max_abs_psi = None))]
    fn new(max_abs_x: Option<f64>, max_abs_y: Option<f64>, max_abs_psi: Option<f64>) -> Self {
        let d = PoseLimits::DEFAULT;
        Self {
            gate: PoseGate::new(PoseLimits {
                max_abs_x: max_abs_x.map_or(d.max_abs_x, |v| v as f32),
                max_abs_y: max_abs_y.map_or(d.max_abs_y, |v| v as f32),
                max_abs_psi: max_abs_psi.map_or(d.max_abs_psi, |v| v as f32),
            }),
        }
    }

    /// Checks a `pose` message dict and, if accepted, records it as the last one. Returns
    /// `"measured"` or `"occluded"` (accepted), or the rejection: `"duplicate"`, `"older"`
    /// (both counted as stale by the board), `"non_finite"`, `"out_of_range"`.
    fn check(&mut self, pose: &Bound<'_, PyAny>) -> PyResult<&'static str> {
        let p = match host_from_dict(pose)? {
            HostMessage::Pose(p) => p,
            other => {
                return Err(PyValueError::new_err(format!(
                    "PoseGate.check needs a pose message, got {:?}",
                    other.message_type()
                )))
            }
        };
        Ok(pose_check_name(self.gate.check(&p)))
    }

    /// `(seq, host_time_us)` of the last accepted sample, or None.
    #[getter]
    fn last(&self) -> Option<(u32, u64)> {
        self.gate.last()
    }

    /// Forgets the last accepted sample (the firmware does this on `Arm`).
    fn reset(&mut self) {
        self.gate.reset();
    }
}

// ---------------------------------------------------------------------------------------------
// Registration.

/// Adds the protocol functions, classes and constants to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_function(wrap_pyfunction!(encode_host, m)?)?;
    m.add_function(wrap_pyfunction!(encode_board, m)?)?;
    m.add_function(wrap_pyfunction!(decode_host, m)?)?;
    m.add_function(wrap_pyfunction!(decode_board, m)?)?;
    m.add_function(wrap_pyfunction!(state_flag_names, m)?)?;
    m.add_function(wrap_pyfunction!(link_key_kind, m)?)?;
    m.add_class::<PyLinkAuth>()?;
    m.add("LINK_KEY_LEN", proto::auth::KEY_LEN)?;
    m.add(
        "INSECURE_KEY_MARKER",
        PyBytes::new(py, &proto::auth::INSECURE_MARKER),
    )?;
    m.add_class::<PyFrameDecoder>()?;
    m.add_class::<PyPoseGate>()?;
    m.add("PROTOCOL_VERSION", proto::PROTOCOL_VERSION)?;
    m.add("MAX_PAYLOAD", proto::MAX_PAYLOAD)?;
    m.add("MAX_FRAME", proto::MAX_FRAME)?;
    let flags = PyDict::new(py);
    for (name, bit) in STATE_FLAGS {
        flags.set_item(name, bit)?;
    }
    m.add("STATE_FLAGS", flags)?;
    let reasons = PyDict::new(py);
    let texts = PyDict::new(py);
    for r in AckReason::ALL {
        reasons.set_item(reason_name(r), r.code())?;
        texts.set_item(reason_name(r), r.to_string())?;
    }
    m.add("ACK_REASONS", reasons)?;
    m.add("ACK_REASON_TEXT", texts)?;
    let controllers = PyDict::new(py);
    for (name, code) in CONTROLLERS {
        controllers.set_item(name, code)?;
    }
    m.add("PROTOCOL_CONTROLLERS", controllers)?;
    let sizes = PyDict::new(py);
    for t in proto::MessageType::ALL {
        let name = match t {
            proto::MessageType::Pose => "pose",
            proto::MessageType::Heartbeat => "heartbeat",
            proto::MessageType::Hello => "hello",
            proto::MessageType::StatusRequest => "status_request",
            proto::MessageType::Arm => "arm",
            proto::MessageType::Disarm => "disarm",
            proto::MessageType::StartTrajectory => "start_trajectory",
            proto::MessageType::Stop => "stop",
            proto::MessageType::SetConfig => "set_config",
            proto::MessageType::Telemetry => "telemetry",
            proto::MessageType::HeartbeatEcho => "heartbeat_echo",
            proto::MessageType::Ack => "ack",
            proto::MessageType::SessionReply => "session",
            proto::MessageType::StatusReport => "status",
        };
        sizes.set_item(name, t.body_len())?;
    }
    m.add("MESSAGE_BODY_LEN", sizes)?;
    Ok(())
}
