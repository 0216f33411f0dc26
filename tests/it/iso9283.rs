//! ISO 9283 (book ch. 15) end to end: the shipped cycle (config/examples/iso9283.toml) is the
//! test cube of the digest's geometry, reached by inverse kinematics; a shortened run of it
//! through `cangate run` and `cangate report --iso9283` gives finite, small AP and RP for the
//! simulated robot, and a worse AP when the controller's gains are cut.

use std::path::{Path, PathBuf};

use cangate::model::RobotModel;
use cangate::report::data::StateRow;
use cangate::report::iso_run::{IsoReport, analyse};
use cangate::report::iso9283::cube_points;
use nalgebra::{Isometry3, Matrix6xX, Vector3, Vector6};

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/examples/iso9283.toml")
}

/// The cycle's geometry: the cube's centre is the tool position at `HOME` (the arm's
/// most-used pose in the other examples), its edge `EDGE_M`, the orientation held at HOME's.
const HOME: [f64; 6] = [0.0, -1.2, 1.4, -1.5, -1.2, 0.0];
const EDGE_M: f64 = 0.15;
/// Pass-through points of the linear path P5 → P3.
const PATH_POINTS: usize = 12;

/// Joint positions that put the tool at `target` (Newton steps on the 6-D pose error,
/// started at `seed`).
fn ik(m: &dyn RobotModel, target: &Isometry3<f64>, seed: &[f64]) -> Vec<f64> {
    let mut q = seed.to_vec();
    let mut jac = Matrix6xX::zeros(m.dof());
    for _ in 0..100 {
        let x = m.forward_kinematics(&q).expect("fk");
        let dp = target.translation.vector - x.translation.vector;
        let dr = (target.rotation * x.rotation.inverse()).scaled_axis();
        let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
        if e.norm() < 1e-13 {
            break;
        }
        m.jacobian(&q, &mut jac).expect("jacobian");
        let j = nalgebra::Matrix6::from_iterator(jac.iter().copied());
        let dq = j.lu().solve(&e).expect("J invertible on the cube");
        for (a, d) in q.iter_mut().zip(dq.iter()) {
            *a += d;
        }
    }
    q
}

fn round(q: &[f64]) -> Vec<f64> {
    q.iter().map(|v| (v * 1e6).round() / 1e6).collect()
}

/// One cycle: P1 (dwell), P2..P5 each with a dwell, the linear path P5 → P3 through dense
/// pass-through points, a dwell at its end, back to P1. (points, times).
fn cycle(m: &dyn RobotModel) -> (Vec<Vec<f64>>, Vec<f64>) {
    let home = m.forward_kinematics(&HOME).expect("fk");
    let c: [f64; 3] = home.translation.vector.into();
    let p = cube_points(c, EDGE_M);
    let at = |x: [f64; 3]| Isometry3::from_parts(Vector3::from(x).into(), home.rotation);
    let mut q = HOME.to_vec();
    let mut pose_q = Vec::new();
    for x in p {
        q = ik(m, &at(x), &q);
        pose_q.push(round(&q));
    }
    let (dwell, mv) = (0.5, 1.0);
    let mut pts = vec![pose_q[0].clone(), pose_q[0].clone()];
    let mut t = vec![0.0, dwell];
    for pq in &pose_q[1..] {
        pts.push(pq.clone());
        t.push(t[t.len() - 1] + mv);
        pts.push(pq.clone());
        t.push(t[t.len() - 1] + dwell);
    }
    let (a, b) = (Vector3::from(p[4]), Vector3::from(p[2]));
    let seg = 1.5 / (PATH_POINTS + 1) as f64;
    let mut q = pose_q[4].clone();
    for k in 1..=PATH_POINTS {
        let x = a + (b - a) * (k as f64 / (PATH_POINTS + 1) as f64);
        q = ik(m, &at(x.into()), &q);
        pts.push(round(&q));
        t.push(t[t.len() - 1] + seg);
    }
    for (pq, dt) in [(&pose_q[2], seg), (&pose_q[2], dwell), (&pose_q[0], mv)] {
        pts.push(pq.clone());
        t.push(t[t.len() - 1] + dt);
    }
    let t = t.iter().map(|v| (v * 1e6).round() / 1e6).collect();
    (pts, t)
}

fn toml_rows(pts: &[Vec<f64>], t: &[f64]) -> String {
    let rows: Vec<String> = pts
        .iter()
        .map(|r| {
            format!(
                "  [{}],",
                r.iter()
                    .map(|v| format!("{v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
        .collect();
    format!(
        "points_rad = [\n{}\n]\ntimes_s = [{}]",
        rows.join("\n"),
        t.iter()
            .map(|v| format!("{v}"))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

#[test]
fn the_shipped_cycle_is_the_test_cube_of_the_digest() {
    let loaded = cangate::config::load(&shipped()).expect("config");
    let model = loaded.file.model.build(loaded.base_dir()).expect("model");
    let (pts, t) = cycle(model.as_ref());
    let tr = &loaded.file.trajectory;
    assert!(
        tr.points_rad == pts && tr.times_s == t,
        "the shipped trajectory is not the cycle computed here; put this in [trajectory]:\n{}",
        toml_rows(&pts, &t)
    );
    assert_eq!(tr.repeat, Some(30), "ISO 9283: 30 cycles");
}

/// The shipped config with `repeat` cycles and `edit` applied to its text.
fn shortened(repeat: u32, edit: &dyn Fn(String) -> String) -> cangate::config::Loaded {
    let text = std::fs::read_to_string(shipped()).expect("read the config");
    assert!(text.contains("repeat = 30\n"));
    let text = edit(text.replace("repeat = 30\n", &format!("repeat = {repeat}\n")));
    cangate::config::parse(&text, &shipped()).expect("the edited config parses")
}

/// Runs `cycles` cycles of `cfg` on the lockstep pair (simulated clock, in process) and takes
/// each tick's joint state as the journal writes it to `/gateway/joint_state`.
fn run_cycles(cfg: &cangate::config::Loaded, cycles: u32) -> Vec<StateRow> {
    use cangate::harness::lockstep::Lockstep;
    let mut ls = Lockstep::new(cfg, 7, &[]).expect("lockstep");
    let steps = ((9.5 * f64::from(cycles) + 2.0) * 4000.0) as u64;
    let mut rows = Vec::new();
    for _ in 0..steps {
        if ls.step() {
            let gw = ls.gw();
            rows.push(StateRow {
                t_ns: ls.t_ns,
                name: Vec::new(),
                position: gw.q().to_vec(),
                velocity: gw.qd().to_vec(),
                reference: gw.q_ref().to_vec(),
                reference_velocity: gw.qd_ref().to_vec(),
                error: Vec::new(),
            });
        }
    }
    assert!(
        ls.gw().supervisor().stops().is_empty(),
        "the cycle ran without a stop"
    );
    rows
}

fn iso_of(cfg: &cangate::config::Loaded, cycles: u32) -> IsoReport {
    let model = cfg.file.model.build(cfg.base_dir()).expect("model");
    let rows = run_cycles(cfg, cycles);
    analyse(&cfg.file.trajectory.points_rad, model.as_ref(), &rows).expect("ISO figures")
}

fn worst_ap(r: &IsoReport) -> f64 {
    r.poses
        .iter()
        .map(|p| p.stats.position.ap_m)
        .fold(0.0, f64::max)
}

/// Two cycles of the 6-joint arm's dynamics on the lockstep pair, twice (42 s of simulated
/// time): about 3 s in the test profile (opt-level 1, Cargo.toml), minutes unoptimised.
#[test]
fn iso_figures_of_a_short_cycle_are_small_and_cut_gains_make_them_worse() {
    let cycles = 2;
    let nominal = iso_of(&shortened(cycles, &|t| t), cycles);
    assert_eq!(nominal.cycles, cycles as usize, "{nominal:?}");
    assert_eq!(nominal.poses.len(), 5);
    for p in &nominal.poses {
        let s = &p.stats.position;
        assert_eq!((s.n, p.unsettled), (cycles as usize, 0), "{p:?}");
        assert!(
            s.ap_m.is_finite() && s.ap_m < 1e-3,
            "{}: AP {} m",
            p.pose,
            s.ap_m
        );
        assert!(
            s.rp_m.is_finite() && s.rp_m < 1e-4,
            "{}: RP {} m",
            p.pose,
            s.rp_m
        );
    }
    let path = nominal.path.as_ref().expect("the linear path's figures");
    assert_eq!((path.stats.cycles, path.via_points), (cycles as usize, 12));
    assert!(
        path.stats.at_m.is_finite() && path.stats.at_m < 5e-3,
        "{path:?}"
    );
    assert!(
        path.stats.rt_m.is_finite() && path.stats.rt_m < 1e-3,
        "{path:?}"
    );
    // The same cycle with the shoulder and elbow gains cut from ω = 30 to 10 rad/s (critically
    // damped) and the wrists' drive stiffness to a fifth: the arm lands farther off.
    let soft = |t: String| {
        t.replace(
            "kp_1_s2 = [900.0, 900.0, 900.0,",
            "kp_1_s2 = [100.0, 100.0, 100.0,",
        )
        .replace("kd_1_s = [60.0, 60.0, 60.0,", "kd_1_s = [20.0, 20.0, 20.0,")
        .replace(
            "drive_kp_nm_rad = [0.0, 0.0, 0.0, 50.0, 55.0, 57.0]",
            "drive_kp_nm_rad = [0.0, 0.0, 0.0, 10.0, 11.0, 11.4]",
        )
    };
    let cfg = shortened(cycles, &soft);
    assert!(cfg.text.contains("kp_1_s2 = [100.0") && cfg.text.contains("[0.0, 0.0, 0.0, 10.0"));
    let worse = iso_of(&cfg, cycles);
    eprintln!(
        "worst AP: nominal {} m, soft gains {} m",
        worst_ap(&nominal),
        worst_ap(&worse)
    );
    for (a, b) in nominal.poses.iter().zip(&worse.poses) {
        eprintln!(
            "{}: AP {:.3e} -> {:.3e} m, RP {:.3e} -> {:.3e} m",
            a.pose,
            a.stats.position.ap_m,
            b.stats.position.ap_m,
            a.stats.position.rp_m,
            b.stats.position.rp_m
        );
    }
    assert!(
        worst_ap(&worse) > 2.0 * worst_ap(&nominal),
        "soft gains {} m vs nominal {} m",
        worst_ap(&worse),
        worst_ap(&nominal)
    );
}
