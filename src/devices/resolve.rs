//! Config roles + DBC → resolved streams and transmit messages (message clones and signal
//! indices), shared by the gateway side and the simulated side so their stream ids agree.

mod table;

use super::profile::{self, DriveCodec, ProfileRole};
use super::roles::{DriveRole, DriveSpec, Freshness, GatewayHeartbeat, JointRoles, Roles};
use crate::can::CanId;
use crate::dbc::{Database, EncodeValue, Encoded, Message, Signal};
use crate::joints::Num;

use super::{DeviceError, DriveCtrl, DriveFaultCode, DriveState, StreamKind};

/// An alive counter: signal index and width.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Alive {
    pub index: usize,
    pub bits: u32,
}

impl Alive {
    pub fn mask(self) -> u64 {
        if self.bits >= 64 {
            u64::MAX
        } else {
            (1u64 << self.bits) - 1
        }
    }
}

/// A CRC signal: index and payload byte.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Crc {
    pub index: usize,
    pub byte: usize,
}

/// The signals of a role, by meaning.
#[derive(Clone, Debug)]
pub(crate) enum Role {
    Encoder {
        counts: usize,
    },
    JointTorque {
        torque: usize,
    },
    DriveStatus {
        state: usize,
        fault: usize,
        position: usize,
        velocity: usize,
        current: usize,
        temperature: Option<usize>,
        /// Raw value → state.
        states: Vec<(u64, DriveState)>,
        /// Raw value → fault code (others are `Unknown`).
        faults: Vec<(u64, DriveFaultCode)>,
    },
    Vector {
        xyz: [usize; 3],
    },
    FtPart {
        counter: usize,
        xyz: [usize; 3],
    },
    EStop {
        pressed: usize,
        pressed_inv: Option<usize>,
    },
    Distance {
        distance: usize,
        approach_speed: Option<usize>,
        valid: Option<usize>,
    },
    Heartbeat {
        state: usize,
    },
    /// A profile drive's feedback, read by its codec (`Spec::drives[joint]`).
    Profile {
        joint: usize,
    },
}

/// One received stream.
#[derive(Clone, Debug)]
pub(crate) struct StreamSpec {
    pub kind: StreamKind,
    pub key: String,
    pub bus: usize,
    pub msg: Message,
    pub role: Role,
    pub alive: Option<Alive>,
    pub crc: Option<Crc>,
    /// Signals whose values are used (range-checked on every frame).
    pub used: Vec<usize>,
    pub bound_ns: u64,
}

/// A drive's transmit side: DBC messages, or a profile's codec.
#[derive(Clone, Debug)]
pub(crate) enum DriveTx {
    Dbc(Box<DbcDriveTx>),
    Profile(ProfileTx),
}

impl DriveTx {
    pub fn bus(&self) -> usize {
        match self {
            DriveTx::Dbc(d) => d.bus,
            DriveTx::Profile(p) => p.bus,
        }
    }

    pub fn dbc(&self) -> Option<&DbcDriveTx> {
        match self {
            DriveTx::Dbc(d) => Some(d),
            DriveTx::Profile(_) => None,
        }
    }
}

/// A profile drive: its codec and the stream of its feedback.
#[derive(Clone, Debug)]
pub(crate) struct ProfileTx {
    pub bus: usize,
    pub codec: Box<dyn DriveCodec>,
    /// Its feedback stream, an index into `Spec::streams`.
    pub stream: usize,
    /// The masks of its received IDs (`DriveCodec::rx_ids`), the first being the stream's.
    pub rx: Vec<(CanId, u32)>,
    /// The last fault it reported, with the vendor's name.
    pub last_fault: Option<profile::VendorFault>,
}

/// A DBC-described drive's transmit side.
#[derive(Clone, Debug)]
pub(crate) struct DbcDriveTx {
    pub bus: usize,
    pub cmd: Message,
    /// position, velocity, kp, kd, torque.
    pub cmd_sig: [usize; 5],
    pub ctrl: Message,
    pub ctrl_cmd: usize,
    pub ctrl_counter: Option<Alive>,
    /// Raw values of Enable, Disable, ClearFault.
    pub ctrl_values: [u64; 3],
}

/// The gateway heartbeat's transmit side.
#[derive(Clone, Debug)]
pub(crate) struct HeartbeatTx {
    pub bus: usize,
    pub msg: Message,
    pub state: usize,
    pub counter: Alive,
    /// The send period, ns: `period_ms` of the config, else the DBC cycle time.
    pub period_ns: Option<u64>,
}

/// Everything resolved.
#[derive(Clone, Debug)]
pub(crate) struct Spec {
    pub streams: Vec<StreamSpec>,
    pub drives: Vec<DriveTx>,
    pub heartbeat: Option<HeartbeatTx>,
    pub max_signals: usize,
}

pub(crate) const DRIVE_CTRL_ORDER: [DriveCtrl; 3] =
    [DriveCtrl::Enable, DriveCtrl::Disable, DriveCtrl::ClearFault];

struct Ctx<'a> {
    cfg: &'a Roles,
    db: &'a Database,
}

impl Ctx<'_> {
    fn bus(&self, key: &str, name: &str) -> Result<usize, DeviceError> {
        self.cfg
            .buses
            .iter()
            .position(|b| b.name == name)
            .ok_or_else(|| DeviceError::UnknownBus {
                key: format!("{key}.bus"),
                bus: name.to_string(),
            })
    }

    fn message(&self, key: &str, name: &str) -> Result<Message, DeviceError> {
        self.db
            .message_by_name(name)
            .cloned()
            .ok_or_else(|| DeviceError::MissingMessage {
                key: format!("{key}.message"),
                message: name.to_string(),
            })
    }
}

fn sig(msg: &Message, key: &str, field: &str, name: &str) -> Result<usize, DeviceError> {
    msg.signal_index(name)
        .ok_or_else(|| DeviceError::MissingSignal {
            key: format!("{key}.{field}"),
            message: msg.name.clone(),
            signal: name.to_string(),
        })
}

fn opt_sig(
    msg: &Message,
    key: &str,
    field: &str,
    name: Option<&String>,
) -> Result<Option<usize>, DeviceError> {
    name.map(|n| sig(msg, key, field, n)).transpose()
}

fn alive(
    msg: &Message,
    key: &str,
    field: &str,
    name: Option<&String>,
) -> Result<Option<Alive>, DeviceError> {
    let Some(i) = opt_sig(msg, key, field, name)? else {
        return Ok(None);
    };
    let s = &msg.signals()[i];
    if s.len > 32 {
        return Err(DeviceError::BadSignal {
            key: format!("{key}.{field}"),
            signal: s.name.clone(),
            what: format!("a counter of {} bits is wider than 32", s.len),
        });
    }
    Ok(Some(Alive {
        index: i,
        bits: s.len,
    }))
}

fn crc(msg: &Message, key: &str, name: Option<&String>) -> Result<Option<Crc>, DeviceError> {
    let Some(i) = opt_sig(msg, key, "crc", name)? else {
        return Ok(None);
    };
    let s = &msg.signals()[i];
    let lsb_aligned = match s.byte_order {
        crate::dbc::ByteOrder::LittleEndian => s.start_bit.is_multiple_of(8),
        crate::dbc::ByteOrder::BigEndian => s.start_bit % 8 == 7,
    };
    let byte = (s.start_bit / 8) as usize;
    if s.len != 8 || !lsb_aligned || byte >= msg.len || s.mux.is_some() {
        return Err(DeviceError::BadSignal {
            key: format!("{key}.crc"),
            signal: s.name.clone(),
            what: "a CRC-8 must be one whole, unmultiplexed payload byte".into(),
        });
    }
    Ok(Some(Crc { index: i, byte }))
}

fn bound_ns(
    key: &str,
    msg: &Message,
    safety: &Freshness,
    rate_hz: Option<f64>,
    timeout_ms: Option<f64>,
    heartbeat: bool,
) -> Result<u64, DeviceError> {
    let bad = |what: String| DeviceError::BadFreshness {
        key: key.to_string(),
        what,
    };
    let ms = match timeout_ms {
        Some(t) => t,
        None => {
            let cycle_ms = match rate_hz {
                Some(r) if r.is_finite() && r > 0.0 => 1000.0 / r,
                Some(r) => return Err(bad(format!("rate_hz {r} must be finite and > 0"))),
                None => match msg.cycle_time_ms {
                    Some(c) => f64::from(c),
                    None => {
                        return Err(DeviceError::NoCycle {
                            key: key.to_string(),
                            message: msg.name.clone(),
                        });
                    }
                },
            };
            let f = if heartbeat {
                safety.heartbeat_factor
            } else {
                safety.freshness_factor
            };
            let (floor, ceiling) = (safety.freshness_floor_ms, safety.freshness_ceiling_ms);
            if !([f, floor, ceiling]
                .iter()
                .all(|v| v.is_finite() && *v > 0.0))
            {
                return Err(bad(format!(
                    "safety.freshness_factor/heartbeat_factor ({f}), freshness_floor_ms \
                     ({floor}) and freshness_ceiling_ms ({ceiling}) must be finite and > 0"
                )));
            }
            if heartbeat {
                (cycle_ms * f).max(floor)
            } else {
                (cycle_ms * f).min(ceiling.max(2.0 * cycle_ms)).max(floor)
            }
        }
    };
    // At most about 11 days; beyond that something is wrong with the config.
    if !(ms.is_finite() && ms > 0.0 && ms < 1e9) {
        return Err(bad(format!(
            "a freshness bound of {} ms is not usable",
            Num(ms)
        )));
    }
    Ok((ms * 1e6).round() as u64)
}

/// Raw value → variant, from the signal's `VAL_` names, or `defaults` when it has none.
fn choice_map<T: Copy>(
    s: &Signal,
    named: impl Fn(&str) -> Option<T>,
    defaults: &[(u64, T)],
) -> Vec<(u64, T)> {
    if s.choices.is_empty() {
        return defaults.to_vec();
    }
    let mut out = Vec::new();
    for c in &s.choices {
        if let Some(v) = named(&c.name)
            && let Ok(raw) = u64::try_from(c.value)
        {
            out.push((raw, v));
        }
    }
    out
}

const STATE_NAMES: [(&str, DriveState); 3] = [
    ("Disabled", DriveState::Disabled),
    ("Enabled", DriveState::Enabled),
    ("Fault", DriveState::Fault),
];

fn state_named(name: &str) -> Option<DriveState> {
    STATE_NAMES.iter().find(|(n, _)| *n == name).map(|x| x.1)
}

#[allow(clippy::too_many_arguments)]
fn push(
    out: &mut Vec<StreamSpec>,
    ctx: &Ctx<'_>,
    kind: StreamKind,
    key: String,
    bus: usize,
    msg: Message,
    role: Role,
    alive: Option<Alive>,
    crc: Option<Crc>,
    rate_hz: Option<f64>,
    timeout_ms: Option<f64>,
) -> Result<(), DeviceError> {
    if let Some(other) = out.iter().find(|s| s.bus == bus && s.msg.id == msg.id) {
        return Err(DeviceError::DuplicateStream {
            key,
            other: other.key.clone(),
            message: msg.name.clone(),
            bus: ctx
                .cfg
                .buses
                .get(bus)
                .map(|b| b.name.clone())
                .unwrap_or_default(),
        });
    }
    let heartbeat = matches!(kind, StreamKind::Heartbeat { .. });
    let bound_ns = bound_ns(
        &key,
        &msg,
        &ctx.cfg.freshness,
        rate_hz,
        timeout_ms,
        heartbeat,
    )?;
    let used = used_signals(&role, alive);
    out.push(StreamSpec {
        kind,
        key,
        bus,
        msg,
        role,
        alive,
        crc,
        used,
        bound_ns,
    });
    Ok(())
}

/// The signals a role uses (its values and its alive counter), sorted, each once: they are
/// range-checked on every frame.
fn used_signals(role: &Role, alive: Option<Alive>) -> Vec<usize> {
    let mut used: Vec<usize> = match role {
        Role::Encoder { counts } => vec![*counts],
        Role::JointTorque { torque } => vec![*torque],
        Role::DriveStatus {
            state,
            fault,
            position,
            velocity,
            current,
            temperature,
            ..
        } => {
            let mut v = vec![*state, *fault, *position, *velocity, *current];
            v.extend(temperature);
            v
        }
        Role::Vector { xyz } => xyz.to_vec(),
        Role::FtPart { counter, xyz } => {
            let mut v = vec![*counter];
            v.extend(xyz);
            v
        }
        Role::EStop {
            pressed,
            pressed_inv,
        } => {
            let mut v = vec![*pressed];
            v.extend(pressed_inv);
            v
        }
        Role::Distance {
            distance,
            approach_speed,
            valid,
        } => {
            let mut v = vec![*distance];
            v.extend(approach_speed);
            v.extend(valid);
            v
        }
        Role::Heartbeat { state } => vec![*state],
        Role::Profile { .. } => Vec::new(),
    };
    used.extend(alive.map(|a| a.index));
    used.sort_unstable();
    used.dedup();
    used
}

/// Joint `j`'s transmit side: the command and control frames.
fn drive_tx(
    ctx: &Ctx<'_>,
    j: usize,
    jc: &JointRoles,
    drive: &DriveRole,
) -> Result<DbcDriveTx, DeviceError> {
    let jkey = format!("joint[{j}]");
    let bus = ctx.bus(&jkey, &jc.bus)?;
    let key = format!("{jkey}.drive.command");
    let dc = &drive.command;
    let cmd = ctx.message(&key, &dc.message)?;
    let cmd_sig = [
        sig(&cmd, &key, "position", &dc.position)?,
        sig(&cmd, &key, "velocity", &dc.velocity)?,
        sig(&cmd, &key, "kp", &dc.kp)?,
        sig(&cmd, &key, "kd", &dc.kd)?,
        sig(&cmd, &key, "torque", &dc.torque)?,
    ];
    let key = format!("{jkey}.drive.control");
    let cc = &drive.control;
    let ctrl = ctx.message(&key, &cc.message)?;
    let ctrl_cmd = sig(&ctrl, &key, "command", &cc.command)?;
    let ctrl_counter = alive(&ctrl, &key, "counter", cc.counter.as_ref())?;
    let cs = &ctrl.signals()[ctrl_cmd];
    let mut ctrl_values = [1u64, 2, 3];
    if !cs.choices.is_empty() {
        for (slot, name) in ctrl_values
            .iter_mut()
            .zip(["Enable", "Disable", "ClearFault"])
        {
            let c = cs
                .choices
                .iter()
                .find(|c| c.name == name)
                .and_then(|c| u64::try_from(c.value).ok())
                .ok_or_else(|| DeviceError::MissingChoice {
                    key: format!("{key}.command"),
                    signal: cs.name.clone(),
                    choice: name.to_string(),
                })?;
            *slot = c;
        }
    }
    Ok(DbcDriveTx {
        bus,
        cmd,
        cmd_sig,
        ctrl,
        ctrl_cmd,
        ctrl_counter,
        ctrl_values,
    })
}

/// The gateway heartbeat's transmit side.
fn heartbeat_tx(ctx: &Ctx<'_>, h: &GatewayHeartbeat) -> Result<HeartbeatTx, DeviceError> {
    let key = "gateway.heartbeat";
    let bus = ctx.bus(key, &h.bus)?;
    let msg = ctx.message(key, &h.message)?;
    let state = sig(&msg, key, "state", &h.state)?;
    let counter = alive(&msg, key, "counter", Some(&h.counter))?.ok_or_else(|| {
        DeviceError::MissingSignal {
            key: format!("{key}.counter"),
            message: msg.name.clone(),
            signal: h.counter.clone(),
        }
    })?;
    let period_ms = h
        .period_ms
        .or(msg.cycle_time_ms.map(f64::from))
        .filter(|p| p.is_finite() && *p > 0.0 && *p < 1e9);
    Ok(HeartbeatTx {
        bus,
        msg,
        state,
        counter,
        period_ns: period_ms.map(|p| (p * 1e6).round() as u64),
    })
}

impl Spec {
    /// Resolves every role of `cfg` against `db`, row by row of the role table (the joints'
    /// streams and drives, then the IMU, the F/T sensor, the E-stop, the distance sensor and
    /// the heartbeats), then the gateway heartbeat.
    pub fn new(cfg: &Roles, db: &Database) -> Result<Spec, DeviceError> {
        let ctx = Ctx { cfg, db };
        let mut streams = Vec::new();
        let mut drives = Vec::new();
        for (j, jc) in cfg.joints.iter().enumerate() {
            for row in table::joint_rows(j, jc) {
                table::resolve_row(&ctx, &mut streams, row)?;
            }
            drives.push(match &jc.drive {
                DriveSpec::Dbc(d) => DriveTx::Dbc(Box::new(drive_tx(&ctx, j, jc, d)?)),
                DriveSpec::Profile(p) => {
                    DriveTx::Profile(profile_tx(&ctx, j, jc, p, &mut streams)?)
                }
            });
        }
        for row in table::imu_ft_rows(cfg)
            .into_iter()
            .chain(table::safety_rows(cfg))
        {
            table::resolve_row(&ctx, &mut streams, row)?;
        }
        let heartbeat = cfg
            .gateway_heartbeat
            .as_ref()
            .map(|h| heartbeat_tx(&ctx, h))
            .transpose()?;

        let max_signals = streams
            .iter()
            .map(|s| s.msg.signals().len())
            .chain(
                drives
                    .iter()
                    .filter_map(DriveTx::dbc)
                    .flat_map(|d| [d.cmd.signals().len(), d.ctrl.signals().len()]),
            )
            .chain(heartbeat.iter().map(|h| h.msg.signals().len()))
            .max()
            .unwrap_or(0);
        if streams.len() > usize::from(u16::MAX) {
            return Err(DeviceError::BadFreshness {
                key: "(config)".into(),
                what: "too many streams".into(),
            });
        }
        Ok(Spec {
            streams,
            drives,
            heartbeat,
            max_signals,
        })
    }
}

/// Joint `j`'s profile drive: its codec, and its feedback stream (pushed onto `streams`).
fn profile_tx(
    ctx: &Ctx<'_>,
    j: usize,
    jc: &JointRoles,
    role: &ProfileRole,
    streams: &mut Vec<StreamSpec>,
) -> Result<ProfileTx, DeviceError> {
    let key = format!("joint[{j}].drive");
    let bus = ctx.bus(&format!("joint[{j}]"), &jc.bus)?;
    let fd = ctx.cfg.buses.get(bus).is_some_and(|b| b.fd);
    let codec =
        profile::build_at(role, fd, ctx.cfg.control_rate_hz).map_err(|e| DeviceError::Profile {
            key: key.clone(),
            what: e.to_string(),
        })?;
    let rx = codec.rx_ids();
    let Some(&(id, _)) = rx.first() else {
        return Err(DeviceError::Profile {
            key,
            what: "the profile names no feedback ID".into(),
        });
    };
    let traffic = codec.traffic();
    // A drive that answers every frame reports at the control rate (it is polled when not
    // commanded); one that streams, at its fastest stream.
    let rate_hz = if traffic.per_cycle_rx.is_empty() {
        traffic.streamed_rx.iter().map(|s| s.1).fold(0.0, f64::max)
    } else {
        ctx.cfg.control_rate_hz
    };
    let len = traffic
        .per_cycle_rx
        .iter()
        .chain(traffic.streamed_rx.iter().map(|s| &s.0))
        .map(|s| s.len)
        .max()
        .unwrap_or(8);
    let msg = Message::without_signals(format!("{} feedback", codec.describe()), id, len, fd);
    let stream = streams.len();
    push(
        streams,
        ctx,
        StreamKind::DriveStatus { joint: j },
        key,
        bus,
        msg,
        Role::Profile { joint: j },
        None,
        None,
        Some(rate_hz),
        None,
    )?;
    Ok(ProfileTx {
        bus,
        codec,
        stream,
        rx,
        last_fault: None,
    })
}

/// Encodes `msg` with every signal at raw 0 (its offset) except `set` (index, physical value),
/// using `scratch` (at least the message's signal count; never grown here) — no allocation on
/// success.
pub(crate) fn encode_with(
    msg: &Message,
    scratch: &mut [f64],
    set: &[(usize, f64)],
) -> Result<Encoded, DeviceError> {
    let n = msg.signals().len().min(scratch.len());
    for (v, s) in scratch[..n].iter_mut().zip(msg.signals()) {
        *v = s.offset;
    }
    for &(i, v) in set {
        if let Some(slot) = scratch.get_mut(i) {
            *slot = v;
        }
    }
    Ok(msg.encode(
        scratch[..n]
            .iter()
            .enumerate()
            .map(|(i, v)| (i, EncodeValue::Physical(*v))),
    )?)
}

/// The physical range a signal's bits can carry, [lo, hi].
pub(crate) fn bit_range(s: &Signal) -> (f64, f64) {
    let n = s.len.clamp(1, 64);
    let (lo, hi) = match s.value_type {
        crate::dbc::ValueType::Signed => {
            (-(2f64.powi(n as i32 - 1)), 2f64.powi(n as i32 - 1) - 1.0)
        }
        crate::dbc::ValueType::Unsigned => (0.0, 2f64.powi(n as i32) - 1.0),
        _ => (f64::MIN, f64::MAX),
    };
    let (a, b) = (lo * s.factor + s.offset, hi * s.factor + s.offset);
    if a <= b { (a, b) } else { (b, a) }
}
