//! CRC-8 SAE J1850, the checksum of the end-to-end protection.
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

/// Generator polynomial of CRC-8 SAE J1850 (x⁸ + x⁴ + x³ + x² + 1, the x⁸ term implied).
pub const POLY: u8 = 0x1D;
/// Initial register value.
pub const INIT: u8 = 0xFF;
/// Value XORed onto the register at the end.
pub const XOR_OUT: u8 = 0xFF;

/// Byte-wise lookup table, built at compile time.
const TABLE: [u8; 256] = build_table();

const fn build_table() -> [u8; 256] {
    let mut table = [0u8; 256];
    let mut byte = 0;
    while byte < 256 {
        let mut crc = byte as u8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ POLY
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[byte] = crc;
        byte += 1;
    }
    table
}

/// Feeds `bytes` into a running CRC register (no initial value, no final XOR applied here).
fn update(mut crc: u8, bytes: &[u8]) -> u8 {
    for &b in bytes {
        crc = TABLE[usize::from(crc ^ b)];
    }
    crc
}

/// CRC-8 SAE J1850 of `bytes` (init 0xFF, final XOR 0xFF).
pub fn crc8_j1850(bytes: &[u8]) -> u8 {
    update(INIT, bytes) ^ XOR_OUT
}

/// The end-to-end CRC of a frame: CRC-8 SAE J1850 over the data id `message_id` (low byte, then
/// high byte) followed by `payload`, which is the frame's bytes 0..=6.
pub fn e2e_crc(message_id: u16, payload: &[u8]) -> u8 {
    let crc = update(INIT, &message_id.to_le_bytes());
    update(crc, payload) ^ XOR_OUT
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bit-at-a-time reference, straight from the definition.
    fn reference(bytes: &[u8]) -> u8 {
        let mut crc = INIT;
        for &b in bytes {
            crc ^= b;
            for _ in 0..8 {
                crc = if crc & 0x80 != 0 {
                    (crc << 1) ^ POLY
                } else {
                    crc << 1
                };
            }
        }
        crc ^ XOR_OUT
    }

    #[test]
    fn check_value_of_123456789_is_0x4b() {
        assert_eq!(crc8_j1850(b"123456789"), 0x4B);
    }

    #[test]
    fn table_matches_bitwise_reference() {
        for len in 0..=9 {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 37 + 11) as u8).collect();
            assert_eq!(crc8_j1850(&bytes), reference(&bytes), "len {len}");
        }
        assert_eq!(crc8_j1850(&[]), INIT ^ XOR_OUT);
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
