//! What one received frame decides: a per-input check for each [`SafetyInput`], and the
//! per-joint limit checks the tick shares.

use crate::can::error::ErrorState;

use super::super::{FaultClass, FaultDetail, MAX_BUSES, Quantity, SafetyInput};
use super::Supervisor;

impl Supervisor {
    /// Dispatches a per-frame input to its check (see [`Supervisor::on_frame_event`]).
    pub(super) fn frame_event(&mut self, ev: &SafetyInput, t_ns: u64) {
        match *ev {
            SafetyInput::Joint {
                joint,
                q_rad,
                qd_rad_s,
                t_rx_ns,
            } => self.on_joint(joint, q_rad, qd_rad_s, t_rx_ns, t_ns),
            SafetyInput::JointTorque {
                joint,
                tau_nm,
                t_rx_ns,
            } => self.on_joint_torque(joint, tau_nm, t_rx_ns, t_ns),
            SafetyInput::Wrench { force_n, t_rx_ns } => self.on_wrench(force_n, t_rx_ns, t_ns),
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
            } => self.on_drive_status(joint, fault_code, t_rx_ns, t_ns),
            SafetyInput::E2eFault {
                stream,
                kind,
                t_rx_ns,
            } => {
                let lat = t_ns.saturating_sub(t_rx_ns);
                let detail = FaultDetail::E2e { stream, kind };
                self.fault(FaultClass::E2e, detail, lat, t_ns, false);
            }
            SafetyInput::BadValue {
                stream,
                signal,
                value,
                t_rx_ns,
            } => {
                // The value's own class: a NaN is not an E2E failure, nor is a reading beyond
                // its DBC range (docs/ARCHITECTURE.md, "Safety model").
                let lat = t_ns.saturating_sub(t_rx_ns);
                let class = if value.is_finite() {
                    FaultClass::OutOfRange
                } else {
                    FaultClass::NonFinite
                };
                let detail = FaultDetail::Signal {
                    stream,
                    signal,
                    value,
                };
                self.fault(class, detail, lat, t_ns, false);
            }
            SafetyInput::Bus {
                bus,
                state,
                t_rx_ns,
            } => self.on_bus(bus, state, t_rx_ns, t_ns),
            SafetyInput::ImuDisagrees { detail, t_rx_ns } => {
                let lat = t_ns.saturating_sub(t_rx_ns);
                self.fault(FaultClass::Plausibility, detail, lat, t_ns, false);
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

    /// A joint's position and velocity: limits, plausibility, and a category 2 hold.
    fn on_joint(&mut self, joint: usize, q_rad: f64, qd_rad_s: f64, t_rx_ns: u64, t_ns: u64) {
        let lat = t_ns.saturating_sub(t_rx_ns);
        if joint >= self.n {
            self.bad_index(joint, lat, t_ns, false);
            return;
        }
        if q_rad.to_bits() == self.last.q_rad[joint].to_bits() {
            self.enc_repeats[joint] = self.enc_repeats[joint].saturating_add(1);
        } else {
            self.enc_repeats[joint] = 0;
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

    /// A joint torque sensor's reading against the joint's torque limit.
    fn on_joint_torque(&mut self, joint: usize, tau_nm: f64, t_rx_ns: u64, t_ns: u64) {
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

    /// The F/T sensor's force magnitude against the contact force limit.
    fn on_wrench(&mut self, force_n: [f64; 3], t_rx_ns: u64, t_ns: u64) {
        let lat = t_ns.saturating_sub(t_rx_ns);
        let f =
            (force_n[0] * force_n[0] + force_n[1] * force_n[1] + force_n[2] * force_n[2]).sqrt();
        if !f.is_finite() {
            let detail = FaultDetail::NotFinite {
                joint: None,
                quantity: Quantity::Force,
                value: f,
            };
            self.fault(FaultClass::NonFinite, detail, lat, t_ns, false);
        } else if f > self.contact_force_limit_n {
            let detail = FaultDetail::Value {
                value: f,
                limit: self.contact_force_limit_n,
            };
            self.fault(FaultClass::ContactForce, detail, lat, t_ns, false);
        }
    }

    /// A drive's status: its fault code stands until a status without one.
    fn on_drive_status(&mut self, joint: usize, fault_code: Option<u32>, t_rx_ns: u64, t_ns: u64) {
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

    /// A bus's error state: bus-off and error-passive stand until the bus recovers.
    fn on_bus(&mut self, bus: u8, state: ErrorState, t_rx_ns: u64, t_ns: u64) {
        use ErrorState as E;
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

    /// |value| against a positive limit; NaN is a non-finite fault. `class` is one of the
    /// joint-limit classes (velocity, acceleration, torque, collision: what the value measures).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn check_limit(
        &mut self,
        class: FaultClass,
        joint: usize,
        value: f64,
        limit: f64,
        lat: u64,
        t_ns: u64,
        from_tick: bool,
    ) {
        if !value.is_finite() {
            let quantity = match class {
                FaultClass::VelocityLimit => Quantity::Velocity,
                FaultClass::AccelerationLimit => Quantity::Acceleration,
                _ => Quantity::Torque,
            };
            let detail = FaultDetail::NotFinite {
                joint: Some(joint as u8),
                quantity,
                value,
            };
            self.fault(FaultClass::NonFinite, detail, lat, t_ns, from_tick);
        } else if value.abs() > limit {
            let detail = FaultDetail::Joint {
                joint: joint as u8,
                value,
                limit,
            };
            self.fault(class, detail, lat, t_ns, from_tick);
        }
    }

    pub(super) fn check_joint(
        &mut self,
        i: usize,
        q: f64,
        qd: f64,
        lat: u64,
        t_ns: u64,
        from_tick: bool,
    ) {
        let j = i as u8;
        let [lo, hi] = self.hard[i];
        let [slo, shi] = self.soft[i];
        if !q.is_finite() {
            let d = FaultDetail::NotFinite {
                joint: Some(j),
                quantity: Quantity::Position,
                value: q,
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
}
