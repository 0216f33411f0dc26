//! Encoding: what a value to encode can be ([`SignalRef`], [`EncodeValue`]), physical values
//! to raw bits, and [`Message::encode`] into an [`Encoded`] payload.

use crate::can::{CanId, Frame, FrameError};

use super::codec::{PADDED_LEN, Word};
use super::error::EncodeError;
use super::message::{Conversion, Message, Signal, Value, ValueType};

/// Which signal a value is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SignalRef<'a> {
    Index(usize),
    Name(&'a str),
}

impl From<usize> for SignalRef<'_> {
    fn from(i: usize) -> Self {
        SignalRef::Index(i)
    }
}

impl<'a> From<&'a str> for SignalRef<'a> {
    fn from(s: &'a str) -> Self {
        SignalRef::Name(s)
    }
}

/// A value to encode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EncodeValue<'a> {
    /// A physical value.
    Physical(f64),
    /// An exact integer physical value (for 64-bit signals beyond f64 precision).
    Int(i64),
    /// The name of a choice of the signal's value table.
    Choice(&'a str),
}

impl From<f64> for EncodeValue<'_> {
    fn from(v: f64) -> Self {
        EncodeValue::Physical(v)
    }
}

impl From<i64> for EncodeValue<'_> {
    fn from(v: i64) -> Self {
        EncodeValue::Int(v)
    }
}

impl<'a> From<&'a str> for EncodeValue<'a> {
    fn from(s: &'a str) -> Self {
        EncodeValue::Choice(s)
    }
}

impl From<Value> for EncodeValue<'_> {
    fn from(v: Value) -> Self {
        match v {
            Value::Int(i) => EncodeValue::Int(i),
            Value::Float(f) => EncodeValue::Physical(f),
        }
    }
}

/// An encoded payload, ready to become a [`Frame`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Encoded {
    pub id: CanId,
    /// Payload length (the message's DBC length rounded up to a valid FD length if needed).
    pub len: usize,
    /// Whether the message is sent as a CAN FD frame.
    pub fd: bool,
    /// The payload; bytes past `len` are zero.
    pub bytes: [u8; 64],
}

impl Encoded {
    /// The payload.
    pub fn data(&self) -> &[u8] {
        &self.bytes[..self.len]
    }

    /// The frame (FD frames with bit rate switch set).
    pub fn to_frame(&self) -> Result<Frame, FrameError> {
        if self.fd {
            Frame::new_fd(self.id, self.data(), true, false)
        } else {
            Frame::new(self.id, self.data())
        }
    }
}

impl Signal {
    /// The smallest and largest raw integer the bit width holds.
    fn raw_bounds(&self) -> (i128, i128) {
        let n = self.len;
        match self.value_type {
            ValueType::Signed => (-(1i128 << (n - 1)), (1i128 << (n - 1)) - 1),
            _ => (0, (1i128 << n) - 1),
        }
    }

    /// The physical range the bit width allows (for error messages).
    fn physical_bounds(&self) -> (f64, f64) {
        let (lo, hi) = match self.value_type {
            ValueType::Float32 => (f64::from(f32::MIN), f64::from(f32::MAX)),
            ValueType::Float64 => (f64::MIN, f64::MAX),
            _ => {
                let (a, b) = self.raw_bounds();
                (a as f64, b as f64)
            }
        };
        let (f, o) = self.factor_offset();
        let (a, b) = (lo * f + o, hi * f + o);
        if a <= b { (a, b) } else { (b, a) }
    }

    fn factor_offset(&self) -> (f64, f64) {
        match self.conv {
            Conversion::Identity => (1.0, 0.0),
            Conversion::Int { factor, offset } => (factor as f64, offset as f64),
            Conversion::Linear { factor, offset } => (factor, offset),
        }
    }

    /// Raw bits for a physical value, or why there are none.
    fn physical_to_raw(&self, input: &EncodeValue<'_>) -> Result<u64, EncodeError> {
        match *input {
            EncodeValue::Choice(name) => self.choice_to_raw(name),
            EncodeValue::Int(v) => self.int_to_raw(v),
            EncodeValue::Physical(v) => self.float_to_raw(v),
        }
    }

    /// Raw bits for the choice called `name` of the value table.
    fn choice_to_raw(&self, name: &str) -> Result<u64, EncodeError> {
        let c = self
            .choices
            .iter()
            .find(|c| c.name == name)
            .ok_or_else(|| EncodeError::UnknownChoice {
                signal: self.name.clone(),
                choice: name.to_string(),
                known: self
                    .choices
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        match self.value_type {
            ValueType::Float32 => Ok(u64::from((c.value as f32).to_bits())),
            ValueType::Float64 => Ok((c.value as f64).to_bits()),
            _ => self.int_raw_to_bits(i128::from(c.value), c.value as f64),
        }
    }

    /// Raw bits for an exact integer physical value: in integers when the signal is an
    /// integer with an integral conversion that divides it, else as [`Signal::float_to_raw`].
    fn int_to_raw(&self, v: i64) -> Result<u64, EncodeError> {
        match (self.value_type, self.conv) {
            (ValueType::Unsigned | ValueType::Signed, Conversion::Identity) => {
                self.int_raw_to_bits(i128::from(v), v as f64)
            }
            (ValueType::Unsigned | ValueType::Signed, Conversion::Int { factor, offset })
                if factor != 0 =>
            {
                let d = i128::from(v) - i128::from(offset);
                let fac = i128::from(factor);
                if d % fac == 0 {
                    self.int_raw_to_bits(d / fac, v as f64)
                } else {
                    self.float_to_raw(v as f64)
                }
            }
            _ => self.float_to_raw(v as f64),
        }
    }

    /// Raw bits for a physical value given as a float.
    #[inline]
    fn float_to_raw(&self, v: f64) -> Result<u64, EncodeError> {
        self.float_raw(v).map_err(|e| self.float_error(v, e))
    }

    /// [`Signal::float_to_raw`] with an error of one byte, so that the hot path returns in
    /// registers; the message is made by [`Signal::float_error`] when it is needed.
    #[inline]
    fn float_raw(&self, v: f64) -> Result<u64, FloatError> {
        if !v.is_finite() {
            return Err(FloatError::NotFinite);
        }
        let r = match self.conv {
            Conversion::Identity => v,
            Conversion::Int { factor, offset } => divide(v - offset as f64, factor as f64),
            Conversion::Linear { factor, offset } => divide(v - offset, factor),
        };
        match self.value_type {
            ValueType::Float32 => {
                let x = r as f32;
                if !x.is_finite() {
                    return Err(FloatError::OutOfRange);
                }
                Ok(u64::from(x.to_bits()))
            }
            ValueType::Float64 => {
                if !r.is_finite() {
                    return Err(FloatError::OutOfRange);
                }
                Ok(r.to_bits())
            }
            _ => {
                // Python's round(): half to even, as cantools does.
                let r = round_ties_even(r);
                // The bounds are powers of two, exact as f64.
                let signed = self.value_type == ValueType::Signed;
                let top = pow2(if signed { self.len - 1 } else { self.len });
                let lo = if signed { -top } else { 0.0 };
                if !(r >= lo && r < top) {
                    return Err(FloatError::OutOfRange);
                }
                let bits = if signed { (r as i64) as u64 } else { r as u64 };
                Ok(bits & self.layout_mask())
            }
        }
    }

    /// The error of [`Signal::float_raw`] for the physical value `v`.
    #[cold]
    fn float_error(&self, v: f64, e: FloatError) -> EncodeError {
        match e {
            FloatError::NotFinite => EncodeError::NotFinite {
                signal: self.name.clone(),
                value: v,
            },
            FloatError::OutOfRange => {
                let (min, max) = self.physical_bounds();
                EncodeError::OutOfRange {
                    signal: self.name.clone(),
                    value: v,
                    bits: self.len,
                    min,
                    max,
                }
            }
        }
    }

    fn layout_mask(&self) -> u64 {
        if self.len == 64 {
            u64::MAX
        } else {
            (1u64 << self.len) - 1
        }
    }

    fn int_raw_to_bits(&self, raw: i128, physical: f64) -> Result<u64, EncodeError> {
        let (lo, hi) = self.raw_bounds();
        if raw < lo || raw > hi {
            let (min, max) = self.physical_bounds();
            return Err(EncodeError::OutOfRange {
                signal: self.name.clone(),
                value: physical,
                bits: self.len,
                min,
                max,
            });
        }
        let mask = if self.len == 64 {
            u64::MAX
        } else {
            (1u64 << self.len) - 1
        };
        Ok((raw as u64) & mask)
    }
}

/// Why a float has no raw bits (the message is made on the cold path).
#[derive(Clone, Copy, Debug)]
enum FloatError {
    NotFinite,
    OutOfRange,
}

/// `x / f`. When `f` is a power of two its reciprocal is exact, and `x * (1 / f)` is then the
/// same correctly rounded value as `x / f` (the same real number, rounded once), for a
/// fraction of the division's latency.
#[inline]
fn divide(x: f64, f: f64) -> f64 {
    let bits = f.to_bits();
    let exp = (bits >> 52) & 0x7FF;
    if bits & ((1u64 << 52) - 1) == 0 && (1..=2045).contains(&exp) {
        // 2^(e - 1023) → 2^(1023 - e): biased exponent 2046 - e, same sign.
        let inv = f64::from_bits((bits & (1u64 << 63)) | ((2046 - exp) << 52));
        x * inv
    } else {
        x / f
    }
}

/// `x.round_ties_even()`, without the call into libm that the baseline x86-64 target makes
/// for it: below 2^52 in magnitude, adding and taking away 2^52 rounds to an integer in the
/// default rounding mode, which is to nearest, ties to even; beyond, every float is an
/// integer already.
#[inline]
fn round_ties_even(x: f64) -> f64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    if x.abs() < TWO_52 {
        let m = TWO_52.copysign(x);
        ((x + m) - m).copysign(x)
    } else {
        x
    }
}

/// 2^k as f64, exactly (k ≤ 64).
fn pow2(k: u32) -> f64 {
    f64::from_bits(u64::from(1023 + k) << 52)
}

/// The most signals [`Message::encode_flat`] takes (a bit each in a `u32`).
const FLAT_MAX: usize = 16;

impl Message {
    /// Encodes signal values into a payload.
    ///
    /// Every signal the multiplexor values select must be given, and no other: a signal of a
    /// different branch is [`EncodeError::WrongBranch`], missing ones are listed in
    /// [`EncodeError::Missing`]. Integer signals round half to even after scaling (as cantools)
    /// and reject values outside the bit width; bits no signal uses are zero.
    pub fn encode<'a, K, V, I>(&self, values: I) -> Result<Encoded, EncodeError>
    where
        K: Into<SignalRef<'a>>,
        V: Into<EncodeValue<'a>>,
        I: IntoIterator<Item = (K, V)>,
    {
        let n = self.signals.len();
        if n <= FLAT_MAX && self.in_word && !self.has_mux && self.order.len() == n {
            return self.encode_flat(values);
        }
        let mut stack_raw = [0u64; 64];
        let mut stack_given = [false; 64];
        let mut heap_raw = Vec::new();
        let mut heap_given = Vec::new();
        let (raw, given): (&mut [u64], &mut [bool]) = if n <= 64 {
            (&mut stack_raw[..n], &mut stack_given[..n])
        } else {
            heap_raw.resize(n, 0u64);
            heap_given.resize(n, false);
            (&mut heap_raw[..], &mut heap_given[..])
        };
        self.take_values(values, raw, given)?;
        let mut active_stack = [false; 64];
        let mut active_heap = Vec::new();
        let active: &mut [bool] = if n <= 64 {
            &mut active_stack[..n]
        } else {
            active_heap.resize(n, false);
            &mut active_heap[..]
        };
        let missing = self.select(raw, given, active);
        if self.has_mux {
            // Without multiplexing every signal is selected: no branch can be wrong.
            self.check_branches(raw, given, active)?;
        }
        if !missing.is_empty() {
            return Err(EncodeError::Missing(missing));
        }
        Ok(self.pack(raw, active))
    }

    /// [`Message::encode`] for a message of at most [`FLAT_MAX`] signals in the first 8 bytes,
    /// none multiplexed (every signal is selected, `order` is every index): the given signals
    /// are a bit set, the raw values a small array, and the payload one [`Word`]. The checks,
    /// their order and the payload are those of the general path.
    fn encode_flat<'a, K, V, I>(&self, values: I) -> Result<Encoded, EncodeError>
    where
        K: Into<SignalRef<'a>>,
        V: Into<EncodeValue<'a>>,
        I: IntoIterator<Item = (K, V)>,
    {
        let mut raw = [0u64; FLAT_MAX];
        let mut given = 0u32;
        for (k, v) in values {
            let i = self.ref_index(k.into())?;
            let (Some(s), Some(slot)) = (self.signals.get(i), raw.get_mut(i)) else {
                continue; // ref_index only returns indices of signals
            };
            let bit = 1u32 << i;
            if given & bit != 0 {
                return Err(EncodeError::Duplicate {
                    signal: s.name.clone(),
                });
            }
            *slot = match v.into() {
                EncodeValue::Physical(x) => s.float_to_raw(x)?,
                other => s.physical_to_raw(&other)?,
            };
            given |= bit;
        }
        let all = (1u32 << self.signals.len()) - 1;
        if given != all {
            let missing = self
                .order
                .iter()
                .filter(|&&i| given & (1u32 << i) == 0)
                .filter_map(|&i| Some(self.signals.get(i)?.name.clone()))
                .collect();
            return Err(EncodeError::Missing(missing));
        }
        let mut w = Word::from_le(0);
        for (s, &r) in self.signals.iter().zip(&raw) {
            s.layout.insert_word(&mut w, r);
        }
        let mut bytes = [0u8; 64];
        bytes[..8].copy_from_slice(&w.le().to_le_bytes());
        Ok(Encoded {
            id: self.id,
            len: self.frame_len,
            fd: self.is_fd,
            bytes,
        })
    }

    /// Converts the values to raw bits, by signal index into `raw`, and marks them `given`.
    fn take_values<'a, K, V, I>(
        &self,
        values: I,
        raw: &mut [u64],
        given: &mut [bool],
    ) -> Result<(), EncodeError>
    where
        K: Into<SignalRef<'a>>,
        V: Into<EncodeValue<'a>>,
        I: IntoIterator<Item = (K, V)>,
    {
        for (k, v) in values {
            let i = self.ref_index(k.into())?;
            if given[i] {
                return Err(EncodeError::Duplicate {
                    signal: self.signals[i].name.clone(),
                });
            }
            raw[i] = self.signals[i].physical_to_raw(&v.into())?;
            given[i] = true;
        }
        Ok(())
    }

    /// The index of the signal a [`SignalRef`] names.
    fn ref_index(&self, r: SignalRef<'_>) -> Result<usize, EncodeError> {
        let n = self.signals.len();
        match r {
            SignalRef::Index(i) if i < n => Ok(i),
            SignalRef::Index(index) => Err(EncodeError::BadIndex {
                message: self.name.clone(),
                index,
            }),
            SignalRef::Name(name) => {
                self.signal_index(name)
                    .ok_or_else(|| EncodeError::UnknownSignal {
                        message: self.name.clone(),
                        signal: name.to_string(),
                    })
            }
        }
    }

    /// Marks in `active` the signals the given multiplexor values select; returns the names of
    /// those not given, in decode order.
    fn select(&self, raw: &[u64], given: &[bool], active: &mut [bool]) -> Vec<String> {
        let mut missing = Vec::new();
        for &i in &self.order {
            let s = &self.signals[i];
            active[i] = match &s.mux {
                None => true,
                Some(c) => {
                    let m = c.multiplexor;
                    active[m] && given[m] && c.matches(self.signals[m].mux_key(raw[m]))
                }
            };
            if active[i] && !given[i] {
                missing.push(s.name.clone());
            }
        }
        missing
    }

    /// Given signals that the multiplexor values do not select are
    /// [`EncodeError::WrongBranch`].
    fn check_branches(
        &self,
        raw: &[u64],
        given: &[bool],
        active: &[bool],
    ) -> Result<(), EncodeError> {
        for &i in &self.order {
            if !given[i] || active[i] {
                continue;
            }
            let mut cur = i;
            while let Some(c) = &self.signals[cur].mux {
                let m = c.multiplexor;
                if active[m] {
                    if given[m] {
                        let ms = &self.signals[m];
                        let (v, _) = ms.convert(raw[m]);
                        return Err(EncodeError::WrongBranch {
                            signal: self.signals[i].name.clone(),
                            multiplexor: ms.name.clone(),
                            value: v.to_string(),
                        });
                    }
                    break; // the multiplexor itself is missing and already listed
                }
                cur = m;
            }
        }
        Ok(())
    }

    /// The payload holding the raw bits of the active signals.
    fn pack(&self, raw: &[u64], active: &[bool]) -> Encoded {
        let mut bytes = [0u8; 64];
        if self.in_word {
            let mut w = Word::from_le(0);
            for ((s, &r), &a) in self.signals.iter().zip(raw).zip(active) {
                if a {
                    s.layout.insert_word(&mut w, r);
                }
            }
            bytes[..8].copy_from_slice(&w.le().to_le_bytes());
        } else {
            let mut buf = [0u8; PADDED_LEN];
            for ((s, &r), &a) in self.signals.iter().zip(raw).zip(active) {
                if a {
                    s.layout.insert(&mut buf, r);
                }
            }
            bytes.copy_from_slice(&buf[..64]);
        }
        Encoded {
            id: self.id,
            len: self.frame_len,
            fd: self.is_fd,
            bytes,
        }
    }
}

#[cfg(test)]
#[test]
fn rounding_is_std_round_ties_even() {
    let mut vals = vec![
        0.0,
        -0.0,
        0.5,
        1.5,
        2.5,
        -0.5,
        -2.5,
        0.49999999999999994,
        f64::NAN,
    ];
    vals.extend([
        f64::INFINITY,
        f64::NEG_INFINITY,
        4503599627370495.5,
        4503599627370497.0,
    ]);
    vals.extend([9007199254740993.0, -1e300, 1e-300, f64::MIN_POSITIVE]);
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    for i in 0..200_000 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        // Random bit patterns, and halves and near-halves of moderate size.
        vals.push(f64::from_bits(x));
        let h = (x % 2_000_001) as f64 / 2.0 - 500_000.0;
        vals.push(if i % 2 == 0 { h } else { h + f64::EPSILON * h });
    }
    for v in vals {
        let (a, b) = (round_ties_even(v), v.round_ties_even());
        assert!(
            a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
            "{v:e}: {a} {b}"
        );
    }
}

#[cfg(test)]
#[test]
fn division_by_powers_of_two_is_exact() {
    let mut factors = vec![0.1, 3.0, 1e-300, f64::MAX, f64::MIN_POSITIVE, 5e-324, -0.75];
    for k in -1074..=1023 {
        factors.push(2f64.powi(k));
        factors.push(-(2f64.powi(k)));
    }
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    for &f in &factors {
        for _ in 0..64 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let v = f64::from_bits(x);
            let (a, b) = (divide(v, f), v / f);
            assert!(
                a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                "{v:e} / {f:e}"
            );
        }
    }
}
