//! The per-frame checks 2 to 5 of the [module docs](crate::devices), in their order: length,
//! CRC, alive counter, physical values. They run on every frame and do not allocate.

use super::{StreamState, staleness};
use crate::can::Frame;
use crate::dbc::Decoded;
use crate::devices::FaultKind;
use crate::devices::e2e::frame_crc;
use crate::devices::resolve::StreamSpec;

/// Checks 2 and 3: the length, the CRC; then the frame is decoded into `decoded` (a length the
/// message cannot decode is a wrong length too).
pub(super) fn check_payload(
    spec: &StreamSpec,
    frame: &Frame,
    decoded: &mut Decoded,
) -> Result<(), FaultKind> {
    let data = frame.data();
    let msg = &spec.msg;
    let wrong_length = FaultKind::WrongLength {
        expected: u8::try_from(msg.frame_len).unwrap_or(u8::MAX),
        got: u8::try_from(data.len()).unwrap_or(u8::MAX),
    };
    if data.len() != msg.len && data.len() != msg.frame_len {
        return Err(wrong_length);
    }
    if let Some(c) = spec.crc {
        let got = data.get(c.byte).copied();
        if got != Some(frame_crc(msg.id.raw(), data, c.byte)) {
            return Err(FaultKind::Corrupted);
        }
    }
    if msg.decode(data, decoded).is_err() {
        return Err(wrong_length);
    }
    Ok(())
}

/// Check 4: the alive counter. The reference follows OK and Skipped frames only.
pub(super) fn check_alive(
    spec: &StreamSpec,
    st: &mut StreamState,
    d: &Decoded,
    now_ns: u64,
) -> Result<(), FaultKind> {
    let mut new_alive = st.last_alive;
    if let Some(a) = spec.alive {
        let raw = d.get(a.index).map_or(0, |v| v.raw) & a.mask();
        if let Some(prev) = st.last_alive {
            let delta = raw.wrapping_sub(prev) & a.mask();
            let half = 1u64 << a.bits.saturating_sub(1).min(63);
            match delta {
                0 => return Err(FaultKind::Repeated),
                1 => {}
                _ => {
                    let gap = staleness(spec, st, now_ns).is_some();
                    if delta <= half || gap {
                        st.last_alive = Some(raw);
                        return Err(FaultKind::Skipped);
                    }
                    return Err(FaultKind::Reordered);
                }
            }
        }
        new_alive = Some(raw);
    }
    // The sequence is good from here on: the reference follows this frame even if its
    // values are refused below.
    st.last_alive = new_alive;
    Ok(())
}

/// Check 5, first part: every used signal is present, finite and inside its DBC range.
pub(super) fn check_values(spec: &StreamSpec, d: &Decoded) -> Result<(), FaultKind> {
    for &s in &spec.used {
        match d.get(s) {
            Some(v) if v.present && !v.out_of_range && v.value.as_f64().is_finite() => {}
            _ => return Err(FaultKind::OutOfRange { signal: s }),
        }
    }
    Ok(())
}
