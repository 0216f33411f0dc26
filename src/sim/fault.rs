//! Fault injection: the `--fault SPEC` grammar and the typed [`Fault`] that tests build directly.
//!
//! A SPEC is `KIND[:TARGET[:ARG]][@START_S[+DURATION_S]]` (docs/ARCHITECTURE.md, "Command
//! line"), times in seconds from the start of the simulation; without `+DURATION_S` the fault
//! lasts to the end.
//!
//! | SPEC | effect |
//! | --- | --- |
//! | `drop:STREAM` | the stream sends nothing |
//! | `delay:STREAM:MS` | every frame of the stream reaches the bus MS milliseconds late |
//! | `freeze:STREAM` | stuck values; alive counter and CRC stay good |
//! | `nan:STREAM` | the stream's values carry the invalid raw pattern (robot.dbc has no float signals): the most negative raw value of a signed signal, all ones of an unsigned one; out of the DBC range only where the range leaves that value out (in robot.dbc: the IMU's signals) |
//! | `range:STREAM` | the values are beyond the DBC's `[min\|max]` where the bit width allows it; where the DBC range spans the whole width (most robot.dbc measurements) they are stuck at the width's maximum, a saturated sensor |
//! | `counter:STREAM` | the alive counter jumps by 2 instead of 1 |
//! | `crc:STREAM` | the CRC byte is wrong (XOR 0x5A) |
//! | `errors` | bus error frames (form errors, error counters at warning level) every 10 ms |
//! | `passive` | an error-passive report (TX error counter 128); error-active again at the end |
//! | `busoff` | a bus-off report; the robot sends nothing until the end, then "restarted" |
//! | `drivefault:jointN[:CODE]` | drive N faults with CODE (a number or a `Fault_Jn` choice name; default OverCurrent) and stays faulted while active |
//! | `estop` | the E-stop button is pressed (Pressed = 1, PressedInv = 0) |
//! | `human:DIST_M` | a person walks (1.6 m/s) from far away to be at DIST_M metres at the start (setting off at the simulation's start at the latest), stays, and walks away again at the end |
//! | `contact:FORCE_N` | a force of FORCE_N newtons pushes on the tool along the base frame's −x |
//! | `slip:encoderN:COUNTS` | encoder N jumps by COUNTS (an integer, may be negative) and stays offset while active: a slipped coupling |
//! | `stuck:gyro` | the gyro repeats its last values (alive counter and CRC good) while the accelerometer stays live |
//! | `push:FX,FY,FZ` | a hand pushes the tool with the force (FX, FY, FZ) N, base frame (hand-guiding) |
//!
//! STREAM is `encoderN`, `torqueN`, `statusN`, `heartbeatN` (N from 1: the joint, or for
//! heartbeats the `[[heartbeat]]` entry), `imu` (accelerometer and gyro frames), `ft` (both
//! halves), `estop` or `distance`.

use std::fmt;

/// A frame stream of the simulated robot, as fault targets name it. Indices are 0-based here
/// and 1-based in text.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SimStream {
    Encoder(usize),
    Torque(usize),
    Status(usize),
    Heartbeat(usize),
    Imu,
    Ft,
    EStop,
    Distance,
}

impl fmt::Display for SimStream {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimStream::Encoder(i) => write!(f, "encoder{}", i + 1),
            SimStream::Torque(i) => write!(f, "torque{}", i + 1),
            SimStream::Status(i) => write!(f, "status{}", i + 1),
            SimStream::Heartbeat(i) => write!(f, "heartbeat{}", i + 1),
            SimStream::Imu => f.write_str("imu"),
            SimStream::Ft => f.write_str("ft"),
            SimStream::EStop => f.write_str("estop"),
            SimStream::Distance => f.write_str("distance"),
        }
    }
}

/// A stream name that does not parse (the name as given).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SimStreamError {
    #[error(
        "stream '{0}' is not one of encoderN, torqueN, statusN, heartbeatN, imu, ft, estop, distance"
    )]
    Unknown(String),
    /// A numbered stream without a number from 1 (`kind` is its name without the number).
    #[error("stream '{stream}': needs a number from 1, e.g. {kind}1")]
    Number { stream: String, kind: String },
}

impl std::str::FromStr for SimStream {
    type Err = SimStreamError;

    fn from_str(s: &str) -> Result<Self, SimStreamError> {
        match s {
            "imu" => return Ok(SimStream::Imu),
            "ft" => return Ok(SimStream::Ft),
            "estop" => return Ok(SimStream::EStop),
            "distance" => return Ok(SimStream::Distance),
            _ => {}
        }
        let split = s.find(|c: char| c.is_ascii_digit()).unwrap_or(s.len());
        let (name, num) = s.split_at(split);
        let mk: fn(usize) -> SimStream = match name {
            "encoder" => SimStream::Encoder,
            "torque" => SimStream::Torque,
            "status" => SimStream::Status,
            "heartbeat" => SimStream::Heartbeat,
            _ => return Err(SimStreamError::Unknown(s.to_string())),
        };
        match num.parse::<usize>() {
            Ok(n) if n >= 1 => Ok(mk(n - 1)),
            _ => Err(SimStreamError::Number {
                stream: s.to_string(),
                kind: name.to_string(),
            }),
        }
    }
}

/// What goes wrong.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InjectedFault {
    /// The stream stops.
    Drop(SimStream),
    /// The stream's frames are late by this many ns.
    Delay(SimStream, u64),
    /// Stuck values, counter and CRC still good.
    Freeze(SimStream),
    /// The invalid raw pattern in the values.
    Nan(SimStream),
    /// Values beyond the DBC range.
    Range(SimStream),
    /// A wrong alive counter.
    Counter(SimStream),
    /// A wrong CRC.
    Crc(SimStream),
    /// Bus error frames at warning level.
    BusErrors,
    /// An error-passive report.
    ErrorPassive,
    /// Bus-off: the robot goes silent.
    BusOff,
    /// A drive fault on joint `joint` (0-based) with this fault code.
    DriveFault { joint: usize, code: u8 },
    /// The E-stop button is pressed.
    EStop,
    /// A person comes to this distance, m.
    Human { distance_m: f64 },
    /// A contact force on the tool, N (along the base frame's −x).
    Contact { force_n: f64 },
    /// Joint `joint`'s encoder (0-based) reads `counts` more than the truth.
    Slip { joint: usize, counts: i64 },
    /// The gyro repeats its last values; the accelerometer stays live.
    StuckGyro,
    /// A hand pushing the tool, N, base frame.
    Push { force_n: [f64; 3] },
}

/// A fault and when it is active, relative to the start of the simulation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fault {
    pub kind: InjectedFault,
    /// Start, ns after the simulation's first step.
    pub start_ns: u64,
    /// How long, ns; `None`: until the end.
    pub duration_ns: Option<u64>,
}

impl Fault {
    /// A fault active from the start to the end.
    pub fn always(kind: InjectedFault) -> Self {
        Fault {
            kind,
            start_ns: 0,
            duration_ns: None,
        }
    }

    /// A fault active from `start_s` on, for `duration_s` if given (seconds).
    pub fn at(kind: InjectedFault, start_s: f64, duration_s: Option<f64>) -> Self {
        Fault {
            kind,
            start_ns: secs_to_ns(start_s),
            duration_ns: duration_s.map(secs_to_ns),
        }
    }

    /// Whether it is active `t_rel_ns` after the start.
    pub fn active(&self, t_rel_ns: u64) -> bool {
        t_rel_ns >= self.start_ns
            && self
                .duration_ns
                .is_none_or(|d| t_rel_ns < self.start_ns.saturating_add(d))
    }

    /// The stream it targets, if any.
    pub fn stream(&self) -> Option<SimStream> {
        match self.kind {
            InjectedFault::Drop(s)
            | InjectedFault::Delay(s, _)
            | InjectedFault::Freeze(s)
            | InjectedFault::Nan(s)
            | InjectedFault::Range(s)
            | InjectedFault::Counter(s)
            | InjectedFault::Crc(s) => Some(s),
            _ => None,
        }
    }
}

fn secs_to_ns(s: f64) -> u64 {
    // Parsing guarantees finite and ≥ 0; the cast saturates anyway.
    (s * 1e9).round() as u64
}

/// A SPEC that does not parse: the whole spec, the bad part and what is wrong with it.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("fault '{spec}': {part}: {what}")]
pub struct FaultSpecError {
    pub spec: String,
    pub part: String,
    pub what: String,
}

/// Fault codes of the drive status frame (robot.dbc `Fault_Jn`), for `drivefault:jointN:NAME`.
pub const DRIVE_FAULT_NAMES: [(&str, u8); 8] = [
    ("OverCurrent", 1),
    ("OverTemperature", 2),
    ("CommandTimeout", 3),
    ("EncoderFault", 4),
    ("UnderVoltage", 5),
    ("TorqueLimit", 6),
    ("OverVoltage", 7),
    ("DriverFault", 8),
];

/// Parses one SPEC (grammar in the module docs).
pub fn parse(spec: &str) -> Result<Fault, FaultSpecError> {
    let (head, time) = match spec.split_once('@') {
        Some((h, t)) => (h, Some(t)),
        None => (spec, None),
    };
    let (start_s, duration_s) = match time {
        None => (0.0, None),
        Some(t) => parse_time(spec, t)?,
    };
    let mut parts = head.split(':');
    let kind_s = parts.next().unwrap_or("");
    let target = parts.next();
    let arg = parts.next();
    let p = Parts { spec, kind_s };
    if let Some(extra) = parts.next() {
        return Err(p.err(extra, "too many ':' parts".into()));
    }
    let kind = parse_kind(&p, target, arg)?;
    Ok(Fault::at(kind, start_s, duration_s))
}

/// An error in `part` of `spec`.
fn spec_err(spec: &str, part: &str, what: String) -> FaultSpecError {
    FaultSpecError {
        spec: spec.to_string(),
        part: part.to_string(),
        what,
    }
}

/// The time part `t` of `spec` (after the '@'): start and duration in seconds.
fn parse_time(spec: &str, t: &str) -> Result<(f64, Option<f64>), FaultSpecError> {
    let (st, du) = match t.split_once('+') {
        Some((a, b)) => (a, Some(b)),
        None => (t, None),
    };
    let secs = |x: &str, what: &str| -> Result<f64, FaultSpecError> {
        match x.parse::<f64>() {
            Ok(v) if (0.0..1e9).contains(&v) => Ok(v),
            _ => Err(spec_err(
                spec,
                x,
                format!("{what} must be a number of seconds ≥ 0, e.g. @2 or @1.5+0.5"),
            )),
        }
    };
    let s = secs(st, "the start")?;
    let d = du.map(|d| secs(d, "the duration")).transpose()?;
    Ok((s, d))
}

/// A SPEC and its kind, for the error messages of its target and argument.
struct Parts<'a> {
    spec: &'a str,
    kind_s: &'a str,
}

impl Parts<'_> {
    fn err(&self, part: &str, what: String) -> FaultSpecError {
        spec_err(self.spec, part, what)
    }

    fn need_stream(&self, t: Option<&str>) -> Result<SimStream, FaultSpecError> {
        let kind_s = self.kind_s;
        let t =
            t.ok_or_else(|| self.err(kind_s, format!("{kind_s} needs a stream: {kind_s}:STREAM")))?;
        t.parse::<SimStream>()
            .map_err(|e| self.err(t, e.to_string()))
    }

    fn no_arg(&self, a: Option<&str>) -> Result<(), FaultSpecError> {
        match a {
            Some(a) => Err(self.err(a, format!("{} takes no argument here", self.kind_s))),
            None => Ok(()),
        }
    }

    fn no_target(&self, t: Option<&str>) -> Result<(), FaultSpecError> {
        match t {
            Some(t) => Err(self.err(t, format!("{} takes no target", self.kind_s))),
            None => Ok(()),
        }
    }

    fn number(&self, t: Option<&str>, what: &str) -> Result<f64, FaultSpecError> {
        let kind_s = self.kind_s;
        let t = t.ok_or_else(|| self.err(kind_s, format!("{kind_s} needs {what}")))?;
        match t.parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
            _ => Err(self.err(t, format!("{what} must be a finite number ≥ 0"))),
        }
    }
}

/// The fault of a kind with its target and argument.
fn parse_kind(
    p: &Parts<'_>,
    target: Option<&str>,
    arg: Option<&str>,
) -> Result<InjectedFault, FaultSpecError> {
    let kind_s = p.kind_s;
    Ok(match kind_s {
        "drop" | "freeze" | "nan" | "range" | "counter" | "crc" => {
            let s = p.need_stream(target)?;
            p.no_arg(arg)?;
            match kind_s {
                "drop" => InjectedFault::Drop(s),
                "freeze" => InjectedFault::Freeze(s),
                "nan" => InjectedFault::Nan(s),
                "range" => InjectedFault::Range(s),
                "counter" => InjectedFault::Counter(s),
                _ => InjectedFault::Crc(s),
            }
        }
        "delay" => {
            let s = p.need_stream(target)?;
            let ms = p.number(arg, "a delay in ms (delay:STREAM:MS)")?;
            if ms > 60_000.0 {
                return Err(p.err(arg.unwrap_or(""), "a delay of at most 60000 ms".into()));
            }
            InjectedFault::Delay(s, (ms * 1e6).round() as u64)
        }
        "errors" | "passive" | "busoff" | "estop" => {
            p.no_target(target)?;
            match kind_s {
                "errors" => InjectedFault::BusErrors,
                "passive" => InjectedFault::ErrorPassive,
                "busoff" => InjectedFault::BusOff,
                _ => InjectedFault::EStop,
            }
        }
        "drivefault" => drive_fault(p, target, arg)?,
        "human" => {
            p.no_arg(arg)?;
            InjectedFault::Human {
                distance_m: p.number(target, "a distance in m (human:0.4)")?,
            }
        }
        "contact" => {
            p.no_arg(arg)?;
            InjectedFault::Contact {
                force_n: p.number(target, "a force in N (contact:50)")?,
            }
        }
        "slip" => slip(p, target, arg)?,
        "stuck" => match target {
            Some("gyro") => {
                p.no_arg(arg)?;
                InjectedFault::StuckGyro
            }
            Some(t) => return Err(p.err(t, "the only stuck sensor is gyro (stuck:gyro)".into())),
            None => return Err(p.err(kind_s, "stuck needs a sensor: stuck:gyro".into())),
        },
        "push" => {
            p.no_arg(arg)?;
            push(p, target)?
        }
        other => return Err(p.err(other, unknown_kind(other))),
    })
}

/// `slip:encoderN:COUNTS`: the joint (1-based in the SPEC) and the jump in counts.
fn slip(
    p: &Parts<'_>,
    target: Option<&str>,
    arg: Option<&str>,
) -> Result<InjectedFault, FaultSpecError> {
    let t = target.ok_or_else(|| {
        p.err(
            p.kind_s,
            "slip needs an encoder and counts: slip:encoder2:500".into(),
        )
    })?;
    let joint = match t.parse::<SimStream>() {
        Ok(SimStream::Encoder(j)) => j,
        _ => return Err(p.err(t, "the target must be encoderN, N from 1".into())),
    };
    let a = arg.ok_or_else(|| p.err(t, "slip needs counts: slip:encoder2:500".into()))?;
    match a.parse::<i64>() {
        Ok(counts) if counts != 0 && counts.unsigned_abs() < 1 << 40 => {
            Ok(InjectedFault::Slip { joint, counts })
        }
        _ => Err(p.err(
            a,
            "the slip must be a whole number of counts, not 0, e.g. 500 or -500".into(),
        )),
    }
}

/// `push:FX,FY,FZ`: three finite forces in N, base frame.
fn push(p: &Parts<'_>, target: Option<&str>) -> Result<InjectedFault, FaultSpecError> {
    let what = "a force FX,FY,FZ in N, base frame (push:0,20,0)";
    let t = target.ok_or_else(|| p.err("push", format!("push needs {what}")))?;
    let mut f = [0.0; 3];
    let mut parts = t.split(',');
    for v in &mut f {
        *v = match parts.next().map(|x| x.trim().parse::<f64>()) {
            Some(Ok(x)) if x.is_finite() && x.abs() <= 1e4 => x,
            _ => return Err(p.err(t, format!("needs {what}, each finite, |F| ≤ 10000"))),
        };
    }
    if parts.next().is_some() {
        return Err(p.err(t, format!("needs three values: {what}")));
    }
    Ok(InjectedFault::Push { force_n: f })
}

/// The fault kinds, in the order of the table in the module docs.
pub const KINDS: [&str; 17] = [
    "drop",
    "delay",
    "freeze",
    "nan",
    "range",
    "counter",
    "crc",
    "errors",
    "passive",
    "busoff",
    "drivefault",
    "estop",
    "human",
    "contact",
    "slip",
    "stuck",
    "push",
];

/// What is wrong with an unknown kind: the known ones, and the one meant when it differs only
/// in case, `-` or `_` (`drive-fault`, `BusOff`).
fn unknown_kind(kind: &str) -> String {
    let plain: String = kind
        .chars()
        .filter(|c| !matches!(c, '-' | '_'))
        .map(|c| c.to_ascii_lowercase())
        .collect();
    let mut what = format!("unknown kind; one of {}", KINDS.join(", "));
    if let Some(k) = KINDS.iter().find(|k| **k == plain) {
        what.push_str(&format!(" (did you mean {k}?)"));
    }
    what
}

/// `drivefault:jointN[:CODE]`: the joint (1-based in the SPEC) and the code, a number or a
/// name of [`DRIVE_FAULT_NAMES`] (1 when omitted).
fn drive_fault(
    p: &Parts<'_>,
    target: Option<&str>,
    arg: Option<&str>,
) -> Result<InjectedFault, FaultSpecError> {
    let t = target.ok_or_else(|| {
        p.err(
            p.kind_s,
            "drivefault needs a joint: drivefault:joint1".into(),
        )
    })?;
    let joint = match t.strip_prefix("joint").map(str::parse::<usize>) {
        Some(Ok(n)) if n >= 1 => n - 1,
        _ => return Err(p.err(t, "the target must be jointN, N from 1".into())),
    };
    let code = match arg {
        None => 1,
        Some(a) => match a.parse::<u8>() {
            Ok(c) if c >= 1 => c,
            _ => DRIVE_FAULT_NAMES
                .iter()
                .find(|(n, _)| n.eq_ignore_ascii_case(a))
                .map(|&(_, c)| c)
                .ok_or_else(|| {
                    p.err(
                        a,
                        "the fault code must be 1..=255 or one of OverCurrent, OverTemperature, CommandTimeout, EncoderFault, UnderVoltage, TorqueLimit, OverVoltage, DriverFault".into(),
                    )
                })?,
        },
    };
    Ok(InjectedFault::DriveFault { joint, code })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn design_examples_parse() {
        assert_eq!(
            parse("drop:imu@2"),
            Ok(Fault::at(InjectedFault::Drop(SimStream::Imu), 2.0, None))
        );
        let f = parse("freeze:encoder1@1.5+0.5").expect("valid");
        assert_eq!(f.kind, InjectedFault::Freeze(SimStream::Encoder(0)));
        assert_eq!(
            (f.start_ns, f.duration_ns),
            (1_500_000_000, Some(500_000_000))
        );
        assert!(f.active(1_500_000_000) && f.active(1_999_999_999) && !f.active(2_000_000_000));
        assert!(!f.active(1_000_000_000));
        assert_eq!(
            parse("nan:ft@3").map(|f| f.kind),
            Ok(InjectedFault::Nan(SimStream::Ft))
        );
        assert_eq!(parse("busoff@2").map(|f| f.kind), Ok(InjectedFault::BusOff));
        assert_eq!(parse("estop@4").map(|f| f.kind), Ok(InjectedFault::EStop));
        assert_eq!(
            parse("human:0.4@2").map(|f| f.kind),
            Ok(InjectedFault::Human { distance_m: 0.4 })
        );
        assert_eq!(
            parse("delay:status2:30").map(|f| f.kind),
            Ok(InjectedFault::Delay(SimStream::Status(1), 30_000_000))
        );
        assert_eq!(
            parse("drivefault:joint2:overtemperature").map(|f| f.kind),
            Ok(InjectedFault::DriveFault { joint: 1, code: 2 })
        );
        assert_eq!(
            parse("drivefault:joint1").map(|f| f.kind),
            Ok(InjectedFault::DriveFault { joint: 0, code: 1 })
        );
        assert_eq!(
            parse("contact:50@1").map(|f| f.kind),
            Ok(InjectedFault::Contact { force_n: 50.0 })
        );
        let push = parse("push:0,-20.5,3@1+2").expect("push");
        assert_eq!(
            push.kind,
            InjectedFault::Push {
                force_n: [0.0, -20.5, 3.0]
            }
        );
        assert!(push.active(1_500_000_000) && !push.active(3_000_000_000));
        for bad in [
            "push",
            "push:1,2",
            "push:1,2,3,4",
            "push:1,nan,0",
            "push:1,2,3:4",
        ] {
            assert!(parse(bad).is_err(), "{bad}");
        }
        assert_eq!(
            parse("counter:heartbeat2").map(|f| f.kind),
            Ok(InjectedFault::Counter(SimStream::Heartbeat(1)))
        );
    }

    #[test]
    fn a_bad_stream_name_is_named() {
        let e = "imux".parse::<SimStream>().expect_err("unknown");
        assert_eq!(e, SimStreamError::Unknown("imux".into()));
        assert!(
            e.to_string().starts_with("stream 'imux' is not one of"),
            "{e}"
        );
        let e = "torque0".parse::<SimStream>().expect_err("0");
        assert_eq!(
            e.to_string(),
            "stream 'torque0': needs a number from 1, e.g. torque1"
        );
        let spec = parse("drop:torque0@1").expect_err("bad stream");
        assert_eq!(spec.part, "torque0");
        assert_eq!(
            spec.to_string(),
            "fault 'drop:torque0@1': torque0: stream 'torque0': needs a number from 1, e.g. torque1"
        );
    }

    #[test]
    fn errors_name_the_bad_part() {
        let e = |s: &str| parse(s).expect_err(s);
        assert_eq!(e("drop:imux@2").part, "imux");
        assert_eq!(e("drop:encoder0").part, "encoder0");
        assert_eq!(e("drop").part, "drop");
        assert_eq!(e("melt:imu").part, "melt");
        assert_eq!(e("drop:imu@x").part, "x");
        assert_eq!(e("drop:imu@1+-2").part, "-2");
        assert_eq!(e("busoff:imu").part, "imu");
        assert_eq!(e("delay:imu").part, "delay");
        assert_eq!(e("human:near").part, "near");
        assert_eq!(e("drivefault:arm1").part, "arm1");
        assert_eq!(e("drivefault:joint1:Melted").part, "Melted");
        assert_eq!(e("drop:imu:3:4").part, "4");
        let msg = e("drop:imux@2").to_string();
        assert!(
            msg.starts_with("fault 'drop:imux@2': imux: stream 'imux' is not one of"),
            "{msg}"
        );
        for s in [
            "",
            "@",
            ":",
            "drop:@",
            "nan:ft@nan",
            "human:inf",
            "delay:imu:1e300",
        ] {
            assert!(parse(s).is_err(), "{s}");
        }
        assert_eq!(SimStream::Torque(2).to_string(), "torque3");
    }

    #[test]
    fn an_unknown_kind_lists_the_known_ones() {
        let e = parse("drive-fault@1").expect_err("unknown");
        assert_eq!(e.part, "drive-fault");
        assert!(
            e.what.starts_with(
                "unknown kind; one of drop, delay, freeze, nan, range, counter, crc, errors, \
                 passive, busoff, drivefault, estop, human, contact, slip, stuck, push"
            ),
            "{e}"
        );
        assert!(e.what.ends_with("(did you mean drivefault?)"), "{e}");
        let e = parse("melt:imu").expect_err("unknown");
        assert!(!e.what.contains("did you mean"), "{e}");
        // Every listed kind is one: none is refused as unknown.
        for k in KINDS {
            let e = parse(k).err().map(|e| e.what).unwrap_or_default();
            assert!(!e.starts_with("unknown kind"), "{k}: {e}");
        }
    }

    #[test]
    fn slip_and_stuck_gyro_parse_and_bad_parts_are_named() {
        assert_eq!(
            parse("slip:encoder2:500@1.5").map(|f| (f.kind, f.start_ns)),
            Ok((
                InjectedFault::Slip {
                    joint: 1,
                    counts: 500
                },
                1_500_000_000
            ))
        );
        assert_eq!(
            parse("slip:encoder1:-7").map(|f| f.kind),
            Ok(InjectedFault::Slip {
                joint: 0,
                counts: -7
            })
        );
        assert_eq!(
            parse("stuck:gyro@2").map(|f| f.kind),
            Ok(InjectedFault::StuckGyro)
        );
        let e = |s: &str| parse(s).expect_err(s).part;
        assert_eq!(e("slip:torque1:5"), "torque1");
        assert_eq!(e("slip:encoder0:5"), "encoder0");
        assert_eq!(e("slip:encoder1:0"), "0");
        assert_eq!(e("slip:encoder1:1.5"), "1.5");
        assert_eq!(e("slip:encoder1"), "encoder1");
        assert_eq!(e("slip"), "slip");
        assert_eq!(e("stuck:accel"), "accel");
        assert_eq!(e("stuck"), "stuck");
        assert_eq!(e("stuck:gyro:3"), "3");
    }

    /// The device layer names its streams with these targets (the summary's `stream`), so a
    /// stop's stream can be given back to `--fault`.
    #[test]
    fn the_device_layers_role_names_are_fault_targets() {
        use crate::devices::StreamKind as K;
        for (kind, stream) in [
            (K::Encoder { joint: 1 }, SimStream::Encoder(1)),
            (K::DriveStatus { joint: 0 }, SimStream::Status(0)),
            (K::JointTorque { joint: 2 }, SimStream::Torque(2)),
            (K::ImuAccel, SimStream::Imu),
            (K::ImuGyro, SimStream::Imu),
            (K::ImuMag, SimStream::Imu),
            (K::FtForce, SimStream::Ft),
            (K::FtTorque, SimStream::Ft),
            (K::EStop, SimStream::EStop),
            (K::Distance, SimStream::Distance),
            (K::Heartbeat { node: 3 }, SimStream::Heartbeat(3)),
        ] {
            assert_eq!(
                kind.to_string().parse::<SimStream>(),
                Ok(stream),
                "{kind:?}"
            );
            assert_eq!(kind.to_string(), stream.to_string());
        }
    }
}
