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
//!
//! The checks live by input: `frame` (what one received frame decides), `tick` (what a
//! control tick decides, and the progress of stops, holds and resets), `stops` (the
//! reactions, the latch, the ramp reference and the stop log).

// Index loops over the fixed joint arrays read like the formulas.
#![allow(clippy::needless_range_loop)]

mod frame;
mod stops;
mod tick;

use crate::joints::{JointCommand, MAX_JOINTS};

use super::config::{SafetyError, SafetyParams, SsmParams, limit_problems, time_problems};
use super::limits::JointLimits;
use super::{
    Action, Cause, FaultClass, FaultDetail, MAX_BUSES, STOP_LOG_LEN, SafetyInput, Snapshot,
    StopCategory, StopRecord, SupervisorState, TickInput,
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
    overrun_tolerance_ns: u64,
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
    /// Per joint: consecutive encoder samples that repeated the position before them bit for
    /// bit (a stuck count, not a late frame).
    enc_repeats: [u32; MAX_JOINTS],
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
    /// Every problem [`Supervisor::new`] would refuse, in one list: the parameters'
    /// ([`SafetyParams::problems`], keys under `[safety.supervisor]`), the limits'
    /// (`joint[i].limits.KEY`), the times' (`stop_ramp_ms`, `healthy_interval_ms`) and the
    /// collision thresholds' count (`collision_threshold_nm`). The config's validation calls
    /// this, so a config that passes builds its supervisor.
    pub fn problems(
        params: &SafetyParams,
        limits: &[JointLimits],
        stop_ramp_ms: f64,
        healthy_interval_ms: f64,
    ) -> Vec<SafetyError> {
        let mut out = params.problems();
        out.extend(limit_problems(limits));
        out.extend(time_problems(limits, stop_ramp_ms, healthy_interval_ms));
        let (got, n) = (params.collision_threshold_nm.len(), limits.len());
        if got != 0 && got != n {
            out.push(SafetyError::Invalid {
                key: "collision_threshold_nm".into(),
                reason: format!("{got} values for {n} joints"),
            });
        }
        out
    }

    /// A supervisor for `limits.len()` joints. `stop_ramp_ms` bounds category 1/2 ramps (ms);
    /// `healthy_interval_ms` is the fault-free time after a reset before motion resumes (ms).
    /// It starts in `Stopped { Cat0 }` (fail-safe start): motion needs a reset first. The
    /// first of [`Supervisor::problems`] refuses it.
    pub fn new(
        params: &SafetyParams,
        limits: &[JointLimits],
        stop_ramp_ms: f64,
        healthy_interval_ms: f64,
    ) -> Result<Self, SafetyError> {
        if let Some(e) = Self::problems(params, limits, stop_ramp_ms, healthy_interval_ms)
            .into_iter()
            .next()
        {
            return Err(e);
        }
        let cat = params.categories.resolve()?;
        let n = limits.len();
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
            overrun_tolerance_ns: ms_to_ns(params.overrun_tolerance_ms),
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
            enc_repeats: [0; MAX_JOINTS],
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
        s.set_limits(params, limits);
        Ok(s)
    }

    /// Per joint: the position, velocity, acceleration and torque limits and the collision
    /// threshold (default 20 % of the torque limit).
    fn set_limits(&mut self, params: &SafetyParams, limits: &[JointLimits]) {
        for (i, l) in limits.iter().enumerate() {
            self.hard[i] = l.position_rad;
            self.soft[i] = l.soft_position_rad;
            self.vel[i] = l.velocity_rad_s;
            self.acc[i] = l.acceleration_rad_s2;
            self.tau[i] = l.torque_nm;
            self.collision_nm[i] = params
                .collision_threshold_nm
                .get(i)
                .copied()
                .unwrap_or(0.2 * l.torque_nm);
        }
    }

    /// Number of joints.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The collision threshold per joint, N·m (the configured one, else 20 % of the joint's
    /// torque limit).
    pub fn collision_threshold_nm(&self) -> &[f64] {
        &self.collision_nm[..self.n]
    }

    /// The measurement allowance of the acceleration limits (`acceleration_tolerance`).
    pub fn acceleration_tolerance(&self) -> f64 {
        self.acceleration_tolerance
    }

    /// The reduced tool speed with a person near, m/s.
    pub fn reduced_speed_m_s(&self) -> f64 {
        self.reduced_speed_m_s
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
        self.frame_event(ev, t_ns);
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
}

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
