//! Decoding: raw bits to physical values ([`Signal`]'s conversion), the reusable [`Decoded`]
//! results, and [`Message::decode`].

use super::codec::{BitLayout, PADDED_LEN, Word, sign_extend};
use super::error::DecodeError;
use super::message::{Conversion, Message, Signal, Value, ValueType};

impl Signal {
    fn choice_index(&self, key: i64) -> Option<u32> {
        self.choices
            .binary_search_by_key(&key, |c| c.value)
            .ok()
            .map(|i| i as u32)
    }

    /// Physical value (and choice key) of raw bits.
    #[inline(always)]
    pub(super) fn convert(&self, raw: u64) -> (Value, Option<i64>) {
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
    pub(super) slots: Vec<SignalValue>,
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

impl Message {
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
        if self.in_word {
            let w = Word::new(data);
            self.decode_with(out, |l| l.extract_word(&w));
        } else {
            let mut buf = [0u8; PADDED_LEN];
            let n = data.len().min(64);
            buf[..n].copy_from_slice(&data[..n]);
            self.decode_with(out, |l| l.extract(&buf));
        }
        Ok(())
    }

    /// Decodes the signals, reading their raw bits with `extract`.
    #[inline(always)]
    fn decode_with(&self, out: &mut Decoded, extract: impl Fn(&BitLayout) -> u64) {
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
            let raw = extract(&s.layout);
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
    }
}
