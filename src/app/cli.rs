//! The command line (clap derive). Each subcommand's arguments live beside its code in
//! [`crate::app`]; this file only lists the subcommands.

use clap::{Parser, Subcommand};

/// cangate: a drive and sensor gateway for robot arms over CAN.
#[derive(Parser, Debug)]
#[command(name = "cangate", version, about, long_about = None)]
pub struct Cli {
    /// Log filter (tracing EnvFilter syntax), e.g. `info` or `cangate=debug`. Also RUST_LOG.
    #[arg(
        long = "log-level",
        global = true,
        default_value = "warn",
        value_name = "FILTER"
    )]
    pub log_level: String,

    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the simulated robot (the device side) on a bus.
    Sim(crate::app::sim::SimArgs),
    /// Run the gateway (default config: the built-in simulated arm through its demo).
    Run(crate::app::run::RunArgs),
    /// Validate a config and its DBC files together, and print the worst-case bus load.
    Check(crate::app::check::CheckArgs),
    /// Decode a candump log with DBC files (like `cantools decode`).
    Decode(crate::app::decode::DecodeArgs),
    /// Encode one message from signal values into a candump line.
    Encode(crate::app::encode::EncodeArgs),
    /// Print a robot model's tool pose, Jacobian, gravity, mass matrix and inverse dynamics.
    Model(crate::app::model::ModelArgs),
    /// Record SocketCAN buses into an MCAP file.
    Record(crate::app::record::RecordArgs),
    /// Send a recording (candump log or MCAP) onto buses at its recorded times.
    Replay(crate::app::replay::ReplayArgs),
    /// Re-run a gateway recording through the pipeline and compare (--check: exit 1 if not identical).
    Resim(crate::app::resim::ResimArgs),
    /// Commission one joint's drive: its status, clear a fault, or set its zero (the gateway not running).
    Drive(crate::app::drive::DriveArgs),
    /// Write an HTML report (inline SVG) and its JSON twin from a recording (--iso9283: ISO 9283 figures).
    Report(crate::app::report::ReportArgs),
    /// Convert a candump log to MCAP or back.
    Convert(crate::app::convert::ConvertArgs),
    /// Per-ID count, period p50/p99, jitter, gaps and measured bus load of a log, MCAP or bus.
    Stats(crate::app::stats::StatsArgs),
    /// A live table of the traffic, one line per message, decoded (like `cantools monitor`).
    Monitor(crate::app::monitor::MonitorArgs),
    /// Write out the built-in default config (print), or it with its DBC and URDFs into a directory (init).
    Config(crate::app::config_cmd::ConfigArgs),
    /// List the gateways publishing into Zenoh (`run --zenoh`) and their state (needs the zenoh feature).
    Fleet(crate::app::zenoh::fleet::FleetArgs),
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_consistent() {
        Cli::command().debug_assert();
    }
}
