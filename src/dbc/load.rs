//! can-dbc AST → checked, compiled [`Message`]s.
//!
//! can-dbc locates syntax errors (its Pest error has line and column). For semantic problems
//! the AST has no positions, so [`LineIndex`] scans the text once for the `BO_`, `SG_`,
//! `SG_MUL_VAL_`, `SIG_VALTYPE_` and long-name `BA_` lines.

mod long_names;
mod messages;
mod mux;
mod syntax;

use std::borrow::Cow;
use std::collections::HashMap;

use can_dbc::{Dbc, MessageId};

use super::error::{DbcError, Diagnostic};
use super::{Database, LoadOptions, Message};
use crate::can::CanId;
use long_names::LongKey;
use messages::compile_message;
use syntax::parse;

/// The pseudo-message Vector tools put signals without a message into.
const INDEPENDENT_SIGNALS: &str = "VECTOR__INDEPENDENT_SIG_MSG";

/// UTF-8 if it is, else Windows-1252 (what Vector tools write); without a UTF-8 byte-order
/// mark.
pub(super) fn decode_text(bytes: &[u8]) -> Cow<'_, str> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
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
    /// Long-name `BA_` lines (the last one per object, as the last one applies).
    long: HashMap<LongKey, usize>,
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
                Some("BA_") => {
                    if let Some(key) = long_key(&trimmed[3..]) {
                        ix.long.insert(key, lineno);
                    }
                }
                _ => {}
            }
        }
        ix
    }
}

/// The object of a long-name attribute line (the text after `BA_`).
fn long_key(rest: &str) -> Option<LongKey> {
    let mut it = rest.split_whitespace();
    let attr = it.next()?.trim_matches('"');
    let (kind, a, b) = (it.next()?, it.next()?, it.next());
    match (attr, kind) {
        (long_names::NODE_ATTR, "BU_") => Some(LongKey::Node(a.to_string())),
        (long_names::MESSAGE_ATTR, "BO_") => Some(LongKey::Message(a.parse().ok()?)),
        (long_names::SIGNAL_ATTR, "SG_") => Some(LongKey::Signal(a.parse().ok()?, b?.to_string())),
        _ => None,
    }
}

/// The most problems listed per file; the rest are counted (a line `… and N more problems`).
pub(super) const MAX_PROBLEMS: usize = 100;

/// Collects problems: errors in strict mode, warnings in lenient mode. The first
/// [`MAX_PROBLEMS`] are kept, the others only counted, so a file with a million broken signals
/// costs no more memory than one with a hundred.
struct Problems<'a> {
    file: &'a str,
    list: Vec<Diagnostic>,
    more: usize,
}

impl<'a> Problems<'a> {
    fn new(file: &'a str) -> Self {
        Problems {
            file,
            list: Vec::new(),
            more: 0,
        }
    }

    fn add(&mut self, line: Option<(usize, usize)>, message: String) {
        if self.full() {
            self.more += 1;
            return;
        }
        self.list.push(Diagnostic {
            file: self.file.to_string(),
            line: line.map(|l| l.0),
            column: line.map(|l| l.1),
            message,
        });
    }

    /// No more problems are listed (later ones are only counted): a check may stop looking
    /// for details.
    fn full(&self) -> bool {
        self.list.len() >= MAX_PROBLEMS
    }

    /// The list, with a last line counting those left out.
    fn into_list(mut self) -> Vec<Diagnostic> {
        if self.more > 0 {
            self.list.push(more_problems(self.file, self.more));
        }
        self.list
    }
}

/// The line that ends a capped list: `FILE: … and N more problems`.
fn more_problems(file: &str, n: usize) -> Diagnostic {
    Diagnostic {
        file: file.to_string(),
        line: None,
        column: None,
        message: format!("… and {n} more problem{}", if n == 1 { "" } else { "s" }),
    }
}

/// The raw number of a DBC message ID (with bit 31 for extended IDs).
fn dbc_raw(id: MessageId) -> u64 {
    u64::from(id.raw())
}

/// Parses and compiles one DBC text. Never panics: a panic inside can-dbc becomes an error.
pub(super) fn compile(text: &str, file: &str, opts: &LoadOptions) -> Result<Part, DbcError> {
    // A byte-order mark (some Windows editors write one) is not part of the grammar.
    let text = text.strip_prefix('\u{FEFF}').unwrap_or(text);
    let dbc = parse(text, file)?;
    let ix = LineIndex::scan(text);
    let mut problems = Problems::new(file);
    let mut notes = Problems::new(file);
    let mut messages = Vec::new();
    let mut lines = Vec::new();
    let mut ids = Vec::new();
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
            ids.push(m.id);
        }
    }
    check_mul_val_refs(&dbc, &ix, &mut problems);
    let compiled = long_names::Compiled {
        messages: &mut messages,
        ids: &ids,
        lines: &lines,
    };
    long_names::apply(&dbc, compiled, &ix, &mut problems, &mut notes);
    let mut list = problems.into_list();
    if !opts.lenient && !list.is_empty() {
        return Err(DbcError::Semantic(list));
    }
    list.extend(notes.into_list());
    Ok(Part {
        messages,
        lines,
        warnings: list,
    })
}

/// Records the `SG_MUL_VAL_` lines that name no message or signal.
fn check_mul_val_refs(dbc: &Dbc, ix: &LineIndex, problems: &mut Problems<'_>) {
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
}

/// Merges compiled files into one database; duplicate IDs and names across (or within) files
/// are problems.
pub(super) fn merge(parts: Vec<Part>, opts: &LoadOptions) -> Result<Database, DbcError> {
    let mut db = Database {
        std_index: vec![0; 0x800],
        ..Database::default()
    };
    let mut errors = Vec::new();
    let (mut more, mut more_file) = (0, None);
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
                    let short = format!("short name {}", m.short_name);
                    [(&m.name, "name".to_string()), (&m.short_name, short)]
                        .into_iter()
                        .find_map(|(n, what)| {
                            db.message_by_name(n)
                                .map(|o| (what, o.name.clone(), o.source.clone()))
                        })
                });
            if let Some((what, other, other_file)) = clash {
                if errors.len() >= MAX_PROBLEMS {
                    more += 1;
                    more_file.get_or_insert_with(|| m.source.clone());
                    continue;
                }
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
            db.by_name.insert(m.short_name.clone(), idx - 1);
            db.max_signals = db.max_signals.max(m.signals.len());
            db.messages.push(m);
        }
    }
    if let Some(file) = more_file {
        errors.push(more_problems(&file, more));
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
