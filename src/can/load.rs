//! Worst-case bus load: the time each frame takes on the wire with worst-case bit stuffing.
//!
//! Classic CAN follows Davis, Burns, Bril & Lukkien 2007 (docs/ARCHITECTURE.md, "Facts we rely
//! on"):
//! `C = g + 8s + 13 + ⌊(g + 8s − 1)/4⌋` bit times, g = 34 (11-bit ID) or 54 (29-bit ID), the
//! 13 covering CRC delimiter, ACK slot and delimiter, end of frame and the 3-bit intermission.
//! CAN FD (ISO) is split into the arbitration phase at the nominal rate and, with BRS, the data
//! phase (ESI, DLC, data, stuff count, CRC with its fixed stuff bits) at the data rate.

/// Worst-case bits of a classic frame with `len` data bytes (0-8).
pub fn classic_frame_bits(extended: bool, len: usize) -> u32 {
    let g: u32 = if extended { 54 } else { 34 };
    let s = len.min(8) as u32;
    g + 8 * s + 13 + (g + 8 * s - 1) / 4
}

/// Worst-case time of one frame in µs. `data_bitrate` matters only for FD frames with BRS.
pub fn frame_time_us(
    extended: bool,
    fd: bool,
    brs: bool,
    len: usize,
    nominal_bitrate: u32,
    data_bitrate: u32,
) -> f64 {
    let nominal = f64::from(nominal_bitrate.max(1));
    if !fd {
        return f64::from(classic_frame_bits(extended, len)) / nominal * 1e6;
    }
    let data_rate = if brs {
        f64::from(data_bitrate.max(1))
    } else {
        nominal
    };
    // SOF, ID, (SRR, IDE, ID ext,) RRS, IDE/FDF, res, BRS: stuffed dynamically.
    let arb: u32 = if extended { 36 } else { 17 };
    // ACK slot, ACK delimiter, EOF, intermission: no stuffing.
    let nominal_bits = arb + (arb - 1) / 4 + 12;
    let len = crate::can::frame::fd_len_for(len).unwrap_or(64) as u32;
    let ctrl_data = 1 + 4 + 8 * len; // ESI, DLC, data
    let crc: u32 = if len > 16 { 21 } else { 17 };
    // Stuff count (4 bits) and CRC carry a fixed stuff bit every 4 bits, one before the first.
    let fixed = (4 + crc).div_ceil(4);
    let data_bits = ctrl_data + (ctrl_data - 1) / 4 + 4 + crc + fixed + 1; // + CRC delimiter
    f64::from(nominal_bits) / nominal * 1e6 + f64::from(data_bits) / data_rate * 1e6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classic_frames_match_the_reference_table() {
        // Davis et al.'s worst case for 8-byte frames (docs/ARCHITECTURE.md, "Facts we rely on").
        assert_eq!(classic_frame_bits(false, 8), 135);
        assert_eq!(classic_frame_bits(true, 8), 160);
        assert!((frame_time_us(false, false, false, 8, 1_000_000, 0) - 135.0).abs() < 1e-9);
        assert!((frame_time_us(false, false, false, 8, 500_000, 0) - 270.0).abs() < 1e-9);
        assert!((frame_time_us(true, false, false, 8, 1_000_000, 0) - 160.0).abs() < 1e-9);
    }

    #[test]
    fn fd_frames_match_the_reference_table_within_its_tolerance() {
        // The CAN FD frame times of docs/ARCHITECTURE.md, "Facts we rely on" (a hand
        // derivation, ±3 %).
        for (nom, data, len, want_us) in [
            (500_000, 2_000_000, 64, 407.0),
            (1_000_000, 2_000_000, 64, 373.0),
            (1_000_000, 5_000_000, 64, 170.0),
            (1_000_000, 5_000_000, 8, 57.0),
        ] {
            let t = frame_time_us(false, true, true, len, nom, data);
            assert!(
                (t - want_us).abs() / want_us < 0.03,
                "{nom}/{data} {len} B: {t} µs vs {want_us}"
            );
        }
        // Without BRS an FD frame runs at the nominal rate throughout: slower.
        assert!(frame_time_us(false, true, false, 64, 1_000_000, 5_000_000) > 500.0);
    }
}
