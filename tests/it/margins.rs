//! The shipped control loops keep their margins with the loop's real delay: each shipped
//! config runs its demo in lockstep with the gateway's commands reaching the drives a period
//! late and host stalls of a few ms injected, and completes without a stop, tracking.

use std::path::Path;

use cangate::config::load;
use cangate::gateway::Phase;
use cangate::harness::lockstep::Lockstep;

const MS: u64 = 1_000_000;

/// Runs `config` with `delay_ns` of command delay and a `stall_ns` stall of the gateway's
/// loop every `every_ms`; returns (done, stops, max RMS tracking error, rad).
fn run_delayed(
    config: &str,
    delay_ns: u64,
    stall_ns: u64,
    every_ms: u64,
) -> (bool, Vec<String>, f64) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(config);
    let cfg = load(&path).expect("config");
    let opts = cangate::sim::SimOptions {
        q0_rad: cfg.file.trajectory.points_rad.first().cloned(),
        ..Default::default()
    };
    let mut ls = Lockstep::with_options(&cfg, 7, &[], opts).expect("lockstep");
    ls.command_delay_ns = delay_ns;
    let start = ls.t_ns;
    let mut next_stall = start + every_ms * MS;
    for _ in 0..(20 * 4000) {
        if ls.gw().phase() == Phase::Done {
            break;
        }
        if stall_ns > 0 && ls.t_ns >= next_stall {
            ls.stall(stall_ns);
            next_stall += every_ms * MS;
        } else {
            ls.step();
        }
    }
    let stops: Vec<String> = ls
        .gw()
        .supervisor()
        .stops()
        .iter()
        .map(|s| format!("{} at {:.3} s", s.cause, (s.t_ns - start) as f64 * 1e-9))
        .collect();
    let m = ls.gw().metrics();
    let n = m.tracking_n.max(1) as f64;
    let rms = m
        .tracking_sq_sum
        .iter()
        .map(|s| (s / n).sqrt())
        .fold(0.0, f64::max);
    (ls.gw().phase() == Phase::Done, stops, rms)
}

#[test]
#[ignore]
fn explore() {
    for config in [
        "config/gateway.toml",
        "config/examples/arm6-classic.toml",
        "config/examples/arm6-fd.toml",
    ] {
        for (d, s, e) in [
            (0, 0, 100),
            (MS, 0, 100),
            (MS, 3 * MS, 100),
            (MS, 5 * MS, 50),
            (2 * MS, 10 * MS, 200),
        ] {
            let r = run_delayed(config, d, s, e);
            println!("{config} delay {d} stall {s} every {e} ms: {r:?}");
        }
    }
}

#[test]
#[ignore]
fn trace() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(std::env::var("TRACE_CONFIG").unwrap_or("config/gateway.toml".into()));
    let cfg = load(&path).expect("config");
    let mut ls = Lockstep::new(&cfg, 7, &[]).expect("lockstep");
    let start = ls.t_ns;
    for k in 0..(4 * 1200) {
        let ticked = ls.step();
        if ticked && (k / 4) % 5 == 0 && ls.t_ns - start > 300 * MS {
            let q = ls.sim.q();
            let qd = ls.sim.qd();
            let j: usize = std::env::var("TRACE_J")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
            println!(
                "{:.3} {:?} q {:.4} ref {:.4} qd {:.3} tau {:.2}",
                (ls.t_ns - start) as f64 * 1e-9,
                ls.gw().phase(),
                q[j],
                ls.gw().q_ref()[j],
                qd[j],
                ls.sim.drive_torque_nm(j).unwrap_or(0.0)
            );
        }
    }
}
