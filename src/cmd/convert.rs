//! `cangate convert IN OUT`: candump `.log` ↔ `.mcap`.
//!
//! The input format is told by content (MCAP magic), the output by OUT's extension (`.mcap`,
//! anything else is candump). Timestamps are kept to the ns; a candump log with 6 decimals
//! converts to MCAP and back byte for byte. Damaged input is converted as far as it can be
//! read, each problem is reported with its place, and the exit code is then 1.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::{progress_bar, usage};
use crate::can::candump::{Timestamp, Writer};
use crate::exit;
use crate::record::logfile::{Format, ReadReport, read_frames_with_progress};
use crate::record::mcap_sink::McapSink;

#[derive(clap::Args, Debug)]
pub struct ConvertArgs {
    /// Input: a candump log or an MCAP recording.
    pub input: PathBuf,
    /// Output: `.mcap` for MCAP, anything else for a candump log.
    pub output: PathBuf,
}

/// A candump timestamp for `t_ns`: 6 decimals when that is exact, else 9.
pub fn timestamp_for(t_ns: u64) -> Timestamp {
    if t_ns % 1000 == 0 {
        Timestamp::from_ns(t_ns)
    } else {
        Timestamp {
            secs: t_ns / 1_000_000_000,
            frac: t_ns % 1_000_000_000,
            frac_digits: 9,
            secs_digits: 10,
        }
    }
}

/// Converts `input` to `output`; returns what was read.
pub fn convert(
    input: &Path,
    output: &Path,
    progress: &mut dyn FnMut(u64, u64),
) -> anyhow::Result<ReadReport> {
    let in_fmt = Format::of(input);
    let out_fmt = match output.extension().and_then(|e| e.to_str()) {
        Some("mcap") => Format::Mcap,
        _ => Format::Candump,
    };
    if in_fmt == out_fmt {
        return Err(usage(format!(
            "{} and {} are both {:?}: convert turns candump logs into MCAP and back",
            input.display(),
            output.display(),
            in_fmt
        )));
    }
    if !input.exists() {
        return Err(usage(format!("{}: no such file", input.display())));
    }
    let out = File::create(output).with_context(|| format!("creating {}", output.display()))?;
    let out = BufWriter::with_capacity(1 << 20, out);
    let read_err = |e: crate::record::logfile::ReadError| match e {
        crate::record::logfile::ReadError::NotMcap { .. }
        | crate::record::logfile::ReadError::Open { .. } => usage(e.to_string()),
        other => anyhow::Error::new(other),
    };
    match out_fmt {
        Format::Mcap => {
            let mut meta = BTreeMap::new();
            meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
            meta.insert("source".to_string(), input.display().to_string());
            let mut sink = McapSink::create(out, &meta)?;
            let mut write_err = None;
            let report = read_frames_with_progress(
                input,
                |bus, ev, log_t| {
                    sink.write_frame(bus, ev, log_t).map_err(|e| {
                        let m = e.to_string();
                        write_err = Some(m.clone());
                        m
                    })
                },
                progress,
            )
            .map_err(read_err)?;
            let mut w = sink
                .finish()
                .with_context(|| format!("finishing {}", output.display()))?;
            w.flush()
                .with_context(|| format!("writing {}", output.display()))?;
            Ok(report)
        }
        Format::Candump => {
            let mut w = Writer::new(out);
            let report = read_frames_with_progress(
                input,
                |bus, ev, _log_t| {
                    w.write(&timestamp_for(ev.t_rx_ns()), bus, ev, None)
                        .map_err(|e| e.to_string())
                },
                progress,
            )
            .map_err(read_err)?;
            w.flush()
                .with_context(|| format!("writing {}", output.display()))?;
            Ok(report)
        }
    }
}

/// Prints what a read had to skip; returns whether there was anything.
pub fn report_damage(input: &Path, report: &ReadReport) -> bool {
    for d in &report.damage {
        eprintln!("warning: {}: {d}", input.display());
    }
    if report.damage_count > report.damage.len() as u64 {
        eprintln!(
            "warning: {}: {} more problems not shown",
            input.display(),
            report.damage_count - report.damage.len() as u64
        );
    }
    report.damage_count > 0
}

pub fn run(args: &ConvertArgs) -> anyhow::Result<u8> {
    let pb = progress_bar(0, "converting");
    let t = std::time::Instant::now();
    let report = convert(&args.input, &args.output, &mut |done, total| {
        if total > 0 {
            pb.set_length(total);
        }
        pb.set_position(done);
    })?;
    pb.finish_and_clear();
    let secs = t.elapsed().as_secs_f64();
    eprintln!(
        "{} frames from {} to {} in {:.2} s ({:.0} frames/s)",
        report.frames,
        args.input.display(),
        args.output.display(),
        secs,
        report.frames as f64 / secs.max(1e-9)
    );
    Ok(if report_damage(&args.input, &report) {
        exit::RUNTIME
    } else {
        exit::OK
    })
}
