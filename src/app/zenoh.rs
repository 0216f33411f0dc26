//! `run --zenoh`: publish the run into Zenoh in rmw_zenoh's format, so that ROS 2 nodes on
//! `rmw_zenoh_cpp`, dashboards and other gateways see the arm (README.md, "Zenoh and ROS 2";
//! the `[zenoh]` table: `config/zenoh_table.rs`). Built with the `zenoh` cargo feature only;
//! without it `--zenoh` is bad usage that says so.
//!
//! What is published, under the robot's namespace `<ns>` (ROS topic, type):
//!
//! | topic | type | what |
//! | --- | --- | --- |
//! | `/<ns>/joint_states` | `sensor_msgs/msg/JointState` | the fused joint state (names, positions, velocities; no efforts), at `joint_state_hz` |
//! | `/<ns>/safety/events` | `std_msgs/msg/String` | each stop, the recording's `cangate.SafetyEvent` JSON |
//! | `/<ns>/gateway/state` | `std_msgs/msg/String` | JSON `{t_ns, phase, safety, stops, last_stop}`, on each change seen and at `state_hz` |
//! | `/<ns>/can/<Message>` | `std_msgs/msg/String` | each chosen decoded DBC message, the recording's JSON with its `bus`, at `signal_hz` |
//!
//! Each is an rmw_zenoh data key (`ros.rs`) with a liveliness token, plus one for the node
//! `/<ns>/cangate`. The feed is a [`Tee`] of the journal's
//! recorder handle, like the live view's: on the control thread it only filters, decimates
//! and `try_send`s a copy into a bounded queue (a full queue counts it in
//! [`ZenohSummary::dropped`]); a thread of its own, `zenoh`, encodes and publishes, and
//! Zenoh's own threads carry it. Nothing on the control thread waits for the network.

pub mod fleet;
pub mod ros;
#[cfg(feature = "zenoh")]
mod sink;

use std::sync::Arc;

use serde::Serialize;

use super::live::LiveTee;
use super::usage;
use crate::config::Loaded;
use crate::config::zenoh_table::{ZenohSettings, is_endpoint, is_ros_token};
use crate::dbc::Database;
use crate::record::recorder::{RecMsg, Tee};

#[derive(clap::Args, Debug, Clone, Default)]
pub struct ZenohArgs {
    /// Publish joint states, safety events, the gateway's state and the `[zenoh]` table's
    /// chosen signals into Zenoh, in rmw_zenoh's format (ROS 2 sees them); needs a build with
    /// the `zenoh` feature.
    #[arg(long)]
    pub zenoh: bool,
    /// Connect to this Zenoh endpoint (a router or a peer, `tcp/HOST:PORT`); repeatable,
    /// added to the `[zenoh]` table's `connect`.
    #[arg(long, value_name = "ENDPOINT", requires = "zenoh")]
    pub zenoh_connect: Vec<String>,
    /// Listen on this Zenoh endpoint (`tcp/127.0.0.1:7447`); repeatable, added to the
    /// `[zenoh]` table's `listen`.
    #[arg(long, value_name = "ENDPOINT", requires = "zenoh")]
    pub zenoh_listen: Vec<String>,
}

/// The settings `--zenoh` publishes with: the `[zenoh]` table checked, the command line's
/// endpoints added, the chosen signals found in the database (bad usage, exit 2). `None`
/// without `--zenoh`.
pub fn checked(
    args: &ZenohArgs,
    loaded: &Loaded,
    database: &Database,
) -> anyhow::Result<Option<ZenohSettings>> {
    if !args.zenoh {
        return Ok(None);
    }
    if cfg!(not(feature = "zenoh")) {
        return Err(usage(
            "--zenoh: this binary was built without the zenoh feature; build it with \
             `cargo build --features zenoh` (or `cargo install --path . --features zenoh`)",
        ));
    }
    let mut s = loaded
        .file
        .zenoh
        .validate(&loaded.path)
        .map_err(|e| usage(format!("{}: {e}", loaded.path.display())))?;
    for (flag, list, to) in [
        ("--zenoh-connect", &args.zenoh_connect, &mut s.connect),
        ("--zenoh-listen", &args.zenoh_listen, &mut s.listen),
    ] {
        if let Some(e) = list.iter().find(|e| !is_endpoint(e)) {
            return Err(usage(format!(
                "{flag} '{}': expected PROTOCOL/ADDRESS, such as tcp/127.0.0.1:7447",
                super::cut(e)
            )));
        }
        to.extend(list.iter().cloned());
    }
    for name in &s.signals {
        let Some(m) = database.message_by_name(name) else {
            return Err(usage(format!(
                "{}: zenoh.signals: no message '{}' in the DBC files",
                loaded.path.display(),
                super::cut(name)
            )));
        };
        if !is_ros_token(&m.name) {
            return Err(usage(format!(
                "{}: zenoh.signals: '{}' is not a valid ROS topic name part",
                loaded.path.display(),
                m.name
            )));
        }
    }
    Ok(Some(s))
}

/// What publishing into Zenoh did over the run (`zenoh` in `--summary-json`; left out
/// without `--zenoh`).
#[derive(Debug, Clone, Serialize, PartialEq, Eq)]
pub struct ZenohSummary {
    /// The robot's namespace.
    pub namespace: String,
    /// The Zenoh session's id (the `<zid>` of the liveliness tokens).
    pub zid: String,
    /// Samples handed to Zenoh.
    pub published: u64,
    /// Messages the Zenoh feed's queue had no room for (lossy by design: the control thread
    /// never waits).
    pub dropped: u64,
    /// Samples Zenoh refused to publish.
    pub errors: u64,
}

impl ZenohSummary {
    /// The summary's line for it.
    pub fn line(&self) -> String {
        format!(
            "zenoh /{} (zid {}): {} samples published, {} dropped by the zenoh queue, {} \
             refused by zenoh",
            self.namespace, self.zid, self.published, self.dropped, self.errors
        )
    }
}

/// A tee that hands each message to two (the live view and Zenoh).
struct Both(Arc<dyn Tee>, Arc<dyn Tee>);

impl Tee for Both {
    fn offer(&self, msg: &RecMsg) {
        self.0.offer(msg);
        self.1.offer(msg);
    }
}

/// The run's tee: the live view's, Zenoh's, both or neither.
pub fn tee(live: Option<LiveTee>, zenoh: Option<&Zenoh>) -> Option<LiveTee> {
    match (live, zenoh.map(Zenoh::tee)) {
        (Some(l), Some(z)) => Some(LiveTee(Arc::new(Both(l.0, z)))),
        (l, None) => l,
        (None, Some(z)) => Some(LiveTee(z)),
    }
}

/// Publishing into Zenoh.
pub struct Zenoh {
    #[cfg(feature = "zenoh")]
    sink: sink::ZenohSink,
    #[cfg(not(feature = "zenoh"))]
    never: std::convert::Infallible,
}

impl Zenoh {
    /// Opens the Zenoh session, declares the publishers and their liveliness tokens and
    /// starts the `zenoh` thread (call it from a thread that is not real-time: Zenoh's
    /// threads inherit its scheduling). A session that cannot be opened (an endpoint that
    /// cannot be listened on) is bad usage (exit 2).
    pub fn start(
        settings: Option<ZenohSettings>,
        database: Arc<Database>,
    ) -> anyhow::Result<Option<Zenoh>> {
        let Some(settings) = settings else {
            return Ok(None);
        };
        Self::start_with(settings, database).map(Some)
    }

    #[cfg(feature = "zenoh")]
    fn start_with(settings: ZenohSettings, database: Arc<Database>) -> anyhow::Result<Zenoh> {
        let sink = sink::ZenohSink::start(settings, database).map_err(|e| usage(e.to_string()))?;
        eprintln!("zenoh: /{} zid {}", sink.namespace(), sink.zid());
        Ok(Zenoh { sink })
    }

    #[cfg(not(feature = "zenoh"))]
    fn start_with(_settings: ZenohSettings, _database: Arc<Database>) -> anyhow::Result<Zenoh> {
        Err(usage(
            "--zenoh: this binary was built without the zenoh feature",
        ))
    }

    /// The tee to give the journal's recorder handle.
    pub fn tee(&self) -> Arc<dyn Tee> {
        #[cfg(feature = "zenoh")]
        {
            self.sink.tee()
        }
        #[cfg(not(feature = "zenoh"))]
        match self.never {}
    }

    /// Publishes what is queued, undeclares everything, closes the session and says what
    /// was published.
    pub fn finish(self) -> ZenohSummary {
        #[cfg(feature = "zenoh")]
        {
            self.sink.finish()
        }
        #[cfg(not(feature = "zenoh"))]
        match self.never {}
    }
}
