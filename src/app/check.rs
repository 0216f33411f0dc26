//! `cangate check [--config F]`: validate the config and its DBC files together, and print
//! the worst-case bus load per bus. Exit 0 with a summary, or 2 with every problem found.

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::config::check::{MAX_BUS_LOAD, check};
use crate::exit;

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// The config file.
    #[arg(long, default_value = "config/gateway.toml")]
    pub config: PathBuf,
}

pub fn run(args: &CheckArgs) -> anyhow::Result<u8> {
    let mut out = String::new();
    let loaded = match crate::config::load(&args.config) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(exit::USAGE);
        }
    };
    let report = check(&loaded);
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let cfg = &loaded.file;
    for l in &report.loads {
        let rate = match l.data_bitrate {
            Some(d) => format!("{} / {} bit/s FD", l.bitrate, d),
            None if l.fd => format!("{} bit/s FD", l.bitrate),
            None => format!("{} bit/s", l.bitrate),
        };
        let _ = writeln!(
            out,
            "bus {}: worst-case load {:.1} % of {rate} ({:.0} frames/s; budget {:.0} %)",
            l.bus,
            l.load * 100.0,
            l.frames_per_s,
            MAX_BUS_LOAD * 100.0
        );
        for it in l.items.iter().take(6) {
            let _ = writeln!(
                out,
                "  {:<20} {:>7.0}/s  {:>5.1} %",
                it.message,
                it.frames_per_s,
                it.load * 100.0
            );
        }
    }
    if !report.ok() {
        for p in &report.problems {
            eprintln!("error: {p}");
        }
        eprintln!(
            "{}: {} problem(s)",
            args.config.display(),
            report.problems.len()
        );
        super::emit(&out)?;
        return Ok(exit::USAGE);
    }
    let joints: Vec<&str> = cfg.joints.iter().map(|j| j.name.as_str()).collect();
    let _ = writeln!(
        out,
        "{}: ok: {} joints ({}), {} bus(es), controller {} at {} Hz, {} DBC message(s)",
        args.config.display(),
        joints.len(),
        joints.join(", "),
        cfg.buses.len(),
        report.config.as_ref().map_or("?", |c| c.controller.kind()),
        cfg.gateway.control_rate_hz,
        report.db.as_ref().map_or(0, |d| d.messages().len())
    );
    super::emit(&out)?;
    Ok(exit::OK)
}
