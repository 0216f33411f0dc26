//! `cangate resim F.mcap [--config F] [--check] [-o OUT.mcap]`: a gateway recording re-run
//! through decode, fusion, control and safety on a simulated clock (see
//! [`crate::engine::resim`]). Prints whether the commands and safety events are identical to
//! the recorded ones and, if not, the first difference. `--check` makes a difference exit 1.

use std::fmt::Write as _;
use std::path::PathBuf;

use super::usage;
use crate::engine::resim::{attached_config, read_journal, resim};
use crate::exit;

#[derive(clap::Args, Debug)]
pub struct ResimArgs {
    /// A recording made by `cangate run`.
    pub input: PathBuf,
    /// Use this config instead of the one attached to the recording.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Exit 1 when the commands or safety events differ from the recording's.
    #[arg(long)]
    pub check: bool,
    /// The new recording (default: INPUT with `.resim.mcap`).
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
}

pub fn run(args: &ResimArgs) -> anyhow::Result<u8> {
    let mut out = String::new();
    let path = args.input.display().to_string();
    let buf = std::fs::read(&args.input).map_err(|e| usage(format!("{path}: {e}")))?;
    let journal = read_journal(&buf, &path).map_err(|e| usage(e.to_string()))?;
    let tmp = std::env::temp_dir().join(format!("cangate-resim-{}", std::process::id()));
    let loaded = match &args.config {
        Some(c) => crate::config::load(c).map_err(|e| usage(e.to_string()))?,
        None => attached_config(&journal, &tmp).map_err(|e| usage(format!("{path}: {e}")))?,
    };
    let output = args.output.clone().unwrap_or_else(|| {
        let stem = args
            .input
            .file_stem()
            .map_or_else(|| "resim".into(), |s| s.to_string_lossy().into_owned());
        args.input.with_file_name(format!("{stem}.resim.mcap"))
    });
    let result = resim(&journal, &loaded, &output);
    let _ = std::fs::remove_dir_all(&tmp);
    let r = result.map_err(|e| match e {
        crate::engine::resim::ResimError::Config(_) => usage(e.to_string()),
        other => anyhow::Error::new(other),
    })?;
    let source = match &args.config {
        Some(c) => c.display().to_string(),
        None => "the recording's own config".to_string(),
    };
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
            None => " — identical".to_string(),
            Some(d) => format!("\n  first difference: {d}"),
        }
    );
    let _ = writeln!(
        out,
        "  safety events: {} (recorded {}){}",
        r.events,
        r.recorded_events,
        match &r.first_event_difference {
            None => " — identical".to_string(),
            Some(d) => format!("\n  first difference: {d}"),
        }
    );
    for c in &r.caveats {
        let _ = writeln!(out, "  note: {c}");
    }
    let _ = writeln!(out, "  wrote {}", output.display());
    super::emit(&out)?;
    Ok(if args.check && !r.identical() {
        exit::RUNTIME
    } else {
        exit::OK
    })
}
