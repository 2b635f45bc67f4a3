//! The one declaration of every message body: each body lists its fields once, in wire order,
//! with their wire kind ([`Schema::visit`]), and every reader of the layout walks that list
//! with a [`Visitor`]:
//!
//! - the little-endian body writer (encode) and reader (parse, with the [`BadField`] rules of
//!   the module header) of `protocol/message.rs`;
//! - [`Layout`], which yields each field's name, offset and width: the unit tests check the
//!   module header's tables and the body lengths ([`MessageType::body_len`]) against it;
//! - in the Python bindings, a dict writer and a dict reader (the dicts' keys are the names
//!   given here).
//!
//! The visitors are generic and monomorphised (no dynamic dispatch, nothing allocates). On the
//! chip they cost about what the hand-written codec they replaced did: QEMU instruction counts
//! when they came in, for a whole frame (CRC and trailer included), were 672 against 625 to
//! decode a pose, 1583 against 1976 to encode a telemetry frame.
//!
//! The declarations are in `protocol/message.rs` (`schema!` for a struct,
//! `message_schema!` for the variants of [`HostMessage`](super::HostMessage) and
//! [`BoardMessage`](super::BoardMessage)). A new wire field is one line in its declaration
//! (plus the field in its Rust type; the destructuring in the generated code makes the compiler
//! refuse a declaration that misses a field), e.g. a `u16` after `telemetry_divider`:
//!
//! ```text
//!     telemetry_divider: u8,
//!     new_field: u16,            // ← the one new line of the schema
//! ```
//!
//! and then the new body length in [`MessageType::body_len`] and the header's tables, which
//! the tests check against the declaration (and [`PROTOCOL_VERSION`](super::PROTOCOL_VERSION)
//! + 1).
//!
//! [`BadField`]: super::ProtocolError::BadField
//! [`MessageType::body_len`]: super::MessageType::body_len

use super::message::TrajectoryKind;

/// The wire kinds a field can have. Each method takes the field's name (the key of the Python
/// dict) and the field; a writer reads it, a reader sets it.
pub trait Visitor: Sized {
    /// What a visit can fail with (the reader: [`ProtocolError`](super::ProtocolError)).
    type Error;
    /// One byte.
    fn u8(&mut self, name: &'static str, v: &mut u8) -> Result<(), Self::Error>;
    /// Little-endian `u16`.
    fn u16(&mut self, name: &'static str, v: &mut u16) -> Result<(), Self::Error>;
    /// Little-endian `u32`.
    fn u32(&mut self, name: &'static str, v: &mut u32) -> Result<(), Self::Error>;
    /// Little-endian `u64`.
    fn u64(&mut self, name: &'static str, v: &mut u64) -> Result<(), Self::Error>;
    /// IEEE 754 binary32 bits, little-endian; any bit pattern (NaN too).
    fn f32(&mut self, name: &'static str, v: &mut f32) -> Result<(), Self::Error>;
    /// Three `f32` (x, y, ψ or a body-frame vector).
    fn f32x3(&mut self, name: &'static str, v: &mut [f32; 3]) -> Result<(), Self::Error>;
    /// Three bytes (a count per axis x, y, ψ); a list of three ints in Python.
    fn u8x3(&mut self, name: &'static str, v: &mut [u8; 3]) -> Result<(), Self::Error> {
        for x in v.iter_mut() {
            self.u8(name, x)?;
        }
        Ok(())
    }
    /// One byte, 0 or 1 (any other value is a `BadField`).
    fn bool(&mut self, name: &'static str, v: &mut bool) -> Result<(), Self::Error>;
    /// A configuration code the board interprets: one byte taken as it is on the wire (range
    /// checks are the receiver's); `names` names the defined codes (Python shows the name,
    /// or the integer for a code outside the table).
    fn named_u8(
        &mut self,
        name: &'static str,
        v: &mut u8,
        names: &'static [(&'static str, u8)],
    ) -> Result<(), Self::Error> {
        let _ = names;
        self.u8(name, v)
    }
    /// A structural code ([`Code`]): one byte, an undefined value is a `BadField`.
    fn code<C: Code>(&mut self, name: &'static str, v: &mut C) -> Result<(), Self::Error>;
    /// A nested struct, its fields inline on the wire (a nested dict in Python).
    fn nested<T: Schema>(&mut self, name: &'static str, v: &mut T) -> Result<(), Self::Error> {
        let _ = name;
        v.visit(self)
    }
    /// An optional struct: a `bool` named `flag`, then the struct's fields, all-zero bits when
    /// absent (a `BadField` at the first field that is not). `None` in Python when absent.
    fn option<T: Schema>(
        &mut self,
        name: &'static str,
        v: &mut Option<T>,
        flag: &'static str,
    ) -> Result<(), Self::Error>;
    /// An optional `[f32; 3]`: a `bool` named `flag`, then three `f32`, all-zero bits when
    /// absent (a `BadField` at the first component that is not).
    fn option_f32x3(
        &mut self,
        name: &'static str,
        v: &mut Option<[f32; 3]>,
        flag: &'static str,
    ) -> Result<(), Self::Error>;
    /// An optional struct without a flag: its first field is a [`Code`] whose wire value 0
    /// means absent, and then all its bytes are zero (a `BadField` at the first field that is
    /// not). Present, the code is one of the struct's defined codes (none of them 0).
    fn tagged_option<T: Schema>(
        &mut self,
        name: &'static str,
        v: &mut Option<T>,
    ) -> Result<(), Self::Error>;
    /// The reference trajectory of `StartTrajectory`: `kind` u8 · `heading` u8 · `params`
    /// 9 × f32, laid out by [`TRAJECTORY_SHAPES`](super::TRAJECTORY_SHAPES) (unused slots
    /// all-zero bits).
    fn trajectory(&mut self, name: &'static str, v: &mut TrajectoryKind)
        -> Result<(), Self::Error>;
}

/// A type with a blank value: all-zero fields (the value a reader starts from).
pub trait Zeroed {
    /// All fields zero (`false`, `None`, the first code).
    fn zeroed() -> Self;
}

/// A struct whose wire layout is declared: its fields in wire order with their kinds.
pub trait Schema: Zeroed {
    /// Visits every field, in wire order.
    fn visit<V: Visitor>(&mut self, v: &mut V) -> Result<(), V::Error>;
}

/// A one-byte enumeration on the wire, with a name per value (the Python spelling).
pub trait Code: Copy + Zeroed + 'static {
    /// Every value, in code order.
    const ALL: &'static [Self];
    /// The wire code.
    fn code(self) -> u8;
    /// The snake_case name (Python).
    fn name(self) -> &'static str;
    /// The value of a wire code, if defined.
    fn from_code(code: u8) -> Option<Self> {
        Self::ALL.iter().copied().find(|c| c.code() == code)
    }
}

macro_rules! zeroed_as {
    ($($t:ty = $v:expr),* $(,)?) => {
        $(impl Zeroed for $t {
            #[inline]
            fn zeroed() -> Self {
                $v
            }
        })*
    };
}

zeroed_as! {
    u8 = 0, u16 = 0, u32 = 0, u64 = 0, f32 = 0.0, bool = false, [f32; 3] = [0.0; 3],
    TrajectoryKind = TrajectoryKind::PaperExperiment,
}

impl<T> Zeroed for Option<T> {
    #[inline]
    fn zeroed() -> Self {
        None
    }
}

/// One field of a body layout, as [`Layout`] yields it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FieldLayout {
    /// The field's name (for an option's flag, the flag's name).
    pub name: &'static str,
    /// Offset in the body, bytes.
    pub offset: usize,
    /// Width, bytes (a nested struct: all its fields).
    pub width: usize,
    /// Width of one element (`f32x3` and the trajectory's parameters: 4; else `width`).
    pub element: usize,
    /// Nesting depth: 0 for the body's own fields, +1 inside a nested struct or option.
    pub depth: usize,
    /// True for a nested struct or an option's struct (its fields follow, one deeper).
    pub group: bool,
}

/// A visitor that yields the layout of a body (each field's offset and width, groups before
/// their fields) to a callback; it reads no value.
pub struct Layout<F: FnMut(FieldLayout)> {
    offset: usize,
    depth: usize,
    out: F,
}

impl<F: FnMut(FieldLayout)> Layout<F> {
    /// A layout from offset 0 that calls `out` per field.
    pub fn new(out: F) -> Self {
        Self {
            offset: 0,
            depth: 0,
            out,
        }
    }

    /// Bytes laid out so far (after a whole visit: the body length).
    pub fn len(&self) -> usize {
        self.offset
    }

    /// True when nothing was laid out yet.
    pub fn is_empty(&self) -> bool {
        self.offset == 0
    }

    fn leaf(&mut self, name: &'static str, width: usize, element: usize) {
        (self.out)(FieldLayout {
            name,
            offset: self.offset,
            width,
            element,
            depth: self.depth,
            group: false,
        });
        self.offset += width;
    }

    fn group<T: Schema>(&mut self, name: &'static str) {
        let start = self.offset;
        // The group's own entry needs its width first: count it with a silent layout.
        let width = width_of::<T>();
        (self.out)(FieldLayout {
            name,
            offset: start,
            width,
            element: width,
            depth: self.depth,
            group: true,
        });
        self.depth += 1;
        let _ = T::zeroed().visit(self);
        self.depth -= 1;
    }
}

/// The wire width of a struct's fields, bytes.
pub fn width_of<T: Schema>() -> usize {
    let mut l = Layout::new(|_| {});
    let _ = T::zeroed().visit(&mut l);
    l.len()
}

/// The kinds of one fixed width (that of their Rust type) in [`Layout`].
macro_rules! fixed_width_leaves {
    ($($t:ident),*) => {
        $(fn $t(&mut self, name: &'static str, _: &mut $t) -> Result<(), Self::Error> {
            self.leaf(name, core::mem::size_of::<$t>(), core::mem::size_of::<$t>());
            Ok(())
        })*
    };
}

impl<F: FnMut(FieldLayout)> Visitor for Layout<F> {
    type Error = core::convert::Infallible;
    fixed_width_leaves!(u8, u16, u32, u64, f32, bool);
    fn f32x3(&mut self, name: &'static str, _: &mut [f32; 3]) -> Result<(), Self::Error> {
        self.leaf(name, 12, 4);
        Ok(())
    }
    fn u8x3(&mut self, name: &'static str, _: &mut [u8; 3]) -> Result<(), Self::Error> {
        self.leaf(name, 3, 1);
        Ok(())
    }
    fn code<C: Code>(&mut self, name: &'static str, _: &mut C) -> Result<(), Self::Error> {
        self.leaf(name, 1, 1);
        Ok(())
    }
    fn nested<T: Schema>(&mut self, name: &'static str, _: &mut T) -> Result<(), Self::Error> {
        self.group::<T>(name);
        Ok(())
    }
    fn option<T: Schema>(
        &mut self,
        name: &'static str,
        _: &mut Option<T>,
        flag: &'static str,
    ) -> Result<(), Self::Error> {
        self.leaf(flag, 1, 1);
        self.group::<T>(name);
        Ok(())
    }
    fn option_f32x3(
        &mut self,
        name: &'static str,
        _: &mut Option<[f32; 3]>,
        flag: &'static str,
    ) -> Result<(), Self::Error> {
        self.leaf(flag, 1, 1);
        self.leaf(name, 12, 4);
        Ok(())
    }
    fn tagged_option<T: Schema>(
        &mut self,
        name: &'static str,
        _: &mut Option<T>,
    ) -> Result<(), Self::Error> {
        self.group::<T>(name);
        Ok(())
    }
    fn trajectory(&mut self, _: &'static str, _: &mut TrajectoryKind) -> Result<(), Self::Error> {
        self.leaf("kind", 1, 1);
        self.leaf("heading", 1, 1);
        self.leaf("params", 4 * super::message::TRAJECTORY_SLOTS, 4);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::FieldLayout;
    use crate::{MessageType, HEADER_LEN, MAX_PAYLOAD};
    use std::vec::Vec;

    /// The protocol reference: the module header of `protocol/mod.rs`.
    const HEADER: &str = include_str!("lib.rs");

    fn layout(t: MessageType) -> (Vec<FieldLayout>, usize) {
        let mut fields = Vec::new();
        let len = t.layout(|f| fields.push(f));
        (fields, len)
    }

    fn by_name(name: &str) -> MessageType {
        MessageType::ALL
            .into_iter()
            .find(|t| format!("{t:?}") == name)
            .unwrap_or_else(|| panic!("the header names an unknown message type {name:?}"))
    }

    /// `(offset, name)` of every "`<offset> `name``" in a piece of the header's text.
    fn documented_fields(text: &str) -> Vec<(usize, String)> {
        let mut out = Vec::new();
        let parts: Vec<&str> = text.split('`').collect();
        // Odd parts are the backtick-quoted words; the part before each one ends with its
        // offset when it is a field of the layout ("… · 12 `x` f32").
        for i in (1..parts.len()).step_by(2) {
            let before = parts[i - 1].trim_end();
            let digits: String = before
                .chars()
                .rev()
                .take_while(char::is_ascii_digit)
                .collect();
            let ends_with_space = parts[i - 1].ends_with(char::is_whitespace);
            if digits.is_empty() || !ends_with_space {
                continue;
            }
            let offset: usize = digits.chars().rev().collect::<String>().parse().unwrap();
            out.push((offset, parts[i].to_owned()));
        }
        out
    }

    /// The header's body layouts, per message type: the text after each `**Type**` (or
    /// `**A / B / C**`) up to the next one.
    fn documented_bodies() -> Vec<(MessageType, Vec<(usize, String)>)> {
        let doc: String = HEADER
            .lines()
            .filter_map(|l| l.strip_prefix("//!"))
            .map(|l| l.strip_prefix(' ').unwrap_or(l))
            .collect::<Vec<_>>()
            .join("\n");
        let start = doc
            .find("Body layouts")
            .expect("the header has the body layouts");
        let end = doc
            .find("# Sessions")
            .expect("the header has a Sessions section");
        let parts: Vec<&str> = doc[start..end].split("**").collect();
        let mut out = Vec::new();
        for i in (1..parts.len()).step_by(2) {
            let fields = documented_fields(parts[i + 1]);
            for name in parts[i].split(" / ") {
                out.push((by_name(name.trim()), fields.clone()));
            }
        }
        out
    }

    #[test]
    fn every_body_length_is_the_sum_of_its_declared_fields() {
        for t in MessageType::ALL {
            let (fields, len) = layout(t);
            assert_eq!(len, t.body_len(), "{t:?}: declared layout vs body_len");
            // The fields tile the body: each starts where the previous one (at its depth) ends.
            let mut next = 0;
            for f in fields.iter().filter(|f| !f.group) {
                assert_eq!(f.offset, next, "{t:?}: field {} leaves a gap", f.name);
                assert_eq!(f.width % f.element, 0, "{t:?}: {}", f.name);
                next += f.width;
            }
            assert_eq!(next, len, "{t:?}");
            assert!(HEADER_LEN + len + 4 <= MAX_PAYLOAD, "{t:?} does not fit");
        }
    }

    #[test]
    fn the_header_documents_every_body_as_declared() {
        let bodies = documented_bodies();
        for t in MessageType::ALL {
            let documented = bodies
                .iter()
                .find(|(d, _)| *d == t)
                .map(|(_, f)| f)
                .unwrap_or_else(|| panic!("the header has no body layout for {t:?}"));
            let (fields, _) = layout(t);
            // Every documented `offset name` is a declared field at that offset.
            for (offset, name) in documented {
                assert!(
                    fields.iter().any(|f| f.offset == *offset && f.name == name),
                    "{t:?}: the header says {offset} `{name}`, the declaration does not"
                );
            }
            // Every declared field is documented, itself or through its group (a nested
            // struct named in the header, such as `counters`).
            let mut groups: Vec<(usize, bool)> = Vec::new(); // (depth, documented)
            for f in &fields {
                groups.retain(|(depth, _)| *depth < f.depth);
                let named = documented
                    .iter()
                    .any(|(o, n)| *o == f.offset && n == f.name);
                let covered = named || groups.iter().any(|(_, d)| *d);
                if f.group {
                    groups.push((f.depth, covered));
                } else {
                    assert!(
                        covered,
                        "{t:?}: field `{}` at {} is declared but not in the header",
                        f.name, f.offset
                    );
                }
            }
        }
    }

    #[test]
    fn the_header_message_table_has_the_declared_lengths() {
        let mut rows = 0;
        for line in HEADER.lines().filter_map(|l| l.strip_prefix("//! | ")) {
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            let Some(t) = MessageType::ALL
                .into_iter()
                .find(|t| format!("{t:?}") == cells[0])
            else {
                continue;
            };
            rows += 1;
            assert_eq!(cells[1], format!("`{:#04x}`", t.code()), "{t:?}: code");
            let (_, len) = layout(t);
            let trailer = if t.is_host_to_board() { 18 } else { 6 };
            let numbers: Vec<usize> = cells[3..6].iter().map(|c| c.parse().unwrap()).collect();
            assert_eq!(numbers, [len, len + trailer, len + trailer + 2], "{t:?}");
        }
        assert_eq!(
            rows,
            MessageType::ALL.len(),
            "one table row per message type"
        );
    }
}
