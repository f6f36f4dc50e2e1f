//! CRC-8 SAE J1850, the checksum of the end-to-end protection, computed by the `crc` crate's
//! [`::crc::CRC_8_SAE_J1850`] (table-driven, the table built at compile time; no allocation).
//!
//! The polynomial is x⁸ + x⁴ + x³ + x² + 1 (0x1D), the register starts at 0xFF and the result is
//! inverted (XOR 0xFF); no bit reflection. This is the CRC of AUTOSAR's `Crc_CalculateCRC8`, whose
//! check value over the ASCII string `"123456789"` is 0x4B. Over a frame's 9 protected bytes plus
//! the CRC byte (80 bits) its Hamming distance is 3: every 1- and 2-bit error is detected, some
//! 3-bit errors are not (362 of the 82 160 patterns), and a random corruption slips through with
//! probability 1/256. The alive counter and the receive timeout catch what the CRC cannot: lost,
//! repeated and stale frames.
//!
//! The protected bytes of a frame are the data id, the two bytes of the message identifier
//! (little-endian), followed by payload bytes 0..=6; the CRC itself sits in byte 7. Including
//! the data id means a frame that arrives with the wrong identifier (or is decoded as the wrong
//! message) fails its CRC even when the payload is intact.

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

/// The end-to-end CRC of a frame: CRC-8 SAE J1850 over the data id `message_id` (low byte, then
/// high byte) followed by `payload`, which is the frame's bytes 0..=6.
pub fn e2e_crc(message_id: u16, payload: &[u8]) -> u8 {
    let mut digest = CRC8.digest();
    digest.update(&message_id.to_le_bytes());
    digest.update(payload);
    digest.finalize()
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
        fn equals_the_bitwise_reference_over_random_inputs(
            bytes in proptest::collection::vec(any::<u8>(), 0..64),
        ) {
            prop_assert_eq!(crc8_j1850(&bytes), reference(&bytes));
        }

        #[test]
        fn e2e_crc_equals_the_reference_over_id_then_payload(
            id in any::<u16>(),
            payload in proptest::array::uniform7(any::<u8>()),
        ) {
            let mut all = id.to_le_bytes().to_vec();
            all.extend_from_slice(&payload);
            prop_assert_eq!(e2e_crc(id, &payload), reference(&all));
        }
    }

    #[test]
    fn e2e_crc_covers_data_id_then_payload() {
        let payload = [1, 2, 3, 4, 5, 6, 7];
        let mut all = vec![0x01, 0x01];
        all.extend_from_slice(&payload);
        assert_eq!(e2e_crc(0x0101, &payload), crc8_j1850(&all));
        // The data id matters: same payload, another message.
        assert_ne!(e2e_crc(0x0100, &payload), e2e_crc(0x0101, &payload));
    }

    #[test]
    fn every_single_and_double_bit_flip_is_detected() {
        let payload = [0x7B, 0x00, 0xA0, 0x0F, 0x3C, 0xF6, 0x03];
        let good = e2e_crc(0x100, &payload);
        for i in 0..56 {
            for j in i..56 {
                let mut bad = payload;
                bad[i / 8] ^= 1 << (i % 8);
                if j != i {
                    bad[j / 8] ^= 1 << (j % 8);
                }
                assert_ne!(e2e_crc(0x100, &bad), good, "bits {i} and {j}");
            }
        }
    }
}
