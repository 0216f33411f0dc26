//! Errors of the DBC loader and of the codec.

use std::fmt;

/// One problem in a DBC file, located as precisely as we can.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Diagnostic {
    /// The file (or the source name given to [`super::Database::parse`]).
    pub file: String,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// 1-based column, when known.
    pub column: Option<usize>,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for Diagnostic {
    /// `file:line:column: message`, leaving out what is unknown.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.file)?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
            if let Some(c) = self.column {
                write!(f, ":{c}")?;
            }
        }
        write!(f, ": {}", self.message)
    }
}

/// Why a DBC file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum DbcError {
    /// The file could not be read, is not a regular file, or is too large. Its text names the
    /// file and the cause, once: the cause is also the [`std::error::Error::source`], for
    /// callers that walk the chain (the binary leaves out a cause the text already ends with).
    #[error(transparent)]
    Read(#[from] crate::files::ReadError),
    /// The text is not DBC (can-dbc's grammar rejected it, or can-dbc failed on it).
    #[error("{0}")]
    Syntax(Diagnostic),
    /// The file parses, but describes something impossible (overlapping signals, duplicate IDs,
    /// ...). Every problem found is listed; the first is the headline.
    #[error("{}", join(.0))]
    Semantic(Vec<Diagnostic>),
}

fn join(d: &[Diagnostic]) -> String {
    let v: Vec<String> = d.iter().map(ToString::to_string).collect();
    v.join("\n")
}

impl DbcError {
    /// The problems, with their locations (empty when the file could not be read).
    pub fn diagnostics(&self) -> &[Diagnostic] {
        match self {
            DbcError::Read(_) => &[],
            DbcError::Syntax(d) => std::slice::from_ref(d),
            DbcError::Semantic(v) => v,
        }
    }
}

/// Why a frame could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The payload length is not the one the DBC gives for the message.
    #[error("frame has {got} bytes, but the DBC says {expected}")]
    WrongLength { expected: usize, got: usize },
    /// No message in the database has the frame's ID.
    #[error("no message with this ID in the DBC")]
    UnknownId,
}

/// Why signal values could not be encoded into a frame.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EncodeError {
    #[error("message {message} has no signal named '{signal}'")]
    UnknownSignal { message: String, signal: String },
    #[error("signal index {index} is out of range for message {message}")]
    BadIndex { message: String, index: usize },
    #[error("signal {signal} is given twice")]
    Duplicate { signal: String },
    #[error("signal {signal}: {value} is not a finite number")]
    NotFinite { signal: String, value: f64 },
    #[error("signal {signal}: {value} does not fit in {bits} bits; allowed {min} ..= {max}")]
    OutOfRange {
        signal: String,
        value: f64,
        bits: u32,
        min: f64,
        max: f64,
    },
    #[error("signal {signal}: '{choice}' is not one of its choices ({known})")]
    UnknownChoice {
        signal: String,
        choice: String,
        known: String,
    },
    #[error(
        "signal {signal} is not sent when multiplexor {multiplexor} is {value}; \
         it selects a different branch"
    )]
    WrongBranch {
        signal: String,
        multiplexor: String,
        value: String,
    },
    #[error("missing signals: {}", .0.join(", "))]
    Missing(Vec<String>),
}
