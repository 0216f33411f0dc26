//! DBC files (parsed by can-dbc) compiled into an allocation-free codec.
//!
//! [`Database::load`] reads one or more DBC files with can-dbc 10, checks them (overlapping
//! signals, signals beyond the message, bad lengths, duplicates, broken multiplexing) and
//! compiles every signal into a [`codec::BitLayout`]. Decoding a frame
//! ([`Message::decode`]) then costs a few shifts and masks per signal and allocates nothing:
//! the results go into a reusable [`Decoded`]. [`Message::encode`] is the inverse and rejects
//! values that do not fit.
//!
//! Supported: Intel and Motorola byte order with the DBC start-bit convention, lengths 1..=64 at
//! any position, classic and FD (up to 64-byte) messages, unsigned, two's-complement signed and
//! IEEE float32/float64 (`SIG_VALTYPE_`) signals, factor and offset, min/max, value tables
//! (`VAL_`), simple multiplexing and extended multiplexing (`SG_MUL_VAL_`, with ranges and nested
//! multiplexors), extended IDs (bit 31 of the DBC ID) and `GenMsgCycleTime` (with its default).
//!
//! Physical values follow cantools: a non-float signal whose factor and offset are both
//! integral decodes to [`Value::Int`], everything else to [`Value::Float`].
//!
//! Differences from cantools worth knowing: a multiplexor value that selects no branch is not
//! an error (the multiplexed signals are simply absent); an unsigned 64-bit raw value above
//! `i64::MAX` decodes as a `Float` (Value has no unsigned variant).

pub mod codec;
mod error;
pub mod json;
mod load;

use std::collections::HashMap;
use std::path::Path;

use crate::can::{CanId, Frame, FrameError};

pub use codec::ByteOrder;
pub use error::{DbcError, DecodeError, Diagnostic, EncodeError};

use codec::{BitLayout, PADDED_LEN, sign_extend};

/// How strictly to load.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Turn semantic problems into warnings ([`Database::warnings`]). Signals that cannot be
    /// decoded at all (bad length, beyond the message, no multiplexor) and the second of two
    /// duplicates are left out; overlapping signals are kept.
    pub lenient: bool,
}

/// A physical value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    /// An integer signal with integral factor and offset.
    Int(i64),
    /// Everything else.
    Float(f64),
}

impl Value {
    /// The value as a float.
    pub fn as_f64(self) -> f64 {
        match self {
            Value::Int(i) => i as f64,
            Value::Float(f) => f,
        }
    }
}

impl Default for Value {
    fn default() -> Self {
        Value::Int(0)
    }
}

impl std::fmt::Display for Value {
    /// Integers as integers; floats in their shortest round-trip form (`1.0`, `0.25`, `1e-7`).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => write!(f, "{x:?}"),
        }
    }
}

/// How the raw bits of a signal are to be read.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ValueType {
    Unsigned,
    /// Two's complement over the signal's length.
    Signed,
    /// IEEE 754 single precision (the signal is 32 bits).
    Float32,
    /// IEEE 754 double precision (the signal is 64 bits).
    Float64,
}

/// One entry of a value table (`VAL_`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Choice {
    /// The raw value.
    pub value: i64,
    /// Its name.
    pub name: String,
}

/// The condition under which a multiplexed signal is present.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MuxCondition {
    /// Index (in [`Message::signals`]) of the multiplexor.
    pub multiplexor: usize,
    /// Raw multiplexor values (inclusive ranges) that select the signal.
    pub ranges: Vec<(u64, u64)>,
}

impl MuxCondition {
    fn matches(&self, key: Option<u64>) -> bool {
        key.is_some_and(|k| self.ranges.iter().any(|&(lo, hi)| lo <= k && k <= hi))
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Conversion {
    Identity,
    Int { factor: i64, offset: i64 },
    Linear { factor: f64, offset: f64 },
}

/// A signal of a message.
#[derive(Clone, Debug)]
pub struct Signal {
    pub name: String,
    /// Unit text (may be empty).
    pub unit: String,
    /// Physical minimum, `None` when the DBC gives no range (`[0|0]`).
    pub min: Option<f64>,
    /// Physical maximum, `None` when the DBC gives no range.
    pub max: Option<f64>,
    /// The DBC start bit (LSB for Intel, MSB in sawtooth numbering for Motorola).
    pub start_bit: u64,
    /// Length in bits (1..=64).
    pub len: u32,
    pub byte_order: ByteOrder,
    pub value_type: ValueType,
    pub factor: f64,
    pub offset: f64,
    /// Value table, sorted by raw value.
    pub choices: Vec<Choice>,
    /// When the signal is multiplexed: which multiplexor value(s) select it.
    pub mux: Option<MuxCondition>,
    /// Whether other signals are multiplexed by this one.
    pub is_multiplexor: bool,
    layout: BitLayout,
    conv: Conversion,
}

impl Signal {
    /// The raw bits as an integer: sign-extended for signed signals, else zero-extended.
    pub fn raw_as_i128(&self, raw: u64) -> i128 {
        match self.value_type {
            ValueType::Signed => i128::from(sign_extend(raw, self.len)),
            _ => i128::from(raw),
        }
    }

    /// The raw bits as a multiplexor key (negative values select nothing).
    fn mux_key(&self, raw: u64) -> Option<u64> {
        match self.value_type {
            ValueType::Signed => u64::try_from(sign_extend(raw, self.len)).ok(),
            _ => Some(raw),
        }
    }

    /// The name of the choice at `index` in [`Signal::choices`].
    pub fn choice_name(&self, index: u32) -> Option<&str> {
        self.choices.get(index as usize).map(|c| c.name.as_str())
    }

    fn choice_index(&self, key: i64) -> Option<u32> {
        self.choices
            .binary_search_by_key(&key, |c| c.value)
            .ok()
            .map(|i| i as u32)
    }

    /// Physical value (and choice key) of raw bits.
    #[inline]
    fn convert(&self, raw: u64) -> (Value, Option<i64>) {
        match self.value_type {
            ValueType::Unsigned | ValueType::Signed => {
                let ival = if self.value_type == ValueType::Signed {
                    Some(sign_extend(raw, self.len))
                } else {
                    i64::try_from(raw).ok()
                };
                let Some(i) = ival else {
                    return (self.convert_wide(i128::from(raw)), None);
                };
                let v = match self.conv {
                    Conversion::Identity => Value::Int(i),
                    Conversion::Int { factor, offset } => {
                        match i.checked_mul(factor).and_then(|p| p.checked_add(offset)) {
                            Some(p) => Value::Int(p),
                            None => self.convert_wide(i128::from(i)),
                        }
                    }
                    Conversion::Linear { factor, offset } => {
                        Value::Float((i as f64) * factor + offset)
                    }
                };
                (v, Some(i))
            }
            ValueType::Float32 | ValueType::Float64 => {
                let x = if self.value_type == ValueType::Float32 {
                    f64::from(f32::from_bits(raw as u32))
                } else {
                    f64::from_bits(raw)
                };
                let v = match self.conv {
                    Conversion::Identity => x,
                    Conversion::Int { factor, offset } => x * factor as f64 + offset as f64,
                    Conversion::Linear { factor, offset } => x * factor + offset,
                };
                // cantools looks choices up by int(raw).
                let key = (x.is_finite() && x.abs() < 9.2e18).then(|| x.trunc() as i64);
                (Value::Float(v), key)
            }
        }
    }

    /// The slow path for integers beyond i64: unsigned 64-bit raw values above `i64::MAX`, or
    /// scaled values that overflow i64.
    #[cold]
    fn convert_wide(&self, r: i128) -> Value {
        match self.conv {
            Conversion::Identity => match i64::try_from(r) {
                Ok(i) => Value::Int(i),
                Err(_) => Value::Float(r as f64),
            },
            Conversion::Int { factor, offset } => {
                let p = r
                    .checked_mul(i128::from(factor))
                    .and_then(|p| p.checked_add(i128::from(offset)));
                match p.and_then(|p| i64::try_from(p).ok()) {
                    Some(i) => Value::Int(i),
                    None => Value::Float((r as f64) * factor as f64 + offset as f64),
                }
            }
            Conversion::Linear { factor, offset } => Value::Float((r as f64) * factor + offset),
        }
    }

    fn out_of_range(&self, v: Value) -> bool {
        match (self.min, self.max) {
            (Some(lo), Some(hi)) => {
                let x = v.as_f64();
                x.is_nan() || x < lo || x > hi
            }
            _ => false,
        }
    }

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
        let out_of_range = |value: f64| {
            let (min, max) = self.physical_bounds();
            EncodeError::OutOfRange {
                signal: self.name.clone(),
                value,
                bits: self.len,
                min,
                max,
            }
        };
        let (f, o) = self.factor_offset();
        match *input {
            EncodeValue::Choice(name) => {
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
            EncodeValue::Int(v) => match (self.value_type, self.conv) {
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
                        self.physical_to_raw(&EncodeValue::Physical(v as f64))
                    }
                }
                _ => self.physical_to_raw(&EncodeValue::Physical(v as f64)),
            },
            EncodeValue::Physical(v) => {
                if !v.is_finite() {
                    return Err(EncodeError::NotFinite {
                        signal: self.name.clone(),
                        value: v,
                    });
                }
                let r = if self.conv == Conversion::Identity {
                    v
                } else {
                    (v - o) / f
                };
                match self.value_type {
                    ValueType::Float32 => {
                        let x = r as f32;
                        if !x.is_finite() {
                            return Err(out_of_range(v));
                        }
                        Ok(u64::from(x.to_bits()))
                    }
                    ValueType::Float64 => {
                        if !r.is_finite() {
                            return Err(out_of_range(v));
                        }
                        Ok(r.to_bits())
                    }
                    _ => {
                        // Python's round(): half to even, as cantools does.
                        let r = r.round_ties_even();
                        // The bounds are powers of two, exact as f64.
                        let signed = self.value_type == ValueType::Signed;
                        let top = pow2(if signed { self.len - 1 } else { self.len });
                        let lo = if signed { -top } else { 0.0 };
                        if !(r >= lo && r < top) {
                            return Err(out_of_range(v));
                        }
                        let bits = if signed { (r as i64) as u64 } else { r as u64 };
                        Ok(bits & self.layout_mask())
                    }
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

/// 2^k as f64, exactly (k ≤ 64).
fn pow2(k: u32) -> f64 {
    f64::from_bits(u64::from(1023 + k) << 52)
}

/// The decoded state of one signal.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SignalValue {
    /// Whether the signal is in this frame (false for an unselected multiplexed signal; the
    /// other fields are then meaningless).
    pub present: bool,
    /// The raw bits as on the wire, zero-extended (see [`Signal::raw_as_i128`]).
    pub raw: u64,
    /// The physical value.
    pub value: Value,
    /// The value is outside the signal's `[min|max]` (or NaN with a range given).
    pub out_of_range: bool,
    /// Index into [`Signal::choices`] when the raw value has a name.
    pub choice: Option<u32>,
}

/// Reusable decode results, one slot per signal of the message decoded last.
#[derive(Clone, Debug, Default)]
pub struct Decoded {
    slots: Vec<SignalValue>,
    len: usize,
}

impl Decoded {
    /// Room for messages of up to `max_signals` signals; decoding into it never allocates.
    pub fn with_capacity(max_signals: usize) -> Self {
        Decoded {
            slots: vec![SignalValue::default(); max_signals],
            len: 0,
        }
    }

    /// Per signal, in the order of [`Message::signals`].
    pub fn values(&self) -> &[SignalValue] {
        &self.slots[..self.len]
    }

    /// The value of signal `index`.
    pub fn get(&self, index: usize) -> Option<&SignalValue> {
        self.values().get(index)
    }

    fn prepare(&mut self, n: usize) {
        if self.slots.len() < n {
            // Only when the caller did not size it: grows once.
            self.slots.resize(n, SignalValue::default());
        }
        self.len = n;
    }
}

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

/// A message of the database.
#[derive(Clone, Debug)]
pub struct Message {
    pub name: String,
    pub id: CanId,
    /// The DBC length in bytes.
    pub len: usize,
    /// The length of frames carrying it (differs from `len` only for FD messages whose DBC
    /// length is not a valid FD length).
    pub frame_len: usize,
    /// Sent as CAN FD (`VFrameFormat` says so, or longer than 8 bytes).
    pub is_fd: bool,
    /// `GenMsgCycleTime` in ms (with the attribute default); `None` when absent or 0.
    pub cycle_time_ms: Option<u32>,
    /// Sending node, if named.
    pub transmitter: Option<String>,
    signals: Vec<Signal>,
    /// Signal indices, multiplexors before the signals they select.
    order: Vec<usize>,
    /// The file the message came from.
    source: String,
}

impl Message {
    /// The signals, in DBC order.
    pub fn signals(&self) -> &[Signal] {
        &self.signals
    }

    /// The index of the signal called `name`.
    pub fn signal_index(&self, name: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.name == name)
    }

    /// The signal called `name`.
    pub fn signal(&self, name: &str) -> Option<&Signal> {
        self.signals.iter().find(|s| s.name == name)
    }

    /// The file the message was defined in.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// A [`Decoded`] with room for this message.
    pub fn new_decoded(&self) -> Decoded {
        Decoded::with_capacity(self.signals.len())
    }

    /// Decodes a payload into `out` (which is resized only if it is too small).
    ///
    /// The payload must be exactly the message's length ([`Message::len`], or
    /// [`Message::frame_len`] for FD padding); anything else is
    /// [`DecodeError::WrongLength`].
    pub fn decode(&self, data: &[u8], out: &mut Decoded) -> Result<(), DecodeError> {
        if data.len() != self.len && data.len() != self.frame_len {
            return Err(DecodeError::WrongLength {
                expected: self.frame_len,
                got: data.len(),
            });
        }
        let mut buf = [0u8; PADDED_LEN];
        let n = data.len().min(64);
        buf[..n].copy_from_slice(&data[..n]);
        out.prepare(self.signals.len());
        let slots = &mut out.slots[..self.signals.len()];
        for &i in &self.order {
            let s = &self.signals[i];
            let present = match &s.mux {
                None => true,
                Some(c) => {
                    let m = &slots[c.multiplexor];
                    m.present && c.matches(self.signals[c.multiplexor].mux_key(m.raw))
                }
            };
            let slot = &mut slots[i];
            if !present {
                *slot = SignalValue::default();
                continue;
            }
            let raw = s.layout.extract(&buf);
            let (value, key) = s.convert(raw);
            let choice = if s.choices.is_empty() {
                None
            } else {
                key.and_then(|k| s.choice_index(k))
            };
            *slot = SignalValue {
                present: true,
                raw,
                value,
                out_of_range: s.out_of_range(value),
                choice,
            };
        }
        Ok(())
    }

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
        for (k, v) in values {
            let i = match k.into() {
                SignalRef::Index(i) if i < n => i,
                SignalRef::Index(index) => {
                    return Err(EncodeError::BadIndex {
                        message: self.name.clone(),
                        index,
                    });
                }
                SignalRef::Name(name) => {
                    self.signal_index(name)
                        .ok_or_else(|| EncodeError::UnknownSignal {
                            message: self.name.clone(),
                            signal: name.to_string(),
                        })?
                }
            };
            if given[i] {
                return Err(EncodeError::Duplicate {
                    signal: self.signals[i].name.clone(),
                });
            }
            raw[i] = self.signals[i].physical_to_raw(&v.into())?;
            given[i] = true;
        }
        let mut active_stack = [false; 64];
        let mut active_heap = Vec::new();
        let active: &mut [bool] = if n <= 64 {
            &mut active_stack[..n]
        } else {
            active_heap.resize(n, false);
            &mut active_heap[..]
        };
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
        // Given signals that the multiplexor values do not select.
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
        if !missing.is_empty() {
            return Err(EncodeError::Missing(missing));
        }
        let mut buf = [0u8; PADDED_LEN];
        for (i, s) in self.signals.iter().enumerate() {
            if active[i] {
                s.layout.insert(&mut buf, raw[i]);
            }
        }
        let mut bytes = [0u8; 64];
        bytes.copy_from_slice(&buf[..64]);
        Ok(Encoded {
            id: self.id,
            len: self.frame_len,
            fd: self.is_fd,
            bytes,
        })
    }
}

/// A set of DBC files compiled for decoding and encoding.
#[derive(Clone, Debug, Default)]
pub struct Database {
    messages: Vec<Message>,
    /// Standard IDs: message index + 1, 0 for none.
    std_index: Vec<u32>,
    ext_index: HashMap<u32, u32>,
    by_name: HashMap<String, u32>,
    warnings: Vec<Diagnostic>,
    max_signals: usize,
}

impl Database {
    /// Loads and merges DBC files. A message ID or name defined in two files is an error
    /// (a warning when lenient; the first definition wins).
    pub fn load(paths: &[impl AsRef<Path>], opts: &LoadOptions) -> Result<Database, DbcError> {
        let mut parts = Vec::with_capacity(paths.len());
        for p in paths {
            let p = p.as_ref();
            let bytes = std::fs::read(p).map_err(|source| DbcError::Io {
                path: p.to_path_buf(),
                source,
            })?;
            let name = p.display().to_string();
            let text = load::decode_text(&bytes);
            parts.push(load::compile(&text, &name, opts)?);
        }
        load::merge(parts, opts)
    }

    /// Parses one DBC text; `source_name` is used in messages in place of a file name.
    pub fn parse(text: &str, source_name: &str, opts: &LoadOptions) -> Result<Database, DbcError> {
        let part = load::compile(text, source_name, opts)?;
        load::merge(vec![part], opts)
    }

    /// The problems found in lenient mode.
    pub fn warnings(&self) -> &[Diagnostic] {
        &self.warnings
    }

    /// All messages, in file order.
    pub fn messages(&self) -> &[Message] {
        &self.messages
    }

    /// The message with this ID (a table lookup for standard IDs, a hash lookup for extended).
    #[inline]
    pub fn message_by_id(&self, id: CanId) -> Option<&Message> {
        let i = match id {
            CanId::Standard(s) => self.std_index.get(usize::from(s)).copied()?,
            CanId::Extended(e) => self.ext_index.get(&e).copied()?,
        };
        self.messages.get(i.checked_sub(1)? as usize)
    }

    /// The message called `name`.
    pub fn message_by_name(&self, name: &str) -> Option<&Message> {
        let i = *self.by_name.get(name)?;
        self.messages.get(i as usize)
    }

    /// The largest number of signals of any message.
    pub fn max_signals(&self) -> usize {
        self.max_signals
    }

    /// A [`Decoded`] that fits every message of the database.
    pub fn new_decoded(&self) -> Decoded {
        Decoded::with_capacity(self.max_signals)
    }

    /// Decodes a frame by its ID. Remote frames have no payload to decode and give
    /// [`DecodeError::WrongLength`] unless the message is empty.
    pub fn decode(&self, frame: &Frame, out: &mut Decoded) -> Result<&Message, DecodeError> {
        let m = self
            .message_by_id(frame.id())
            .ok_or(DecodeError::UnknownId)?;
        m.decode(frame.data(), out)?;
        Ok(m)
    }
}

#[cfg(test)]
mod tests;
