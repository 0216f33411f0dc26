//! Why a stop was decided, as fixed data: a [`Cause`] is a fault class and a [`FaultDetail`],
//! written into the stop log without allocating. Details name joints, streams and buses by
//! index; the gateway resolves the names (the config's joint names, the device layer's stream
//! table) where the cause leaves for a person or a program (`gateway::describe`).
//!
//! [`Quantity`] says what a value measures: its unit and the resolution it is shown at, in text
//! and in JSON (values are rounded to it):
//!
//! | quantity | unit | shown to |
//! | --- | --- | --- |
//! | position | rad | 0.1 mrad (4 decimals) |
//! | velocity | rad/s | 1 mrad/s (3 decimals) |
//! | acceleration | rad/s² | 0.01 rad/s² |
//! | torque | N·m | 0.01 N·m |
//! | force | N | 0.1 N |
//! | pressure | N/cm² | 0.1 N/cm² |
//! | speed | m/s | 1 mm/s (3 decimals) |
//! | distance | m | 1 mm (3 decimals) |
//! | duration | ms | 0.01 ms |
//! | count, ticks | | 1 |
//!
//! A signal of a received frame is shown to its DBC scale ([`decimals_for_step`]).

use std::fmt;

use super::{BodyRegion, FaultClass};

/// Which E2E check failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum E2eKind {
    /// CRC mismatch.
    Crc,
    /// Alive counter repeated, skipped or out of order.
    Counter,
    /// Wrong data ID (masquerade).
    DataId,
    /// The payload is not as long as the DBC message.
    Length,
    /// A sample spread over several frames could not be put together (F/T halves of
    /// different samples, or one half missing).
    Assembly,
}

impl E2eKind {
    /// A stable snake_case name (the `check` of a JSON cause).
    pub fn name(self) -> &'static str {
        match self {
            E2eKind::Crc => "crc",
            E2eKind::Counter => "counter",
            E2eKind::DataId => "data_id",
            E2eKind::Length => "length",
            E2eKind::Assembly => "assembly",
        }
    }

    /// What failed, in words.
    pub fn words(self) -> &'static str {
        match self {
            E2eKind::Crc => "CRC mismatch",
            E2eKind::Counter => "alive counter out of sequence",
            E2eKind::DataId => "wrong data ID",
            E2eKind::Length => "wrong payload length",
            E2eKind::Assembly => "incomplete multi-frame sample",
        }
    }
}

/// What a value measures (see the module docs for the units and resolutions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Quantity {
    /// A joint position, rad.
    Position,
    /// A joint velocity, rad/s.
    Velocity,
    /// A joint acceleration, rad/s².
    Acceleration,
    /// A joint torque, N·m.
    Torque,
    /// A force, N.
    Force,
    /// A contact pressure, N/cm².
    Pressure,
    /// A linear speed, m/s.
    Speed,
    /// A distance, m.
    Distance,
    /// A duration, ms.
    Duration,
    /// A number of things.
    Count,
    /// A number of control ticks.
    Ticks,
}

impl Quantity {
    /// The unit (empty for a count).
    pub fn unit(self) -> &'static str {
        match self {
            Quantity::Position => "rad",
            Quantity::Velocity => "rad/s",
            Quantity::Acceleration => "rad/s²",
            Quantity::Torque => "N·m",
            Quantity::Force => "N",
            Quantity::Pressure => "N/cm²",
            Quantity::Speed => "m/s",
            Quantity::Distance => "m",
            Quantity::Duration => "ms",
            Quantity::Count => "",
            Quantity::Ticks => "ticks",
        }
    }

    /// Decimals shown.
    pub fn decimals(self) -> usize {
        match self {
            Quantity::Position => 4,
            Quantity::Velocity | Quantity::Speed | Quantity::Distance => 3,
            Quantity::Acceleration | Quantity::Torque | Quantity::Duration => 2,
            Quantity::Force | Quantity::Pressure => 1,
            Quantity::Count | Quantity::Ticks => 0,
        }
    }

    /// A lower-case word for it.
    pub fn name(self) -> &'static str {
        match self {
            Quantity::Position => "position",
            Quantity::Velocity => "velocity",
            Quantity::Acceleration => "acceleration",
            Quantity::Torque => "torque",
            Quantity::Force => "force",
            Quantity::Pressure => "pressure",
            Quantity::Speed => "speed",
            Quantity::Distance => "distance",
            Quantity::Duration => "duration",
            Quantity::Count => "count",
            Quantity::Ticks => "ticks",
        }
    }

    /// `v` rounded to the shown resolution.
    pub fn round(self, v: f64) -> f64 {
        round_to(v, self.decimals())
    }
}

/// `v` rounded to `decimals` decimals (at most 12); a value too large to scale, or not finite,
/// is returned as it is.
pub fn round_to(v: f64, decimals: usize) -> f64 {
    let k = 10f64.powi(decimals.min(12) as i32);
    let r = (v * k).round() / k;
    if r.is_finite() { r } else { v }
}

/// The decimals that show a value of resolution `step` (a DBC signal's factor): 0.002 → 3,
/// 0.00038 → 4, 1 → 0; 6 for a step that is not a positive number.
pub fn decimals_for_step(step: f64) -> usize {
    if !(step.is_finite() && step > 0.0) {
        return 6;
    }
    // A little slack so that 0.001 is 3, not 4, despite its binary representation.
    let d = (-step.log10() - 1e-9).ceil();
    if d <= 0.0 { 0 } else { d.min(12.0) as usize }
}

/// `v` with `decimals` decimals and its unit (`"NaN"`, `"inf"` as they are).
pub(crate) struct Shown {
    pub value: f64,
    pub decimals: usize,
    pub unit: &'static str,
}

impl fmt::Display for Shown {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.value.is_finite() {
            write!(
                f,
                "{:.*}",
                self.decimals,
                round_to(self.value, self.decimals)
            )?;
        } else {
            write!(f, "{}", self.value)?;
        }
        if !self.unit.is_empty() {
            write!(f, " {}", self.unit)?;
        }
        Ok(())
    }
}

/// `v` shown as a `q` (or, unknown, to 4 decimals without a unit).
pub(crate) fn shown(v: f64, q: Option<Quantity>) -> Shown {
    Shown {
        value: v,
        decimals: q.map_or(4, Quantity::decimals),
        unit: q.map_or("", Quantity::unit),
    }
}

/// The details of a fault, as fixed data (formatting happens outside the hot path). Indices
/// are 0-based; [`Cause::quantity`] says what the values measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultDetail {
    /// No detail.
    None,
    /// A joint quantity against its limit; what it measures follows from the class (rad,
    /// rad/s, rad/s², N·m, ticks: [`Cause::quantity`]).
    Joint {
        /// Joint index.
        joint: u8,
        /// Measured value.
        value: f64,
        /// The limit it violated.
        limit: f64,
    },
    /// A scalar against its limit (m/s, N, m, ms, count: [`Cause::quantity`]).
    Value {
        /// Measured value.
        value: f64,
        /// The limit it violated.
        limit: f64,
    },
    /// A body-region contact (Table 12.3); `pressure` says which limit tripped.
    Region {
        /// The region.
        region: BodyRegion,
        /// Force (N) or pressure (N/cm²).
        value: f64,
        /// Its limit (0 for a region with no allowance).
        limit: f64,
        /// The value is a pressure.
        pressure: bool,
    },
    /// A stream (index as in [`super::TickInput::streams`]) and its age, ns (`u64::MAX`:
    /// never).
    Stream {
        /// Stream index.
        stream: u8,
        /// Age at the decision, ns.
        age_ns: u64,
    },
    /// An E2E failure on a stream.
    E2e {
        /// Stream index (the runtime's numbering).
        stream: u8,
        /// Which check.
        kind: E2eKind,
    },
    /// A drive's fault code.
    Drive {
        /// Joint index.
        joint: u8,
        /// Vendor fault code.
        code: u32,
    },
    /// A bus.
    Bus {
        /// Bus index.
        bus: u8,
    },
    /// A stall of the control loop: how late the tick ran past the first deadline it missed,
    /// against the overrun tolerance, ms.
    Stall {
        /// The stall, ms.
        late_ms: f64,
        /// The tolerance, ms.
        limit_ms: f64,
    },
    /// A value that is not a number, or infinite, of a joint when `joint` is given.
    NotFinite {
        /// Joint index, if the value is a joint's.
        joint: Option<u8>,
        /// What it should have measured.
        quantity: Quantity,
        /// The value (NaN or ±∞).
        value: f64,
    },
    /// A received frame refused for the value of one of its signals: not finite, outside the
    /// DBC range, or an enumeration value with no meaning.
    Signal {
        /// Stream index (the runtime's numbering).
        stream: u8,
        /// The signal, an index into the stream's DBC message's signals.
        signal: u16,
        /// The decoded value (NaN when the signal is absent from the frame).
        value: f64,
    },
    /// An encoder that stands still while its drive reports motion (encoder against drive).
    Plausibility {
        /// Joint index.
        joint: u8,
        /// The encoder's position, unchanged for `ticks` ticks, rad.
        q_rad: f64,
        /// The position the drive reported last, rad.
        drive_q_rad: f64,
        /// The velocity the drive reported last, rad/s.
        drive_qd_rad_s: f64,
        /// The speed above which a still encoder is implausible, rad/s.
        limit_rad_s: f64,
        /// Ticks the encoder's position has not changed.
        ticks: u32,
    },
    /// The IMU disagrees with the encoders and the kinematics at its link (`fusion::imu_check`):
    /// encoder slip or a broken IMU.
    Imu {
        /// The tilt residual (rad) tripped; else the rate residual (rad/s).
        tilt: bool,
        /// The IMU's link (0: the base).
        link: u8,
        /// The residual at the decision.
        value: f64,
        /// Its threshold.
        limit: f64,
        /// Bit j: joint j's axis explains the residual.
        joints: u16,
        /// How long it lasted, ms.
        duration_ms: f64,
    },
}

/// Fault class plus detail.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cause {
    /// The class.
    pub class: FaultClass,
    /// The detail.
    pub detail: FaultDetail,
}

impl Cause {
    /// What the detail's `value` and `limit` measure, where that is known; `None` for no
    /// value, a signal (its unit is the DBC's), and the scalars whose class does not say (a
    /// negative tool speed and an implausible separation are both `out_of_range`).
    pub fn quantity(&self) -> Option<Quantity> {
        use FaultClass as C;
        match self.detail {
            FaultDetail::Joint { .. } => match self.class {
                C::HardPositionLimit | C::SoftPositionLimit | C::StandstillLost => {
                    Some(Quantity::Position)
                }
                // `out_of_range` on a joint: a velocity beyond the plausible one.
                C::VelocityLimit | C::OutOfRange => Some(Quantity::Velocity),
                C::AccelerationLimit => Some(Quantity::Acceleration),
                C::TorqueLimit | C::Collision => Some(Quantity::Torque),
                C::Frozen => Some(Quantity::Ticks),
                _ => None,
            },
            FaultDetail::Value { .. } => match self.class {
                C::ReducedSpeed => Some(Quantity::Speed),
                C::Separation => Some(Quantity::Distance),
                C::ContactForce => Some(Quantity::Force),
                C::StopTimeout => Some(Quantity::Duration),
                C::LoopOverrun => Some(Quantity::Count),
                _ => None,
            },
            FaultDetail::Region { pressure, .. } => Some(if pressure {
                Quantity::Pressure
            } else {
                Quantity::Force
            }),
            FaultDetail::Stream { .. } | FaultDetail::Stall { .. } => Some(Quantity::Duration),
            FaultDetail::NotFinite { quantity, .. } => Some(quantity),
            FaultDetail::Plausibility { .. } => Some(Quantity::Velocity),
            FaultDetail::Imu { tilt: true, .. } => Some(Quantity::Position),
            FaultDetail::Imu { tilt: false, .. } => Some(Quantity::Velocity),
            FaultDetail::None
            | FaultDetail::E2e { .. }
            | FaultDetail::Drive { .. }
            | FaultDetail::Bus { .. }
            | FaultDetail::Signal { .. } => None,
        }
    }
}

/// The cause with indices (`joint[1]`, `stream[6]`, 0-based as in the config's keys) and its
/// values rounded to their resolution. Allocates nothing; `gateway::describe` gives the same
/// with names.
impl fmt::Display for Cause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.class.name())?;
        let q = self.quantity();
        let v = |x: f64| shown(x, q);
        match self.detail {
            FaultDetail::None => Ok(()),
            FaultDetail::Joint {
                joint,
                value,
                limit,
            } => write!(f, ": joint[{joint}] at {} (limit {})", v(value), v(limit)),
            FaultDetail::Value { value, limit } => {
                write!(f, ": {} (limit {})", v(value), v(limit))
            }
            FaultDetail::Region {
                region,
                value,
                limit,
                ..
            } => write!(f, ": {region:?} {} (limit {})", v(value), v(limit)),
            FaultDetail::Stream { stream, age_ns } if age_ns == u64::MAX => {
                write!(f, ": stream[{stream}] never received")
            }
            FaultDetail::Stream { stream, age_ns } => {
                write!(f, ": stream[{stream}] age {}", v(age_ns as f64 * 1e-6))
            }
            FaultDetail::E2e { stream, kind } => {
                write!(f, ": stream[{stream}] {}", kind.words())
            }
            FaultDetail::Drive { joint, code } => {
                write!(f, ": joint[{joint}] drive fault code {code}")
            }
            FaultDetail::Bus { bus } => write!(f, ": bus[{bus}]"),
            FaultDetail::Stall { late_ms, limit_ms } => {
                write!(f, ": a stall of {} (limit {})", v(late_ms), v(limit_ms))
            }
            FaultDetail::NotFinite {
                joint,
                quantity,
                value,
            } => {
                f.write_str(": ")?;
                if let Some(j) = joint {
                    write!(f, "joint[{j}] ")?;
                }
                write!(f, "{} is {value}", quantity.name())
            }
            FaultDetail::Signal {
                stream,
                signal,
                value,
            } => write!(f, ": stream[{stream}] signal[{signal}] = {value}"),
            FaultDetail::Plausibility {
                joint,
                q_rad,
                drive_q_rad,
                drive_qd_rad_s,
                limit_rad_s,
                ticks,
            } => {
                let pos = |x| shown(x, Some(Quantity::Position));
                write!(
                    f,
                    ": joint[{joint}] encoder unchanged at {} for {ticks} ticks while the drive \
                     reports {} at {} (limit {})",
                    pos(q_rad),
                    pos(drive_q_rad),
                    v(drive_qd_rad_s),
                    v(limit_rad_s)
                )
            }
            FaultDetail::Imu {
                tilt,
                link,
                value,
                limit,
                joints,
                duration_ms,
            } => {
                let what = if tilt { "tilt" } else { "rate" };
                write!(
                    f,
                    ": IMU on link {link}: {what} residual {} (limit {}) for {duration_ms} ms, \
                     joints {joints:#b}: encoder slip or a broken IMU",
                    v(value),
                    v(limit)
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_rounded_to_their_resolution() {
        assert_eq!(Quantity::Position.round(-3.1812353813815224), -3.1812);
        assert_eq!(Quantity::Velocity.round(3.1500000000000004), 3.15);
        assert_eq!(Quantity::Torque.round(16.078119080239006), 16.08);
        assert_eq!(Quantity::Ticks.round(21.0), 21.0);
        assert!(Quantity::Torque.round(f64::NAN).is_nan());
        assert_eq!(round_to(1e300, 4), 1e300);
        assert_eq!(round_to(f64::INFINITY, 2), f64::INFINITY);
        assert_eq!(decimals_for_step(0.002), 3);
        assert_eq!(decimals_for_step(0.001), 3);
        assert_eq!(decimals_for_step(0.00038147554741741054), 4);
        assert_eq!(decimals_for_step(0.014652014652014652), 2);
        assert_eq!(decimals_for_step(1.0), 0);
        assert_eq!(decimals_for_step(10.0), 0);
        assert_eq!(decimals_for_step(0.0), 6);
        assert_eq!(decimals_for_step(f64::NAN), 6);
        assert_eq!(decimals_for_step(1e-30), 12);
    }

    #[test]
    fn the_display_rounds_and_names_indices() {
        let c = |class, detail| Cause { class, detail }.to_string();
        assert_eq!(
            c(
                FaultClass::VelocityLimit,
                FaultDetail::Joint {
                    joint: 1,
                    value: -3.1812353813815224,
                    limit: 3.1500000000000004
                }
            ),
            "velocity_limit: joint[1] at -3.181 rad/s (limit 3.150 rad/s)"
        );
        assert_eq!(
            c(
                FaultClass::Stale,
                FaultDetail::Stream {
                    stream: 0,
                    age_ns: 8_861_234
                }
            ),
            "stale: stream[0] age 8.86 ms"
        );
        assert_eq!(
            c(
                FaultClass::NonFinite,
                FaultDetail::NotFinite {
                    joint: Some(0),
                    quantity: Quantity::Torque,
                    value: f64::NAN
                }
            ),
            "non_finite: joint[0] torque is NaN"
        );
        assert_eq!(
            c(
                FaultClass::E2e,
                FaultDetail::E2e {
                    stream: 3,
                    kind: E2eKind::Crc
                }
            ),
            "e2e: stream[3] CRC mismatch"
        );
        assert_eq!(
            c(
                FaultClass::Plausibility,
                FaultDetail::Plausibility {
                    joint: 1,
                    q_rad: 0.5,
                    drive_q_rad: 0.52346,
                    drive_qd_rad_s: 1.0004,
                    limit_rad_s: 0.05,
                    ticks: 21
                }
            ),
            "plausibility: joint[1] encoder unchanged at 0.5000 rad for 21 ticks while the \
             drive reports 0.5235 rad at 1.000 rad/s (limit 0.050 rad/s)"
        );
        // A scalar whose class does not say its unit: 4 decimals, no unit.
        assert_eq!(
            c(
                FaultClass::OutOfRange,
                FaultDetail::Value {
                    value: -0.123456,
                    limit: 0.25
                }
            ),
            "out_of_range: -0.1235 (limit 0.2500)"
        );
    }
}
