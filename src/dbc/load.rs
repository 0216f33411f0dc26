//! can-dbc AST → checked, compiled [`Message`]s.
//!
//! can-dbc locates syntax errors (its Pest error has line and column). For semantic problems
//! the AST has no positions, so [`LineIndex`] scans the text once for the `BO_`, `SG_`,
//! `SG_MUL_VAL_` and `SIG_VALTYPE_` lines.

mod messages;
mod mux;

use std::borrow::Cow;
use std::collections::HashMap;
use std::panic::{AssertUnwindSafe, catch_unwind};

use can_dbc::{Dbc, MessageId};

use super::error::{DbcError, Diagnostic};
use super::{Database, LoadOptions, Message};
use crate::can::CanId;
use messages::compile_message;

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

/// The raw number of a DBC message ID (with bit 31 for extended IDs).
fn dbc_raw(id: MessageId) -> u64 {
    u64::from(id.raw())
}

/// Parses and compiles one DBC text. Never panics: a panic inside can-dbc becomes an error.
pub(super) fn compile(text: &str, file: &str, opts: &LoadOptions) -> Result<Part, DbcError> {
    let dbc = parse(text, file)?;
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
    check_mul_val_refs(&dbc, &ix, &mut problems);
    if !opts.lenient && !problems.list.is_empty() {
        return Err(DbcError::Semantic(problems.list));
    }
    Ok(Part {
        messages,
        lines,
        warnings: problems.list,
    })
}

/// Runs can-dbc on the text, turning its errors and panics into [`DbcError::Syntax`].
fn parse(text: &str, file: &str) -> Result<Dbc, DbcError> {
    let parsed = catch_unwind(AssertUnwindSafe(|| Dbc::try_from(text)));
    match parsed {
        Ok(Ok(dbc)) => Ok(dbc),
        Ok(Err(e)) => Err(DbcError::Syntax(syntax_error(file, &e))),
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".to_string());
            Err(DbcError::Syntax(Diagnostic {
                file: file.to_string(),
                line: None,
                column: None,
                message: format!("the DBC parser failed on this file (can-dbc panicked: {what})"),
            }))
        }
    }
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
