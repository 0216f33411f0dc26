//! The journal's writer: an observer of the engine's (input, flush) pairs.

use std::sync::Arc;

use serde::Serialize;

use super::*;
use crate::can::BusEvent;
use crate::engine::Flushed;
use crate::gateway::describe::{CauseFields, Names, describe};
use crate::gateway::{Gateway, Input, Op, TxErrorKind};
use crate::record::raw_json::Direction;
use crate::record::recorder::RecorderHandle;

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
    imu: Arc<str>,
    wrench: Arc<str>,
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
    // These plain structs (numbers, strings, arrays of finite or non-finite floats, which
    // serde_json writes as null) always serialize; an empty object would be the fallback.
    serde_json::to_vec(v).unwrap_or_else(|_| b"{}".to_vec())
}

impl Journal {
    /// A journal into `rec` for a gateway on buses `buses` (the config's order).
    pub fn new(rec: RecorderHandle, buses: &[String], joints: &[String]) -> Journal {
        let t = |s: &str| Arc::<str>::from(s);
        Journal {
            rec,
            buses: buses.iter().map(|b| t(b)).collect(),
            bus_names: buses.to_vec(),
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
                imu: t(IMU_TOPIC),
                wrench: t(WRENCH_TOPIC),
            },
            stops_seen: 0,
            next_tf_ns: 0,
            next_metrics_ns: 0,
            imu_seen: 0,
            wrench_sample: 0,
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
                    self.rec
                        .json(&self.topics.input, &INPUT_SCHEMA, now_ns, to_json(&msg));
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
            self.rec
                .json(&self.topics.imu, &IMU_SCHEMA, now_ns, to_json(e));
        }
        if matches!(input, Input::Tick) {
            self.state(gw, now_ns);
        }
    }

    fn flushed(&self, f: &Flushed, now_ns: u64) {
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
                self.rec.json(
                    &self.topics.tx_error,
                    &TX_ERROR_SCHEMA,
                    now_ns,
                    to_json(&msg),
                );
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
    pub fn timing(&self, now_ns: u64, json: Vec<u8>) {
        self.rec
            .json(&self.topics.timing, &TIMING_SCHEMA, now_ns, json);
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
            safety: gw.supervisor().state().name(),
            effort: gw.tau_cmd(),
            speed_override: gw.speed_override().sample().s,
            separation_m: gw.speed_override().sample().separation_m,
            s_p_m: gw.speed_override().sample().s_p_m,
        };
        self.rec
            .json(&self.topics.command, &COMMAND_SCHEMA, now_ns, to_json(&cmd));
        if now_ns >= self.next_tf_ns {
            self.next_tf_ns = now_ns + TF_PERIOD_NS;
            self.transforms(gw, now_ns);
        }
        if let Some(w) = gw.wrench().filter(|w| w.sample != self.wrench_sample) {
            self.wrench_sample = w.sample;
            self.rec
                .json(&self.topics.wrench, &WRENCH_SCHEMA, now_ns, to_json(&w));
        }
        if now_ns >= self.next_metrics_ns {
            self.next_metrics_ns = now_ns + METRICS_PERIOD_NS;
            let m = gw.metrics();
            let buses = self
                .buses
                .iter()
                .zip(&m.buses)
                .map(|(b, c)| BusCounts {
                    bus: b,
                    rx: c.rx,
                    tx: c.tx,
                    errors: c.errors,
                    tx_full: c.tx_full,
                    wire_us: c.wire_us,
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
