//! A deterministic fuzz campaign of the frame decoder and the message decoding, with no heap
//! and no `std`, so that a benchmark binary (`examples/fuzz_protocol.rs`), the unit tests and,
//! if wanted, the emulated chip can all run it: [`fuzz_decoder`]`(seed, cases)`.
//!
//! Each case draws one scenario from a SplitMix64 generator and checks an exact expectation:
//!
//! | case | stream fed to a fresh decoder | expected |
//! |---|---|---|
//! | [`RoundTrip`](FuzzCase::RoundTrip) | idle zeros, frame A | exactly A, no error counted |
//! | [`BitFlips`](FuzzCase::BitFlips) | `00`, A with 1–4 distinct bits flipped (delimiter included), B, C | B, C if A's delimiter survived, else C; nothing from A |
//! | [`Burst`](FuzzCase::Burst) | as above with one 2–32-bit burst in A | as above |
//! | [`Garbage`](FuzzCase::Garbage) | `00`, random bytes and frame prefixes, B, C, D | B, C, D if the garbage ended with `00`, else C, D |
//! | [`Truncation`](FuzzCase::Truncation) | A cut before its last byte, `00`, B | exactly B |
//! | [`Overflow`](FuzzCase::Overflow) | > capacity non-zero bytes, `00`, B | one overflow reported, then B |
//! | [`RandomStream`](FuzzCase::RandomStream) | random bytes | no message, counters consistent |
//! | [`RandomPayload`](FuzzCase::RandomPayload) | payloads with valid CRC and random fields | accepted ⇒ re-encodes to the same bytes; frame and payload decoding agree |
//! | [`Command`](FuzzCase::Command) | a command with one field mutated, CRC recomputed | accepted ⇒ canonical, else rejected with its `cmd_seq` |
//! | [`Interleaved`](FuzzCase::Interleaved) | 2–6 frames with idle zeros between | all of them, in order |
//!
//! "Nothing from A" means no message decoded from a corrupted frame is ever accepted: with
//! CRC-32 the chance that a corruption passes is about 2⁻³² per corrupted frame whose COBS and
//! length happen to be valid, so a campaign of 10⁸ cases is expected to see none.

#[cfg(test)]
use super::cobs;
use super::{
    decode_board, decode_board_frame, decode_host, decode_host_frame, encode_board,
    encode_board_payload, encode_frame, encode_host, encode_host_payload, AckReason, BoardConfig,
    BoardMessage, FrameDecoder, HeadingSpec, HostMessage, LinkCounters, LissajousParams,
    MessageType, PoseSample, Telemetry, TrajectoryKind, HEADER_LEN, MAX_FRAME, MAX_PAYLOAD,
    PROTOCOL_VERSION,
};
use crate::protocol::crc::crc32;

/// SplitMix64 (Steele, Lea, Flood 2014): small, fast, and every seed gives a full-period
/// stream. Deterministic on every target.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FuzzRng {
    state: u64,
}

impl FuzzRng {
    /// A generator from `seed`.
    pub const fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Next 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    /// Uniform in `0..n` (0 if `n == 0`).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// True with probability 1/n.
    pub fn one_in(&mut self, n: usize) -> bool {
        self.below(n) == 0
    }

    /// A random byte.
    pub fn byte(&mut self) -> u8 {
        self.next_u64() as u8
    }

    /// An `f32` for a message field: random bits (NaN and infinities included), special
    /// values, or ordinary magnitudes.
    pub fn f32(&mut self) -> f32 {
        match self.below(8) {
            0 | 1 => f32::from_bits(self.next_u32()),
            2 => [
                0.0,
                -0.0,
                f32::NAN,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::MIN_POSITIVE,
                1e-45,
            ][self.below(7)],
            _ => (self.next_u32() as f32 / u32::MAX as f32 - 0.5) * 20.0,
        }
    }

    fn f32x3(&mut self) -> [f32; 3] {
        [self.f32(), self.f32(), self.f32()]
    }

    fn small_u8(&mut self) -> u8 {
        if self.one_in(4) {
            self.byte()
        } else {
            self.below(8) as u8
        }
    }

    /// A random host → board message of any kind.
    pub fn host_message(&mut self) -> HostMessage {
        let cmd_seq = self.next_u32() as u16;
        match self.below(7) {
            0 => HostMessage::Pose(PoseSample {
                seq: self.next_u32(),
                host_time_us: self.next_u64(),
                x: self.f32(),
                y: self.f32(),
                psi: self.f32(),
                valid: self.one_in(2),
            }),
            1 => HostMessage::Heartbeat {
                seq: self.next_u32(),
                host_time_us: self.next_u64(),
            },
            2 => HostMessage::Arm { cmd_seq },
            3 => HostMessage::Disarm { cmd_seq },
            4 => HostMessage::Stop { cmd_seq },
            5 => {
                let kind = match self.below(4) {
                    0 => TrajectoryKind::PaperExperiment,
                    1 => TrajectoryKind::PaperSimulation,
                    2 => TrajectoryKind::Lissajous(LissajousParams {
                        cx: self.f32(),
                        cy: self.f32(),
                        ax: self.f32(),
                        ay: self.f32(),
                        wx: self.f32(),
                        wy: self.f32(),
                        phx: self.f32(),
                        phy: self.f32(),
                        heading: if self.one_in(2) {
                            HeadingSpec::Tangent
                        } else {
                            HeadingSpec::Fixed(self.f32())
                        },
                    }),
                    _ => TrajectoryKind::Constant {
                        x: self.f32(),
                        y: self.f32(),
                        psi: self.f32(),
                    },
                };
                HostMessage::StartTrajectory {
                    cmd_seq,
                    kind,
                    start_time_us: self.next_u64(),
                    initial_estimate: if self.one_in(2) {
                        Some(self.f32x3())
                    } else {
                        None
                    },
                }
            }
            _ => HostMessage::SetConfig {
                cmd_seq,
                config: BoardConfig {
                    delay_samples: self.next_u32() as u16,
                    extended_states: self.small_u8(),
                    discretization: self.small_u8(),
                    controller: self.small_u8(),
                    predictor_stages: self.small_u8(),
                    sample_time: self.f32(),
                    damping: self.f32(),
                    natural_frequency: self.f32(),
                    extra_pole: self.f32(),
                    tracking_gain: self.f32x3(),
                    max_vx: self.f32(),
                    max_vy: self.f32(),
                    max_w: self.f32(),
                    max_wheel_speed: self.f32(),
                    wheel_radius: self.f32(),
                    base_radius: self.f32(),
                    wheel_angle: self.f32(),
                    speed_kp: self.f32(),
                    speed_ki: self.f32(),
                    speed_ff: self.f32(),
                    telemetry_divider: self.small_u8(),
                },
            },
        }
    }

    /// A random board → host message of any kind.
    pub fn board_message(&mut self) -> BoardMessage {
        match self.below(3) {
            0 => BoardMessage::Telemetry(Telemetry {
                pose_seq: self.next_u32(),
                step: self.next_u32(),
                board_time_us: self.next_u64(),
                estimate: self.f32x3(),
                predicted_disturbance: self.f32x3(),
                command_unsaturated: self.f32x3(),
                command: self.f32x3(),
                applied: self.f32x3(),
                wheel_speeds: self.f32x3(),
                state_flags: self.next_u32() as u16,
                counters: LinkCounters {
                    crc_errors: self.next_u32(),
                    decode_errors: self.next_u32(),
                    rejected_poses: self.next_u32(),
                    stale_poses: self.next_u32(),
                    dropped_bytes: self.next_u32(),
                },
                step_cost: self.next_u32(),
            }),
            1 => BoardMessage::HeartbeatEcho {
                seq: self.next_u32(),
                board_time_us: self.next_u64(),
                state_flags: self.next_u32() as u16,
            },
            _ => {
                let reason = AckReason::ALL[self.below(AckReason::ALL.len())];
                BoardMessage::Ack {
                    cmd_seq: self.next_u32() as u16,
                    accepted: reason == AckReason::Ok,
                    reason,
                }
            }
        }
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
        write!(f, "fuzz_rejected_frames: {}", self.rejected_frames)?;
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
    let mut decoder = FrameDecoder::<MAX_PAYLOAD>::new();
    let mut next = 0usize;
    let mut ok = true;
    for &b in bytes {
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
    s.extend(b.frame().as_slice());
    s.extend(c.frame().as_slice());
    s.extend(d.frame().as_slice());
    let ok = if garbage_ends_clean {
        check_stream(host, s.as_slice(), &[b, c, d], out)
    } else {
        check_stream(host, s.as_slice(), &[c, d], out)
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
            Some(Err(r)) if matches!(r.error, super::ProtocolError::Overflow { .. }) => {
                overflows += 1
            }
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
        for &b in s.as_slice() {
            let ev = if host {
                decoder.push_host(b).map(|r| r.is_ok())
            } else {
                decoder.push_board(b).map(|r| r.is_ok())
            };
            match ev {
                Some(true) => ok = false, // a random stream never holds a valid frame
                Some(false) => events += 1,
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
    let body_len = match MessageType::from_code(code) {
        Some(t) if !rng.one_in(4) => t.body_len(),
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
    let same =
        |a: &Result<Any, super::ProtocolError>, b: &Result<Any, super::ProtocolError>| match (a, b)
        {
            (Ok(x), Ok(y)) => x.payload() == y.payload(),
            (Err(x), Err(y)) => x == y,
            _ => false,
        };
    let h = h.map(Any::Host);
    let bd = bd.map(Any::Board);
    let canonical = |r: &Result<Any, super::ProtocolError>| match r {
        Ok(m) => m.payload().as_slice() == payload,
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
        Some(Ok(got)) => Any::Host(got).payload() == p && got.cmd_seq() == Some(cmd_seq),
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

/// Checks one COBS property on random data (used by the campaign's tests): the stream
/// decoder and the one-shot decoder agree.
#[cfg(test)]
pub(crate) fn cobs_agree(data: &[u8]) -> bool {
    let mut one = [0u8; 1024];
    let a = cobs::decode(data, &mut one);
    let mut d = cobs::CobsDecoder::new();
    let mut n = 0usize;
    let mut two = [0u8; 1024];
    for &b in data {
        if b == 0 {
            return a == Err(cobs::CobsError::ZeroByte);
        }
        if let Some(v) = d.feed(b) {
            two[n] = v;
            n += 1;
        }
    }
    match (a, d.finish()) {
        (Ok(len), Ok(())) => len == n && one[..len] == two[..n],
        (Err(e), Err(f)) => e == f,
        _ => false,
    }
}
