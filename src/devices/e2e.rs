//! End-to-end protection of a frame: CRC-8 and alive counter (AUTOSAR E2E profile 1 style;
//! docs/ARCHITECTURE.md, "Facts we rely on").
//!
//! The CRC is CRC-8 SAE J1850 (polynomial 0x1D, initial value 0xFF, final XOR 0xFF) over a
//! one-byte data ID (the low byte of the CAN ID, so a frame copied onto another ID fails)
//! followed by every payload byte except the CRC's own byte. The sender (the simulated robot)
//! and the receiver (the device layer) both use [`frame_crc`].

/// CRC-8 SAE J1850 of `bytes`, starting from `init` (0xFF for a fresh CRC), without final XOR.
pub fn crc8_j1850_update(mut crc: u8, bytes: &[u8]) -> u8 {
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
    crc
}

/// CRC-8 SAE J1850 (init 0xFF, final XOR 0xFF).
pub fn crc8_j1850(bytes: &[u8]) -> u8 {
    crc8_j1850_update(0xFF, bytes) ^ 0xFF
}

/// The CRC of a frame: over the data ID `id & 0xFF`, then `payload` without byte `crc_byte`.
pub fn frame_crc(can_id: u32, payload: &[u8], crc_byte: usize) -> u8 {
    let mut crc = crc8_j1850_update(0xFF, &[(can_id & 0xFF) as u8]);
    for (i, b) in payload.iter().enumerate() {
        if i != crc_byte {
            crc = crc8_j1850_update(crc, std::slice::from_ref(b));
        }
    }
    crc ^ 0xFF
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn j1850_check_values() {
        // The catalogue check value of CRC-8/SAE-J1850 for "123456789" is 0x4B.
        assert_eq!(crc8_j1850(b"123456789"), 0x4B);
        assert_eq!(crc8_j1850(&[]), 0x00);
    }

    #[test]
    fn agrees_with_the_independent_python_generator() {
        // dbc/gen_sample_log.py computes the same CRC in Python; these are frames of
        // dbc/robot-sample.log: Encoder_J1 at rest, and the first EStop frame.
        assert_eq!(frame_crc(0x201, &[0; 8], 7), 0xB6);
        assert_eq!(frame_crc(0x005, &[0x02, 0, 0, 0, 0, 0, 0, 0], 7), 0x6D);
    }

    #[test]
    fn the_data_id_and_every_other_byte_count() {
        let p = [1, 2, 3, 4, 5, 6, 7, 0];
        let c = frame_crc(0x201, &p, 7);
        assert_ne!(c, frame_crc(0x202, &p, 7), "another ID gives another CRC");
        let mut q = p;
        q[7] = 0xAA;
        assert_eq!(
            c,
            frame_crc(0x201, &q, 7),
            "the CRC byte itself is left out"
        );
        q[3] ^= 1;
        assert_ne!(c, frame_crc(0x201, &q, 7));
    }
}
