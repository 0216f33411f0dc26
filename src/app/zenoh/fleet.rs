//! `cangate fleet [--connect ENDPOINT]... [--domain N] [--wait S]`: the gateways publishing
//! into Zenoh (`run --zenoh`) that are alive now, found by their node's liveliness token,
//! each with the state it last published on `/<ns>/gateway/state`: one line per robot.
//! Needs a build with the `zenoh` feature.

use super::super::usage;

/// Where `fleet` looks without `--connect`: rmw_zenoh's router on this machine.
pub const DEFAULT_CONNECT: &str = "tcp/127.0.0.1:7447";

#[derive(clap::Args, Debug, Clone)]
pub struct FleetArgs {
    /// A Zenoh endpoint to connect to (a router, or a gateway's `--zenoh-listen`);
    /// repeatable; default tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// The ROS domain (`ROS_DOMAIN_ID`) to look in.
    #[arg(long, default_value_t = 0)]
    pub domain: u32,
    /// Listen this long for each robot's state, s (it is published at least once a second).
    #[arg(long, value_name = "S", default_value_t = 1.5)]
    pub wait: f64,
}

/// One robot seen.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Robot {
    pub namespace: String,
    pub zid: String,
    /// Its last `/gateway/state` (JSON), `None` when none was heard within the wait.
    pub state: Option<String>,
}

/// The line for a robot: `/<ns>  zid Z  phase P  safety S  stops N  last stop: CAUSE`.
pub fn line(r: &Robot) -> String {
    let Some(v) = r
        .state
        .as_deref()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(s).ok())
    else {
        return format!("/{}  zid {}  (no state heard)", r.namespace, r.zid);
    };
    let text = |k: &str| v[k].as_str().unwrap_or("-").to_string();
    format!(
        "/{}  zid {}  phase {}  safety {}  stops {}  last stop: {}",
        r.namespace,
        r.zid,
        text("phase"),
        text("safety"),
        v["stops"].as_u64().unwrap_or(0),
        v["last_stop"].as_str().unwrap_or("none")
    )
}

pub fn run(args: &FleetArgs) -> anyhow::Result<u8> {
    if cfg!(not(feature = "zenoh")) {
        return Err(usage(
            "fleet: this binary was built without the zenoh feature; build it with \
             `cargo build --features zenoh`",
        ));
    }
    if !args.wait.is_finite() || args.wait < 0.0 || args.wait > 60.0 {
        return Err(usage(format!(
            "--wait must be 0 to 60 seconds, not {}",
            args.wait
        )));
    }
    let connect = if args.connect.is_empty() {
        vec![DEFAULT_CONNECT.to_string()]
    } else {
        args.connect.clone()
    };
    if let Some(e) = connect
        .iter()
        .find(|e| !crate::config::zenoh_table::is_endpoint(e))
    {
        return Err(usage(format!(
            "--connect '{}': expected PROTOCOL/ADDRESS, such as {DEFAULT_CONNECT}",
            super::super::cut(e)
        )));
    }
    let robots = look(&connect, args.domain, args.wait)?;
    let mut out = std::io::stdout().lock();
    use std::io::Write as _;
    for r in &robots {
        writeln!(out, "{}", line(r))?;
    }
    writeln!(out, "{} robots", robots.len())?;
    Ok(0)
}

#[cfg(feature = "zenoh")]
fn look(connect: &[String], domain: u32, wait: f64) -> anyhow::Result<Vec<Robot>> {
    use ::zenoh::Wait as _;
    use std::collections::BTreeMap;

    use super::ros;

    let mut c = ::zenoh::Config::default();
    let set = |c: &mut ::zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "connect/endpoints", serde_json::to_string(connect)?)?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    let session = ::zenoh::open(c)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: opening the session: {e}"))?;
    let (ty, hash) = ros::STRING_TYPE;
    let states = session
        .declare_subscriber(format!("{domain}/**/gateway/state/{ty}/{hash}"))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: subscribing: {e}"))?;
    std::thread::sleep(std::time::Duration::from_secs_f64(wait));
    let mut last: BTreeMap<String, String> = BTreeMap::new();
    let prefix = format!("{domain}/");
    let suffix = format!("/gateway/state/{ty}/{hash}");
    while let Ok(Some(s)) = states.try_recv() {
        let key = s.key_expr().as_str();
        let (Some(ns), Some(text)) = (
            key.strip_prefix(&prefix)
                .and_then(|k| k.strip_suffix(&suffix)),
            ros::string_from_cdr(&s.payload().to_bytes()),
        ) else {
            continue;
        };
        last.insert(ns.to_string(), text);
    }
    let replies = session
        .liveliness()
        .get(format!("@ros2_lv/{domain}/**"))
        .timeout(std::time::Duration::from_secs(2))
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh: asking for liveliness tokens: {e}"))?;
    let mut robots = Vec::new();
    while let Ok(r) = replies.recv() {
        let Ok(sample) = r.result() else { continue };
        if let Some((namespace, zid)) = ros::cangate_node(sample.key_expr().as_str()) {
            let state = last.get(&namespace).cloned();
            robots.push(Robot {
                namespace,
                zid,
                state,
            });
        }
    }
    robots.sort();
    robots.dedup();
    let _ = session.close().wait();
    Ok(robots)
}

#[cfg(not(feature = "zenoh"))]
fn look(_connect: &[String], _domain: u32, _wait: f64) -> anyhow::Result<Vec<Robot>> {
    Err(usage(
        "fleet: this binary was built without the zenoh feature",
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_per_robot() {
        let mut r = Robot {
            namespace: "lab/arm1".into(),
            zid: "ab".into(),
            state: None,
        };
        assert_eq!(line(&r), "/lab/arm1  zid ab  (no state heard)");
        r.state =
            Some(r#"{"t_ns":1,"phase":"running","safety":"ok","stops":0,"last_stop":null}"#.into());
        assert_eq!(
            line(&r),
            "/lab/arm1  zid ab  phase running  safety ok  stops 0  last stop: none"
        );
    }
}
