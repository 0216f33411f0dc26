//! A CiA 402 drive's settings, from its `[joint.drive]` (validated once), the scaling between
//! joint units and the drive's, and the start-up steps (docs/drives.md, "CiA 402").

use std::f64::consts::TAU;

use super::super::{ProfileConfigError, ProfileRole};
use super::nmt::NmtCommand;
use super::od::{self, Mode, Object};
use super::sdo::Address;

/// The drive's heartbeat period when the config gives none, ms.
pub const HEARTBEAT_MS: u32 = 100;
/// The gateway's node ID when the config gives none (the digest's and python canopen's
/// habit for a master).
pub const GATEWAY_NODE: u8 = 0x7F;
/// 0x6007 abort connection option: 1 = fault (the drive's fault reaction, then Fault).
pub const ABORT_CONNECTION_FAULT: i16 = 1;

#[derive(Clone, Debug)]
pub struct Setting {
    pub model: String,
    pub node: u8,
    pub mode: Mode,
    /// Motor turns per output turn.
    pub gear: f64,
    /// Encoder increments per motor turn.
    pub increments: f64,
    /// 0x6076, mN·m at the motor.
    pub rated_mnm: u32,
    pub heartbeat_ms: u32,
    pub gateway_node: u8,
    /// The drive's consumer time of the gateway's heartbeat (0x1016), ms.
    pub watchdog_ms: u32,
    /// The control period = the SYNC period = 0x60C2, µs.
    pub period_us: u32,
    pub rpdo: Vec<Object>,
    pub tpdo: Vec<Object>,
    pub kp_max: f64,
    pub kd_max: f64,
    pub torque_limit_nm: Option<f64>,
}

fn bad(key: &'static str, what: impl Into<String>) -> ProfileConfigError {
    ProfileConfigError::Bad {
        key,
        what: what.into(),
    }
}

fn objects(key: &'static str, names: &[String]) -> Result<Vec<Object>, ProfileConfigError> {
    let mut v = Vec::new();
    for n in names {
        let o = Object::named(n).ok_or_else(|| {
            let known: Vec<&str> = od::OBJECTS.iter().map(|o| o.name).collect();
            bad(key, format!("'{n}' is not one of {}", known.join(", ")))
        })?;
        if v.contains(&o) {
            return Err(bad(key, format!("'{n}' is mapped twice")));
        }
        v.push(o);
    }
    let bytes: usize = v.iter().map(Object::bytes).sum();
    if bytes > od::PDO_MAX_BYTES {
        return Err(bad(
            key,
            format!("{bytes} bytes: a classic PDO carries at most 8"),
        ));
    }
    Ok(v)
}

impl Setting {
    pub fn new(role: &ProfileRole, control_rate_hz: f64) -> Result<Setting, ProfileConfigError> {
        let node = u8::try_from(role.id)
            .ok()
            .filter(|n| (1..=127).contains(n))
            .ok_or_else(|| bad("id", format!("node ID {} is not in 1..=127", role.id)))?;
        let mode = match role.control_mode.as_deref() {
            None => Mode::Csp,
            Some(m) => Mode::parse(m)
                .ok_or_else(|| bad("control_mode", format!("'{m}' is not csp, csv or cst")))?,
        };
        let gear = role.gear_ratio.unwrap_or(1.0);
        if !(gear.is_finite() && gear > 0.0) {
            return Err(bad("gear_ratio", format!("{gear} must be positive")));
        }
        let increments =
            f64::from(role.encoder_increments.filter(|&n| n > 0).ok_or_else(|| {
                bad("encoder_increments", "is needed: increments per motor turn")
            })?);
        let rated_mnm = role
            .rated_torque_mnm
            .filter(|&n| n > 0)
            .ok_or_else(|| bad("rated_torque_mnm", "is needed: the drive's 0x6076, mN·m"))?;
        let heartbeat_ms = role.heartbeat_ms.unwrap_or(HEARTBEAT_MS);
        if !(1..=u32::from(u16::MAX)).contains(&heartbeat_ms) {
            return Err(bad(
                "heartbeat_ms",
                format!("{heartbeat_ms} is not in 1..=65535"),
            ));
        }
        let gateway_node = role.gateway_node.unwrap_or(GATEWAY_NODE);
        if !(1..=127).contains(&gateway_node) || gateway_node == node {
            return Err(bad(
                "gateway_node",
                format!("{gateway_node} must be in 1..=127 and not the drive's node"),
            ));
        }
        let w = role.watchdog_ms.round();
        if !(3.0..=f64::from(u16::MAX)).contains(&w) {
            return Err(bad(
                "watchdog_ms",
                format!(
                    "{} must be 3..=65535 ms (0x1016 carries whole ms)",
                    role.watchdog_ms
                ),
            ));
        }
        let period = 1e6 / control_rate_hz;
        if !(100.0..=25_500.0).contains(&period) {
            return Err(bad(
                "control_rate_hz",
                format!("{control_rate_hz} Hz: 0x60C2 carries 0.1-25.5 ms"),
            ));
        }
        let default_rpdo: &[Object] = match mode {
            Mode::Csp => &[od::CONTROLWORD, od::TARGET_POSITION],
            Mode::Csv => &[od::CONTROLWORD, od::TARGET_VELOCITY],
            Mode::Cst => &[od::CONTROLWORD, od::TARGET_TORQUE],
        };
        let rpdo = match &role.rpdo {
            Some(names) => objects("rpdo", names)?,
            None => default_rpdo.to_vec(),
        };
        let tpdo = match &role.tpdo {
            Some(names) => objects("tpdo", names)?,
            None => vec![od::STATUSWORD, od::POSITION_ACTUAL],
        };
        if rpdo.first() != Some(&od::CONTROLWORD) || !rpdo.contains(&mode.target()) {
            return Err(bad(
                "rpdo",
                format!(
                    "must start with controlword and carry {} for {}",
                    mode.target().name,
                    mode.name()
                ),
            ));
        }
        if !tpdo.contains(&od::STATUSWORD) || !tpdo.contains(&od::POSITION_ACTUAL) {
            return Err(bad("tpdo", "must carry statusword and position_actual"));
        }
        let (kp_max, kd_max) = match mode {
            Mode::Cst => (role.kp_max.unwrap_or(0.0), role.kd_max.unwrap_or(0.0)),
            _ => (0.0, 0.0),
        };
        Ok(Setting {
            model: role.model.clone(),
            node,
            mode,
            gear,
            increments,
            rated_mnm,
            heartbeat_ms,
            gateway_node,
            watchdog_ms: w as u32,
            period_us: period.round() as u32,
            rpdo,
            tpdo,
            kp_max,
            kd_max,
            torque_limit_nm: role.torque_limit_nm,
        })
    }

    /// Increments per joint radian.
    pub fn inc_per_rad(&self) -> f64 {
        self.increments * self.gear / TAU
    }

    /// Joint N·m per per-mille of the rated torque.
    pub fn nm_per_mille(&self) -> f64 {
        f64::from(self.rated_mnm) * 1e-6 * self.gear
    }

    /// The largest joint torque the set-point carries (`torque_limit_nm`, else i16 per mille).
    pub fn torque_max_nm(&self) -> f64 {
        self.torque_limit_nm
            .unwrap_or(f64::from(i16::MAX) * self.nm_per_mille())
    }

    /// The largest joint position / velocity an i32 carries.
    pub fn i32_max_rad(&self) -> f64 {
        f64::from(i32::MAX) / self.inc_per_rad()
    }

    pub fn rpdo_bytes(&self) -> usize {
        self.rpdo.iter().map(Object::bytes).sum()
    }

    pub fn tpdo_bytes(&self) -> usize {
        self.tpdo.iter().map(Object::bytes).sum()
    }

    /// 0x60C2: the period as (mantissa, exponent): whole ms when it is, else tenths of ms.
    pub fn interpolation(&self) -> (u8, i8) {
        if self.period_us.is_multiple_of(1000) && self.period_us / 1000 <= 255 {
            ((self.period_us / 1000) as u8, -3)
        } else {
            ((self.period_us / 100).min(255) as u8, -4)
        }
    }

    /// The start-up, in order: pre-operational, heartbeats, the reaction to a lost gateway,
    /// both PDOs' mapping, the interpolation period, the mode and its confirmation, the rated
    /// torque's read-back, then Operational.
    pub fn steps(&self) -> Vec<Step> {
        let n = u32::from(self.node);
        let mut v = vec![
            Step::Nmt(NmtCommand::PreOperational),
            Step::write(
                od::HEARTBEAT_PRODUCER,
                0,
                &(self.heartbeat_ms as u16).to_le_bytes(),
                "producer heartbeat time",
            ),
            Step::write(
                od::HEARTBEAT_CONSUMER,
                1,
                &((u32::from(self.gateway_node) << 16) | self.watchdog_ms).to_le_bytes(),
                "consumer heartbeat time",
            ),
            Step::write(
                od::ABORT_CONNECTION,
                0,
                &ABORT_CONNECTION_FAULT.to_le_bytes(),
                "abort connection option code",
            ),
        ];
        let pdos = [
            (
                od::RPDO1_COMM,
                od::RPDO1_MAP,
                0x200 + n,
                &self.rpdo,
                "RPDO1",
            ),
            (
                od::TPDO1_COMM,
                od::TPDO1_MAP,
                0x180 + n,
                &self.tpdo,
                "TPDO1",
            ),
        ];
        for (comm, map, cob, objects, what) in pdos {
            v.push(Step::write(
                comm,
                1,
                &(cob | od::PDO_INVALID).to_le_bytes(),
                what,
            ));
            v.push(Step::write(comm, 2, &[od::TRANSMISSION_SYNC], what));
            v.push(Step::write(map, 0, &[0], what));
            for (k, o) in objects.iter().enumerate() {
                v.push(Step::write(
                    map,
                    k as u8 + 1,
                    &o.entry().to_le_bytes(),
                    what,
                ));
            }
            v.push(Step::write(map, 0, &[objects.len() as u8], what));
            v.push(Step::write(comm, 1, &cob.to_le_bytes(), what));
        }
        let (m, e) = self.interpolation();
        v.push(Step::write(
            od::INTERPOLATION_PERIOD,
            1,
            &[m],
            "interpolation time period",
        ));
        v.push(Step::write(
            od::INTERPOLATION_PERIOD,
            2,
            &e.to_le_bytes(),
            "interpolation time period",
        ));
        v.push(Step::write(
            od::MODES_OF_OPERATION,
            0,
            &self.mode.number().to_le_bytes(),
            "modes of operation",
        ));
        v.push(Step::Read {
            at: Address {
                index: od::MODES_DISPLAY,
                sub: 0,
            },
            check: Check::Mode,
            what: "modes of operation display",
        });
        v.push(Step::Read {
            at: Address {
                index: od::RATED_TORQUE,
                sub: 0,
            },
            check: Check::RatedTorque,
            what: "motor rated torque",
        });
        v.push(Step::Nmt(NmtCommand::Start));
        v.push(Step::WaitOperational);
        v
    }
}

/// What a read-back must show.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Check {
    /// 0x6061 equals the mode written to 0x6060.
    Mode,
    /// 0x6076 equals `rated_torque_mnm`.
    RatedTorque,
}

/// One start-up step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Step {
    Nmt(NmtCommand),
    Write {
        at: Address,
        data: [u8; 4],
        len: usize,
        what: &'static str,
    },
    Read {
        at: Address,
        check: Check,
        what: &'static str,
    },
    /// The drive's heartbeat says Operational.
    WaitOperational,
}

impl Step {
    fn write(index: u16, sub: u8, d: &[u8], what: &'static str) -> Step {
        let mut data = [0; 4];
        let len = d.len().min(4);
        data[..len].copy_from_slice(&d[..len]);
        Step::Write {
            at: Address { index, sub },
            data,
            len,
            what,
        }
    }
}
