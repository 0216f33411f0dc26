//! The command line (clap derive). Each subcommand's arguments live beside its code in
//! [`crate::cmd`]; this file only lists the subcommands.

use clap::{Parser, Subcommand};

/// cangate: a drive and sensor gateway for robot arms over CAN.
#[derive(Parser, Debug)]
#[command(name = "cangate", version, about, long_about = None)]
pub struct Cli {
    /// Log filter (tracing EnvFilter syntax), e.g. `info` or `cangate=debug`. Also RUST_LOG.
    #[arg(long, global = true, default_value = "warn")]
    pub log: String,

    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_consistent() {
        Cli::command().debug_assert();
    }
}
