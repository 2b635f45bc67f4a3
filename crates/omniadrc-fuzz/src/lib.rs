//! # omniadrc-fuzz
//!
//! A deterministic fuzz campaign of the wire protocol's frame decoder and message decoding
//! (`omniadrc_core::protocol`): [`fuzz_decoder`]`(seed, cases)`, run by the `fuzz_protocol`
//! binary (`make test`: 20,000 cases; `make bench`: 3·10⁶; `make fuzz-long`: 10⁸). It lives
//! outside the core so that the core's API stays what the firmware and the bindings use; it
//! draws its random numbers from the simulator's generator ([`omniadrc_sim::rng::SimRng`],
//! stream [`FUZZ_STREAM`]) and its random messages from the core's
//! `protocol::arbitrary` (cargo feature `arbitrary`).
//!
//! Each case draws one scenario from its own generator (seeded by the campaign's) and checks an
//! exact expectation:
//!
//! | case | stream fed to a fresh decoder | expected |
//! |---|---|---|
//! | [`RoundTrip`](FuzzCase::RoundTrip) | idle zeros, frame A | exactly A, no error counted |
//! | [`BitFlips`](FuzzCase::BitFlips) | `00`, A with 1–4 distinct bits flipped (delimiter included), B, C | B, C if A's delimiter survived, else C; nothing from A |
//! | [`Burst`](FuzzCase::Burst) | as above with one 2–32-bit burst in A | as above |
//! | [`Garbage`](FuzzCase::Garbage) | `00`, random bytes and frame prefixes, B, C, D | B, C, D if the garbage ended with `00`, else C, D; before them only frames that occur whole in the garbage |
//! | [`Truncation`](FuzzCase::Truncation) | A cut before its last byte, `00`, B | exactly B |
//! | [`Overflow`](FuzzCase::Overflow) | > capacity non-zero bytes, `00`, B | one overflow reported, then B |
//! | [`RandomStream`](FuzzCase::RandomStream) | random bytes | no message but frames that occur whole in the input, counters consistent |
//! | [`RandomPayload`](FuzzCase::RandomPayload) | payloads with valid CRC and random fields | accepted ⇒ re-encodes to the same bytes; frame and payload decoding agree |
//! | [`Command`](FuzzCase::Command) | a command with one field mutated, CRC recomputed | accepted ⇒ canonical, else rejected with its `cmd_seq` |
//! | [`Interleaved`](FuzzCase::Interleaved) | 2–6 frames with idle zeros between | all of them, in order |
//!
//! "Nothing from A" means no message decoded from a corrupted frame is ever accepted: with
//! CRC-32 the chance that a corruption passes is about 2⁻³² per corrupted frame whose COBS and
//! length happen to be valid, so a campaign of 10⁸ cases is expected to see none.
//!
//! "Occurs whole" is the oracle for chance frames: random bytes and frame prefixes sometimes
//! assemble a genuine frame (about once in 4·10⁶ `Garbage` cases). A correct decoder must accept
//! it, so the campaign accepts a message there if and only if its canonical encoding is exactly
//! the delimited frame that the stream holds where the decoder accepted it; any other message
//! fails the case. Such frames are counted (`fuzz_chance_frames`).

use omniadrc_core::protocol::arbitrary::RandomBits;
use omniadrc_core::protocol::auth::AUTH_LEN;
use omniadrc_core::protocol::crc::crc32;
use omniadrc_core::protocol::{
    decode_board, decode_board_frame, decode_host, decode_host_frame, encode_board,
    encode_board_payload, encode_frame, encode_host, encode_host_payload, AckReason, BoardMessage,
    FrameDecoder, HostMessage, MessageType, ProtocolError, HEADER_LEN, MAX_FRAME, MAX_PAYLOAD,
    PROTOCOL_VERSION,
};
use omniadrc_sim::rng::SimRng;

/// The simulator generator's stream number used by the campaign (the simulator's own streams
/// are small numbers and `1000 +` a term index).
pub const FUZZ_STREAM: u64 = 0xF022;

/// The campaign's generator: the simulator's xoshiro256++ ([`SimRng`]) on [`FUZZ_STREAM`],
/// with the core's random messages on top ([`RandomBits`]).
#[derive(Clone, Debug)]
pub struct FuzzRng(SimRng);

impl FuzzRng {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Self {
        Self(SimRng::new(seed, FUZZ_STREAM))
    }
}

impl RandomBits for FuzzRng {
    fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}

/// The kinds of fuzz case (see the module header).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FuzzCase {
    /// Encode, stream-decode, compare.
    RoundTrip,
    /// 1–4 flipped bits in a frame.
    BitFlips,
    /// One burst of 2–32 bits in a frame.
    Burst,
    /// Garbage before intact frames.
    Garbage,
    /// A truncated frame before an intact one.
    Truncation,
    /// A frame longer than the capacity before an intact one.
    Overflow,
    /// Random bytes.
    RandomStream,
    /// CRC-valid payloads with random fields.
    RandomPayload,
    /// CRC-valid command frames with one mutated byte.
    Command,
    /// Several frames with idle zeros between.
    Interleaved,
}

impl FuzzCase {
    /// All kinds, in the order they are drawn.
    pub const ALL: [FuzzCase; 10] = [
        Self::RoundTrip,
        Self::BitFlips,
        Self::Burst,
        Self::Garbage,
        Self::Truncation,
        Self::Overflow,
        Self::RandomStream,
        Self::RandomPayload,
        Self::Command,
        Self::Interleaved,
    ];
}

/// The first failing case of a campaign: rerun it with `fuzz_one(seed, case)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FuzzFailure {
    /// Index of the case in the campaign.
    pub case: u64,
    /// Seed of that case ([`fuzz_one`] reproduces it).
    pub case_seed: u64,
    /// Its kind.
    pub kind: FuzzCase,
}

/// Result of [`fuzz_decoder`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FuzzReport {
    /// Campaign seed.
    pub seed: u64,
    /// Cases run.
    pub cases: u64,
    /// Cases whose expectation failed (must be 0).
    pub failures: u64,
    /// Bytes fed to frame decoders.
    pub bytes: u64,
    /// Corrupted, truncated, overflowing or garbage frames the decoder rejected.
    pub rejected_frames: u64,
    /// Genuine frames that garbage or random bytes assembled by chance, accepted because each
    /// occurs whole in the input (see the module header).
    pub chance_frames: u64,
    /// Cases per kind, in [`FuzzCase::ALL`] order.
    pub per_kind: [u64; 10],
    /// The first failure, if any.
    pub first_failure: Option<FuzzFailure>,
}

impl core::fmt::Display for FuzzReport {
    /// The lines a benchmark prints: `fuzz_cases: N`, `fuzz_failures: M`, then details.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        writeln!(f, "fuzz_cases: {}", self.cases)?;
        writeln!(f, "fuzz_failures: {}", self.failures)?;
        writeln!(f, "fuzz_seed: {}", self.seed)?;
        writeln!(f, "fuzz_bytes: {}", self.bytes)?;
        writeln!(f, "fuzz_rejected_frames: {}", self.rejected_frames)?;
        write!(f, "fuzz_chance_frames: {}", self.chance_frames)?;
        if let Some(ff) = self.first_failure {
            write!(
                f,
                "\nfuzz_first_failure: case {} kind {:?} case_seed {}",
                ff.case, ff.kind, ff.case_seed
            )?;
        }
        Ok(())
    }
}

/// Runs `cases` cases from `seed` (deterministic: same arguments, same report).
pub fn fuzz_decoder(seed: u64, cases: u64) -> FuzzReport {
    let mut report = FuzzReport {
        seed,
        cases: 0,
        failures: 0,
        bytes: 0,
        rejected_frames: 0,
        chance_frames: 0,
        per_kind: [0; 10],
        first_failure: None,
    };
    let mut seeds = FuzzRng::new(seed);
    for case in 0..cases {
        let case_seed = seeds.next_u64();
        let kind = FuzzCase::ALL[(case % FuzzCase::ALL.len() as u64) as usize];
        let outcome = fuzz_one(case_seed, kind);
        report.cases += 1;
        report.per_kind[(case % FuzzCase::ALL.len() as u64) as usize] += 1;
        report.bytes += outcome.bytes;
        report.rejected_frames += outcome.rejected;
        report.chance_frames += outcome.chance_frames;
        if !outcome.passed {
            report.failures += 1;
            if report.first_failure.is_none() {
                report.first_failure = Some(FuzzFailure {
                    case,
                    case_seed,
                    kind,
                });
            }
        }
    }
    report
}

/// What one case did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CaseOutcome {
    /// The expectation held.
    pub passed: bool,
    /// Bytes fed to decoders.
    pub bytes: u64,
    /// Frames the decoders rejected.
    pub rejected: u64,
    /// Genuine frames that random bytes assembled by chance and the decoder rightly accepted
    /// (each occurs whole in the input).
    pub chance_frames: u64,
}

/// Runs one case of `kind` from `case_seed`.
pub fn fuzz_one(case_seed: u64, kind: FuzzCase) -> CaseOutcome {
    let mut rng = FuzzRng::new(case_seed);
    let mut out = CaseOutcome::default();
    out.passed = match kind {
        FuzzCase::RoundTrip => case_round_trip(&mut rng, &mut out),
        FuzzCase::BitFlips => case_corrupt(&mut rng, &mut out, false),
        FuzzCase::Burst => case_corrupt(&mut rng, &mut out, true),
        FuzzCase::Garbage => case_garbage(&mut rng, &mut out),
        FuzzCase::Truncation => case_truncation(&mut rng, &mut out),
        FuzzCase::Overflow => case_overflow(&mut rng, &mut out),
        FuzzCase::RandomStream => case_random_stream(&mut rng, &mut out),
        FuzzCase::RandomPayload => case_random_payload(&mut rng),
        FuzzCase::Command => case_command(&mut rng),
        FuzzCase::Interleaved => case_interleaved(&mut rng, &mut out),
    };
    out
}

// ---------------------------------------------------------------------------------------------

/// A message of either direction.
#[derive(Clone, Copy, Debug)]
enum Any {
    Host(HostMessage),
    Board(BoardMessage),
}

impl Any {
    fn random(rng: &mut FuzzRng, host: bool) -> Self {
        if host {
            Any::Host(rng.host_message())
        } else {
            Any::Board(rng.board_message())
        }
    }

    fn payload(&self) -> Payload {
        let mut p = Payload {
            bytes: [0; MAX_PAYLOAD],
            len: 0,
        };
        let r = match self {
            Any::Host(m) => encode_host_payload(m, &mut p.bytes),
            Any::Board(m) => encode_board_payload(m, &mut p.bytes),
        };
        p.len = r.unwrap_or(0);
        p
    }

    fn frame(&self) -> Stream<MAX_FRAME> {
        let mut s = Stream::new();
        let r = match self {
            Any::Host(m) => encode_host(m, &mut s.bytes),
            Any::Board(m) => encode_board(m, &mut s.bytes),
        };
        s.len = r.unwrap_or(0);
        s
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
struct Payload {
    bytes: [u8; MAX_PAYLOAD],
    len: usize,
}

impl Payload {
    fn as_slice(&self) -> &[u8] {
        &self.bytes[..self.len]
    }

    /// True when `other` is this canonical payload up to the authentication trailer of a host
    /// frame (counter and tag, which the decoder does not interpret: the board's
    /// `BoardAuth` checks them) and the CRC that follows it.
    fn same_message(&self, other: &[u8]) -> bool {
        let p = self.as_slice();
        let host = p.get(1).is_some_and(|&t| t < 0x80);
        if !host || p.len() != other.len() || p.len() < HEADER_LEN + AUTH_LEN + 4 {
            return p == other;
        }
        let signed = p.len() - AUTH_LEN - 4;
        p[..signed] == other[..signed]
    }
}

/// A fixed-capacity byte stream (pushes past the end are dropped and flagged).
struct Stream<const N: usize> {
    bytes: [u8; N],
    len: usize,
    overflow: bool,
}

impl<const N: usize> Stream<N> {
    fn new() -> Self {
        Self {
            bytes: [0; N],
            len: 0,
            overflow: false,
        }
    }
    fn push(&mut self, b: u8) {
        match self.bytes.get_mut(self.len) {
            Some(slot) => {
                *slot = b;
                self.len += 1;
            }
            None => self.overflow = true,
        }
    }
    fn extend(&mut self, bs: &[u8]) {
        for &b in bs {
            self.push(b);
        }
    }
    fn as_slice(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

const STREAM: usize = 2048;

/// Feeds `bytes` to a fresh decoder of the given direction and checks that the accepted
/// messages are exactly `expected`, in order. Returns (ok, rejected frames).
fn check_stream(host: bool, bytes: &[u8], expected: &[Any], out: &mut CaseOutcome) -> bool {
    check_stream_with_chance_frames(host, bytes, expected, 0, out)
}

/// Whether `frame` (a complete frame, its `0x00` delimiter last) occurs *whole* in `bytes` as
/// the frame that ends at index `end`: `bytes[end + 1 − len ..= end] == frame`, and the byte
/// before it is a delimiter (or it starts the stream). Only then does a decoder see exactly
/// these bytes as one frame.
fn occurs_whole_at(bytes: &[u8], end: usize, frame: &[u8]) -> bool {
    let Some(start) = (end + 1).checked_sub(frame.len()) else {
        return false;
    };
    bytes.get(start..=end) == Some(frame) && (start == 0 || bytes.get(start - 1) == Some(&0))
}

/// As [`check_stream`], but before the first expected message the decoder may also accept
/// frames that ended before byte index `chance_before` *if* each one occurs whole in the input
/// where it was accepted ([`occurs_whole_at`] with its canonical encoding): random bytes and
/// frame prefixes sometimes assemble a genuine frame, which a correct decoder must accept. A
/// message whose canonical frame is not exactly what the stream holds there still fails. The
/// frames so accepted are counted in `out.chance_frames`.
fn check_stream_with_chance_frames(
    host: bool,
    bytes: &[u8],
    expected: &[Any],
    chance_before: usize,
    out: &mut CaseOutcome,
) -> bool {
    let mut decoder = FrameDecoder::<MAX_PAYLOAD>::new();
    let mut next = 0usize;
    let mut ok = true;
    for (i, &b) in bytes.iter().enumerate() {
        let got = if host {
            match decoder.push_host(b) {
                None => continue,
                Some(Ok(m)) => Ok(Any::Host(m)),
                Some(Err(r)) => Err(r),
            }
        } else {
            match decoder.push_board(b) {
                None => continue,
                Some(Ok(m)) => Ok(Any::Board(m)),
                Some(Err(r)) => Err(r),
            }
        };
        match got {
            Ok(m) => match expected.get(next) {
                Some(e) if e.payload() == m.payload() => next += 1,
                _ if next == 0
                    && i < chance_before
                    && occurs_whole_at(bytes, i, m.frame().as_slice()) =>
                {
                    out.chance_frames += 1
                }
                _ => ok = false,
            },
            Err(_) => out.rejected += 1,
        }
    }
    out.bytes += bytes.len() as u64;
    ok && next == expected.len()
}

fn case_round_trip(rng: &mut FuzzRng, out: &mut CaseOutcome) -> bool {
    let host = rng.one_in(2);
    let m = Any::random(rng, host);
    let frame = m.frame();
    if frame.len == 0 || frame.len > MAX_FRAME {
        return false;
    }
    let mut s = Stream::<STREAM>::new();
    for _ in 0..rng.below(3) {
        s.push(0);
    }
    s.extend(frame.as_slice());
    let ok = check_stream(host, s.as_slice(), &[m], out);
    // The one-shot decoders agree with the stream decoder.
    let p = m.payload();
    let one_shot = match m {
        Any::Host(_) => {
            let a = decode_host(p.as_slice()).map(|x| Any::Host(x).payload());
            let b = decode_host_frame(frame.as_slice()).map(|x| Any::Host(x).payload());
            a == Ok(p) && b == Ok(p)
        }
        Any::Board(_) => {
            let a = decode_board(p.as_slice()).map(|x| Any::Board(x).payload());
            let b = decode_board_frame(frame.as_slice()).map(|x| Any::Board(x).payload());
            a == Ok(p) && b == Ok(p)
        }
    };
    ok && one_shot && out.rejected == 0
}

fn flip(bytes: &mut [u8], bit: usize) {
    if let Some(b) = bytes.get_mut(bit / 8) {
        *b ^= 1 << (bit % 8);
    }
}

fn case_corrupt(rng: &mut FuzzRng, out: &mut CaseOutcome, burst: bool) -> bool {
    let host = rng.one_in(2);
    let (a, b, c) = (
        Any::random(rng, host),
        Any::random(rng, host),
        Any::random(rng, host),
    );
    let mut fa = a.frame();
    let bits = fa.len * 8;
    if burst {
        let len = 2 + rng.below(31).min(bits.saturating_sub(2));
        let start = rng.below(bits - len + 1);
        let inner = rng.next_u32();
        for i in 0..len {
            if i == 0 || i == len - 1 || (inner >> (i % 32)) & 1 == 1 {
                flip(&mut fa.bytes[..fa.len], start + i);
            }
        }
    } else {
        let k = 1 + rng.below(4);
        let mut chosen = [usize::MAX; 4];
        let mut n = 0;
        while n < k {
            let bit = rng.below(bits);
            if !chosen[..n].contains(&bit) {
                chosen[n] = bit;
                n += 1;
                flip(&mut fa.bytes[..fa.len], bit);
            }
        }
    }
    let mut s = Stream::<STREAM>::new();
    s.push(0);
    s.extend(fa.as_slice());
    s.extend(b.frame().as_slice());
    s.extend(c.frame().as_slice());
    let delimiter_survived = fa.as_slice().last() == Some(&0);
    let ok = if delimiter_survived {
        check_stream(host, s.as_slice(), &[b, c], out)
    } else {
        check_stream(host, s.as_slice(), &[c], out)
    };
    ok && out.rejected >= 1 && !s.overflow
}

fn case_garbage(rng: &mut FuzzRng, out: &mut CaseOutcome) -> bool {
    let host = rng.one_in(2);
    let mut s = Stream::<STREAM>::new();
    s.push(0);
    let target = rng.below(300);
    let mut garbage_len = 0usize;
    let start = s.len;
    while garbage_len < target {
        match rng.below(4) {
            0 => {
                // A strict prefix of a real frame, missing at least its last two bytes.
                let dir = rng.one_in(2);
                let f = Any::random(rng, dir).frame();
                let n = rng.below(f.len.saturating_sub(1));
                s.extend(&f.bytes[..n]);
                garbage_len += n;
            }
            1 => {
                s.push(0);
                garbage_len += 1;
            }
            _ => {
                for _ in 0..1 + rng.below(16) {
                    s.push(rng.byte());
                    garbage_len += 1;
                }
            }
        }
    }
    let garbage_ends_clean = s.len == start || s.as_slice().last() == Some(&0);
    let (b, c, d) = (
        Any::random(rng, host),
        Any::random(rng, host),
        Any::random(rng, host),
    );
    // Garbage may assemble a genuine frame by chance (about once in 4·10⁶ cases): accepted
    // only if it occurs whole within the garbage.
    let garbage_end = s.len;
    s.extend(b.frame().as_slice());
    s.extend(c.frame().as_slice());
    s.extend(d.frame().as_slice());
    let ok = if garbage_ends_clean {
        check_stream_with_chance_frames(host, s.as_slice(), &[b, c, d], garbage_end, out)
    } else {
        check_stream_with_chance_frames(host, s.as_slice(), &[c, d], garbage_end, out)
    };
    ok && !s.overflow
}

fn case_truncation(rng: &mut FuzzRng, out: &mut CaseOutcome) -> bool {
    let host = rng.one_in(2);
    let (a, b) = (Any::random(rng, host), Any::random(rng, host));
    let fa = a.frame();
    let keep = rng.below(fa.len - 1); // 0 ..= len − 2: at least one byte before the delimiter lost
    let mut s = Stream::<STREAM>::new();
    s.extend(&fa.bytes[..keep]);
    s.push(0);
    s.extend(b.frame().as_slice());
    check_stream(host, s.as_slice(), &[b], out) && (keep == 0 || out.rejected == 1)
}

fn case_overflow(rng: &mut FuzzRng, out: &mut CaseOutcome) -> bool {
    let host = rng.one_in(2);
    let b = Any::random(rng, host);
    let mut s = Stream::<STREAM>::new();
    let run = MAX_PAYLOAD + 8 + rng.below(600);
    for _ in 0..run {
        s.push(rng.byte().max(1));
    }
    s.push(0);
    s.extend(b.frame().as_slice());
    let mut decoder = FrameDecoder::<MAX_PAYLOAD>::new();
    let mut overflows = 0;
    let mut accepted = 0;
    for &byte in s.as_slice() {
        let ev = if host {
            decoder
                .push_host(byte)
                .map(|r| r.map(|m| Any::Host(m).payload()))
        } else {
            decoder
                .push_board(byte)
                .map(|r| r.map(|m| Any::Board(m).payload()))
        };
        match ev {
            Some(Err(r)) if matches!(r.error, ProtocolError::Overflow { .. }) => overflows += 1,
            Some(Err(_)) => return false,
            Some(Ok(p)) if p == b.payload() => accepted += 1,
            Some(Ok(_)) => return false,
            None => {}
        }
    }
    out.bytes += s.len as u64;
    out.rejected += overflows;
    let c = decoder.counters();
    overflows == 1
        && accepted == 1
        && c.overflow_errors == 1
        && c.dropped_bytes as usize == run
        && !s.overflow
}

fn case_random_stream(rng: &mut FuzzRng, out: &mut CaseOutcome) -> bool {
    let zero_rate = [2, 16, 256][rng.below(3)];
    let n = rng.below(800);
    let mut s = Stream::<STREAM>::new();
    let mut nonzero = 0u32;
    for _ in 0..n {
        let b = if rng.one_in(zero_rate) { 0 } else { rng.byte() };
        nonzero += u32::from(b != 0);
        s.push(b);
    }
    let mut ok = true;
    for host in [true, false] {
        let mut decoder = FrameDecoder::<MAX_PAYLOAD>::new();
        let mut events = 0u32;
        for (i, &b) in s.as_slice().iter().enumerate() {
            let ev = if host {
                decoder.push_host(b).map(|r| r.map(Any::Host))
            } else {
                decoder.push_board(b).map(|r| r.map(Any::Board))
            };
            match ev {
                // A random stream holds a valid frame only by chance, and then whole.
                Some(Ok(m)) if occurs_whole_at(s.as_slice(), i, m.frame().as_slice()) => {
                    out.chance_frames += 1
                }
                Some(Ok(_)) => ok = false,
                Some(Err(_)) => events += 1,
                None => {}
            }
        }
        let c = decoder.counters();
        let counted = c.crc_errors.wrapping_add(c.decode_errors());
        ok &= counted == events && c.dropped_bytes <= nonzero;
        out.rejected += u64::from(events);
        out.bytes += s.len as u64;
    }
    ok
}

/// A payload with a valid CRC whose fields are random but biased towards acceptance.
fn random_payload(rng: &mut FuzzRng, buf: &mut [u8; MAX_PAYLOAD + 16]) -> usize {
    let code = if rng.one_in(8) {
        rng.byte()
    } else {
        MessageType::ALL[rng.below(MessageType::ALL.len())].code()
    };
    // Host → board types carry the authentication trailer (counter and tag, random here).
    let body_len = match MessageType::from_code(code) {
        Some(t) if !rng.one_in(4) => t.body_len() + if t.is_host_to_board() { AUTH_LEN } else { 0 },
        _ => rng.below(MAX_PAYLOAD - 6 + 1),
    };
    buf[0] = if rng.one_in(16) {
        rng.byte()
    } else {
        PROTOCOL_VERSION
    };
    buf[1] = code;
    for b in &mut buf[HEADER_LEN..HEADER_LEN + body_len] {
        *b = match rng.below(4) {
            0 => 0,
            1 => rng.below(4) as u8,
            _ => rng.byte(),
        };
    }
    let n = HEADER_LEN + body_len;
    let crc = if rng.one_in(8) {
        rng.next_u32()
    } else {
        crc32(&buf[..n])
    };
    buf[n..n + 4].copy_from_slice(&crc.to_le_bytes());
    n + 4
}

/// Decoding `payload` both ways: any accepted message re-encodes to exactly `payload`, and the
/// framed path gives the same result as the payload path.
fn check_payload(payload: &[u8]) -> bool {
    let mut framed = [0u8; MAX_FRAME + 16];
    let Ok(fl) = encode_frame(payload, &mut framed) else {
        return false;
    };
    let h = decode_host(payload);
    let bd = decode_board(payload);
    let hf = decode_host_frame(&framed[..fl]);
    let bf = decode_board_frame(&framed[..fl]);
    let same = |a: &Result<Any, ProtocolError>, b: &Result<Any, ProtocolError>| match (a, b) {
        (Ok(x), Ok(y)) => x.payload() == y.payload(),
        (Err(x), Err(y)) => x == y,
        _ => false,
    };
    let h = h.map(Any::Host);
    let bd = bd.map(Any::Board);
    let canonical = |r: &Result<Any, ProtocolError>| match r {
        Ok(m) => m.payload().same_message(payload),
        Err(_) => true,
    };
    // A payload is never both a host and a board message.
    let exclusive = !(h.is_ok() && bd.is_ok());
    same(&h, &hf.map(Any::Host))
        && same(&bd, &bf.map(Any::Board))
        && canonical(&h)
        && canonical(&bd)
        && exclusive
}

fn case_random_payload(rng: &mut FuzzRng) -> bool {
    let mut buf = [0u8; MAX_PAYLOAD + 16];
    let n = random_payload(rng, &mut buf);
    check_payload(&buf[..n])
}

fn case_command(rng: &mut FuzzRng) -> bool {
    // A random command, one byte of its body mutated, the CRC recomputed (a sender bug, not a
    // line error): decoding either accepts a canonical message or refuses with the cmd_seq.
    let m = loop {
        let m = rng.host_message();
        if m.cmd_seq().is_some() {
            break m;
        }
    };
    let mut p = Any::Host(m).payload();
    let n = p.len - 4;
    let at = HEADER_LEN + rng.below(n - HEADER_LEN);
    p.bytes[at] = if rng.one_in(2) {
        rng.byte()
    } else {
        rng.below(4) as u8
    };
    let crc = crc32(&p.bytes[..n]).to_le_bytes();
    p.bytes[n..n + 4].copy_from_slice(&crc);
    let mut framed = [0u8; MAX_FRAME];
    let Ok(fl) = encode_frame(p.as_slice(), &mut framed) else {
        return false;
    };
    let mut decoder = FrameDecoder::<MAX_PAYLOAD>::new();
    let mut result = None;
    for &b in &framed[..fl] {
        if let Some(r) = decoder.push_host(b) {
            result = Some(r);
        }
    }
    let cmd_seq = u16::from_le_bytes([p.bytes[2], p.bytes[3]]);
    match result {
        Some(Ok(got)) => {
            Any::Host(got).payload().same_message(p.as_slice()) && got.cmd_seq() == Some(cmd_seq)
        }
        Some(Err(r)) => {
            r.cmd_seq == Some(cmd_seq)
                && AckReason::for_error(&r.error) == AckReason::BadField
                && decoder.counters().field_errors == 1
        }
        None => false,
    }
}

fn case_interleaved(rng: &mut FuzzRng, out: &mut CaseOutcome) -> bool {
    let host = rng.one_in(2);
    let count = 2 + rng.below(5);
    let mut msgs = [Any::Host(HostMessage::Arm { cmd_seq: 0 }); 6];
    let mut s = Stream::<STREAM>::new();
    for m in msgs.iter_mut().take(count) {
        *m = Any::random(rng, host);
        for _ in 0..rng.below(3) {
            s.push(0);
        }
        s.extend(m.frame().as_slice());
    }
    // Feed in two halves through the message iterators, split at a random point: a frame
    // cut across calls must still decode.
    let split = rng.below(s.len + 1);
    let mut decoder = FrameDecoder::<MAX_PAYLOAD>::new();
    let mut next = 0usize;
    let mut ok = true;
    for part in [&s.bytes[..split], &s.bytes[split..s.len]] {
        if host {
            for r in decoder.host_messages(part) {
                match r {
                    Ok(m) if next < count && Any::Host(m).payload() == msgs[next].payload() => {
                        next += 1
                    }
                    _ => ok = false,
                }
            }
        } else {
            for r in decoder.board_messages(part) {
                match r {
                    Ok(m) if next < count && Any::Board(m).payload() == msgs[next].payload() => {
                        next += 1
                    }
                    _ => ok = false,
                }
            }
        }
    }
    out.bytes += s.len as u64;
    let c = decoder.counters();
    ok && next == count && c.frames as usize == count && c.dropped_bytes == 0 && !s.overflow
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// The deterministic campaign, one case per kind per seed.
        #[test]
        fn fuzz_cases_pass(seed in any::<u64>()) {
            for kind in FuzzCase::ALL {
                prop_assert!(fuzz_one(seed, kind).passed, "{:?} seed {}", kind, seed);
            }
        }
    }

    #[test]
    fn fuzz_campaign_is_deterministic_and_clean() {
        let r = fuzz_decoder(0x5EED, 5000);
        assert_eq!(r.cases, 5000);
        assert_eq!(r.failures, 0, "{r}");
        assert!(r.per_kind.iter().all(|&n| n == 500));
        assert!(r.rejected_frames > 1000);
        assert_eq!(r, fuzz_decoder(0x5EED, 5000));
        let text = r.to_string();
        assert!(text.starts_with("fuzz_cases: 5000\nfuzz_failures: 0\n"));
    }

    fn arm(cmd_seq: u16) -> Any {
        Any::Host(HostMessage::Arm { cmd_seq })
    }

    #[test]
    fn a_frame_occurs_whole_only_as_a_delimited_segment() {
        let f = arm(7).frame();
        let f = f.as_slice();
        let mut s = vec![0u8, 5, 0];
        s.extend(f);
        let end = s.len() - 1;
        assert!(occurs_whole_at(&s, end, f));
        // At the start of the stream too.
        assert!(occurs_whole_at(f, f.len() - 1, f));
        // Not whole: a non-zero byte runs into it (the decoder sees a longer frame).
        let mut glued = vec![0u8, 5];
        glued.extend(f);
        assert!(!occurs_whole_at(&glued, glued.len() - 1, f));
        // Not there at all, or ending elsewhere.
        let g = arm(8).frame();
        assert!(!occurs_whole_at(&s, end, g.as_slice()));
        assert!(!occurs_whole_at(&s, end - 1, f));
        assert!(!occurs_whole_at(&s[..3], 2, f));
    }

    /// The oracle of the garbage case: a genuine frame planted whole in the garbage is
    /// accepted (and counted), the same frame glued to a garbage byte is rejected by the
    /// decoder and not needed, and a message that the stream does not hold fails the check.
    #[test]
    fn chance_frames_are_accepted_only_when_they_occur_whole() {
        let (e, b, c) = (arm(1), arm(2), arm(3));
        let mut s = vec![0u8, 9, 9, 0];
        s.extend(e.frame().as_slice());
        let garbage_end = s.len();
        s.extend(b.frame().as_slice());
        s.extend(c.frame().as_slice());
        let mut out = CaseOutcome::default();
        assert!(check_stream_with_chance_frames(
            true,
            &s,
            &[b, c],
            garbage_end,
            &mut out
        ));
        assert_eq!(out.chance_frames, 1);
        // Without the allowance, the planted frame is an unexpected message.
        let mut out = CaseOutcome::default();
        assert!(!check_stream(true, &s, &[b, c], &mut out));
        // A chance frame after the garbage is not allowed either: here e stands where c is
        // expected, so the stream does not hold what the check expects.
        let mut t = vec![0u8];
        t.extend(b.frame().as_slice());
        t.extend(e.frame().as_slice());
        let mut out = CaseOutcome::default();
        assert!(!check_stream_with_chance_frames(
            true,
            &t,
            &[b, c],
            1,
            &mut out
        ));
        // Glued to a garbage byte, e's bytes form a different (invalid) frame: rejected.
        let mut u = vec![0u8, 9];
        u.extend(e.frame().as_slice());
        let garbage_end = u.len();
        u.extend(b.frame().as_slice());
        let mut out = CaseOutcome::default();
        assert!(check_stream_with_chance_frames(
            true,
            &u,
            &[b],
            garbage_end,
            &mut out
        ));
        assert_eq!((out.chance_frames, out.rejected), (0, 1));
    }
}
