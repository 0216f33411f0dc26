//! The `cangate` binary: parse the command line, set up logging, dispatch, map errors to
//! exit codes (docs/ARCHITECTURE.md, "Exit codes": 0 done, 1 runtime failure, 2 bad
//! usage/config/DBC, 3 protective stop, 4 emergency stop).

use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::EnvFilter;

use cangate::app::cli::{Cli, Command};
use cangate::app::{self, UsageError};
use cangate::exit;

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() {
                exit::USAGE
            } else {
                exit::OK
            });
        }
    };
    let filter = EnvFilter::try_from_default_env().or_else(|_| EnvFilter::try_new(&cli.log_level));
    let filter = match filter {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: --log-level '{}': {e}", cli.log_level);
            return ExitCode::from(exit::USAGE);
        }
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();

    let result = match &cli.command {
        Command::Sim(a) => app::sim::run(a),
        Command::Run(a) => app::run::run(a),
        Command::Check(a) => app::check::run(a),
        // decode and encode return Err only for their input (DBC, flags, values); a bad log
        // line is reported by decode itself with exit code 1.
        Command::Decode(a) => {
            app::decode::run(a).map_err(|e| anyhow::Error::new(UsageError(message(&e))))
        }
        Command::Encode(a) => {
            app::encode::run(a).map_err(|e| anyhow::Error::new(UsageError(message(&e))))
        }
        // Every failure of `model` is about its input: a bad file, flag or vector.
        Command::Model(a) => {
            app::model::run(a).map_err(|e| anyhow::Error::new(UsageError(message(&e))))
        }
        Command::Record(a) => app::record::run(a),
        Command::Replay(a) => app::replay::run(a),
        Command::Resim(a) => app::resim::run(a),
        Command::Convert(a) => app::convert::run(a),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(err) => {
            // A closed stdout (`cangate decode ... | head`) is not a failure.
            if err.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return ExitCode::from(exit::OK);
            }
            eprintln!("error: {}", message(&err));
            let usage = err
                .chain()
                .any(|c| c.downcast_ref::<UsageError>().is_some());
            ExitCode::from(if usage { exit::USAGE } else { exit::RUNTIME })
        }
    }
}

/// The error and its causes, `: `-separated as `{:#}` writes them, leaving out a cause whose
/// text the message already ends with: the library's errors name their cause in their own
/// text and also keep it as the `source` (for the chain walk above).
fn message(err: &anyhow::Error) -> String {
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

#[cfg(test)]
mod tests {
    use super::message;

    #[derive(Debug, thiserror::Error)]
    #[error("out.mcap: {source}")]
    struct Named {
        source: std::io::Error,
    }

    #[test]
    fn a_cause_the_message_already_names_is_not_repeated() {
        let io = std::io::Error::from(std::io::ErrorKind::StorageFull);
        let text = io.to_string();
        let e = anyhow::Error::new(Named { source: io });
        assert_eq!(message(&e), format!("out.mcap: {text}"));
        let e = e.context("recording");
        assert_eq!(message(&e), format!("recording: out.mcap: {text}"));
        let plain = anyhow::anyhow!("inner").context("outer");
        assert_eq!(message(&plain), format!("{plain:#}"));
    }
}
