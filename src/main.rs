//! The `cangate` binary: parse the command line, set up logging, dispatch, map errors to
//! exit codes (docs/ARCHITECTURE.md, "Exit codes": 0 done, 1 runtime failure, 2 bad
//! usage/config/DBC, 3 protective stop, 4 emergency stop).

use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::EnvFilter;

use cangate::app::cli::{Cli, Command};
use cangate::app::{self, OutputError, UsageError, message};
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
        // decode, encode and model return Err for their input (DBC, flags, values, files:
        // exit 2) or for writing their output (exit 1; a closed stdout is 0); a bad log line
        // is reported by decode itself with exit code 1.
        Command::Decode(a) => app::decode::run(a).map_err(input_error),
        Command::Encode(a) => app::encode::run(a).map_err(input_error),
        Command::Model(a) => app::model::run(a).map_err(input_error),
        Command::Record(a) => app::record::run(a),
        Command::Replay(a) => app::replay::run(a),
        Command::Resim(a) => app::resim::run(a),
        Command::Convert(a) => app::convert::run(a),
        Command::Report(a) => app::report::run(a),
        Command::Drive(a) => app::drive::run(a),
        Command::Stats(a) => app::stats::run(a),
        Command::Monitor(a) => app::monitor::run(a),
        Command::Config(a) => app::config_cmd::run(a),
        Command::Fleet(a) => app::zenoh::fleet::run(a),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(err) => {
            // A closed stdout (`cangate decode ... | head`) is not a failure.
            if io_kinds(&err).any(|k| k == std::io::ErrorKind::BrokenPipe) {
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

/// The kinds of the I/O errors in `err`'s chain (a `serde_json` error that is one included).
fn io_kinds(err: &anyhow::Error) -> impl Iterator<Item = std::io::ErrorKind> + '_ {
    err.chain().filter_map(|c| {
        c.downcast_ref::<std::io::Error>()
            .map(std::io::Error::kind)
            .or_else(|| {
                c.downcast_ref::<serde_json::Error>()
                    .and_then(serde_json::Error::io_error_kind)
            })
    })
}

/// An error of a command whose every other error is about its input: bad usage (exit 2),
/// unless it is about writing the output (exit 1, or 0 for a closed stdout), which keeps its
/// I/O error in the chain. An output error is an [`OutputError`], or an I/O error that is the
/// error itself (a `write!` to stdout passed up with `?`; a file that cannot be read always
/// carries its name as context, so its I/O error is never the outermost).
fn input_error(err: anyhow::Error) -> anyhow::Error {
    if err.chain().any(|c| c.is::<OutputError>()) {
        return err;
    }
    let outermost = err.chain().next();
    if outermost.is_some_and(|c| c.is::<std::io::Error>()) {
        return match err.downcast::<std::io::Error>() {
            Ok(io) => OutputError(io).into(),
            Err(err) => err,
        };
    }
    if outermost.is_some_and(|c| c.is::<serde_json::Error>()) {
        return match err.downcast::<serde_json::Error>() {
            Ok(j) => OutputError(j.into()).into(),
            Err(err) => err,
        };
    }
    anyhow::Error::new(UsageError(message(&err)))
}

#[cfg(test)]
mod tests {
    use super::{OutputError, UsageError, input_error, io_kinds, message};
    use anyhow::Context as _;
    use std::io::{Error, ErrorKind};

    fn is_usage(e: &anyhow::Error) -> bool {
        e.chain().any(|c| c.is::<UsageError>())
    }

    #[test]
    fn a_write_error_is_not_bad_usage_and_keeps_its_kind() {
        // `writeln!(out)?` on a full disk or a closed pipe, as model does.
        for kind in [ErrorKind::StorageFull, ErrorKind::BrokenPipe] {
            let e = input_error(anyhow::Error::new(Error::from(kind)));
            assert!(!is_usage(&e), "{e:?}");
            assert!(io_kinds(&e).any(|k| k == kind), "{e:?}");
            assert!(
                message(&e).starts_with("writing the output: "),
                "{}",
                message(&e)
            );
        }
        // serde_json::to_writer onto a closed pipe.
        let j = serde_json::to_writer(BrokenPipe, &[1, 2]).expect_err("refused");
        let e = input_error(anyhow::Error::new(j));
        assert!(io_kinds(&e).any(|k| k == ErrorKind::BrokenPipe), "{e:?}");
        // decode's and encode's own wrapper.
        let e = input_error(OutputError(Error::from(ErrorKind::StorageFull)).into());
        assert!(!is_usage(&e));
        assert_eq!(
            message(&e),
            format!(
                "writing the output: {}",
                Error::from(ErrorKind::StorageFull)
            )
        );
    }

    #[test]
    fn a_file_that_cannot_be_read_is_bad_usage() {
        let read = std::fs::read_to_string("/nonexistent/cangate.toml")
            .context("--config /nonexistent/cangate.toml: cannot read");
        let e = input_error(read.expect_err("missing"));
        assert!(is_usage(&e), "{e:?}");
        assert_eq!(
            message(&e),
            format!(
                "--config /nonexistent/cangate.toml: cannot read: {}",
                Error::from_raw_os_error(libc::ENOENT)
            )
        );
        assert!(is_usage(&input_error(anyhow::anyhow!("--q: bad"))));
    }

    struct BrokenPipe;

    impl std::io::Write for BrokenPipe {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            Err(Error::from(ErrorKind::BrokenPipe))
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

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
