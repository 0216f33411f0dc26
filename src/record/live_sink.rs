//! The live view's sink: the recorder's messages served over the Foxglove WebSocket protocol
//! (the official `foxglove` crate's server, subprotocols `foxglove.sdk.v1` and
//! `foxglove.sdk.v1.1`), read-only: no capability is advertised, so a client can subscribe
//! and nothing else.
//!
//! It is fed as a [`Tee`] of a [`RecorderHandle`](super::recorder::RecorderHandle): every
//! message the recorder is handed is offered to the sink too, which copies it into its own
//! bounded queue with `try_send` (a full queue counts the message in [`LiveStats::dropped`]) and
//! returns; while no client is connected it copies nothing. A thread of its own, `live`, takes the queue, encodes what some client subscribed
//! to and hands it to the server, whose tasks run on a one-worker runtime (`live-ws`). So
//! neither the control thread nor a bus task ever encodes, waits on a socket or takes the
//! server's locks. The server keeps a queue per client and drops a slow client's oldest
//! messages (docs/ARCHITECTURE.md, "Threads").
//!
//! Channels are the recording's, with the same JSON schemas (`jsonschema`/`json`): a JSON
//! message keeps its topic, a frame goes on `/can/<bus>/raw` (`cangate.CanFrame`), and with a
//! database the frames it describes are also served decoded on `/can/<bus>/<Message>`,
//! decimated to [`LiveSinkOptions::signal_hz`] per message (the recording is never decimated).
//! A channel is made when its first message arrives, and the server advertises it then.
//! Optionally one topic's joint state (`{t_ns, name, position, velocity}`) is also served as
//! `foxglove.JointStates` on [`JOINT_STATES_TOPIC`].

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};

use super::mcap_sink::{raw_topic, signal_schema, signal_topic};
use super::raw_json;
use super::recorder::{RecMsg, Tee};
use crate::can::BusEvent;
use crate::dbc::{Database, Decoded};

/// Topic of the `foxglove.JointStates` copy of the joint state.
pub const JOINT_STATES_TOPIC: &str = "/joint_states";

/// foxglove.JointStates as Foxglove documents it (docs.foxglove.dev/docs/sdk/schemas/joint-states:
/// `timestamp`, `joints[] {name, position, velocity, acceleration, effort}`).
const JOINT_STATES_SCHEMA: &str = r#"{"title":"foxglove.JointStates","description":"A set of joint states","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"joints":{"type":"array","items":{"title":"foxglove.JointState","type":"object","properties":{"name":{"type":"string"},"position":{"type":"number"},"velocity":{"type":"number"},"acceleration":{"type":"number"},"effort":{"type":"number"}}}}}}"#;

/// How to serve.
pub struct LiveSinkOptions {
    /// Where to listen (port 0: any free port; [`LiveSink::addr`] says which).
    pub addr: SocketAddr,
    /// The sink's queue, messages.
    pub queue: usize,
    /// Decoded signals per message at most this often, Hz.
    pub signal_hz: f64,
    /// Serve decoded signals of the frames this database describes.
    pub database: Option<Arc<Database>>,
    /// Serve this topic's joint state also as `foxglove.JointStates` (at `signal_hz`).
    pub joint_state_topic: Option<String>,
    /// The server's queue per client, messages (its oldest dropped when full).
    pub backlog: usize,
    /// Channels advertised from the start (topic, schema name, JSON schema), before their
    /// first message (a topic that may stay silent, such as the safety events).
    pub channels: Vec<(String, String, String)>,
}

/// What the sink did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LiveStats {
    /// Messages handed to the server (some client had subscribed to their channel).
    pub served: u64,
    /// Messages the sink's queue had no room for.
    pub dropped: u64,
    /// Subscriptions clients made.
    pub subscriptions: u64,
    /// Clients that connected (each connection counted once).
    pub clients: u64,
}

/// Why the live view could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The server could not listen on the address.
    #[error("live view: listening on {addr}: {source}")]
    Start {
        addr: SocketAddr,
        source: foxglove::FoxgloveError,
    },
    /// The server's runtime or the sink's thread could not be started.
    #[error("live view: starting its threads: {0}")]
    Spawn(#[source] std::io::Error),
}

/// The tee the recorder handles hold: the sink's queue.
struct Feed {
    tx: SyncSender<RecMsg>,
    dropped: AtomicU64,
    watch: Arc<Watch>,
}

impl Tee for Feed {
    /// With no client connected nothing is copied (the sender does no more than a load).
    fn offer(&self, msg: &RecMsg) {
        if self.watch.clients.load(Ordering::Relaxed) == 0 {
            return;
        }
        match self.tx.try_send(msg.clone()) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// Counts clients and subscriptions (the server calls it on its own tasks; it must not
/// block).
#[derive(Default)]
struct Watch {
    /// Clients connected now.
    clients: AtomicU64,
    /// Clients that ever connected.
    seen: AtomicU64,
    subscriptions: AtomicU64,
}

impl ServerListener for Watch {
    fn on_subscribe(&self, _client: Client, _channel: ChannelView) {
        self.subscriptions.fetch_add(1, Ordering::Relaxed);
    }

    fn on_client_connect(&self) {
        self.clients.fetch_add(1, Ordering::Relaxed);
        self.seen.fetch_add(1, Ordering::Relaxed);
    }

    fn on_client_disconnect(&self) {
        let _ = self
            .clients
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
    }
}

/// A running live view.
pub struct LiveSink {
    feed: Arc<Feed>,
    closed: Arc<AtomicBool>,
    thread: Option<JoinHandle<u64>>,
    server: Option<WebSocketServerHandle>,
    watch: Arc<Watch>,
    rt: Option<tokio::runtime::Runtime>,
    addr: SocketAddr,
}

impl LiveSink {
    /// Starts the server and the sink's thread. Threads started here inherit the caller's
    /// scheduling: start it from a thread that is not real-time.
    pub fn start(o: LiveSinkOptions) -> Result<LiveSink, LiveError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("live-ws")
            .enable_all()
            .build()
            .map_err(LiveError::Spawn)?;
        let ctx = Context::new();
        let watch = Arc::new(Watch::default());
        let server = foxglove::WebSocketServer::new()
            .name("cangate")
            .bind(o.addr.ip().to_string(), o.addr.port())
            .context(&ctx)
            .listener(watch.clone())
            .message_backlog_size(o.backlog.max(1))
            .tokio_runtime(rt.handle());
        let server = rt
            .block_on(server.start())
            .map_err(|source| LiveError::Start {
                addr: o.addr,
                source,
            })?;
        let addr = SocketAddr::new(o.addr.ip(), server.port());
        let (tx, rx) = sync_channel(o.queue.max(1));
        let feed = Arc::new(Feed {
            tx,
            dropped: AtomicU64::new(0),
            watch: watch.clone(),
        });
        let closed = Arc::new(AtomicBool::new(false));
        let mut serving = Serving::new(ctx, &o);
        for (topic, name, schema) in &o.channels {
            let _ = serving.channel(&Arc::from(topic.as_str()), name, schema);
        }
        let thread = std::thread::Builder::new()
            .name("live".into())
            .spawn({
                let closed = closed.clone();
                move || serving.receive(&rx, &closed)
            })
            .map_err(LiveError::Spawn)?;
        Ok(LiveSink {
            feed,
            closed,
            thread: Some(thread),
            server: Some(server),
            watch,
            rt: Some(rt),
            addr,
        })
    }

    /// The address the server listens on (the chosen port when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The `ws://` URL a client connects to.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// The tee to give a recorder handle.
    pub fn tee(&self) -> Arc<dyn Tee> {
        self.feed.clone()
    }

    /// Messages the queue had no room for so far.
    pub fn dropped(&self) -> u64 {
        self.feed.dropped.load(Ordering::Relaxed)
    }

    /// Serves what is queued, stops the server (its clients are disconnected) and says what
    /// the sink did. Handles still holding the tee count later messages as dropped.
    pub fn finish(mut self) -> LiveStats {
        self.closed.store(true, Ordering::Relaxed);
        let served = self.thread.take().map_or(0, |t| t.join().unwrap_or(0));
        if let Some(s) = self.server.take() {
            // The shutdown handle only waits; the tasks end with the runtime below.
            drop(s.stop());
        }
        if let Some(rt) = self.rt.take() {
            rt.shutdown_timeout(Duration::from_millis(200));
        }
        LiveStats {
            served,
            dropped: self.dropped(),
            subscriptions: self.watch.subscriptions.load(Ordering::Relaxed),
            clients: self.watch.seen.load(Ordering::Relaxed),
        }
    }
}

impl Drop for LiveSink {
    /// A sink never finished (the command failed) still ends its thread.
    fn drop(&mut self) {
        self.closed.store(true, Ordering::Relaxed);
    }
}

/// A channel served at most once a period: the channel and the log time of the last message.
type Decimated = (Arc<RawChannel>, u64);

/// The sink thread's state: the channels made so far, the decoder and the decimation.
struct Serving {
    ctx: Arc<Context>,
    channels: HashMap<Arc<str>, Option<Arc<RawChannel>>>,
    /// Per bus, its raw topic.
    raw_topics: HashMap<Arc<str>, Arc<str>>,
    /// Per (raw topic, CAN ID with bit 31 for extended): the message's channel and the log
    /// time of the last one served.
    signals: HashMap<(Arc<str>, u32), Option<Decimated>>,
    database: Option<Arc<Database>>,
    decoded: Option<Decoded>,
    period_ns: u64,
    joint_state_topic: Option<String>,
    joint_states: Option<Decimated>,
    buf: Vec<u8>,
    served: u64,
}

impl Serving {
    fn new(ctx: Arc<Context>, o: &LiveSinkOptions) -> Serving {
        let period_ns = if o.signal_hz.is_finite() && o.signal_hz > 0.0 {
            (1e9 / o.signal_hz) as u64
        } else {
            0
        };
        Serving {
            ctx,
            channels: HashMap::new(),
            raw_topics: HashMap::new(),
            signals: HashMap::new(),
            decoded: o.database.as_ref().map(|db| db.new_decoded()),
            database: o.database.clone(),
            period_ns,
            joint_state_topic: o.joint_state_topic.clone(),
            joint_states: None,
            buf: Vec::with_capacity(512),
            served: 0,
        }
    }

    /// Serves every message until the sink is closed (then what is queued); the count served.
    fn receive(&mut self, rx: &Receiver<RecMsg>, closed: &AtomicBool) -> u64 {
        loop {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(m) => self.serve(m),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if closed.load(Ordering::Relaxed) {
                while let Ok(m) = rx.try_recv() {
                    self.serve(m);
                }
                break;
            }
        }
        self.served
    }

    fn serve(&mut self, m: RecMsg) {
        match m {
            RecMsg::Frame {
                bus,
                event,
                dir,
                log_time_ns,
            } => {
                let topic = self
                    .raw_topics
                    .entry(bus.clone())
                    .or_insert_with(|| Arc::from(raw_topic(&bus)))
                    .clone();
                if let Some(ch) = self.channel(&topic, raw_json::SCHEMA_NAME, raw_json::SCHEMA)
                    && ch.has_sinks()
                {
                    raw_json::encode_dir(&event, dir, &mut self.buf);
                    ch.log_with_meta(&self.buf, PartialMetadata::with_log_time(log_time_ns));
                    self.served += 1;
                }
                if let BusEvent::Frame(f) = event
                    && !f.is_remote()
                {
                    let tx = dir == raw_json::Direction::Tx;
                    self.signals_of(&bus, topic, &f, tx, log_time_ns);
                }
            }
            RecMsg::Json {
                topic,
                schema_name,
                schema,
                log_time_ns,
                json,
                ..
            } => {
                if let Some(ch) = self.channel(&topic, schema_name, schema)
                    && ch.has_sinks()
                {
                    ch.log_with_meta(&json, PartialMetadata::with_log_time(log_time_ns));
                    self.served += 1;
                }
                if self.joint_state_topic.as_deref() == Some(&*topic) {
                    self.joint_states(&json, log_time_ns);
                }
            }
        }
    }

    /// The channel of `topic`, made on its first message (`None`: the SDK refused it, which it
    /// does only for an empty topic or encoding; never asked again).
    fn channel(
        &mut self,
        topic: &Arc<str>,
        schema_name: &str,
        schema: &str,
    ) -> Option<Arc<RawChannel>> {
        if let Some(ch) = self.channels.get(topic) {
            return ch.clone();
        }
        let ch = json_channel(&self.ctx, topic, schema_name, schema.to_string());
        self.channels.insert(topic.clone(), ch.clone());
        ch
    }

    /// The decoded signals of frame `f` of `bus`, at most once per period per message.
    fn signals_of(
        &mut self,
        bus: &str,
        raw: Arc<str>,
        f: &crate::can::Frame,
        tx: bool,
        log_time_ns: u64,
    ) {
        let (Some(db), Some(decoded)) = (&self.database, &mut self.decoded) else {
            return;
        };
        let key = (raw, f.id().raw() | (u32::from(f.id().is_extended()) << 31));
        let entry = self.signals.entry(key).or_insert_with(|| {
            let m = db.message_by_id(f.id())?;
            let ch = json_channel(
                &self.ctx,
                &signal_topic(bus, &m.name),
                &format!("cangate.dbc.{}", m.name),
                signal_schema(m),
            )?;
            Some((ch, 0))
        });
        let Some((ch, last)) = entry else { return };
        if (*last != 0 && log_time_ns < last.saturating_add(self.period_ns)) || !ch.has_sinks() {
            return;
        }
        let Some(m) = db.message_by_id(f.id()) else {
            return;
        };
        // A frame that does not decode (wrong length) is on the raw channel only.
        if m.decode(f.data(), decoded).is_err() {
            return;
        }
        *last = log_time_ns;
        let b = &mut self.buf;
        b.clear();
        b.extend_from_slice(b"{\"t_ns\":");
        crate::dbc::json::push_u64(f.t_rx_ns(), b);
        if tx {
            b.extend_from_slice(b",\"tx\":true");
        }
        let before = b.len();
        crate::dbc::json::json_signals(m, decoded, false, b);
        if b.len() > before {
            b.insert(before, b',');
        }
        b.push(b'}');
        ch.log_with_meta(b, PartialMetadata::with_log_time(log_time_ns));
        self.served += 1;
    }

    /// The `foxglove.JointStates` copy of a joint state, at most once per period.
    fn joint_states(&mut self, json: &[u8], log_time_ns: u64) {
        if self.joint_states.is_none() {
            let ch = json_channel(
                &self.ctx,
                JOINT_STATES_TOPIC,
                "foxglove.JointStates",
                JOINT_STATES_SCHEMA.to_string(),
            );
            let Some(ch) = ch else { return };
            self.joint_states = Some((ch, 0));
        }
        let Some((ch, last)) = &mut self.joint_states else {
            return;
        };
        if (*last != 0 && log_time_ns < last.saturating_add(self.period_ns)) || !ch.has_sinks() {
            return;
        }
        let Some(out) = joint_states_json(json) else {
            return;
        };
        *last = log_time_ns;
        ch.log_with_meta(&out, PartialMetadata::with_log_time(log_time_ns));
        self.served += 1;
    }
}

/// A JSON channel of the sink's context.
fn json_channel(
    ctx: &Arc<Context>,
    topic: &str,
    schema_name: &str,
    schema: String,
) -> Option<Arc<RawChannel>> {
    ctx.channel_builder(topic)
        .message_encoding("json")
        .schema(Schema::new(schema_name, "jsonschema", schema.into_bytes()))
        .build_raw()
        .ok()
}

#[derive(serde::Deserialize)]
struct JointStateIn {
    t_ns: u64,
    name: Vec<String>,
    position: Vec<Option<f64>>,
    velocity: Vec<Option<f64>>,
}

#[derive(serde::Serialize)]
struct Stamp {
    sec: u64,
    nsec: u64,
}

#[derive(serde::Serialize)]
struct JointOut<'a> {
    name: &'a str,
    position: Option<f64>,
    velocity: Option<f64>,
}

#[derive(serde::Serialize)]
struct JointStatesOut<'a> {
    timestamp: Stamp,
    joints: Vec<JointOut<'a>>,
}

/// `{t_ns, name, position, velocity}` as `foxglove.JointStates` (`None`: not such a message).
fn joint_states_json(json: &[u8]) -> Option<Vec<u8>> {
    let js: JointStateIn = serde_json::from_slice(json).ok()?;
    let joints = js
        .name
        .iter()
        .enumerate()
        .map(|(i, n)| JointOut {
            name: n,
            position: js.position.get(i).copied().flatten(),
            velocity: js.velocity.get(i).copied().flatten(),
        })
        .collect();
    let out = JointStatesOut {
        timestamp: Stamp {
            sec: js.t_ns / 1_000_000_000,
            nsec: js.t_ns % 1_000_000_000,
        },
        joints,
    };
    serde_json::to_vec(&out).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_joint_state_becomes_foxglove_joint_states() {
        let j =
            br#"{"t_ns":2500000000,"name":["a","b"],"position":[0.5,null],"velocity":[1.0,2.0]}"#;
        let out = joint_states_json(j).expect("converted");
        let v: serde_json::Value = serde_json::from_slice(&out).expect("json");
        assert_eq!(v["timestamp"]["sec"], 2);
        assert_eq!(v["timestamp"]["nsec"], 500_000_000);
        assert_eq!(v["joints"][0]["name"], "a");
        assert_eq!(v["joints"][0]["position"], 0.5);
        assert!(v["joints"][1]["position"].is_null());
        assert_eq!(v["joints"][1]["velocity"], 2.0);
        assert!(joint_states_json(b"{\"t_ns\":1}").is_none());
        assert!(joint_states_json(b"garbage").is_none());
    }

    #[test]
    fn a_full_queue_counts_and_never_blocks() {
        let (tx, _rx) = sync_channel(2);
        let watch = Arc::new(Watch::default());
        let feed = Feed {
            tx,
            dropped: AtomicU64::new(0),
            watch: watch.clone(),
        };
        let msg = RecMsg::Json {
            topic: Arc::from("/t"),
            schema_name: "s",
            schema: "{}",
            log_time_ns: 1,
            publish_time_ns: 1,
            json: b"{}".to_vec(),
            recycle: None,
        };
        // No client: nothing is copied.
        feed.offer(&msg);
        assert_eq!(feed.dropped.load(Ordering::Relaxed), 0);
        watch.on_client_connect();
        for _ in 0..5 {
            feed.offer(&msg);
        }
        assert_eq!(feed.dropped.load(Ordering::Relaxed), 3);
        watch.on_client_disconnect();
        watch.on_client_disconnect();
        assert_eq!(watch.clients.load(Ordering::Relaxed), 0);
        assert_eq!(
            watch.seen.load(Ordering::Relaxed),
            1,
            "clients seen stay counted"
        );
    }
}
