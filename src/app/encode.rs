//! `cangate encode`: a message and its signal values → one candump line
//! `(<now, 10.6 digits>) <bus> <frame>`.
//!
//! A value is an integer (`12`, `-3`, `0x1F`), a number (`1.5`, `-2e3`) or a choice name of the
//! signal's value table (`Cmd=Home`). Every signal the message sends must be given (for
//! multiplexed messages: the multiplexors and the signals of the selected branch); the error
//! lists the missing ones. All errors come back as `Err`: bad usage or DBC (exit 2), or an
//! [`OutputError`](super::OutputError) writing the line (exit 1; a closed stdout is 0). A
//! `--bus` name that is empty or holds a space is refused: the line could not be read back.

use std::io::{self, Write};
use std::path::PathBuf;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, anyhow, bail};

use crate::can::BusEvent;
use crate::can::candump::{Timestamp, format_line};
use crate::dbc::{Database, EncodeValue, LoadOptions};
use crate::exit;

/// Arguments of `cangate encode`.
#[derive(clap::Args, Debug, Clone)]
pub struct EncodeArgs {
    /// DBC file; repeat to merge several.
    #[arg(long = "dbc", value_name = "F", required = true)]
    pub dbc: Vec<PathBuf>,
    /// The message, by name (or by ID: `0x100`, `256`).
    #[arg(value_name = "MESSAGE")]
    pub message: String,
    /// Signal values.
    #[arg(value_name = "SIGNAL=VALUE")]
    pub values: Vec<String>,
    /// Interface name written in the line.
    #[arg(long, value_name = "NAME", default_value = "can0")]
    pub bus: String,
    /// Load the DBC even if it has semantic problems (they become warnings).
    #[arg(long)]
    pub lenient: bool,
}

/// Runs `cangate encode`, stamping the line with the current time.
pub fn run(args: &EncodeArgs) -> anyhow::Result<u8> {
    let now_ns = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0);
    let stdout = io::stdout();
    let stderr = io::stderr();
    run_to(args, now_ns, &mut stdout.lock(), &mut stderr.lock())
}

/// Parses a command-line value: integer, then number, then choice name.
pub fn parse_value(text: &str) -> EncodeValue<'_> {
    let t = text.trim();
    let (neg, body) = match t.strip_prefix('-') {
        Some(b) => (true, b),
        None => (false, t),
    };
    if let Some(hex) = body.strip_prefix("0x").or_else(|| body.strip_prefix("0X"))
        && let Ok(v) = i64::from_str_radix(hex, 16)
    {
        return EncodeValue::Int(if neg { -v } else { v });
    }
    if let Ok(v) = t.parse::<i64>() {
        return EncodeValue::Int(v);
    }
    if let Ok(v) = t.parse::<f64>() {
        return EncodeValue::Physical(v);
    }
    EncodeValue::Choice(text)
}

/// Runs `cangate encode` with the time given (ns since the epoch).
pub fn run_to(
    args: &EncodeArgs,
    now_ns: u64,
    out: &mut impl Write,
    err: &mut impl Write,
) -> anyhow::Result<u8> {
    super::check_bus_name(&args.bus)?;
    let db = Database::load(
        &args.dbc,
        &LoadOptions {
            lenient: args.lenient,
        },
    )?;
    for w in db.warnings() {
        let _ = writeln!(err, "warning: {w}");
    }
    let msg = db
        .message_by_name(&args.message)
        .or_else(|| {
            let t = args.message.trim();
            let n = match t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
                Some(h) => u32::from_str_radix(h, 16).ok(),
                None => t.parse().ok(),
            }?;
            db.messages().iter().find(|m| m.id.raw() == n)
        })
        .ok_or_else(|| anyhow!("no message '{}' in the DBC", args.message))?;
    let mut values = Vec::with_capacity(args.values.len());
    for v in &args.values {
        let Some((name, value)) = v.split_once('=') else {
            bail!("'{v}' is not SIGNAL=VALUE");
        };
        values.push((name.trim(), parse_value(value)));
    }
    let encoded = msg
        .encode(values)
        .map_err(|e| anyhow!("message {}: {e}", msg.name))?;
    let frame = encoded
        .to_frame()
        .with_context(|| format!("building the frame of {}", msg.name))?
        .with_timestamp(now_ns);
    let mut line = Vec::with_capacity(200);
    format_line(
        &Timestamp::from_ns(now_ns),
        &args.bus,
        &BusEvent::Frame(frame),
        None,
        &mut line,
    );
    out.write_all(&line)
        .and_then(|()| out.flush())
        .map_err(super::OutputError)?;
    Ok(exit::OK)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: EncodeArgs,
    }

    #[test]
    fn arguments_parse() {
        use clap::{CommandFactory, Parser};
        Cli::command().debug_assert();
        let c = Cli::try_parse_from([
            "encode", "--dbc", "a.dbc", "Command", "Enable=1", "Cmd=Home",
        ])
        .expect("parses");
        assert_eq!(c.args.message, "Command");
        assert_eq!(c.args.values, ["Enable=1", "Cmd=Home"]);
        assert_eq!(c.args.bus, "can0");
    }

    #[test]
    fn values_parse_as_int_number_or_choice() {
        assert_eq!(parse_value("12"), EncodeValue::Int(12));
        assert_eq!(parse_value("-0x10"), EncodeValue::Int(-16));
        assert_eq!(parse_value("1.5"), EncodeValue::Physical(1.5));
        assert_eq!(parse_value("-2e3"), EncodeValue::Physical(-2000.0));
        assert_eq!(parse_value("Home"), EncodeValue::Choice("Home"));
    }
}
