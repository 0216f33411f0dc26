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
pub mod convert;
pub mod decode;
pub mod encode;
pub mod model;
pub mod realtime;
pub mod record;
pub mod replay;
pub mod resim;
pub mod run;
pub mod sim;
pub mod summary;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Completes on Ctrl-C or SIGTERM (the commands that run until stopped end cleanly on either).
pub async fn shutdown_signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = term => {}
    }
}

/// Bad usage, a bad file or a bad config: exit code 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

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
}
