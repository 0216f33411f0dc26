//! The gateway side of the device layer: frames → typed samples, freshness, E2E, commands.

use super::roles::Roles;
use crate::can::{CanId, Frame};
use crate::dbc::{Database, Decoded, Signal};

use super::profile::{BadFrame, Decode, FrameBuf, Motion, Setup, Traffic, VendorFault, Watchdog};
use super::resolve::{DriveTx, Role, Spec, StreamSpec, encode_with};
use super::{
    DeviceError, DeviceEvent, DeviceFault, Distance, DriveCtrl, DriveFaultCode, DriveStatus,
    E2eCounts, EStop, EncoderSample, FaultKind, Heartbeat, ImuSample, JointTorqueSample, NmtState,
    Staleness, StreamId, StreamInfo, StreamKind, WrenchSample,
};

mod bus_service;
mod checks;

use checks::{check_alive, check_payload, check_values};

#[derive(Clone, Copy, Debug, Default)]
struct StreamState {
    /// Time of the last frame that passed every check, ns.
    last_good_ns: Option<u64>,
    /// The alive counter reference.
    last_alive: Option<u64>,
    counts: E2eCounts,
    /// The last good vector (IMU parts).
    vec: [f64; 3],
}

/// The F/T force half waiting for its torque half.
#[derive(Clone, Copy, Debug)]
struct PendingForce {
    counter: u64,
    force_n: [f64; 3],
}

/// The gateway side: see the [module docs](super) for every check and rule.
///
/// Built once by [`DeviceLayer::new`]; [`DeviceLayer::on_frame`] and the command methods do not
/// allocate and do not panic on any input.
#[derive(Clone, Debug)]
pub struct DeviceLayer {
    spec: Spec,
    /// (bus, id) per stream, for the lookup.
    keys: Vec<(usize, CanId)>,
    state: Vec<StreamState>,
    decoded: Decoded,
    scratch: Vec<f64>,
    ignored: u64,
    ft_pending: Option<PendingForce>,
    ft_seen_force: bool,
    imu_accel: Option<StreamId>,
    imu_mag: Option<StreamId>,
    /// Next control counter per joint.
    ctrl_counter: Vec<u64>,
    hb_counter: u64,
    allowlist: Vec<CanId>,
    /// Profile drives' received IDs: (bus, id, mask, stream); a frame matches when its ID
    /// agrees with `id` on the bits of `mask` (and is of the same 11/29-bit kind).
    profile_routes: Vec<(usize, CanId, u32, usize)>,
    /// When each bus's once-per-bus heartbeat last went out (`layer/bus_service.rs`).
    bus_heartbeat_ns: [Option<u64>; crate::safety::MAX_BUSES],
}

impl DeviceLayer {
    /// Resolves every role of `cfg` against `db`: each message and signal index is looked up
    /// once. A missing message or signal, an unknown bus, a CRC signal that is not one whole
    /// byte, a stream with no rate and no cycle time, or two roles on one message is an error
    /// naming the config key.
    pub fn new(cfg: &Roles, db: &Database) -> Result<DeviceLayer, DeviceError> {
        let spec = Spec::new(cfg, db)?;
        let keys = spec.streams.iter().map(|s| (s.bus, s.msg.id)).collect();
        let state = vec![StreamState::default(); spec.streams.len()];
        let find = |k: StreamKind| {
            spec.streams
                .iter()
                .position(|s| s.kind == k)
                .map(|i| StreamId(i as u16))
        };
        let imu_accel = find(StreamKind::ImuAccel);
        let imu_mag = find(StreamKind::ImuMag);
        let mut allowlist: Vec<CanId> = spec
            .drives
            .iter()
            .flat_map(|d| match d {
                DriveTx::Dbc(d) => vec![d.cmd.id, d.ctrl.id],
                DriveTx::Profile(p) => p.codec.tx_ids(),
            })
            .chain(spec.heartbeat.iter().map(|h| h.msg.id))
            .collect();
        let profile_routes = spec
            .drives
            .iter()
            .filter_map(|d| match d {
                DriveTx::Profile(p) => Some(p),
                DriveTx::Dbc(_) => None,
            })
            .flat_map(|p| p.rx.iter().map(|&(id, mask)| (p.bus, id, mask, p.stream)))
            .collect();
        allowlist.sort_unstable();
        allowlist.dedup();
        Ok(DeviceLayer {
            decoded: Decoded::with_capacity(spec.max_signals),
            scratch: vec![0.0; spec.max_signals],
            ctrl_counter: vec![0; spec.drives.len()],
            keys,
            state,
            ignored: 0,
            ft_pending: None,
            ft_seen_force: false,
            imu_accel,
            imu_mag,
            hb_counter: 0,
            allowlist,
            profile_routes,
            bus_heartbeat_ns: [None; crate::safety::MAX_BUSES],
            spec,
        })
    }

    // -----------------------------------------------------------------------------------------
    // Streams
    // -----------------------------------------------------------------------------------------

    /// Every stream, in id order.
    pub fn streams(&self) -> impl Iterator<Item = StreamId> + '_ {
        (0..self.spec.streams.len()).map(|i| StreamId(i as u16))
    }

    /// The stream of `kind`, if configured.
    pub fn stream(&self, kind: StreamKind) -> Option<StreamId> {
        self.spec
            .streams
            .iter()
            .position(|s| s.kind == kind)
            .map(|i| StreamId(i as u16))
    }

    /// What a stream is.
    pub fn stream_info(&self, id: StreamId) -> Option<StreamInfo<'_>> {
        self.spec.streams.get(usize::from(id.0)).map(info)
    }

    /// The name of signal `signal` (an index as in [`FaultKind::OutOfRange`]) of a stream.
    pub fn signal_name(&self, id: StreamId, signal: usize) -> Option<&str> {
        let s = self.spec.streams.get(usize::from(id.0))?;
        s.msg.signals().get(signal).map(|s| s.name.as_str())
    }

    /// Signal `signal` (an index as in [`FaultKind::OutOfRange`]) of a stream's DBC message:
    /// its name, unit, range and scale.
    pub fn signal(&self, id: StreamId, signal: usize) -> Option<&Signal> {
        let s = self.spec.streams.get(usize::from(id.0))?;
        s.msg.signals().get(signal)
    }

    /// Frames ignored: no stream on their bus and ID, or remote frames.
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    /// The per-stream counts (all zero for an unknown stream).
    pub fn e2e_counts(&self, id: StreamId) -> E2eCounts {
        self.state
            .get(usize::from(id.0))
            .map(|s| s.counts)
            .unwrap_or_default()
    }

    /// The freshness bound of a stream, ns.
    pub fn freshness_bound_ns(&self, id: StreamId) -> Option<u64> {
        self.spec.streams.get(usize::from(id.0)).map(|s| s.bound_ns)
    }

    /// Whether a stream is fresh at `now_ns` (`None`), or why not. An unknown id is
    /// `NeverReceived`.
    pub fn staleness(&self, id: StreamId, now_ns: u64) -> Option<Staleness> {
        let i = usize::from(id.0);
        let (Some(spec), Some(st)) = (self.spec.streams.get(i), self.state.get(i)) else {
            return Some(Staleness::NeverReceived);
        };
        staleness(spec, st, now_ns)
    }

    /// Every stream that is not fresh at `now_ns`, with why. Allocates nothing.
    pub fn stale(&self, now_ns: u64) -> impl Iterator<Item = (StreamId, Staleness)> + '_ {
        self.spec
            .streams
            .iter()
            .zip(&self.state)
            .enumerate()
            .filter_map(move |(i, (spec, st))| {
                staleness(spec, st, now_ns).map(|s| (StreamId(i as u16), s))
            })
    }

    // -----------------------------------------------------------------------------------------
    // Receive
    // -----------------------------------------------------------------------------------------

    /// One received frame on bus `bus` (an index into `cfg.buses`) at `now_ns`: a sample, a
    /// fault, or nothing (an ignored frame, or a frame that only feeds an assembly).
    pub fn on_frame(&mut self, bus: usize, frame: &Frame, now_ns: u64) -> Option<DeviceEvent> {
        let id = frame.id();
        let Some(i) = self.route(bus, id) else {
            self.ignored = self.ignored.saturating_add(1);
            return None;
        };
        if frame.is_remote() {
            self.ignored = self.ignored.saturating_add(1);
            return None;
        }
        if let Some(Role::Profile { joint }) = self.spec.streams.get(i).map(|s| &s.role) {
            return self.profile_frame(i, *joint, frame, now_ns);
        }
        let sid = StreamId(i as u16);
        match self.check_and_build(i, frame, now_ns) {
            Ok(ev) => ev,
            Err(kind) => {
                if let Some(st) = self.state.get_mut(i) {
                    st.counts.count(kind);
                }
                let value = match kind {
                    FaultKind::OutOfRange { signal } | FaultKind::InvalidValue { signal } => self
                        .decoded
                        .get(signal)
                        .filter(|v| v.present)
                        .map(|v| v.value.as_f64()),
                    _ => None,
                };
                Some(DeviceEvent::Fault(DeviceFault {
                    stream: sid,
                    kind,
                    t_ns: now_ns,
                    value,
                }))
            }
        }
    }

    /// The stream of a frame with `id` on `bus`: its exact ID, else a profile drive's masked one.
    fn route(&self, bus: usize, id: CanId) -> Option<usize> {
        if let Some(i) = self.keys.iter().position(|&k| k == (bus, id)) {
            return Some(i);
        }
        self.profile_routes
            .iter()
            .find(|&&(b, want, mask, _)| b == bus && crate::can::id_matches(want, mask, id))
            .map(|r| r.3)
    }

    /// A frame of joint `joint`'s profile drive (stream `i`): its codec reads it.
    fn profile_frame(
        &mut self,
        i: usize,
        joint: usize,
        frame: &Frame,
        now_ns: u64,
    ) -> Option<DeviceEvent> {
        let Some(DriveTx::Profile(p)) = self.spec.drives.get_mut(joint) else {
            return None;
        };
        p.codec.clock(now_ns);
        let kind = match p.codec.decode(frame) {
            Decode::Feedback(fb) => {
                if fb.fault.is_some() {
                    p.last_fault = fb.fault;
                }
                self.mark_good(i, now_ns);
                return Some(DeviceEvent::DriveStatus(DriveStatus {
                    joint,
                    state: fb.state,
                    fault: fb.fault.map_or(DriveFaultCode::None, |f| f.class),
                    position_rad: fb.position_rad,
                    velocity_rad_s: fb.velocity_rad_s,
                    current_a: None,
                    torque_nm: fb.torque_nm.is_finite().then_some(fb.torque_nm),
                    temperature_c: fb.temperature_c,
                    vendor_fault: fb.fault,
                    t_ns: now_ns,
                }));
            }
            Decode::Kept | Decode::Ack(_) => return None,
            Decode::NotMine => {
                self.ignored = self.ignored.saturating_add(1);
                return None;
            }
            Decode::Bad(BadFrame::WrongLength { expected, got }) => FaultKind::WrongLength {
                expected: u8::try_from(expected).unwrap_or(u8::MAX),
                got: u8::try_from(got).unwrap_or(u8::MAX),
            },
            Decode::Bad(BadFrame::InvalidValue) => FaultKind::InvalidValue {
                signal: usize::from(u16::MAX),
            },
        };
        if let Some(st) = self.state.get_mut(i) {
            st.counts.count(kind);
        }
        Some(DeviceEvent::Fault(DeviceFault {
            stream: StreamId(i as u16),
            kind,
            t_ns: now_ns,
            value: None,
        }))
    }

    /// Every received ID with the bus it is received on (for a link that carries several
    /// config buses, such as the simulated robot's in-process bus).
    /// Each is (ID, mask, bus): see [`crate::can::id_matches`].
    pub fn rx_routes(&self) -> Vec<(CanId, u32, usize)> {
        self.keys
            .iter()
            .map(|k| (k.1, u32::MAX, k.0))
            .chain(self.profile_routes.iter().map(|r| (r.1, r.2, r.0)))
            .collect()
    }

    /// The bus (index into `cfg.buses`) on which a received ID is expected, if any stream
    /// has it.
    pub fn rx_bus(&self, id: CanId) -> Option<usize> {
        self.keys
            .iter()
            .find(|k| k.1 == id)
            .map(|k| k.0)
            .or_else(|| {
                self.profile_routes
                    .iter()
                    .find(|r| crate::can::id_matches(r.1, r.2, id))
                    .map(|r| r.0)
            })
    }

    /// The checks of the [module docs](super), in their order: length, CRC, alive counter,
    /// physical values, then the sample (and assembly).
    fn check_and_build(
        &mut self,
        i: usize,
        frame: &Frame,
        now_ns: u64,
    ) -> Result<Option<DeviceEvent>, FaultKind> {
        let (Some(spec), Some(st)) = (self.spec.streams.get(i), self.state.get_mut(i)) else {
            return Ok(None);
        };
        check_payload(spec, frame, &mut self.decoded)?;
        check_alive(spec, st, &self.decoded, now_ns)?;
        check_values(spec, &self.decoded)?;
        self.build(i, now_ns)
    }

    /// The sample of a frame that passed every check (checks 5 and 6 that need the role: known
    /// enumeration values, the e-stop channels, the assemblies).
    fn build(&mut self, i: usize, now_ns: u64) -> Result<Option<DeviceEvent>, FaultKind> {
        let Some(spec) = self.spec.streams.get(i) else {
            return Ok(None);
        };
        let d = &self.decoded;
        let f = |s: usize| d.get(s).map_or(0.0, |v| v.value.as_f64());
        let raw = |s: usize| d.get(s).map_or(0, |v| v.raw);
        let t_ns = now_ns;
        let ev = match (&spec.role, spec.kind) {
            (Role::Encoder { counts }, StreamKind::Encoder { joint }) => {
                Some(DeviceEvent::Encoder(EncoderSample {
                    joint,
                    counts: raw(*counts) as u32,
                    t_ns,
                }))
            }
            (Role::JointTorque { torque }, StreamKind::JointTorque { joint }) => {
                Some(DeviceEvent::JointTorque(JointTorqueSample {
                    joint,
                    torque_nm: f(*torque),
                    t_ns,
                }))
            }
            (role @ Role::DriveStatus { .. }, StreamKind::DriveStatus { joint }) => {
                drive_status(d, role, joint, t_ns)?
            }
            (Role::Vector { xyz }, kind) => {
                let v = [f(xyz[0]), f(xyz[1]), f(xyz[2])];
                self.imu_part(i, kind, v, now_ns)
            }
            (Role::FtPart { counter, xyz }, kind) => {
                let v = [f(xyz[0]), f(xyz[1]), f(xyz[2])];
                let c = raw(*counter);
                match self.ft_part(i, kind, c, v, now_ns)? {
                    Some(ev) => Some(ev),
                    None => return Ok(None),
                }
            }
            (
                Role::EStop {
                    pressed,
                    pressed_inv,
                },
                _,
            ) => Some(estop(d, *pressed, *pressed_inv, t_ns)?),
            (
                Role::Distance {
                    distance,
                    approach_speed,
                    valid,
                },
                _,
            ) => Some(DeviceEvent::Distance(Distance {
                distance_m: f(*distance),
                approach_speed_m_s: approach_speed.map(f),
                valid: valid.is_none_or(|v| raw(v) != 0),
                t_ns,
            })),
            (Role::Heartbeat { state }, StreamKind::Heartbeat { node }) => {
                Some(DeviceEvent::Heartbeat(Heartbeat {
                    node,
                    state: NmtState::from_raw(u8::try_from(raw(*state)).unwrap_or(u8::MAX)),
                    counter: spec.alive.map(|a| raw(a.index) as u32),
                    t_ns,
                }))
            }
            // Role and kind always agree (built together in resolve.rs).
            _ => None,
        };
        self.mark_good(i, now_ns);
        Ok(ev)
    }

    /// An IMU part's good vector `v` is kept; the gyro completes a sample with a fresh accel
    /// (and mag, when fresh).
    fn imu_part(
        &mut self,
        i: usize,
        kind: StreamKind,
        v: [f64; 3],
        now_ns: u64,
    ) -> Option<DeviceEvent> {
        self.state[i].vec = v;
        if kind == StreamKind::ImuGyro {
            let fresh_vec = |id: Option<StreamId>| {
                let j = usize::from(id?.0);
                let (sp, st) = (self.spec.streams.get(j)?, self.state.get(j)?);
                staleness(sp, st, now_ns).is_none().then_some(st.vec)
            };
            fresh_vec(self.imu_accel).map(|accel| {
                DeviceEvent::Imu(ImuSample {
                    accel_m_s2: accel,
                    gyro_rad_s: v,
                    mag_ut: fresh_vec(self.imu_mag),
                    t_ns: now_ns,
                })
            })
        } else {
            None
        }
    }

    /// An F/T half with sample counter `c` and vector `v`: the force half waits (it is marked
    /// good here), the torque half with the same counter completes the wrench. `Ok(None)` is
    /// a frame that delivers nothing and is not marked good by the caller.
    fn ft_part(
        &mut self,
        i: usize,
        kind: StreamKind,
        c: u64,
        v: [f64; 3],
        now_ns: u64,
    ) -> Result<Option<DeviceEvent>, FaultKind> {
        if kind == StreamKind::FtForce {
            let had = self.ft_pending.replace(PendingForce {
                counter: c,
                force_n: v,
            });
            self.ft_seen_force = true;
            // The new force half is good and pending: the stream is fresh.
            self.mark_good(i, now_ns);
            return match had {
                Some(_) => Err(FaultKind::Incomplete),
                None => Ok(None),
            };
        }
        match self.ft_pending.take() {
            Some(p) if p.counter == c => Ok(Some(DeviceEvent::Wrench(WrenchSample {
                force_n: p.force_n,
                torque_nm: v,
                sample: c as u8,
                t_ns: now_ns,
            }))),
            Some(_) => Err(FaultKind::Incomplete),
            None if self.ft_seen_force => Err(FaultKind::Incomplete),
            None => Ok(None),
        }
    }

    fn mark_good(&mut self, i: usize, now_ns: u64) {
        if let Some(st) = self.state.get_mut(i) {
            st.last_good_ns = Some(now_ns);
            st.counts.ok = st.counts.ok.saturating_add(1);
        }
    }

    // -----------------------------------------------------------------------------------------
    // Transmit
    // -----------------------------------------------------------------------------------------

    /// Every ID the gateway may send (drive commands, drive controls, its heartbeat), sorted.
    pub fn tx_allowlist(&self) -> &[CanId] {
        &self.allowlist
    }

    /// The allowed IDs that vary in some bits, as (ID, mask): see
    /// [`DriveCodec::tx_masked`](super::profile::DriveCodec::tx_masked).
    pub fn tx_masked(&self) -> Vec<(CanId, u32)> {
        self.spec
            .drives
            .iter()
            .filter_map(|d| match d {
                DriveTx::Profile(p) => Some(p.codec.tx_masked()),
                DriveTx::Dbc(_) => None,
            })
            .flatten()
            .collect()
    }

    /// The bus (index into `cfg.buses`) of a joint's drive.
    pub fn drive_bus(&self, joint: usize) -> Option<usize> {
        self.spec.drives.get(joint).map(DriveTx::bus)
    }

    /// The bus of the gateway heartbeat, if configured.
    pub fn heartbeat_bus(&self) -> Option<usize> {
        self.spec.heartbeat.as_ref().map(|h| h.bus)
    }

    /// How often to send the gateway heartbeat, ns: the config's `period_ms`, else the
    /// message's DBC cycle time; `None` when neither is set or no heartbeat is configured.
    pub fn heartbeat_period_ns(&self) -> Option<u64> {
        self.spec.heartbeat.as_ref().and_then(|h| h.period_ns)
    }

    /// The MIT-style motion command of joint `joint` (index into `cfg.joints`): position (rad),
    /// velocity (rad/s), gains kp (N·m/rad) and kd (N·m·s/rad), feed-forward torque (N·m).
    ///
    /// A value that is not finite or lies outside its signal's DBC range is **refused**
    /// ([`DeviceError::NotFinite`], [`DeviceError::CommandOutOfRange`]), never clamped: a
    /// silently different command would hide a controller fault, and limiting commands to the
    /// joint's limits is the safety supervisor's job. A refused command means the caller must
    /// send a stop instead.
    pub fn drive_command(
        &mut self,
        joint: usize,
        pos_rad: f64,
        vel_rad_s: f64,
        kp: f64,
        kd: f64,
        torque_nm: f64,
    ) -> Result<Frame, DeviceError> {
        let d = self
            .spec
            .drives
            .get(joint)
            .and_then(DriveTx::dbc)
            .ok_or(DeviceError::NoSuchJoint(joint))?;
        let values = [pos_rad, vel_rad_s, kp, kd, torque_nm];
        let mut set = [(0usize, 0.0f64); 5];
        for k in 0..5 {
            let (field, value, idx) = (DRIVE_COMMAND_FIELDS[k], values[k], d.cmd_sig[k]);
            if !value.is_finite() {
                return Err(DeviceError::NotFinite { field, value });
            }
            if let Some((min, max)) = command_range(&d.cmd, idx)
                && !(value >= min && value <= max)
            {
                return Err(DeviceError::CommandOutOfRange {
                    joint,
                    field,
                    value,
                    min,
                    max,
                });
            }
            set[k] = (idx, value);
        }
        Ok(encode_with(&d.cmd, &mut self.scratch, &set)?.to_frame()?)
    }

    /// The range [min, max] that field `field` (an index into `DRIVE_COMMAND_FIELDS`) of
    /// joint `joint`'s motion command accepts: its DBC signal's range, else what its bits
    /// carry. `None` when there is no such joint or field. [`DeviceLayer::drive_command`]
    /// refuses a value outside it, so `check` compares the config's constant gains and limits
    /// with it.
    pub fn drive_command_range(&self, joint: usize, field: usize) -> Option<(f64, f64)> {
        match self.spec.drives.get(joint)? {
            DriveTx::Dbc(d) => command_range(&d.cmd, *d.cmd_sig.get(field)?),
            DriveTx::Profile(p) => {
                let r = p.codec.ranges();
                [r.position_rad, r.velocity_rad_s, r.kp, r.kd, r.torque_nm]
                    .get(field)
                    .copied()
            }
        }
    }

    /// The control frame of joint `joint`: enable, disable or clear a fault. Its counter (when
    /// the role names one) starts at 0 and advances by one per frame built.
    pub fn drive_control(&mut self, joint: usize, ctrl: DriveCtrl) -> Result<Frame, DeviceError> {
        let d = self
            .spec
            .drives
            .get(joint)
            .and_then(DriveTx::dbc)
            .ok_or(DeviceError::NoSuchJoint(joint))?;
        let k = match ctrl {
            DriveCtrl::Enable => 0,
            DriveCtrl::Disable => 1,
            DriveCtrl::ClearFault => 2,
        };
        let mut set = [(d.ctrl_cmd, d.ctrl_values[k] as f64), (usize::MAX, 0.0)];
        let next = self.ctrl_counter.get(joint).copied().unwrap_or(0);
        if let Some(c) = d.ctrl_counter {
            set[1] = (c.index, (next & c.mask()) as f64);
        }
        let frame = encode_with(&d.ctrl, &mut self.scratch, &set)?.to_frame()?;
        if let (Some(c), Some(slot)) = (d.ctrl_counter, self.ctrl_counter.get_mut(joint)) {
            *slot = next.wrapping_add(1) & c.mask();
        }
        Ok(frame)
    }

    /// The frames of joint `joint`'s motion command, for either kind of drive. A term that is
    /// not finite or lies outside what the drive's command carries (its DBC signal's range,
    /// or the profile's [`CommandRanges`](super::profile::CommandRanges)) is refused, as
    /// [`DeviceLayer::drive_command`] says; `cangate check` compares the config with them.
    pub fn drive_motion(&mut self, joint: usize, m: &Motion) -> Result<FrameBuf, DeviceError> {
        let mut buf = FrameBuf::new();
        match self.spec.drives.get_mut(joint) {
            Some(DriveTx::Profile(p)) => {
                // Refused, never clamped, as for a DBC drive.
                let r = p.codec.ranges();
                let terms = [
                    (m.q_rad, r.position_rad),
                    (m.qd_rad_s, r.velocity_rad_s),
                    (m.kp, r.kp),
                    (m.kd, r.kd),
                    (m.tau_nm, r.torque_nm),
                ];
                for (k, (value, (min, max))) in terms.into_iter().enumerate() {
                    let field = DRIVE_COMMAND_FIELDS[k];
                    if !value.is_finite() {
                        return Err(DeviceError::NotFinite { field, value });
                    }
                    if !(value >= min && value <= max) {
                        return Err(DeviceError::CommandOutOfRange {
                            joint,
                            field,
                            value,
                            min,
                            max,
                        });
                    }
                }
                p.codec
                    .command(m, &mut |f| buf.push(f))
                    .map_err(|source| DeviceError::ProfileCommand { joint, source })?
            }
            Some(DriveTx::Dbc(_)) => {
                buf.push(self.drive_command(joint, m.q_rad, m.qd_rad_s, m.kp, m.kd, m.tau_nm)?)
            }
            None => return Err(DeviceError::NoSuchJoint(joint)),
        }
        Ok(buf)
    }

    /// The frames of a control request (enable, disable, clear a fault) to joint `joint`'s
    /// drive, for either kind of drive.
    pub fn drive_request(
        &mut self,
        joint: usize,
        ctrl: DriveCtrl,
    ) -> Result<FrameBuf, DeviceError> {
        let mut buf = FrameBuf::new();
        match self.spec.drives.get_mut(joint) {
            Some(DriveTx::Profile(p)) => p.codec.control(ctrl, &mut |f| buf.push(f)),
            Some(DriveTx::Dbc(_)) => buf.push(self.drive_control(joint, ctrl)?),
            None => return Err(DeviceError::NoSuchJoint(joint)),
        }
        Ok(buf)
    }

    /// The frames that make joint `joint`'s present position its drive's zero (a profile's
    /// set-zero sequence); a DBC drive has no such message.
    pub fn drive_set_zero(&mut self, joint: usize) -> Result<FrameBuf, DeviceError> {
        let mut buf = FrameBuf::new();
        match self.spec.drives.get_mut(joint) {
            Some(DriveTx::Profile(p)) => p.codec.set_zero(&mut |f| buf.push(f)),
            Some(DriveTx::Dbc(_)) => return Err(DeviceError::NoSetZero(joint)),
            None => return Err(DeviceError::NoSuchJoint(joint)),
        }
        Ok(buf)
    }

    /// The last fault joint `joint`'s profile drive reported, with the vendor's code and name.
    pub fn drive_vendor_fault(&self, joint: usize) -> Option<VendorFault> {
        match self.spec.drives.get(joint)? {
            DriveTx::Profile(p) => p.last_fault,
            DriveTx::Dbc(_) => None,
        }
    }

    /// Whether joint `joint`'s drive is a profile drive.
    pub fn is_profile(&self, joint: usize) -> bool {
        matches!(self.spec.drives.get(joint), Some(DriveTx::Profile(_)))
    }

    /// The start-up configuration frames still unanswered of joint `joint`'s profile drive
    /// (nothing for a DBC drive), and where its configuration stands.
    pub fn drive_configure(&mut self, joint: usize) -> (FrameBuf, Setup) {
        let mut buf = FrameBuf::new();
        match self.spec.drives.get_mut(joint) {
            Some(DriveTx::Profile(p)) => {
                let setup = p.codec.setup();
                if setup == Setup::Pending {
                    p.codec.configure(&mut |f| buf.push(f));
                }
                (buf, setup)
            }
            _ => (buf, Setup::Done),
        }
    }

    /// Where joint `joint`'s profile drive's start-up configuration stands (`Done` for a DBC
    /// drive).
    pub fn drive_setup(&self, joint: usize) -> Setup {
        match self.spec.drives.get(joint) {
            Some(DriveTx::Profile(p)) => p.codec.setup(),
            _ => Setup::Done,
        }
    }

    /// A status request for joint `joint`'s drive, when its profile needs one (drives that
    /// answer only when asked).
    pub fn drive_poll(&mut self, joint: usize) -> FrameBuf {
        let mut buf = FrameBuf::new();
        if let Some(DriveTx::Profile(p)) = self.spec.drives.get_mut(joint) {
            p.codec.poll(&mut |f| buf.push(f));
        }
        buf
    }

    /// What joint `joint`'s profile drive is (`damiao DM4310 id 0x01`), its watchdog and its
    /// traffic per cycle; `None` for a DBC drive.
    pub fn drive_profile(&self, joint: usize) -> Option<(String, Watchdog, Traffic)> {
        match self.spec.drives.get(joint)? {
            DriveTx::Profile(p) => {
                Some((p.codec.describe(), p.codec.watchdog(), p.codec.traffic()))
            }
            DriveTx::Dbc(_) => None,
        }
    }

    /// The gateway's heartbeat frame with NMT state `state`; its counter starts at 0 and
    /// advances by one per frame built. [`DeviceError::NoHeartbeat`] when the config has none.
    pub fn gateway_heartbeat(&mut self, state: NmtState) -> Result<Frame, DeviceError> {
        let h = self
            .spec
            .heartbeat
            .as_ref()
            .ok_or(DeviceError::NoHeartbeat)?;
        let c = self.hb_counter & h.counter.mask();
        let set = [
            (h.state, f64::from(state.raw())),
            (h.counter.index, c as f64),
        ];
        let frame = encode_with(&h.msg, &mut self.scratch, &set)?.to_frame()?;
        self.hb_counter = c.wrapping_add(1) & h.counter.mask();
        Ok(frame)
    }
}

/// An e-stop sample: the two channels, when there are two, must disagree.
fn estop(
    d: &Decoded,
    pressed: usize,
    pressed_inv: Option<usize>,
    t_ns: u64,
) -> Result<DeviceEvent, FaultKind> {
    let raw = |s: usize| d.get(s).map_or(0, |v| v.raw);
    let p = raw(pressed) != 0;
    if let Some(inv) = pressed_inv
        && (raw(inv) != 0) == p
    {
        return Err(FaultKind::EStopChannelsDisagree);
    }
    Ok(DeviceEvent::EStop(EStop { pressed: p, t_ns }))
}

/// A drive status sample: the state must be a known value, an unknown fault code is kept as
/// `Unknown`.
fn drive_status(
    d: &Decoded,
    role: &Role,
    joint: usize,
    t_ns: u64,
) -> Result<Option<DeviceEvent>, FaultKind> {
    let Role::DriveStatus {
        state,
        fault,
        position,
        velocity,
        current,
        temperature,
        states,
        faults,
    } = role
    else {
        return Ok(None);
    };
    let f = |s: usize| d.get(s).map_or(0.0, |v| v.value.as_f64());
    let raw = |s: usize| d.get(s).map_or(0, |v| v.raw);
    let sraw = raw(*state);
    let Some(&(_, st_v)) = states.iter().find(|(r, _)| *r == sraw) else {
        return Err(FaultKind::InvalidValue { signal: *state });
    };
    let fraw = raw(*fault);
    let fault_v = faults.iter().find(|(r, _)| *r == fraw).map_or(
        DriveFaultCode::Unknown(u32::try_from(fraw).unwrap_or(u32::MAX)),
        |x| x.1,
    );
    Ok(Some(DeviceEvent::DriveStatus(DriveStatus {
        joint,
        state: st_v,
        fault: fault_v,
        position_rad: f(*position),
        velocity_rad_s: f(*velocity),
        current_a: Some(f(*current)),
        torque_nm: None,
        temperature_c: temperature.map(f),
        vendor_fault: None,
        t_ns,
    })))
}

pub(crate) fn info(s: &StreamSpec) -> StreamInfo<'_> {
    StreamInfo {
        kind: s.kind,
        key: &s.key,
        bus: s.bus,
        id: s.msg.id,
        message: &s.msg.name,
        bound_ns: s.bound_ns,
        alive: s.alive.map(|a| (a.index, a.bits)),
        crc: s.crc.map(|c| (c.index, c.byte)),
    }
}

fn staleness(spec: &StreamSpec, st: &StreamState, now_ns: u64) -> Option<Staleness> {
    match st.last_good_ns {
        None => Some(Staleness::NeverReceived),
        Some(t) => {
            let age_ns = now_ns.saturating_sub(t);
            (age_ns > spec.bound_ns).then_some(Staleness::Stale { age_ns })
        }
    }
}

/// The fields of a drive's motion command, in [`DeviceLayer::drive_command`]'s order.
pub const DRIVE_COMMAND_FIELDS: [&str; 5] = ["position", "velocity", "kp", "kd", "torque"];

/// The physical range signal `idx` of `msg` accepts: its DBC [min|max] where given, else what
/// its bits carry.
fn command_range(msg: &crate::dbc::Message, idx: usize) -> Option<(f64, f64)> {
    let s = msg.signals().get(idx)?;
    let (lo, hi) = super::resolve::bit_range(s);
    Some((s.min.unwrap_or(lo), s.max.unwrap_or(hi)))
}
