//! The stop reactions: a fault's escalation through the states (IEC 60204-1 categories),
//! the latch a pending reset returns to, the category 1/2 ramp reference, and the bounded
//! stop log.

use crate::joints::MAX_JOINTS;

use super::super::SupervisorState;
use super::super::{Cause, FaultClass, FaultDetail, STOP_LOG_LEN, StopCategory, StopRecord};
use super::{Latched, Supervisor};

impl Supervisor {
    /// The ramp reference at `t_ns`: per joint, the velocity at the stop decision ramped to 0
    /// at the joint's acceleration limit, and its integral; and whether every joint's ramp
    /// has ended.
    pub(super) fn ramp_ref(&self, t_ns: u64) -> ([f64; MAX_JOINTS], [f64; MAX_JOINTS], bool) {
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

    pub(super) fn start_ramp(&mut self, t_ns: u64) {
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

    pub(super) fn fault(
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

    pub(super) fn bad_index(&mut self, index: usize, lat: u64, t_ns: u64, from_tick: bool) {
        let detail = FaultDetail::Value {
            value: index as f64,
            limit: self.n as f64,
        };
        self.fault(FaultClass::OutOfRange, detail, lat, t_ns, from_tick);
    }
}
