//! The simulated robot's cost (the sim must keep up in real time with room to spare):
//! - `one_second_of_robot`: 1 s of simulated time of config/gateway.toml (4000 RK4 physics
//!   steps and every sensor, status and heartbeat frame, ≈ 2 900 frames), stepped 1 ms at a
//!   time with both drives commanded every millisecond. Real time needs < 1 s; the budget is
//!   ≤ 100 ms (10 % of one core).
//! - `one_physics_step_with_frames`: a single 250 µs step of the same run, for the per-step cost.

use std::path::Path;

use cangate::can::Frame;
use cangate::config;
use cangate::dbc::{Database, EncodeValue};
use cangate::sim::SimRobot;
use divan::black_box;

fn main() {
    divan::main();
}

fn setup() -> (SimRobot, Vec<Frame>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml");
    let l = config::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let paths: Vec<_> = l.file.gateway.dbc.iter().map(|d| l.resolve(d)).collect();
    let db = Database::load(&paths, &Default::default()).unwrap_or_else(|e| panic!("{e}"));
    let model = l
        .file
        .model
        .build(l.base_dir())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut sim =
        SimRobot::new(&l.file.sim_spec(), model, &db, 1).unwrap_or_else(|e| panic!("{e}"));
    let frame = |name: &str, vals: &[(&str, f64)]| {
        db.message_by_name(name)
            .and_then(|m| {
                m.encode(vals.iter().map(|&(k, v)| (k, EncodeValue::Physical(v))))
                    .ok()
            })
            .and_then(|e| e.to_frame().ok())
            .unwrap_or_else(|| panic!("{name}"))
    };
    let mut cmds = Vec::new();
    for j in 1..=2 {
        let ctrl = frame(
            &format!("DriveCtrl_J{j}"),
            &[
                (&format!("Command_J{j}"), 1.0),
                (&format!("CtrlCounter_J{j}"), 0.0),
            ],
        );
        sim.on_frame(&ctrl, 0);
        cmds.push(frame(
            &format!("DriveCmd_J{j}"),
            &[
                (&format!("PosCmd_J{j}"), 0.3),
                (&format!("VelCmd_J{j}"), 0.0),
                (&format!("Kp_J{j}"), 200.0),
                (&format!("Kd_J{j}"), 2.0),
                (&format!("TorqueFf_J{j}"), 10.0),
            ],
        ));
    }
    sim.step(0, &mut |_| {});
    (sim, cmds)
}

#[divan::bench(sample_count = 20)]
fn one_second_of_robot(b: divan::Bencher) {
    b.with_inputs(setup).bench_local_values(|(mut sim, cmds)| {
        let mut n = 0u64;
        for k in 1..=1000u64 {
            let t = k * 1_000_000;
            for c in &cmds {
                sim.on_frame(c, t);
            }
            sim.step(t, &mut |f| {
                n += 1;
                black_box(f);
            });
        }
        n
    });
}

#[divan::bench]
fn one_physics_step_with_frames(b: divan::Bencher) {
    let (mut sim, cmds) = setup();
    let mut t = 0u64;
    b.bench_local(|| {
        t += 250_000;
        for c in &cmds {
            sim.on_frame(c, t);
        }
        let mut n = 0u32;
        sim.step(t, &mut |f| {
            n += 1;
            black_box(f);
        });
        n
    });
}
