//! The gateway's journal: everything it saw and did, into a recording, in the order it happened.
//!
//! The runtime calls the gateway through a [`Journal`] when it records. The journal writes:
//!
//! | topic | schema | what |
//! | --- | --- | --- |
//! | `/can/<bus>/raw` | `cangate.CanFrame` | every frame handed to the gateway (log time = the time it was handed over, which is the `now` the gateway was given), every frame it sent (`"tx":true`), and frames its input queue had no room for (`"dropped":true`) |
//! | `/can/<bus>/<Message>` | `cangate.dbc.<Message>` | the same frames decoded (when the recorder has the database) |
//! | `/gateway/input` | `cangate.GatewayInput` | the control ticks and the runtime's other calls (overrun, shutdown, reset) |
//! | `/gateway/tx_error` | `cangate.TxError` | a frame the bus refused (TX queue full) |
//! | `/gateway/joint_state` | `cangate.JointState` | per tick: fused position and velocity, reference, error |
//! | `/gateway/command` | `cangate.JointCommand` | per tick: the torque command, the phase and the safety state |
//! | `/safety/events` | `cangate.SafetyEvent` | every stop: cause, category, latency, state at the decision |
//! | `/gateway/metrics` | `cangate.GatewayMetrics` | once a second: frame and fault counters |
//! | `/tf` | `foxglove.FrameTransforms` | 50 times a second: the pose of every link and the tool |
//!
//! Every one of these is computed from the gateway's inputs and its simulated or real `now`, so
//! resim ([`crate::record::resim`]) can re-run the inputs and get the same bytes; wall-clock
//! figures (loop lateness, compute time) go on `/gateway/timing`, written by [`super::run`]
//! only.

use std::sync::Arc;

use serde::Serialize;

use super::gateway::{Gateway, Tx};
use crate::can::{BusEvent, BusIoError, Frame};
use crate::record::raw_json::Direction;
use crate::record::recorder::{RecorderHandle, Schema};

/// Topic of the gateway's inputs other than frames.
pub const INPUT_TOPIC: &str = "/gateway/input";
/// Topic of frames the bus refused.
pub const TX_ERROR_TOPIC: &str = "/gateway/tx_error";
/// Topic of safety events.
pub const SAFETY_TOPIC: &str = "/safety/events";
/// Topic of the joint state.
pub const JOINT_STATE_TOPIC: &str = "/gateway/joint_state";
/// Topic of the joint commands.
pub const COMMAND_TOPIC: &str = "/gateway/command";
/// Topic of the counters.
pub const METRICS_TOPIC: &str = "/gateway/metrics";
/// Topic of the link frames.
pub const TF_TOPIC: &str = "/tf";
/// Topic of the wall-clock timing figures (live runs only).
pub const TIMING_TOPIC: &str = "/gateway/timing";

pub static INPUT_SCHEMA: Schema = Schema {
    name: "cangate.GatewayInput",
    text: r#"{"title":"cangate.GatewayInput","description":"A call the runtime made into the gateway other than a received frame","type":"object","properties":{"t_ns":{"type":"integer","description":"the gateway's now, ns"},"op":{"type":"string","enum":["tick","overrun","shutdown","reset"]}},"required":["t_ns","op"]}"#,
};

pub static TX_ERROR_SCHEMA: Schema = Schema {
    name: "cangate.TxError",
    text: r#"{"title":"cangate.TxError","description":"A frame the bus refused","type":"object","properties":{"t_ns":{"type":"integer"},"bus":{"type":"string"},"id":{"type":"integer"},"extended":{"type":"boolean"},"error":{"type":"string","enum":["tx_queue_full","would_block","other"]}},"required":["t_ns","bus","id","error"]}"#,
};

pub static SAFETY_SCHEMA: Schema = Schema {
    name: "cangate.SafetyEvent",
    text: r#"{"title":"cangate.SafetyEvent","description":"A stop the safety supervisor decided (a new stop or an escalation)","type":"object","properties":{"t_ns":{"type":"integer","description":"when the supervisor decided, ns"},"class":{"type":"string"},"cause":{"type":"string"},"category":{"type":"integer","description":"IEC 60204-1 stop category"},"latency_us":{"type":"number","description":"violating frame (or missed deadline) to the first stop frame, on the gateway's clock"},"state":{"type":"string","description":"supervisor state after the decision"},"q_rad":{"type":"array","items":{"type":["number","null"]}},"qd_rad_s":{"type":"array","items":{"type":["number","null"]}},"tool_speed_m_s":{"type":["number","null"]},"separation_m":{"type":["number","null"]}},"required":["t_ns","class","cause","category","latency_us"]}"#,
};

pub static JOINT_STATE_SCHEMA: Schema = Schema {
    name: "cangate.JointState",
    text: r#"{"title":"cangate.JointState","description":"Fused joint state and reference, per control tick","type":"object","properties":{"t_ns":{"type":"integer"},"name":{"type":"array","items":{"type":"string"}},"position":{"type":"array","items":{"type":["number","null"]},"description":"rad"},"velocity":{"type":"array","items":{"type":["number","null"]},"description":"rad/s"},"reference":{"type":"array","items":{"type":["number","null"]},"description":"rad"},"reference_velocity":{"type":"array","items":{"type":["number","null"]},"description":"rad/s"},"error":{"type":"array","items":{"type":["number","null"]},"description":"reference - position, rad"}},"required":["t_ns","name","position","velocity"]}"#,
};

pub static COMMAND_SCHEMA: Schema = Schema {
    name: "cangate.JointCommand",
    text: r#"{"title":"cangate.JointCommand","description":"The controller's torque command per tick, with the phase and safety state","type":"object","properties":{"t_ns":{"type":"integer"},"phase":{"type":"string"},"safety":{"type":"string"},"effort":{"type":"array","items":{"type":["number","null"]},"description":"N m"}},"required":["t_ns","phase","safety","effort"]}"#,
};

pub static METRICS_SCHEMA: Schema = Schema {
    name: "cangate.GatewayMetrics",
    text: r#"{"title":"cangate.GatewayMetrics","description":"Counters since the start, once a second","type":"object","properties":{"t_ns":{"type":"integer"},"ticks":{"type":"integer"},"device_faults":{"type":"integer"},"stale_events":{"type":"integer"},"stops":{"type":"integer"},"buses":{"type":"array","items":{"type":"object","properties":{"bus":{"type":"string"},"rx":{"type":"integer"},"tx":{"type":"integer"},"errors":{"type":"integer"},"tx_full":{"type":"integer"},"wire_us":{"type":"number","description":"worst-case wire time of the frames so far, us"}}}}},"required":["t_ns","ticks"]}"#,
};

pub static TIMING_SCHEMA: Schema = Schema {
    name: "cangate.LoopTiming",
    text: r#"{"title":"cangate.LoopTiming","description":"Wall-clock figures of the control loop since the start, once a second","type":"object","properties":{"t_ns":{"type":"integer"},"lateness_us":{"type":"object","properties":{"p50":{"type":"number"},"p99":{"type":"number"},"max":{"type":"number"}}},"compute_us":{"type":"object","properties":{"p50":{"type":"number"},"p99":{"type":"number"},"max":{"type":"number"}}},"overruns":{"type":"integer"},"rx_dropped":{"type":"integer"}},"required":["t_ns"]}"#,
};

/// foxglove.FrameTransforms, as Foxglove publishes its JSON schema.
pub static TF_SCHEMA: Schema = Schema {
    name: "foxglove.FrameTransforms",
    text: r#"{"title":"foxglove.FrameTransforms","description":"An array of FrameTransform messages","$comment":"Generated by https://github.com/foxglove/schemas","type":"object","properties":{"transforms":{"type":"array","items":{"title":"foxglove.FrameTransform","description":"A transform between two reference frames in 3D space","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"description":"Timestamp of transform"},"parent_frame_id":{"type":"string","description":"Name of the parent frame"},"child_frame_id":{"type":"string","description":"Name of the child frame"},"translation":{"title":"foxglove.Vector3","description":"Translation component of the transform","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"rotation":{"title":"foxglove.Quaternion","description":"Rotation component of the transform","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}},"description":"Array of transforms"}}}"#,
};

/// The frame of the robot's base in `/tf`.
pub const BASE_FRAME: &str = "base";
/// `/tf` is written every this many ns of the gateway's clock.
const TF_PERIOD_NS: u64 = 20_000_000;
/// `/gateway/metrics` is written every this many ns.
const METRICS_PERIOD_NS: u64 = 1_000_000_000;

/// The gateway's journal into a recorder.
pub struct Journal {
    rec: RecorderHandle,
    buses: Vec<Arc<str>>,
    joints: Vec<String>,
    topics: Topics,
    stops_seen: usize,
    next_tf_ns: u64,
    next_metrics_ns: u64,
    /// When set, a copy of every safety event written (resim compares them).
    pub kept_events: Option<Vec<Vec<u8>>>,
}

struct Topics {
    input: Arc<str>,
    tx_error: Arc<str>,
    safety: Arc<str>,
    joint_state: Arc<str>,
    command: Arc<str>,
    metrics: Arc<str>,
    tf: Arc<str>,
    timing: Arc<str>,
}

/// A `Tx` that records what it sends.
struct JournalTx<'a, T: Tx> {
    inner: &'a mut T,
    rec: &'a RecorderHandle,
    buses: &'a [Arc<str>],
    topic: &'a Arc<str>,
    now_ns: u64,
}

impl<T: Tx> Tx for JournalTx<'_, T> {
    fn send(&mut self, bus: usize, frame: &Frame) -> Result<(), BusIoError> {
        let r = self.inner.send(bus, frame);
        let name = self.buses.get(bus).map_or("?", |b| b);
        match &r {
            Ok(()) => {
                if let Some(b) = self.buses.get(bus) {
                    let ev = BusEvent::Frame(frame.with_timestamp(self.now_ns));
                    self.rec.frame_dir(b, &ev, Direction::Tx, self.now_ns);
                }
            }
            Err(e) => {
                let kind = match e {
                    BusIoError::TxQueueFull(_) => "tx_queue_full",
                    BusIoError::WouldBlock(_) => "would_block",
                    _ => "other",
                };
                let json = serde_json::json!({
                    "t_ns": self.now_ns,
                    "bus": name,
                    "id": frame.id().raw(),
                    "extended": frame.id().is_extended(),
                    "error": kind,
                });
                self.rec.json(
                    self.topic,
                    &TX_ERROR_SCHEMA,
                    self.now_ns,
                    json.to_string().into_bytes(),
                );
            }
        }
        r
    }
}

#[derive(Serialize)]
struct JointStateMsg<'a> {
    t_ns: u64,
    name: &'a [String],
    position: &'a [f64],
    velocity: &'a [f64],
    reference: &'a [f64],
    reference_velocity: &'a [f64],
    error: Vec<f64>,
}

#[derive(Serialize)]
struct CommandMsg<'a> {
    t_ns: u64,
    phase: &'static str,
    safety: String,
    effort: &'a [f64],
}

#[derive(Serialize)]
struct SafetyMsg<'a> {
    t_ns: u64,
    class: &'static str,
    cause: String,
    category: u8,
    latency_us: f64,
    state: String,
    q_rad: &'a [f64],
    qd_rad_s: &'a [f64],
    tool_speed_m_s: Option<f64>,
    separation_m: Option<f64>,
}

#[derive(Serialize)]
struct BusCounts<'a> {
    bus: &'a str,
    rx: u64,
    tx: u64,
    errors: u64,
    tx_full: u64,
    /// Worst-case wire time of the frames so far, µs (the bus load is its rate).
    wire_us: f64,
}

#[derive(Serialize)]
struct MetricsMsg<'a> {
    t_ns: u64,
    ticks: u64,
    device_faults: u64,
    stale_events: u64,
    stops: usize,
    buses: Vec<BusCounts<'a>>,
}

#[derive(Serialize)]
struct Stamp {
    sec: u64,
    nsec: u64,
}

#[derive(Serialize)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Serialize)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Serialize)]
struct TransformMsg<'a> {
    timestamp: Stamp,
    parent_frame_id: &'static str,
    child_frame_id: &'a str,
    translation: Xyz,
    rotation: Quat,
}

#[derive(Serialize)]
struct TransformsMsg<'a> {
    transforms: Vec<TransformMsg<'a>>,
}

fn to_json(v: &impl Serialize) -> Vec<u8> {
    // Serializing these plain structs cannot fail; an empty object is the fallback anyway.
    serde_json::to_vec(v).unwrap_or_else(|_| b"{}".to_vec())
}

impl Journal {
    /// A journal into `rec` for a gateway on buses `buses` (the config's order).
    pub fn new(rec: RecorderHandle, buses: &[String], joints: &[String]) -> Journal {
        let t = |s: &str| Arc::<str>::from(s);
        Journal {
            rec,
            buses: buses.iter().map(|b| t(b)).collect(),
            joints: joints.to_vec(),
            topics: Topics {
                input: t(INPUT_TOPIC),
                tx_error: t(TX_ERROR_TOPIC),
                safety: t(SAFETY_TOPIC),
                joint_state: t(JOINT_STATE_TOPIC),
                command: t(COMMAND_TOPIC),
                metrics: t(METRICS_TOPIC),
                tf: t(TF_TOPIC),
                timing: t(TIMING_TOPIC),
            },
            stops_seen: 0,
            next_tf_ns: 0,
            next_metrics_ns: 0,
            kept_events: None,
        }
    }

    fn input(&self, op: &str, now_ns: u64) {
        let mut json = Vec::with_capacity(48);
        json.extend_from_slice(b"{\"t_ns\":");
        crate::dbc::json::push_u64(now_ns, &mut json);
        json.extend_from_slice(b",\"op\":\"");
        json.extend_from_slice(op.as_bytes());
        json.extend_from_slice(b"\"}");
        self.rec
            .json(&self.topics.input, &INPUT_SCHEMA, now_ns, json);
    }

    /// Hands a received event to the gateway, recording it and what the gateway sends.
    pub fn on_event(
        &mut self,
        gw: &mut Gateway,
        bus: usize,
        ev: &BusEvent,
        now_ns: u64,
        tx: &mut impl Tx,
    ) {
        if let Some(b) = self.buses.get(bus) {
            self.rec.frame_dir(b, ev, Direction::Rx, now_ns);
        }
        let mut jtx = JournalTx {
            inner: tx,
            rec: &self.rec,
            buses: &self.buses,
            topic: &self.topics.tx_error,
            now_ns,
        };
        gw.on_event(bus, ev, now_ns, &mut jtx);
        self.safety_events(gw, now_ns);
    }

    /// Records a received event the gateway never saw (its input queue was full).
    pub fn dropped(&self, bus: usize, ev: &BusEvent, log_time_ns: u64) {
        if let Some(b) = self.buses.get(bus) {
            self.rec.frame_dir(b, ev, Direction::RxDropped, log_time_ns);
        }
    }

    /// A control tick, recorded with the state and commands it produced.
    pub fn tick(&mut self, gw: &mut Gateway, now_ns: u64, tx: &mut impl Tx) {
        self.input("tick", now_ns);
        let mut jtx = JournalTx {
            inner: tx,
            rec: &self.rec,
            buses: &self.buses,
            topic: &self.topics.tx_error,
            now_ns,
        };
        gw.tick(now_ns, &mut jtx);
        self.safety_events(gw, now_ns);
        self.state(gw, now_ns);
    }

    /// Tells the gateway the last tick overran.
    pub fn set_overrun(&mut self, gw: &mut Gateway, now_ns: u64) {
        self.input("overrun", now_ns);
        gw.set_overrun();
    }

    /// Asks the gateway for a controlled stop.
    pub fn request_shutdown(&mut self, gw: &mut Gateway, now_ns: u64) {
        self.input("shutdown", now_ns);
        gw.request_shutdown();
    }

    /// The operator's reset.
    pub fn reset(&mut self, gw: &mut Gateway, now_ns: u64) -> Result<(), String> {
        self.input("reset", now_ns);
        gw.reset(now_ns)
    }

    /// Wall-clock figures of a live run (never compared by resim).
    pub fn timing(&self, now_ns: u64, json: Vec<u8>) {
        self.rec
            .json(&self.topics.timing, &TIMING_SCHEMA, now_ns, json);
    }

    fn safety_events(&mut self, gw: &Gateway, now_ns: u64) {
        let stops = gw.supervisor().stops();
        if stops.len() == self.stops_seen {
            return;
        }
        for (i, s) in stops.iter().enumerate().skip(self.stops_seen) {
            let n = s.snapshot.n.min(s.snapshot.q_rad.len());
            let latency_ns = gw
                .metrics
                .stop_latency_ns
                .get(i)
                .copied()
                .unwrap_or(s.latency_ns);
            let msg = SafetyMsg {
                t_ns: s.t_ns,
                class: s.cause.class.name(),
                cause: s.cause.to_string(),
                category: s.category.number(),
                latency_us: latency_ns as f64 / 1e3,
                state: format!("{:?}", gw.supervisor().state()),
                q_rad: &s.snapshot.q_rad[..n],
                qd_rad_s: &s.snapshot.qd_rad_s[..n],
                tool_speed_m_s: s.snapshot.tool_speed_m_s,
                separation_m: s.snapshot.separation_m,
            };
            let json = to_json(&msg);
            if let Some(k) = &mut self.kept_events {
                k.push(json.clone());
            }
            self.rec
                .json(&self.topics.safety, &SAFETY_SCHEMA, now_ns, json);
        }
        self.stops_seen = stops.len();
    }

    fn state(&mut self, gw: &Gateway, now_ns: u64) {
        let q = gw.q();
        let r = gw.q_ref();
        let js = JointStateMsg {
            t_ns: now_ns,
            name: &self.joints,
            position: q,
            velocity: gw.qd(),
            reference: r,
            reference_velocity: gw.qd_ref(),
            error: r.iter().zip(q).map(|(r, q)| r - q).collect(),
        };
        self.rec.json(
            &self.topics.joint_state,
            &JOINT_STATE_SCHEMA,
            now_ns,
            to_json(&js),
        );
        let cmd = CommandMsg {
            t_ns: now_ns,
            phase: gw.phase().name(),
            safety: format!("{:?}", gw.supervisor().state()),
            effort: gw.tau_cmd(),
        };
        self.rec
            .json(&self.topics.command, &COMMAND_SCHEMA, now_ns, to_json(&cmd));
        if now_ns >= self.next_tf_ns {
            self.next_tf_ns = now_ns + TF_PERIOD_NS;
            self.transforms(gw, now_ns);
        }
        if now_ns >= self.next_metrics_ns {
            self.next_metrics_ns = now_ns + METRICS_PERIOD_NS;
            let m = &gw.metrics;
            let buses = self
                .buses
                .iter()
                .enumerate()
                .map(|(i, b)| BusCounts {
                    bus: b,
                    rx: m.rx_frames.get(i).copied().unwrap_or(0),
                    tx: m.tx_frames.get(i).copied().unwrap_or(0),
                    errors: m.rx_errors.get(i).copied().unwrap_or(0),
                    tx_full: m.tx_full.get(i).copied().unwrap_or(0),
                    wire_us: m.wire_us.get(i).copied().unwrap_or(0.0),
                })
                .collect();
            let msg = MetricsMsg {
                t_ns: now_ns,
                ticks: m.ticks,
                device_faults: m.device_faults,
                stale_events: m.stale_events,
                stops: gw.supervisor().stops().len(),
                buses,
            };
            self.rec
                .json(&self.topics.metrics, &METRICS_SCHEMA, now_ns, to_json(&msg));
        }
    }

    fn transforms(&self, gw: &Gateway, now_ns: u64) {
        let model = gw.model();
        let q = gw.q();
        let stamp = || Stamp {
            sec: now_ns / 1_000_000_000,
            nsec: now_ns % 1_000_000_000,
        };
        let names: Vec<String> = (1..=q.len())
            .map(|k| format!("link{k}"))
            .chain(std::iter::once("tool".to_string()))
            .collect();
        let mut transforms = Vec::with_capacity(q.len() + 1);
        for (k, name) in names.iter().enumerate() {
            let pose = if k < q.len() {
                model.link_pose(q, k + 1)
            } else {
                model.forward_kinematics(q)
            };
            let Ok(p) = pose else { continue };
            let t = p.translation.vector;
            let r = p.rotation.quaternion();
            transforms.push(TransformMsg {
                timestamp: stamp(),
                parent_frame_id: BASE_FRAME,
                child_frame_id: name,
                translation: Xyz {
                    x: t.x,
                    y: t.y,
                    z: t.z,
                },
                rotation: Quat {
                    x: r.i,
                    y: r.j,
                    z: r.k,
                    w: r.w,
                },
            });
        }
        if !transforms.is_empty() {
            self.rec.json(
                &self.topics.tf,
                &TF_SCHEMA,
                now_ns,
                to_json(&TransformsMsg { transforms }),
            );
        }
    }
}

/// Metadata key (in the "cangate" record): whether the gateway waited for an operator reset
/// after a stop (`true`/`false`), which resim sets up the same way.
pub const WAIT_FOR_RESET_KEY: &str = "wait_for_reset";

/// Attachment media type of the config.
pub const CONFIG_MEDIA_TYPE: &str = "application/toml";
/// Attachment media type of a DBC file (in the config's order).
pub const DBC_MEDIA_TYPE: &str = "text/x-dbc";
/// Attachment media type of the URDF of a URDF model.
pub const URDF_MEDIA_TYPE: &str = "application/xml+urdf";

/// FNV-1a, 64 bits: the config hash in the recording's metadata (identity, not security).
pub fn fnv1a64(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// What a gateway recording carries besides its messages: metadata (version, command, config
/// path and hash) and, as attachments, the config, its DBC files in order and its URDF.
pub fn recording_options(
    loaded: &crate::config::Loaded,
    command: &str,
    t0_ns: u64,
    database: Arc<crate::dbc::Database>,
    lossless: bool,
) -> Result<crate::record::recorder::RecorderOptions, String> {
    use crate::record::recorder::{AttachmentFile, RecorderOptions};
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
    meta.insert("command".to_string(), command.to_string());
    meta.insert("config".to_string(), loaded.path.display().to_string());
    meta.insert(
        "config_fnv1a64".to_string(),
        format!("{:016x}", fnv1a64(loaded.text.as_bytes())),
    );
    let name_of = |p: &std::path::Path| {
        p.file_name().map_or_else(
            || p.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    };
    let mut attachments = vec![AttachmentFile {
        name: name_of(&loaded.path),
        media_type: CONFIG_MEDIA_TYPE.into(),
        data: loaded.text.clone().into_bytes(),
    }];
    for p in loaded.dbc_paths() {
        let data = std::fs::read(&p).map_err(|e| format!("reading {}: {e}", p.display()))?;
        attachments.push(AttachmentFile {
            name: name_of(&p),
            media_type: DBC_MEDIA_TYPE.into(),
            data,
        });
    }
    if let crate::model::ModelConfig::Urdf(u) = &loaded.file.model {
        let p = loaded.resolve(&u.path);
        let data = std::fs::read(&p).map_err(|e| format!("reading {}: {e}", p.display()))?;
        attachments.push(AttachmentFile {
            name: name_of(&p),
            media_type: URDF_MEDIA_TYPE.into(),
            data,
        });
    }
    Ok(RecorderOptions {
        metadata: meta,
        attachments,
        queue: 1 << 16,
        t0_ns,
        lossless,
        database: Some(database),
    })
}
