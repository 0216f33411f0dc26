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

/// How many multiplexors stand above each signal (0 for one not multiplexed); `None` for a
/// signal in a multiplexing cycle or below one. Linear in the number of signals.
fn depths(signals: &[Signal]) -> Vec<Option<usize>> {
    /// Not yet visited, on the path being walked, or done.
    #[derive(Clone, Copy, PartialEq)]
    enum State {
        New,
        OnPath,
        Done(Option<usize>),
    }
    let mut state = vec![State::New; signals.len()];
    let mut path = Vec::new();
    for i in 0..signals.len() {
        let mut cur = i;
        // Walk up until a signal whose depth is known, a root, or a signal already on the path.
        let top = loop {
            match state[cur] {
                State::Done(d) => break d,
                State::OnPath => break None,
                State::New => {}
            }
            state[cur] = State::OnPath;
            path.push(cur);
            match &signals[cur].mux {
                Some(c) if c.multiplexor < signals.len() => cur = c.multiplexor,
                Some(_) => break None,
                None => {
                    path.pop();
                    state[cur] = State::Done(Some(0));
                    break Some(0);
                }
            }
        };
        let mut d = top;
        while let Some(j) = path.pop() {
            d = d.map(|d| d + 1);
            state[j] = State::Done(d);
        }
    }
    state
        .into_iter()
        .map(|s| match s {
            State::Done(d) => d,
            _ => None,
        })
        .collect()
}

/// Decode order: each multiplexor before the signals it selects. A multiplexing cycle is a
/// problem; the signals in it are then decoded as never present.
pub(super) fn mux_order(
    signals: &[Signal],
    msg: &str,
    problems: &mut Problems<'_>,
    sig_loc: &dyn Fn(&str) -> Option<(usize, usize)>,
) -> Vec<usize> {
    let depth = depths(signals);
    for (s, d) in signals.iter().zip(&depth) {
        if d.is_none() {
            problems.add(
                sig_loc(&s.name),
                format!(
                    "message {msg}: signal {} is in a multiplexing cycle",
                    s.name
                ),
            );
        }
    }
    let mut order: Vec<usize> = (0..signals.len()).filter(|&i| depth[i].is_some()).collect();
    order.sort_by_key(|&i| depth[i]);
    order
}

fn ranges_intersect(a: &[(u64, u64)], b: &[(u64, u64)]) -> bool {
    a.iter()
        .any(|&(lo, hi)| b.iter().any(|&(l2, h2)| lo <= h2 && l2 <= hi))
}

/// The multiplexing tree of a message, for the overlap check.
struct Tree<'a> {
    signals: &'a [Signal],
    depth: Vec<Option<usize>>,
}

impl Tree<'_> {
    fn parent(&self, i: usize) -> Option<usize> {
        self.signals[i].mux.as_ref().map(|c| c.multiplexor)
    }

    /// Two signals can be in the same frame unless, where their multiplexor chains part, the
    /// common multiplexor selects them with disjoint values (a signal and a multiplexor above
    /// it always can). Walks the two chains once, without allocating.
    fn can_coexist(&self, a: usize, b: usize) -> bool {
        let (Some(mut da), Some(mut db)) = (self.depth[a], self.depth[b]) else {
            return false;
        };
        let (mut x, mut y) = (a, b);
        while da > db {
            x = self.parent(x).unwrap_or(x);
            da -= 1;
        }
        while db > da {
            y = self.parent(y).unwrap_or(y);
            db -= 1;
        }
        if x == y {
            return true;
        }
        loop {
            match (self.parent(x), self.parent(y)) {
                (Some(p), Some(q)) if p == q => {
                    let range =
                        |i: usize| self.signals[i].mux.as_ref().map(|c| c.ranges.as_slice());
                    return ranges_intersect(range(x).unwrap_or(&[]), range(y).unwrap_or(&[]));
                }
                (Some(p), Some(q)) => (x, y) = (p, q),
                _ => return true,
            }
        }
    }
}

/// How many other signals an overlap message names.
const OVERLAP_NAMES: usize = 5;

/// Reports each signal that shares bits with signals defined before it (and can be in the
/// same frame) once: `signal B overlaps signal A`, or `signal E overlaps 4 other signals: A,
/// B, C, D`. Only signals in the same 8-byte word are compared; once the file's problem list
/// is full, the first overlap of a signal is enough to count it.
pub(super) fn check_overlaps(
    signals: &[Signal],
    msg: &str,
    problems: &mut Problems<'_>,
    sig_loc: &dyn Fn(&str) -> Option<(usize, usize)>,
) {
    let occ: Vec<[u64; 8]> = signals.iter().map(|s| s.layout.occupied()).collect();
    let tree = Tree {
        signals,
        depth: depths(signals),
    };
    // Signals by the 64-bit words of the payload they occupy, in signal order.
    let mut by_word: [Vec<usize>; 8] = Default::default();
    for (i, o) in occ.iter().enumerate() {
        for (k, w) in o.iter().enumerate() {
            if *w != 0 {
                by_word[k].push(i);
            }
        }
    }
    let mut seen = vec![usize::MAX; signals.len()];
    for j in 0..signals.len() {
        let detailed = !problems.full();
        let mut count = 0usize;
        let mut names: Vec<usize> = Vec::new();
        'words: for (k, w) in occ[j].iter().enumerate() {
            if *w == 0 {
                continue;
            }
            for &i in by_word[k].iter().take_while(|&&i| i < j) {
                if seen[i] == j {
                    continue;
                }
                seen[i] = j;
                let overlap = (0..8).any(|k| occ[i][k] & occ[j][k] != 0);
                if overlap && tree.can_coexist(i, j) {
                    count += 1;
                    if names.len() < OVERLAP_NAMES {
                        names.push(i);
                    }
                    if !detailed {
                        break 'words;
                    }
                }
            }
        }
        if count > 0 {
            names.sort_unstable();
            problems.add(
                sig_loc(&signals[j].name),
                overlap_text(msg, signals, j, count, &names),
            );
        }
    }
}

fn overlap_text(msg: &str, signals: &[Signal], j: usize, count: usize, names: &[usize]) -> String {
    let name = |i: &usize| signals[*i].name.as_str();
    if count == 1 {
        return format!(
            "message {msg}: signal {} overlaps signal {}",
            signals[j].name,
            names.first().map_or("", name)
        );
    }
    let list: Vec<&str> = names.iter().map(name).collect();
    let rest = if count > names.len() { ", …" } else { "" };
    format!(
        "message {msg}: signal {} overlaps {count} other signals: {}{rest}",
        signals[j].name,
        list.join(", ")
    )
}
