//! Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999): removes every `0x00` from a
//! payload so that `0x00` can delimit frames on the wire.
//!
//! The encoded form is a sequence of blocks `[code][code − 1 data bytes]` with `code` in
//! `1..=0xFF`. A block with `code < 0xFF` stands for its data bytes followed by one `0x00`,
//! except the last block of the frame, whose implied zero is dropped; a block with
//! `code = 0xFF` stands for 254 data bytes and no zero. A payload of `n ≤ 254` bytes therefore
//! costs exactly one byte of overhead ([`max_encoded_len`] in general).
//!
//! **Canonical form (decision).** The encoder never ends a frame with an empty block after a
//! `0xFF` block (Wikipedia's form: 254 non-zero bytes encode as `FF d₁ … d₂₅₄`, not
//! `FF d₁ … d₂₅₄ 01`), and the decoder rejects that trailing block as
//! [`CobsError::NonCanonical`], and an empty input as [`CobsError::Empty`]. With that, decoding is
//! the exact inverse of encoding: every accepted input is the encoding of exactly one payload,
//! so any change to the bytes of a frame changes the decoded payload (or is rejected), and the
//! CRC then sees it.
//!
//! The decoding state machine ([`CobsDecoder`]) is shared by the one-shot [`decode`] and by the
//! byte-at-a-time frame decoder, so both accept exactly the same inputs.

/// Why a COBS decoding failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CobsError {
    /// The input of [`decode`] was empty (the empty payload encodes as `[0x01]`).
    Empty,
    /// A `0x00` byte inside the encoded data (only the delimiter may be zero).
    ZeroByte,
    /// The last block announces more data bytes than the frame holds.
    Truncated,
    /// An empty block after a `0xFF` block at the end of the frame (see the module header).
    NonCanonical,
    /// The output buffer is too small for the result.
    OutputTooSmall,
}

impl core::fmt::Display for CobsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Empty => "empty COBS frame",
            Self::ZeroByte => "zero byte inside a COBS frame",
            Self::Truncated => "COBS block runs past the end of the frame",
            Self::NonCanonical => "non-canonical COBS encoding (empty block after 0xFF at the end)",
            Self::OutputTooSmall => "output buffer too small",
        })
    }
}

/// Largest encoded length (without delimiter) of an `n`-byte payload:
/// `n + max(1, ⌈n / 254⌉)`.
pub const fn max_encoded_len(n: usize) -> usize {
    if n == 0 {
        1
    } else {
        n + n.div_ceil(254)
    }
}

/// Encodes `input` into `output` (no delimiter is written) and returns the encoded length.
///
/// `output` must hold at least [`max_encoded_len`]`(input.len())` bytes, else
/// [`CobsError::OutputTooSmall`] and nothing is guaranteed about `output`'s contents.
pub fn encode(input: &[u8], output: &mut [u8]) -> Result<usize, CobsError> {
    if output.len() < max_encoded_len(input.len()) {
        return Err(CobsError::OutputTooSmall);
    }
    // All indices below stay under max_encoded_len(input.len()) ≤ output.len().
    let mut code_at = 0usize;
    let mut out = 1usize;
    let mut code = 1u8;
    for (i, &b) in input.iter().enumerate() {
        if b == 0 {
            output[code_at] = code;
            code_at = out;
            out += 1;
            code = 1;
        } else {
            output[out] = b;
            out += 1;
            code += 1;
            if code == 0xFF {
                output[code_at] = code;
                if i + 1 == input.len() {
                    // Canonical form: no empty block after a final 0xFF block.
                    return Ok(out);
                }
                code_at = out;
                out += 1;
                code = 1;
            }
        }
    }
    output[code_at] = code;
    Ok(out)
}

/// Decodes one complete COBS frame (without its delimiter) into `output`; returns the payload
/// length. Strict: see [`CobsError`] and the canonical form in the module header.
pub fn decode(input: &[u8], output: &mut [u8]) -> Result<usize, CobsError> {
    let mut state = CobsDecoder::new();
    let mut len = 0usize;
    for &b in input {
        if b == 0 {
            return Err(CobsError::ZeroByte);
        }
        if let Some(value) = state.feed(b) {
            let slot = output.get_mut(len).ok_or(CobsError::OutputTooSmall)?;
            *slot = value;
            len += 1;
        }
    }
    state.finish()?;
    Ok(len)
}

/// Byte-at-a-time COBS decoding state: O(1) work and at most one output byte per input byte.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CobsDecoder {
    /// Data bytes still expected in the current block.
    remaining: u8,
    /// Code of the current block (0 before the first code byte).
    block_code: u8,
    /// Code of the block before the current one (0 if none).
    prev_code: u8,
}

impl Default for CobsDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl CobsDecoder {
    /// State at the start of a frame.
    pub const fn new() -> Self {
        Self {
            remaining: 0,
            block_code: 0,
            prev_code: 0,
        }
    }

    /// Feeds one non-zero encoded byte; returns the decoded byte it produces, if any (a data
    /// byte, or the zero implied by the previous block when a new code byte arrives).
    /// A zero `byte` is the caller's delimiter and must not be fed; it is treated as a code
    /// byte of 1 if it is (never panics).
    pub fn feed(&mut self, byte: u8) -> Option<u8> {
        if self.remaining == 0 {
            let implied_zero = self.block_code != 0 && self.block_code != 0xFF;
            self.prev_code = self.block_code;
            self.block_code = byte.max(1);
            self.remaining = self.block_code - 1;
            implied_zero.then_some(0)
        } else {
            self.remaining -= 1;
            Some(byte)
        }
    }

    /// Checks, at the delimiter, that the frame fed so far is complete and canonical.
    pub const fn finish(&self) -> Result<(), CobsError> {
        if self.block_code == 0 {
            Err(CobsError::Empty)
        } else if self.remaining != 0 {
            Err(CobsError::Truncated)
        } else if self.block_code == 1 && self.prev_code == 0xFF {
            Err(CobsError::NonCanonical)
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Byte vectors of length `0..max` where about 40 % of the bytes are drawn from `special`
    /// (cheap to generate, unlike a per-element `prop_oneof!`).
    pub(crate) fn biased_bytes(
        special: &'static [u8],
        max: usize,
    ) -> impl Strategy<Value = Vec<u8>> {
        proptest::collection::vec(any::<u16>(), 0..max).prop_map(move |v| {
            v.into_iter()
                .map(|w| {
                    let (sel, b) = ((w >> 8) as u8, w as u8);
                    if sel < 102 {
                        special[usize::from(sel) % special.len()]
                    } else {
                        b
                    }
                })
                .collect()
        })
    }

    fn enc(input: &[u8]) -> Vec<u8> {
        let mut out = vec![0u8; max_encoded_len(input.len())];
        let n = encode(input, &mut out).unwrap();
        out.truncate(n);
        out
    }

    fn dec(input: &[u8]) -> Result<Vec<u8>, CobsError> {
        let mut out = vec![0u8; input.len() + 1];
        let n = decode(input, &mut out)?;
        out.truncate(n);
        Ok(out)
    }

    #[test]
    fn wikipedia_examples() {
        let cases: &[(&[u8], &[u8])] = &[
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x00, 0x11, 0x00], &[0x01, 0x02, 0x11, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
            (&[], &[0x01]),
        ];
        for (raw, coded) in cases {
            assert_eq!(enc(raw), *coded, "encode {raw:02x?}");
            assert_eq!(dec(coded).unwrap(), *raw, "decode {coded:02x?}");
        }
        // 01 02 … FE (254 bytes) → FF 01 … FE, 00 01 … FE → 01 FF 01 … FE.
        let run: Vec<u8> = (1..=254).collect();
        let mut want = vec![0xFF];
        want.extend_from_slice(&run);
        assert_eq!(enc(&run), want);
        let mut with_zero = vec![0u8];
        with_zero.extend_from_slice(&run);
        let mut want2 = vec![0x01, 0xFF];
        want2.extend_from_slice(&run);
        assert_eq!(enc(&with_zero), want2);
        // 01 … FF (255 bytes) → FF 01 … FE 02 FF.
        let run255: Vec<u8> = (1..=255).collect();
        let mut want3 = vec![0xFF];
        want3.extend(1..=254u8);
        want3.extend_from_slice(&[0x02, 0xFF]);
        assert_eq!(enc(&run255), want3);
    }

    #[test]
    fn strict_decoding_errors() {
        assert_eq!(dec(&[]), Err(CobsError::Empty));
        assert_eq!(dec(&[0x03, 0x11]), Err(CobsError::Truncated));
        assert_eq!(dec(&[0x03, 0x00, 0x11]), Err(CobsError::ZeroByte));
        let mut non_canonical = vec![0xFF];
        non_canonical.extend(1..=254u8);
        non_canonical.push(0x01);
        assert_eq!(dec(&non_canonical), Err(CobsError::NonCanonical));
        let mut small = [0u8; 1];
        assert_eq!(
            decode(&[0x03, 1, 2], &mut small),
            Err(CobsError::OutputTooSmall)
        );
        assert_eq!(encode(&[1, 2], &mut small), Err(CobsError::OutputTooSmall));
    }

    proptest! {
        #![proptest_config(crate::tests::cases(3000))]

        #[test]
        fn round_trip_and_no_zero_in_encoding(
            data in biased_bytes(&[0, 0, 0, 0xFF], 800)
        ) {
            let e = enc(&data);
            prop_assert!(e.len() <= max_encoded_len(data.len()));
            prop_assert!(!e.contains(&0));
            prop_assert_eq!(dec(&e).unwrap(), data);
        }

        /// Decoding is injective: any accepted input is the canonical encoding of its output.
        #[test]
        fn accepted_inputs_are_canonical(
            data in biased_bytes(&[1, 0xFF, 2, 3, 4, 5, 6, 7], 600)
                .prop_map(|v| v.into_iter().map(|b| b.max(1)).collect::<Vec<u8>>())
        ) {
            if let Ok(raw) = dec(&data) {
                prop_assert_eq!(enc(&raw), data);
            }
        }

        /// The case that matters for line errors: a valid encoding with one byte changed (to
        /// any non-zero value) is either rejected or the canonical encoding of another payload.
        #[test]
        fn mutated_encodings_are_rejected_or_canonical(
            data in biased_bytes(&[0, 0, 0xFF], 400),
            at in any::<prop::sample::Index>(),
            value in 1u8..=255,
        ) {
            let mut e = enc(&data);
            let i = at.index(e.len());
            let changed = e[i] != value;
            e[i] = value;
            match dec(&e) {
                Ok(raw) => {
                    prop_assert_eq!(enc(&raw), e);
                    prop_assert!(!changed || raw != data);
                }
                Err(err) => prop_assert!(changed && err != CobsError::OutputTooSmall),
            }
        }

        #[test]
        fn arbitrary_input_never_panics(data in proptest::collection::vec(any::<u8>(), 0..600),
                                        cap in 0usize..700) {
            let mut out = vec![0u8; cap];
            let _ = decode(&data, &mut out);
            let _ = encode(&data, &mut out);
        }
    }
}
