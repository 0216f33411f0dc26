//! Building a [`SimRobot`] from the config: the checks, the drives, and the streams of every
//! role (joints, IMU, F/T sensor, E-stop, human distance, heartbeats).

use nalgebra::{Matrix6xX, Vector3};

use crate::can::CanId;
use crate::dbc::Database;
use crate::devices::DriveFaultCode;
use crate::devices::profile::{self, ProfileRole};
use crate::devices::roles::{
    DriveRole, DriveSpec, EncoderRole, ImuRole, JointRoles, Roles, TorqueSensorRole,
};
use crate::devices::sim_side::CommandDecoder;
use crate::fusion::encoder::EncoderKind;
use crate::joints::MAX_JOINTS;
use crate::model::{ModelConfig, RobotModel};

use super::drives::{Drive, MitCommand, ProfileSim};
use super::rng::SplitMix64;
use super::sensors::{FtMount, Imu};
use super::stream::{Source, Stream, alive_of, crc_byte, msg, opt_sig, period_ns, sig};
use super::{SimDriveState, SimError, SimOptions, SimRobot, SimSpec, SimStats, SimStream, cfg_err};

impl SimRobot {
    /// A robot for `spec` with `opts`.
    pub fn with_options(
        spec: &SimSpec,
        model: Box<dyn RobotModel>,
        db: &Database,
        seed: u64,
        opts: SimOptions,
    ) -> Result<Self, SimError> {
        let cfg = &spec.roles;
        let n = model.dof();
        let q = check_options(cfg, n, &opts)?;
        let (model, gravity) = tilted(model, gravity_of(&spec.model), opts.base_tilt_rad)?;
        let dt_ns = (1e9 / opts.physics_hz).round() as u64;
        let mut rng = SplitMix64::new(seed);
        let noise = opts.noise_scale;
        let mut bias = |a: f64| {
            if noise > 0.0 {
                rng.symmetric(a * noise)
            } else {
                0.0
            }
        };
        let (drives, rx_ids, mut streams) = joints(cfg, db, &mut bias)?;
        let imu = match &cfg.imu {
            Some(ic) => Some(imu_streams(
                db,
                ic,
                model.as_ref(),
                &q[..n],
                &mut bias,
                &mut streams,
            )?),
            None => None,
        };
        let ft = ft_streams(cfg, db, &mut bias, &mut streams)?;
        safety_streams(cfg, db, &mut streams)?;
        heartbeat_streams(cfg, db, &mut streams)?;
        // Phases: stream i starts i physics steps after the start, so frames spread out.
        for (i, s) in streams.iter_mut().enumerate() {
            s.next_ns = (i as u64 * dt_ns) % s.period_ns.max(1);
        }
        let commands =
            CommandDecoder::new(cfg, db).map_err(|e| cfg_err("joint.drive", e.to_string()))?;
        let bus = robot_bus(cfg)?;
        let far = opts.far_distance_m;
        Ok(SimRobot {
            n,
            dt_ns,
            t0_ns: None,
            t_ns: 0,
            q,
            qd: [0.0; MAX_JOINTS],
            tau_total: [0.0; MAX_JOINTS],
            gravity,
            drives,
            commands,
            bus,
            rx_ids,
            streams,
            faults: Vec::new(),
            was_active: Vec::new(),
            next_error_ns: 0,
            rng,
            noise,
            imu,
            ft,
            wall: None,
            f_ext: Vector3::zeros(),
            jac: Matrix6xX::zeros(n),
            far_m: far,
            human_m: far,
            human_speed: 0.0,
            delayed: Vec::with_capacity(256),
            replies: Vec::with_capacity(64),
            stats: SimStats::default(),
            model,
        })
    }
}

/// Checks the joint count and the options; the initial joint positions.
fn check_options(cfg: &Roles, n: usize, opts: &SimOptions) -> Result<[f64; MAX_JOINTS], SimError> {
    if n != cfg.joints.len() || n == 0 || n > MAX_JOINTS {
        return Err(cfg_err(
            "joint",
            format!("the model has {n} joints, the config {}", cfg.joints.len()),
        ));
    }
    if !(opts.physics_hz.is_finite() && (1000.0..=100_000.0).contains(&opts.physics_hz)) {
        return Err(cfg_err(
            "physics_hz",
            format!("{} Hz is not in [1000, 100000]", opts.physics_hz),
        ));
    }
    if !(opts.noise_scale.is_finite() && opts.noise_scale >= 0.0) {
        return Err(cfg_err(
            "noise_scale",
            format!("{} is not finite and ≥ 0", opts.noise_scale),
        ));
    }
    if opts
        .base_tilt_rad
        .iter()
        .any(|a| !(a.is_finite() && a.abs() <= super::MAX_BASE_TILT_RAD))
    {
        return Err(cfg_err(
            "base_tilt_rad",
            format!(
                "{:?} rad: each must be finite and within ±{}",
                opts.base_tilt_rad,
                super::MAX_BASE_TILT_RAD
            ),
        ));
    }
    if !(opts.far_distance_m.is_finite() && opts.far_distance_m >= 0.0) {
        return Err(cfg_err(
            "far_distance_m",
            format!("{} m is not finite and ≥ 0", opts.far_distance_m),
        ));
    }
    let mut q = [0.0; MAX_JOINTS];
    if let Some(q0) = &opts.q0_rad {
        if q0.len() != n || q0.iter().any(|x| !x.is_finite()) {
            return Err(cfg_err("q0_rad", format!("needs {n} finite values")));
        }
        q[..n].copy_from_slice(q0);
    }
    Ok(q)
}

/// The drives, the IDs the robot listens to, and the joints' streams.
type JointParts = (Vec<Drive>, Vec<CanId>, Vec<Stream>);

/// Per joint: the emulated drive, the IDs of its command and control frames, its streams.
fn joints(
    cfg: &Roles,
    db: &Database,
    bias: &mut impl FnMut(f64) -> f64,
) -> Result<JointParts, SimError> {
    let mut drives = Vec::with_capacity(cfg.joints.len());
    let mut rx_ids = Vec::new();
    let mut streams = Vec::new();
    for (j, jc) in cfg.joints.iter().enumerate() {
        let k = format!("joint[{j}] ({})", jc.name);
        match &jc.drive {
            DriveSpec::Dbc(d) => {
                drives.push(drive_of(&k, d)?);
                for (ck, name) in [
                    (format!("{k}.drive.command"), &d.command.message),
                    (format!("{k}.drive.control"), &d.control.message),
                ] {
                    rx_ids.push(msg(db, &ck, name)?.id);
                }
            }
            DriveSpec::Profile(r) => drives.push(profile_drive(cfg, &k, jc, r)?),
        }
        joint_streams(db, j, &k, jc, bias, &mut streams)?;
    }
    Ok((drives, rx_ids, streams))
}

/// The emulated drive of a joint (`k`: the joint's config key), disabled.
fn drive_of(k: &str, d: &DriveRole) -> Result<Drive, SimError> {
    let wd = d.watchdog_ms;
    let limit = d.torque_limit_nm;
    if !(wd.is_finite() && wd > 0.0 && limit.is_finite() && limit > 0.0) {
        return Err(cfg_err(
            format!("{k}.drive"),
            "watchdog_ms and torque_limit_nm must be finite and > 0",
        ));
    }
    Ok(Drive {
        state: SimDriveState::Disabled,
        fault: DriveFaultCode::None,
        cmd: MitCommand::default(),
        last_cmd_ns: 0,
        watchdog_ns: (wd * 1e6).round() as u64,
        limit_nm: d.torque_limit_nm,
        nm_per_a: d.torque_constant_nm_a * d.gear_ratio,
        tau_nm: 0.0,
        profile: None,
    })
}

/// The simulated counterpart of a joint's profile drive (`k`: the joint's config key).
fn profile_drive(
    cfg: &Roles,
    k: &str,
    jc: &JointRoles,
    r: &ProfileRole,
) -> Result<Drive, SimError> {
    let bus = cfg
        .buses
        .iter()
        .position(|b| b.name == jc.bus)
        .ok_or_else(|| cfg_err(format!("{k}.bus"), format!("no bus '{}'", jc.bus)))?;
    let fd = cfg.buses[bus].fd;
    let drive =
        profile::build_sim(r, fd).map_err(|e| cfg_err(format!("{k}.drive"), e.to_string()))?;
    Ok(Drive {
        state: SimDriveState::Disabled,
        fault: DriveFaultCode::None,
        cmd: MitCommand::default(),
        last_cmd_ns: 0,
        watchdog_ns: u64::MAX,
        limit_nm: f64::INFINITY,
        nm_per_a: 1.0,
        tau_nm: 0.0,
        profile: Some(ProfileSim { bus, drive }),
    })
}

/// The streams of joint `j`: encoder, drive status and, when configured, torque sensor.
fn joint_streams(
    db: &Database,
    j: usize,
    k: &str,
    jc: &JointRoles,
    bias: &mut impl FnMut(f64) -> f64,
    streams: &mut Vec<Stream>,
) -> Result<(), SimError> {
    if let Some(e) = &jc.encoder {
        streams.push(encoder_stream(db, j, k, e)?);
    }
    // A profile drive's status is its simulated counterpart's own frames.
    if let Some(d) = jc.drive.dbc() {
        streams.push(status_stream(db, j, k, d)?);
    }
    if let Some(ts) = &jc.torque_sensor {
        streams.push(torque_stream(db, j, k, ts, bias)?);
    }
    Ok(())
}

fn encoder_stream(db: &Database, j: usize, k: &str, e: &EncoderRole) -> Result<Stream, SimError> {
    let ek = format!("{k}.encoder");
    let params = e
        .sensor
        .validate()
        .map_err(|err| cfg_err(&ek, err.to_string()))?;
    let m = msg(db, &ek, &e.message)?;
    let counts = sig(m, &ek, &e.counts)?;
    let bits = match e.sensor.kind {
        EncoderKind::Incremental => e.sensor.counter_bits.unwrap_or(32),
        EncoderKind::Absolute => e.sensor.bits.unwrap_or(32),
    }
    .clamp(1, 32);
    Ok(Stream::new(
        SimStream::Encoder(j),
        Source::Encoder {
            j,
            counts,
            rad_per_count: params.rad_per_count(),
            offset: e.sensor.zero_offset_counts,
            bits: u32::from(bits),
            gray: e.sensor.kind == EncoderKind::Absolute && e.sensor.gray,
        },
        m,
        period_ns(e.rate_hz, m, &ek)?,
        alive_of(m, &ek, e.alive.as_ref())?,
        crc_byte(m, &ek, e.crc.as_ref())?,
        vec![counts],
    ))
}

fn status_stream(db: &Database, j: usize, k: &str, d: &DriveRole) -> Result<Stream, SimError> {
    let s = &d.status;
    let sk = format!("{k}.drive.status");
    let m = msg(db, &sk, &s.message)?;
    let (state, fault, pos, vel, cur) = (
        sig(m, &sk, &s.state)?,
        sig(m, &sk, &s.fault)?,
        sig(m, &sk, &s.position)?,
        sig(m, &sk, &s.velocity)?,
        sig(m, &sk, &s.current)?,
    );
    let temp = opt_sig(m, &sk, s.temperature.as_ref())?;
    Ok(Stream::new(
        SimStream::Status(j),
        Source::Status {
            j,
            state,
            fault,
            pos,
            vel,
            cur,
            temp,
        },
        m,
        period_ns(s.rate_hz, m, &sk)?,
        None,
        None,
        vec![pos, vel, cur],
    ))
}

fn torque_stream(
    db: &Database,
    j: usize,
    k: &str,
    ts: &TorqueSensorRole,
    bias: &mut impl FnMut(f64) -> f64,
) -> Result<Stream, SimError> {
    let tk = format!("{k}.torque_sensor");
    let m = msg(db, &tk, &ts.message)?;
    let torque = sig(m, &tk, &ts.torque)?;
    Ok(Stream::new(
        SimStream::Torque(j),
        Source::Torque {
            j,
            torque,
            bias: bias(0.05),
        },
        m,
        period_ns(ts.rate_hz, m, &tk)?,
        alive_of(m, &tk, ts.alive.as_ref())?,
        crc_byte(m, &tk, ts.crc.as_ref())?,
        vec![torque],
    ))
}

/// The IMU (its biases drawn now) and its accelerometer, gyro and magnetometer streams.
fn imu_streams(
    db: &Database,
    ic: &ImuRole,
    model: &dyn RobotModel,
    q: &[f64],
    bias: &mut impl FnMut(f64) -> f64,
    streams: &mut Vec<Stream>,
) -> Result<Imu, SimError> {
    let [x, y, z] = ic.position_m;
    let imu = Imu {
        link: ic.link,
        pos_m: Vector3::new(x, y, z),
        accel_bias: Vector3::new(bias(0.05), bias(0.05), bias(0.05)),
        gyro_bias: Vector3::new(bias(0.005), bias(0.005), bias(0.005)),
    };
    model
        .link_pose(q, ic.link)
        .map_err(|e| cfg_err("imu.link", e.to_string()))?;
    let parts = [
        Some(("imu.accel", &ic.accel, 0)),
        Some(("imu.gyro", &ic.gyro, 1)),
        ic.mag.as_ref().map(|m| ("imu.mag", m, 2)),
    ];
    for (part, v3, which) in parts.into_iter().flatten() {
        let m = msg(db, part, &v3.message)?;
        let xyz = [
            sig(m, part, &v3.x)?,
            sig(m, part, &v3.y)?,
            sig(m, part, &v3.z)?,
        ];
        streams.push(Stream::new(
            SimStream::Imu,
            match which {
                0 => Source::Accel(xyz),
                1 => Source::Gyro(xyz),
                _ => Source::Mag(xyz),
            },
            m,
            period_ns(v3.rate_hz, m, part)?,
            alive_of(m, part, v3.alive.as_ref())?,
            crc_byte(m, part, v3.crc.as_ref())?,
            xyz.to_vec(),
        ));
    }
    Ok(imu)
}

/// The F/T sensor's force and torque streams; its mounting, the tool it carries and its bias
/// (drawn now; none without the sensor).
fn ft_streams(
    cfg: &Roles,
    db: &Database,
    bias: &mut impl FnMut(f64) -> f64,
    streams: &mut Vec<Stream>,
) -> Result<FtMount, SimError> {
    let Some(ft) = &cfg.ft else {
        return Ok(FtMount::none());
    };
    for (part, p, is_force) in [
        ("ft.force", &ft.force, true),
        ("ft.torque", &ft.torque, false),
    ] {
        let m = msg(db, part, &p.message)?;
        let xyz = [
            sig(m, part, &p.x)?,
            sig(m, part, &p.y)?,
            sig(m, part, &p.z)?,
        ];
        streams.push(Stream::new(
            SimStream::Ft,
            if is_force {
                Source::FtForce(xyz)
            } else {
                Source::FtTorque(xyz)
            },
            m,
            period_ns(p.rate_hz, m, part)?,
            alive_of(m, part, Some(&p.counter))?,
            None,
            xyz.to_vec(),
        ));
    }
    Ok(FtMount::new(ft, bias))
}

/// The E-stop node's and the human-distance sensor's streams, when configured.
fn safety_streams(cfg: &Roles, db: &Database, streams: &mut Vec<Stream>) -> Result<(), SimError> {
    if let Some(es) = &cfg.estop {
        let m = msg(db, "estop", &es.message)?;
        let pressed = sig(m, "estop", &es.pressed)?;
        let inv = opt_sig(m, "estop", es.pressed_inv.as_ref())?;
        let mut data = vec![pressed];
        data.extend(inv);
        streams.push(Stream::new(
            SimStream::EStop,
            Source::EStop { pressed, inv },
            m,
            period_ns(es.rate_hz, m, "estop")?,
            alive_of(m, "estop", es.alive.as_ref())?,
            crc_byte(m, "estop", es.crc.as_ref())?,
            data,
        ));
    }
    if let Some(ds) = &cfg.distance {
        let m = msg(db, "distance", &ds.message)?;
        let dist = sig(m, "distance", &ds.distance)?;
        let speed = opt_sig(m, "distance", ds.approach_speed.as_ref())?;
        let valid = opt_sig(m, "distance", ds.valid.as_ref())?;
        let mut data = vec![dist];
        data.extend(speed);
        streams.push(Stream::new(
            SimStream::Distance,
            Source::Distance { dist, speed, valid },
            m,
            period_ns(ds.rate_hz, m, "distance")?,
            alive_of(m, "distance", ds.alive.as_ref())?,
            crc_byte(m, "distance", ds.crc.as_ref())?,
            data,
        ));
    }
    Ok(())
}

/// The drive heartbeats' streams, at their DBC cycle times.
fn heartbeat_streams(
    cfg: &Roles,
    db: &Database,
    streams: &mut Vec<Stream>,
) -> Result<(), SimError> {
    for (i, hb) in cfg.heartbeats.iter().enumerate() {
        let hk = format!("heartbeat[{i}]");
        let m = msg(db, &hk, &hb.message)?;
        let state = sig(m, &hk, &hb.state)?;
        streams.push(Stream::new(
            SimStream::Heartbeat(i),
            Source::Heartbeat { state },
            m,
            period_ns(None, m, &hk)?,
            alive_of(m, &hk, hb.counter.as_ref())?,
            None,
            vec![state],
        ));
    }
    Ok(())
}

/// The model and the gravity vector (base frame) of a base tilted by `[roll, pitch]`
/// ([`SimOptions::base_tilt_rad`]): R⁻¹ g for R = Rx(roll)·Ry(pitch).
fn tilted(
    model: Box<dyn RobotModel>,
    level: Vector3<f64>,
    [roll, pitch]: [f64; 2],
) -> Result<(std::sync::Arc<dyn RobotModel>, Vector3<f64>), SimError> {
    let model: std::sync::Arc<dyn RobotModel> = std::sync::Arc::from(model);
    if roll == 0.0 && pitch == 0.0 {
        return Ok((model, level));
    }
    let r = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
    let g = r.inverse() * level;
    let tilted = model
        .with_gravity_vector(g)
        .map_err(|e| cfg_err("base_tilt_rad", format!("a tilted base: {e}")))?;
    Ok((tilted, g))
}

/// Index into `cfg.buses` of the bus the robot is on (its first joint's).
fn robot_bus(cfg: &Roles) -> Result<usize, SimError> {
    let bus_name = cfg.joints.first().map(|j| j.bus.as_str()).unwrap_or("");
    cfg.buses
        .iter()
        .position(|b| b.name == bus_name)
        .ok_or_else(|| cfg_err("joint[0].bus", format!("no [[bus]] named '{bus_name}'")))
}

/// Gravity in the base frame, m/s², as the model config gives it.
fn gravity_of(model: &ModelConfig) -> Vector3<f64> {
    match model {
        ModelConfig::TwoLink(p) => Vector3::new(0.0, -p.gravity_m_s2, 0.0),
        ModelConfig::Urdf(u) => {
            let [x, y, z] = u.gravity_m_s2.unwrap_or([0.0, 0.0, -9.81]);
            Vector3::new(x, y, z)
        }
    }
}
