//! Link authentication: every host → board frame is signed with a key only the host and the
//! board hold, and a frame is accepted at most once.
//!
//! # Keys
//!
//! A pre-shared 32-byte key `psk` (`omniadrc keygen`; on the board, the last flash sector).
//! From it, with keyed BLAKE2s-256 (RFC 7693; RustCrypto `blake2`, `Blake2sMac256` keyed with
//! `psk`), truncated to the 16 bytes of a SipHash key:
//!
//! ```text
//! static_key  = BLAKE2s(key = psk, "omniadrc link static v1")[..16]
//! session_key = BLAKE2s(key = psk, "omniadrc link session v1" ‖ host_nonce u64 LE
//!                                   ‖ boot_nonce u64 LE ‖ session u32 LE)[..16]
//! ```
//!
//! `host_nonce` is the host's random number of its `Hello`, `boot_nonce` the board's random
//! number of this boot, `session` the board's count of sessions since reset (this one
//! included): each session of each boot has its own key, so frames recorded in one session
//! verify in no other, after a reboot neither (no persistent counter needed on the board).
//!
//! # Trailer and tag
//!
//! Every host → board payload (type `< 0x80`) ends with a 12-byte trailer before its CRC:
//!
//! ```text
//! payload = [version][type][body …][counter u32 LE][tag u64 LE][crc u32 LE]
//! tag     = SipHash-2-4(key, version ‖ type ‖ body ‖ counter)
//! ```
//!
//! SipHash-2-4 (`siphasher`) is a PRF for short inputs with a 128-bit key and a 64-bit output:
//! a forger succeeds with probability 2⁻⁶⁴ per try. It costs a few hundred instructions for
//! a pose frame on a Cortex-M4 (`fw_verify_instructions_per_frame` in `make bench`), where
//! BLAKE2s would need two compressions (≈ 3,000) per frame; BLAKE2s serves only the key
//! derivation, once per session. The key is chosen by the type:
//!
//! - `Hello` and `StatusRequest` under `static_key` (there is no session key yet, or the
//!   asker is another program than the session's host); `counter` is not checked, a replay
//!   can at most open a new session while the board is disarmed (the board then refuses the
//!   previous host's frames) or ask for a status.
//! - every other frame under the current `session_key`, with `counter` strictly greater than
//!   the last one the board accepted in this session: a replayed, reordered or duplicated
//!   frame is refused. The host starts at 1 after each `SessionReply`.
//! - `Disarm` is also accepted under `static_key` (without the counter check): stopping is
//!   always safe, and any holder of the key can stop the robot without a session.
//!
//! The board answers `Hello` with a `SessionReply` whose own tag (last body field, over the
//! payload before it) is under the new `session_key` when accepted, under `static_key` when
//! refused, and 0 when the `Hello` itself did not verify ([`AckReason::Unauthenticated`]):
//! the host knows it talks to a board holding the same key.
//!
//! A board without a key uses the public all-zero key ([`LinkKey::psk`]): frames still carry
//! tags and counters (one code path), but anyone can make them, so such a board refuses to
//! arm ([`AckReason::NoKey`]) unless it was started insecure on purpose
//! ([`LinkKey::Insecure`]).
//!
//! [`AckReason::Unauthenticated`]: super::AckReason::Unauthenticated
//! [`AckReason::NoKey`]: super::AckReason::NoKey

use core::hash::Hasher;

use blake2::digest::Mac;
use blake2::Blake2sMac256;
use siphasher::sip::SipHasher24;

use super::crc::CRC_LEN;
use super::frame::Frame;
use super::message::{BoardMessage, MessageType};
use super::HEADER_LEN;

/// Length of the pre-shared key, bytes.
pub const KEY_LEN: usize = 32;
/// Length of the frame counter, bytes.
pub const COUNTER_LEN: usize = 4;
/// Length of the tag, bytes.
pub const TAG_LEN: usize = 8;
/// Length of the trailer of a host → board payload: counter and tag.
pub const AUTH_LEN: usize = COUNTER_LEN + TAG_LEN;

/// The key-sector content of a board started insecure on purpose (`omniadrc keygen
/// --insecure`): 32 ASCII bytes, which no generated key is.
pub const INSECURE_MARKER: [u8; KEY_LEN] = *b"omniadrc-insecure-no-link-key!!!";

/// The board's link key, as its key sector (or the emulator's key file) gives it.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum LinkKey {
    /// No key (an erased sector, all `0xFF`, or all zero: an emulator without a key file).
    Missing,
    /// Started insecure on purpose ([`INSECURE_MARKER`]).
    Insecure,
    /// A pre-shared key.
    Key([u8; KEY_LEN]),
}

impl core::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        // Never prints the key.
        f.write_str(match self {
            Self::Missing => "LinkKey::Missing",
            Self::Insecure => "LinkKey::Insecure",
            Self::Key(_) => "LinkKey::Key(..)",
        })
    }
}

impl LinkKey {
    /// Interprets the 32 bytes of a key sector: all `0xFF` (erased flash) or all zero = no
    /// key; [`INSECURE_MARKER`] = insecure; anything else is the key.
    pub fn from_sector(bytes: &[u8; KEY_LEN]) -> Self {
        if bytes.iter().all(|&b| b == 0xFF) || bytes.iter().all(|&b| b == 0) {
            Self::Missing
        } else if *bytes == INSECURE_MARKER {
            Self::Insecure
        } else {
            Self::Key(*bytes)
        }
    }

    /// The key the MACs use: the key, or the public all-zero key without one.
    pub const fn psk(&self) -> [u8; KEY_LEN] {
        match self {
            Self::Key(k) => *k,
            Self::Missing | Self::Insecure => [0; KEY_LEN],
        }
    }

    /// True when the board may arm: it holds a key, or was started insecure on purpose.
    pub const fn allows_arming(&self) -> bool {
        !matches!(self, Self::Missing)
    }
}

/// A 128-bit SipHash key derived from the pre-shared key.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct MacKey([u8; 16]);

impl core::fmt::Debug for MacKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("MacKey(..)")
    }
}

const STATIC_LABEL: &[u8] = b"omniadrc link static v1";
const SESSION_LABEL: &[u8] = b"omniadrc link session v1";

fn derive(psk: &[u8; KEY_LEN], parts: &[&[u8]]) -> MacKey {
    // A 32-byte key is always a valid BLAKE2s key (1..=32 bytes).
    let mut mac = match <Blake2sMac256 as Mac>::new_from_slice(psk) {
        Ok(m) => m,
        Err(_) => return MacKey([0; 16]),
    };
    for p in parts {
        Mac::update(&mut mac, p);
    }
    let out = mac.finalize().into_bytes();
    let mut k = [0u8; 16];
    k.copy_from_slice(&out[..16]);
    MacKey(k)
}

/// `static_key` of the module documentation (Hello, StatusRequest, Disarm without a session).
pub fn static_key(psk: &[u8; KEY_LEN]) -> MacKey {
    derive(psk, &[STATIC_LABEL])
}

/// `session_key` of the module documentation.
pub fn session_key(psk: &[u8; KEY_LEN], host_nonce: u64, boot_nonce: u64, session: u32) -> MacKey {
    derive(
        psk,
        &[
            SESSION_LABEL,
            &host_nonce.to_le_bytes(),
            &boot_nonce.to_le_bytes(),
            &session.to_le_bytes(),
        ],
    )
}

/// SipHash-2-4 of `data` under `key` (the tag).
pub fn tag(key: &MacKey, data: &[u8]) -> u64 {
    let mut h = SipHasher24::new_with_key(&key.0);
    h.write(data);
    h.finish()
}

/// Compares two tags without a data-dependent branch.
fn tags_equal(a: u64, b: u64) -> bool {
    let d = a ^ b;
    // 0 only when equal; folded to one bit without branching on the bits.
    ((d | d.wrapping_neg()) >> 63) == 0
}

/// Why a host frame was refused by the authentication (counted in
/// `LinkCounters::unauthenticated_frames`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AuthError {
    /// The tag does not verify: forged, corrupted past the CRC, or signed with another key
    /// (or for another session).
    BadTag,
    /// A valid tag, but the counter is not above the last accepted one (a replay).
    Replayed {
        /// The frame's counter.
        counter: u32,
        /// The last counter accepted in the session.
        last: u32,
    },
    /// A frame that needs a session key arrived before any session was opened.
    NoSession,
}

impl core::fmt::Display for AuthError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::BadTag => f.write_str("tag does not verify (wrong key or forged)"),
            Self::Replayed { counter, last } => {
                write!(f, "replayed frame: counter {counter}, last accepted {last}")
            }
            Self::NoSession => f.write_str("signed frame before any session"),
        }
    }
}

/// Which key a host → board type is signed with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyUse {
    /// The static key, counter not checked (Hello, StatusRequest).
    Static,
    /// The session key, counter checked; `Disarm` also under the static key.
    Session,
}

/// The key a host → board type code is signed with (unknown codes: the session's).
pub fn key_use(type_code: u8) -> KeyUse {
    match MessageType::from_code(type_code) {
        Some(MessageType::Hello | MessageType::StatusRequest) => KeyUse::Static,
        _ => KeyUse::Session,
    }
}

/// The signed part, counter and tag of a host frame's payload (checked by
/// [`Frame::verify`] to be long enough).
fn split_host(payload: &[u8]) -> Option<(&[u8], u32, u64)> {
    let end = payload.len().checked_sub(CRC_LEN)?;
    let tag_at = end.checked_sub(TAG_LEN)?;
    let counter_at = tag_at.checked_sub(COUNTER_LEN)?;
    if counter_at < HEADER_LEN {
        return None;
    }
    let signed = payload.get(..tag_at)?;
    let mut c = [0u8; COUNTER_LEN];
    c.copy_from_slice(payload.get(counter_at..tag_at)?);
    let mut t = [0u8; TAG_LEN];
    t.copy_from_slice(payload.get(tag_at..end)?);
    Some((signed, u32::from_le_bytes(c), u64::from_le_bytes(t)))
}

/// Writes the trailer of a host payload in place: `payload[..n]` holds version, type, body
/// and room for the trailer (`n` = header + body + [`AUTH_LEN`]); the counter goes at
/// `n − 12`, the tag over everything before it at `n − 8`. `key` None: an unsigned frame
/// (counter and tag zero).
pub(super) fn write_trailer(payload: &mut [u8], counter: u32, key: Option<&MacKey>) -> bool {
    let n = payload.len();
    let Some(counter_at) = n.checked_sub(AUTH_LEN) else {
        return false;
    };
    let tag_at = counter_at + COUNTER_LEN;
    let counter = if key.is_some() { counter } else { 0 };
    payload[counter_at..tag_at].copy_from_slice(&counter.to_le_bytes());
    let t = key.map_or(0, |k| tag(k, &payload[..tag_at]));
    payload[tag_at..n].copy_from_slice(&t.to_le_bytes());
    true
}

/// The SipHash tag a `SessionReply` payload must carry: over version, type and the body
/// before the tag field (the last 8 body bytes).
fn reply_tag(key: &MacKey, reply: &BoardMessage) -> Option<u64> {
    let mut payload = [0u8; super::MAX_PAYLOAD];
    let n = super::frame::encode_board_payload(reply, &mut payload).ok()?;
    let signed = n.checked_sub(CRC_LEN + TAG_LEN)?;
    Some(tag(key, payload.get(..signed)?))
}

/// The board's side: its keys, the current session's key and the last accepted counter.
/// No heap; a few dozen bytes.
#[derive(Clone, Debug)]
pub struct BoardAuth {
    key: LinkKey,
    psk: [u8; KEY_LEN],
    static_key: MacKey,
    /// The current session's key and the last counter accepted in it (0: none yet).
    session: Option<(MacKey, u32)>,
}

impl BoardAuth {
    /// The board's authentication with `key` (no session yet).
    pub fn new(key: LinkKey) -> Self {
        let psk = key.psk();
        Self {
            key,
            psk,
            static_key: static_key(&psk),
            session: None,
        }
    }

    /// The key state.
    pub const fn key(&self) -> LinkKey {
        self.key
    }

    /// Checks a CRC-verified host frame: its tag under the key its type needs, and for
    /// session frames a counter above the last one accepted (which it then becomes). A frame
    /// that fails changes nothing.
    pub fn verify(&mut self, frame: &Frame<'_>) -> Result<(), AuthError> {
        let (signed, counter, received) = split_host(frame.payload()).ok_or(AuthError::BadTag)?;
        let static_ok = || tags_equal(tag(&self.static_key, signed), received);
        match key_use(frame.type_code()) {
            KeyUse::Static => {
                if static_ok() {
                    Ok(())
                } else {
                    Err(AuthError::BadTag)
                }
            }
            KeyUse::Session => {
                let is_disarm = frame.type_code() == MessageType::Disarm.code();
                let Some((key, last)) = self.session.as_mut() else {
                    return if is_disarm && static_ok() {
                        Ok(())
                    } else {
                        Err(AuthError::NoSession)
                    };
                };
                if !tags_equal(tag(key, signed), received) {
                    return if is_disarm && static_ok() {
                        Ok(())
                    } else {
                        Err(AuthError::BadTag)
                    };
                }
                if counter <= *last {
                    return Err(AuthError::Replayed {
                        counter,
                        last: *last,
                    });
                }
                *last = counter;
                Ok(())
            }
        }
    }

    /// Opens session number `session` of this boot for `host_nonce` (after an accepted
    /// `Hello`): its key, counters from 1.
    pub fn open_session(&mut self, host_nonce: u64, boot_nonce: u64, session: u32) {
        self.session = Some((session_key(&self.psk, host_nonce, boot_nonce, session), 0));
    }

    /// Signs a `SessionReply` in place (its `tag` field): under the session key when
    /// accepted, the static key when refused, 0 for
    /// [`AckReason::Unauthenticated`](super::AckReason::Unauthenticated). Other messages are
    /// left as they are.
    pub fn sign_reply(&self, reply: &mut BoardMessage) {
        let key = match *reply {
            BoardMessage::SessionReply {
                reason: super::AckReason::Unauthenticated,
                ..
            } => None,
            BoardMessage::SessionReply { accepted: true, .. } => {
                self.session.as_ref().map(|(k, _)| *k)
            }
            BoardMessage::SessionReply { .. } => Some(self.static_key),
            _ => return,
        };
        let value = key.and_then(|k| reply_tag(&k, reply)).unwrap_or(0);
        if let BoardMessage::SessionReply { tag: t, .. } = reply {
            *t = value;
        }
    }
}

/// The host's side: its key, the session key once a `SessionReply` verified, and the counter
/// of the last frame it signed.
#[derive(Clone, Debug)]
pub struct HostAuth {
    psk: [u8; KEY_LEN],
    static_key: MacKey,
    session: Option<MacKey>,
    counter: u32,
}

/// Why a `SessionReply` was not taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReplyError {
    /// Not a `SessionReply`.
    NotAReply,
    /// Its tag does not verify under our key: the board holds another key (or none).
    BadTag,
}

impl HostAuth {
    /// The host's authentication with the pre-shared key `psk` (the all-zero key for a
    /// board without one).
    pub fn new(psk: &[u8; KEY_LEN]) -> Self {
        Self {
            psk: *psk,
            static_key: static_key(psk),
            session: None,
            counter: 0,
        }
    }

    /// True once a session key is in force.
    pub const fn has_session(&self) -> bool {
        self.session.is_some()
    }

    /// Takes the session key of `(host_nonce, boot_nonce, session)` without a reply to verify
    /// (the on-chip benchmark, which cannot read the board's answer); counters from 1.
    pub fn set_session(&mut self, host_nonce: u64, boot_nonce: u64, session: u32) {
        self.session = Some(session_key(&self.psk, host_nonce, boot_nonce, session));
        self.counter = 0;
    }

    /// The counter of the last frame signed.
    pub const fn counter(&self) -> u32 {
        self.counter
    }

    /// Checks a `SessionReply`'s tag: an accepted reply under the session key of its nonces
    /// (which then signs every later frame, counters from 1 for a new session key), a refusal
    /// under the static key.
    pub fn accept_reply(&mut self, reply: &BoardMessage) -> Result<(), ReplyError> {
        let BoardMessage::SessionReply {
            host_nonce,
            boot_nonce,
            accepted,
            session,
            tag: received,
            ..
        } = *reply
        else {
            return Err(ReplyError::NotAReply);
        };
        let key = if accepted {
            session_key(&self.psk, host_nonce, boot_nonce, session)
        } else {
            self.static_key
        };
        match reply_tag(&key, reply) {
            Some(t) if tags_equal(t, received) => {
                // A repeated reply of the same session keeps the counter running (the board
                // refuses counters it has seen).
                if accepted && self.session != Some(key) {
                    self.session = Some(key);
                    self.counter = 0;
                }
                Ok(())
            }
            _ => Err(ReplyError::BadTag),
        }
    }

    /// Signs a host payload in place: `payload` holds version, type, body and room for the
    /// trailer ([`AUTH_LEN`] bytes, no CRC); the next counter and the tag go in the trailer,
    /// with the key the type needs (the static key for every type before a session). False
    /// when `payload` is too short for the trailer. The framing functions sign for themselves; this is for a payload
    /// built by hand (a test of the board's answer to a genuine frame whose body does not parse).
    pub fn sign(&mut self, type_code: u8, payload: &mut [u8]) -> bool {
        let key = match (key_use(type_code), self.session.as_ref()) {
            (KeyUse::Session, Some(k)) => *k,
            _ => self.static_key,
        };
        self.counter = self.counter.wrapping_add(1);
        write_trailer(payload, self.counter, Some(&key))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::crc::crc32;
    use crate::{
        encode_host_payload, encode_host_payload_signed, AckReason, HostMessage, PoseSample,
        MAX_PAYLOAD,
    };
    use proptest::prelude::*;

    const PSK: [u8; KEY_LEN] = [7; KEY_LEN];

    fn pose(seq: u32) -> HostMessage {
        HostMessage::Pose(PoseSample {
            seq,
            host_time_us: u64::from(seq) * 5_000,
            x: 0.5,
            y: -0.25,
            psi: 1.0,
            valid: true,
        })
    }

    fn signed(m: &HostMessage, host: &mut HostAuth) -> std::vec::Vec<u8> {
        let mut p = [0u8; MAX_PAYLOAD];
        let n = encode_host_payload_signed(m, host, &mut p).unwrap();
        p[..n].to_vec()
    }

    fn verify(board: &mut BoardAuth, payload: &[u8]) -> Result<(), AuthError> {
        board.verify(&Frame::verify(payload).expect("CRC and length"))
    }

    /// A board and a host with a session between them (boot nonce `boot`).
    pub(crate) fn pair(
        board_psk: &[u8; KEY_LEN],
        host_psk: &[u8; KEY_LEN],
        boot: u64,
    ) -> (BoardAuth, HostAuth) {
        let mut board = BoardAuth::new(LinkKey::Key(*board_psk));
        let mut host = HostAuth::new(host_psk);
        board.open_session(0xABCD, boot, 1);
        let mut reply = BoardMessage::SessionReply {
            host_nonce: 0xABCD,
            boot_nonce: boot,
            accepted: true,
            reason: AckReason::Ok,
            state_flags: 0,
            session: 1,
            tag: 0,
        };
        board.sign_reply(&mut reply);
        let _ = host.accept_reply(&reply);
        (board, host)
    }

    /// Key derivation against Python's hashlib (keyed BLAKE2s, RFC 7693), computed apart.
    #[test]
    fn key_derivation_golden_vectors() {
        let psk: [u8; 32] = core::array::from_fn(|i| i as u8);
        assert_eq!(
            static_key(&psk).0,
            0xd3d24bbce5a27f15dbb8c0524810f5af_u128.to_be_bytes()
        );
        assert_eq!(
            session_key(&psk, 0x0102030405060708, 0x1112131415161718, 3).0,
            0x93a5555f39705d11025d83a47bb61857_u128.to_be_bytes()
        );
    }

    /// SipHash-2-4 against the reference vector of its paper (Aumasson & Bernstein 2012,
    /// appendix A: key 00..0f, message 00..0e).
    #[test]
    fn siphash_reference_vector() {
        let key = MacKey(core::array::from_fn(|i| i as u8));
        let msg: [u8; 15] = core::array::from_fn(|i| i as u8);
        assert_eq!(tag(&key, &msg), 0xa129ca6149be45e5);
    }

    #[test]
    fn sector_contents() {
        assert_eq!(LinkKey::from_sector(&[0xFF; 32]), LinkKey::Missing);
        assert_eq!(LinkKey::from_sector(&[0; 32]), LinkKey::Missing);
        assert_eq!(LinkKey::from_sector(&INSECURE_MARKER), LinkKey::Insecure);
        assert_eq!(LinkKey::from_sector(&PSK), LinkKey::Key(PSK));
        assert!(!LinkKey::Missing.allows_arming());
        assert!(LinkKey::Insecure.allows_arming());
        assert_eq!(LinkKey::Insecure.psk(), [0; 32]);
        assert_eq!(std::format!("{:?}", LinkKey::Key(PSK)), "LinkKey::Key(..)");
    }

    #[test]
    fn signed_frames_verify_once_in_order() {
        let (mut board, mut host) = pair(&PSK, &PSK, 99);
        let a = signed(&pose(1), &mut host);
        let b = signed(&pose(2), &mut host);
        assert_eq!(verify(&mut board, &a), Ok(()));
        assert_eq!(verify(&mut board, &b), Ok(()));
        // Replayed, and an older frame after a newer one.
        assert_eq!(
            verify(&mut board, &b),
            Err(AuthError::Replayed {
                counter: 2,
                last: 2
            })
        );
        assert!(matches!(
            verify(&mut board, &a),
            Err(AuthError::Replayed { .. })
        ));
    }

    #[test]
    fn unsigned_forged_and_wrong_key_frames_are_refused() {
        let (mut board, mut host) = pair(&PSK, &PSK, 99);
        let mut p = [0u8; MAX_PAYLOAD];
        let n = encode_host_payload(&pose(1), &mut p).unwrap();
        assert_eq!(verify(&mut board, &p[..n]), Err(AuthError::BadTag));
        // Forged: a field changed, the CRC fixed up (an attacker can compute CRCs).
        let mut f = signed(&pose(1), &mut host);
        f[10] ^= 0x40;
        let len = f.len();
        let crc = crc32(&f[..len - 4]).to_le_bytes();
        f[len - 4..].copy_from_slice(&crc);
        assert_eq!(verify(&mut board, &f), Err(AuthError::BadTag));
        // Signed with another key: the host never even gets a session key that verifies.
        let (mut board2, mut other) = pair(&PSK, &[8; KEY_LEN], 99);
        assert!(!other.has_session());
        let g = signed(&pose(1), &mut other);
        assert_eq!(verify(&mut board2, &g), Err(AuthError::BadTag));
        let hello = signed(
            &HostMessage::Hello {
                host_nonce: 5,
                virtual_time: false,
            },
            &mut other,
        );
        assert_eq!(verify(&mut board2, &hello), Err(AuthError::BadTag));
    }

    #[test]
    fn a_session_key_is_bound_to_the_session_and_the_boot() {
        let (mut board, mut host) = pair(&PSK, &PSK, 99);
        let recorded = [signed(&pose(1), &mut host), signed(&pose(2), &mut host)];
        // A new session of the same boot (same host nonce replayed): another key.
        board.open_session(0xABCD, 99, 2);
        for f in &recorded {
            assert_eq!(verify(&mut board, f), Err(AuthError::BadTag));
        }
        // After a reboot (new boot nonce), even session number 1 again: another key.
        let mut rebooted = BoardAuth::new(LinkKey::Key(PSK));
        assert!(matches!(
            verify(&mut rebooted, &recorded[0]),
            Err(AuthError::NoSession)
        ));
        rebooted.open_session(0xABCD, 100, 1);
        for f in &recorded {
            assert_eq!(verify(&mut rebooted, f), Err(AuthError::BadTag));
        }
    }

    #[test]
    fn static_frames_and_disarm_without_a_session() {
        let mut board = BoardAuth::new(LinkKey::Key(PSK));
        let mut host = HostAuth::new(&PSK);
        for m in [
            HostMessage::Hello {
                host_nonce: 3,
                virtual_time: false,
            },
            HostMessage::StatusRequest { seq: 1 },
            HostMessage::Disarm { cmd_seq: 1 },
        ] {
            let f = signed(&m, &mut host);
            assert_eq!(verify(&mut board, &f), Ok(()), "{m:?}");
        }
        let arm = signed(&HostMessage::Arm { cmd_seq: 2 }, &mut host);
        assert_eq!(verify(&mut board, &arm), Err(AuthError::NoSession));
    }

    #[test]
    fn replies_verify_only_under_the_same_key() {
        let (_, host) = pair(&PSK, &PSK, 1);
        assert!(host.has_session());
        let board = BoardAuth::new(LinkKey::Key(PSK));
        let mut refused = BoardMessage::SessionReply {
            host_nonce: 1,
            boot_nonce: 2,
            accepted: false,
            reason: AckReason::SessionBusy,
            state_flags: 0,
            session: 1,
            tag: 0,
        };
        board.sign_reply(&mut refused);
        assert_eq!(HostAuth::new(&PSK).accept_reply(&refused), Ok(()));
        assert_eq!(
            HostAuth::new(&[1; KEY_LEN]).accept_reply(&refused),
            Err(ReplyError::BadTag)
        );
        if let BoardMessage::SessionReply { state_flags, .. } = &mut refused {
            *state_flags = 1;
        }
        assert_eq!(
            HostAuth::new(&PSK).accept_reply(&refused),
            Err(ReplyError::BadTag),
            "a changed field"
        );
    }

    #[test]
    fn a_truncated_host_frame_is_too_short() {
        let (_, mut host) = pair(&PSK, &PSK, 1);
        let f = signed(&HostMessage::Arm { cmd_seq: 1 }, &mut host);
        // Cut the trailer off, CRC fixed up: shorter than a host frame can be.
        let mut t = f[..4].to_vec();
        t.extend_from_slice(&crc32(&t).to_le_bytes());
        assert!(matches!(
            Frame::verify(&t),
            Err(crate::ProtocolError::TooShort { .. })
        ));
    }

    proptest! {
        /// Any change of a signed pose frame's signed bytes or tag (the CRC recomputed, so only
        /// the MAC can catch it) is refused, and the genuine frame still verifies afterwards.
        #[test]
        fn any_changed_byte_is_refused(at in 0usize..43, flip in 1u8..=255) {
            let (mut board, mut host) = pair(&PSK, &PSK, 5);
            let good = signed(&pose(1), &mut host);
            let mut bad = good.clone();
            let len = bad.len();
            let i = at % (len - 4);
            bad[i] ^= flip;
            let crc = crc32(&bad[..len - 4]).to_le_bytes();
            bad[len - 4..].copy_from_slice(&crc);
            // (Err: a changed version, or a type turned board → host.)
            if let Ok(frame) = Frame::verify(&bad) {
                prop_assert!(board.verify(&frame).is_err());
            }
            prop_assert_eq!(verify(&mut board, &good), Ok(()));
        }
    }
}
