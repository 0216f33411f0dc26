//! What the gateway hands out: drive control frames (enable, disable), motion commands
//! through the supervisor's gate, the ramp or hold of a stop, and its heartbeat. Nothing but
//! allowlisted IDs ever enters the outbox.

use crate::can::Frame;
use crate::devices::profile::{FrameBuf, Motion, Setup};
use crate::devices::{DriveCtrl, DriveState, NmtState};
use crate::joints::MAX_JOINTS;
use crate::safety::Action;
use crate::safety::supervisor::CommandKind;

use super::estimate::impedance;
use super::outbox::Outbox;
use super::{Gateway, Phase, StartupAbort};

/// Disable frames are repeated this often while the drives should be off, ns.
const DISABLE_REPEAT_NS: u64 = 100_000_000;
/// Enable frames are repeated this often until the drive reports Enabled, ns.
const ENABLE_REPEAT_NS: u64 = 20_000_000;

/// When frames were last sent that repeat at their own pace.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct Repeats {
    pub last_disable_ns: Option<u64>,
    pub last_enable_ns: Option<u64>,
    pub last_heartbeat_ns: Option<u64>,
    pub last_configure_ns: Option<u64>,
}

impl Gateway {
    /// Hands `frame` out for `bus`, if its ID is allowlisted.
    pub(super) fn send(&mut self, out: &mut Outbox, bus: usize, frame: Frame) {
        let id = frame.id();
        if self.allow.binary_search(&id).is_err()
            && !self
                .allow_masked
                .iter()
                .any(|&(want, mask)| crate::can::id_matches(want, mask, id))
        {
            self.metrics.tx_not_allowed += 1;
            return;
        }
        self.metrics.handed_out(bus, &frame);
        out.push(bus, frame);
    }

    /// Hands out every frame of `buf` for `bus`.
    fn send_all(&mut self, out: &mut Outbox, bus: usize, buf: &FrameBuf) {
        for f in buf.iter() {
            self.send(out, bus, *f);
        }
    }

    /// One control request (enable, disable, …) for every joint's drive.
    pub(super) fn send_control_all(&mut self, out: &mut Outbox, ctrl: DriveCtrl) {
        for j in 0..self.n {
            if let (Ok(buf), Some(bus)) = (self.dev.drive_request(j, ctrl), self.dev.drive_bus(j)) {
                self.send_all(out, bus, &buf);
            }
        }
    }

    /// The start-up configuration of the profile drives (their watchdog, control mode, the
    /// read-back of their ranges), every [`ENABLE_REPEAT_NS`], only what is still unanswered.
    /// Whether every drive is configured; a drive that answered what the config cannot run
    /// with ends the start-up (`startup_abort`).
    pub(super) fn configure_drives(&mut self, out: &mut Outbox, now_ns: u64) -> bool {
        let due = self
            .repeats
            .last_configure_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= ENABLE_REPEAT_NS);
        let mut done = true;
        for j in 0..self.n {
            match self.dev.drive_setup(j) {
                Setup::Done => continue,
                Setup::Failed(why) => {
                    if self.startup_abort.is_none() {
                        self.startup_abort = Some(StartupAbort {
                            cause: None,
                            drive: Some(format!("joint {}'s drive: {why}", j + 1)),
                        });
                    }
                    done = false;
                    continue;
                }
                Setup::Pending => done = false,
            }
            if due && let Some(bus) = self.dev.drive_bus(j) {
                let (buf, _) = self.dev.drive_configure(j);
                self.send_all(out, bus, &buf);
            }
        }
        if due {
            self.repeats.last_configure_ns = Some(now_ns);
        }
        done
    }

    /// A status request to each profile drive that answers only when asked and got no command
    /// this tick, so that its status stays fresh while it is not commanded.
    pub(super) fn send_polls(&mut self, out: &mut Outbox) {
        for j in 0..self.n {
            if self.commanded[j] {
                continue;
            }
            if let Some(bus) = self.dev.drive_bus(j) {
                let buf = self.dev.drive_poll(j);
                self.send_all(out, bus, &buf);
            }
        }
    }

    /// What the drives need once per bus at the end of the cycle, after the commands: CANopen's
    /// SYNC and the gateway's CANopen heartbeat (`DeviceLayer::bus_cycle`).
    pub(super) fn send_bus_cycle(&mut self, out: &mut Outbox, now_ns: u64) {
        let frames = self.dev.bus_cycle(now_ns);
        for &(bus, f) in frames.iter() {
            self.send(out, bus, f);
        }
    }

    /// Enable frames, every [`ENABLE_REPEAT_NS`], for the drives not yet Enabled.
    pub(super) fn send_enables(&mut self, out: &mut Outbox, now_ns: u64) {
        let due = self
            .repeats
            .last_enable_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= ENABLE_REPEAT_NS);
        if !due {
            return;
        }
        for j in 0..self.n {
            if self.est.drive[j] != DriveState::Enabled
                && let (Ok(buf), Some(bus)) = (
                    self.dev.drive_request(j, DriveCtrl::Enable),
                    self.dev.drive_bus(j),
                )
            {
                self.send_all(out, bus, &buf);
            }
        }
        self.repeats.last_enable_ns = Some(now_ns);
    }

    /// The motion command of every joint: the reference, the drive's own impedance gains and
    /// the (gated) feed-forward torque.
    pub(super) fn send_commands(&mut self, out: &mut Outbox) {
        for j in 0..self.n {
            let Some(bus) = self.dev.drive_bus(j) else {
                continue;
            };
            let (kp, kd, qd_ref) = impedance(&self.drive_kp, &self.drive_kd, &self.reference, j);
            let m = Motion {
                q_rad: self.reference.q[j],
                qd_rad_s: qd_ref,
                kp,
                kd,
                tau_nm: self.cmd.tau_nm[j],
            };
            match self.dev.drive_motion(j, &m) {
                Ok(buf) => {
                    self.commanded[j] = true;
                    self.send_all(out, bus, &buf);
                }
                Err(_) => {
                    // A command the frame cannot carry is not sent; the supervisor sees the
                    // stale result. Disable now rather than leave the drive unfed.
                    self.send_control_all(out, DriveCtrl::Disable);
                    return;
                }
            }
        }
    }

    /// Steps the hold controller on the current reference and sends it through the gate.
    pub(super) fn track(&mut self, kind: CommandKind, out: &mut Outbox) {
        let state = self.est.joint_state();
        if self
            .hold
            .step(&state, &self.reference, self.period_s, &mut self.cmd)
            .is_err()
        {
            self.send_control_all(out, DriveCtrl::Disable);
            return;
        }
        match self.sup.gate(&self.cmd, kind) {
            Some(c) => {
                self.cmd = c;
                self.send_commands(out);
            }
            None => self.send_control_all(out, DriveCtrl::Disable),
        }
    }

    /// Sends what a stopping or stopped supervisor allows. `force` sends the disable frames
    /// even if they were sent less than [`DISABLE_REPEAT_NS`] ago (a stop decided just now).
    pub(super) fn apply_stop_action(
        &mut self,
        action: &Action,
        now_ns: u64,
        out: &mut Outbox,
        force: bool,
    ) {
        match *action {
            Action::Disable => {
                let due = force
                    || self
                        .repeats
                        .last_disable_ns
                        .is_none_or(|t| now_ns.saturating_sub(t) >= DISABLE_REPEAT_NS);
                if due {
                    self.send_control_all(out, DriveCtrl::Disable);
                    self.repeats.last_disable_ns = Some(now_ns);
                }
            }
            Action::Ramp {
                n,
                q_ref_rad,
                qd_ref_rad_s,
            } => {
                self.reference.q[..n].copy_from_slice(&q_ref_rad[..n]);
                self.reference.qd[..n].copy_from_slice(&qd_ref_rad_s[..n]);
                self.reference.qdd = [0.0; MAX_JOINTS];
                self.track(CommandKind::StopTracking, out);
            }
            Action::Hold { n, q_hold_rad } => {
                self.reference.q[..n].copy_from_slice(&q_hold_rad[..n]);
                self.reference.qd = [0.0; MAX_JOINTS];
                self.reference.qdd = [0.0; MAX_JOINTS];
                self.track(CommandKind::StopTracking, out);
            }
            Action::Run => {}
        }
    }

    /// The gateway's heartbeat, which the drives watch: Operational while the drives are
    /// meant to move, PreOperational otherwise.
    pub(super) fn heartbeat(&mut self, now_ns: u64, out: &mut Outbox) {
        let Some(p) = self.heartbeat_period_ns else {
            return;
        };
        if self
            .repeats
            .last_heartbeat_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < p)
        {
            return;
        }
        let state = if matches!(self.phase, Phase::Running { .. } | Phase::Enabling { .. }) {
            NmtState::Operational
        } else {
            NmtState::PreOperational
        };
        if let (Ok(f), Some(bus)) = (self.dev.gateway_heartbeat(state), self.dev.heartbeat_bus()) {
            self.send(out, bus, f);
        }
        self.repeats.last_heartbeat_ns = Some(now_ns);
    }
}
