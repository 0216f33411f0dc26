//! The run's sequence: fail-safe start-up (wait for fresh streams, reset, healthy interval,
//! enable, wait for every drive to report Enabled), the approach and the trajectory, the end
//! of the run, and stops with their reaction.
//!
//! Start-up is fail-safe: the supervisor starts stopped; the drives stay disabled until every
//! stream is fresh, a reset has been accepted and its healthy interval has passed; only then
//! are the drives enabled, and motion starts once every drive reports Enabled.

use crate::control::Trajectory;
use crate::control::trajectory::Quintic;
use crate::devices::DriveCtrl;
use crate::joints::MAX_JOINTS;
use crate::safety::supervisor::CommandKind;
use crate::safety::{Action, FaultClass, SupervisorState};

use super::estimate::Applied;
use super::outbox::Outbox;
use super::{Gateway, Phase, StartupAbort};

/// How long the end of a run holds position before disabling, ns.
pub(super) const FINISH_HOLD_NS: u64 = 300_000_000;

/// The motion to follow once the drives are enabled.
pub(super) struct Plan {
    /// None: hold where the drives were enabled until told to stop.
    pub traj: Option<Box<dyn Trajectory>>,
    /// The whole trajectory with its repeats, s (infinite when holding).
    pub total_s: f64,
    /// A quintic move from where the robot stands to the trajectory's first point.
    pub approach: Option<Quintic>,
    /// The trajectory's first point.
    pub start_q: Vec<f64>,
    /// Per joint, the velocity limit, rad/s (for the approach's duration).
    pub vel_limit: Vec<f64>,
}

impl Plan {
    /// A quintic from `q` to the trajectory's start, at a quarter of each joint's velocity
    /// limit on average (a quintic peaks at 1.875× its mean speed); none when the robot is
    /// already there.
    fn approach_from(&self, q: &[f64]) -> Option<Quintic> {
        if self.start_q.len() != q.len() {
            return None;
        }
        let t = (0..q.len())
            .map(|j| (self.start_q[j] - q[j]).abs() / (0.25 * self.vel_limit[j]).max(1e-3))
            .fold(0.0, f64::max);
        if t < 0.02 {
            return None;
        }
        Quintic::new(q, &self.start_q, t.max(0.5)).ok()
    }
}

impl Gateway {
    /// One control tick at `now_ns`.
    pub(super) fn tick(&mut self, now_ns: u64, out: &mut Outbox) {
        self.metrics.ticks += 1;
        if self.phase == Phase::Done {
            return;
        }
        self.commanded = [false; MAX_JOINTS];
        if let Phase::Running { .. } = self.phase {
            self.sample_reference(now_ns);
        }
        let applied = Applied {
            tau_cmd: &self.cmd.tau_nm,
            reference: &self.reference,
            drive_kp: &self.drive_kp,
            drive_kd: &self.drive_kd,
        };
        let late_ns = std::mem::take(&mut self.late_ns);
        let input = self.est.tick_input(
            now_ns,
            late_ns,
            self.model.as_ref(),
            &applied,
            &self.dev,
            self.period_s,
            &mut self.metrics,
        );
        if let Some(r) = &input.tau_ext_nm
            && self.sup.state() == crate::safety::SupervisorState::Running
        {
            for (m, x) in self.metrics.residual_max_nm.iter_mut().zip(r) {
                *m = m.max(x.abs());
            }
        }
        if let Phase::Running { .. } = self.phase {
            self.ovr.observe(&input);
        }
        let action = self.sup.on_tick(&input, now_ns);
        // A stop decided on the tick (stale data, limits seen on the tick) is handled now.
        self.react(None, now_ns, out);
        match self.phase {
            Phase::WaitStreams => self.wait_streams(now_ns, out),
            Phase::Resetting => self.resetting(&action, now_ns, out),
            Phase::Enabling { .. } => self.enabling(now_ns, out),
            Phase::Running { .. } => self.running(&action, now_ns, out),
            Phase::Finishing { since_ns } => self.finishing(&action, since_ns, now_ns, out),
            Phase::Stopped { since_ns } => self.stopped(&action, since_ns, now_ns, out),
            Phase::Done => {}
        }
        if self.phase != Phase::Done {
            self.send_polls(out);
        }
        // Also in the tick that ended the run: its SYNC makes CANopen drives latch the last
        // commands, the final disable included.
        self.send_bus_cycle(out, now_ns);
        self.heartbeat(now_ns, out);
    }

    /// The reference for this tick: first the approach from where the robot was to where the
    /// trajectory starts, then the trajectory (repeated as configured).
    fn sample_reference(&mut self, now_ns: u64) {
        let n = self.n;
        // The path time τ of the speed override (gateway/ssm.rs), dτ/dt = s.
        let mut t_s = self.ovr.step(now_ns, self.est.human);
        let r = &mut self.reference;
        let mut approaching = false;
        if let Some(a) = &self.plan.approach {
            if t_s < a.duration_s() {
                if a.sample(t_s, &mut r.q[..n], &mut r.qd[..n], &mut r.qdd[..n])
                    .is_err()
                {
                    r.qd = [0.0; MAX_JOINTS];
                    r.qdd = [0.0; MAX_JOINTS];
                }
                approaching = true;
            } else {
                t_s -= a.duration_s();
            }
        }
        if !approaching && let Some(traj) = &self.plan.traj {
            let d = traj.duration_s();
            let tt = if d > 0.0 && t_s < self.plan.total_s {
                t_s % d
            } else {
                d
            };
            if traj
                .sample(tt, &mut r.q[..n], &mut r.qd[..n], &mut r.qdd[..n])
                .is_err()
            {
                r.qd = [0.0; MAX_JOINTS];
                r.qdd = [0.0; MAX_JOINTS];
            }
        }
        self.ovr
            .observe_path(self.model.as_ref(), &r.q[..n], &r.qd[..n], &r.qdd[..n]);
        self.ovr.scale(&mut r.qd[..n], &mut r.qdd[..n]);
        if matches!(
            self.ctrl.report(),
            Some(crate::control::ControlReport::Admittance { .. })
        ) {
            // Hand-guided: the joint reference is where the robot is, so that the end of the
            // run holds there, not where it started.
            r.q[..n].copy_from_slice(&self.est.q[..n]);
            r.qd = [0.0; MAX_JOINTS];
            r.qdd = [0.0; MAX_JOINTS];
        }
        // (Still approaching counts as t = -1 s: never past the end.)
        if (!approaching && t_s >= self.plan.total_s) || self.shutdown {
            self.phase = Phase::Finishing { since_ns: now_ns };
        }
    }

    fn wait_streams(&mut self, now_ns: u64, out: &mut Outbox) {
        self.apply_stop_action(&Action::Disable, now_ns, out, false);
        let configured = self.configure_drives(out, now_ns);
        if self.shutdown || self.startup_abort.is_some() {
            // A drive refused its configuration: nothing is enabled (the run ends, exit 1).
            self.phase = Phase::Done;
        } else if configured && self.all_fresh(now_ns) && self.sup.reset(now_ns).is_ok() {
            self.phase = Phase::Resetting;
        }
    }

    fn resetting(&mut self, action: &Action, now_ns: u64, out: &mut Outbox) {
        if self.shutdown {
            self.phase = Phase::Done;
        } else if matches!(self.sup.state(), SupervisorState::Stopped { .. }) {
            // A fault during the healthy interval cancelled the reset.
            self.apply_stop_action(&Action::Disable, now_ns, out, false);
            let cause = self.sup.reset_cancelled_by();
            if self.metrics.tracking_n == 0 && cause != Some(FaultClass::EStop) {
                // At start-up (drives never enabled) a passing fault, such as a late frame,
                // only restarts the wait for fresh streams (bounded by the driver's start-up
                // timeout).
                self.phase = Phase::WaitStreams;
            } else {
                // After a stop, or an E-stop: its clearing must not restart the robot by
                // itself (a released E-stop is not a reset). Stop, and wait for an operator
                // reset or end the run.
                if self.metrics.tracking_n == 0 {
                    self.startup_abort = Some(StartupAbort { cause, drive: None });
                }
                self.phase = Phase::Stopped { since_ns: now_ns };
            }
        } else if matches!(action, Action::Run) && self.est.wrench_ready() {
            // (The F/T sensor tares during the healthy interval, drives off: gateway/wrench.rs.)
            let n = self.n;
            self.reference.q[..n].copy_from_slice(&self.est.q[..n]);
            self.reference.qd = [0.0; MAX_JOINTS];
            self.reference.qdd = [0.0; MAX_JOINTS];
            self.take_base_gravity();
            self.phase = Phase::Enabling { since_ns: now_ns };
        } else {
            self.apply_stop_action(action, now_ns, out, false);
        }
    }

    fn enabling(&mut self, now_ns: u64, out: &mut Outbox) {
        if self.shutdown {
            self.phase = Phase::Finishing { since_ns: now_ns };
            return;
        }
        self.send_enables(out, now_ns);
        self.track(CommandKind::Motion, out);
        if self.est.all_enabled() {
            self.ctrl.restart();
            self.plan.approach = self.plan.approach_from(&self.est.q[..self.n]);
            let a = self.plan.approach.as_ref().map(|a| a as &dyn Trajectory);
            self.ovr.restart(a, &self.acc_limit, now_ns);
            self.phase = Phase::Running { since_ns: now_ns };
        }
    }

    fn running(&mut self, action: &Action, now_ns: u64, out: &mut Outbox) {
        let mut state = self.est.joint_state();
        // The controllers' sign (book 10.41): the force the robot exerts on the environment.
        state.wrench = self.est.tool_wrench_base().map(|w| {
            let (f, m) = (-w.force_n, -w.torque_nm);
            [f.x, f.y, f.z, m.x, m.y, m.z]
        });
        if self
            .ctrl
            .step(&state, &self.reference, self.period_s, &mut self.cmd)
            .is_ok()
        {
            match self.sup.gate(&self.cmd, CommandKind::Motion) {
                Some(c) => {
                    self.cmd = c;
                    self.send_commands(out);
                }
                None => self.apply_stop_action(action, now_ns, out, false),
            }
        } else {
            self.send_control_all(out, DriveCtrl::Disable);
        }
        let n = self.n;
        self.metrics.track(&self.reference.q[..n], &self.est.q[..n]);
    }

    fn finishing(&mut self, action: &Action, since_ns: u64, now_ns: u64, out: &mut Outbox) {
        if now_ns.saturating_sub(since_ns) < FINISH_HOLD_NS && matches!(action, Action::Run) {
            self.reference.qd = [0.0; MAX_JOINTS];
            self.reference.qdd = [0.0; MAX_JOINTS];
            self.track(CommandKind::Motion, out);
        } else {
            self.send_control_all(out, DriveCtrl::Disable);
            self.phase = Phase::Done;
        }
    }

    fn stopped(&mut self, action: &Action, since_ns: u64, now_ns: u64, out: &mut Outbox) {
        self.apply_stop_action(action, now_ns, out, false);
        let settled = matches!(
            self.sup.state(),
            SupervisorState::Stopped { .. } | SupervisorState::Holding
        );
        let end = if self.wait_for_reset {
            self.shutdown
        } else {
            (settled && now_ns.saturating_sub(since_ns) > FINISH_HOLD_NS) || self.shutdown
        };
        if end {
            if !matches!(self.sup.state(), SupervisorState::Stopped { .. }) {
                self.send_control_all(out, DriveCtrl::Disable);
            }
            self.ended_by_stop = true;
            self.phase = Phase::Done;
        }
    }

    /// Acts at once on a stop decided just now: the first stop frames go out before anything
    /// else, and the time from the violating frame to them is recorded. `violation_rx_ns` is
    /// the receive time of the frame that decided it; `None` for a stop decided on a tick (a
    /// stream gone stale, a ramp that timed out) or on the bus's answer, whose latency is the
    /// supervisor's own measure (from the missed deadline to the decision).
    pub(super) fn react(&mut self, violation_rx_ns: Option<u64>, now_ns: u64, out: &mut Outbox) {
        let stops = self.sup.stops().len();
        if stops == self.stops_seen {
            return;
        }
        let action = self.sup.action(now_ns);
        self.apply_stop_action(&action, now_ns, out, true);
        for i in self.stops_seen..stops {
            let latency = match violation_rx_ns {
                Some(t) => now_ns.saturating_sub(t),
                None => self.sup.stops().get(i).map_or(0, |r| r.latency_ns),
            };
            self.metrics.stop_latency_ns.push(latency);
        }
        self.stops_seen = stops;
        if !matches!(self.phase, Phase::Stopped { .. } | Phase::Done) {
            self.phase = Phase::Stopped { since_ns: now_ns };
        }
    }

    fn all_fresh(&self, now_ns: u64) -> bool {
        self.dev.stale(now_ns).next().is_none() && self.est.have_q[..self.n].iter().all(|&h| h)
    }
}
