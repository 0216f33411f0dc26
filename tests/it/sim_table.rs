//! The `[sim]` table wherever the product builds the simulated robot from a config: the
//! lockstep harness, `cangate sim`'s robot and `cangate run --sim`. The start pose shows in
//! the first encoder readings, and the gateway's demo approaches the trajectory from it
//! smoothly; the same seed gives the same frames bit for bit, another seed other noise, and
//! `--seed` overrides the table; `noise_scale = 0` gives the exact quantised values and 0.5
//! half the noise.

use std::convert::Infallible;
use std::path::{Path, PathBuf};
use std::process::Command;

use cangate::can::Frame;
use cangate::config::{self, Loaded};
use cangate::dbc::Database;
use cangate::gateway::Phase;
use cangate::harness::lockstep::Lockstep;
use cangate::record::logfile::read_frames;
use cangate::sim::SimOptions;

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// `config/NAME` with the `edits` made to its text (each `from` must occur), the DBC path made
/// absolute.
fn edited_text(name: &str, edits: &[(&str, &str)]) -> String {
    let mut text = std::fs::read_to_string(repo("config").join(name)).expect("config");
    text = text.replace(
        "\"../dbc/robot.dbc\"",
        &format!("{:?}", repo("dbc/robot.dbc")),
    );
    for (from, to) in edits {
        assert!(text.contains(from), "{name} has no `{from}`");
        text = text.replacen(from, to, 1);
    }
    text
}

/// The default config with `edits` to its `[sim]` table.
fn with_sim(edits: &[(&str, &str)]) -> Loaded {
    config::parse(
        &edited_text("gateway.toml", edits),
        &repo("config/sim-table.toml"),
    )
    .expect("config")
}

const START: (&str, &str) = ("# start_rad = [0.3, -0.5]", "start_rad = [0.3, -0.5]");

/// Every frame the robot sends in its first `ms` milliseconds, at rest with its drives
/// disabled (the gateway is not fed).
fn robot_frames(ls: &mut Lockstep, ms: u64) -> Vec<Frame> {
    let mut out = Vec::new();
    for k in 1..=ms * 4 {
        ls.sim.step(k * 250_000, &mut |f| out.push(f));
    }
    out
}

/// The physical values of `signal` in every frame of `msg` among `frames`.
fn values(db: &Database, frames: &[Frame], msg: &str, signal: &str) -> Vec<f64> {
    let m = db.message_by_name(msg).expect("message");
    let i = m.signal_index(signal).expect("signal");
    let mut dec = db.new_decoded();
    frames
        .iter()
        .filter(|f| f.id() == m.id)
        .map(|f| {
            m.decode(f.data(), &mut dec).expect("decode");
            dec.get(i).expect("value").value.as_f64()
        })
        .collect()
}

/// The joint angle encoder `j` of the default config reports: counts × 2π / (4096 · 4 · 50).
fn encoder_rad(db: &Database, frames: &[Frame], j: usize) -> Vec<f64> {
    let per_count = std::f64::consts::TAU / (4096.0 * 4.0 * 50.0);
    let n = j + 1;
    values(
        db,
        frames,
        &format!("Encoder_J{n}"),
        &format!("Counts_J{n}"),
    )
    .into_iter()
    .map(|c| (c as u32 as i32) as f64 * per_count)
    .collect()
}

#[test]
fn the_start_pose_is_in_the_first_encoder_readings_and_the_demo_approaches_it_smoothly() {
    let start = [0.3, -0.5];
    let cfg = with_sim(&[START]);
    let db = cfg.database().expect("dbc");
    // The robot's own first readings, and the gateway's after 2 ms (before gravity has
    // moved the limp arm by more than a few counts).
    let first = robot_frames(&mut Lockstep::configured(&cfg, &[]).expect("lockstep"), 2);
    let mut ls = Lockstep::configured(&cfg, &[]).expect("lockstep");
    ls.run(0.002);
    for (j, &s) in start.iter().enumerate() {
        let q = encoder_rad(&db, &first, j);
        assert!(!q.is_empty(), "joint {j}: no encoder frame");
        assert!((q[0] - s).abs() < 1e-5, "joint {j}: first {}", q[0]);
        assert!((ls.gw().q()[j] - s).abs() < 1e-4, "{:?}", ls.gw().q());
    }
    // Without the key: the trajectory's first point, q = 0.
    let default = robot_frames(
        &mut Lockstep::configured(&with_sim(&[]), &[]).expect("ls"),
        2,
    );
    assert!(encoder_rad(&db, &default, 1)[0].abs() < 1e-5);

    // The demo: the reference starts where the robot stands (no jump to the first point
    // 0.5 rad away), the approach stays at a fraction of the velocity limit, and the demo
    // ends without a stop.
    let (mut first_ref, mut ref_speed, mut ticks) = (None, 0.0f64, 0u64);
    while ls.gw().phase() != Phase::Done && ticks < 15_000 {
        if ls.step() {
            ticks += 1;
        }
        if let Phase::Running { .. } = ls.gw().phase() {
            let g = ls.gw();
            first_ref.get_or_insert_with(|| (g.q_ref().to_vec(), g.q().to_vec()));
            ref_speed = g.qd_ref().iter().fold(ref_speed, |m, v| m.max(v.abs()));
        }
    }
    assert_eq!(ls.gw().phase(), Phase::Done, "the demo did not end");
    assert!(
        ls.gw().supervisor().stops().is_empty(),
        "{:?}",
        ls.gw().supervisor().stops()
    );
    let (q_ref, q) = first_ref.expect("the demo ran");
    for ((r, x), s) in q_ref.iter().zip(&q).zip(start) {
        assert!((r - x).abs() < 0.01, "ref {q_ref:?}, robot {q:?}");
        assert!((x - s).abs() < 0.05, "robot {q:?} at the start");
    }
    // The via points' own speed tops 1 rad/s; the limit is 3 rad/s.
    assert!(ref_speed < 3.0 * 0.5, "reference speed {ref_speed}");
    assert!(ls.gw().metrics().tracking_max.iter().all(|&e| e < 0.05));
}

#[test]
fn the_seed_of_the_table_fixes_the_noise_bit_for_bit_and_an_explicit_seed_overrides_it() {
    let frames = |seed: &str, given: Option<u64>| {
        let cfg = with_sim(&[("seed = 1 ", &format!("seed = {seed} "))]);
        let mut ls = match given {
            None => Lockstep::configured(&cfg, &[]),
            Some(s) => Lockstep::new(&cfg, s, &[]),
        }
        .expect("lockstep");
        robot_frames(&mut ls, 200)
    };
    let a = frames("5", None);
    assert!(a.len() > 500, "{} frames", a.len());
    assert_eq!(a, frames("5", None), "the same seed: the same frames");
    assert_ne!(a, frames("6", None), "another seed: other noise");
    // As `--seed 5` over `[sim] seed = 6`.
    assert_eq!(a, frames("6", Some(5)), "the explicit seed wins");
    // Explicit options override the whole table (its start pose too).
    let cfg = with_sim(&[START]);
    let mut ls = Lockstep::with_options(&cfg, 1, &[], SimOptions::default()).expect("lockstep");
    let db = cfg.database().expect("dbc");
    assert!(encoder_rad(&db, &robot_frames(&mut ls, 2), 0)[0].abs() < 1e-5);
}

#[test]
fn noise_scale_zero_gives_the_exact_quantised_values_and_a_half_halves_the_noise() {
    let run = |scale: &str, seed: &str| {
        let cfg = with_sim(&[
            ("noise_scale = 1.0", &format!("noise_scale = {scale}")),
            ("seed = 1 ", &format!("seed = {seed} ")),
            // No tool: the F/T sensor then reads nothing (its bias scales with the noise).
            ("tool_mass_kg = 0.5", "tool_mass_kg = 0.0"),
        ]);
        let db = cfg.database().expect("dbc");
        let f = robot_frames(
            &mut Lockstep::configured(&cfg, &[]).expect("lockstep"),
            2000,
        );
        (db, f)
    };
    // The drives are disabled (0 N·m), no tool, nobody near (5 m): the truth is exact.
    let exact = [
        ("JointTorque_J1", "Torque_J1", 0.0),
        ("JointTorque_J2", "Torque_J2", 0.0),
        ("FtForce", "Fx", 0.0),
        ("FtForce", "Fy", 0.0),
        ("FtTorque", "Tz", 0.0),
        ("HumanDistance", "Distance", 5.0),
    ];
    let (db, quiet) = run("0.0", "1");
    // The truth quantised as the DBC scales it: raw = round((x − offset) / factor).
    let quantised = |msg: &str, sig: &str, x: f64| {
        let s = db
            .message_by_name(msg)
            .and_then(|m| m.signal(sig))
            .expect("signal");
        ((x - s.offset) / s.factor).round() * s.factor + s.offset
    };
    for (msg, sig, truth) in exact {
        let v = values(&db, &quiet, msg, sig);
        let q = quantised(msg, sig, truth);
        assert!(v.len() >= 90, "{msg}.{sig}: {} frames", v.len());
        assert!(
            v.iter().all(|&x| x == q),
            "{msg}.{sig}: {q} expected: {v:?}"
        );
    }
    // Nothing random is left: another seed, the same frames.
    assert_eq!(quiet, run("0.0", "77").1);
    // With noise, the same readings are not exact; at half the scale, half the spread
    // (the F/T force: σ 0.05 N, quantised to 0.01 N).
    let (_, noisy) = run("1.0", "1");
    let (_, half) = run("0.5", "1");
    for (msg, sig, truth) in exact {
        let v = values(&db, &noisy, msg, sig);
        let q = quantised(msg, sig, truth);
        assert!(v.iter().any(|&x| x != q), "{msg}.{sig}: no noise");
    }
    // The spread of Fx, Fy and Fz together (200 samples each).
    let spread = |f: &[Frame]| {
        let var = |sig: &str| {
            let v = values(&db, f, "FtForce", sig);
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64
        };
        ((var("Fx") + var("Fy") + var("Fz")) / 3.0).sqrt()
    };
    let (s1, s05) = (spread(&noisy), spread(&half));
    assert!((s1 - 0.05).abs() < 0.005, "σ {s1} at scale 1");
    assert!((s1 / s05 - 2.0).abs() < 0.2, "σ {s1} at 1, {s05} at 0.5");
}

/// `cangate sim`'s robot: built from the table, `--seed` over `[sim].seed`.
#[test]
fn the_sim_commands_robot_uses_the_table_and_its_seed_flag_overrides_it() {
    use cangate::app::sim::build_robot;
    let dir = tempfile::tempdir().expect("tmp");
    let write = |name: &str, edits: &[(&str, &str)]| {
        let p = dir.path().join(name);
        std::fs::write(&p, edited_text("gateway.toml", edits)).expect("write");
        p
    };
    let six = write("six.toml", &[START, ("seed = 1 ", "seed = 6 ")]);
    let five = write("five.toml", &[START, ("seed = 1 ", "seed = 5 ")]);
    let frames = |path: &Path, seed: Option<u64>| {
        let (mut sim, _) = build_robot(path, &[], seed).expect("robot");
        assert_eq!(sim.q(), &[0.3, -0.5], "the start pose");
        let mut out = Vec::new();
        for k in 0..400u64 {
            sim.step(k * 250_000, &mut |f| out.push(f));
        }
        out
    };
    assert_eq!(frames(&six, Some(5)), frames(&five, None));
    assert_ne!(frames(&six, None), frames(&five, None));
}

/// `cangate run --sim` on a real robot's config (`vcan.toml`): the in-process robot starts at
/// `[sim].start_rad`, as the recording's first encoder frames show.
#[test]
fn run_sim_on_a_real_robots_config_starts_the_robot_at_the_tables_pose() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = dir.path().join("vcan-start.toml");
    std::fs::write(&cfg, edited_text("vcan.toml", &[START])).expect("write");
    let rec = dir.path().join("run.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args(["run", "--sim", "--duration", "0.2", "--spin-us", "0"])
        .arg("--config")
        .arg(&cfg)
        .arg("--record")
        .arg(&rec)
        .output()
        .expect("run");
    let stderr = String::from_utf8_lossy(&out.stderr);
    // 0.2 s is shorter than the healthy interval: not started (1), and no panic.
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let mut frames = Vec::new();
    read_frames(&rec, |_, ev, _| {
        if let cangate::can::BusEvent::Frame(f) = ev {
            frames.push(*f);
        }
        Ok::<(), Infallible>(())
    })
    .expect("recording");
    let db = config::load(&cfg).expect("config").database().expect("dbc");
    for (j, start) in [0.3, -0.5].into_iter().enumerate() {
        let q = encoder_rad(&db, &frames, j);
        assert!(!q.is_empty(), "joint {j}: no encoder frame recorded");
        assert!((q[0] - start).abs() < 1e-3, "joint {j}: first {}", q[0]);
    }
}
