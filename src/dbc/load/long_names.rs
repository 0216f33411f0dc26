//! Vector long names. DBC names are at most 32 characters for Vector tools, which write longer
//! ones as attributes: `BA_ "SystemMessageLongSymbol" BO_ 9 "Long";`,
//! `BA_ "SystemSignalLongSymbol" SG_ 9 Short "Long";` and
//! `BA_ "SystemNodeLongSymbol" BU_ Short "Long";`. As cantools does, the long name becomes the
//! object's name ([`Message::name`], [`Signal::name`], [`Message::transmitter`]); the name on the
//! `BO_`/`SG_` line stays an alias that the lookups accept (`short_name`).
//!
//! A long name that is already another object's name (short or long) would make a lookup
//! ambiguous: it is a problem naming both (lenient: the object keeps its short name). An
//! attribute for an object the file does not define, or whose value is not a non-empty string,
//! changes nothing and is a warning in either mode.

use std::collections::HashMap;

use can_dbc::{AttributeValue, Dbc, MessageId};

use super::{LineIndex, Problems, dbc_raw};
use crate::dbc::Message;

pub(super) const MESSAGE_ATTR: &str = "SystemMessageLongSymbol";
pub(super) const SIGNAL_ATTR: &str = "SystemSignalLongSymbol";
pub(super) const NODE_ATTR: &str = "SystemNodeLongSymbol";

/// The object a long-name `BA_` line is about (for its line number).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub(super) enum LongKey {
    Node(String),
    Message(u64),
    Signal(u64, String),
}

/// What [`apply`] works on: one file's compiled messages, with the can-dbc ID and `BO_` line
/// of each.
pub(super) struct Compiled<'a> {
    pub messages: &'a mut [Message],
    pub ids: &'a [MessageId],
    pub lines: &'a [Option<usize>],
}

/// Applies the long names of one file. `problems` gets the collisions, `notes` the attributes
/// that change nothing.
pub(super) fn apply(
    dbc: &Dbc,
    c: Compiled<'_>,
    ix: &LineIndex,
    problems: &mut Problems<'_>,
    notes: &mut Problems<'_>,
) {
    let at = |k: &LongKey| ix.long.get(k).map(|&l| (l, 1));
    apply_nodes(dbc, &mut *c.messages, &at, problems, notes);
    let mut by_id: HashMap<u64, String> = HashMap::new();
    for a in dbc
        .attribute_values_message
        .iter()
        .filter(|a| a.name == MESSAGE_ATTR)
    {
        let raw = dbc_raw(a.message_id);
        let loc = at(&LongKey::Message(raw));
        let Some(long) = text(&a.value, MESSAGE_ATTR, loc, notes) else {
            continue;
        };
        if !dbc.messages.iter().any(|m| m.id == a.message_id) {
            notes.add(
                loc,
                format!("{MESSAGE_ATTR} for message {raw}, which is not defined; ignored"),
            );
            continue;
        }
        by_id.insert(raw, long); // the last one wins, as in cantools
    }
    let shorts: Vec<String> = c.messages.iter().map(|m| m.short_name.clone()).collect();
    let mut taken: HashMap<String, usize> = HashMap::new();
    for i in 0..c.messages.len() {
        let raw = dbc_raw(c.ids[i]);
        let Some(long) = by_id.get(&raw) else {
            continue;
        };
        let loc = at(&LongKey::Message(raw));
        let own = &shorts[i];
        let clash = shorts
            .iter()
            .enumerate()
            .find(|&(j, s)| j != i && s == long)
            .map(|(j, s)| format!("the name of message {s}{}", line_note(c.lines[j])))
            .or_else(|| {
                taken.get(long).map(|&j| {
                    format!(
                        "the long name of message {}{}",
                        shorts[j],
                        line_note(c.lines[j])
                    )
                })
            });
        match clash {
            Some(other) => problems.add(
                loc,
                format!("message {own}: its long name {long} ({MESSAGE_ATTR}) is already {other}"),
            ),
            None => {
                taken.insert(long.clone(), i);
                c.messages[i].name = long.clone();
            }
        }
    }
    apply_signals(dbc, c, &at, problems, notes);
}

/// ` (line N)` when the line is known.
fn line_note(line: Option<usize>) -> String {
    line.map(|l| format!(" (line {l})")).unwrap_or_default()
}

/// The attribute's value as a name, or a note saying why it is ignored.
fn text(
    v: &AttributeValue,
    attr: &str,
    loc: Option<(usize, usize)>,
    notes: &mut Problems<'_>,
) -> Option<String> {
    match v {
        AttributeValue::String(s) if !s.is_empty() => Some(s.clone()),
        _ => {
            notes.add(loc, format!("{attr}: the value is not a name; ignored"));
            None
        }
    }
}

type Locate<'a> = dyn Fn(&LongKey) -> Option<(usize, usize)> + 'a;

/// Node long names, applied to the messages' transmitters.
fn apply_nodes(
    dbc: &Dbc,
    messages: &mut [Message],
    at: &Locate<'_>,
    problems: &mut Problems<'_>,
    notes: &mut Problems<'_>,
) {
    let mut long_of: HashMap<&str, String> = HashMap::new();
    for a in dbc
        .attribute_values_node
        .iter()
        .filter(|a| a.name == NODE_ATTR)
    {
        let loc = at(&LongKey::Node(a.node_name.clone()));
        let Some(long) = text(&a.value, NODE_ATTR, loc, notes) else {
            continue;
        };
        if !dbc.nodes.iter().any(|n| n.0 == a.node_name) {
            notes.add(
                loc,
                format!(
                    "{NODE_ATTR} for node {}, which BU_ does not list; ignored",
                    a.node_name
                ),
            );
            continue;
        }
        long_of.insert(a.node_name.as_str(), long);
    }
    let mut taken: HashMap<String, &str> = HashMap::new();
    for n in &dbc.nodes {
        let Some(long) = long_of.get(n.0.as_str()).cloned() else {
            continue;
        };
        let other = dbc
            .nodes
            .iter()
            .find(|o| o.0 != n.0 && o.0 == long)
            .map(|o| format!("the name of node {}", o.0))
            .or_else(|| {
                taken
                    .get(long.as_str())
                    .map(|o| format!("the long name of node {o}"))
            });
        if let Some(other) = other {
            problems.add(
                at(&LongKey::Node(n.0.clone())),
                format!(
                    "node {}: its long name {long} ({NODE_ATTR}) is already {other}",
                    n.0
                ),
            );
            long_of.remove(n.0.as_str());
        } else {
            taken.insert(long, n.0.as_str());
        }
    }
    for m in messages {
        if let Some(long) = m.transmitter.as_deref().and_then(|t| long_of.get(t)) {
            m.transmitter = Some(long.clone());
        }
    }
}

/// Signal long names, within each message.
fn apply_signals(
    dbc: &Dbc,
    c: Compiled<'_>,
    at: &Locate<'_>,
    problems: &mut Problems<'_>,
    notes: &mut Problems<'_>,
) {
    let mut by_sig: HashMap<(u64, &str), String> = HashMap::new();
    for a in dbc
        .attribute_values_signal
        .iter()
        .filter(|a| a.name == SIGNAL_ATTR)
    {
        let raw = dbc_raw(a.message_id);
        let loc = at(&LongKey::Signal(raw, a.signal_name.clone()));
        let Some(long) = text(&a.value, SIGNAL_ATTR, loc, notes) else {
            continue;
        };
        match dbc.messages.iter().find(|m| m.id == a.message_id) {
            None => notes.add(
                loc,
                format!(
                    "{SIGNAL_ATTR} for signal {} of message {raw}, which is not defined; ignored",
                    a.signal_name
                ),
            ),
            Some(m) if !m.signals.iter().any(|s| s.name == a.signal_name) => notes.add(
                loc,
                format!(
                    "{SIGNAL_ATTR} for signal {}, which message {} does not have; ignored",
                    a.signal_name, m.name
                ),
            ),
            Some(_) => {
                by_sig.insert((raw, a.signal_name.as_str()), long);
            }
        }
    }
    if by_sig.is_empty() {
        return;
    }
    for (m, id) in c.messages.iter_mut().zip(c.ids) {
        let raw = dbc_raw(*id);
        let mut taken: HashMap<String, usize> = HashMap::new();
        for i in 0..m.signals.len() {
            let short = &m.signals[i].short_name;
            let Some(long) = by_sig.get(&(raw, short.as_str())) else {
                continue;
            };
            let other = m
                .signals
                .iter()
                .enumerate()
                .find(|&(j, s)| j != i && &s.short_name == long)
                .map(|(_, s)| format!("the name of signal {}", s.short_name))
                .or_else(|| {
                    taken
                        .get(long)
                        .map(|&j| format!("the long name of signal {}", m.signals[j].short_name))
                });
            match other {
                Some(other) => problems.add(
                    at(&LongKey::Signal(raw, short.clone())),
                    format!(
                        "message {}: signal {short}: its long name {long} ({SIGNAL_ATTR}) is \
                         already {other}",
                        m.name
                    ),
                ),
                None => {
                    taken.insert(long.clone(), i);
                    m.signals[i].name = long.clone();
                }
            }
        }
    }
}
