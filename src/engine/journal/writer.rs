//! The journal's writer: an observer of the engine's (input, flush) pairs.

use std::sync::Arc;

use serde::Serialize;

use super::*;
use crate::can::BusEvent;
use crate::engine::Flushed;
use crate::gateway::describe::{CauseFields, Names, describe};
use crate::gateway::{Gateway, Input, Op, TxErrorKind};
use crate::record::raw_json::Direction;
use crate::record::recorder::{BufferPool, RecorderHandle, Schema};

/// The frame of the robot's base in `/tf`.
pub const BASE_FRAME: &str = "base";
/// `/tf` is written every this many ns of the gateway's clock.
const TF_PERIOD_NS: u64 = 20_000_000;
/// `/gateway/metrics` is written every this many ns.
const METRICS_PERIOD_NS: u64 = 1_000_000_000;

/// The gateway's journal into a recorder.
///
/// It allocates nothing per input once it runs (issue 18; tests/it/alloc.rs): each topic's
/// records are written into buffers of its own [`BufferPool`], which the recorder hands back
/// once written, and the per-tick scratch (the tracking error, the link poses) is kept.
pub struct Journal {
    rec: RecorderHandle,
    buses: Vec<Arc<str>>,
    bus_names: Vec<String>,
    joints: Vec<String>,
    topics: Topics,
    stops_seen: usize,
    next_tf_ns: u64,
    next_metrics_ns: u64,
    /// IMU samples already written.
    imu_seen: u64,
    /// The last compensated F/T sample written to `/gateway/wrench`.
    wrench_sample: u64,
    /// `link1` … `linkN`, `tool`: the `/tf` child frames.
    frame_names: Vec<String>,
    /// Scratch: reference − position, per joint.
    error: Vec<f64>,
    /// Scratch: (frame index, pose) of each link whose pose the model gave.
    poses: Vec<(usize, nalgebra::Isometry3<f64>)>,
    /// When set, a copy of every safety event written (resim compares them).
    pub kept_events: Option<Vec<Vec<u8>>>,
}

/// A topic and the buffers its records are written into.
struct Channel {
    topic: Arc<str>,
    schema: &'static Schema,
    pool: BufferPool,
}

/// Free buffers each topic keeps: far more than the records of one topic that the writer has
/// in hand at a time while it keeps up.
const POOL_SLOTS: usize = 1024;

impl Channel {
    fn new(topic: &str, schema: &'static Schema) -> Channel {
        Channel {
            topic: Arc::from(topic),
            schema,
            pool: BufferPool::new(POOL_SLOTS),
        }
    }

    /// Writes `v` into one of this topic's buffers and queues it.
    fn write(&mut self, rec: &RecorderHandle, now_ns: u64, v: &impl Serialize) {
        let mut buf = self.pool.take();
        write_json(&mut buf, v);
        self.pool.note_len(buf.len());
        rec.json_pooled(&self.topic, self.schema, now_ns, buf, &self.pool);
    }
}

struct Topics {
    input: Channel,
    tx_error: Channel,
    safety: Arc<str>,
    joint_state: Channel,
    command: Channel,
    metrics: Channel,
    tf: Channel,
    timing: Channel,
    imu: Channel,
    wrench: Channel,
}

#[derive(Serialize)]
struct JointStateMsg<'a> {
    t_ns: u64,
    name: &'a [String],
    position: &'a [f64],
    velocity: &'a [f64],
    reference: &'a [f64],
    reference_velocity: &'a [f64],
    error: &'a [f64],
}

#[derive(Serialize)]
struct CommandMsg<'a> {
    t_ns: u64,
    phase: &'static str,
    safety: &'static str,
    effort: &'a [f64],
    /// The SSM speed override s, its separation and S_p (gateway/ssm.rs).
    speed_override: f64,
    separation_m: Option<f64>,
    s_p_m: Option<f64>,
}

#[derive(Serialize)]
struct SafetyMsg<'a> {
    t_ns: u64,
    class: &'static str,
    cause: String,
    /// The cause's typed fields (stream, joint, value ...), as in the run's summary.
    #[serde(flatten)]
    fields: CauseFields,
    category: u8,
    latency_us: f64,
    state: &'static str,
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
#[serde(bound(serialize = "Seq<I>: Serialize"))]
struct MetricsMsg<I> {
    t_ns: u64,
    ticks: u64,
    device_faults: u64,
    stale_events: u64,
    stops: usize,
    buses: Seq<I>,
}

/// A JSON array of what an iterator yields, written without collecting it first.
pub(crate) struct Seq<I>(pub(crate) I);

impl<I> Serialize for Seq<I>
where
    I: Iterator + Clone,
    I::Item: Serialize,
{
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.clone())
    }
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
#[serde(bound(serialize = "Seq<I>: Serialize"))]
struct TransformsMsg<I> {
    transforms: Seq<I>,
}

#[derive(Serialize)]
struct InputMsg {
    t_ns: u64,
    op: Op,
    #[serde(skip_serializing_if = "Option::is_none")]
    late_ns: Option<u64>,
}

#[derive(Serialize)]
struct TxErrorMsg<'a> {
    t_ns: u64,
    bus: &'a str,
    id: u32,
    extended: bool,
    error: TxErrorKind,
}

fn to_json(v: &impl Serialize) -> Vec<u8> {
    let mut buf = Vec::with_capacity(256);
    write_json(&mut buf, v);
    buf
}

/// Appends `v` as JSON to `buf`, which must be empty.
pub(crate) fn write_json(buf: &mut Vec<u8>, v: &impl Serialize) {
    // These plain structs (numbers, strings, arrays of finite or non-finite floats, which
    // serde_json writes as null) always serialize; an empty object would be the fallback.
    if serde_json::to_writer(&mut *buf, v).is_err() {
        buf.clear();
        buf.extend_from_slice(b"{}");
    }
}

impl Journal {
    /// A journal into `rec` for a gateway on buses `buses` (the config's order).
    pub fn new(rec: RecorderHandle, buses: &[String], joints: &[String]) -> Journal {
        let t = |s: &str| Arc::<str>::from(s);
        let frame_names: Vec<String> = (1..=joints.len())
            .map(|k| format!("link{k}"))
            .chain(std::iter::once("tool".to_string()))
            .collect();
        Journal {
            rec,
            buses: buses.iter().map(|b| t(b)).collect(),
            bus_names: buses.to_vec(),
            joints: joints.to_vec(),
            topics: Topics {
                input: Channel::new(INPUT_TOPIC, &INPUT_SCHEMA),
                tx_error: Channel::new(TX_ERROR_TOPIC, &TX_ERROR_SCHEMA),
                safety: t(SAFETY_TOPIC),
                joint_state: Channel::new(JOINT_STATE_TOPIC, &JOINT_STATE_SCHEMA),
                command: Channel::new(COMMAND_TOPIC, &COMMAND_SCHEMA),
                metrics: Channel::new(METRICS_TOPIC, &METRICS_SCHEMA),
                tf: Channel::new(TF_TOPIC, &TF_SCHEMA),
                timing: Channel::new(TIMING_TOPIC, &TIMING_SCHEMA),
                imu: Channel::new(IMU_TOPIC, &IMU_SCHEMA),
                wrench: Channel::new(WRENCH_TOPIC, &WRENCH_SCHEMA),
            },
            stops_seen: 0,
            next_tf_ns: 0,
            next_metrics_ns: 0,
            imu_seen: 0,
            wrench_sample: 0,
            error: Vec::with_capacity(joints.len()),
            poses: Vec::with_capacity(frame_names.len()),
            frame_names,
            kept_events: None,
        }
    }

    /// Records one input the engine fed the gateway at `now_ns`, what the flush after it sent
    /// or had refused, the stops it decided and, on a tick, the state it left.
    pub fn observe(&mut self, input: &Input, now_ns: u64, flushed: &[Flushed], gw: &Gateway) {
        match input {
            Input::Frame { bus, event } => {
                if let Some(b) = self.buses.get(*bus) {
                    self.rec.frame_dir(b, event, Direction::Rx, now_ns);
                }
            }
            // Implied by the `/gateway/tx_error` record written at the flush before it.
            Input::TxRefused { .. } => {}
            _ => {
                if let Some(op) = input.op() {
                    let msg = InputMsg {
                        t_ns: now_ns,
                        op,
                        late_ns: input.late_ns(),
                    };
                    self.topics.input.write(&self.rec, now_ns, &msg);
                }
            }
        }
        for f in flushed {
            self.flushed(f, now_ns);
        }
        self.safety_events(gw, now_ns);
        if let Some(imu) = gw.imu()
            && imu.samples() != self.imu_seen
            && let Some(e) = imu.estimate()
        {
            self.imu_seen = imu.samples();
            self.topics.imu.write(&self.rec, now_ns, e);
        }
        if matches!(input, Input::Tick) {
            self.state(gw, now_ns);
        }
    }

    fn flushed(&mut self, f: &Flushed, now_ns: u64) {
        match f.refused {
            None => {
                if let Some(b) = self.buses.get(f.bus) {
                    let ev = BusEvent::Frame(f.frame.with_timestamp(now_ns));
                    self.rec.frame_dir(b, &ev, Direction::Tx, now_ns);
                }
            }
            Some(kind) => {
                let msg = TxErrorMsg {
                    t_ns: now_ns,
                    bus: self.buses.get(f.bus).map_or("?", |b| b),
                    id: f.frame.id().raw(),
                    extended: f.frame.id().is_extended(),
                    error: kind,
                };
                self.topics.tx_error.write(&self.rec, now_ns, &msg);
            }
        }
    }

    /// The recorder this journal writes into.
    pub fn recorder(&self) -> &RecorderHandle {
        &self.rec
    }

    /// Records a received event the gateway never saw (its input queue was full).
    pub fn dropped(&self, bus: usize, ev: &BusEvent, log_time_ns: u64) {
        if let Some(b) = self.buses.get(bus) {
            self.rec.frame_dir(b, ev, Direction::RxDropped, log_time_ns);
        }
    }

    /// Wall-clock figures of a live run (never compared by resim).
    pub fn timing(&mut self, now_ns: u64, v: &impl Serialize) {
        self.topics.timing.write(&self.rec, now_ns, v);
    }

    fn safety_events(&mut self, gw: &Gateway, now_ns: u64) {
        let stops = gw.supervisor().stops();
        if stops.len() == self.stops_seen {
            return;
        }
        let names = Names {
            dev: gw.devices(),
            joints: &self.joints,
            buses: &self.bus_names,
        };
        for (i, s) in stops.iter().enumerate().skip(self.stops_seen) {
            let n = s.snapshot.n.min(s.snapshot.q_rad.len());
            let latency_ns = gw
                .metrics()
                .stop_latency_ns
                .get(i)
                .copied()
                .unwrap_or(s.latency_ns);
            let d = describe(&s.cause, &names);
            let msg = SafetyMsg {
                t_ns: s.t_ns,
                class: s.cause.class.name(),
                cause: d.text,
                fields: d.fields,
                category: s.category.number(),
                latency_us: latency_ns as f64 / 1e3,
                state: gw.supervisor().state().name(),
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
        self.error.clear();
        self.error.extend(r.iter().zip(q).map(|(r, q)| r - q));
        let js = JointStateMsg {
            t_ns: now_ns,
            name: &self.joints,
            position: q,
            velocity: gw.qd(),
            reference: r,
            reference_velocity: gw.qd_ref(),
            error: &self.error,
        };
        self.topics.joint_state.write(&self.rec, now_ns, &js);
        let cmd = CommandMsg {
            t_ns: now_ns,
            phase: gw.phase().name(),
            safety: gw.supervisor().state().name(),
            effort: gw.tau_cmd(),
            speed_override: gw.speed_override().sample().s,
            separation_m: gw.speed_override().sample().separation_m,
            s_p_m: gw.speed_override().sample().s_p_m,
        };
        self.topics.command.write(&self.rec, now_ns, &cmd);
        if now_ns >= self.next_tf_ns {
            self.next_tf_ns = now_ns + TF_PERIOD_NS;
            self.transforms(gw, now_ns);
        }
        if let Some(w) = gw.wrench().filter(|w| w.sample != self.wrench_sample) {
            self.wrench_sample = w.sample;
            self.topics.wrench.write(&self.rec, now_ns, &w);
        }
        if now_ns >= self.next_metrics_ns {
            self.next_metrics_ns = now_ns + METRICS_PERIOD_NS;
            let m = gw.metrics();
            let buses = Seq(self.buses.iter().zip(&m.buses).map(|(b, c)| BusCounts {
                bus: b,
                rx: c.rx,
                tx: c.tx,
                errors: c.errors,
                tx_full: c.tx_full,
                wire_us: c.wire_us,
            }));
            let msg = MetricsMsg {
                t_ns: now_ns,
                ticks: m.ticks,
                device_faults: m.device_faults,
                stale_events: m.stale_events,
                stops: gw.supervisor().stops().len(),
                buses,
            };
            self.topics.metrics.write(&self.rec, now_ns, &msg);
        }
    }

    fn transforms(&mut self, gw: &Gateway, now_ns: u64) {
        let model = gw.model();
        let q = gw.q();
        self.poses.clear();
        for k in 0..self.frame_names.len() {
            let pose = if k < q.len() {
                model.link_pose(q, k + 1)
            } else {
                model.forward_kinematics(q)
            };
            if let Ok(p) = pose {
                self.poses.push((k, p));
            }
        }
        if self.poses.is_empty() {
            return;
        }
        let names = &self.frame_names;
        let transforms = Seq(self.poses.iter().map(|(k, p)| {
            let t = p.translation.vector;
            let r = p.rotation.quaternion();
            TransformMsg {
                timestamp: Stamp {
                    sec: now_ns / 1_000_000_000,
                    nsec: now_ns % 1_000_000_000,
                },
                parent_frame_id: BASE_FRAME,
                child_frame_id: &names[*k],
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
            }
        }));
        self.topics
            .tf
            .write(&self.rec, now_ns, &TransformsMsg { transforms });
    }
}
