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

use omniadrc_core::protocol::{
    self as proto, heading_code, state_flags, AckReason, BoardConfig, BoardMessage, Code,
    HostMessage, PayloadDecoder, PoseGate, PoseLimits, PoseRejection, PoseUse, ProtocolError,
    Schema, TrajectoryKind, TrajectoryShape, Visitor, TRAJECTORY_SHAPES, TRAJECTORY_SLOTS,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyInt, PyList, PyString};

use crate::convert::value_error;

// ---------------------------------------------------------------------------------------------
// Names of codes.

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

    /// Exactly three ints in 0..=255 (list, tuple or array).
    fn u8x3(&mut self, key: &str) -> PyResult<[u8; 3]> {
        let v = self.item(key)?;
        if v.is_instance_of::<PyString>() || v.is_instance_of::<PyBytes>() {
            return Err(self.type_error(key, "a sequence of 3 ints", &v));
        }
        let Ok(iter) = v.try_iter() else {
            return Err(self.type_error(key, "a sequence of 3 ints", &v));
        };
        let items: Vec<Bound<'py, PyAny>> = iter.take(4).collect::<PyResult<_>>()?;
        if items.len() != 3 {
            return Err(PyValueError::new_err(format!(
                "{}: field {key:?} must have 3 components, got {}",
                self.what,
                if items.len() > 3 {
                    "more".to_owned()
                } else {
                    items.len().to_string()
                }
            )));
        }
        let mut out = [0u8; 3];
        for (slot, item) in out.iter_mut().zip(&items) {
            if item.is_instance_of::<PyBool>() || !item.is_instance_of::<PyInt>() {
                return Err(self.type_error(key, "a sequence of 3 ints", item));
            }
            *slot = item.extract::<u8>().map_err(|_| {
                PyValueError::new_err(format!(
                    "{}: field {key:?} must hold ints in 0..=255, got {}",
                    self.what,
                    repr(item)
                ))
            })?;
        }
        Ok(out)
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

impl<'py> Fields<'py> {
    /// The sub-reader of the nested dict at `key` (`what` becomes `what.key`).
    fn nested_fields(&mut self, key: &str) -> PyResult<Fields<'py>> {
        let v = self.item(key)?;
        let what = format!("{}.{key}", self.what);
        Fields::new(&v, &what)
    }

    /// `None`, or the struct of the nested dict at `key` (read whole).
    fn optional<T: Schema>(&mut self, key: &str) -> PyResult<Option<T>> {
        let v = self.item(key)?;
        if v.is_none() {
            return Ok(None);
        }
        let mut f = Fields::new(&v, &format!("{}.{key}", self.what))?;
        let mut t = T::zeroed();
        t.visit(&mut f)?;
        f.finish()?;
        Ok(Some(t))
    }
}

/// The kinds a [`Fields`] reads with its own method of the same name.
macro_rules! fields_kinds {
    ($($kind:ident: $t:ty),*) => {
        $(fn $kind(&mut self, name: &'static str, v: &mut $t) -> PyResult<()> {
            *v = Fields::$kind(self, name)?;
            Ok(())
        })*
    };
}

/// The dict reader: fills a message from its dict, field by field of the core's declaration
/// ([`Schema`]), with the dict keys the declaration names.
impl Visitor for Fields<'_> {
    type Error = PyErr;
    fields_kinds!(u8: u8, u16: u16, u32: u32, u64: u64, f32: f32, f32x3: [f32; 3], bool: bool);
    fn u8x3(&mut self, name: &'static str, v: &mut [u8; 3]) -> PyResult<()> {
        *v = Fields::u8x3(self, name)?;
        Ok(())
    }
    fn named_u8(
        &mut self,
        name: &'static str,
        v: &mut u8,
        names: &'static [(&'static str, u8)],
    ) -> PyResult<()> {
        *v = self.code(name, names)?;
        Ok(())
    }
    /// By name only (`"must be one of …"`, or `"must be a or b"` for two names).
    fn code<C: Code>(&mut self, name: &'static str, v: &mut C) -> PyResult<()> {
        let given = self.string(name)?;
        *v = C::ALL
            .iter()
            .copied()
            .find(|c| c.name() == given)
            .ok_or_else(|| {
                let names: Vec<_> = C::ALL.iter().map(|c| c.name()).collect();
                let choice = match names.as_slice() {
                    [a, b] => format!("{a} or {b}"),
                    _ => format!("one of {}", names.join(", ")),
                };
                PyValueError::new_err(format!(
                    "{}: \"{name}\" must be {choice}, got {given:?}",
                    self.what
                ))
            })?;
        Ok(())
    }
    fn nested<T: Schema>(&mut self, name: &'static str, v: &mut T) -> PyResult<()> {
        let mut f = self.nested_fields(name)?;
        v.visit(&mut f)?;
        f.finish()
    }
    fn option<T: Schema>(
        &mut self,
        name: &'static str,
        v: &mut Option<T>,
        _flag: &'static str,
    ) -> PyResult<()> {
        *v = self.optional(name)?;
        Ok(())
    }
    fn option_f32x3(
        &mut self,
        name: &'static str,
        v: &mut Option<[f32; 3]>,
        _flag: &'static str,
    ) -> PyResult<()> {
        *v = self.optional_f32x3(name)?;
        Ok(())
    }
    fn tagged_option<T: Schema>(&mut self, name: &'static str, v: &mut Option<T>) -> PyResult<()> {
        *v = self.optional(name)?;
        Ok(())
    }
    fn trajectory(&mut self, name: &'static str, v: &mut TrajectoryKind) -> PyResult<()> {
        let mut t = self.nested_fields(name)?;
        *v = parse_trajectory(&mut t)?;
        t.finish()
    }
}

/// A wire trajectory from a `trajectory` dict: `kind` and the parameters that
/// [`TRAJECTORY_SHAPES`] names for it (`heading`: `"tangent"` or a fixed heading, rad).
fn parse_trajectory(f: &mut Fields<'_>) -> PyResult<TrajectoryKind> {
    let kind = f.string("kind")?;
    let kinds: Vec<(&str, u8)> = TRAJECTORY_SHAPES.iter().map(|s| (s.name, s.code)).collect();
    let code = code_of(&kinds, &kind, &format!("{}: \"kind\"", f.what))?;
    let Some(shape) = TrajectoryShape::of_code(code) else {
        return Err(PyValueError::new_err(format!("{}: no kind {code}", f.what)));
    };
    let mut slots = [0.0f32; TRAJECTORY_SLOTS];
    for (slot, key) in slots.iter_mut().zip(shape.params) {
        *slot = f.f32(key)?;
    }
    let mut heading = heading_code::FIXED;
    if shape.heading {
        let h = f.item("heading")?;
        if let Ok(s) = h.cast::<PyString>() {
            if s.to_str()? != "tangent" {
                return Err(PyValueError::new_err(format!(
                    "{}: \"heading\" must be \"tangent\" or a fixed heading in rad, got {}",
                    f.what,
                    repr(&h)
                )));
            }
            heading = heading_code::TANGENT;
        } else {
            slots[shape.params.len()] = f.float_of("heading", &h)?;
        }
    }
    Ok(TrajectoryKind::from_wire_slots(code, heading, &slots))
}

/// A wire trajectory from its dict (the `trajectory` of a `start_trajectory` message).
pub(crate) fn trajectory_from_dict(obj: &Bound<'_, PyAny>) -> PyResult<TrajectoryKind> {
    let mut f = Fields::new(obj, "trajectory")?;
    let kind = parse_trajectory(&mut f)?;
    f.finish()?;
    Ok(kind)
}

/// A message of the direction `host` from its dict: the `"type"` names the message
/// ([`MessageType::name`](proto::MessageType::name)), the other keys are its declared fields.
fn message_from_dict<'py>(
    obj: &Bound<'py, PyAny>,
    host: bool,
) -> PyResult<(Fields<'py>, proto::MessageType)> {
    let direction = if host { "host" } else { "board" };
    let mut f = Fields::new(obj, &format!("{direction} message"))?;
    let kind = f.string("type")?;
    let Some(t) = proto::MessageType::ALL
        .into_iter()
        .find(|t| t.is_host_to_board() == host && t.name() == kind)
    else {
        let known = if host {
            "pose, heartbeat, hello, status_request, arm, disarm, stop, start_trajectory, \
             set_config"
        } else {
            "telemetry, heartbeat_echo, ack, session, status"
        };
        return Err(PyValueError::new_err(format!(
            "unknown {direction} message type {kind:?} ({known})"
        )));
    };
    f.what = kind;
    Ok((f, t))
}

/// A host → board message from its dict.
fn host_from_dict(obj: &Bound<'_, PyAny>) -> PyResult<HostMessage> {
    let (mut f, t) = message_from_dict(obj, true)?;
    let mut m = HostMessage::zeroed(t).ok_or_else(|| PyValueError::new_err("not a host type"))?;
    m.visit_body(&mut f)?;
    f.finish()?;
    Ok(m)
}

/// A board → host message from its dict.
fn board_from_dict(obj: &Bound<'_, PyAny>) -> PyResult<BoardMessage> {
    let (mut f, t) = message_from_dict(obj, false)?;
    let mut m = BoardMessage::zeroed(t).ok_or_else(|| PyValueError::new_err("not a board type"))?;
    m.visit_body(&mut f)?;
    f.finish()?;
    Ok(m)
}

// ---------------------------------------------------------------------------------------------
// Writing a message dict.

/// The dict writer: one item per declared field ([`Schema`]); floats through `num`, triples
/// as lists, absent options as `None`, codes by name (a configuration code outside its table
/// as its integer: it can be decoded, the board then refuses it).
struct ToDict<'py> {
    dict: Bound<'py, PyDict>,
    num: fn(f32) -> f64,
}

impl<'py> ToDict<'py> {
    fn new(py: Python<'py>, num: fn(f32) -> f64) -> Self {
        Self {
            dict: PyDict::new(py),
            num,
        }
    }

    fn list3(&self, v: &[f32; 3]) -> PyResult<Bound<'py, PyList>> {
        PyList::new(self.dict.py(), v.map(self.num))
    }

    fn dict_of<T: Schema>(&self, v: &mut T) -> PyResult<Bound<'py, PyDict>> {
        let mut d = ToDict::new(self.dict.py(), self.num);
        v.visit(&mut d)?;
        Ok(d.dict)
    }
}

/// The kinds a [`ToDict`] sets as they are (Python ints and bools).
macro_rules! as_is_kinds {
    ($($t:ident),*) => {
        $(fn $t(&mut self, name: &'static str, v: &mut $t) -> PyResult<()> {
            self.dict.set_item(name, *v)
        })*
    };
}

impl Visitor for ToDict<'_> {
    type Error = PyErr;
    as_is_kinds!(u8, u16, u32, u64, bool);
    fn f32(&mut self, name: &'static str, v: &mut f32) -> PyResult<()> {
        self.dict.set_item(name, (self.num)(*v))
    }
    fn f32x3(&mut self, name: &'static str, v: &mut [f32; 3]) -> PyResult<()> {
        self.dict.set_item(name, self.list3(v)?)
    }
    fn u8x3(&mut self, name: &'static str, v: &mut [u8; 3]) -> PyResult<()> {
        self.dict
            .set_item(name, PyList::new(self.dict.py(), v.iter())?)
    }
    fn named_u8(
        &mut self,
        name: &'static str,
        v: &mut u8,
        names: &'static [(&'static str, u8)],
    ) -> PyResult<()> {
        match name_of(names, *v) {
            Some(n) => self.dict.set_item(name, n),
            None => self.dict.set_item(name, *v),
        }
    }
    fn code<C: Code>(&mut self, name: &'static str, v: &mut C) -> PyResult<()> {
        self.dict.set_item(name, v.name())
    }
    fn nested<T: Schema>(&mut self, name: &'static str, v: &mut T) -> PyResult<()> {
        let d = self.dict_of(v)?;
        self.dict.set_item(name, d)
    }
    fn option<T: Schema>(
        &mut self,
        name: &'static str,
        v: &mut Option<T>,
        _flag: &'static str,
    ) -> PyResult<()> {
        self.tagged_option(name, v)
    }
    fn option_f32x3(
        &mut self,
        name: &'static str,
        v: &mut Option<[f32; 3]>,
        _flag: &'static str,
    ) -> PyResult<()> {
        match v {
            Some(x) => self.dict.set_item(name, self.list3(x)?),
            None => self.dict.set_item(name, self.dict.py().None()),
        }
    }
    fn tagged_option<T: Schema>(&mut self, name: &'static str, v: &mut Option<T>) -> PyResult<()> {
        match v {
            Some(t) => {
                let d = self.dict_of(t)?;
                self.dict.set_item(name, d)
            }
            None => self.dict.set_item(name, self.dict.py().None()),
        }
    }
    fn trajectory(&mut self, name: &'static str, v: &mut TrajectoryKind) -> PyResult<()> {
        let t = trajectory_to_dict(self.dict.py(), v, self.num)?;
        self.dict.set_item(name, t)
    }
}

/// The dict of a wire trajectory (`decode_host`'s `trajectory`); floats through `num`.
pub(crate) fn trajectory_to_dict<'py>(
    py: Python<'py>,
    kind: &TrajectoryKind,
    num: fn(f32) -> f64,
) -> PyResult<Bound<'py, PyDict>> {
    let t = PyDict::new(py);
    let (code, heading, slots) = kind.wire_slots();
    let shape = TrajectoryShape::of_code(code)
        .ok_or_else(|| PyValueError::new_err(format!("no trajectory kind {code}")))?;
    t.set_item("kind", shape.name)?;
    for (key, v) in shape.params.iter().zip(slots) {
        t.set_item(*key, num(v))?;
    }
    if shape.heading {
        if heading == heading_code::TANGENT {
            t.set_item("heading", "tangent")?;
        } else {
            t.set_item("heading", num(slots[shape.params.len()]))?;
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
    let mut c = *c;
    ToDict::new(py, num).dict_of(&mut c)
}

/// `v` as the shortest decimal that reads back as the same f32 (0.005f32 → 0.005), for dicts
/// a person reads; encoding it again gives the same f32.
pub(crate) fn tidy(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(f64::from(v))
}

fn host_to_dict<'py>(py: Python<'py>, m: &HostMessage) -> PyResult<Bound<'py, PyDict>> {
    let mut d = ToDict::new(py, f64::from);
    d.dict.set_item("type", m.message_type().name())?;
    let mut m = *m;
    m.visit_body(&mut d)?;
    Ok(d.dict)
}

fn board_to_dict<'py>(py: Python<'py>, m: &BoardMessage) -> PyResult<Bound<'py, PyDict>> {
    let mut d = ToDict::new(py, f64::from);
    d.dict.set_item("type", m.message_type().name())?;
    let mut m = *m;
    m.visit_body(&mut d)?;
    Ok(d.dict)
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
        reasons.set_item(r.name(), r.code())?;
        texts.set_item(r.name(), r.to_string())?;
    }
    m.add("ACK_REASONS", reasons)?;
    m.add("ACK_REASON_TEXT", texts)?;
    let controllers = PyDict::new(py);
    for (name, code) in proto::CONTROLLER_NAMES {
        controllers.set_item(name, code)?;
    }
    m.add("PROTOCOL_CONTROLLERS", controllers)?;
    let sizes = PyDict::new(py);
    for t in proto::MessageType::ALL {
        sizes.set_item(t.name(), t.body_len())?;
    }
    m.add("MESSAGE_BODY_LEN", sizes)?;
    Ok(())
}
