//! `cangate report RUN.mcap [-o report.html] [--iso9283]`: one self-contained HTML page
//! (inline SVG, no scripts or external resources) and its JSON twin (`report.json` beside it:
//! the same name with `.json`), from a recording. See [`crate::report`].
//!
//! The recording's config, DBC files and URDF come from its attachments (as for resim): the
//! bit rates give the bus load, the model gives the tool poses of `--iso9283`. A recording
//! with no gateway channels (a `cangate record` of raw buses) gives a reduced report that says
//! what is missing; a file that is not an MCAP recording at all is bad input (exit 2); a
//! damaged one is reported as far as it reads, with the damage named in the report.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;

use super::convert::{create_output, input_err};
use super::usage;
use crate::engine::journal::reader::{AttachedConfig, Journaled, attached_config};
use crate::exit;
use crate::report::{self, Bitrates, RunData, iso_run};

#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// A recording made by `cangate run` (or `cangate record`, for a reduced report).
    pub input: PathBuf,
    /// The HTML file (default: INPUT with `.html`); the JSON twin is beside it, `.json`.
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
    /// Add the ISO 9283 figures (book ch. 15): pose accuracy and repeatability of P1–P5 and
    /// the path accuracy and repeatability on the cycle's linear path.
    #[arg(long)]
    pub iso9283: bool,
}

/// The recording's own config, or why there is none.
fn config_of(d: &RunData, path: &str) -> Result<AttachedConfig, String> {
    let j = Journaled {
        attachments: d.attachments.clone(),
        lost_attachments: d.lost_attachments.clone(),
        metadata: d.metadata.clone(),
        ..Journaled::default()
    };
    attached_config(&j, path).map_err(|e| e.to_string())
}

fn bitrates(cfg: &AttachedConfig) -> BTreeMap<String, Bitrates> {
    cfg.loaded
        .file
        .buses
        .iter()
        .map(|b| {
            let data = if b.fd {
                b.data_bitrate.unwrap_or(b.bitrate)
            } else {
                b.bitrate
            };
            (
                b.name.clone(),
                Bitrates {
                    nominal: b.bitrate,
                    data,
                },
            )
        })
        .collect()
}

/// The ISO 9283 section from the recording's config and joint states.
fn iso(cfg: &AttachedConfig, d: &RunData) -> anyhow::Result<iso_run::IsoReport> {
    let file = &cfg.loaded.file;
    if !matches!(file.trajectory.kind.as_str(), "via_points" | "trapezoid") {
        return Err(usage(format!(
            "--iso9283: the recording's trajectory is kind = \"{}\"; the ISO 9283 cycle is a \
             via_points trajectory (config/examples/iso9283.toml)",
            file.trajectory.kind
        )));
    }
    let model = file
        .model
        .build(cfg.loaded.base_dir())
        .map_err(|e| usage(format!("--iso9283: the recording's model: {e}")))?;
    iso_run::analyse(&file.trajectory.points_rad, model.as_ref(), &d.states)
        .map_err(|e| usage(format!("--iso9283: {e}")))
}

fn write_file(path: &Path, text: &str) -> anyhow::Result<crate::files::Output> {
    let mut out = create_output(path)?;
    out.file()
        .write_all(text.as_bytes())
        .and_then(|()| out.file().flush())
        .with_context(|| format!("{}: writing the report", path.display()))?;
    Ok(out)
}

pub fn run(args: &ReportArgs) -> anyhow::Result<u8> {
    let path = args.input.display().to_string();
    let html_path = args
        .output
        .clone()
        .unwrap_or_else(|| args.input.with_extension("html"));
    let json_path = html_path.with_extension("json");
    if json_path == html_path {
        return Err(usage(format!(
            "-o {}: the HTML file needs a name apart from its JSON twin (use .html)",
            html_path.display()
        )));
    }
    for out in [&html_path, &json_path] {
        crate::files::refuse_same_file(out, [args.input.as_path()])
            .map_err(|e| usage(e.to_string()))?;
    }
    let buf = crate::record::logfile::read_file(&args.input).map_err(input_err)?;
    if !buf.starts_with(crate::record::mcap_read::MAGIC) {
        return Err(usage(format!(
            "{path}: not an MCAP recording (it does not start with the MCAP magic)"
        )));
    }
    let d = report::data::read(&buf);
    drop(buf);
    let cfg = config_of(&d, &path);
    let rates = cfg.as_ref().map(bitrates).unwrap_or_default();
    let mut r = report::build(&path, &d, &rates);
    if let Err(why) = &cfg
        && d.has_gateway()
    {
        r.missing.push(format!("the recording's config: {why}"));
    }
    if args.iso9283 {
        let cfg = cfg
            .as_ref()
            .map_err(|why| usage(format!("--iso9283 needs the recording's config: {why}")))?;
        r.iso9283 = Some(iso(cfg, &d)?);
    }
    let html = report::html::page(&r, &d).map_err(anyhow::Error::new)?;
    let h = write_file(&html_path, &html)?;
    let j = write_file(&json_path, &r.to_json())?;
    h.commit()
        .with_context(|| format!("{}: cannot write the output", html_path.display()))?;
    j.commit()
        .with_context(|| format!("{}: cannot write the output", json_path.display()))?;
    let mut msg = format!(
        "report of {path}: {:.3} s, {} stops; wrote {} and {}\n",
        r.duration_s,
        r.stops.len(),
        html_path.display(),
        json_path.display()
    );
    for m in &r.missing {
        msg.push_str(&format!("  missing: {m}\n"));
    }
    if r.damage_count > 0 {
        msg.push_str(&format!(
            "  the recording is damaged ({} problems); the report covers what could be read\n",
            r.damage_count
        ));
    }
    super::emit(&msg)?;
    Ok(if r.damage_count > 0 {
        exit::RUNTIME
    } else {
        exit::OK
    })
}
