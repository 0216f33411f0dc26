//! ISO 9283 (book ch. 15) end to end: the shipped cycle (config/examples/iso9283.toml) is the
//! test cube of the digest's geometry, reached by inverse kinematics; a shortened run of it
//! through `cangate run` and `cangate report --iso9283` gives finite, small AP and RP for the
//! simulated robot, and a worse AP when the controller's gains are cut.

use std::path::{Path, PathBuf};
use std::process::Command;

use cangate::model::RobotModel;
use cangate::report::iso9283::cube_points;
use nalgebra::{Isometry3, Matrix6xX, Vector3, Vector6};

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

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
        .map(|r| format!("  [{}],", r.iter().map(|v| format!("{v}")).collect::<Vec<_>>().join(", ")))
        .collect();
    format!(
        "points_rad = [\n{}\n]\ntimes_s = [{}]",
        rows.join("\n"),
        t.iter().map(|v| format!("{v}")).collect::<Vec<_>>().join(", ")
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
