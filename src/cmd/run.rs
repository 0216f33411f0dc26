//! `cangate run [--config F] [--duration S] [--fault SPEC]... [--record F.mcap | --no-record]
//! [--summary-json F]`: the gateway. With the default config it drives the simulated arm
//! through its demo trajectory and prints how well it did. It records by default, into
//! `cangate-run-<unix time>.mcap` in the current directory (`cangate resim` re-runs it).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::usage;
use crate::runtime::run::{RunOptions, print_summary, run as run_gateway};

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The config file.
    #[arg(long, default_value = "config/gateway.toml")]
    pub config: PathBuf,
    /// Stop (controlled) after this many seconds; default: when the trajectory is done.
    #[arg(long)]
    pub duration: Option<f64>,
    /// A fault for the built-in simulated robot, e.g. `estop@4`, `drop:imu@2`, `busoff@2`.
    #[arg(long = "fault", value_name = "SPEC")]
    pub faults: Vec<String>,
    /// Record into this MCAP file (default: cangate-run-<unix time>.mcap).
    #[arg(long, value_name = "F.mcap")]
    pub record: Option<PathBuf>,
    /// After a stop, wait for an operator reset (type `r` and Enter) instead of ending the run;
    /// a reset is accepted once no fault is active, and the demo starts over. The run then
    /// ends only at the trajectory's end or on Ctrl-C (no start-up timeout either).
    #[arg(long)]
    pub wait_reset: bool,
    /// Do not record.
    #[arg(long, conflicts_with = "record")]
    pub no_record: bool,
    /// Write the summary as JSON to this file.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// Seed of the simulated robot's noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The control loop spins this long before each deadline, µs (0: sleep only; for machines
    /// with a single or emulated CPU, where spinning starves the other processes).
    #[arg(long, default_value_t = 200)]
    pub spin_us: u64,
}

/// Sets `flag` on Ctrl-C or SIGTERM (a controlled stop follows).
fn watch_signals(flag: Arc<AtomicBool>) {
    let _ = std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            let Ok(rt) = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            else {
                return;
            };
            rt.block_on(async {
                super::shutdown_signal().await;
                flag.store(true, Ordering::Relaxed);
            });
        });
}

pub fn run(args: &RunArgs) -> anyhow::Result<u8> {
    if let Some(d) = args.duration {
        if !d.is_finite() || d <= 0.0 {
            return Err(usage(format!(
                "--duration must be a positive number of seconds, not {d}"
            )));
        }
    }
    let loaded = crate::config::load(&args.config).map_err(|e| usage(e.to_string()))?;
    let report = crate::config::check::check(&loaded);
    if !report.ok() {
        let list: Vec<String> = report.problems.iter().map(ToString::to_string).collect();
        return Err(usage(format!(
            "the config has problems (see `cangate check`):\n  {}",
            list.join("\n  ")
        )));
    }
    let stop = Arc::new(AtomicBool::new(false));
    watch_signals(stop.clone());
    let record = if args.no_record {
        None
    } else {
        Some(args.record.clone().unwrap_or_else(|| {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            PathBuf::from(format!("cangate-run-{t}.mcap"))
        }))
    };
    let opts = RunOptions {
        duration_s: args.duration,
        faults: args.faults.clone(),
        record: record.clone(),
        seed: args.seed,
        spin_us: args.spin_us,
        wait_for_reset: args.wait_reset,
        status_line: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        ..RunOptions::default()
    };
    let summary = run_gateway(&loaded, &opts, stop)?;
    let names: Vec<String> = loaded.file.joints.iter().map(|j| j.name.clone()).collect();
    print_summary(&summary, &names);
    if let Some(r) = &record {
        println!(
            "  recorded into {} (`cangate resim {}` re-runs it)",
            r.display(),
            r.display()
        );
    }
    if let Some(p) = &args.summary_json {
        let json = serde_json::to_string_pretty(&summary)?;
        std::fs::write(p, json + "\n")
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", p.display()))?;
    }
    Ok(summary.exit_code())
}
