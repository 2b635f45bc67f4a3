//! The frame envelope: payload = `[version][type][body][CRC-32 LE]`, frame = COBS(payload) + `0x00`.

use super::auth::{self, HostAuth, AUTH_LEN};
use super::cobs;
use super::crc::{crc32, CRC_LEN};
use super::message::{
    parse_board_body, parse_host_body, write_board_body, write_host_body, BoardMessage,
    HostMessage, MessageType, Writer,
};
use super::{ProtocolError, HEADER_LEN, MAX_PAYLOAD, MIN_PAYLOAD, PROTOCOL_VERSION};

/// A payload whose length (≥ [`MIN_PAYLOAD`]), CRC and version were verified. Obtained from
/// [`Frame::verify`] or from the frame decoder; decoding its message then only checks type,
/// length and fields.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame<'a> {
    payload: &'a [u8],
}

impl<'a> Frame<'a> {
    /// Verifies, in this order, the minimum length ([`ProtocolError::TooShort`]), the CRC
    /// ([`ProtocolError::Crc`]) and the version ([`ProtocolError::BadVersion`]). Checking the
    /// CRC before the version means a corrupted version byte counts as a CRC error, and only a
    /// genuine version mismatch as a version error.
    pub fn verify(payload: &'a [u8]) -> Result<Self, ProtocolError> {
        if payload.len() < MIN_PAYLOAD {
            return Err(ProtocolError::TooShort { len: payload.len() });
        }
        let (data, tail) = payload.split_at(payload.len() - CRC_LEN);
        let mut crc = [0u8; CRC_LEN];
        crc.copy_from_slice(tail);
        let received = u32::from_le_bytes(crc);
        let computed = crc32(data);
        if received != computed {
            return Err(ProtocolError::Crc { received, computed });
        }
        if payload[0] != PROTOCOL_VERSION {
            return Err(ProtocolError::BadVersion {
                version: payload[0],
            });
        }
        if is_host_code(payload[1]) && payload.len() < MIN_PAYLOAD + AUTH_LEN {
            // A host → board frame without room for its counter and tag.
            return Err(ProtocolError::TooShort { len: payload.len() });
        }
        Ok(Self { payload })
    }

    /// The whole payload (version … CRC).
    pub const fn payload(&self) -> &'a [u8] {
        self.payload
    }

    /// The type code (second byte; possibly not a known [`MessageType`]).
    pub fn type_code(&self) -> u8 {
        self.payload[1]
    }

    /// The body: between the type byte and the CRC, without the authentication trailer
    /// (counter and tag) of a host → board frame.
    pub fn body(&self) -> &'a [u8] {
        let trailer = if is_host_code(self.type_code()) {
            AUTH_LEN
        } else {
            0
        };
        &self.payload[HEADER_LEN..self.payload.len() - CRC_LEN - trailer]
    }

    /// The counter of a host → board frame's trailer (0 for board → host frames).
    pub fn counter(&self) -> u32 {
        if !is_host_code(self.type_code()) {
            return 0;
        }
        let at = self.payload.len() - CRC_LEN - AUTH_LEN;
        let mut c = [0u8; 4];
        c.copy_from_slice(&self.payload[at..at + 4]);
        u32::from_le_bytes(c)
    }

    /// `cmd_seq` of a command frame (known command type and at least two body bytes), read
    /// even when the rest of the body is bad, so that the board can refuse it with an
    /// [`Ack`](BoardMessage::Ack) carrying [`AckReason::for_error`](super::AckReason::for_error).
    pub fn cmd_seq(&self) -> Option<u16> {
        let t = MessageType::from_code(self.type_code())?;
        match self.body() {
            [lo, hi, ..] if t.is_command() => Some(u16::from_le_bytes([*lo, *hi])),
            _ => None,
        }
    }

    /// Decodes a host → board message (type, exact length, fields).
    pub fn decode_host(&self) -> Result<HostMessage, ProtocolError> {
        parse_host_body(self.type_code(), self.body())
    }

    /// Decodes a board → host message (type, exact length, fields).
    pub fn decode_board(&self) -> Result<BoardMessage, ProtocolError> {
        parse_board_body(self.type_code(), self.body())
    }
}

/// True for a host → board type code (below `0x80`): its payload carries the trailer.
const fn is_host_code(code: u8) -> bool {
    code < 0x80
}

/// How a host payload's trailer is written.
enum Trailer<'k> {
    /// Board → host: none.
    None,
    /// Counter and tag zero (an unsigned frame: only a test or an attacker sends one).
    Unsigned,
    /// Signed by the host's authentication (next counter, the type's key).
    Signed(&'k mut HostAuth),
}

/// Writes `[version][type][body]([counter][tag])[crc]` into `out` using `body`; returns the
/// payload length.
fn write_payload(
    type_code: u8,
    out: &mut [u8],
    trailer: Trailer<'_>,
    body: impl FnOnce(&mut Writer<'_>),
) -> Result<usize, ProtocolError> {
    let mut w = Writer::new(out);
    w.put_u8(PROTOCOL_VERSION);
    w.put_u8(type_code);
    body(&mut w);
    if !matches!(trailer, Trailer::None) {
        for _ in 0..AUTH_LEN {
            w.put_u8(0);
        }
    }
    let Some(n) = w.finish() else {
        return Err(ProtocolError::BufferTooSmall {
            needed: MAX_PAYLOAD,
            available: out.len(),
        });
    };
    let signed = match trailer {
        Trailer::None => true,
        Trailer::Unsigned => auth::write_trailer(&mut out[..n], 0, None),
        Trailer::Signed(a) => a.sign(type_code, &mut out[..n]),
    };
    if !signed {
        return Err(ProtocolError::BufferTooSmall {
            needed: MAX_PAYLOAD,
            available: out.len(),
        });
    }
    let crc = crc32(&out[..n]).to_le_bytes();
    let end = n + CRC_LEN;
    match out.get_mut(n..end) {
        Some(dst) => {
            dst.copy_from_slice(&crc);
            Ok(end)
        }
        None => Err(ProtocolError::BufferTooSmall {
            needed: end,
            available: out.len(),
        }),
    }
}

/// Writes the payload (version, type, body, trailer, CRC; no COBS) of a host message into
/// `out` (≥ [`MAX_PAYLOAD`] bytes always suffices), **unsigned** (counter and tag zero: a
/// board refuses it, see [`auth`](super::auth)); returns its length. For the content of a
/// message (its digest, tests); the host signs what it sends with
/// [`encode_host_payload_signed`].
pub fn encode_host_payload(message: &HostMessage, out: &mut [u8]) -> Result<usize, ProtocolError> {
    write_payload(message.message_type().code(), out, Trailer::Unsigned, |w| {
        write_host_body(message, w)
    })
}

/// [`encode_host_payload`], signed by `auth` (its next counter, the key the type needs).
pub fn encode_host_payload_signed(
    message: &HostMessage,
    auth: &mut HostAuth,
    out: &mut [u8],
) -> Result<usize, ProtocolError> {
    write_payload(
        message.message_type().code(),
        out,
        Trailer::Signed(auth),
        |w| write_host_body(message, w),
    )
}

/// Writes the payload of a board message into `out`; returns its length.
pub fn encode_board_payload(
    message: &BoardMessage,
    out: &mut [u8],
) -> Result<usize, ProtocolError> {
    write_payload(message.message_type().code(), out, Trailer::None, |w| {
        write_board_body(message, w)
    })
}

/// COBS-encodes a payload into `out` followed by the `0x00` delimiter; returns the frame
/// length (the delimiter included).
pub fn encode_frame(payload: &[u8], out: &mut [u8]) -> Result<usize, ProtocolError> {
    let needed = cobs::max_encoded_len(payload.len()) + 1;
    if out.len() < needed {
        return Err(ProtocolError::BufferTooSmall {
            needed,
            available: out.len(),
        });
    }
    let n = cobs::encode(payload, out).map_err(ProtocolError::Cobs)?;
    match out.get_mut(n) {
        Some(d) => {
            *d = 0;
            Ok(n + 1)
        }
        // Not reached (`out` holds `needed` bytes and the encoding at most `needed − 1`):
        // kept so that no index can panic.
        None => Err(ProtocolError::BufferTooSmall {
            needed,
            available: out.len(),
        }),
    }
}

/// Encodes a host message as a complete frame (COBS + delimiter) into `out`
/// (≥ [`MAX_FRAME`](super::MAX_FRAME) bytes always suffices), unsigned (see
/// [`encode_host_payload`]; [`encode_host_signed`] signs); returns the frame length.
pub fn encode_host(message: &HostMessage, out: &mut [u8]) -> Result<usize, ProtocolError> {
    let mut payload = [0u8; MAX_PAYLOAD];
    let n = encode_host_payload(message, &mut payload)?;
    encode_frame(&payload[..n], out)
}

/// Encodes a host message as a complete frame signed by `auth`; returns the frame length.
pub fn encode_host_signed(
    message: &HostMessage,
    auth: &mut HostAuth,
    out: &mut [u8],
) -> Result<usize, ProtocolError> {
    let mut payload = [0u8; MAX_PAYLOAD];
    let n = encode_host_payload_signed(message, auth, &mut payload)?;
    encode_frame(&payload[..n], out)
}

/// Encodes a board message as a complete frame into `out`; returns the frame length.
pub fn encode_board(message: &BoardMessage, out: &mut [u8]) -> Result<usize, ProtocolError> {
    let mut payload = [0u8; MAX_PAYLOAD];
    let n = encode_board_payload(message, &mut payload)?;
    encode_frame(&payload[..n], out)
}

/// Decodes a host message from a payload (COBS already removed): length, CRC, version, type,
/// exact body length, structural fields. Float fields may hold any bit pattern.
pub fn decode_host(payload: &[u8]) -> Result<HostMessage, ProtocolError> {
    Frame::verify(payload)?.decode_host()
}

/// Decodes a board message from a payload (COBS already removed).
pub fn decode_board(payload: &[u8]) -> Result<BoardMessage, ProtocolError> {
    Frame::verify(payload)?.decode_board()
}

/// Decodes one COBS frame (with or without its trailing `0x00`; nothing else) into a host
/// message. For streams use the frame decoder.
pub fn decode_host_frame(frame: &[u8]) -> Result<HostMessage, ProtocolError> {
    let mut payload = [0u8; MAX_PAYLOAD];
    let n = unframe(frame, &mut payload)?;
    decode_host(&payload[..n])
}

/// Decodes one COBS frame (with or without its trailing `0x00`) into a board message.
pub fn decode_board_frame(frame: &[u8]) -> Result<BoardMessage, ProtocolError> {
    let mut payload = [0u8; MAX_PAYLOAD];
    let n = unframe(frame, &mut payload)?;
    decode_board(&payload[..n])
}

fn unframe(frame: &[u8], payload: &mut [u8; MAX_PAYLOAD]) -> Result<usize, ProtocolError> {
    let body = match frame.split_last() {
        Some((0, rest)) => rest,
        _ => frame,
    };
    cobs::decode(body, payload).map_err(|e| match e {
        cobs::CobsError::OutputTooSmall => ProtocolError::Overflow {
            capacity: MAX_PAYLOAD,
        },
        other => ProtocolError::Cobs(other),
    })
}
