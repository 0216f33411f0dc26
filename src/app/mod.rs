//! The command layer (the composition root): one file per subcommand, the thin shells that
//! read files and open buses, decide whether the simulated robot is attached, and call the
//! pure cores; [`cli`] holds the clap definitions, [`summary`] the run summary and
//! [`realtime`] the real-time setup of the threads that keep time.
//!
//! Each `run` returns the exit code (see [`crate::exit`]); an error wrapped in [`UsageError`]
//! means the user's input was wrong (exit 2, nothing was sent to any bus), any other error is
//! a runtime failure (exit 1).

pub mod check;
pub mod cli;
pub mod config_cmd;
pub mod convert;
pub mod decode;
pub mod drive;
pub mod encode;
pub mod live;
pub mod model;
pub mod monitor;
pub mod realtime;
pub mod record;
pub mod replay;
pub mod report;
pub mod resim;
pub mod run;
pub mod sim;
pub mod stats;
pub mod summary;
pub mod zenoh;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A signal that asks a command that runs until stopped for a controlled stop: Ctrl-C
/// (SIGINT), SIGTERM, SIGHUP (the terminal or the SSH session closed) or SIGQUIT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopSignal {
    Int,
    Term,
    Hup,
    Quit,
}

impl StopSignal {
    /// Every one, in the order of their numbers.
    pub const ALL: [StopSignal; 4] = [
        StopSignal::Hup,
        StopSignal::Int,
        StopSignal::Quit,
        StopSignal::Term,
    ];

    /// The signal's name (`SIGTERM`).
    pub fn name(self) -> &'static str {
        match self {
            StopSignal::Int => "SIGINT",
            StopSignal::Term => "SIGTERM",
            StopSignal::Hup => "SIGHUP",
            StopSignal::Quit => "SIGQUIT",
        }
    }

    /// The signal's number.
    pub fn number(self) -> i32 {
        match self {
            StopSignal::Int => libc::SIGINT,
            StopSignal::Term => libc::SIGTERM,
            StopSignal::Hup => libc::SIGHUP,
            StopSignal::Quit => libc::SIGQUIT,
        }
    }

    /// The one with this number.
    pub fn from_number(n: i32) -> Option<StopSignal> {
        Self::ALL.into_iter().find(|s| s.number() == n)
    }
}

/// Completes on SIGINT (Ctrl-C), SIGTERM, SIGHUP or SIGQUIT, with the one that came (the
/// commands that run until stopped end cleanly on each).
pub async fn shutdown_signal() -> StopSignal {
    use tokio::signal::unix::{SignalKind, signal};
    async fn one(kind: SignalKind) {
        match signal(kind) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    }
    tokio::select! {
        () = one(SignalKind::interrupt()) => StopSignal::Int,
        () = one(SignalKind::terminate()) => StopSignal::Term,
        () = one(SignalKind::hangup()) => StopSignal::Hup,
        () = one(SignalKind::quit()) => StopSignal::Quit,
    }
}

/// The error and its causes, `: `-separated as `{:#}` writes them, leaving out a cause whose
/// text the message already ends with: the library's errors name their cause in their own
/// text and also keep it as the `source` (for the chain walk in `main`).
pub fn message(err: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if msg.is_empty() {
            msg = text;
        } else if !msg.ends_with(&text) {
            msg.push_str(": ");
            msg.push_str(&text);
        }
    }
    msg
}

/// Bad usage, a bad file or a bad config: exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Writing a command's output failed (exit 1; a closed stdout, `BrokenPipe`, is exit 0). The
/// I/O error stays the source, so the binary sees its kind.
#[derive(Debug, thiserror::Error)]
#[error("writing the output: {0}")]
pub struct OutputError(#[source] pub std::io::Error);

/// Refuses a `--bus` name that a candump line cannot carry: empty, or with a space or a
/// control character in it (cangate's own reader, like candump's, splits a line at spaces).
pub fn check_bus_name(name: &str) -> anyhow::Result<()> {
    if name.is_empty() {
        return Err(usage("--bus: the interface name is empty"));
    }
    if let Some(c) = name.chars().find(|c| c.is_whitespace() || c.is_control()) {
        return Err(usage(format!(
            "--bus {name:?}: an interface name cannot hold {c:?} (a candump line splits at spaces)"
        )));
    }
    Ok(())
}

/// `text` as it is, or cut to its first 40 characters and its length when longer (a token
/// echoed in an error message).
pub fn cut(text: &str) -> String {
    match text.char_indices().nth(40) {
        None => text.to_string(),
        Some((at, _)) => format!("{}… ({} bytes)", &text[..at], text.len()),
    }
}

/// A `--fault` that does not parse, or that names something the robot does not have: bad
/// usage, with the spec (cut when long) and why.
pub fn fault_usage(spec: &str, why: &crate::sim::SimError) -> anyhow::Error {
    match why {
        crate::sim::SimError::Fault { what, .. } => {
            usage(format!("--fault '{}': {}", cut(spec), cut_tail(what)))
        }
        other => usage(format!("--fault '{}': {other}", cut(spec))),
    }
}

/// `what` with any token of more than 40 characters in it cut (see [`cut`]).
fn cut_tail(what: &str) -> String {
    what.split(' ').map(cut).collect::<Vec<_>>().join(" ")
}

/// Shorthand for a usage error.
pub fn usage(msg: impl Into<String>) -> anyhow::Error {
    UsageError(msg.into()).into()
}

/// A progress bar on stderr, drawn only when stderr is a terminal.
pub fn progress_bar(total: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
    let tmpl = format!("{what} [{{bar:30}}] {{percent:>3}}% {{msg}} eta {{eta}}");
    if let Ok(style) = ProgressStyle::with_template(&tmpl) {
        pb.set_style(style.progress_chars("=> "));
    }
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        pb.set_draw_target(ProgressDrawTarget::hidden());
    }
    pb
}

/// Parses an `ID:MASK` filter (hex, optional 0x; an ID of more than 3 digits or above 0x7FF
/// selects 29-bit IDs; a leading `~` inverts it).
pub fn parse_filter(s: &str) -> Result<crate::can::Filter, String> {
    let (inverted, body) = match s.strip_prefix('~') {
        Some(rest) => (true, rest),
        None => (false, s),
    };
    let (id_s, mask_s) = body
        .split_once(':')
        .ok_or_else(|| format!("filter '{s}': expected ID:MASK in hex, e.g. 120:7F0"))?;
    let hex = |t: &str| {
        let t = t.trim_start_matches("0x").trim_start_matches("0X");
        u32::from_str_radix(t, 16).map_err(|_| format!("filter '{s}': '{t}' is not a hex number"))
    };
    let id = hex(id_s)?;
    let mask = hex(mask_s)?;
    let digits = id_s.trim_start_matches("0x").trim_start_matches("0X").len();
    let extended = digits > 3 || id > 0x7FF;
    if id > 0x1FFF_FFFF {
        return Err(format!("filter '{s}': ID 0x{id:X} is beyond 29 bits"));
    }
    Ok(crate::can::Filter {
        id,
        mask,
        extended,
        inverted,
    })
}

/// Writes a command's report to stdout; a closed stdout (`| head`) comes back as the
/// `BrokenPipe` error the binary treats as a normal end.
pub fn emit(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut o = std::io::stdout().lock();
    o.write_all(text.as_bytes())?;
    o.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_parse_with_kind_and_inversion() {
        let f = parse_filter("120:7F0").expect("valid");
        assert_eq!(
            (f.id, f.mask, f.extended, f.inverted),
            (0x120, 0x7F0, false, false)
        );
        let e = parse_filter("~0x00000120:1FFFFFFF").expect("valid");
        assert!(e.extended && e.inverted);
        assert!(parse_filter("120").is_err());
        assert!(parse_filter("xyz:1").is_err());
        assert!(parse_filter("30000000:1").is_err());
    }

    #[test]
    fn bus_names_a_candump_line_cannot_carry_are_refused() {
        for bad in ["", "a b", " can0", "can0\t", "can\u{1}0"] {
            let e = check_bus_name(bad).expect_err(bad);
            assert!(e.is::<UsageError>(), "{bad:?}: {e}");
        }
        for good in ["can0", "vcan1", "robot-a", "can.0"] {
            assert!(check_bus_name(good).is_ok(), "{good}");
        }
    }

    #[test]
    fn a_long_token_is_cut_with_its_length() {
        assert_eq!(cut("estop@1"), "estop@1");
        let long = "x".repeat(100_000);
        assert_eq!(cut(&long), format!("{}… (100000 bytes)", "x".repeat(40)));
        // Characters, not bytes: no cut inside a UTF-8 sequence.
        let wide = "é".repeat(50);
        assert_eq!(cut(&wide), format!("{}… (100 bytes)", "é".repeat(40)));
    }

    #[test]
    fn the_stop_signals_round_trip_by_number() {
        for s in StopSignal::ALL {
            assert_eq!(StopSignal::from_number(s.number()), Some(s));
        }
        assert_eq!(StopSignal::Hup.name(), "SIGHUP");
        assert_eq!(StopSignal::from_number(0), None);
    }
}
