//! The one validation of a [`ConfigFile`]: every check that does not need the DBC, and the
//! typed [`Config`] built from what passed. Every problem is collected, not just the first,
//! and each names its key (docs/ARCHITECTURE.md, "Conventions": errors name their place).

use super::motion::{controller, drive_gains, trajectory};
use crate::config::{Bus, Config, ConfigFile, Interface, Problems, Realtime};
use crate::devices::profile::{self, ProfileRole, Watchdog};
use crate::devices::roles::{DriveRole, DriveSpec};
use crate::joints::MAX_JOINTS;
use crate::joints::Num;
use crate::safety::config::{SafetyError, SafetyParams};
use crate::safety::supervisor::Supervisor;
use crate::safety::{MAX_BUSES, MAX_STREAMS};

pub(super) fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

/// The longest time a config may give (a timeout, a bound, a period), ms: one hour.
const HOUR_MS: f64 = 3.6e6;

/// A time in ms: finite, > 0 and at most an hour.
fn duration_ms(p: &mut Problems, key: &str, v: f64) {
    if !positive(v) {
        p.add(key, format!("must be finite and > 0, not {}", Num(v)));
    } else if v > HOUR_MS {
        p.add(key, format!("{} ms is more than an hour", Num(v)));
    }
}

/// A name others refer to: not empty, not only spaces.
fn name(p: &mut Problems, key: String, v: &str) {
    p.require(!v.trim().is_empty(), key, "must not be empty");
}

/// Validates `f`, adding every problem to `p`; the typed config when the parts that it is
/// made of are valid (the caller still looks at `p`).
pub(super) fn build(f: &ConfigFile, p: &mut Problems) -> Option<Config> {
    gateway(f, p);
    let buses = buses(f, p);
    joints(f, p);
    roles(f, p);
    capacities(f, p);
    let controller = controller(f, p);
    let drive_gains = drive_gains(f, p);
    let trajectory = trajectory(f, p);
    let safety = safety(f, p);
    let realtime = realtime(f, p);
    let sim = super::sim_table::sim(f, p);
    Some(Config {
        file: f.clone(),
        roles: f.roles(),
        control_rate_hz: f.gateway.control_rate_hz,
        buses: buses?,
        controller: controller?,
        drive_gains,
        trajectory: trajectory?,
        safety: safety?,
        stop_ramp_ms: f.safety.stop_ramp_ms,
        healthy_interval_ms: f.safety.healthy_interval_ms,
        realtime,
        sim,
    })
}

/// `[gateway.realtime]`: the defaults filled in, priorities in SCHED_FIFO's 1..=99, CPU
/// numbers a CPU set can hold (whether this machine has them is checked when the run starts,
/// by `app::realtime`). `None` when disabled.
fn realtime(f: &ConfigFile, p: &mut Problems) -> Option<Realtime> {
    let r = &f.gateway.realtime;
    let enabled = r.enabled.unwrap_or(true);
    let mut prio = |key: &str, v: Option<i64>, default: u8| match v {
        None => default,
        Some(x) => match u8::try_from(x) {
            Ok(x) if (1..=99).contains(&x) => x,
            _ => {
                p.add(
                    format!("gateway.realtime.{key}"),
                    format!("a SCHED_FIFO priority is 1 to 99, not {x}"),
                );
                default
            }
        },
    };
    let priority = prio("priority", r.priority, Realtime::DEFAULT_PRIORITY);
    let rx_priority = prio("rx_priority", r.rx_priority, priority);
    let cpus = r.cpus.as_ref().map(|list| realtime_cpus(list, p));
    let required = r.required.unwrap_or(false);
    p.require(
        enabled || !required,
        "gateway.realtime.required",
        "required = true asks for settings that enabled = false turns off",
    );
    enabled.then_some(Realtime {
        priority,
        rx_priority,
        lock_memory: r.lock_memory.unwrap_or(true),
        cpus,
        required,
    })
}

/// `gateway.realtime.cpus`: at least one, each below [`Realtime::MAX_CPUS`], none twice.
fn realtime_cpus(list: &[i64], p: &mut Problems) -> Vec<usize> {
    let key = "gateway.realtime.cpus";
    p.require(
        !list.is_empty(),
        key,
        "an empty CPU list leaves nowhere to run: give at least one CPU, or leave the key out",
    );
    let mut cpus = Vec::with_capacity(list.len());
    for &c in list {
        match usize::try_from(c) {
            Ok(c) if c < Realtime::MAX_CPUS => {
                if cpus.contains(&c) {
                    p.add(key, format!("CPU {c} is listed twice"));
                } else {
                    cpus.push(c);
                }
            }
            _ => p.add(
                key,
                format!("CPU numbers are 0 to {}, not {c}", Realtime::MAX_CPUS - 1),
            ),
        }
    }
    cpus.sort_unstable();
    cpus
}

fn gateway(f: &ConfigFile, p: &mut Problems) {
    let g = &f.gateway;
    p.require(
        positive(g.control_rate_hz) && g.control_rate_hz <= 10_000.0,
        "gateway.control_rate_hz",
        format!("must be in (0, 10000] Hz, not {}", Num(g.control_rate_hz)),
    );
    // A config of profile drives alone needs no DBC; a role naming a message in one that is
    // not loaded is reported by `check` ("no message … in the DBC files").
    let dbc_roles = f
        .joints
        .iter()
        .any(|j| j.drive.dbc().is_some() || j.encoder.is_some() || j.torque_sensor.is_some())
        || f.imu.is_some()
        || f.ft.is_some()
        || f.estop.is_some()
        || f.distance.is_some()
        || !f.heartbeats.is_empty()
        || g.heartbeat.is_some();
    p.require(
        !(g.dbc.is_empty() && dbc_roles),
        "gateway.dbc",
        "at least one DBC file is needed: the config's roles name DBC messages",
    );
    if let Some(hb) = &g.heartbeat {
        if let Some(ms) = hb.period_ms {
            duration_ms(p, "gateway.heartbeat.period_ms", ms);
        }
        bus_ref(f, p, "gateway.heartbeat.bus", &hb.bus);
    }
}

fn buses(f: &ConfigFile, p: &mut Problems) -> Option<Vec<Bus>> {
    p.require(!f.buses.is_empty(), "bus", "at least one [[bus]] is needed");
    let mut out = Vec::with_capacity(f.buses.len());
    let mut ok = true;
    for (i, b) in f.buses.iter().enumerate() {
        let k = format!("bus[{i}]");
        let interface = match Interface::parse(&b.interface) {
            Ok(i) => Some(i),
            Err(e) => {
                p.add(format!("{k}.interface"), e.to_string());
                None
            }
        };
        p.require(
            b.bitrate >= 10_000 && b.bitrate <= 1_000_000,
            format!("{k}.bitrate"),
            format!(
                "a nominal CAN bit rate is 10 kbit/s to 1 Mbit/s, not {}",
                b.bitrate
            ),
        );
        match (b.fd, b.data_bitrate) {
            (false, Some(_)) => p.add(
                format!("{k}.data_bitrate"),
                "only an FD bus (fd = true) has a data bit rate",
            ),
            (true, Some(d)) => p.require(
                d >= b.bitrate && d <= 12_000_000,
                format!("{k}.data_bitrate"),
                format!("must be between the nominal rate and 12 Mbit/s, not {d}"),
            ),
            _ => {}
        }
        name(p, format!("{k}.name"), &b.name);
        if f.buses.iter().filter(|o| o.name == b.name).count() > 1 {
            p.add(
                format!("{k}.name"),
                format!("bus '{}' is defined twice", b.name),
            );
        }
        match interface {
            Some(interface) => out.push(Bus {
                name: b.name.clone(),
                interface,
                fd: b.fd,
                bitrate: b.bitrate,
                data_bitrate: b.data_bitrate,
            }),
            None => ok = false,
        }
    }
    bus_mix(&out, p);
    ok.then_some(out)
}

/// The built-in simulated robot is on every bus or on none: `run` cannot attach it to some
/// buses and open SocketCAN for the others.
fn bus_mix(buses: &[Bus], p: &mut Problems) {
    let sim = |b: &&Bus| b.interface == Interface::Sim;
    let (Some(s), Some((i, other))) = (
        buses.iter().find(sim),
        buses.iter().enumerate().find(|(_, b)| !sim(b)),
    ) else {
        return;
    };
    let Interface::SocketCan(iface) = &other.interface else {
        return;
    };
    p.add(
        format!("bus[{i}].interface"),
        format!(
            "'{iface}' on bus '{}', but bus '{}' is 'sim': either every bus is the built-in \
             simulated robot (sim) or none is",
            other.name, s.name
        ),
    );
}

fn joints(f: &ConfigFile, p: &mut Problems) {
    for (i, j) in f.joints.iter().enumerate() {
        let k = format!("joint[{i}] ({})", j.name);
        name(p, format!("{k}.name"), &j.name);
        bus_ref(f, p, &format!("{k}.bus"), &j.bus);
        if let Some(e) = &j.encoder {
            if let Err(e) = e.sensor.validate() {
                p.add(format!("{k}.encoder"), e.to_string());
            }
            check_rate(p, &format!("{k}.encoder.rate_hz"), e.rate_hz);
        }
        match &j.drive {
            DriveSpec::Dbc(d) => {
                if j.encoder.is_none() {
                    p.add(
                        format!("{k}.encoder"),
                        "missing: a drive described by DBC messages does not give the joint's \
                         position; only a drive profile's feedback can stand in for the encoder",
                    );
                }
                dbc_drive(p, &k, d);
            }
            DriveSpec::Profile(r) => profile_drive(f, p, &k, j, r),
        }
        if let Some(ts) = &j.torque_sensor {
            check_rate(p, &format!("{k}.torque_sensor.rate_hz"), ts.rate_hz);
        }
        limits(p, &k, j);
        if f.joints.iter().filter(|o| o.name == j.name).count() > 1 {
            p.add(
                format!("{k}.name"),
                format!("joint '{}' is defined twice", j.name),
            );
        }
    }
}

/// A DBC-described drive's own numbers.
fn dbc_drive(p: &mut Problems, k: &str, d: &DriveRole) {
    check_rate(p, &format!("{k}.drive.status.rate_hz"), d.status.rate_hz);
    p.require(
        positive(d.torque_limit_nm),
        format!("{k}.drive.torque_limit_nm"),
        format!("must be finite and > 0, not {}", Num(d.torque_limit_nm)),
    );
    p.require(
        positive(d.watchdog_ms),
        format!("{k}.drive.watchdog_ms"),
        format!(
            "a watchdog must be finite and > 0 ms, not {}",
            Num(d.watchdog_ms)
        ),
    );
    p.require(
        positive(d.torque_constant_nm_a),
        format!("{k}.drive.torque_constant_nm_a"),
        format!(
            "must be finite and > 0, not {}",
            Num(d.torque_constant_nm_a)
        ),
    );
    p.require(
        d.gear_ratio.is_finite() && d.gear_ratio != 0.0,
        format!("{k}.drive.gear_ratio"),
        format!("must be finite and non-zero, not {}", Num(d.gear_ratio)),
    );
}

/// A profile drive: the profile must build from the config (model, IDs, ranges, the bus it
/// needs), and a drive whose watchdog cangate cannot set must be acknowledged by the operator.
fn profile_drive(
    f: &ConfigFile,
    p: &mut Problems,
    k: &str,
    j: &crate::config::JointConfig,
    r: &ProfileRole,
) {
    let kd = format!("{k}.drive");
    let fd = f
        .buses
        .iter()
        .find(|b| b.name == j.bus)
        .is_some_and(|b| b.fd);
    let codec = match profile::build_at(r, fd, f.gateway.control_rate_hz) {
        Ok(c) => c,
        Err(e) => {
            p.add(kd, e.to_string());
            return;
        }
    };
    if r.watchdog_acknowledged.is_none() {
        let why = match codec.watchdog() {
            Watchdog::Configured { .. } => return,
            Watchdog::External { how } => format!(
                "cangate cannot set this drive's watchdog over CAN; set it on the drive ({how})"
            ),
            Watchdog::None { why } => format!("the drive has no command watchdog ({why})"),
        };
        p.add(
            format!("{kd}.watchdog_acknowledged"),
            format!(
                "{}: {why}. If the gateway goes silent the drive keeps its last command; say \
                 what you did about it (watchdog_acknowledged = \"…\") to run it anyway",
                codec.describe()
            ),
        );
    }
}

/// The joint's limits against its drive; the limits themselves are the supervisor's to
/// judge ([`safety_problems`]). A profile drive's are checked with its ranges (`check`).
fn limits(p: &mut Problems, k: &str, j: &crate::config::JointConfig) {
    let l = &j.limits;
    let Some(limit) = j.drive.dbc().map(|d| d.torque_limit_nm) else {
        return;
    };
    p.require(
        // A NaN is reported by the check of its own key.
        l.torque_nm.is_nan() || l.torque_nm <= limit,
        format!("{k}.limits.torque_nm"),
        format!(
            "{} N·m is above the drive's own limit of {} N·m",
            Num(l.torque_nm),
            Num(limit)
        ),
    );
}

fn roles(f: &ConfigFile, p: &mut Problems) {
    let n = f.joints.len();
    if let Some(imu) = &f.imu {
        bus_ref(f, p, "imu.bus", &imu.bus);
        if imu.base_imu {
            p.require(
                imu.link == 0,
                "imu.link",
                format!(
                    "must be 0 (the base) with base_imu = true, not {}",
                    imu.link
                ),
            );
        } else {
            p.require(
                (1..=n.max(1)).contains(&imu.link),
                "imu.link",
                format!(
                    "must name a link 1..={n}, not {} (0, the base, needs base_imu = true)",
                    imu.link
                ),
            );
        }
        p.require(
            imu.position_m.iter().all(|x| x.is_finite()),
            "imu.position_m",
            format!(
                "must be finite, not [{}]",
                imu.position_m.map(|x| Num(x).to_string()).join(", ")
            ),
        );
        check_rate(p, "imu.accel.rate_hz", imu.accel.rate_hz);
        check_rate(p, "imu.gyro.rate_hz", imu.gyro.rate_hz);
        // The gateway runs the filter and the check on every IMU sample (gateway/imu.rs).
        if let Some(e) = imu.filter.as_ref().and_then(|f| f.validate().err()) {
            p.add(format!("imu.filter.{}", e.field), e.reason.to_string());
        }
        if let Some((k, v)) = imu.check.as_ref().and_then(|c| c.invalid()) {
            p.add(
                format!("imu.check.{k}"),
                format!("must be finite and > 0, not {v}"),
            );
        }
    }
    if let Some(ft) = &f.ft {
        bus_ref(f, p, "ft.bus", &ft.bus);
        for (key, reason) in ft.contact_problems() {
            p.add(key, reason);
        }
        p.require(
            ft.tool_mass_kg.is_finite() && ft.tool_mass_kg >= 0.0,
            "ft.tool_mass_kg",
            format!("must be finite and ≥ 0, not {}", Num(ft.tool_mass_kg)),
        );
        check_rate(p, "ft.force.rate_hz", ft.force.rate_hz);
        check_rate(p, "ft.torque.rate_hz", ft.torque.rate_hz);
    }
    if let Some(e) = &f.estop {
        bus_ref(f, p, "estop.bus", &e.bus);
        check_rate(p, "estop.rate_hz", e.rate_hz);
    }
    if let Some(d) = &f.distance {
        bus_ref(f, p, "distance.bus", &d.bus);
        check_rate(p, "distance.rate_hz", d.rate_hz);
    }
    for (i, h) in f.heartbeats.iter().enumerate() {
        bus_ref(f, p, &format!("heartbeat[{i}].bus"), &h.bus);
        name(p, format!("heartbeat[{i}].node"), &h.node);
        if let Some(t) = h.timeout_ms {
            duration_ms(p, &format!("heartbeat[{i}].timeout_ms"), t);
        }
    }
}

/// The input streams the device layer watches, counted as it builds them: per joint its
/// encoder, its drive status and its torque sensor; the IMU's accelerometer, gyroscope and
/// magnetometer; the F/T sensor's two halves; the E-stop; the distance sensor; each watched
/// heartbeat.
pub(super) fn input_streams(f: &ConfigFile) -> usize {
    let joints: usize = f
        .joints
        .iter()
        .map(|j| 2 + usize::from(j.torque_sensor.is_some()))
        .sum();
    let imu = f
        .imu
        .as_ref()
        .map_or(0, |i| 2 + usize::from(i.mag.is_some()));
    joints
        + imu
        + 2 * usize::from(f.ft.is_some())
        + usize::from(f.estop.is_some())
        + usize::from(f.distance.is_some())
        + f.heartbeats.len()
}

/// The fixed capacities of the core (docs/ARCHITECTURE.md, "Layers": checked when the config
/// is validated, never truncated).
fn capacities(f: &ConfigFile, p: &mut Problems) {
    let n = f.joints.len();
    p.require(
        (1..=MAX_JOINTS).contains(&n),
        "joint",
        format!("1 to {MAX_JOINTS} joints, not {n}"),
    );
    let buses = f.buses.len();
    p.require(
        buses <= MAX_BUSES,
        "bus",
        format!("{buses} [[bus]] sections; the gateway supports at most {MAX_BUSES}"),
    );
    let streams = input_streams(f);
    p.require(
        streams <= MAX_STREAMS,
        "(input streams)",
        format!(
            "the config has {streams} input streams (encoders, drive status, torque sensors, \
             IMU, F/T, E-stop, distance, heartbeats); the safety supervisor watches at most \
             {MAX_STREAMS}"
        ),
    );
}

/// One value that two sections may set: the one that is set, or `None` (the default); both
/// set and different is an error naming both keys.
fn one_of<T: PartialEq + std::fmt::Debug>(
    p: &mut Problems,
    (key_a, a): (&str, Option<T>),
    (key_b, b): (&str, Option<T>),
) -> Option<T> {
    match (a, b) {
        (Some(a), Some(b)) if a != b => {
            p.add(
                key_a,
                format!("{a:?} conflicts with {key_b} = {b:?}: set one of them"),
            );
            None
        }
        (Some(a), _) => Some(a),
        (None, b) => b,
    }
}

fn safety(f: &ConfigFile, p: &mut Problems) -> Option<SafetyParams> {
    let s = &f.safety;
    let fr = s.freshness();
    for (name, v) in [
        ("freshness_factor", fr.freshness_factor),
        ("heartbeat_factor", fr.heartbeat_factor),
    ] {
        p.require(
            v.is_finite() && v >= 1.0,
            format!("safety.{name}"),
            format!("must be finite and ≥ 1, not {}", Num(v)),
        );
    }
    for (name, v) in [
        ("freshness_floor_ms", fr.freshness_floor_ms),
        ("freshness_ceiling_ms", fr.freshness_ceiling_ms),
    ] {
        duration_ms(p, &format!("safety.{name}"), v);
    }
    let sup = &s.supervisor;
    let mut params = sup.params.clone();
    if let Some(v) = one_of(
        p,
        ("safety.reduced_speed_m_s", s.reduced_speed_m_s),
        ("safety.supervisor.reduced_speed_m_s", sup.reduced_speed_m_s),
    ) {
        params.reduced_speed_m_s = v;
    }
    if let Some(v) = one_of(
        p,
        (
            "safety.collision_threshold_nm",
            s.collision_threshold_nm.clone(),
        ),
        (
            "safety.supervisor.collision_threshold_nm",
            sup.collision_threshold_nm.clone(),
        ),
    ) {
        params.collision_threshold_nm = v;
    }
    if let Some(v) = one_of(
        p,
        (
            "ft.force_limit_n",
            f.ft.as_ref().and_then(|ft| ft.force_limit_n),
        ),
        (
            "safety.supervisor.contact_force_limit_n",
            sup.contact_force_limit_n,
        ),
    ) {
        params.contact_force_limit_n = v;
    }
    let before = p.list.len();
    safety_problems(f, &params, p);
    (p.list.len() == before).then_some(params)
}

/// Everything the safety supervisor refuses when it is built ([`Supervisor::problems`]: its
/// parameters, the joint limits, the stop ramp and the healthy interval), each under the key
/// of the file that set it.
fn safety_problems(f: &ConfigFile, params: &SafetyParams, p: &mut Problems) {
    let limits: Vec<_> = f.joints.iter().map(|j| j.limits.clone()).collect();
    let s = &f.safety;
    let found = Supervisor::problems(params, &limits, s.stop_ramp_ms, s.healthy_interval_ms);
    for SafetyError::Invalid { key, reason } in found {
        p.add(safety_key(f, &key), reason);
    }
}

/// The config key of a key the supervisor names: `joint[i].…` (with the joint's name),
/// `stop_ramp_ms` and `healthy_interval_ms` (of `[safety]`), a merged key where it was set,
/// and the rest under `[safety.supervisor]`.
fn safety_key(f: &ConfigFile, key: &str) -> String {
    if let Some((i, rest)) = key
        .strip_prefix("joint[")
        .and_then(|r| r.split_once(']'))
        .and_then(|(i, rest)| Some((i.parse::<usize>().ok()?, rest)))
    {
        let name = f.joints.get(i).map_or("", |j| j.name.as_str());
        return format!("joint[{i}] ({name}){rest}");
    }
    let s = &f.safety;
    let top = match key.split('[').next().unwrap_or(key) {
        "joint" => return key.to_string(),
        "stop_ramp_ms" | "healthy_interval_ms" => true,
        "reduced_speed_m_s" => s.reduced_speed_m_s.is_some(),
        "collision_threshold_nm" => s.collision_threshold_nm.is_some(),
        "contact_force_limit_n" if f.ft.is_some() => return "ft.force_limit_n".to_string(),
        _ => false,
    };
    if top {
        format!("safety.{key}")
    } else {
        format!("safety.supervisor.{key}")
    }
}

fn bus_ref(f: &ConfigFile, p: &mut Problems, key: &str, bus: &str) {
    if !f.buses.iter().any(|b| b.name == bus) {
        let names: Vec<&str> = f.buses.iter().map(|b| b.name.as_str()).collect();
        p.add(
            key,
            format!("no [[bus]] named '{bus}' (buses: {})", names.join(", ")),
        );
    }
}

fn check_rate(p: &mut Problems, key: &str, rate: Option<f64>) {
    if let Some(r) = rate {
        p.require(
            positive(r) && r <= 100_000.0,
            key,
            format!("must be in (0, 100000] Hz, not {}", Num(r)),
        );
    }
}
