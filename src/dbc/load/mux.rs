//! Multiplexing: each signal's [`MuxCondition`] from the `m<N>` indicators and `SG_MUL_VAL_`
//! lines, the decode order (multiplexors first), and the overlap check that multiplexing
//! relaxes.

use can_dbc::{Dbc, MultiplexIndicator};

use super::{LineIndex, Problems, dbc_raw};
use crate::dbc::{MuxCondition, Signal, ValueType};

/// The signal is left out (the problem is recorded).
struct Dropped;

/// Fills in [`Signal::mux`] from the `m<N>` indicators and `SG_MUL_VAL_` lines. Signals whose
/// multiplexor cannot be found are removed (after a problem is recorded).
pub(super) fn resolve_mux(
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
        let cond = if entries.is_empty() {
            indicated_condition(m, kept, &muxors, i, &name, loc, problems)
        } else {
            extended_condition(m, &entries, signals, &name, loc, ix, problems)
        };
        let Ok(cond) = cond else {
            drop[i] = true;
            continue;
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

/// The condition the `SG_MUL_VAL_` lines of signal `name` give (they must all name the same
/// multiplexor).
fn extended_condition(
    m: &can_dbc::Message,
    entries: &[&&can_dbc::ExtendedMultiplex],
    signals: &[Signal],
    name: &str,
    loc: Option<(usize, usize)>,
    ix: &LineIndex,
    problems: &mut Problems<'_>,
) -> Result<Option<MuxCondition>, Dropped> {
    let Some(first) = entries.first() else {
        return Ok(None);
    };
    let mux_name = &first.multiplexor_signal_name;
    let line = ix
        .mul_val
        .get(&(dbc_raw(m.id), name.to_string()))
        .map(|&l| (l, 1))
        .or(loc);
    if entries
        .iter()
        .any(|e| &e.multiplexor_signal_name != mux_name)
    {
        problems.add(
            line,
            format!(
                "message {}: signal {name} has SG_MUL_VAL_ lines naming different multiplexors",
                m.name
            ),
        );
        return Err(Dropped);
    }
    let Some(mi) = signals.iter().position(|s| &s.name == mux_name) else {
        // Reported by the SG_MUL_VAL_ check of the file.
        return Err(Dropped);
    };
    if !signals[mi].is_multiplexor {
        problems.add(line, format!("message {}: SG_MUL_VAL_ makes {mux_name} the multiplexor of {name}, but {mux_name} is not marked M", m.name));
    }
    let ranges: Vec<(u64, u64)> = entries
        .iter()
        .flat_map(|e| e.mappings.iter().map(|r| (r.min_value, r.max_value)))
        .collect();
    Ok(Some(MuxCondition {
        multiplexor: mi,
        ranges,
    }))
}

/// The condition the `m<N>` indicator of signal `i` gives (with the message's only
/// multiplexor), `None` when it is not multiplexed.
fn indicated_condition(
    m: &can_dbc::Message,
    kept: &[&can_dbc::Signal],
    muxors: &[usize],
    i: usize,
    name: &str,
    loc: Option<(usize, usize)>,
    problems: &mut Problems<'_>,
) -> Result<Option<MuxCondition>, Dropped> {
    let value = kept.get(i).and_then(|s| match s.multiplexer_indicator {
        MultiplexIndicator::MultiplexedSignal(v)
        | MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => Some(v),
        _ => None,
    });
    match value {
        None => Ok(None),
        Some(v) => {
            let candidates: Vec<usize> = muxors.iter().copied().filter(|&j| j != i).collect();
            match candidates.as_slice() {
                [only] => Ok(Some(MuxCondition {
                    multiplexor: *only,
                    ranges: vec![(v, v)],
                })),
                [] => {
                    problems.add(loc, format!("message {}: signal {name} is multiplexed (m{v}) but the message has no multiplexor (M)", m.name));
                    Err(Dropped)
                }
                _ => {
                    problems.add(loc, format!("message {}: signal {name} is multiplexed (m{v}) but the message has several multiplexors and no SG_MUL_VAL_ says which one", m.name));
                    Err(Dropped)
                }
            }
        }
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
pub(super) fn mux_order(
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

pub(super) fn check_overlaps(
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
