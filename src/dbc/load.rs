//! can-dbc AST → checked, compiled [`Message`]s.
//!
//! can-dbc locates syntax errors (its Pest error has line and column). For semantic problems
//! the AST has no positions, so [`LineIndex`] scans the text once for the `BO_`, `SG_`,
//! `SG_MUL_VAL_` and `SIG_VALTYPE_` lines.

use std::borrow::Cow;
use std::collections::HashMap;
use std::panic::{AssertUnwindSafe, catch_unwind};

use can_dbc::{
    AttributeDefinition, AttributeValue, AttributeValueType, Dbc, MessageId, MultiplexIndicator,
    NumericValue, SignalExtendedValueType,
};

use super::codec::{BitLayout, ByteOrder};
use super::error::{DbcError, Diagnostic};
use super::message::Conversion;
use super::{Choice, Database, LoadOptions, Message, MuxCondition, Signal, ValueType};
use crate::can::CanId;
use crate::can::frame::fd_len_for;

/// The pseudo-message Vector tools put signals without a message into.
const INDEPENDENT_SIGNALS: &str = "VECTOR__INDEPENDENT_SIG_MSG";

/// UTF-8 if it is, else Windows-1252 (what Vector tools write).
pub(super) fn decode_text(bytes: &[u8]) -> Cow<'_, str> {
    match std::str::from_utf8(bytes) {
        Ok(s) => Cow::Borrowed(s),
        Err(_) => can_dbc::decode_cp1252(bytes)
            .unwrap_or_else(|| String::from_utf8_lossy(bytes).into_owned().into()),
    }
}

/// A file's compiled messages and the problems found (as warnings, in lenient mode).
pub(super) struct Part {
    messages: Vec<Message>,
    lines: Vec<Option<usize>>,
    warnings: Vec<Diagnostic>,
}

/// Where things are in the text.
#[derive(Default)]
struct LineIndex {
    /// Per `BO_` line: the ID as written, the name, line, column of the ID.
    bo: Vec<(u64, String, usize, usize)>,
    /// (BO_ ordinal, signal name) → (line, column of the name).
    sg: HashMap<(usize, String), (usize, usize)>,
    /// (raw DBC id, signal name) → line, for SG_MUL_VAL_.
    mul_val: HashMap<(u64, String), usize>,
    /// (raw DBC id, signal name) → line, for SIG_VALTYPE_.
    valtype: HashMap<(u64, String), usize>,
}

impl LineIndex {
    fn scan(text: &str) -> Self {
        let mut ix = LineIndex::default();
        for (n, line) in text.lines().enumerate() {
            let lineno = n + 1;
            let trimmed = line.trim_start();
            let indent = line.len() - trimmed.len();
            let mut toks = trimmed.split(|c: char| c.is_whitespace() || c == ':' || c == ';');
            match toks.next() {
                Some("BO_") => {
                    let rest = &trimmed[3..];
                    let id_tok = rest.split_whitespace().next().unwrap_or("");
                    let col = indent + 3 + rest.find(id_tok).unwrap_or(0) + 1;
                    let name = rest
                        .split_whitespace()
                        .nth(1)
                        .unwrap_or("")
                        .trim_end_matches(':')
                        .to_string();
                    if let Ok(id) = id_tok.parse::<u64>() {
                        ix.bo.push((id, name, lineno, col));
                    }
                }
                Some("SG_") if !ix.bo.is_empty() => {
                    let rest = &trimmed[3..];
                    if let Some(name) = rest.split_whitespace().next() {
                        let name = name.trim_end_matches(':');
                        let col = indent + 3 + rest.find(name).unwrap_or(0) + 1;
                        ix.sg
                            .entry((ix.bo.len() - 1, name.to_string()))
                            .or_insert((lineno, col));
                    }
                }
                Some(kw @ ("SG_MUL_VAL_" | "SIG_VALTYPE_")) => {
                    let mut it = trimmed[kw.len()..].split_whitespace();
                    if let (Some(Ok(id)), Some(sig)) = (it.next().map(str::parse::<u64>), it.next())
                    {
                        let map = if kw == "SG_MUL_VAL_" {
                            &mut ix.mul_val
                        } else {
                            &mut ix.valtype
                        };
                        map.entry((id, sig.to_string())).or_insert(lineno);
                    }
                }
                _ => {}
            }
        }
        ix
    }
}

/// Collects problems: errors in strict mode, warnings in lenient mode.
struct Problems<'a> {
    file: &'a str,
    list: Vec<Diagnostic>,
}

impl Problems<'_> {
    fn add(&mut self, line: Option<(usize, usize)>, message: String) {
        self.list.push(Diagnostic {
            file: self.file.to_string(),
            line: line.map(|l| l.0),
            column: line.map(|l| l.1),
            message,
        });
    }
}

/// Turns can-dbc's error into a located diagnostic.
fn syntax_error(file: &str, e: &can_dbc::DbcError) -> Diagnostic {
    match e {
        can_dbc::DbcError::Pest(p) => {
            // pest is not a direct dependency, so read line and column from its Debug form:
            // `Pos((line, col))` or `Span((line, col), (line, col))`.
            let lc = format!("{:?}", p.line_col);
            let nums: Vec<usize> = lc
                .split(|c: char| !c.is_ascii_digit())
                .filter(|s| !s.is_empty())
                .filter_map(|s| s.parse().ok())
                .collect();
            let line_text = p.line().trim_end();
            Diagnostic {
                file: file.to_string(),
                line: nums.first().copied(),
                column: nums.get(1).copied(),
                message: format!(
                    "syntax error: {} (in `{}`)",
                    p.variant.message(),
                    truncate(line_text, 80)
                ),
            }
        }
        other => Diagnostic {
            file: file.to_string(),
            line: None,
            column: None,
            message: format!("cannot parse: {other}"),
        },
    }
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        let t: String = s.chars().take(n).collect();
        format!("{t}...")
    }
}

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

/// The raw number of a DBC message ID (with bit 31 for extended IDs).
fn dbc_raw(id: MessageId) -> u64 {
    u64::from(id.raw())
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

/// Parses and compiles one DBC text. Never panics: a panic inside can-dbc becomes an error.
pub(super) fn compile(text: &str, file: &str, opts: &LoadOptions) -> Result<Part, DbcError> {
    let parsed = catch_unwind(AssertUnwindSafe(|| Dbc::try_from(text)));
    let dbc = match parsed {
        Ok(Ok(dbc)) => dbc,
        Ok(Err(e)) => return Err(DbcError::Syntax(syntax_error(file, &e))),
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".to_string());
            return Err(DbcError::Syntax(Diagnostic {
                file: file.to_string(),
                line: None,
                column: None,
                message: format!("the DBC parser failed on this file (can-dbc panicked: {what})"),
            }));
        }
    };
    let ix = LineIndex::scan(text);
    let mut problems = Problems {
        file,
        list: Vec::new(),
    };
    let mut messages = Vec::new();
    let mut lines = Vec::new();
    for (ordinal, m) in dbc.messages.iter().enumerate() {
        if m.name == INDEPENDENT_SIGNALS {
            continue;
        }
        // The BO_ line of this message: by position if the names agree, else by name.
        let bo = ix
            .bo
            .get(ordinal)
            .filter(|b| b.1 == m.name)
            .map(|b| (ordinal, b))
            .or_else(|| ix.bo.iter().enumerate().find(|(_, b)| b.1 == m.name));
        let bo_loc = bo.map(|(_, b)| (b.2, b.3));
        let bo_ord = bo.map(|(o, _)| o);
        if let Some(msg) = compile_message(
            &dbc,
            m,
            bo.map(|(_, b)| b.0),
            bo_loc,
            bo_ord,
            &ix,
            &mut problems,
        ) {
            messages.push(msg);
            lines.push(bo_loc.map(|l| l.0));
        }
    }
    // SG_MUL_VAL_ lines that name no message or signal.
    for em in &dbc.extended_multiplex {
        let line = ix
            .mul_val
            .get(&(dbc_raw(em.message_id), em.signal_name.clone()))
            .map(|&l| (l, 1));
        match dbc.messages.iter().find(|m| m.id == em.message_id) {
            None => problems.add(
                line,
                format!(
                    "SG_MUL_VAL_ for message {} which is not defined",
                    em.message_id.raw()
                ),
            ),
            Some(m) => {
                for name in [&em.signal_name, &em.multiplexor_signal_name] {
                    if !m.signals.iter().any(|s| &s.name == name) {
                        problems.add(
                            line,
                            format!(
                                "SG_MUL_VAL_ names signal {name}, which message {} does not have",
                                m.name
                            ),
                        );
                    }
                }
            }
        }
    }
    if !opts.lenient && !problems.list.is_empty() {
        return Err(DbcError::Semantic(problems.list));
    }
    Ok(Part {
        messages,
        lines,
        warnings: problems.list,
    })
}

#[allow(clippy::too_many_arguments)]
fn compile_message(
    dbc: &Dbc,
    m: &can_dbc::Message,
    written_id: Option<u64>,
    bo_loc: Option<(usize, usize)>,
    bo_ord: Option<usize>,
    ix: &LineIndex,
    problems: &mut Problems<'_>,
) -> Option<Message> {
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

    let mut signals: Vec<Signal> = Vec::with_capacity(m.signals.len());
    let mut kept: Vec<&can_dbc::Signal> = Vec::with_capacity(m.signals.len());
    for s in &m.signals {
        let loc = sig_loc(&s.name);
        if kept.iter().any(|k| k.name == s.name) {
            problems.add(
                loc,
                format!("message {}: signal {} is defined twice", m.name, s.name),
            );
            continue;
        }
        let order = match s.byte_order {
            can_dbc::ByteOrder::LittleEndian => ByteOrder::LittleEndian,
            can_dbc::ByteOrder::BigEndian => ByteOrder::BigEndian,
        };
        let layout = match BitLayout::new(s.start_bit, s.size, order, len) {
            Ok(l) => l,
            Err(e) => {
                problems.add(loc, format!("message {}: signal {}: {e}", m.name, s.name));
                continue;
            }
        };
        let value_type = match dbc.extended_value_type_for_signal(m.id, &s.name) {
            Some(SignalExtendedValueType::IEEEfloat32Bit) => ValueType::Float32,
            Some(SignalExtendedValueType::IEEEdouble64bit) => ValueType::Float64,
            _ => match s.value_type {
                can_dbc::ValueType::Signed => ValueType::Signed,
                can_dbc::ValueType::Unsigned => ValueType::Unsigned,
            },
        };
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
            continue;
        }
        let is_float = matches!(value_type, ValueType::Float32 | ValueType::Float64);
        let conv = if s.factor == 1.0 && s.offset == 0.0 {
            Conversion::Identity
        } else {
            match (integral(s.factor), integral(s.offset), is_float) {
                (Some(factor), Some(offset), false) => Conversion::Int { factor, offset },
                _ => Conversion::Linear {
                    factor: s.factor,
                    offset: s.offset,
                },
            }
        };
        let (min, max) = (numeric(&s.min), numeric(&s.max));
        let (min, max) = if min == 0.0 && max == 0.0 {
            (None, None)
        } else {
            (Some(min), Some(max))
        };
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
        signals.push(Signal {
            name: s.name.clone(),
            unit: s.unit.clone(),
            min,
            max,
            start_bit: s.start_bit,
            len: s.size as u32,
            byte_order: order,
            value_type,
            factor: s.factor,
            offset: s.offset,
            choices,
            mux: None,
            is_multiplexor: matches!(
                s.multiplexer_indicator,
                MultiplexIndicator::Multiplexor
                    | MultiplexIndicator::MultiplexorAndMultiplexedSignal(_)
            ),
            layout,
            conv,
        });
        kept.push(s);
    }

    resolve_mux(dbc, m, &kept, &mut signals, problems, &sig_loc, ix);
    let order = mux_order(&signals, &m.name, problems, &sig_loc);
    check_overlaps(&signals, &m.name, problems, &sig_loc);
    Some(Message {
        name: m.name.clone(),
        id,
        len,
        frame_len,
        is_fd,
        cycle_time_ms: cycle_time(dbc, m.id),
        transmitter: m.transmitter.clone(),
        signals,
        order,
        source: problems.file.to_string(),
    })
}

/// Fills in [`Signal::mux`] from the `m<N>` indicators and `SG_MUL_VAL_` lines. Signals whose
/// multiplexor cannot be found are removed (after a problem is recorded).
fn resolve_mux(
    dbc: &Dbc,
    m: &can_dbc::Message,
    kept: &[&can_dbc::Signal],
    signals: &mut Vec<Signal>,
    problems: &mut Problems<'_>,
    sig_loc: &dyn Fn(&str) -> Option<(usize, usize)>,
    ix: &LineIndex,
) {
    let muxors: Vec<usize> = (0..signals.len())
        .filter(|&i| signals[i].is_multiplexor)
        .collect();
    let ext: Vec<&can_dbc::ExtendedMultiplex> = dbc
        .extended_multiplex
        .iter()
        .filter(|e| e.message_id == m.id)
        .collect();
    let mut drop = vec![false; signals.len()];
    for i in 0..signals.len() {
        let name = signals[i].name.clone();
        let loc = sig_loc(&name);
        let entries: Vec<&&can_dbc::ExtendedMultiplex> =
            ext.iter().filter(|e| e.signal_name == name).collect();
        let cond = if let Some(first) = entries.first() {
            let mux_name = &first.multiplexor_signal_name;
            let line = ix
                .mul_val
                .get(&(dbc_raw(m.id), name.clone()))
                .map(|&l| (l, 1))
                .or(loc);
            if entries
                .iter()
                .any(|e| &e.multiplexor_signal_name != mux_name)
            {
                problems.add(line, format!("message {}: signal {name} has SG_MUL_VAL_ lines naming different multiplexors", m.name));
                drop[i] = true;
                continue;
            }
            let Some(mi) = signals.iter().position(|s| &s.name == mux_name) else {
                // Reported by the SG_MUL_VAL_ check of the file.
                drop[i] = true;
                continue;
            };
            if !signals[mi].is_multiplexor {
                problems.add(line, format!("message {}: SG_MUL_VAL_ makes {mux_name} the multiplexor of {name}, but {mux_name} is not marked M", m.name));
            }
            let ranges: Vec<(u64, u64)> = entries
                .iter()
                .flat_map(|e| e.mappings.iter().map(|r| (r.min_value, r.max_value)))
                .collect();
            Some(MuxCondition {
                multiplexor: mi,
                ranges,
            })
        } else {
            let value = kept.get(i).and_then(|s| match s.multiplexer_indicator {
                MultiplexIndicator::MultiplexedSignal(v)
                | MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => Some(v),
                _ => None,
            });
            match value {
                None => None,
                Some(v) => {
                    let candidates: Vec<usize> =
                        muxors.iter().copied().filter(|&j| j != i).collect();
                    match candidates.as_slice() {
                        [only] => Some(MuxCondition {
                            multiplexor: *only,
                            ranges: vec![(v, v)],
                        }),
                        [] => {
                            problems.add(loc, format!("message {}: signal {name} is multiplexed (m{v}) but the message has no multiplexor (M)", m.name));
                            drop[i] = true;
                            continue;
                        }
                        _ => {
                            problems.add(loc, format!("message {}: signal {name} is multiplexed (m{v}) but the message has several multiplexors and no SG_MUL_VAL_ says which one", m.name));
                            drop[i] = true;
                            continue;
                        }
                    }
                }
            }
        };
        if let Some(c) = &cond
            && matches!(
                signals[c.multiplexor].value_type,
                ValueType::Float32 | ValueType::Float64
            )
        {
            problems.add(
                loc,
                format!(
                    "message {}: multiplexor {} is a float signal",
                    m.name, signals[c.multiplexor].name
                ),
            );
            drop[i] = true;
            continue;
        }
        signals[i].mux = cond;
    }
    if drop.iter().any(|&d| d) {
        remove_signals(signals, &drop);
    }
}

/// Removes the flagged signals and renumbers the multiplexor references; signals whose
/// multiplexor was removed go too.
fn remove_signals(signals: &mut Vec<Signal>, drop: &[bool]) {
    let mut drop = drop.to_vec();
    loop {
        let mut changed = false;
        for i in 0..signals.len() {
            if !drop[i]
                && let Some(c) = &signals[i].mux
                && drop[c.multiplexor]
            {
                drop[i] = true;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let mut new_index = vec![usize::MAX; signals.len()];
    let mut n = 0;
    for (i, d) in drop.iter().enumerate() {
        if !d {
            new_index[i] = n;
            n += 1;
        }
    }
    let old = std::mem::take(signals);
    for (i, mut s) in old.into_iter().enumerate() {
        if drop[i] {
            continue;
        }
        if let Some(c) = &mut s.mux {
            c.multiplexor = new_index[c.multiplexor];
        }
        signals.push(s);
    }
}

/// Decode order: each multiplexor before the signals it selects. A multiplexing cycle is a
/// problem; the signals in it are then decoded as never present.
fn mux_order(
    signals: &[Signal],
    msg: &str,
    problems: &mut Problems<'_>,
    sig_loc: &dyn Fn(&str) -> Option<(usize, usize)>,
) -> Vec<usize> {
    let n = signals.len();
    let mut depth = vec![0usize; n];
    for i in 0..n {
        let mut d = 0;
        let mut cur = i;
        while let Some(c) = &signals[cur].mux {
            d += 1;
            cur = c.multiplexor;
            if d > n {
                break;
            }
        }
        if d > n {
            problems.add(
                sig_loc(&signals[i].name),
                format!(
                    "message {msg}: signal {} is in a multiplexing cycle",
                    signals[i].name
                ),
            );
        }
        depth[i] = d;
    }
    let mut order: Vec<usize> = (0..n).filter(|&i| depth[i] <= n).collect();
    order.sort_by_key(|&i| depth[i]);
    order
}

/// The multiplexor conditions a signal depends on, nearest first.
fn chain(signals: &[Signal], i: usize) -> Vec<(usize, &[(u64, u64)])> {
    let mut out = Vec::new();
    let mut cur = i;
    while let Some(c) = &signals[cur].mux {
        out.push((c.multiplexor, c.ranges.as_slice()));
        cur = c.multiplexor;
        if out.len() > signals.len() {
            break;
        }
    }
    out
}

fn ranges_intersect(a: &[(u64, u64)], b: &[(u64, u64)]) -> bool {
    a.iter()
        .any(|&(lo, hi)| b.iter().any(|&(l2, h2)| lo <= h2 && l2 <= hi))
}

/// Two signals can be in the same frame unless some multiplexor selects them with disjoint
/// values.
fn can_coexist(signals: &[Signal], a: usize, b: usize) -> bool {
    let ca = chain(signals, a);
    let cb = chain(signals, b);
    for (ma, ra) in &ca {
        for (mb, rb) in &cb {
            if ma == mb && !ranges_intersect(ra, rb) {
                return false;
            }
        }
    }
    true
}

fn check_overlaps(
    signals: &[Signal],
    msg: &str,
    problems: &mut Problems<'_>,
    sig_loc: &dyn Fn(&str) -> Option<(usize, usize)>,
) {
    let occ: Vec<[u64; 8]> = signals.iter().map(|s| s.layout.occupied()).collect();
    for j in 0..signals.len() {
        for i in 0..j {
            let overlap = (0..8).any(|k| occ[i][k] & occ[j][k] != 0);
            if overlap && can_coexist(signals, i, j) {
                problems.add(
                    sig_loc(&signals[j].name),
                    format!(
                        "message {msg}: signal {} overlaps signal {}",
                        signals[j].name, signals[i].name
                    ),
                );
            }
        }
    }
}

/// Merges compiled files into one database; duplicate IDs and names across (or within) files
/// are problems.
pub(super) fn merge(parts: Vec<Part>, opts: &LoadOptions) -> Result<Database, DbcError> {
    let mut db = Database {
        std_index: vec![0; 0x800],
        ..Database::default()
    };
    let mut errors = Vec::new();
    for part in parts {
        db.warnings.extend(part.warnings);
        for (m, line) in part.messages.into_iter().zip(part.lines) {
            let clash = db
                .message_by_id(m.id)
                .map(|o| {
                    (
                        format!("ID 0x{:X}", m.id.raw()),
                        o.name.clone(),
                        o.source.clone(),
                    )
                })
                .or_else(|| {
                    db.message_by_name(&m.name)
                        .map(|o| ("name".to_string(), o.name.clone(), o.source.clone()))
                });
            if let Some((what, other, other_file)) = clash {
                errors.push(Diagnostic {
                    file: m.source.clone(),
                    line,
                    column: None,
                    message: format!(
                        "message {}: {what} is already used by message {other} (in {other_file})",
                        m.name
                    ),
                });
                continue;
            }
            let idx = db.messages.len() as u32 + 1;
            match m.id {
                CanId::Standard(s) => db.std_index[usize::from(s)] = idx,
                CanId::Extended(e) => {
                    db.ext_index.insert(e, idx);
                }
            }
            db.by_name.insert(m.name.clone(), idx - 1);
            db.max_signals = db.max_signals.max(m.signals.len());
            db.messages.push(m);
        }
    }
    if !errors.is_empty() {
        if opts.lenient {
            db.warnings.extend(errors);
        } else {
            return Err(DbcError::Semantic(errors));
        }
    }
    Ok(db)
}
