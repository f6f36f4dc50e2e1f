//! CRC-8 SAE J1850, the checksum of the end-to-end protection, computed by the `crc` crate's
//! [`::crc::CRC_8_SAE_J1850`] (table-driven, the table built at compile time; no allocation).
//!
//! The polynomial is x⁸ + x⁴ + x³ + x² + 1 (0x1D), the register starts at 0xFF and the result is
//! inverted (XOR 0xFF); no bit reflection. This is the CRC of AUTOSAR's `Crc_CalculateCRC8`, whose
//! check value over the ASCII string `"123456789"` is 0x4B.
//!
//! The end-to-end CRC of a frame ([`crate::e2e::frame_crc`]) runs over a 6-byte data id that is
//! never sent (the message identifier and the run identity) followed by payload bytes 0..=6,
//! and sits in byte 7. An error on the wire can only hit the 64 bits sent (bytes 0..=7): over
//! those the Hamming distance is 3. Every 1- and 2-bit error is detected, 198 of the 41 664
//! 3-bit patterns are not, and a random corruption slips through with probability 1/256
//! (the 1-, 2- and 3-bit figures are counted by a test below). The alive counter and the receive timeout catch what the CRC
//! cannot: lost, repeated and stale frames.

use ::crc::{Algorithm, Crc, CRC_8_SAE_J1850};

/// The algorithm's parameters, as the `crc` crate catalogues them.
const ALGORITHM: &Algorithm<u8> = &CRC_8_SAE_J1850;

/// Generator polynomial of CRC-8 SAE J1850 (x⁸ + x⁴ + x³ + x² + 1, the x⁸ term implied).
pub const POLY: u8 = ALGORITHM.poly;
/// Initial register value.
pub const INIT: u8 = ALGORITHM.init;
/// Value XORed onto the register at the end.
pub const XOR_OUT: u8 = ALGORITHM.xorout;

// The catalogue entry is the CRC described above: checked at compile time.
const _: () = assert!(
    ALGORITHM.width == 8
        && POLY == 0x1D
        && INIT == 0xFF
        && XOR_OUT == 0xFF
        && !ALGORITHM.refin
        && !ALGORITHM.refout
        && ALGORITHM.check == 0x4B
);

/// The CRC engine with its byte-wise lookup table, built at compile time.
static CRC8: Crc<u8> = Crc::<u8>::new(ALGORITHM);

/// CRC-8 SAE J1850 of `bytes` (init 0xFF, final XOR 0xFF).
pub fn crc8_j1850(bytes: &[u8]) -> u8 {
    CRC8.checksum(bytes)
}

/// The CRC register after `bytes` (before the final XOR): what [`crc8_j1850_resumed`] resumes
/// from, so that a prefix common to many inputs is run through once.
pub fn crc8_register_after(bytes: &[u8]) -> u8 {
    crc8_j1850(bytes) ^ XOR_OUT
}

/// CRC-8 SAE J1850 of a prefix followed by `bytes`, given the register after the prefix
/// ([`crc8_register_after`]): `crc8_j1850_resumed(crc8_register_after(a), b)` is the CRC of
/// `a ‖ b`.
#[inline]
pub fn crc8_j1850_resumed(register: u8, bytes: &[u8]) -> u8 {
    let mut d = CRC8.digest_with_initial(register);
    d.update(bytes);
    d.finalize()
}

/// A running CRC-8 SAE J1850 over bytes fed in pieces.
pub fn crc8_digest() -> ::crc::Digest<'static, u8> {
    CRC8.digest()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Bit-at-a-time reference, straight from the definition (its constants written out, not
    /// taken from the crate).
    fn reference(bytes: &[u8]) -> u8 {
        let mut crc = 0xFFu8;
        for &b in bytes {
            crc ^= b;
            for _ in 0..8 {
                crc = if crc & 0x80 != 0 {
                    (crc << 1) ^ 0x1D
                } else {
                    crc << 1
                };
            }
        }
        crc ^ 0xFF
    }

    #[test]
    fn check_value_of_123456789_is_0x4b() {
        assert_eq!(crc8_j1850(b"123456789"), 0x4B);
        assert_eq!(reference(b"123456789"), 0x4B);
        assert_eq!((POLY, INIT, XOR_OUT), (0x1D, 0xFF, 0xFF));
    }

    #[test]
    fn table_matches_bitwise_reference() {
        for len in 0..=9 {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 37 + 11) as u8).collect();
            assert_eq!(crc8_j1850(&bytes), reference(&bytes), "len {len}");
        }
        assert_eq!(crc8_j1850(&[]), INIT ^ XOR_OUT);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn resuming_after_a_prefix_is_the_crc_of_the_whole(
            a in proptest::collection::vec(any::<u8>(), 0..16),
            b in proptest::collection::vec(any::<u8>(), 0..16),
        ) {
            let whole: Vec<u8> = a.iter().chain(&b).copied().collect();
            prop_assert_eq!(crc8_j1850_resumed(crc8_register_after(&a), &b), reference(&whole));
        }

        #[test]
        fn equals_the_bitwise_reference_over_random_inputs(
            bytes in proptest::collection::vec(any::<u8>(), 0..64),
        ) {
            prop_assert_eq!(crc8_j1850(&bytes), reference(&bytes));
        }
    }

    /// The frame's CRC as the E2E layer computes it (message 0x100, run identity 42), checked
    /// against this module's CRC over the data id and payload written out.
    fn frame_crc(payload: &[u8; 7]) -> u8 {
        let mut data = [0u8; 8];
        data[..7].copy_from_slice(payload);
        let crc = crate::e2e::frame_crc(0x100, 42, &crate::Frame::new(0x100, data));
        let mut all = vec![0x00, 0x01, 42, 0, 0, 0];
        all.extend_from_slice(payload);
        assert_eq!(crc, crc8_j1850(&all));
        crc
    }

    /// Every pattern of `weight` flipped bits among the 64 a frame sends (payload bytes 0..=6
    /// and the CRC byte), and how many of them the CRC misses.
    fn undetected(weight: usize) -> (usize, usize) {
        let payload = [0x7B, 0x00, 0xA0, 0x0F, 0x3C, 0xF6, 0x03];
        let mut sent = [0u8; 8];
        sent[..7].copy_from_slice(&payload);
        sent[7] = frame_crc(&payload);
        let (mut total, mut missed) = (0, 0);
        let mut bits = vec![0usize; weight];
        fn next(bits: &mut [usize], n: usize) -> bool {
            // The next combination in lexicographic order.
            let k = bits.len();
            for i in (0..k).rev() {
                if bits[i] < n - k + i {
                    bits[i] += 1;
                    for j in i + 1..k {
                        bits[j] = bits[j - 1] + 1;
                    }
                    return true;
                }
            }
            false
        }
        for (i, b) in bits.iter_mut().enumerate() {
            *b = i;
        }
        loop {
            let mut bad = sent;
            for &b in &bits {
                bad[b / 8] ^= 1 << (b % 8);
            }
            let p: [u8; 7] = bad[..7].try_into().unwrap();
            total += 1;
            missed += usize::from(frame_crc(&p) == bad[7]);
            if !next(&mut bits, 64) {
                return (total, missed);
            }
        }
    }

    /// The figures of the module's documentation: Hamming distance 3 over the 64 bits sent.
    #[test]
    fn every_single_and_double_bit_flip_is_detected_and_198_triple_flips_are_not() {
        assert_eq!(undetected(1), (64, 0));
        assert_eq!(undetected(2), (2016, 0));
        assert_eq!(undetected(3), (41_664, 198));
    }
}
