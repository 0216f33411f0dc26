//! One can-dbc message compiled into a [`Message`]: its ID, length and frame format, and each
//! of its signals' layout, value type, conversion, range and value table.

use std::collections::HashSet;

use can_dbc::{
    AttributeDefinition, AttributeValue, AttributeValueType, Dbc, MessageId, MultiplexIndicator,
    NumericValue, SignalExtendedValueType,
};

use super::mux::{check_overlaps, mux_order, resolve_mux};
use super::{LineIndex, Problems, dbc_raw};
use crate::can::CanId;
use crate::can::frame::fd_len_for;
use crate::dbc::codec::{BitLayout, ByteOrder};
use crate::dbc::message::Conversion;
use crate::dbc::{Choice, Message, Signal, ValueType};

fn numeric(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

/// `Some(i)` when `x` is an integer that fits in an i64.
fn integral(x: f64) -> Option<i64> {
    (x.is_finite() && x.fract() == 0.0 && x.abs() < 9.2e18).then_some(x as i64)
}

/// Resolves an attribute value, mapping enum indices to their labels.
fn attr_text(dbc: &Dbc, name: &str, v: &AttributeValue) -> Option<String> {
    match v {
        AttributeValue::String(s) => Some(s.clone()),
        AttributeValue::Uint(i) => enum_label(dbc, name, *i as usize),
        AttributeValue::Int(i) => usize::try_from(*i)
            .ok()
            .and_then(|i| enum_label(dbc, name, i)),
        AttributeValue::Double(_) => None,
    }
}

fn enum_label(dbc: &Dbc, name: &str, i: usize) -> Option<String> {
    dbc.attribute_definitions.iter().find_map(|d| match d {
        AttributeDefinition::Message(n, AttributeValueType::Enum(labels)) if n == name => {
            labels.get(i).cloned()
        }
        _ => None,
    })
}

fn cycle_time(dbc: &Dbc, id: MessageId) -> Option<u32> {
    let ms = match dbc.resolved_message_attribute(id, "GenMsgCycleTime")? {
        AttributeValue::Uint(u) => u32::try_from(*u).ok()?,
        AttributeValue::Int(i) => u32::try_from(*i).ok()?,
        AttributeValue::Double(d) if d.is_finite() && *d >= 0.0 && *d < 4.0e9 => d.round() as u32,
        _ => return None,
    };
    (ms > 0).then_some(ms)
}

/// Compiles one message, or records why it cannot be compiled.
#[allow(clippy::too_many_arguments)]
pub(super) fn compile_message(
    dbc: &Dbc,
    m: &can_dbc::Message,
    written_id: Option<u64>,
    bo_loc: Option<(usize, usize)>,
    bo_ord: Option<usize>,
    ix: &LineIndex,
    problems: &mut Problems<'_>,
) -> Option<Message> {
    let id = message_id(m, written_id, bo_loc, problems)?;
    if m.size > 64 {
        problems.add(
            bo_loc,
            format!(
                "message {}: {} bytes is longer than a CAN FD frame (64)",
                m.name, m.size
            ),
        );
        return None;
    }
    let len = m.size as usize;
    let frame_len = if len <= 8 {
        len
    } else {
        fd_len_for(len).unwrap_or(64)
    };
    let fmt = dbc
        .resolved_message_attribute(m.id, "VFrameFormat")
        .and_then(|v| attr_text(dbc, "VFrameFormat", v));
    let is_fd = len > 8 || fmt.is_some_and(|f| f.contains("FD"));
    let sig_loc = |name: &str| {
        bo_ord
            .and_then(|o| ix.sg.get(&(o, name.to_string())).copied())
            .or(bo_loc)
    };

    let (mut signals, kept) = compile_signals(dbc, m, len, ix, problems, &sig_loc);
    resolve_mux(dbc, m, &kept, &mut signals, problems, &sig_loc, ix);
    let order = mux_order(&signals, &m.name, problems, &sig_loc);
    check_overlaps(&signals, &m.name, problems, &sig_loc);
    let in_word = signals.iter().all(|s| s.layout.in_word());
    let has_mux = signals.iter().any(|s| s.mux.is_some());
    Some(Message {
        name: m.name.clone(),
        short_name: m.name.clone(),
        id,
        len,
        frame_len,
        is_fd,
        cycle_time_ms: cycle_time(dbc, m.id),
        transmitter: m.transmitter.clone(),
        signals,
        order,
        in_word,
        has_mux,
        source: problems.file.to_string(),
    })
}

/// The message's ID, from the number as written on its `BO_` line when known.
fn message_id(
    m: &can_dbc::Message,
    written_id: Option<u64>,
    bo_loc: Option<(usize, usize)>,
    problems: &mut Problems<'_>,
) -> Option<CanId> {
    // can-dbc truncates standard IDs to 16 bits; check the number as written.
    let raw = written_id.unwrap_or_else(|| dbc_raw(m.id));
    let id = if raw & 0x8000_0000 != 0 {
        match CanId::extended((raw & 0x7FFF_FFFF) as u32) {
            Ok(id) if raw <= u64::from(u32::MAX) => id,
            _ => {
                problems.add(
                    bo_loc,
                    format!(
                        "message {}: extended ID 0x{:X} is larger than 0x1FFFFFFF",
                        m.name,
                        raw & 0x7FFF_FFFF
                    ),
                );
                return None;
            }
        }
    } else {
        match CanId::standard(raw as u32) {
            Ok(id) if raw <= 0x7FF => id,
            _ => {
                problems.add(
                    bo_loc,
                    format!(
                        "message {}: standard ID {raw} (0x{raw:X}) is larger than 0x7FF \
                         (extended IDs have bit 31 set: {})",
                        m.name,
                        raw | 0x8000_0000
                    ),
                );
                return None;
            }
        }
    };
    Some(id)
}

/// The message's signals that compile, each with the can-dbc signal it came from (same
/// index); a signal defined twice, or that cannot be decoded, is a problem and left out.
fn compile_signals<'m>(
    dbc: &Dbc,
    m: &'m can_dbc::Message,
    len: usize,
    ix: &LineIndex,
    problems: &mut Problems<'_>,
    sig_loc: &dyn Fn(&str) -> Option<(usize, usize)>,
) -> (Vec<Signal>, Vec<&'m can_dbc::Signal>) {
    let mut signals: Vec<Signal> = Vec::with_capacity(m.signals.len());
    let mut kept: Vec<&can_dbc::Signal> = Vec::with_capacity(m.signals.len());
    let mut names: HashSet<&str> = HashSet::with_capacity(m.signals.len());
    for s in &m.signals {
        let loc = sig_loc(&s.name);
        if names.contains(s.name.as_str()) {
            problems.add(
                loc,
                format!("message {}: signal {} is defined twice", m.name, s.name),
            );
            continue;
        }
        if let Some(signal) = compile_signal(dbc, m, s, len, loc, ix, problems) {
            signals.push(signal);
            kept.push(s);
            names.insert(&s.name);
        }
    }
    (signals, kept)
}

/// Compiles one signal, or records why it cannot be decoded.
fn compile_signal(
    dbc: &Dbc,
    m: &can_dbc::Message,
    s: &can_dbc::Signal,
    len: usize,
    loc: Option<(usize, usize)>,
    ix: &LineIndex,
    problems: &mut Problems<'_>,
) -> Option<Signal> {
    let order = match s.byte_order {
        can_dbc::ByteOrder::LittleEndian => ByteOrder::LittleEndian,
        can_dbc::ByteOrder::BigEndian => ByteOrder::BigEndian,
    };
    let layout = match BitLayout::new(s.start_bit, s.size, order, len) {
        Ok(l) => l,
        Err(e) => {
            problems.add(loc, format!("message {}: signal {}: {e}", m.name, s.name));
            return None;
        }
    };
    let value_type = value_type(dbc, m, s);
    let need = match value_type {
        ValueType::Float32 => 32,
        ValueType::Float64 => 64,
        _ => s.size,
    };
    if need != s.size {
        let line = ix
            .valtype
            .get(&(dbc_raw(m.id), s.name.clone()))
            .map(|&l| (l, 1))
            .or(loc);
        problems.add(
            line,
            format!(
                "message {}: float signal {} must be {need} bits long, not {}",
                m.name, s.name, s.size
            ),
        );
        return None;
    }
    let (min, max) = numbers(m, s, loc, problems)?;
    let conv = conversion(s, value_type);
    Some(Signal {
        name: s.name.clone(),
        short_name: s.name.clone(),
        unit: s.unit.clone(),
        min,
        max,
        start_bit: s.start_bit,
        len: s.size as u32,
        byte_order: order,
        value_type,
        factor: s.factor,
        offset: s.offset,
        choices: choices(dbc, m, s),
        mux: None,
        is_multiplexor: matches!(
            s.multiplexer_indicator,
            MultiplexIndicator::Multiplexor
                | MultiplexIndicator::MultiplexorAndMultiplexedSignal(_)
        ),
        layout,
        conv,
    })
}

/// Checks the signal's factor, offset and range: the codec divides by the factor and the
/// simulated robot clamps to the range, so each must be a finite number (`1e309` reads as
/// infinity), the factor not 0, and the minimum not above the maximum. Returns the range
/// (`None` for `[0|0]`, no range); `None` when the signal cannot be used. A range with
/// minimum > maximum is a problem (cantools loads it, then refuses every value on encode);
/// when lenient, the signal is kept without a range.
fn numbers(
    m: &can_dbc::Message,
    s: &can_dbc::Signal,
    loc: Option<(usize, usize)>,
    problems: &mut Problems<'_>,
) -> Option<(Option<f64>, Option<f64>)> {
    let what = |text: &str| format!("message {}: signal {}: {text}", m.name, s.name);
    if !(s.factor.is_finite() && s.factor != 0.0) {
        problems.add(
            loc,
            what(&format!(
                "factor must be finite and non-zero, not {}",
                s.factor
            )),
        );
        return None;
    }
    if !s.offset.is_finite() {
        problems.add(
            loc,
            what(&format!("offset must be finite, not {}", s.offset)),
        );
        return None;
    }
    let (min, max) = (numeric(&s.min), numeric(&s.max));
    for (name, v) in [("minimum", min), ("maximum", max)] {
        if !v.is_finite() {
            problems.add(loc, what(&format!("{name} must be finite, not {v}")));
            return None;
        }
    }
    if min == 0.0 && max == 0.0 {
        return Some((None, None));
    }
    if min > max {
        problems.add(
            loc,
            what(&format!("minimum {min} is greater than maximum {max}")),
        );
        return Some((None, None));
    }
    Some((Some(min), Some(max)))
}

/// The signal's value type: float when `SIG_VALTYPE_` says so, else signed or unsigned.
fn value_type(dbc: &Dbc, m: &can_dbc::Message, s: &can_dbc::Signal) -> ValueType {
    match dbc.extended_value_type_for_signal(m.id, &s.name) {
        Some(SignalExtendedValueType::IEEEfloat32Bit) => ValueType::Float32,
        Some(SignalExtendedValueType::IEEEdouble64bit) => ValueType::Float64,
        _ => match s.value_type {
            can_dbc::ValueType::Signed => ValueType::Signed,
            can_dbc::ValueType::Unsigned => ValueType::Unsigned,
        },
    }
}

/// How raw values become physical: in integers when factor and offset are integral and the
/// signal is not a float.
fn conversion(s: &can_dbc::Signal, value_type: ValueType) -> Conversion {
    let is_float = matches!(value_type, ValueType::Float32 | ValueType::Float64);
    if s.factor == 1.0 && s.offset == 0.0 {
        Conversion::Identity
    } else {
        match (integral(s.factor), integral(s.offset), is_float) {
            (Some(factor), Some(offset), false) => Conversion::Int { factor, offset },
            _ => Conversion::Linear {
                factor: s.factor,
                offset: s.offset,
            },
        }
    }
}

/// The signal's value table (`VAL_`), sorted by raw value, the first of equal values kept.
fn choices(dbc: &Dbc, m: &can_dbc::Message, s: &can_dbc::Signal) -> Vec<Choice> {
    let mut choices: Vec<Choice> = dbc
        .value_descriptions_for_signal(m.id, &s.name)
        .unwrap_or(&[])
        .iter()
        .map(|d| Choice {
            value: d.id,
            name: d.description.clone(),
        })
        .collect();
    choices.sort_by_key(|c| c.value);
    choices.dedup_by_key(|c| c.value);
    choices
}
