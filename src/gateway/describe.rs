//! Stop causes for people and programs: a [`Cause`]'s indices resolved to the config's joint
//! and bus names and to the device layer's streams (role name and DBC message), its values
//! rounded to their resolution (`safety::Quantity`; a DBC signal to its scale). The
//! supervisor's causes stay fixed data; this runs where a cause leaves the gateway (the run's
//! summary, the recording's `/safety/events`), and allocates.
//!
//! The text reads `CLASS: WHAT`, e.g. `velocity_limit: elbow at -3.181 rad/s (limit
//! 3.150 rad/s) from encoder2 (Encoder_J2)` or `out_of_range: imu (ImuAccel) AccX = -65.536
//! m/s^2 (range -65.534 to 65.534 m/s^2)`; [`CauseFields`] carries the same as typed fields.

use std::fmt::Write as _;

use serde::Serialize;

use crate::devices::{DeviceLayer, DriveFaultCode, StreamId, StreamKind};
use crate::safety::{Cause, FaultClass, FaultDetail, Quantity, decimals_for_step, round_to};

/// A cause's typed fields (`null` where one does not apply).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CauseFields {
    /// The stream's role name (`encoder2`, `status1`, `imu`, `heartbeat1`: as `--fault`
    /// targets name them).
    pub stream: Option<String>,
    /// The stream's DBC message.
    pub message: Option<String>,
    /// The DBC signal whose value was refused.
    pub signal: Option<String>,
    /// The joint's config name.
    pub joint: Option<String>,
    /// The bus's config name.
    pub bus: Option<String>,
    /// The body region of a PFL contact (snake_case, as in the config).
    pub region: Option<String>,
    /// Which E2E check failed: `crc`, `counter`, `length`, `assembly`, `data_id`.
    pub check: Option<&'static str>,
    /// A drive's fault code.
    pub code: Option<u32>,
    /// The value that tripped the check, rounded to its resolution.
    pub value: Option<f64>,
    /// The limit it was checked against (for a signal: the DBC range bound it crossed).
    pub limit: Option<f64>,
    /// The unit of `value` and `limit` (a signal's is the DBC's).
    pub unit: Option<String>,
}

/// A cause in words and as fields.
#[derive(Debug, Clone, PartialEq)]
pub struct Described {
    /// One line for a person.
    pub text: String,
    /// The same for a program.
    pub fields: CauseFields,
}

/// What the names are resolved against.
#[derive(Debug, Clone, Copy)]
pub struct Names<'a> {
    /// The device layer (its stream table and DBC messages).
    pub dev: &'a DeviceLayer,
    /// The joints' config names, in order.
    pub joints: &'a [String],
    /// The buses' config names, in order.
    pub buses: &'a [String],
}

/// A stream's role, message and joint.
struct StreamName {
    role: String,
    message: String,
    joint: Option<usize>,
}

impl Names<'_> {
    fn joint(&self, j: usize) -> String {
        self.joints
            .get(j)
            .cloned()
            .unwrap_or_else(|| format!("joint[{j}]"))
    }

    fn bus(&self, b: usize) -> String {
        self.buses
            .get(b)
            .cloned()
            .unwrap_or_else(|| format!("bus[{b}]"))
    }

    fn stream(&self, id: usize) -> StreamName {
        let info = u16::try_from(id)
            .ok()
            .and_then(|i| self.dev.stream_info(StreamId(i)));
        match info {
            Some(i) => StreamName {
                role: i.kind.to_string(),
                message: i.message.to_string(),
                joint: i.kind.joint(),
            },
            None => StreamName {
                role: format!("stream[{id}]"),
                message: "?".into(),
                joint: None,
            },
        }
    }

    /// The stream of `kind`, by index.
    fn stream_of(&self, kind: StreamKind) -> Option<usize> {
        self.dev.stream(kind).map(|s| usize::from(s.0))
    }
}

/// A value shown to `decimals` with its unit.
fn show(v: f64, decimals: usize, unit: &str) -> String {
    let mut s = if v.is_finite() {
        format!("{:.*}", decimals, round_to(v, decimals))
    } else {
        v.to_string()
    };
    if !unit.is_empty() {
        s.push(' ');
        s.push_str(unit);
    }
    s
}

/// The stream a joint quantity of `class` is read from, if one sensor gives it.
fn joint_source(class: FaultClass, joint: usize) -> Option<StreamKind> {
    use FaultClass as C;
    match class {
        C::HardPositionLimit
        | C::SoftPositionLimit
        | C::VelocityLimit
        | C::AccelerationLimit
        | C::OutOfRange
        | C::Frozen
        | C::StandstillLost => Some(StreamKind::Encoder { joint }),
        C::TorqueLimit => Some(StreamKind::JointTorque { joint }),
        _ => None,
    }
}

/// `cause` with its names resolved against `names`.
pub fn describe(cause: &Cause, names: &Names<'_>) -> Described {
    let q = cause.quantity();
    let mut w = Words {
        names,
        class: cause.class,
        fields: CauseFields {
            unit: q
                .filter(|q| *q != Quantity::Count)
                .map(|q| q.unit().to_string()),
            ..CauseFields::default()
        },
        decimals: q.map_or(4, Quantity::decimals),
        unit: q.map_or("", Quantity::unit),
    };
    let what = w.what(cause.detail);
    let text = if what.is_empty() {
        cause.class.name().to_string()
    } else {
        format!("{}: {what}", cause.class.name())
    };
    Described {
        text,
        fields: w.fields,
    }
}

/// One cause being put into words and fields.
struct Words<'a> {
    names: &'a Names<'a>,
    class: FaultClass,
    fields: CauseFields,
    /// Of the cause's quantity.
    decimals: usize,
    unit: &'static str,
}

impl Words<'_> {
    /// A value of the cause's quantity, for the text.
    fn v(&self, x: f64) -> String {
        show(x, self.decimals, self.unit)
    }

    /// The value and limit fields, rounded (`null` when not finite).
    fn set_value(&mut self, value: f64, limit: Option<f64>) {
        self.fields.value = finite(round_to(value, self.decimals));
        self.fields.limit = limit.and_then(|l| finite(round_to(l, self.decimals)));
    }

    /// Fills the fields with a stream's names (and its joint's); returns `role (Message)`,
    /// after `joint: ` when `with_joint` and the stream is a joint's.
    fn stream(&mut self, id: usize, with_joint: bool) -> String {
        let s = self.names.stream(id);
        let mut text = String::new();
        if let Some(j) = s.joint {
            let name = self.names.joint(j);
            if with_joint {
                text = format!("{name}: ");
            }
            self.fields.joint = Some(name);
        }
        let _ = write!(text, "{} ({})", s.role, s.message);
        self.fields.stream = Some(s.role);
        self.fields.message = Some(s.message);
        text
    }

    /// The stream of `kind` as in [`Self::stream`], or the kind's role name when the config
    /// has no such stream.
    fn stream_of(&mut self, kind: StreamKind, with_joint: bool) -> Option<String> {
        let id = self.names.stream_of(kind)?;
        Some(self.stream(id, with_joint))
    }

    /// The words after `class: `.
    fn what(&mut self, detail: FaultDetail) -> String {
        match detail {
            FaultDetail::None => self.no_detail(),
            FaultDetail::Joint {
                joint,
                value,
                limit,
            } => self.joint_limit(usize::from(joint), value, limit),
            FaultDetail::Value { value, limit } => self.scalar(value, limit),
            FaultDetail::Region {
                region,
                value,
                limit,
                ..
            } => {
                self.set_value(value, Some(limit));
                let r = snake_case(&format!("{region:?}"));
                let s = format!("{r} {} (limit {})", self.v(value), self.v(limit));
                self.fields.region = Some(r);
                s
            }
            FaultDetail::Stream { stream, age_ns } => self.stream_age(usize::from(stream), age_ns),
            FaultDetail::E2e { stream, kind } => {
                self.fields.check = Some(kind.name());
                let s = self.stream(usize::from(stream), true);
                format!("{s}: {}", kind.words())
            }
            FaultDetail::Drive { joint, code } => self.drive_fault(usize::from(joint), code),
            FaultDetail::Stall { late_ms, limit_ms } => {
                self.set_value(late_ms, Some(limit_ms));
                format!(
                    "the control loop stalled {} (limit {})",
                    self.v(late_ms),
                    self.v(limit_ms)
                )
            }
            FaultDetail::Bus { bus } => {
                let b = self.names.bus(usize::from(bus));
                self.fields.bus = Some(b.clone());
                format!("bus {b}")
            }
            FaultDetail::NotFinite {
                joint,
                quantity,
                value,
            } => match joint {
                Some(j) => {
                    let j = self.names.joint(usize::from(j));
                    self.fields.joint = Some(j.clone());
                    format!("{j} {} is {value}", quantity.name())
                }
                None => format!("{} is {value}", quantity.name()),
            },
            FaultDetail::Signal {
                stream,
                signal,
                value,
            } => self.signal(usize::from(stream), usize::from(signal), value),
            FaultDetail::Plausibility { .. } => self.plausibility(detail),
            FaultDetail::Imu { value, limit, .. } => {
                self.set_value(value, Some(limit));
                let (text, joint) = super::imu::words(&detail, self.names.joints, |x| self.v(x));
                self.fields.joint = joint;
                text
            }
        }
    }

    /// An encoder against its drive: the fields name the encoder, the text both.
    fn plausibility(&mut self, detail: FaultDetail) -> String {
        let FaultDetail::Plausibility {
            joint,
            q_rad,
            drive_q_rad,
            drive_qd_rad_s,
            limit_rad_s,
            ticks,
        } = detail
        else {
            return String::new();
        };
        self.set_value(drive_qd_rad_s, Some(limit_rad_s));
        let j = usize::from(joint);
        // The drive's names go into the text only.
        let drive = Words {
            fields: CauseFields::default(),
            ..*self
        }
        .stream_of(StreamKind::DriveStatus { joint: j }, false)
        .unwrap_or_else(|| format!("status{}", j + 1));
        let encoder = self
            .stream_of(StreamKind::Encoder { joint: j }, true)
            .unwrap_or_else(|| format!("{}: encoder{}", self.names.joint(j), j + 1));
        self.fields.joint = Some(self.names.joint(j));
        let pos = |x| show(x, Quantity::Position.decimals(), Quantity::Position.unit());
        format!(
            "{encoder} unchanged at {} for {ticks} ticks while {drive} reports {} at {} \
             (limit {})",
            pos(q_rad),
            pos(drive_q_rad),
            self.v(drive_qd_rad_s),
            self.v(limit_rad_s)
        )
    }

    /// A cause without detail: the E-stop names its stream.
    fn no_detail(&mut self) -> String {
        match self.class {
            FaultClass::EStop => self
                .stream_of(StreamKind::EStop, false)
                .map_or_else(String::new, |s| format!("{s} pressed")),
            _ => String::new(),
        }
    }

    /// A joint quantity against its limit, with the stream it is read from.
    fn joint_limit(&mut self, j: usize, value: f64, limit: f64) -> String {
        self.set_value(value, Some(limit));
        let mut s = format!(
            "{} at {} (limit {})",
            self.names.joint(j),
            self.v(value),
            self.v(limit)
        );
        if let Some(src) = joint_source(self.class, j).and_then(|k| self.stream_of(k, false)) {
            let _ = write!(s, " from {src}");
        }
        self.fields.joint = Some(self.names.joint(j));
        s
    }

    /// A scalar against its limit, with what it is and the stream it is read from.
    fn scalar(&mut self, value: f64, limit: f64) -> String {
        self.set_value(value, Some(limit));
        let (what, source) = match self.class {
            FaultClass::ReducedSpeed => ("tool speed ", None),
            FaultClass::Separation => ("separation ", Some(StreamKind::Distance)),
            FaultClass::ContactForce => ("force ", Some(StreamKind::FtForce)),
            FaultClass::StopTimeout => ("not at standstill after ", None),
            FaultClass::LoopOverrun => ("late ticks in a row: ", None),
            _ => ("", None),
        };
        let mut s = format!("{what}{} (limit {})", self.v(value), self.v(limit));
        if let Some(src) = source.and_then(|k| self.stream_of(k, false)) {
            let _ = write!(s, " from {src}");
        }
        s
    }

    /// A stream's age against its freshness bound, or a stream never received.
    fn stream_age(&mut self, id: usize, age_ns: u64) -> String {
        let s = self.stream(id, true);
        if age_ns == u64::MAX {
            self.fields.unit = None;
            return format!("{s} never received");
        }
        let bound = u16::try_from(id)
            .ok()
            .and_then(|i| self.names.dev.freshness_bound_ns(StreamId(i)))
            .map(|b| b as f64 * 1e-6);
        let age = age_ns as f64 * 1e-6;
        self.set_value(age, bound);
        match bound {
            Some(b) => format!("{s} {} old (limit {})", self.v(age), self.v(b)),
            None => format!("{s} {} old", self.v(age)),
        }
    }

    /// A drive's fault code, by its DBC name.
    fn drive_fault(&mut self, j: usize, code: u32) -> String {
        self.fields.code = Some(code);
        let name = DriveFaultCode::from_number(code)
            .name()
            .unwrap_or("an unknown fault");
        let status = self
            .stream_of(StreamKind::DriveStatus { joint: j }, false)
            .map_or_else(String::new, |s| s + " ");
        self.fields.joint = Some(self.names.joint(j));
        // A profile drive's own name for it (docs/drives.md).
        let vendor = self
            .names
            .dev
            .drive_vendor_fault(j)
            .filter(|v| v.class.number() == code)
            .map_or_else(String::new, |v| {
                format!(": the drive's \"{}\" (code {:#x})", v.name, v.code)
            });
        format!(
            "{}: {status}reports {name} (code {code}){vendor}",
            self.names.joint(j)
        )
    }

    /// A refused signal value: the value against the DBC range it left.
    fn signal(&mut self, stream: usize, signal: usize, value: f64) -> String {
        let s = self.stream(stream, true);
        let sig = u16::try_from(stream)
            .ok()
            .and_then(|i| self.names.dev.signal(StreamId(i), signal));
        let Some(sig) = sig else {
            return format!("{s} signal[{signal}] = {value}");
        };
        let d = decimals_for_step(sig.factor);
        let unit = sig.unit.as_str();
        self.fields.signal = Some(sig.name.clone());
        self.fields.unit = Some(unit.to_string()).filter(|u| !u.is_empty());
        if !value.is_finite() {
            return format!("{s} {} is {value}", sig.name);
        }
        self.fields.value = Some(round_to(value, d));
        let mut text = format!("{s} {} = {}", sig.name, show(value, d, unit));
        let crossed = match (sig.min, sig.max) {
            (Some(lo), _) if value < lo => Some(lo),
            (_, Some(hi)) if value > hi => Some(hi),
            _ => None,
        };
        self.fields.limit = crossed.map(|l| round_to(l, d));
        match (sig.min, sig.max) {
            (Some(lo), Some(hi)) if crossed.is_some() => {
                let _ = write!(
                    text,
                    " (range {} to {})",
                    show(lo, d, ""),
                    show(hi, d, unit)
                );
            }
            _ if !sig.choices.is_empty() => text.push_str(" (no such choice)"),
            _ => {}
        }
        text
    }
}

/// `x` when it is finite.
fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// `IndexFingerPad` → `index_finger_pad`.
fn snake_case(camel: &str) -> String {
    let mut out = String::with_capacity(camel.len() + 4);
    for (i, c) in camel.chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.push(c.to_ascii_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::{BodyRegion, E2eKind};

    /// The shipped config's device layer, joint and bus names.
    fn shipped() -> (DeviceLayer, Vec<String>, Vec<String>) {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let loaded = crate::config::load(&root.join("config/gateway.toml")).expect("config");
        let db = loaded.database().expect("dbc");
        let config = crate::config::validate(&loaded).expect("valid");
        let dev = DeviceLayer::new(&config.roles, &db).expect("devices");
        let joints = loaded.file.joints.iter().map(|j| j.name.clone()).collect();
        let buses = loaded.file.buses.iter().map(|b| b.name.clone()).collect();
        (dev, joints, buses)
    }

    fn id(dev: &DeviceLayer, kind: StreamKind) -> u8 {
        dev.stream(kind).map(|s| s.0 as u8).expect("stream")
    }

    #[test]
    fn names_and_rounded_values() {
        let (dev, joints, buses) = shipped();
        let names = Names {
            dev: &dev,
            joints: &joints,
            buses: &buses,
        };
        let d = |class, detail| describe(&Cause { class, detail }, &names);

        let v = d(
            FaultClass::VelocityLimit,
            FaultDetail::Joint {
                joint: 1,
                value: -3.1812353813815224,
                limit: 3.1500000000000004,
            },
        );
        assert_eq!(
            v.text,
            "velocity_limit: elbow at -3.181 rad/s (limit 3.150 rad/s) from encoder2 (Encoder_J2)"
        );
        assert_eq!(v.fields.joint.as_deref(), Some("elbow"));
        assert_eq!(v.fields.stream.as_deref(), Some("encoder2"));
        assert_eq!(v.fields.message.as_deref(), Some("Encoder_J2"));
        assert_eq!((v.fields.value, v.fields.limit), (Some(-3.181), Some(3.15)));
        assert_eq!(v.fields.unit.as_deref(), Some("rad/s"));

        let enc1 = id(&dev, StreamKind::Encoder { joint: 0 });
        let s = d(
            FaultClass::Stale,
            FaultDetail::Stream {
                stream: enc1,
                age_ns: 28_861_234,
            },
        );
        assert_eq!(
            s.text,
            "stale: shoulder: encoder1 (Encoder_J1) 28.86 ms old (limit 20.00 ms)"
        );
        assert_eq!((s.fields.value, s.fields.limit), (Some(28.86), Some(20.0)));

        let gyro = id(&dev, StreamKind::ImuGyro);
        let n = d(
            FaultClass::NeverReceived,
            FaultDetail::Stream {
                stream: gyro,
                age_ns: u64::MAX,
            },
        );
        assert_eq!(n.text, "never_received: imu (ImuGyro) never received");
        assert_eq!((n.fields.value, n.fields.unit), (None, None));

        let torque2 = id(&dev, StreamKind::JointTorque { joint: 1 });
        let e = d(
            FaultClass::E2e,
            FaultDetail::E2e {
                stream: torque2,
                kind: E2eKind::Counter,
            },
        );
        assert_eq!(
            e.text,
            "e2e: elbow: torque2 (JointTorque_J2): alive counter out of sequence"
        );
        assert_eq!(e.fields.check, Some("counter"));

        let c = d(
            FaultClass::Collision,
            FaultDetail::Joint {
                joint: 0,
                value: 16.078119080239006,
                limit: 12.0,
            },
        );
        assert_eq!(c.text, "collision: shoulder at 16.08 N·m (limit 12.00 N·m)");
        assert_eq!(c.fields.stream, None);

        let df = d(
            FaultClass::DriveFault,
            FaultDetail::Drive { joint: 0, code: 2 },
        );
        assert_eq!(
            df.text,
            "drive_fault: shoulder: status1 (DriveStatus_J1) reports OverTemperature (code 2)"
        );
        assert_eq!(df.fields.code, Some(2));

        let b = d(FaultClass::BusOff, FaultDetail::Bus { bus: 0 });
        assert_eq!(b.text, "bus_off: bus robot");
        assert_eq!(b.fields.bus.as_deref(), Some("robot"));

        let p = d(
            FaultClass::Pfl,
            FaultDetail::Region {
                region: BodyRegion::IndexFingerPad,
                value: 150.04,
                limit: 140.0,
                pressure: false,
            },
        );
        assert_eq!(p.text, "pfl: index_finger_pad 150.0 N (limit 140.0 N)");
        assert_eq!(p.fields.region.as_deref(), Some("index_finger_pad"));

        let es = d(FaultClass::EStop, FaultDetail::None);
        assert_eq!(es.text, "estop: estop (EStop) pressed");
        let t = d(FaultClass::StandstillLost, FaultDetail::None);
        assert_eq!(t.text, "standstill_lost");
    }

    #[test]
    fn refused_values_and_plausibility() {
        let (dev, joints, buses) = shipped();
        let names = Names {
            dev: &dev,
            joints: &joints,
            buses: &buses,
        };
        let d = |class, detail| describe(&Cause { class, detail }, &names);
        let accel = id(&dev, StreamKind::ImuAccel);
        let o = d(
            FaultClass::OutOfRange,
            FaultDetail::Signal {
                stream: accel,
                signal: 0,
                value: -65.536,
            },
        );
        assert_eq!(
            o.text,
            "out_of_range: imu (ImuAccel) AccX = -65.536 m/s^2 (range -65.534 to 65.534 m/s^2)"
        );
        assert_eq!(o.fields.stream.as_deref(), Some("imu"));
        assert_eq!(o.fields.signal.as_deref(), Some("AccX"));
        assert_eq!(
            (o.fields.value, o.fields.limit),
            (Some(-65.536), Some(-65.534))
        );
        assert_eq!(o.fields.unit.as_deref(), Some("m/s^2"));

        let nf = d(
            FaultClass::NonFinite,
            FaultDetail::Signal {
                stream: accel,
                signal: 1,
                value: f64::NAN,
            },
        );
        assert_eq!(nf.text, "non_finite: imu (ImuAccel) AccY is NaN");
        assert_eq!(nf.fields.value, None);

        let j = d(
            FaultClass::NonFinite,
            FaultDetail::NotFinite {
                joint: Some(1),
                quantity: Quantity::Velocity,
                value: f64::INFINITY,
            },
        );
        assert_eq!(j.text, "non_finite: elbow velocity is inf");

        let pl = d(
            FaultClass::Plausibility,
            FaultDetail::Plausibility {
                joint: 1,
                q_rad: 0.016812,
                drive_q_rad: 0.01664,
                drive_qd_rad_s: -0.79912,
                limit_rad_s: 0.05,
                ticks: 3,
            },
        );
        assert_eq!(
            pl.text,
            "plausibility: elbow: encoder2 (Encoder_J2) unchanged at 0.0168 rad for 3 ticks \
             while status2 (DriveStatus_J2) reports 0.0166 rad at -0.799 rad/s (limit 0.050 rad/s)"
        );
        assert_eq!(pl.fields.stream.as_deref(), Some("encoder2"));
        assert_eq!(pl.fields.joint.as_deref(), Some("elbow"));
        assert_eq!(
            (pl.fields.value, pl.fields.limit),
            (Some(-0.799), Some(0.05))
        );

        // Indices nothing has: named by index, never a panic.
        let x = d(
            FaultClass::Stale,
            FaultDetail::Stream {
                stream: 200,
                age_ns: 1,
            },
        );
        assert!(x.text.starts_with("stale: stream[200] (?)"), "{}", x.text);
        let y = d(
            FaultClass::TorqueLimit,
            FaultDetail::Joint {
                joint: 9,
                value: 1.0,
                limit: 0.5,
            },
        );
        assert_eq!(
            y.text,
            "torque_limit: joint[9] at 1.00 N·m (limit 0.50 N·m)"
        );
        let z = d(
            FaultClass::OutOfRange,
            FaultDetail::Signal {
                stream: accel,
                signal: 99,
                value: 1.0,
            },
        );
        assert_eq!(z.text, "out_of_range: imu (ImuAccel) signal[99] = 1");
    }

    #[test]
    fn snake_case_names() {
        assert_eq!(snake_case("IndexFingerPad"), "index_finger_pad");
        assert_eq!(snake_case("Palm"), "palm");
    }
}
