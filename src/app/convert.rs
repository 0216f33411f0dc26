//! `cangate convert IN OUT`: candump `.log` ↔ `.mcap`.
//!
//! The input format is told by content (MCAP magic), the output by OUT's extension (`.mcap`,
//! anything else is candump). A candump log converts to MCAP and back byte for byte. MCAP
//! keeps timestamps to the ns (recordings hold the kernel's SO_TIMESTAMPNS receive times); a
//! candump log gets them cut to the µs, with 6 decimals as candump writes them, because
//! canplayer refuses any other width ("timestamp format in logfile requires 6 decimal
//! places", can-utils 2020.11 and later). Damaged input is converted as far as it can be
//! read, each problem is reported with its place, and the exit code is then 1.
//!
//! Direction markers (`candump -x`) survive a round trip: a ` T` frame is stored with
//! `"tx": true` and written back with ` T`; received frames get ` R` back only when the log
//! marked its first frame line (as `candump -x` marks every line), which the MCAP file notes
//! in its metadata ([`RX_MARKER_KEY`]). A frame a gateway recording holds as sent (`tx`) is
//! written with ` T`.
//!
//! Nothing is destroyed: OUT is refused (exit 2) when it is IN, also through a symlink or a
//! hard link; IN is checked (a regular, readable file of a known format) before OUT is
//! touched; and OUT is written to a temporary file beside it and renamed into place only when
//! the conversion got to its end, so a failed conversion leaves an existing OUT as it was.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::{progress_bar, usage};
use crate::can::candump::{CandumpDirection, Timestamp, Writer};
use crate::exit;
use crate::record::logfile::{
    Format, InputError, RX_MARKER_KEY, ReadError, ReadReport, candump_marks_direction, read_records,
};
use crate::record::mcap_sink::McapSink;
use crate::record::raw_json::Direction;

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

/// Prepares `target` for writing ([`crate::files::Output`]: a temporary file beside it, or
/// the device itself); the error names it.
pub(crate) fn create_output(target: &Path) -> anyhow::Result<crate::files::Output> {
    crate::files::Output::create(target)
        .with_context(|| format!("{}: cannot write the output here", target.display()))
}

/// A read that did not start is about the input: the wrong file is bad usage, an empty
/// recording is damage (exit 1). The writer's own error stops it with that error as the source
/// (a full disk stays visible to `main`).
fn read_err<E>(e: ReadError<E>) -> anyhow::Error
where
    E: std::error::Error + Send + Sync + 'static,
{
    match e {
        ReadError::Input(i) => input_err(i),
        other => anyhow::Error::new(other),
    }
}

/// An input that was refused: exit 2, or 1 for an empty recording.
pub(crate) fn input_err(e: InputError) -> anyhow::Error {
    if e.is_damage() {
        anyhow::Error::new(e)
    } else {
        usage(e.to_string())
    }
}

/// Converts `input` to `output`; returns what was read.
pub fn convert(
    input: &Path,
    output: &Path,
    progress: &mut dyn FnMut(u64, u64),
) -> anyhow::Result<ReadReport> {
    crate::files::refuse_same_file(output, [input]).map_err(|e| usage(e.to_string()))?;
    let in_fmt = Format::detect(input).map_err(input_err)?;
    let out_fmt = Format::of_name(output);
    if in_fmt == out_fmt {
        return Err(usage(format!(
            "{} and {} are both {:?}: convert turns candump logs into MCAP and back",
            input.display(),
            output.display(),
            in_fmt
        )));
    }
    let target = create_output(output)?;
    let named = |what: &str| format!("{what} {}", output.display());
    let out = BufWriter::with_capacity(
        1 << 20,
        target.try_clone().with_context(|| named("opening"))?,
    );
    let report = match out_fmt {
        Format::Mcap => {
            let mut meta = BTreeMap::new();
            meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
            meta.insert("source".to_string(), input.display().to_string());
            if candump_marks_direction(input) {
                meta.insert(RX_MARKER_KEY.to_string(), "true".to_string());
            }
            let mut sink = McapSink::create(out, &meta).with_context(|| named("writing"))?;
            let report = read_records(
                input,
                &mut |r| {
                    let dir = match r.direction {
                        Some(CandumpDirection::Tx) => Direction::Tx,
                        _ => Direction::Rx,
                    };
                    sink.write_frame_dir(r.bus, r.event, dir, r.log_time_ns)
                },
                progress,
            )
            .map_err(read_err)?;
            let mut w = sink.finish().with_context(|| named("finishing"))?;
            w.flush().with_context(|| named("writing"))?;
            report
        }
        Format::Candump => {
            let mut w = Writer::new(out);
            let report = read_records(
                input,
                &mut |r| {
                    w.write(
                        &timestamp_for(r.event.t_rx_ns()),
                        r.bus,
                        r.event,
                        r.direction,
                    )
                },
                progress,
            )
            .map_err(read_err)?;
            w.flush().with_context(|| named("writing"))?;
            report
        }
    };
    target.commit().with_context(|| named("writing"))?;
    Ok(report)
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
            std::io::BufWriter::new(std::fs::File::create(&mcap).expect("create")),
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
