//! State estimation: device events into joint state, measured torques, drive states and the
//! person's distance, and, once a tick, the safety supervisor's [`TickInput`] (the momentum
//! observer's external torque, the tool speed, every stream's age).

use crate::control::{JointState, Reference};
use crate::devices::{
    DeviceEvent, DeviceFault, DeviceLayer, DriveState, DriveStatus, FaultKind, Staleness, StreamId,
};
use crate::fusion::encoder::JointEncoder;
use crate::fusion::momentum::MomentumObserver;
use crate::joints::MAX_JOINTS;
use crate::model::RobotModel;
use crate::safety::{
    DriveReport, E2eKind, HumanInput, MAX_STREAMS, SafetyInput, StreamClass, StreamStatus,
    TickInput,
};

use super::metrics::Metrics;

/// The external-torque estimate starts this long after every drive is enabled, ns.
const TORQUE_SETTLE_NS: u64 = 100_000_000;
/// The longest interval between ticks the momentum observer integrates over, s.
const MOMENTUM_MAX_DT_S: f64 = 0.05;
/// Bandwidth of the external-torque (momentum) observer, 1/s.
pub(super) const MOMENTUM_GAIN_1_S: f64 = 30.0;

/// What the gateway knows of the robot.
pub(super) struct Estimate {
    pub n: usize,
    /// Per joint; `None` when the joint's drive reports its position (a profile drive).
    pub enc: Vec<Option<JointEncoder>>,
    /// Per joint: the receive time of the last encoder sample, ns.
    pub enc_t_ns: [u64; MAX_JOINTS],
    pub have_q: [bool; MAX_JOINTS],
    pub q: [f64; MAX_JOINTS],
    pub qd: [f64; MAX_JOINTS],
    /// The receive time of the newest joint sample, ns.
    pub t_sample_ns: u64,
    pub tau_meas: [f64; MAX_JOINTS],
    pub have_tau: [bool; MAX_JOINTS],
    pub human: Option<HumanInput>,
    pub drive: [DriveState; MAX_JOINTS],
    /// Per joint: what its drive reported last.
    pub drive_motion: [Option<DriveReport>; MAX_JOINTS],
    pub momentum: MomentumObserver,
    pub powered_since_ns: Option<u64>,
    pub jac: nalgebra::Matrix6xX<f64>,
    /// The safety streams (the supervisor's order), with their kinds.
    pub streams: Vec<(StreamId, StreamClass)>,
    /// Per safety stream: stale at the last tick.
    pub was_stale: [bool; MAX_STREAMS],
    /// When the last tick ran, ns (the momentum observer integrates over the real interval).
    pub last_tick_ns: Option<u64>,
    /// The F/T sensor's last force, sensor frame, N (stand-in until the F/T compensation lands).
    pub ft_force_n: Option<[f64; 3]>,
    /// The tool's orientation at the last tick (stand-in until the F/T compensation lands).
    pub tool_rotation: nalgebra::UnitQuaternion<f64>,
}

/// The torque the drives apply, for the momentum observer: the torque command, plus the
/// drives' own impedance on the reference sent with it.
pub(super) struct Applied<'a> {
    pub tau_cmd: &'a [f64; MAX_JOINTS],
    pub reference: &'a Reference,
    pub drive_kp: &'a [f64; MAX_JOINTS],
    pub drive_kd: &'a [f64; MAX_JOINTS],
}

impl Estimate {
    pub fn new(enc: Vec<Option<JointEncoder>>, streams: Vec<(StreamId, StreamClass)>) -> Self {
        let n = enc.len();
        Estimate {
            n,
            enc,
            enc_t_ns: [0; MAX_JOINTS],
            have_q: [false; MAX_JOINTS],
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            t_sample_ns: 0,
            tau_meas: [0.0; MAX_JOINTS],
            have_tau: [false; MAX_JOINTS],
            human: None,
            drive: [DriveState::Disabled; MAX_JOINTS],
            drive_motion: [None; MAX_JOINTS],
            momentum: MomentumObserver::new(n, MOMENTUM_GAIN_1_S),
            powered_since_ns: None,
            jac: nalgebra::Matrix6xX::zeros(n),
            streams,
            was_stale: [false; MAX_STREAMS],
            last_tick_ns: None,
            ft_force_n: None,
            tool_rotation: nalgebra::UnitQuaternion::identity(),
        }
    }

    /// Whether every drive reports Enabled.
    pub fn all_enabled(&self) -> bool {
        self.drive[..self.n]
            .iter()
            .all(|d| *d == DriveState::Enabled)
    }

    /// The joint state for the controllers (no wrench).
    pub fn joint_state(&self) -> JointState {
        let mut s = JointState {
            n: self.n,
            q: [0.0; MAX_JOINTS],
            qd: [0.0; MAX_JOINTS],
            wrench: None,
        };
        s.q[..self.n].copy_from_slice(&self.q[..self.n]);
        s.qd[..self.n].copy_from_slice(&self.qd[..self.n]);
        s
    }

    // stand-in until the F/T compensation lands
    /// The wrench the environment applies to the tool, at the tool point, base frame (`None`
    /// before the sensor reported): here the raw force turned to the base frame with the tool's
    /// orientation, no tare, no tool gravity, no moment.
    pub fn tool_wrench_base(&self) -> Option<crate::fusion::wrench::Wrench> {
        let f = self.ft_force_n?;
        Some(crate::fusion::wrench::Wrench {
            force_n: self.tool_rotation * nalgebra::Vector3::new(f[0], f[1], f[2]),
            torque_nm: nalgebra::Vector3::zeros(),
        })
    }

    /// Turns a device event received at `t_rx` into state and supervisor inputs: one, and a
    /// second for a drive status that is also its joint's position (a joint with no encoder,
    /// whose profile drive reports it).
    pub fn on_device_event(
        &mut self,
        ev: &DeviceEvent,
        t_rx: u64,
        period_s: f64,
        metrics: &mut Metrics,
    ) -> (Option<SafetyInput>, Option<SafetyInput>) {
        let joint = match *ev {
            DeviceEvent::DriveStatus(d) => self.drive_position(&d, t_rx),
            _ => None,
        };
        (self.device_input(ev, t_rx, period_s, metrics), joint)
    }

    /// The joint sample of a drive status, when the joint has no encoder: the drive's position
    /// and velocity are the joint's.
    fn drive_position(&mut self, d: &DriveStatus, t_rx: u64) -> Option<SafetyInput> {
        let j = d.joint;
        if !matches!(self.enc.get(j), Some(None)) {
            return None;
        }
        if !(d.position_rad.is_finite() && d.velocity_rad_s.is_finite()) {
            return None;
        }
        self.q[j] = d.position_rad;
        self.qd[j] = d.velocity_rad_s;
        self.have_q[j] = true;
        self.enc_t_ns[j] = t_rx;
        self.t_sample_ns = self.t_sample_ns.max(t_rx);
        Some(SafetyInput::Joint {
            joint: j,
            q_rad: d.position_rad,
            qd_rad_s: d.velocity_rad_s,
            t_rx_ns: t_rx,
        })
    }

    fn device_input(
        &mut self,
        ev: &DeviceEvent,
        t_rx: u64,
        period_s: f64,
        metrics: &mut Metrics,
    ) -> Option<SafetyInput> {
        match *ev {
            DeviceEvent::Encoder(s) => self.encoder(s.joint, s.counts, t_rx, period_s),
            DeviceEvent::JointTorque(s) => {
                if s.joint < self.n {
                    self.tau_meas[s.joint] = s.torque_nm;
                    self.have_tau[s.joint] = true;
                }
                Some(SafetyInput::JointTorque {
                    joint: s.joint,
                    tau_nm: s.torque_nm,
                    t_rx_ns: t_rx,
                })
            }
            DeviceEvent::Wrench(w) => Some({
                self.ft_force_n = Some(w.force_n);
                SafetyInput::Wrench {
                    force_n: w.force_n,
                    t_rx_ns: t_rx,
                }
            }),
            DeviceEvent::EStop(e) => Some(SafetyInput::EStop {
                pressed: e.pressed,
                t_rx_ns: t_rx,
            }),
            DeviceEvent::DriveStatus(d) => {
                if d.joint < self.n {
                    self.drive[d.joint] = d.state;
                    self.drive_motion[d.joint] = Some(DriveReport {
                        q_rad: d.position_rad,
                        qd_rad_s: d.velocity_rad_s,
                    });
                }
                let fault_code = (d.state == DriveState::Fault).then_some(d.fault.number());
                Some(SafetyInput::DriveStatus {
                    joint: d.joint,
                    fault_code,
                    t_rx_ns: t_rx,
                })
            }
            DeviceEvent::Distance(d) => {
                self.human = d.valid.then_some(HumanInput {
                    distance_m: d.distance_m,
                    speed_m_s: d.approach_speed_m_s.map(|v| v.max(0.0)),
                    robot_speed_toward_m_s: None,
                });
                None
            }
            DeviceEvent::Imu(_) | DeviceEvent::Heartbeat(_) => None,
            DeviceEvent::Fault(f) => {
                metrics.device_faults += 1;
                Some(device_fault(f, t_rx))
            }
        }
    }

    fn encoder(&mut self, j: usize, counts: u32, t_rx: u64, period_s: f64) -> Option<SafetyInput> {
        let enc = self.enc.get_mut(j)?.as_mut()?;
        // Sample intervals from the bus receive timestamps, not from when this thread got to
        // the frame: frames handled in a batch would look microseconds apart and spike the
        // velocity estimate.
        let dt = if self.have_q[j] {
            (t_rx.saturating_sub(self.enc_t_ns[j])) as f64 * 1e-9
        } else {
            period_s
        };
        let st = enc.update(counts, dt.max(1e-6)).ok()?;
        self.q[j] = st.q_rad;
        self.qd[j] = st.qd_rad_s;
        self.have_q[j] = true;
        self.enc_t_ns[j] = t_rx;
        self.t_sample_ns = self.t_sample_ns.max(t_rx);
        Some(SafetyInput::Joint {
            joint: j,
            q_rad: st.q_rad,
            qd_rad_s: st.qd_rad_s,
            t_rx_ns: t_rx,
        })
    }

    /// The supervisor's view of this tick at `now_ns`, which runs `late_ns` past the first
    /// deadline it missed (0: on time; stream ages are judged at that deadline).
    #[allow(clippy::too_many_arguments)]
    pub fn tick_input(
        &mut self,
        now_ns: u64,
        late_ns: u64,
        model: &dyn RobotModel,
        applied: &Applied<'_>,
        dev: &DeviceLayer,
        period_s: f64,
        metrics: &mut Metrics,
    ) -> TickInput {
        let n = self.n;
        let mut t = TickInput::at_rest(&self.q[..n]);
        t.qd_rad_s[..n].copy_from_slice(&self.qd[..n]);
        // The observer integrates over the time since the last tick: after a stall of the
        // loop that is several periods, during which the drives held the last command.
        let dt_s = self
            .last_tick_ns
            .map_or(period_s, |t0| now_ns.saturating_sub(t0) as f64 * 1e-9);
        self.last_tick_ns = Some(now_ns);
        self.external_torque(&mut t, now_ns, model, applied, dt_s);
        t.qd_cmd_rad_s[..n].copy_from_slice(&applied.reference.qd[..n]);
        t.drive[..n].copy_from_slice(&self.drive_motion[..n]);
        t.t_sample_ns = self.t_sample_ns;
        if model.jacobian(&self.q[..n], &mut self.jac).is_ok() {
            // The tool's linear velocity: the Jacobian's top three rows times q̇ (book ch. 4),
            // summed here so the tick allocates nothing.
            let mut v = [0.0f64; 3];
            for (r, vr) in v.iter_mut().enumerate() {
                *vr = (0..n).map(|j| self.jac[(r, j)] * self.qd[j]).sum();
            }
            t.tool_speed_m_s = Some((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt());
        }
        if let Ok(p) = model.forward_kinematics(&self.q[..n]) {
            self.tool_rotation = p.rotation;
        }
        t.human = self.human;
        t.late_ns = late_ns;
        self.stream_ages(&mut t, now_ns.saturating_sub(late_ns), dev, metrics);
        t
    }

    /// The momentum observer's external torque, while every drive carries its joint.
    fn external_torque(
        &mut self,
        t: &mut TickInput,
        now_ns: u64,
        model: &dyn RobotModel,
        a: &Applied<'_>,
        dt_s: f64,
    ) {
        let n = self.n;
        // The estimate means something only while every drive carries its joint: with a drive
        // off, its brake (not the drive) holds the link. Torque samples lag (they come at
        // their own rate), so the estimate starts a settling time after the drives took the
        // load.
        if !self.all_enabled() {
            self.powered_since_ns = None;
        } else if self.powered_since_ns.is_none() {
            self.powered_since_ns = Some(now_ns);
        }
        let settled = self
            .powered_since_ns
            .is_some_and(|t| now_ns.saturating_sub(t) >= TORQUE_SETTLE_NS);
        // A gap longer than the observer can bridge (the drives' watchdog would have acted):
        // start over rather than integrate a guess.
        if !(settled && self.have_tau[..n].iter().all(|&h| h)) || dt_s > MOMENTUM_MAX_DT_S {
            self.momentum.reset();
            return;
        }
        t.tau_measured_nm = Some(self.tau_meas);
        // The observer integrates the torque the drives apply: in torque mode, what was
        // commanded last (the joint torque sensors come too slowly to integrate between
        // samples while the torque swings). With `drive_kp`/`drive_kd` the drive adds its own
        // impedance to that torque, on the reference sent with it.
        let (q, qd) = (self.q, self.qd);
        let mut tau = *a.tau_cmd;
        for j in 0..n {
            let (kp, kd, qd_ref) = impedance(a.drive_kp, a.drive_kd, a.reference, j);
            if kp > 0.0 || kd > 0.0 {
                tau[j] += kp * (a.reference.q[j] - q[j]) + kd * (qd_ref - qd[j]);
            }
        }
        if let Some(r) = self
            .momentum
            .update(model, &q[..n], &qd[..n], &tau[..n], dt_s)
        {
            let mut ext = [0.0; MAX_JOINTS];
            ext[..n].copy_from_slice(r);
            t.tau_ext_nm = Some(ext);
        }
    }

    /// Every safety stream's last receive time and freshness bound at `now_ns` (the deadline
    /// the tick was due); counts streams that went stale since the last tick.
    fn stream_ages(&mut self, t: &mut TickInput, now_ns: u64, dev: &DeviceLayer, m: &mut Metrics) {
        let mut k = 0;
        for &(id, kind) in &self.streams {
            let max_age_ns = dev.freshness_bound_ns(id).unwrap_or(u64::MAX);
            let last_rx_ns = match dev.staleness(id, now_ns) {
                None => Some(now_ns),
                Some(Staleness::Stale { age_ns }) => Some(now_ns.saturating_sub(age_ns)),
                Some(Staleness::NeverReceived) => None,
            };
            let stale = last_rx_ns.is_some_and(|t| t != now_ns);
            if let Some(was) = self.was_stale.get_mut(k) {
                if stale && !*was {
                    m.stale_events += 1;
                }
                *was = stale;
            }
            if let Some(s) = t.streams.get_mut(k) {
                *s = StreamStatus {
                    kind,
                    last_rx_ns,
                    max_age_ns,
                };
                k += 1;
            }
        }
        t.n_streams = k;
    }
}

/// Joint `j`'s drive impedance as sent: kp, kd and the velocity reference. Torque mode
/// (0, 0, 0) unless `controller.drive_kp_nm_rad`/`drive_kd_nm_s_rad` are set: then the drive adds its own
/// kp (q_ref − q) + kd (q̇_ref − q̇) to the feed-forward torque (the supervisor's torque limit
/// applies to the feed-forward part it sees).
pub(super) fn impedance(
    drive_kp: &[f64; MAX_JOINTS],
    drive_kd: &[f64; MAX_JOINTS],
    reference: &Reference,
    j: usize,
) -> (f64, f64, f64) {
    let (kp, kd) = (drive_kp[j], drive_kd[j]);
    let qd_ref = if kd > 0.0 { reference.qd[j] } else { 0.0 };
    (kp, kd, qd_ref)
}

/// A fault the device layer found, as the supervisor's input: a refused value is a value
/// fault of its own class (`non_finite`, `out_of_range`), the rest E2E failures.
fn device_fault(f: DeviceFault, t_rx: u64) -> SafetyInput {
    let stream = u8::try_from(f.stream.0).unwrap_or(u8::MAX);
    let e2e = |kind| SafetyInput::E2eFault {
        stream,
        kind,
        t_rx_ns: t_rx,
    };
    let bad_value = |signal: usize| SafetyInput::BadValue {
        stream,
        signal: u16::try_from(signal).unwrap_or(u16::MAX),
        value: f.value.unwrap_or(f64::NAN),
        t_rx_ns: t_rx,
    };
    match f.kind {
        // The device layer's docs: channels that disagree count as pressed.
        FaultKind::EStopChannelsDisagree => SafetyInput::EStop {
            pressed: true,
            t_rx_ns: t_rx,
        },
        FaultKind::Corrupted => e2e(E2eKind::Crc),
        FaultKind::Repeated | FaultKind::Skipped | FaultKind::Reordered => e2e(E2eKind::Counter),
        FaultKind::WrongLength { .. } => e2e(E2eKind::Length),
        FaultKind::Incomplete => e2e(E2eKind::Assembly),
        FaultKind::OutOfRange { signal } | FaultKind::InvalidValue { signal } => bad_value(signal),
    }
}
