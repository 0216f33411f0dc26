//! `--live [ADDR]` of `run`, `record` and `replay`: the live view over the Foxglove WebSocket
//! protocol (`record/live_sink.rs`). The address must be a loopback one unless
//! `--live-allow-remote` is given: the server has no authentication, and what it serves is
//! read-only (no capability advertised). The chosen address is printed on stderr as one line,
//! `live: ws://HOST:PORT`, which a script can parse (port 0 picks a free port).

use std::net::SocketAddr;
use std::sync::Arc;

use super::summary::LiveSummary;
use super::usage;
use crate::dbc::Database;
use crate::record::recorder::{RecorderHandle, Schema, Tee};

/// The address `--live` serves on without one.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

#[derive(clap::Args, Debug, Clone, Default)]
pub struct LiveArgs {
    /// Serve a live view over the Foxglove WebSocket protocol (Foxglove: Open connection →
    /// Foxglove WebSocket), on ADDR (default 127.0.0.1:8765; port 0: a free port, printed).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_ADDR)]
    pub live: Option<String>,
    /// Allow --live on an address other than loopback (the server has no authentication).
    #[arg(long, requires = "live")]
    pub live_allow_remote: bool,
    /// Decoded signals (`/can/<bus>/<Message>`) and `/joint_states` on the live view at most
    /// this often per message, Hz (the recording is never decimated).
    #[arg(long, value_name = "HZ", default_value_t = 50.0, requires = "live")]
    pub live_signal_hz: f64,
}

/// `--live`'s address, checked (bad usage, exit 2): `None` without `--live`.
pub fn checked_addr(args: &LiveArgs) -> anyhow::Result<Option<SocketAddr>> {
    let Some(a) = &args.live else { return Ok(None) };
    let addr: SocketAddr = a.parse().map_err(|_| {
        usage(format!(
            "--live '{}': expected IP:PORT, such as {DEFAULT_ADDR}",
            super::cut(a)
        ))
    })?;
    if !addr.ip().is_loopback() && !args.live_allow_remote {
        return Err(usage(format!(
            "--live {addr}: not a loopback address; the live view has no authentication, so \
             serving other machines needs --live-allow-remote"
        )));
    }
    if !args.live_signal_hz.is_finite() || args.live_signal_hz <= 0.0 {
        return Err(usage(format!(
            "--live-signal-hz must be a positive number, not {}",
            args.live_signal_hz
        )));
    }
    if cfg!(not(feature = "live")) {
        return Err(usage(
            "--live: this binary was built without the live view; build it with the `live` \
             feature (on by default: `cargo build`, or `cargo install --path . --features live`)",
        ));
    }
    Ok(Some(addr))
}

/// The tee a run's journal hands its messages to (`Debug` for `RunOptions`).
#[derive(Clone)]
pub struct LiveTee(pub Arc<dyn Tee>);

impl std::fmt::Debug for LiveTee {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LiveTee")
    }
}

/// The recorder's handle with the live view's tee, the tee alone (`--no-record --live`), or
/// neither.
pub fn handle(rec: Option<RecorderHandle>, live: Option<&LiveTee>) -> Option<RecorderHandle> {
    match (rec, live) {
        (Some(h), Some(t)) => Some(h.with_tee(t.0.clone())),
        (None, Some(t)) => Some(RecorderHandle::tee_only(t.0.clone())),
        (h, None) => h,
    }
}

/// A running live view.
pub struct Live {
    #[cfg(feature = "live")]
    sink: crate::record::live_sink::LiveSink,
    #[cfg(not(feature = "live"))]
    never: std::convert::Infallible,
}

impl Live {
    /// Starts the live view when `--live` was given (`args` checked by [`checked_addr`]), with
    /// decoded signals of `database`'s frames and a `foxglove.JointStates` copy of
    /// `joint_state_topic`, and `channels` advertised from the start. A port already taken is
    /// bad usage (exit 2).
    pub fn start(
        args: &LiveArgs,
        database: Option<Arc<Database>>,
        joint_state_topic: Option<&str>,
        channels: &[(&str, &Schema)],
    ) -> anyhow::Result<Option<Live>> {
        let Some(addr) = checked_addr(args)? else {
            return Ok(None);
        };
        let channels = channels
            .iter()
            .map(|(t, s)| (t.to_string(), s.name.to_string(), s.text.to_string()))
            .collect();
        Self::start_on(addr, args, database, joint_state_topic, channels).map(Some)
    }

    #[cfg(feature = "live")]
    fn start_on(
        addr: SocketAddr,
        args: &LiveArgs,
        database: Option<Arc<Database>>,
        joint_state_topic: Option<&str>,
        channels: Vec<(String, String, String)>,
    ) -> anyhow::Result<Live> {
        use crate::record::live_sink::{LiveError, LiveSink, LiveSinkOptions};
        let sink = LiveSink::start(LiveSinkOptions {
            addr,
            queue: 1 << 15,
            signal_hz: args.live_signal_hz,
            database,
            joint_state_topic: joint_state_topic.map(str::to_string),
            backlog: 1024,
            channels,
        })
        .map_err(|e| match e {
            e @ LiveError::Start { .. } => usage(e.to_string()),
            e => e.into(),
        })?;
        eprintln!("live: {}", sink.url());
        Ok(Live { sink })
    }

    #[cfg(not(feature = "live"))]
    fn start_on(
        _addr: SocketAddr,
        _args: &LiveArgs,
        _database: Option<Arc<Database>>,
        _joint_state_topic: Option<&str>,
        _channels: Vec<(String, String, String)>,
    ) -> anyhow::Result<Live> {
        Err(usage("--live: this binary was built without the live view"))
    }

    /// The tee to give the recorder's handles.
    pub fn tee(&self) -> LiveTee {
        #[cfg(feature = "live")]
        {
            LiveTee(self.sink.tee())
        }
        #[cfg(not(feature = "live"))]
        match self.never {}
    }

    /// Stops the server and says what it served and what its queue dropped
    /// ([`LiveSummary::line`] for a person).
    pub fn finish(self) -> LiveSummary {
        #[cfg(feature = "live")]
        {
            let addr = self.sink.addr().to_string();
            let s = self.sink.finish();
            LiveSummary {
                addr,
                clients: s.clients,
                subscriptions: s.subscriptions,
                sent: s.served,
                dropped: s.dropped,
            }
        }
        #[cfg(not(feature = "live"))]
        match self.never {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(a: &str, remote: bool) -> LiveArgs {
        LiveArgs {
            live: Some(a.to_string()),
            live_allow_remote: remote,
            live_signal_hz: 50.0,
        }
    }

    #[test]
    fn only_loopback_is_served_unless_allowed() {
        let e = checked_addr(&args("0.0.0.0:8765", false)).expect_err("refused");
        assert!(e.is::<super::super::UsageError>());
        assert!(e.to_string().contains("--live-allow-remote"), "{e}");
        assert!(checked_addr(&args("[::1]:0", false)).is_ok());
        assert!(checked_addr(&args("127.0.0.1:0", false)).is_ok());
        assert!(checked_addr(&args("0.0.0.0:8765", true)).is_ok());
        let e = checked_addr(&args("localhost", false)).expect_err("not an address");
        assert!(e.to_string().contains("expected IP:PORT"), "{e}");
        assert!(checked_addr(&LiveArgs::default()).expect("none").is_none());
    }
}
