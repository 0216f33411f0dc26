//! The supervisor state machine: fault detection, stop reactions (IEC 60204-1 categories),
//! the latch and reset, the command gate and the bounded stop log.
//!
//! Transitions (a new stop, or an escalation to a more severe reaction, writes a
//! [`StopRecord`]; a condition that stays true does not write again):
//!
//! ```text
//! Running ──cat 0──► Stopped{0}                      (Action::Disable)
//! Running ──cat 1/2─► Stopping{c}                    (Action::Ramp)
//! Stopping{c} ──ramp done, standstill──► c=1: Stopped{1} · c=2: Holding (Action::Hold)
//! Stopping{c} ──not at standstill after stop_ramp_ms──► Stopped{0}      (stop_timeout)
//! Stopping{c} ──ramp done, data stale/implausible──► c=1: Stopped{1} · c=2: Stopped{0}
//! Holding ──|q − q_hold| > standstill_position_rad, or data stale/implausible──► Stopped{0}
//!                                                                       (standstill_lost)
//! Stopped/Holding ──reset() with no active fault──► ResetPending (same action as before)
//! ResetPending ──healthy_interval_ms with no fault──► Running
//! ResetPending ──any fault──► back to the latched state (and escalate if more severe)
//! ```

// Index loops over the fixed joint arrays read like the formulas.
#![allow(clippy::needless_range_loop)]

use crate::joints::{JointCommand, MAX_JOINTS};

use super::config::{SafetyError, SafetyParams, SsmParams, validate_limits, validate_times};
use super::limits::JointLimits;
use super::ssm::protective_separation;
use super::{
    Action, Cause, FaultClass, FaultDetail, MAX_BUSES, MAX_STREAMS, STOP_LOG_LEN, SafetyInput,
    Snapshot, StopCategory, StopRecord, StreamKind, SupervisorState, TickInput,
};

/// Why a [`Supervisor::reset`] did nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ResetRefused {
    /// Nothing to reset: the supervisor is running.
    #[error("not stopped")]
    NotStopped,
    /// A category 1 or 2 ramp is still in progress.
    #[error("still stopping")]
    StillStopping,
    /// A fault is still active (the first one found).
    #[error("fault still active: {}", .0.name())]
    FaultActive(FaultClass),
}

/// What a command passed to [`Supervisor::gate`] is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandKind {
    /// Normal motion: passes only while running.
    Motion,
    /// Tracking the [`Action::Ramp`] or [`Action::Hold`] reference: passes only while
    /// stopping or holding.
    StopTracking,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Latched {
    Stopped(StopCategory),
    Holding,
}

const EMPTY_SNAPSHOT: Snapshot = Snapshot {
    n: 0,
    q_rad: [0.0; MAX_JOINTS],
    qd_rad_s: [0.0; MAX_JOINTS],
    tool_speed_m_s: None,
    separation_m: None,
};

const EMPTY_RECORD: StopRecord = StopRecord {
    t_ns: 0,
    cause: Cause {
        class: FaultClass::EStop,
        detail: FaultDetail::None,
    },
    category: StopCategory::Cat0,
    latency_ns: 0,
    snapshot: EMPTY_SNAPSHOT,
};

fn ms_to_ns(ms: f64) -> u64 {
    // Validated: finite, > 0, ≤ 1 h, so the cast is exact enough and in range.
    (ms * 1e6).round() as u64
}

/// The safety supervisor. Build once with [`Supervisor::new`]; then call
/// [`Supervisor::on_frame_event`] per received frame and [`Supervisor::on_tick`] per control
/// tick. No allocation, locks or panics after construction.
#[derive(Debug, Clone)]
pub struct Supervisor {
    n: usize,
    hard: [[f64; 2]; MAX_JOINTS],
    soft: [[f64; 2]; MAX_JOINTS],
    vel: [f64; MAX_JOINTS],
    acc: [f64; MAX_JOINTS],
    tau: [f64; MAX_JOINTS],
    collision_nm: [f64; MAX_JOINTS],
    cat: [StopCategory; FaultClass::COUNT],
    ssm: SsmParams,
    reduced_speed_m_s: f64,
    near_distance_m: f64,
    contact_force_limit_n: f64,
    standstill_velocity: f64,
    standstill_position: f64,
    velocity_tolerance: f64,
    acceleration_tolerance: f64,
    plausible_velocity_factor: f64,
    max_separation_m: f64,
    frozen_cycles: u32,
    frozen_min_speed: f64,
    overrun_count: u32,
    stop_ramp_ns: u64,
    healthy_ns: u64,

    state: SupervisorState,
    latched: Latched,
    stop_t0_ns: u64,
    ramp_q0: [f64; MAX_JOINTS],
    ramp_qd0: [f64; MAX_JOINTS],
    q_hold: [f64; MAX_JOINTS],
    reset_t_ns: u64,
    /// The fault that cancelled the last pending reset.
    reset_cancelled_by: Option<FaultClass>,
    last_fault_ns: Option<u64>,

    estop_pressed: bool,
    bus_fault: [Option<FaultClass>; MAX_BUSES],
    drive_fault: [Option<u32>; MAX_JOINTS],
    frame_mask: u32,
    tick_mask: u32,

    last: Snapshot,
    frozen_q: [f64; MAX_JOINTS],
    frozen_n: [u32; MAX_JOINTS],
    overruns: u32,

    log: [StopRecord; STOP_LOG_LEN],
    log_len: usize,
    log_dropped: u64,
}

impl Supervisor {
    /// A supervisor for `limits.len()` joints. `stop_ramp_ms` bounds category 1/2 ramps (ms);
    /// `healthy_interval_ms` is the fault-free time after a reset before motion resumes (ms).
    /// It starts in `Stopped { Cat0 }` (fail-safe start): motion needs a reset first.
    pub fn new(
        params: &SafetyParams,
        limits: &[JointLimits],
        stop_ramp_ms: f64,
        healthy_interval_ms: f64,
    ) -> Result<Self, SafetyError> {
        params.validate()?;
        validate_limits(limits)?;
        validate_times(limits, stop_ramp_ms, healthy_interval_ms)?;
        let cat = params.categories.resolve()?;
        let n = limits.len();
        if !params.collision_threshold_nm.is_empty() && params.collision_threshold_nm.len() != n {
            return Err(SafetyError::Invalid {
                key: "collision_threshold_nm".into(),
                reason: format!(
                    "{} values for {n} joints",
                    params.collision_threshold_nm.len()
                ),
            });
        }
        let mut s = Self {
            n,
            hard: [[0.0; 2]; MAX_JOINTS],
            soft: [[0.0; 2]; MAX_JOINTS],
            vel: [0.0; MAX_JOINTS],
            acc: [0.0; MAX_JOINTS],
            tau: [0.0; MAX_JOINTS],
            collision_nm: [0.0; MAX_JOINTS],
            cat,
            ssm: params.ssm.clone(),
            reduced_speed_m_s: params.reduced_speed_m_s,
            near_distance_m: params.near_distance_m,
            contact_force_limit_n: params.contact_force_limit_n,
            standstill_velocity: params.standstill_velocity_rad_s,
            standstill_position: params.standstill_position_rad,
            velocity_tolerance: params.velocity_tolerance,
            acceleration_tolerance: params.acceleration_tolerance,
            plausible_velocity_factor: params.plausible_velocity_factor,
            max_separation_m: params.max_separation_m,
            frozen_cycles: params.frozen_cycles,
            frozen_min_speed: params.frozen_min_speed_rad_s,
            overrun_count: params.overrun_count,
            stop_ramp_ns: ms_to_ns(stop_ramp_ms),
            healthy_ns: ms_to_ns(healthy_interval_ms),
            state: SupervisorState::Stopped {
                category: StopCategory::Cat0,
            },
            latched: Latched::Stopped(StopCategory::Cat0),
            stop_t0_ns: 0,
            ramp_q0: [0.0; MAX_JOINTS],
            ramp_qd0: [0.0; MAX_JOINTS],
            q_hold: [0.0; MAX_JOINTS],
            reset_t_ns: 0,
            reset_cancelled_by: None,
            last_fault_ns: None,
            estop_pressed: false,
            bus_fault: [None; MAX_BUSES],
            drive_fault: [None; MAX_JOINTS],
            frame_mask: 0,
            tick_mask: 0,
            last: Snapshot {
                n,
                ..EMPTY_SNAPSHOT
            },
            frozen_q: [f64::NAN; MAX_JOINTS],
            frozen_n: [0; MAX_JOINTS],
            overruns: 0,
            log: [EMPTY_RECORD; STOP_LOG_LEN],
            log_len: 0,
            log_dropped: 0,
        };
        for (i, l) in limits.iter().enumerate() {
            s.hard[i] = l.position_rad;
            s.soft[i] = l.soft_position_rad;
            s.vel[i] = l.velocity_rad_s;
            s.acc[i] = l.acceleration_rad_s2;
            s.tau[i] = l.torque_nm;
            s.collision_nm[i] = params
                .collision_threshold_nm
                .get(i)
                .copied()
                .unwrap_or(0.2 * l.torque_nm);
        }
        Ok(s)
    }

    /// Number of joints.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The current state.
    pub fn state(&self) -> SupervisorState {
        self.state
    }

    /// The stop log, oldest first (at most [`STOP_LOG_LEN`]).
    pub fn stops(&self) -> &[StopRecord] {
        &self.log[..self.log_len]
    }

    /// Stop records dropped because the log was full.
    pub fn stops_dropped(&self) -> u64 {
        self.log_dropped
    }

    /// The configured category of a fault class.
    pub fn category_of(&self, class: FaultClass) -> StopCategory {
        self.cat[class as usize]
    }

    /// Whether a fault of this class is active now (seen at the last tick, by a frame since,
    /// or a standing condition: E-stop pressed, bus-off / error-passive, drive fault).
    pub fn is_active(&self, class: FaultClass) -> bool {
        self.active_mask() & class.bit() != 0
    }

    fn active_mask(&self) -> u32 {
        let mut m = self.tick_mask | self.frame_mask;
        if self.estop_pressed {
            m |= FaultClass::EStop.bit();
        }
        for b in self.bus_fault.iter().flatten() {
            m |= b.bit();
        }
        if self.drive_fault.iter().any(Option::is_some) {
            m |= FaultClass::DriveFault.bit();
        }
        m
    }

    /// The fault that cancelled the last pending reset, if one did.
    pub fn reset_cancelled_by(&self) -> Option<FaultClass> {
        self.reset_cancelled_by
    }

    /// The first fault still active (what a reset would be refused for), if any.
    pub fn active_fault(&self) -> Option<FaultClass> {
        self.first_active()
    }

    fn first_active(&self) -> Option<FaultClass> {
        let m = self.active_mask();
        if m == 0 {
            return None;
        }
        FaultClass::ALL.iter().copied().find(|c| m & c.bit() != 0)
    }

    /// Operator reset. Accepted only when stopped or holding with no active fault; motion
    /// then resumes after `healthy_interval_ms` with no fault. Otherwise nothing changes and
    /// the reason is returned.
    pub fn reset(&mut self, t_ns: u64) -> Result<(), ResetRefused> {
        match self.state {
            SupervisorState::Running => return Err(ResetRefused::NotStopped),
            SupervisorState::Stopping { .. } => return Err(ResetRefused::StillStopping),
            SupervisorState::ResetPending => return Ok(()),
            SupervisorState::Stopped { .. } | SupervisorState::Holding => {}
        }
        if let Some(c) = self.first_active() {
            return Err(ResetRefused::FaultActive(c));
        }
        self.latched = match self.state {
            SupervisorState::Holding => Latched::Holding,
            SupervisorState::Stopped { category } => Latched::Stopped(category),
            _ => Latched::Stopped(StopCategory::Cat0),
        };
        self.state = SupervisorState::ResetPending;
        self.reset_t_ns = t_ns;
        self.reset_cancelled_by = None;
        Ok(())
    }

    /// Clamps a torque command to the joint torque limits (saturation per joint) and passes
    /// it only when its kind is allowed in the current state (motion only while running; stop
    /// tracking only while stopping or holding). `None`: send nothing of it (the runtime
    /// follows the [`Action`] instead). Non-finite entries or a joint count mismatch refuse
    /// the whole command.
    pub fn gate(&self, cmd: &JointCommand, kind: CommandKind) -> Option<JointCommand> {
        let holding = self.is_holding();
        let allowed = match kind {
            CommandKind::Motion => self.state == SupervisorState::Running,
            CommandKind::StopTracking => {
                matches!(self.state, SupervisorState::Stopping { .. }) || holding
            }
        };
        if !allowed || cmd.n != self.n {
            return None;
        }
        let mut out = JointCommand::zeros(self.n);
        for i in 0..self.n {
            let t = cmd.tau_nm[i];
            if !t.is_finite() {
                return None;
            }
            out.tau_nm[i] = t.clamp(-self.tau[i], self.tau[i]);
        }
        Some(out)
    }

    /// A per-frame input, decided now (hard limits act on their frame, not at the next tick).
    pub fn on_frame_event(&mut self, ev: &SafetyInput, t_ns: u64) {
        match *ev {
            SafetyInput::Joint {
                joint,
                q_rad,
                qd_rad_s,
                t_rx_ns,
            } => {
                let lat = t_ns.saturating_sub(t_rx_ns);
                if joint >= self.n {
                    self.bad_index(joint, lat, t_ns, false);
                    return;
                }
                if q_rad.is_finite() {
                    self.last.q_rad[joint] = q_rad;
                }
                if qd_rad_s.is_finite() {
                    self.last.qd_rad_s[joint] = qd_rad_s;
                }
                self.check_joint(joint, q_rad, qd_rad_s, lat, t_ns, false);
                // A category 2 hold is monitored on every frame too, not only per tick.
                if self.is_holding() {
                    let dev = (q_rad - self.q_hold[joint]).abs();
                    if dev.is_nan() || dev > self.standstill_position {
                        let d = FaultDetail::Joint {
                            joint: joint as u8,
                            value: q_rad,
                            limit: self.standstill_position,
                        };
                        self.fault(FaultClass::StandstillLost, d, lat, t_ns, false);
                    }
                }
            }
            SafetyInput::JointTorque {
                joint,
                tau_nm,
                t_rx_ns,
            } => {
                let lat = t_ns.saturating_sub(t_rx_ns);
                if joint >= self.n {
                    self.bad_index(joint, lat, t_ns, false);
                    return;
                }
                self.check_limit(
                    FaultClass::TorqueLimit,
                    joint,
                    tau_nm,
                    self.tau[joint],
                    lat,
                    t_ns,
                    false,
                );
            }
            SafetyInput::Wrench { force_n, t_rx_ns } => {
                let lat = t_ns.saturating_sub(t_rx_ns);
                let f =
                    (force_n[0] * force_n[0] + force_n[1] * force_n[1] + force_n[2] * force_n[2])
                        .sqrt();
                let detail = FaultDetail::Value {
                    value: f,
                    limit: self.contact_force_limit_n,
                };
                if !f.is_finite() {
                    self.fault(FaultClass::NonFinite, detail, lat, t_ns, false);
                } else if f > self.contact_force_limit_n {
                    self.fault(FaultClass::ContactForce, detail, lat, t_ns, false);
                }
            }
            SafetyInput::EStop { pressed, t_rx_ns } => {
                self.estop_pressed = pressed;
                if pressed {
                    let lat = t_ns.saturating_sub(t_rx_ns);
                    self.fault(FaultClass::EStop, FaultDetail::None, lat, t_ns, false);
                }
            }
            SafetyInput::DriveStatus {
                joint,
                fault_code,
                t_rx_ns,
            } => {
                let lat = t_ns.saturating_sub(t_rx_ns);
                if joint >= self.n {
                    self.bad_index(joint, lat, t_ns, false);
                    return;
                }
                self.drive_fault[joint] = fault_code;
                if let Some(code) = fault_code {
                    let detail = FaultDetail::Drive {
                        joint: joint as u8,
                        code,
                    };
                    self.fault(FaultClass::DriveFault, detail, lat, t_ns, false);
                }
            }
            SafetyInput::E2eFault {
                stream,
                kind,
                t_rx_ns,
            } => {
                let lat = t_ns.saturating_sub(t_rx_ns);
                let detail = FaultDetail::E2e { stream, kind };
                self.fault(FaultClass::E2e, detail, lat, t_ns, false);
            }
            SafetyInput::Bus {
                bus,
                state,
                t_rx_ns,
            } => {
                use crate::can::error::ErrorState as E;
                let lat = t_ns.saturating_sub(t_rx_ns);
                let b = usize::from(bus);
                if b >= MAX_BUSES {
                    self.bad_index(b, lat, t_ns, false);
                    return;
                }
                let class = match state {
                    E::BusOff => Some(FaultClass::BusOff),
                    E::Passive => Some(FaultClass::BusErrorPassive),
                    E::Active | E::Warning => None,
                };
                self.bus_fault[b] = class;
                if let Some(c) = class {
                    self.fault(c, FaultDetail::Bus { bus }, lat, t_ns, false);
                }
            }
            SafetyInput::TxQueueFull { bus, t_ns: t_seen } => {
                let lat = t_ns.saturating_sub(t_seen);
                self.fault(
                    FaultClass::TxQueueFull,
                    FaultDetail::Bus { bus },
                    lat,
                    t_ns,
                    false,
                );
            }
        }
    }

    /// One control tick: checks the fused state and health, advances a stop in progress and
    /// a pending reset, and says what the runtime must do.
    pub fn on_tick(&mut self, tick: &TickInput, t_ns: u64) -> Action {
        self.tick_mask = 0;
        self.check_tick(tick, t_ns);
        self.progress(tick, t_ns);
        self.frame_mask = 0;
        self.action(t_ns)
    }

    /// The action for the current state at `t_ns` (what [`Supervisor::on_tick`] returns).
    pub fn action(&self, t_ns: u64) -> Action {
        match self.state {
            SupervisorState::Running => Action::Run,
            SupervisorState::Stopping { .. } => {
                let (q, qd, _) = self.ramp_ref(t_ns);
                Action::Ramp {
                    n: self.n,
                    q_ref_rad: q,
                    qd_ref_rad_s: qd,
                }
            }
            SupervisorState::Holding => self.hold(),
            SupervisorState::ResetPending if self.latched == Latched::Holding => self.hold(),
            SupervisorState::Stopped { .. } | SupervisorState::ResetPending => Action::Disable,
        }
    }

    /// Holding under power (category 2 at standstill), with or without a pending reset.
    fn is_holding(&self) -> bool {
        self.state == SupervisorState::Holding
            || (self.state == SupervisorState::ResetPending && self.latched == Latched::Holding)
    }

    fn hold(&self) -> Action {
        Action::Hold {
            n: self.n,
            q_hold_rad: self.q_hold,
        }
    }

    /// The ramp reference at `t_ns`: per joint, the velocity at the stop decision ramped to 0
    /// at the joint's acceleration limit, and its integral; and whether every joint's ramp
    /// has ended.
    fn ramp_ref(&self, t_ns: u64) -> ([f64; MAX_JOINTS], [f64; MAX_JOINTS], bool) {
        let dt = t_ns.saturating_sub(self.stop_t0_ns) as f64 * 1e-9;
        let mut q = [0.0; MAX_JOINTS];
        let mut qd = [0.0; MAX_JOINTS];
        let mut done = true;
        for i in 0..self.n {
            let v0 = self.ramp_qd0[i];
            let a = self.acc[i];
            let t_stop = v0.abs() / a;
            let sgn = v0.signum();
            if dt >= t_stop {
                q[i] = self.ramp_q0[i] + 0.5 * v0 * t_stop;
                qd[i] = 0.0;
            } else {
                done = false;
                q[i] = self.ramp_q0[i] + v0 * dt - 0.5 * sgn * a * dt * dt;
                qd[i] = v0 - sgn * a * dt;
            }
        }
        (q, qd, done)
    }

    fn start_ramp(&mut self, t_ns: u64) {
        self.stop_t0_ns = t_ns;
        self.ramp_q0 = self.last.q_rad;
        for i in 0..MAX_JOINTS {
            let v = self.last.qd_rad_s[i];
            self.ramp_qd0[i] = if v.is_finite() { v } else { 0.0 };
        }
    }

    fn push_record(&mut self, r: StopRecord) {
        if self.log_len == STOP_LOG_LEN {
            self.log.copy_within(1.., 0);
            self.log_len -= 1;
            self.log_dropped += 1;
        }
        self.log[self.log_len] = r;
        self.log_len += 1;
    }

    fn fault(
        &mut self,
        class: FaultClass,
        detail: FaultDetail,
        latency_ns: u64,
        t_ns: u64,
        from_tick: bool,
    ) {
        if from_tick {
            self.tick_mask |= class.bit();
        } else {
            self.frame_mask |= class.bit();
        }
        self.last_fault_ns = Some(self.last_fault_ns.map_or(t_ns, |l| l.max(t_ns)));
        let category = self.cat[class as usize];
        self.react(Cause { class, detail }, category, latency_ns, t_ns);
    }

    fn react(&mut self, cause: Cause, category: StopCategory, latency_ns: u64, t_ns: u64) {
        use StopCategory::{Cat0, Cat1, Cat2};
        use SupervisorState as S;
        if self.state == S::ResetPending {
            // Any fault cancels a pending reset.
            self.reset_cancelled_by = Some(cause.class);
            self.state = match self.latched {
                Latched::Stopped(c) => S::Stopped { category: c },
                Latched::Holding => S::Holding,
            };
        }
        let next = match (self.state, category) {
            (S::Running, Cat0) => S::Stopped { category: Cat0 },
            (S::Running, c) => {
                self.start_ramp(t_ns);
                S::Stopping { category: c }
            }
            (S::Stopping { category: Cat2 }, Cat1) => S::Stopping { category: Cat1 },
            (S::Stopping { .. }, Cat0) => S::Stopped { category: Cat0 },
            (S::Holding, Cat0) => S::Stopped { category: Cat0 },
            (S::Holding, Cat1) => S::Stopped { category: Cat1 },
            (S::Stopped { category: Cat1 }, Cat0) => S::Stopped { category: Cat0 },
            _ => return,
        };
        self.state = next;
        let rec = StopRecord {
            t_ns,
            cause,
            category,
            latency_ns,
            snapshot: self.last,
        };
        self.push_record(rec);
    }

    fn bad_index(&mut self, index: usize, lat: u64, t_ns: u64, from_tick: bool) {
        let detail = FaultDetail::Value {
            value: index as f64,
            limit: self.n as f64,
        };
        self.fault(FaultClass::OutOfRange, detail, lat, t_ns, from_tick);
    }

    /// |value| against a positive limit; NaN is a non-finite fault.
    #[allow(clippy::too_many_arguments)]
    fn check_limit(
        &mut self,
        class: FaultClass,
        joint: usize,
        value: f64,
        limit: f64,
        lat: u64,
        t_ns: u64,
        from_tick: bool,
    ) {
        let detail = FaultDetail::Joint {
            joint: joint as u8,
            value,
            limit,
        };
        if !value.is_finite() {
            self.fault(FaultClass::NonFinite, detail, lat, t_ns, from_tick);
        } else if value.abs() > limit {
            self.fault(class, detail, lat, t_ns, from_tick);
        }
    }

    fn check_joint(&mut self, i: usize, q: f64, qd: f64, lat: u64, t_ns: u64, from_tick: bool) {
        let j = i as u8;
        let [lo, hi] = self.hard[i];
        let [slo, shi] = self.soft[i];
        if !q.is_finite() {
            let d = FaultDetail::Joint {
                joint: j,
                value: q,
                limit: hi,
            };
            self.fault(FaultClass::NonFinite, d, lat, t_ns, from_tick);
        } else if q < lo || q > hi {
            let limit = if q < lo { lo } else { hi };
            let d = FaultDetail::Joint {
                joint: j,
                value: q,
                limit,
            };
            self.fault(FaultClass::HardPositionLimit, d, lat, t_ns, from_tick);
        } else if q < slo || q > shi {
            let limit = if q < slo { slo } else { shi };
            let d = FaultDetail::Joint {
                joint: j,
                value: q,
                limit,
            };
            self.fault(FaultClass::SoftPositionLimit, d, lat, t_ns, from_tick);
        }
        let plausible = self.vel[i] * self.plausible_velocity_factor;
        if qd.is_finite() && qd.abs() > plausible {
            let d = FaultDetail::Joint {
                joint: j,
                value: qd,
                limit: plausible,
            };
            self.fault(FaultClass::OutOfRange, d, lat, t_ns, from_tick);
        } else {
            let limit = self.vel[i] * (1.0 + self.velocity_tolerance);
            self.check_limit(
                FaultClass::VelocityLimit,
                i,
                qd,
                limit,
                lat,
                t_ns,
                from_tick,
            );
        }
    }

    fn check_tick(&mut self, tick: &TickInput, t_ns: u64) {
        let lat = t_ns.saturating_sub(tick.t_sample_ns);
        if tick.n != self.n {
            self.bad_index(tick.n, lat, t_ns, true);
        } else {
            self.check_joints(tick, lat, t_ns);
        }
        self.check_tool_and_human(tick, lat, t_ns);
        self.check_contact(tick, lat, t_ns);
        self.check_streams(tick, t_ns);
        if tick.overrun {
            self.overruns = self.overruns.saturating_add(1);
        } else {
            self.overruns = 0;
        }
        if self.overruns >= self.overrun_count {
            let d = FaultDetail::Value {
                value: f64::from(self.overruns),
                limit: f64::from(self.overrun_count),
            };
            self.fault(FaultClass::LoopOverrun, d, 0, t_ns, true);
        }
        // Standing conditions stay faults (and keep the healthy interval from starting).
        if self.estop_pressed {
            self.fault(FaultClass::EStop, FaultDetail::None, 0, t_ns, true);
        }
        for b in 0..MAX_BUSES {
            if let Some(c) = self.bus_fault[b] {
                self.fault(c, FaultDetail::Bus { bus: b as u8 }, 0, t_ns, true);
            }
        }
        for i in 0..self.n {
            if let Some(code) = self.drive_fault[i] {
                let d = FaultDetail::Drive {
                    joint: i as u8,
                    code,
                };
                self.fault(FaultClass::DriveFault, d, 0, t_ns, true);
            }
        }
    }

    fn check_joints(&mut self, tick: &TickInput, lat: u64, t_ns: u64) {
        for i in 0..self.n {
            let (q, qd) = (tick.q_rad[i], tick.qd_rad_s[i]);
            if q.is_finite() {
                self.last.q_rad[i] = q;
            }
            if qd.is_finite() {
                self.last.qd_rad_s[i] = qd;
            }
            self.check_joint(i, q, qd, lat, t_ns, true);
            if let Some(qdd) = tick.qdd_rad_s2 {
                let limit = self.acc[i] * (1.0 + self.acceleration_tolerance);
                self.check_limit(
                    FaultClass::AccelerationLimit,
                    i,
                    qdd[i],
                    limit,
                    lat,
                    t_ns,
                    true,
                );
            }
            if let Some(tau) = tick.tau_measured_nm {
                self.check_limit(
                    FaultClass::TorqueLimit,
                    i,
                    tau[i],
                    self.tau[i],
                    lat,
                    t_ns,
                    true,
                );
            }
            if let Some(ext) = tick.tau_ext_nm {
                let limit = self.collision_nm[i];
                self.check_limit(FaultClass::Collision, i, ext[i], limit, lat, t_ns, true);
            }
            // Frozen: bit-identical position for more than N ticks while commanded to move.
            let moving = tick.qd_cmd_rad_s[i].abs() > self.frozen_min_speed;
            if self.state == SupervisorState::Running && moving && q.is_finite() {
                if q.to_bits() == self.frozen_q[i].to_bits() {
                    self.frozen_n[i] = self.frozen_n[i].saturating_add(1);
                } else {
                    self.frozen_n[i] = 0;
                    self.frozen_q[i] = q;
                }
                if self.frozen_n[i] > self.frozen_cycles {
                    let d = FaultDetail::Joint {
                        joint: i as u8,
                        value: f64::from(self.frozen_n[i]),
                        limit: f64::from(self.frozen_cycles),
                    };
                    self.fault(FaultClass::Frozen, d, lat, t_ns, true);
                }
            } else {
                self.frozen_n[i] = 0;
                self.frozen_q[i] = q;
            }
        }
    }

    fn check_tool_and_human(&mut self, tick: &TickInput, lat: u64, t_ns: u64) {
        let mut tool = None;
        if let Some(v) = tick.tool_speed_m_s {
            let d = FaultDetail::Value {
                value: v,
                limit: self.reduced_speed_m_s,
            };
            if !v.is_finite() {
                self.fault(FaultClass::NonFinite, d, lat, t_ns, true);
            } else if v < 0.0 {
                self.fault(FaultClass::OutOfRange, d, lat, t_ns, true);
            } else {
                tool = Some(v);
                self.last.tool_speed_m_s = Some(v);
            }
        }
        let Some(h) = tick.human else {
            self.last.separation_m = None;
            return;
        };
        let dist = h.distance_m;
        let d = FaultDetail::Value {
            value: dist,
            limit: self.max_separation_m,
        };
        if !dist.is_finite() {
            self.fault(FaultClass::NonFinite, d, lat, t_ns, true);
            return;
        }
        if dist < 0.0 || dist > self.max_separation_m {
            self.fault(FaultClass::OutOfRange, d, lat, t_ns, true);
            return;
        }
        self.last.separation_m = Some(dist);
        // Book §11.1 / S1: a person near → tool speed at most the reduced speed.
        if let Some(v) = tool
            && dist < self.near_distance_m
            && v > self.reduced_speed_m_s
        {
            let d = FaultDetail::Value {
                value: v,
                limit: self.reduced_speed_m_s,
            };
            self.fault(FaultClass::ReducedSpeed, d, lat, t_ns, true);
        }
        // Book eq. 12.1 / S7: separation below S_p. Unknown robot speed ⇒ S_p = ∞.
        let v_r = h.robot_speed_toward_m_s.or(tool).unwrap_or(f64::INFINITY);
        let s_p = protective_separation(&self.ssm, v_r, h.speed_m_s).s_p_m;
        if dist < s_p {
            let d = FaultDetail::Value {
                value: dist,
                limit: s_p,
            };
            self.fault(FaultClass::Separation, d, lat, t_ns, true);
        }
    }

    fn check_contact(&mut self, tick: &TickInput, lat: u64, t_ns: u64) {
        let Some(c) = tick.contact else { return };
        let region = c.region;
        let Some(lim) = region.limits(c.transient) else {
            // Face, skull, forehead: no contact permissible (book §12.3.4).
            let d = FaultDetail::Region {
                region,
                value: c.force_n,
                limit: 0.0,
                pressure: false,
            };
            self.fault(FaultClass::Pfl, d, lat, t_ns, true);
            return;
        };
        let fd = FaultDetail::Region {
            region,
            value: c.force_n,
            limit: lim.force_n,
            pressure: false,
        };
        if !c.force_n.is_finite() {
            self.fault(FaultClass::NonFinite, fd, lat, t_ns, true);
        } else if c.force_n > lim.force_n {
            self.fault(FaultClass::Pfl, fd, lat, t_ns, true);
        }
        if let Some(p) = c.pressure_n_cm2 {
            let pd = FaultDetail::Region {
                region,
                value: p,
                limit: lim.pressure_n_cm2,
                pressure: true,
            };
            if !p.is_finite() {
                self.fault(FaultClass::NonFinite, pd, lat, t_ns, true);
            } else if p > lim.pressure_n_cm2 {
                self.fault(FaultClass::Pfl, pd, lat, t_ns, true);
            }
        }
    }

    fn check_streams(&mut self, tick: &TickInput, t_ns: u64) {
        for i in 0..tick.n_streams.min(MAX_STREAMS) {
            let s = tick.streams[i];
            let stream = i as u8;
            match s.last_rx_ns {
                None => {
                    let d = FaultDetail::Stream {
                        stream,
                        age_ns: u64::MAX,
                    };
                    self.fault(FaultClass::NeverReceived, d, 0, t_ns, true);
                }
                Some(rx) => {
                    let age = t_ns.saturating_sub(rx);
                    if age > s.max_age_ns {
                        let class = match s.kind {
                            StreamKind::Sensor => FaultClass::Stale,
                            StreamKind::Heartbeat => FaultClass::Heartbeat,
                        };
                        let d = FaultDetail::Stream {
                            stream,
                            age_ns: age,
                        };
                        // Latency from the deadline the stream missed.
                        self.fault(class, d, age - s.max_age_ns, t_ns, true);
                    }
                }
            }
        }
    }

    fn progress(&mut self, tick: &TickInput, t_ns: u64) {
        use SupervisorState as S;
        let state_ok = tick.n == self.n;
        // Standstill cannot be confirmed (or monitored) on stale or implausible data.
        let blind = !state_ok || (self.tick_mask | self.frame_mask) & BLIND_MASK != 0;
        if let S::Stopping { category } = self.state {
            let (_, _, ramp_done) = self.ramp_ref(t_ns);
            let standstill = !blind
                && (0..self.n).all(|i| {
                    let v = tick.qd_rad_s[i];
                    v.is_finite() && v.abs() <= self.standstill_velocity
                });
            let elapsed = t_ns.saturating_sub(self.stop_t0_ns);
            if ramp_done && standstill {
                if category == StopCategory::Cat2 {
                    self.q_hold = self.last.q_rad;
                    self.state = S::Holding;
                } else {
                    self.state = S::Stopped {
                        category: StopCategory::Cat1,
                    };
                }
            } else if ramp_done && blind && category == StopCategory::Cat1 {
                // Category 1 ends disabled anyway: do it at the end of the ramp rather than
                // wait out the bound on data that cannot show standstill.
                self.state = S::Stopped {
                    category: StopCategory::Cat1,
                };
            } else if ramp_done && blind {
                // Category 2 cannot hold without monitoring its standstill.
                self.fault(FaultClass::StandstillLost, FaultDetail::None, 0, t_ns, true);
            } else if elapsed > self.stop_ramp_ns {
                let d = FaultDetail::Value {
                    value: elapsed as f64 * 1e-6,
                    limit: self.stop_ramp_ns as f64 * 1e-6,
                };
                self.fault(FaultClass::StopTimeout, d, 0, t_ns, true);
            }
            return;
        }
        if self.is_holding() {
            if blind {
                self.fault(FaultClass::StandstillLost, FaultDetail::None, 0, t_ns, true);
            }
            for i in 0..self.n {
                let q = if state_ok { tick.q_rad[i] } else { f64::NAN };
                let dev = (q - self.q_hold[i]).abs();
                if dev.is_nan() || dev > self.standstill_position {
                    let d = FaultDetail::Joint {
                        joint: i as u8,
                        value: q,
                        limit: self.standstill_position,
                    };
                    self.fault(FaultClass::StandstillLost, d, 0, t_ns, true);
                    break;
                }
            }
        }
        if self.state == S::ResetPending && self.active_mask() == 0 {
            let since = self
                .last_fault_ns
                .map_or(self.reset_t_ns, |f| f.max(self.reset_t_ns));
            if t_ns.saturating_sub(since) >= self.healthy_ns {
                self.state = S::Running;
                self.overruns = 0;
                self.frozen_n = [0; MAX_JOINTS];
                self.frozen_q = [f64::NAN; MAX_JOINTS];
            }
        }
    }
}

/// Data faults under which standstill cannot be confirmed or monitored.
const BLIND_MASK: u32 = (1 << FaultClass::Stale as u32)
    | (1 << FaultClass::NeverReceived as u32)
    | (1 << FaultClass::Frozen as u32)
    | (1 << FaultClass::NonFinite as u32)
    | (1 << FaultClass::OutOfRange as u32);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_order_matches_discriminants() {
        for (i, c) in FaultClass::ALL.iter().enumerate() {
            assert_eq!(*c as usize, i, "{c:?}");
        }
    }
}
