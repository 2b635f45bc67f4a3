//! CRC-32/ISO-HDLC (the CRC of Ethernet, zlib, PNG), the integrity check of every frame.
//!
//! Parameters (in the notation of the Rocksoft model / the CRC catalogue):
//!
//! | parameter | value |
//! |---|---|
//! | width | 32 |
//! | poly | `0x04C1_1DB7` (normal form; `0xEDB8_8320` reflected, as used here) |
//! | init | `0xFFFF_FFFF` |
//! | refin / refout | true / true (least significant bit first) |
//! | xorout | `0xFFFF_FFFF` |
//! | check (`"123456789"`) | `0xCBF4_3926` |
//! | residue | `0xDEBB_20E3` |
//!
//! Implementation: one 256-entry `u32` table built at compile time by a `const fn` (1 KiB of
//! flash, about six instructions per byte on a Cortex-M4), and a bit-at-a-time reference used
//! by the tests as an independent oracle.
//!
//! Error detection (Koopman, "32-bit cyclic redundancy codes for Internet applications", 2002):
//! Hamming distance 6 for data words up to 268 bits and 5 up to 2974 bits. The data word of this
//! protocol is at most [`MAX_PAYLOAD`](super::MAX_PAYLOAD) − 4 = 132 bytes (1056 bits), so every
//! error of up to 4 bits and, as for any degree-32 CRC, every burst of up to 32 bits inside a
//! payload is detected; any other error pattern passes with probability about 2⁻³².

/// The reflected generator polynomial (`0x04C1_1DB7` bit-reversed).
pub const CRC32_POLY_REFLECTED: u32 = 0xEDB8_8320;
/// Initial register value.
pub const CRC32_INIT: u32 = 0xFFFF_FFFF;
/// Value XORed into the register at the end.
pub const CRC32_XOROUT: u32 = 0xFFFF_FFFF;
/// CRC of the nine ASCII bytes `"123456789"` (the catalogue's check value).
pub const CRC32_CHECK: u32 = 0xCBF4_3926;
/// Number of CRC bytes at the end of every payload (stored little-endian).
pub const CRC_LEN: usize = 4;

const TABLE: [u32; 256] = make_table();

const fn make_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ CRC32_POLY_REFLECTED
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

/// Incremental CRC-32/ISO-HDLC: `new`, any number of `update`s, then `finish`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Crc32 {
    register: u32,
}

impl Default for Crc32 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc32 {
    /// A fresh computation (register = [`CRC32_INIT`]).
    pub const fn new() -> Self {
        Self {
            register: CRC32_INIT,
        }
    }

    /// Feeds `bytes` (table-driven, one lookup per byte).
    pub fn update(&mut self, bytes: &[u8]) {
        let mut c = self.register;
        for &b in bytes {
            c = TABLE[((c ^ u32::from(b)) & 0xFF) as usize] ^ (c >> 8);
        }
        self.register = c;
    }

    /// The CRC of everything fed so far (register XOR [`CRC32_XOROUT`]).
    pub const fn finish(&self) -> u32 {
        self.register ^ CRC32_XOROUT
    }
}

/// CRC-32/ISO-HDLC of `bytes` in one call.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = Crc32::new();
    crc.update(bytes);
    crc.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Bit-at-a-time reference, written from the parameters alone (independent of the table).
    fn crc32_bitwise(bytes: &[u8]) -> u32 {
        let mut c = CRC32_INIT;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                let lsb = c & 1;
                c >>= 1;
                if lsb != 0 {
                    c ^= CRC32_POLY_REFLECTED;
                }
            }
        }
        c ^ CRC32_XOROUT
    }

    #[test]
    fn check_value_of_the_catalogue() {
        assert_eq!(crc32(b"123456789"), CRC32_CHECK);
        assert_eq!(crc32_bitwise(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
        // zlib's crc32(b"The quick brown fox jumps over the lazy dog").
        assert_eq!(
            crc32(b"The quick brown fox jumps over the lazy dog"),
            0x414F_A339
        );
    }

    #[test]
    fn residue_of_a_message_followed_by_its_crc() {
        let mut m = [0u8; 13];
        m[..9].copy_from_slice(b"123456789");
        m[9..].copy_from_slice(&crc32(b"123456789").to_le_bytes());
        // Register before the final XOR equals the catalogue's residue.
        assert_eq!(crc32(&m) ^ CRC32_XOROUT, 0xDEBB_20E3);
    }

    #[test]
    fn every_single_and_double_bit_error_is_detected_in_a_pose_sized_payload() {
        let data: [u8; 31] = core::array::from_fn(|i| (i as u8).wrapping_mul(37) ^ 0x5A);
        let good = crc32(&data);
        let bits = data.len() * 8;
        for i in 0..bits {
            let mut d = data;
            d[i / 8] ^= 1 << (i % 8);
            assert_ne!(crc32(&d), good, "bit {i}");
            for j in (i + 1)..bits {
                let mut e = d;
                e[j / 8] ^= 1 << (j % 8);
                assert_ne!(crc32(&e), good, "bits {i}, {j}");
            }
        }
    }

    proptest! {
        #![proptest_config(crate::tests::cases(2000))]

        #[test]
        fn table_matches_bitwise_reference(data in proptest::collection::vec(any::<u8>(), 0..300)) {
            prop_assert_eq!(crc32(&data), crc32_bitwise(&data));
        }

        #[test]
        fn incremental_equals_one_shot(data in proptest::collection::vec(any::<u8>(), 0..300),
                                       split in any::<prop::sample::Index>()) {
            let at = split.index(data.len() + 1);
            let mut c = Crc32::new();
            c.update(&data[..at]);
            c.update(&data[at..]);
            prop_assert_eq!(c.finish(), crc32(&data));
        }

        /// Any burst of length ≤ 32 bits (first and last bit of the burst flipped, anything
        /// between) anywhere in a ≤ 128-byte payload changes the CRC.
        #[test]
        fn bursts_up_to_32_bits_are_detected(
            data in proptest::collection::vec(any::<u8>(), 5..=128),
            start in any::<prop::sample::Index>(),
            len in 1usize..=32,
            inner in any::<u32>(),
        ) {
            let bits = data.len() * 8;
            let len = len.min(bits);
            let start = start.index(bits - len + 1);
            let mut pattern = if len == 1 { 1u64 } else {
                1u64 | (1u64 << (len - 1)) | ((u64::from(inner) << 1) & ((1u64 << (len - 1)) - 1))
            };
            let mut d = data.clone();
            let mut bit = start;
            while pattern != 0 {
                if pattern & 1 != 0 {
                    d[bit / 8] ^= 1 << (bit % 8);
                }
                pattern >>= 1;
                bit += 1;
            }
            prop_assert_ne!(crc32(&d), crc32(&data));
        }
    }
}
