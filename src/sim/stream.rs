//! The frame streams the robot sends: which message, which signal carries what, the rate,
//! the alive counter and the CRC byte, and the encoding of one frame (values clamped to what
//! each signal's bits carry, then the CRC-8 of [`crate::devices::e2e::frame_crc`]).

use crate::can::Frame;
use crate::dbc::{Database, EncodeValue, Message, Signal, ValueType};
use crate::devices::e2e::frame_crc;

use super::{SimError, SimStream, cfg_err};

#[derive(Clone, Debug)]
pub(super) enum Source {
    Encoder {
        j: usize,
        counts: usize,
        rad_per_count: f64,
        offset: i64,
        bits: u32,
        gray: bool,
    },
    Torque {
        j: usize,
        torque: usize,
        bias: f64,
    },
    Status {
        j: usize,
        state: usize,
        fault: usize,
        pos: usize,
        vel: usize,
        cur: usize,
        temp: Option<usize>,
    },
    Accel([usize; 3]),
    Gyro([usize; 3]),
    Mag([usize; 3]),
    FtForce([usize; 3]),
    FtTorque([usize; 3]),
    EStop {
        pressed: usize,
        inv: Option<usize>,
    },
    Distance {
        dist: usize,
        speed: Option<usize>,
        valid: Option<usize>,
    },
    Heartbeat {
        state: usize,
    },
}

#[derive(Clone, Debug)]
pub(super) struct Stream {
    pub(super) id: SimStream,
    pub(super) src: Source,
    pub(super) msg: Message,
    pub(super) period_ns: u64,
    pub(super) next_ns: u64,
    /// Alive counter: signal index and modulus.
    pub(super) alive: Option<(usize, u64)>,
    pub(super) alive_val: u64,
    pub(super) crc_byte: Option<usize>,
    /// Physical value per signal of the message.
    pub(super) vals: Vec<f64>,
    /// The signals that carry measurements (frozen, NaN-ed, put out of range by faults).
    pub(super) data: Vec<usize>,
    pub(super) frozen: Option<Vec<f64>>,
}

pub(super) fn msg<'a>(db: &'a Database, key: &str, name: &str) -> Result<&'a Message, SimError> {
    db.message_by_name(name)
        .ok_or_else(|| cfg_err(key, format!("no message '{name}' in the DBC")))
}

pub(super) fn sig(m: &Message, key: &str, name: &str) -> Result<usize, SimError> {
    m.signal_index(name)
        .ok_or_else(|| cfg_err(key, format!("message {} has no signal '{name}'", m.name)))
}

pub(super) fn opt_sig(
    m: &Message,
    key: &str,
    name: Option<&String>,
) -> Result<Option<usize>, SimError> {
    name.map(|n| sig(m, key, n)).transpose()
}

/// `x` as a usable bound: NaN becomes `nan_as`, ±infinity the largest finite value.
fn finite(x: f64, nan_as: f64) -> f64 {
    if x.is_nan() {
        nan_as
    } else {
        x.clamp(f64::MIN, f64::MAX)
    }
}

/// The physical range the signal's bit width can carry: finite, with `lo <= hi`, whatever the
/// signal's factor and offset (the loader refuses non-finite ones; a huge factor still
/// overflows a 64-bit width).
pub(super) fn width_bounds(s: &Signal) -> (f64, f64) {
    let n = s.len.min(64) as i32;
    let (lo, hi) = match s.value_type {
        ValueType::Signed => (-(2f64.powi(n - 1)), 2f64.powi(n - 1) - 1.0),
        ValueType::Unsigned => (0.0, 2f64.powi(n) - 1.0),
        ValueType::Float32 => (f64::from(f32::MIN), f64::from(f32::MAX)),
        ValueType::Float64 => (f64::MIN, f64::MAX),
    };
    let (a, b) = (lo * s.factor + s.offset, hi * s.factor + s.offset);
    let (a, b) = (finite(a, f64::MIN), finite(b, f64::MAX));
    if a <= b { (a, b) } else { (b, a) }
}

/// The signal's DBC `[min|max]` within what its width carries: finite, with `lo <= hi`, so
/// that clamping to it never panics. A range that is not finite, inverted or outside the
/// width gives the width's range.
pub(super) fn dbc_bounds(s: &Signal) -> (f64, f64) {
    let (lo, hi) = width_bounds(s);
    let (a, b) = (s.min.unwrap_or(lo).max(lo), s.max.unwrap_or(hi).min(hi));
    if a.is_finite() && b.is_finite() && a <= b {
        (a, b)
    } else {
        (lo, hi)
    }
}

/// The "NaN" of an integer signal: the most negative raw value if signed, all ones if not.
pub(super) fn invalid_value(s: &Signal) -> f64 {
    let n = s.len.min(64) as i32;
    match s.value_type {
        ValueType::Signed => -(2f64.powi(n - 1)) * s.factor + s.offset,
        ValueType::Unsigned => (2f64.powi(n) - 1.0) * s.factor + s.offset,
        _ => f64::NAN,
    }
}

/// A value beyond the signal's DBC range (10 % of the span above the maximum).
pub(super) fn beyond_range(s: &Signal) -> f64 {
    let (wlo, whi) = width_bounds(s);
    let (lo, hi) = (s.min.unwrap_or(wlo), s.max.unwrap_or(whi));
    hi + 0.1 * (hi - lo).abs().max(s.factor.abs())
}

pub(super) fn period_ns(rate_hz: Option<f64>, m: &Message, key: &str) -> Result<u64, SimError> {
    let hz = match (rate_hz, m.cycle_time_ms) {
        (Some(r), _) => r,
        (None, Some(ms)) => 1000.0 / f64::from(ms),
        (None, None) => {
            return Err(cfg_err(
                key,
                format!(
                    "message {} has no GenMsgCycleTime in the DBC; give rate_hz",
                    m.name
                ),
            ));
        }
    };
    if !(hz.is_finite() && hz > 0.0 && hz <= 100_000.0) {
        return Err(cfg_err(key, format!("rate {hz} Hz is not in (0, 100000]")));
    }
    Ok((1e9 / hz).round() as u64)
}

pub(super) fn crc_byte(
    m: &Message,
    key: &str,
    name: Option<&String>,
) -> Result<Option<usize>, SimError> {
    let Some(i) = opt_sig(m, key, name)? else {
        return Ok(None);
    };
    let s = &m.signals()[i];
    let lsb_in_byte = match s.byte_order {
        crate::dbc::ByteOrder::LittleEndian => 0,
        crate::dbc::ByteOrder::BigEndian => 7,
    };
    let aligned = s.len == 8 && s.start_bit % 8 == lsb_in_byte;
    if !aligned || (s.start_bit / 8) as usize >= m.frame_len {
        return Err(cfg_err(
            key,
            format!("CRC signal {} must be one whole byte", s.name),
        ));
    }
    Ok(Some((s.start_bit / 8) as usize))
}

pub(super) fn alive_of(
    m: &Message,
    key: &str,
    name: Option<&String>,
) -> Result<Option<(usize, u64)>, SimError> {
    Ok(opt_sig(m, key, name)?.map(|i| {
        let len = m.signals()[i].len.min(32);
        (i, 1u64 << len)
    }))
}

impl Stream {
    pub(super) fn new(
        id: SimStream,
        src: Source,
        msg: &Message,
        period_ns: u64,
        alive: Option<(usize, u64)>,
        crc_byte: Option<usize>,
        data: Vec<usize>,
    ) -> Self {
        Stream {
            id,
            src,
            vals: vec![0.0; msg.signals().len()],
            msg: msg.clone(),
            period_ns: period_ns.max(1),
            next_ns: 0,
            alive,
            alive_val: 0,
            crc_byte,
            data,
            frozen: None,
        }
    }

    /// Encodes the values (clamped to what each signal's width carries) and sets the CRC.
    pub(super) fn build(&self, bad_crc: bool) -> Option<Frame> {
        let sigs = self.msg.signals();
        let enc = self
            .msg
            .encode(self.vals.iter().zip(sigs).enumerate().map(|(i, (&v, s))| {
                let (lo, hi) = width_bounds(s);
                let v = if v.is_nan() { 0.0 } else { v.clamp(lo, hi) };
                (i, EncodeValue::Physical(v))
            }))
            .ok()?;
        let mut frame = enc.to_frame().ok()?;
        if let Some(b) = self.crc_byte {
            let c = frame_crc(self.msg.id.raw(), frame.data(), b) ^ if bad_crc { 0x5A } else { 0 };
            if let Some(x) = frame.data_mut().get_mut(b) {
                *x = c;
            }
        }
        Some(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// robot.dbc's Pos_J1 (16-bit unsigned, factor 3.8e-4, offset -12.5, [-12.5|12.5]).
    fn pos_j1() -> Signal {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("dbc/robot.dbc");
        let db = Database::load(&[path], &Default::default()).expect("robot.dbc");
        db.message_by_name("DriveStatus_J1")
            .and_then(|m| m.signal("Pos_J1"))
            .expect("Pos_J1")
            .clone()
    }

    #[test]
    fn bounds_are_finite_and_ordered_whatever_the_factor() {
        // The report's #9: a factor of 1e309 (inf) made `dbc_bounds` return (inf, NaN) and
        // the sensor's clamp panicked. The loader refuses such a factor now; the bounds are
        // safe anyway.
        let base = pos_j1();
        let (lo, hi) = dbc_bounds(&base);
        assert_eq!((lo, hi), (-12.5, 12.5));
        for (factor, offset) in [
            (f64::INFINITY, -12.5),
            (f64::NEG_INFINITY, -12.5),
            (f64::NAN, 0.0),
            (0.0, f64::INFINITY),
            (1.0, f64::NAN),
            (1e308, 1e308),
        ] {
            let mut s = base.clone();
            s.factor = factor;
            s.offset = offset;
            for (lo, hi) in [width_bounds(&s), dbc_bounds(&s)] {
                assert!(
                    lo.is_finite() && hi.is_finite() && lo <= hi,
                    "{factor} {offset}: {lo} {hi}"
                );
                assert!(1.0f64.clamp(lo, hi).is_finite());
            }
        }
        let mut s = base.clone();
        (s.min, s.max) = (Some(f64::NAN), Some(f64::INFINITY));
        let (lo, hi) = dbc_bounds(&s);
        assert!(lo.is_finite() && hi.is_finite() && lo <= hi, "{lo} {hi}");
        (s.min, s.max) = (Some(100.0), Some(0.0));
        assert_eq!(dbc_bounds(&s), width_bounds(&s));
    }
}
