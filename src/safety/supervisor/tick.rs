//! What one control tick decides: the fused joint state, tool speed and human separation,
//! contact, stream ages, loop overruns and standing conditions; then the progress of a stop
//! in progress, a hold and a pending reset.

use super::super::ssm::protective_separation;
use super::super::{
    FaultClass, FaultDetail, MAX_BUSES, MAX_STREAMS, StopCategory, StreamClass, SupervisorState,
    TickInput,
};
use super::Supervisor;
use crate::joints::MAX_JOINTS;

impl Supervisor {
    pub(super) fn check_tick(&mut self, tick: &TickInput, t_ns: u64) {
        let lat = t_ns.saturating_sub(tick.t_sample_ns);
        if tick.n != self.n {
            self.bad_index(tick.n, lat, t_ns, true);
        } else {
            self.check_joints(tick, lat, t_ns);
        }
        self.check_tool_and_human(tick, lat, t_ns);
        self.check_contact(tick, lat, t_ns);
        self.check_streams(tick, t_ns);
        self.check_lateness(tick, t_ns);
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
        // The first joint whose encoder stands still while its drive reports motion.
        let mut still = None;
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
            if self.check_still_encoder(i, tick, lat, t_ns) && still.is_none() {
                still = Some(i);
            }
        }
        let Some(ext) = tick.tau_ext_nm else { return };
        // The external torque comes from every joint's encoder (the momentum observer, book
        // §12.2): an encoder that stops dead while its drive reports motion collapses its
        // velocity estimate, which reads as an impulse from outside, ticks before the encoder
        // counts as frozen. When the estimate trips with such an encoder, the disagreement
        // is the first cause; the collision is decided right after it, as always (a more
        // severe category escalates the stop).
        let trips = (0..self.n).any(|i| ext[i].abs() > self.collision_nm[i]);
        if let Some(i) = still.filter(|_| trips) {
            let d = self.plausibility(i, tick);
            self.fault(FaultClass::Plausibility, d, lat, t_ns, true);
        }
        for i in 0..self.n {
            let limit = self.collision_nm[i];
            self.check_limit(FaultClass::Collision, i, ext[i], limit, lat, t_ns, true);
        }
    }

    /// A still encoder on joint `i`: its position bit-identical for more than `frozen_cycles`
    /// ticks while motion is commanded is `frozen`, or, when the drive's status reports the
    /// joint moving (faster than `frozen_min_speed_rad_s`), `plausibility`: the encoder against
    /// the drive. Returns whether the encoder stands still while motion is commanded and the
    /// drive reports it, its last sample having repeated the one before (from the first such
    /// tick on).
    fn check_still_encoder(&mut self, i: usize, tick: &TickInput, lat: u64, t_ns: u64) -> bool {
        let q = tick.q_rad[i];
        let commanded = tick.qd_cmd_rad_s[i].abs() > self.frozen_min_speed;
        if !(self.state == SupervisorState::Running && commanded && q.is_finite()) {
            self.frozen_n[i] = 0;
            self.frozen_q[i] = q;
            return false;
        }
        if q.to_bits() == self.frozen_q[i].to_bits() {
            self.frozen_n[i] = self.frozen_n[i].saturating_add(1);
        } else {
            self.frozen_n[i] = 0;
            self.frozen_q[i] = q;
        }
        // A NaN velocity is not motion (`abs() > x` is false).
        let drive_moves = tick.drive[i].is_some_and(|d| d.qd_rad_s.abs() > self.frozen_min_speed);
        if self.frozen_n[i] > self.frozen_cycles {
            if drive_moves {
                let d = self.plausibility(i, tick);
                self.fault(FaultClass::Plausibility, d, lat, t_ns, true);
            } else {
                let d = FaultDetail::Joint {
                    joint: i as u8,
                    value: f64::from(self.frozen_n[i]),
                    limit: f64::from(self.frozen_cycles),
                };
                self.fault(FaultClass::Frozen, d, lat, t_ns, true);
            }
        }
        // Evidence against the encoder, not a frame that is only late (that one leaves the
        // position where it was too): a sample arrived and repeated the count before it.
        self.frozen_n[i] > 0 && self.enc_repeats[i] > 0 && drive_moves
    }

    /// The plausibility detail of joint `i` (its drive has reported).
    fn plausibility(&self, i: usize, tick: &TickInput) -> FaultDetail {
        let (drive_q_rad, drive_qd_rad_s) =
            tick.drive[i].map_or((f64::NAN, f64::NAN), |d| (d.q_rad, d.qd_rad_s));
        FaultDetail::Plausibility {
            joint: i as u8,
            q_rad: tick.q_rad[i],
            drive_q_rad,
            drive_qd_rad_s,
            limit_rad_s: self.frozen_min_speed,
            ticks: self.frozen_n[i],
        }
    }

    /// A stall of the loop itself: one longer than the overrun tolerance, or too many late
    /// ticks in a row. Its latency counts from the moment the tolerance ran out.
    fn check_lateness(&mut self, tick: &TickInput, t_ns: u64) {
        if tick.late_ns > 0 {
            self.overruns = self.overruns.saturating_add(1);
        } else {
            self.overruns = 0;
        }
        if tick.late_ns > self.overrun_tolerance_ns {
            let d = FaultDetail::Stall {
                late_ms: tick.late_ns as f64 * 1e-6,
                limit_ms: self.overrun_tolerance_ns as f64 * 1e-6,
            };
            let lat = tick.late_ns - self.overrun_tolerance_ns;
            self.fault(FaultClass::LoopOverrun, d, lat, t_ns, true);
        } else if self.overruns >= self.overrun_count {
            let d = FaultDetail::Value {
                value: f64::from(self.overruns),
                limit: f64::from(self.overrun_count),
            };
            self.fault(FaultClass::LoopOverrun, d, 0, t_ns, true);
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
        // Book eq. 12.1 / S7: separation below S_p while the robot moves (at standstill the
        // speed override holds it: no violation). Unknown robot speed ⇒ S_p = ∞.
        let v_r = h.robot_speed_toward_m_s.or(tool).unwrap_or(f64::INFINITY);
        let s_p = protective_separation(&self.ssm, v_r, h.speed_m_s).s_p_m;
        let moving = v_r.is_nan() || v_r > self.ssm.standstill_speed_m_s;
        if dist < s_p && moving {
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

    /// Stream ages, judged at the deadline the tick was due (`t_ns − late_ns`): frames that
    /// a stalled loop had not yet taken do not make a stream stale.
    fn check_streams(&mut self, tick: &TickInput, t_ns: u64) {
        let due_ns = t_ns.saturating_sub(tick.late_ns);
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
                    let age = due_ns.saturating_sub(rx);
                    if age > s.max_age_ns {
                        let class = match s.kind {
                            StreamClass::Sensor => FaultClass::Stale,
                            StreamClass::Heartbeat => FaultClass::Heartbeat,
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

    pub(super) fn progress(&mut self, tick: &TickInput, t_ns: u64) {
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
    | (1 << FaultClass::Plausibility as u32)
    | (1 << FaultClass::NonFinite as u32)
    | (1 << FaultClass::OutOfRange as u32);
