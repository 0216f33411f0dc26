//! `cangate resim F.mcap [--config F] [--check] [-o OUT.mcap]`: a gateway recording re-run
//! through decode, fusion, control and safety on a simulated clock (see
//! [`crate::engine::resim`]). Prints whether the commands and safety events are identical to
//! the recorded ones and, if not, the first difference. `--check` makes a difference exit 1;
//! a damaged recording (part of it lost) exits 1 always, so it never passes as identical.
//!
//! The recording's attachments (config, DBC files, URDF) are written into a fresh private
//! directory (see [`attached_config`]). OUT is refused when it is the input (exit 2), and is
//! written beside its target and renamed into place only when the resim got to its end.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::convert::{create_output, input_err};
use super::usage;
use crate::engine::resim::{ResimError, ResimReport, attached_config, read_journal, resim};
use crate::exit;

#[derive(clap::Args, Debug)]
pub struct ResimArgs {
    /// A recording made by `cangate run`.
    pub input: PathBuf,
    /// Use this config instead of the one attached to the recording.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Exit 1 when the commands or safety events differ from the recording's, or when part of
    /// the recording was lost.
    #[arg(long)]
    pub check: bool,
    /// The new recording (default: INPUT with `.resim.mcap`).
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
}

/// A file that is not a run recording is bad usage; a damaged one, and a failed write, are
/// runtime failures (exit 1).
fn resim_err(e: ResimError, output: &Path, written: &Path) -> anyhow::Error {
    match e {
        ResimError::Input { .. } | ResimError::Config(_) => usage(e.to_string()),
        // The recorder names the file it wrote, which is the temporary one beside OUT.
        ResimError::Record(r) => {
            let mut text = r.to_string();
            if let Some(rest) = text.strip_prefix(&format!("{}: ", written.display())) {
                text = format!("{}: {rest}", output.display());
            }
            let mut cause = std::error::Error::source(&r);
            while let Some(c) = cause {
                let t = c.to_string();
                if !text.ends_with(&t) {
                    text.push_str(": ");
                    text.push_str(&t);
                }
                cause = c.source();
            }
            anyhow::anyhow!(text)
        }
        other => anyhow::Error::new(other),
    }
}

/// "identical", or what was not compared, for `sent` of `recorded` with no difference.
fn same(sent: u64, recorded: u64, what: &str) -> String {
    if sent == recorded {
        " — identical".to_string()
    } else {
        format!(
            " — the {recorded} recorded are identical; resim {what} {} more past the \
             recording's end, not compared",
            sent.saturating_sub(recorded)
        )
    }
}

fn print_report(r: &ResimReport, path: &str, source: &str, output: &Path) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "resim of {path} with {source}: {} inputs, {} ticks",
        r.inputs, r.ticks
    );
    let _ = writeln!(
        out,
        "  frames sent: {} (recorded {}){}",
        r.sent,
        r.recorded_sent,
        match &r.first_frame_difference {
            None => same(r.sent, r.recorded_sent, "sent"),
            Some(d) => format!("\n  first difference: {d}"),
        }
    );
    let _ = writeln!(
        out,
        "  safety events: {} (recorded {}){}",
        r.events,
        r.recorded_events,
        match &r.first_event_difference {
            None => same(r.events, r.recorded_events, "decided"),
            Some(d) => format!("\n  first difference: {d}"),
        }
    );
    if !r.collision_threshold_nm.is_empty() {
        let pair = |(m, t): (&f64, &f64)| format!("{m:.2}/{t:.1}");
        let all: Vec<String> = r
            .residual_max_nm
            .iter()
            .zip(&r.collision_threshold_nm)
            .map(pair)
            .collect();
        let _ = writeln!(
            out,
            "  external torque estimate, largest while running / collision threshold: {} N·m{}",
            all.join(", "),
            if r.identical() {
                ""
            } else {
                " (the commands differ from the recording's, so the estimate is not the recorded run's)"
            }
        );
    }
    for c in &r.caveats {
        let _ = writeln!(out, "  note: {c}");
    }
    if r.damaged {
        let _ = writeln!(
            out,
            "  the recording is damaged: part of it was lost, so the comparison covers only \
             what is left"
        );
    }
    let _ = writeln!(out, "  wrote {}", output.display());
    out
}

pub fn run(args: &ResimArgs) -> anyhow::Result<u8> {
    let path = args.input.display().to_string();
    let output = args.output.clone().unwrap_or_else(|| {
        let stem = args
            .input
            .file_stem()
            .map_or_else(|| "resim".into(), |s| s.to_string_lossy().into_owned());
        args.input.with_file_name(format!("{stem}.resim.mcap"))
    });
    crate::files::refuse_same_file(&output, [args.input.as_path()])
        .map_err(|e| usage(e.to_string()))?;
    let buf = crate::record::logfile::read_file(&args.input).map_err(input_err)?;
    let journal = read_journal(&buf, &path).map_err(|e| resim_err(e, &output, &output))?;
    drop(buf);
    let (attached, given);
    let loaded = match &args.config {
        Some(c) => {
            given = crate::config::load(c).map_err(|e| usage(e.to_string()))?;
            &given
        }
        None => {
            attached =
                attached_config(&journal, &path).map_err(|e| resim_err(e, &output, &output))?;
            &attached.loaded
        }
    };
    let target = create_output(&output)?;
    let r = resim(&journal, loaded, target.temp_path())
        .map_err(|e| resim_err(e, &output, target.temp_path()))?;
    target
        .commit()
        .map_err(|e| anyhow::anyhow!("{}: {e}", output.display()))?;
    let source = match &args.config {
        Some(c) => c.display().to_string(),
        None => "the recording's own config".to_string(),
    };
    super::emit(&print_report(&r, &path, &source, &output))?;
    Ok(if r.damaged || (args.check && !r.identical()) {
        exit::RUNTIME
    } else {
        exit::OK
    })
}
