//! Byte-at-a-time frame decoder: COBS is undone as the bytes arrive (O(1) per byte, at most one
//! stored byte per received byte), the CRC and version are checked at the delimiter (O(frame)).
//!
//! Resynchronisation: a `0x00` always ends the current frame, whatever state the decoder is in.
//! After any error (COBS, overflow, CRC, …) everything up to the next `0x00` is discarded, and
//! the frame after it is decoded normally. Runs of `0x00` (idle fill, or a sender's leading
//! delimiter after a reset) are empty frames and are skipped without counting.

use super::auth::AuthError;
use super::cobs::{CobsDecoder, CobsError};
use super::frame::Frame;
use super::message::{BoardMessage, HostMessage};
use super::{ProtocolError, MAX_PAYLOAD};

/// Counters of everything the decoder saw, since construction or [`FrameDecoder::reset_counters`].
/// All wrap at 2³² (never panic).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct DecoderCounters {
    /// Frames whose COBS, length, CRC and version were valid.
    pub frames: u32,
    /// Frames with invalid COBS (truncated block, non-canonical).
    pub cobs_errors: u32,
    /// Frames longer than the decoder's capacity.
    pub overflow_errors: u32,
    /// Frames shorter than [`MIN_PAYLOAD`](super::MIN_PAYLOAD).
    pub too_short_errors: u32,
    /// Frames with a CRC mismatch.
    pub crc_errors: u32,
    /// Frames with a valid CRC and another protocol version.
    pub version_errors: u32,
    /// Verified frames of an unknown type (or of the other direction): `push_host`/`push_board`.
    pub type_errors: u32,
    /// Verified frames with a wrong body length: `push_host`/`push_board`.
    pub length_errors: u32,
    /// Verified frames with an undefined structural code: `push_host`/`push_board`.
    pub field_errors: u32,
    /// Received bytes (delimiters excluded) that did not belong to a verified frame.
    pub dropped_bytes: u32,
    /// CRC-verified host frames the authentication refused:
    /// [`push_host_verified`](FrameDecoder::push_host_verified).
    pub unauthenticated: u32,
}

impl DecoderCounters {
    /// Every undecodable frame except CRC mismatches: COBS, overflow, too short, version,
    /// type, length, field (the `decode_errors` of telemetry's `LinkCounters`).
    pub const fn decode_errors(&self) -> u32 {
        self.cobs_errors
            .wrapping_add(self.overflow_errors)
            .wrapping_add(self.too_short_errors)
            .wrapping_add(self.version_errors)
            .wrapping_add(self.type_errors)
            .wrapping_add(self.length_errors)
            .wrapping_add(self.field_errors)
    }

    fn record(&mut self, error: &ProtocolError) {
        let c = match error {
            ProtocolError::Cobs(_) => &mut self.cobs_errors,
            ProtocolError::Overflow { .. } => &mut self.overflow_errors,
            ProtocolError::TooShort { .. } => &mut self.too_short_errors,
            ProtocolError::Crc { .. } => &mut self.crc_errors,
            ProtocolError::BadVersion { .. } => &mut self.version_errors,
            ProtocolError::UnknownType { .. } => &mut self.type_errors,
            ProtocolError::BadLength { .. } => &mut self.length_errors,
            ProtocolError::BadField { .. } | ProtocolError::BufferTooSmall { .. } => {
                &mut self.field_errors
            }
            ProtocolError::Unauthenticated(_) => &mut self.unauthenticated,
        };
        *c = c.wrapping_add(1);
    }
}

/// A frame that did not yield a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rejection {
    /// Why.
    pub error: ProtocolError,
    /// For a CRC-verified command frame (arm, disarm, start, stop, set-config) whose body
    /// failed to decode: its `cmd_seq`, to refuse it with
    /// `Ack { cmd_seq, accepted: false, reason: AckReason::for_error(&error) }`. None when the
    /// frame could not be trusted (COBS, overflow, CRC) or is not a command.
    pub cmd_seq: Option<u16>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    /// Accumulating a frame.
    Receiving,
    /// Dropping bytes until the next delimiter (after an overflow).
    Discarding,
}

/// Streaming frame decoder holding up to `CAP` decoded payload bytes (use
/// [`MAX_PAYLOAD`] for this protocol: [`PayloadDecoder`]). Never allocates, never panics.
#[derive(Clone, Debug)]
pub struct FrameDecoder<const CAP: usize> {
    buf: [u8; CAP],
    len: usize,
    /// Encoded bytes of the current frame so far (for `dropped_bytes`).
    frame_bytes: u32,
    cobs: CobsDecoder,
    state: State,
    counters: DecoderCounters,
}

/// The frame decoder sized for this protocol's largest payload.
pub type PayloadDecoder = FrameDecoder<MAX_PAYLOAD>;

impl<const CAP: usize> Default for FrameDecoder<CAP> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const CAP: usize> FrameDecoder<CAP> {
    /// An empty decoder (waiting for the first byte of a frame).
    pub const fn new() -> Self {
        Self {
            buf: [0u8; CAP],
            len: 0,
            frame_bytes: 0,
            cobs: CobsDecoder::new(),
            state: State::Receiving,
            counters: DecoderCounters {
                frames: 0,
                cobs_errors: 0,
                overflow_errors: 0,
                too_short_errors: 0,
                crc_errors: 0,
                version_errors: 0,
                type_errors: 0,
                length_errors: 0,
                field_errors: 0,
                dropped_bytes: 0,
                unauthenticated: 0,
            },
        }
    }

    /// The counters.
    pub const fn counters(&self) -> &DecoderCounters {
        &self.counters
    }

    /// Zeroes the counters (the partial frame is kept).
    pub fn reset_counters(&mut self) {
        self.counters = DecoderCounters::default();
    }

    /// Drops the partial frame (e.g. after a link reconnect); its bytes count as dropped.
    pub fn reset(&mut self) {
        self.drop_frame();
        self.state = State::Receiving;
    }

    /// True while bytes of an unfinished frame are held or being discarded.
    pub const fn in_frame(&self) -> bool {
        self.frame_bytes != 0
    }

    fn drop_frame(&mut self) {
        self.counters.dropped_bytes = self.counters.dropped_bytes.wrapping_add(self.frame_bytes);
        self.start_frame();
    }

    fn start_frame(&mut self) {
        self.len = 0;
        self.frame_bytes = 0;
        self.cobs = CobsDecoder::new();
    }

    /// Feeds one received byte. Returns `None` while a frame is incomplete (and for empty
    /// frames), `Some(Ok(frame))` at the delimiter of a frame whose COBS, length, CRC and
    /// version are valid, `Some(Err(e))` for a bad frame (at its delimiter, or at the byte
    /// that overflows the capacity, after which the rest of that frame is dropped silently).
    /// Errors are counted in [`counters`](Self::counters).
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame<'_>, ProtocolError>> {
        if byte == 0 {
            return self.end_frame();
        }
        match self.state {
            State::Discarding => {
                self.counters.dropped_bytes = self.counters.dropped_bytes.wrapping_add(1);
                None
            }
            State::Receiving => {
                self.frame_bytes = self.frame_bytes.wrapping_add(1);
                let value = self.cobs.feed(byte)?;
                match self.buf.get_mut(self.len) {
                    Some(slot) => {
                        *slot = value;
                        self.len += 1;
                        None
                    }
                    None => {
                        let e = ProtocolError::Overflow { capacity: CAP };
                        self.counters.record(&e);
                        self.drop_frame();
                        self.state = State::Discarding;
                        Some(Err(e))
                    }
                }
            }
        }
    }

    fn end_frame(&mut self) -> Option<Result<Frame<'_>, ProtocolError>> {
        if self.state == State::Discarding {
            self.state = State::Receiving;
            self.start_frame();
            return None;
        }
        if self.frame_bytes == 0 {
            return None; // idle fill
        }
        let frame_bytes = self.frame_bytes;
        let cobs = self.cobs;
        let len = self.len;
        self.start_frame();
        let result = match cobs.finish() {
            Err(e) => Err(ProtocolError::Cobs(e)),
            Ok(()) => match self.buf.get(..len) {
                Some(payload) => Frame::verify(payload),
                None => Err(ProtocolError::Cobs(CobsError::OutputTooSmall)),
            },
        };
        // `result` borrows only `self.buf`; the counters are a disjoint field.
        match &result {
            Ok(_) => self.counters.frames = self.counters.frames.wrapping_add(1),
            Err(e) => {
                self.counters.record(e);
                self.counters.dropped_bytes = self.counters.dropped_bytes.wrapping_add(frame_bytes);
            }
        }
        Some(result)
    }

    /// [`push`](Self::push), then decodes a host → board message from a verified frame;
    /// message errors (type, length, field) are counted too. The authentication trailer is
    /// not checked (the host's shadow of the board's decoder, tests): the board uses
    /// [`push_host_verified`](Self::push_host_verified).
    pub fn push_host(&mut self, byte: u8) -> Option<Result<HostMessage, Rejection>> {
        self.push_host_verified(byte, |_| Ok(()))
    }

    /// [`push_host`](Self::push_host) with `verify` (the board's
    /// [`BoardAuth::verify`](super::auth::BoardAuth::verify)) run on each CRC-verified frame
    /// before its message is decoded: a frame it refuses is
    /// [`ProtocolError::Unauthenticated`], counted in `unauthenticated`, and never decoded
    /// (nor answered: its `cmd_seq` cannot be trusted).
    pub fn push_host_verified(
        &mut self,
        byte: u8,
        verify: impl FnOnce(&Frame<'_>) -> Result<(), AuthError>,
    ) -> Option<Result<HostMessage, Rejection>> {
        let outcome = match self.push(byte)? {
            Ok(frame) => match verify(&frame) {
                Err(e) => Err(Rejection {
                    error: ProtocolError::Unauthenticated(e),
                    cmd_seq: None,
                }),
                Ok(()) => frame.decode_host().map_err(|error| Rejection {
                    error,
                    cmd_seq: frame.cmd_seq(),
                }),
            },
            Err(error) => {
                return Some(Err(Rejection {
                    error,
                    cmd_seq: None,
                }))
            }
        };
        if let Err(r) = &outcome {
            self.counters.record(&r.error);
        }
        Some(outcome)
    }

    /// [`push`](Self::push), then decodes a board → host message; message errors are counted.
    pub fn push_board(&mut self, byte: u8) -> Option<Result<BoardMessage, Rejection>> {
        let outcome = match self.push(byte)? {
            Ok(frame) => frame.decode_board().map_err(|error| Rejection {
                error,
                cmd_seq: None,
            }),
            Err(error) => {
                return Some(Err(Rejection {
                    error,
                    cmd_seq: None,
                }))
            }
        };
        if let Err(r) = &outcome {
            self.counters.record(&r.error);
        }
        Some(outcome)
    }

    /// Iterator over the host messages (and rejections) in `bytes`, fed through this decoder;
    /// a frame left incomplete at the end stays in the decoder for the next call.
    pub fn host_messages<'d>(&'d mut self, bytes: &'d [u8]) -> HostMessages<'d, CAP> {
        HostMessages {
            decoder: self,
            bytes: bytes.iter(),
        }
    }

    /// Iterator over the board messages (and rejections) in `bytes`.
    pub fn board_messages<'d>(&'d mut self, bytes: &'d [u8]) -> BoardMessages<'d, CAP> {
        BoardMessages {
            decoder: self,
            bytes: bytes.iter(),
        }
    }
}

/// Iterator returned by [`FrameDecoder::host_messages`].
#[derive(Debug)]
pub struct HostMessages<'d, const CAP: usize> {
    decoder: &'d mut FrameDecoder<CAP>,
    bytes: core::slice::Iter<'d, u8>,
}

impl<const CAP: usize> Iterator for HostMessages<'_, CAP> {
    type Item = Result<HostMessage, Rejection>;
    fn next(&mut self) -> Option<Self::Item> {
        for &b in self.bytes.by_ref() {
            if let Some(r) = self.decoder.push_host(b) {
                return Some(r);
            }
        }
        None
    }
}

/// Iterator returned by [`FrameDecoder::board_messages`].
#[derive(Debug)]
pub struct BoardMessages<'d, const CAP: usize> {
    decoder: &'d mut FrameDecoder<CAP>,
    bytes: core::slice::Iter<'d, u8>,
}

impl<const CAP: usize> Iterator for BoardMessages<'_, CAP> {
    type Item = Result<BoardMessage, Rejection>;
    fn next(&mut self) -> Option<Self::Item> {
        for &b in self.bytes.by_ref() {
            if let Some(r) = self.decoder.push_board(b) {
                return Some(r);
            }
        }
        None
    }
}
