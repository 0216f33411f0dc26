//! The Zenoh sink (feature `zenoh`): the session, the publishers and their liveliness
//! tokens, the feed the journal's handle offers every message to, and the `zenoh` thread
//! that encodes and publishes (module docs of [`super`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use ::zenoh::Wait as _;
use ::zenoh::liveliness::LivelinessToken;
use ::zenoh::pubsub::Publisher;
use ::zenoh::qos::CongestionControl;

use super::ZenohSummary;
use super::ros::{self, JOINT_STATE_TYPE, JointStateJson, STRING_TYPE};
use crate::can::{BusEvent, CanId};
use crate::config::zenoh_table::ZenohSettings;
use crate::dbc::{Database, Decoded};
use crate::engine::journal::{COMMAND_TOPIC, JOINT_STATE_TOPIC, SAFETY_TOPIC};
use crate::record::recorder::{RecMsg, Tee};

/// The feed's queue, messages: a few seconds of what the filters let through.
const QUEUE: usize = 1024;

/// How long the `zenoh` thread sleeps when its queue is empty (a sample waits at most this
/// long before it is published).
const POLL: Duration = Duration::from_millis(2);

/// The gateway's command topic (phase and safety state) is sampled this often, so that a
/// change is published within this period.
const STATE_SAMPLE_NS: u64 = 20_000_000;

/// Why publishing could not start.
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    #[error("zenoh config: {0}")]
    Config(String),
    #[error("zenoh: opening the session: {0}")]
    Open(String),
    #[error("zenoh: declaring {key}: {what}")]
    Declare { key: String, what: String },
    #[error("zenoh: starting its thread: {0}")]
    Spawn(#[source] std::io::Error),
}

/// One decimation gate: the log time of the last message let through.
struct Gate {
    period_ns: u64,
    last: AtomicU64,
}

impl Gate {
    fn new(hz: f64) -> Gate {
        Gate {
            period_ns: (1e9 / hz) as u64,
            last: AtomicU64::new(0),
        }
    }

    /// Whether a message at `t_ns` passes (and if so, it is the last one).
    fn pass(&self, t_ns: u64) -> bool {
        let last = self.last.load(Ordering::Relaxed);
        if last != 0 && t_ns < last.saturating_add(self.period_ns) {
            return false;
        }
        self.last.store(t_ns.max(1), Ordering::Relaxed);
        true
    }
}

/// What the journal's handle offers every message to (on the control thread): the
/// filters, the gates and the bounded queue.
struct Feed {
    tx: SyncSender<RecMsg>,
    dropped: AtomicU64,
    joint_state: Gate,
    state: Gate,
    /// The chosen messages' IDs, each with its gate.
    signals: Vec<(CanId, Gate)>,
}

impl Feed {
    fn send(&self, msg: &RecMsg) {
        match self.tx.try_send(msg.clone()) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

impl Tee for Feed {
    /// Only what is published is copied: a joint state or a command per gate period, every
    /// safety event, a chosen message's frame per its gate period.
    fn offer(&self, msg: &RecMsg) {
        let pass = match msg {
            RecMsg::Json {
                topic, log_time_ns, ..
            } => match &**topic {
                JOINT_STATE_TOPIC => self.joint_state.pass(*log_time_ns),
                COMMAND_TOPIC => self.state.pass(*log_time_ns),
                SAFETY_TOPIC => true,
                _ => false,
            },
            RecMsg::Frame {
                event: BusEvent::Frame(f),
                log_time_ns,
                ..
            } => self
                .signals
                .iter()
                .find(|(id, _)| *id == f.id())
                .is_some_and(|(_, g)| g.pass(*log_time_ns)),
            RecMsg::Frame { .. } => false,
        };
        if pass {
            self.send(msg);
        }
    }
}

/// A publisher with its sequence number and GID.
struct Pub {
    publisher: Publisher<'static>,
    gid: [u8; 16],
    seq: i64,
}

/// The `zenoh` thread's state.
struct Publishing {
    joint_states: Pub,
    safety: Pub,
    state: Pub,
    /// Per chosen message (in the feed's order): its ID and publisher.
    signals: Vec<(CanId, Pub)>,
    database: Arc<Database>,
    decoded: Decoded,
    state_period_ns: u64,
    /// The last state published: (phase, safety), its log time.
    last_state: Option<(String, String, u64)>,
    stops: u64,
    last_stop: Option<String>,
    buf: Vec<u8>,
    text: Vec<u8>,
    published: u64,
    errors: u64,
}

/// A running Zenoh publisher.
pub struct ZenohSink {
    feed: Arc<Feed>,
    closed: Arc<AtomicBool>,
    thread: Option<JoinHandle<(u64, u64)>>,
    session: Option<::zenoh::Session>,
    tokens: Vec<LivelinessToken>,
    namespace: String,
    zid: String,
}

/// JSON text of a value, for Zenoh's `insert_json5`.
fn json<T: serde::Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// Zenoh's config: the `[zenoh]` table's file, then its keys, then its `set` table.
fn config_of(s: &ZenohSettings) -> Result<::zenoh::Config, ZenohError> {
    let mut c = match &s.config_file {
        Some(p) => ::zenoh::Config::from_file(p)
            .map_err(|e| ZenohError::Config(format!("{}: {e}", p.display())))?,
        None => ::zenoh::Config::default(),
    };
    let mut set = |k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| ZenohError::Config(format!("{k} = {v}: {e}")))
    };
    set("mode", json(s.mode.name()))?;
    if !s.connect.is_empty() {
        set("connect/endpoints", json(&s.connect))?;
    }
    if !s.listen.is_empty() {
        set("listen/endpoints", json(&s.listen))?;
    }
    set("scouting/multicast/enabled", json(&s.multicast_scouting))?;
    for (k, v) in &s.set {
        set(k, v.clone())?;
    }
    Ok(c)
}

impl ZenohSink {
    /// Opens the session and declares everything (module docs of [`super`]).
    pub fn start(s: ZenohSettings, database: Arc<Database>) -> Result<ZenohSink, ZenohError> {
        let session = ::zenoh::open(config_of(&s)?)
            .wait()
            .map_err(|e| ZenohError::Open(e.to_string()))?;
        let zid = session.zid().to_string();
        let zid_bytes = session.zid().to_le_bytes();
        let ns = s.namespace.clone();
        let d = s.domain_id;
        let mut tokens = Vec::new();
        let mut token = |key: String| -> Result<(), ZenohError> {
            let t = session
                .liveliness()
                .declare_token(key.clone())
                .wait()
                .map_err(|e| ZenohError::Declare {
                    key,
                    what: e.to_string(),
                })?;
            tokens.push(t);
            Ok(())
        };
        token(ros::node_token(d, &zid, 0, &ns))?;
        let mut eid = 0u32;
        let mut declare = |topic: String, ty: (&str, &str)| -> Result<Pub, ZenohError> {
            eid += 1;
            let key = ros::data_key(d, &topic, ty);
            let publisher = session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(|e| ZenohError::Declare {
                    key,
                    what: e.to_string(),
                })?;
            token(ros::publisher_token(d, &zid, 0, eid, &ns, &topic, ty))?;
            // The GID only has to be unique: the session's id with the entity's number.
            let mut gid = zid_bytes;
            for (g, e) in gid[12..].iter_mut().zip(eid.to_le_bytes()) {
                *g ^= e;
            }
            Ok(Pub {
                publisher,
                gid,
                seq: 0,
            })
        };
        let joint_states = declare(format!("/{ns}/joint_states"), JOINT_STATE_TYPE)?;
        let safety = declare(format!("/{ns}/safety/events"), STRING_TYPE)?;
        let state = declare(format!("/{ns}/gateway/state"), STRING_TYPE)?;
        let mut signals = Vec::new();
        let mut gates = Vec::new();
        for name in &s.signals {
            // `super::checked` found every name in this database.
            let Some(m) = database.message_by_name(name) else {
                continue;
            };
            signals.push((m.id, declare(format!("/{ns}/can/{}", m.name), STRING_TYPE)?));
            gates.push((m.id, Gate::new(s.signal_hz)));
        }
        let (tx, rx) = sync_channel(QUEUE);
        let feed = Arc::new(Feed {
            tx,
            dropped: AtomicU64::new(0),
            joint_state: Gate::new(s.joint_state_hz),
            state: Gate::new(1e9 / STATE_SAMPLE_NS as f64),
            signals: gates,
        });
        let closed = Arc::new(AtomicBool::new(false));
        let mut publishing = Publishing {
            joint_states,
            safety,
            state,
            signals,
            decoded: database.new_decoded(),
            database,
            state_period_ns: (1e9 / s.state_hz) as u64,
            last_state: None,
            stops: 0,
            last_stop: None,
            buf: Vec::with_capacity(1024),
            text: Vec::with_capacity(1024),
            published: 0,
            errors: 0,
        };
        let thread = std::thread::Builder::new()
            .name("zenoh".into())
            .spawn({
                let closed = closed.clone();
                move || publishing.receive(&rx, &closed)
            })
            .map_err(ZenohError::Spawn)?;
        Ok(ZenohSink {
            feed,
            closed,
            thread: Some(thread),
            session: Some(session),
            tokens,
            namespace: ns,
            zid,
        })
    }

    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    pub fn zid(&self) -> &str {
        &self.zid
    }

    pub fn tee(&self) -> Arc<dyn Tee> {
        self.feed.clone()
    }

    /// Publishes what is queued, undeclares the tokens, closes the session.
    pub fn finish(mut self) -> ZenohSummary {
        self.closed.store(true, Ordering::Relaxed);
        let (published, errors) = self
            .thread
            .take()
            .map_or((0, 0), |t| t.join().unwrap_or((0, 0)));
        for t in self.tokens.drain(..) {
            let _ = t.undeclare().wait();
        }
        if let Some(s) = self.session.take() {
            let _ = s.close().wait();
        }
        ZenohSummary {
            namespace: self.namespace.clone(),
            zid: self.zid.clone(),
            published,
            dropped: self.feed.dropped.load(Ordering::Relaxed),
            errors,
        }
    }
}

impl Drop for ZenohSink {
    /// A sink never finished (the command failed) still ends its thread.
    fn drop(&mut self) {
        self.closed.store(true, Ordering::Relaxed);
    }
}

/// The command topic's part the state is made of.
#[derive(serde::Deserialize)]
struct CommandJson<'a> {
    #[serde(borrow)]
    phase: std::borrow::Cow<'a, str>,
    #[serde(borrow)]
    safety: std::borrow::Cow<'a, str>,
}

/// The safety event's part the state keeps.
#[derive(serde::Deserialize)]
struct SafetyJson {
    cause: String,
}

impl Publishing {
    /// Publishes every message until the sink is closed (then what is queued); the counts
    /// published and refused.
    fn receive(&mut self, rx: &Receiver<RecMsg>, closed: &AtomicBool) -> (u64, u64) {
        loop {
            // Polled, never waited on: a receiver that waits registers with the channel, and
            // the control thread's `try_send` would then take the channel's waker lock to wake
            // it, a lock this (not real-time) thread may hold when it is preempted.
            match rx.try_recv() {
                Ok(m) => self.publish(m),
                Err(TryRecvError::Empty) => std::thread::sleep(POLL),
                Err(TryRecvError::Disconnected) => break,
            }
            if closed.load(Ordering::Relaxed) {
                while let Ok(m) = rx.try_recv() {
                    self.publish(m);
                }
                break;
            }
        }
        (self.published, self.errors)
    }

    fn put(p: &mut Pub, payload: &[u8], t_ns: u64, published: &mut u64, errors: &mut u64) {
        p.seq += 1;
        let att = ros::attachment(p.seq, i64::try_from(t_ns).unwrap_or(i64::MAX), &p.gid);
        match p
            .publisher
            .put(payload.to_vec())
            .attachment(att.to_vec())
            .wait()
        {
            Ok(()) => *published += 1,
            Err(_) => *errors += 1,
        }
    }

    fn publish(&mut self, m: RecMsg) {
        match m {
            RecMsg::Json {
                topic,
                log_time_ns,
                json,
                ..
            } => match &*topic {
                JOINT_STATE_TOPIC => {
                    let Ok(js) = serde_json::from_slice::<JointStateJson>(&json) else {
                        return;
                    };
                    ros::joint_state_cdr(&js, &mut self.buf);
                    Self::put(
                        &mut self.joint_states,
                        &self.buf,
                        log_time_ns,
                        &mut self.published,
                        &mut self.errors,
                    );
                }
                SAFETY_TOPIC => {
                    self.stops += 1;
                    if let Ok(s) = serde_json::from_slice::<SafetyJson>(&json) {
                        self.last_stop = Some(s.cause);
                    }
                    let text = String::from_utf8_lossy(&json);
                    ros::string_cdr(&text, &mut self.buf);
                    Self::put(
                        &mut self.safety,
                        &self.buf,
                        log_time_ns,
                        &mut self.published,
                        &mut self.errors,
                    );
                    // The state changes with a stop: published at once.
                    self.last_state = None;
                }
                COMMAND_TOPIC => self.state(&json, log_time_ns),
                _ => {}
            },
            RecMsg::Frame {
                bus,
                event: BusEvent::Frame(f),
                dir,
                log_time_ns,
            } => {
                let Some((_, p)) = self.signals.iter_mut().find(|(id, _)| *id == f.id()) else {
                    return;
                };
                let Some(msg) = self.database.message_by_id(f.id()) else {
                    return;
                };
                if f.is_remote() || msg.decode(f.data(), &mut self.decoded).is_err() {
                    return;
                }
                let b = &mut self.text;
                b.clear();
                b.extend_from_slice(b"{\"t_ns\":");
                crate::dbc::json::push_u64(f.t_rx_ns(), b);
                b.extend_from_slice(b",\"bus\":");
                b.extend_from_slice(serde_json::to_string(&*bus).unwrap_or_default().as_bytes());
                if dir == crate::record::raw_json::Direction::Tx {
                    b.extend_from_slice(b",\"tx\":true");
                }
                let before = b.len();
                crate::dbc::json::json_signals(msg, &self.decoded, false, b);
                if b.len() > before {
                    b.insert(before, b',');
                }
                b.push(b'}');
                ros::string_cdr(&String::from_utf8_lossy(b), &mut self.buf);
                Self::put(
                    p,
                    &self.buf,
                    log_time_ns,
                    &mut self.published,
                    &mut self.errors,
                );
            }
            RecMsg::Frame { .. } => {}
        }
    }

    /// The gateway's state from a command message: published when it changed or a state
    /// period has passed.
    fn state(&mut self, json: &[u8], t_ns: u64) {
        let Ok(c) = serde_json::from_slice::<CommandJson>(json) else {
            return;
        };
        if let Some((phase, safety, t)) = &self.last_state
            && *phase == c.phase
            && *safety == c.safety
            && t_ns < t.saturating_add(self.state_period_ns)
        {
            return;
        }
        let text = serde_json::json!({
            "t_ns": t_ns,
            "phase": c.phase,
            "safety": c.safety,
            "stops": self.stops,
            "last_stop": self.last_stop,
        })
        .to_string();
        ros::string_cdr(&text, &mut self.buf);
        Self::put(
            &mut self.state,
            &self.buf,
            t_ns,
            &mut self.published,
            &mut self.errors,
        );
        self.last_state = Some((c.phase.into_owned(), c.safety.into_owned(), t_ns));
    }
}
