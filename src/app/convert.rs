//! `cangate convert IN OUT`: candump `.log` ↔ `.mcap`.
//!
//! The input format is told by content (MCAP magic), the output by OUT's extension (`.mcap`,
//! anything else is candump). A candump log converts to MCAP and back byte for byte. MCAP
//! keeps timestamps to the ns (recordings hold the kernel's SO_TIMESTAMPNS receive times); a
//! candump log gets them cut to the µs, with 6 decimals as candump writes them, because
//! canplayer refuses any other width ("timestamp format in logfile requires 6 decimal
//! places", can-utils 2020.11 and later). Damaged input is converted as far as it can be
//! read, each problem is reported with its place, and the exit code is then 1.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::{progress_bar, usage};
use crate::can::candump::{Timestamp, Writer};
use crate::exit;
use crate::record::logfile::{Format, ReadError, ReadReport, read_frames_with_progress};
use crate::record::mcap_sink::McapSink;

#[derive(clap::Args, Debug)]
pub struct ConvertArgs {
    /// Input: a candump log or an MCAP recording.
    pub input: PathBuf,
    /// Output: `.mcap` for MCAP, anything else for a candump log.
    pub output: PathBuf,
}

/// The candump timestamp for `t_ns`: 6 decimals, cut to the µs (as the kernel cuts
/// SO_TIMESTAMP), the only width canplayer accepts.
pub fn timestamp_for(t_ns: u64) -> Timestamp {
    Timestamp::from_ns(t_ns)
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
    match out_fmt {
        Format::Mcap => {
            let mut meta = BTreeMap::new();
            meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
            meta.insert("source".to_string(), input.display().to_string());
            let mut sink = McapSink::create(out, &meta)?;
            let report = read_frames_with_progress(
                input,
                |bus, ev, log_t| sink.write_frame(bus, ev, log_t),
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
                |bus, ev, _log_t| w.write(&timestamp_for(ev.t_rx_ns()), bus, ev, None),
                progress,
            )
            .map_err(read_err)?;
            w.flush()
                .with_context(|| format!("writing {}", output.display()))?;
            Ok(report)
        }
    }
}

/// A read that did not start is about the input (a usage error); the writer's own error
/// stops it with that error as the source (a full disk stays visible to `main`).
fn read_err<E>(e: ReadError<E>) -> anyhow::Error
where
    E: std::error::Error + Send + Sync + 'static,
{
    match e {
        ReadError::NotMcap { .. } | ReadError::Open { .. } => usage(e.to_string()),
        other => anyhow::Error::new(other),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::{BusEvent, CanId, Frame};

    /// canplayer reads a timestamp only with exactly 6 decimals; a recording's ns times are
    /// cut to the µs, never written with 9 (which canplayer refuses, stopping the replay).
    #[test]
    fn mcap_to_candump_writes_six_decimals_for_ns_times() {
        assert_eq!(
            timestamp_for(1_700_000_000_123_456_789).to_string(),
            "1700000000.123456"
        );
        assert_eq!(timestamp_for(999).to_string(), "0000000000.000000");
        let dir = std::env::temp_dir();
        let (mcap, log) = (
            dir.join(format!("cangate-convert-ns-{}.mcap", std::process::id())),
            dir.join(format!("cangate-convert-ns-{}.log", std::process::id())),
        );
        let mut sink = McapSink::create(
            std::io::BufWriter::new(File::create(&mcap).expect("create")),
            &BTreeMap::new(),
        )
        .expect("start");
        for (i, t) in [1_700_000_000_000_000_001u64, 1_700_000_000_001_000_999]
            .into_iter()
            .enumerate()
        {
            let f = Frame::new(CanId::Standard(0x100 + i as u16), &[i as u8])
                .expect("valid")
                .with_timestamp(t);
            sink.write_frame("can0", &BusEvent::Frame(f), t)
                .expect("write");
        }
        sink.finish().expect("finish").flush().expect("flush");
        let report = convert(&mcap, &log, &mut |_, _| {}).expect("mcap → log");
        let text = std::fs::read_to_string(&log).expect("read");
        let _ = (std::fs::remove_file(&mcap), std::fs::remove_file(&log));
        assert_eq!(report.frames, 2);
        assert_eq!(
            text,
            "(1700000000.000000) can0 100#00\n(1700000000.001000) can0 101#01\n"
        );
    }
}
