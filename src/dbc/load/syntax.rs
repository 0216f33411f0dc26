//! can-dbc's errors as located diagnostics.
//!
//! can-dbc reports grammar errors through Pest, with a line and a column. Its other errors
//! (a number that does not fit, a message ID out of range, an unknown multiplex indicator)
//! carry only the offending text; [`locate`] finds that text in the file, and when it occurs
//! more than once, finds which occurrence can-dbc stopped at by parsing again with some of
//! them replaced.

use std::panic::{AssertUnwindSafe, catch_unwind};

use can_dbc::Dbc;

use crate::can::candump::shorten;
use crate::dbc::error::{DbcError, Diagnostic};

/// Texts longer than this are located by their first occurrence only (each re-parse costs a
/// whole parse).
const REPARSE_MAX: usize = 1 << 20;

/// Runs can-dbc on the text, turning its errors and panics into [`DbcError::Syntax`].
pub(super) fn parse(text: &str, file: &str) -> Result<Dbc, DbcError> {
    match try_parse(text) {
        Ok(dbc) => Ok(dbc),
        Err(Failure::Error(e)) => Err(DbcError::Syntax(syntax_error(text, file, &e))),
        Err(Failure::Panic(what)) => Err(DbcError::Syntax(Diagnostic {
            file: file.to_string(),
            line: None,
            column: None,
            message: format!("the DBC parser failed on this file (can-dbc panicked: {what})"),
        })),
    }
}

enum Failure {
    Error(can_dbc::DbcError),
    Panic(String),
}

fn try_parse(text: &str) -> Result<Dbc, Failure> {
    match catch_unwind(AssertUnwindSafe(|| Dbc::try_from(text))) {
        Ok(Ok(dbc)) => Ok(dbc),
        Ok(Err(e)) => Err(Failure::Error(e)),
        Err(panic) => Err(Failure::Panic(
            panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".to_string()),
        )),
    }
}

/// Turns can-dbc's error into a located diagnostic.
fn syntax_error(text: &str, file: &str, e: &can_dbc::DbcError) -> Diagnostic {
    use can_dbc::DbcError as E;
    let diag = |at: Option<(usize, usize)>, message: String| Diagnostic {
        file: file.to_string(),
        line: at.map(|a| a.0),
        column: at.map(|a| a.1),
        message,
    };
    let token = |t: &str, what: &str| {
        let at = locate(text, t, e);
        diag(at, format!("`{}` {what}", shorten(t)))
    };
    match e {
        E::Pest(p) => {
            // pest is not a direct dependency, so read line and column from its Debug form:
            // `Pos((line, col))` or `Span((line, col), (line, col))`.
            let lc = format!("{:?}", p.line_col);
            let nums: Vec<usize> = lc
                .split(|c: char| !c.is_ascii_digit())
                .filter(|s| !s.is_empty())
                .filter_map(|s| s.parse().ok())
                .collect();
            let at = match (nums.first(), nums.get(1)) {
                (Some(&l), Some(&c)) => Some((l, c)),
                _ => None,
            };
            diag(
                at,
                format!(
                    "syntax error: {} (in `{}`)",
                    p.variant.message(),
                    excerpt(p.line().trim_end(), 80)
                ),
            )
        }
        E::InvalidUint(t) => token(t, "is not an unsigned integer of at most 64 bits"),
        E::InvalidInt(t) => token(t, "is not an integer of at most 64 bits"),
        E::InvalidFloat(t) | E::InvalidNumericValue(t) => token(t, "is not a number"),
        E::UnknownMultiplexIndicator(t) => token(
            t,
            "is not a multiplex indicator (M, m<N> or m<N>M, N at most 64 bits)",
        ),
        E::MessageIdOutOfRange(id) => token(
            &id.to_string(),
            "is not a message ID: it does not fit in 32 bits",
        ),
        other => diag(None, format!("cannot parse: {other}")),
    }
}

/// The 1-based line and column where can-dbc's error `e` about `token` is: the only
/// occurrence of the token, else the first one whose replacement by `0` makes the error go.
fn locate(text: &str, token: &str, e: &can_dbc::DbcError) -> Option<(usize, usize)> {
    let found = occurrences(text, token);
    let &first = found.first()?;
    let pos = if found.len() == 1 || text.len() > REPARSE_MAX {
        first
    } else {
        let original = e.to_string();
        // Some occurrence before `k` is the culprit iff the error stays with every occurrence
        // from `k` on replaced; find the smallest such `k` (it holds for `found.len()`).
        let still_fails = |k: usize| {
            let mut s = String::with_capacity(text.len());
            let mut last = 0;
            for &p in &found[k..] {
                s.push_str(&text[last..p]);
                s.push('0');
                last = p + token.len();
            }
            s.push_str(&text[last..]);
            matches!(try_parse(&s), Err(Failure::Error(e2)) if e2.to_string() == original)
        };
        let (mut lo, mut hi) = (1, found.len());
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if still_fails(mid) {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        found[lo - 1]
    };
    let before = &text[..pos];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    Some((line, text[line_start..pos].chars().count() + 1))
}

/// Byte offsets of `token` in `text` where it stands as a whole word (not inside a longer
/// number or name).
fn occurrences(text: &str, token: &str) -> Vec<usize> {
    let word = |c: char| c.is_alphanumeric() || matches!(c, '_' | '.' | '-' | '+');
    if token.is_empty() {
        return Vec::new();
    }
    text.match_indices(token)
        .map(|(p, _)| p)
        .filter(|&p| {
            let before = text[..p].chars().next_back();
            let after = text[p + token.len()..].chars().next();
            !before.is_some_and(word) && !after.is_some_and(word)
        })
        .collect()
}

/// At most `n` characters of a line, with characters that do not show (control and format
/// characters such as a byte-order mark or a zero-width space) written as `\u{XXXX}`.
fn excerpt(s: &str, n: usize) -> String {
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i == n {
            out.push_str("...");
            break;
        }
        if invisible(c) {
            out.push_str(&format!("\\u{{{:04X}}}", u32::from(c)));
        } else {
            out.push(c);
        }
    }
    out
}

fn invisible(c: char) -> bool {
    c.is_control()
        || matches!(
            c,
            '\u{00AD}'
                | '\u{200B}'..='\u{200F}'
                | '\u{2028}'..='\u{202E}'
                | '\u{2060}'..='\u{2064}'
                | '\u{FEFF}'
        )
}
