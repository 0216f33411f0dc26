//! A profile drive's checks: the profile builds from the config (model, IDs, ranges), the
//! joint's limits fit what its protocol carries, its drive-side watchdog is set by cangate or
//! acknowledged by the operator, and its frames count in the bus-load budget.

use super::{Stream, WireFrame};
use crate::config::{ConfigFile, JointConfig, Problems};
use crate::devices::profile::{self, FrameShape, ProfileRole, Watchdog};

/// Checks joint `j`'s profile drive `role` (`k` is the joint's key) and adds its traffic to
/// `streams`.
pub(super) fn check_profile<'a>(
    p: &mut Problems,
    warnings: &mut Vec<String>,
    cfg: &ConfigFile,
    k: &str,
    j: &'a JointConfig,
    role: &ProfileRole,
    streams: &mut Vec<Stream<'a>>,
) {
    let kd = format!("{k}.drive");
    let Some(bus) = cfg.buses.iter().find(|b| b.name == j.bus) else {
        return; // validate names the unknown bus
    };
    // `validate` reports a profile that does not build.
    let Ok(codec) = profile::build_at(role, bus.fd, cfg.gateway.control_rate_hz) else {
        return;
    };
    let name = codec.describe();
    let r = codec.ranges();
    let l = &j.limits;
    let (lo, hi) = r.position_rad;
    p.require(
        lo <= l.position_rad[0] && l.position_rad[1] <= hi,
        format!("{k}.limits.position_rad"),
        format!(
            "[{}, {}] rad is beyond what {name} carries [{lo}, {hi}]",
            l.position_rad[0], l.position_rad[1]
        ),
    );
    let (lo, hi) = r.velocity_rad_s;
    p.require(
        -lo >= l.velocity_rad_s && hi >= l.velocity_rad_s,
        format!("{k}.limits.velocity_rad_s"),
        format!(
            "{} rad/s is beyond what {name} carries [{lo}, {hi}]",
            l.velocity_rad_s
        ),
    );
    let (lo, hi) = r.torque_nm;
    let limit = role.torque_limit_nm.unwrap_or(hi);
    p.require(
        -lo >= limit && hi >= limit,
        format!("{kd}.torque_limit_nm"),
        format!("{limit} N·m is beyond what {name} carries [{lo}, {hi}]"),
    );
    p.require(
        l.torque_nm.is_nan() || l.torque_nm <= limit,
        format!("{k}.limits.torque_nm"),
        format!(
            "{} N·m is above the drive's own limit of {limit} N·m",
            l.torque_nm
        ),
    );
    watchdog(p, warnings, &kd, &name, codec.watchdog(), role);
    let t = codec.traffic();
    let rate = cfg.gateway.control_rate_hz;
    let groups: [(&str, Vec<(FrameShape, f64)>); 3] = [
        (
            "command",
            t.per_cycle_tx.iter().map(|s| (*s, rate)).collect(),
        ),
        ("reply", t.per_cycle_rx.iter().map(|s| (*s, rate)).collect()),
        ("feedback", t.streamed_rx.clone()),
    ];
    bus_traffic(codec.as_ref(), &kd, &j.bus, rate, streams);
    for (what, frames) in groups {
        let several = frames.len() > 1;
        for (n, (shape, rate)) in frames.into_iter().enumerate() {
            let message = if several {
                format!("{name} {what} {}", n + 1)
            } else {
                format!("{name} {what}")
            };
            streams.push(Stream {
                key: kd.clone(),
                bus: &j.bus,
                message,
                rate_hz: Some(rate),
                wire: Some(WireFrame {
                    extended: shape.extended,
                    len: shape.len,
                    fd: shape.fd,
                }),
            });
        }
    }
}

/// Frames a protocol sends once per bus (CANopen's SYNC and the gateway's heartbeat): counted
/// once per bus, under the key of the first drive that needs them.
fn bus_traffic<'a>(
    codec: &dyn profile::DriveCodec,
    kd: &str,
    bus: &'a str,
    control_rate_hz: f64,
    streams: &mut Vec<Stream<'a>>,
) {
    for (name, shape, rate) in codec.bus_traffic() {
        if streams.iter().any(|s| s.bus == bus && s.message == name) {
            continue;
        }
        streams.push(Stream {
            key: kd.to_string(),
            bus,
            message: name.to_string(),
            rate_hz: Some(rate.unwrap_or(control_rate_hz)),
            wire: Some(WireFrame {
                extended: shape.extended,
                len: shape.len,
                fd: shape.fd,
            }),
        });
    }
}

/// A watchdog cangate sets passes; one it cannot set needs the operator's acknowledgement
/// (`watchdog_acknowledged`: `validate` refuses the config without it), and is then a warning.
fn watchdog(
    p: &mut Problems,
    warnings: &mut Vec<String>,
    kd: &str,
    name: &str,
    w: Watchdog,
    role: &ProfileRole,
) {
    let why = match w {
        Watchdog::Configured { .. } => {
            if role.watchdog_acknowledged.is_some() {
                p.add(
                    format!("{kd}.watchdog_acknowledged"),
                    format!("{name}'s watchdog is set by cangate: there is nothing to acknowledge"),
                );
            }
            return;
        }
        Watchdog::External { how } => format!(
            "cangate cannot set {name}'s watchdog over CAN; it must be set on the drive ({how})"
        ),
        Watchdog::None { why } => format!("{name} has no command watchdog ({why})"),
    };
    if let Some(said) = &role.watchdog_acknowledged {
        warnings.push(format!(
            "{kd}: {why}; acknowledged in the config: \"{said}\""
        ));
    }
}
