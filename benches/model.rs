//! Model and controller benchmarks (budgets: docs/ARCHITECTURE.md, "Performance budgets"):
//! two-link dynamics ≤ 100 ns; 6-joint URDF inverse dynamics ≤ 2 µs; its mass matrix ≤ 5 µs;
//! one 6-joint inverse-dynamics controller step ≤ 10 µs. The `vs_pin_*` benches are cangate's
//! side of the comparison with Pinocchio's C++, `bash benches/model_vs_pinocchio.sh`.

use std::path::Path;
use std::sync::Arc;

use cangate::control::{
    Controller, InverseDynamicsController, InverseDynamicsGains, JointState, Reference,
};
use cangate::joints::JointCommand;
use cangate::model::{ChainModel, RobotModel, TwoLinkArm, TwoLinkParams, UrdfOptions};
use divan::black_box;
use nalgebra::{DMatrix, Matrix6xX};

fn main() {
    divan::main();
}

const Q6: [f64; 6] = [0.3, -1.1, 0.7, 2.0, -0.4, 1.3];
const QD6: [f64; 6] = [0.5, -0.2, 1.0, -1.5, 0.8, 2.0];
const QDD6: [f64; 6] = [1.0, 0.5, -2.0, 0.3, -0.7, 1.5];

fn arm6() -> ChainModel {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/urdf/arm6.urdf");
    match ChainModel::from_urdf_file(&p, None) {
        Ok(m) => m,
        Err(e) => panic!("fixture: {e}"),
    }
}

fn two_link() -> TwoLinkArm {
    match TwoLinkArm::new(TwoLinkParams::book(1.0, 1.0, 1.0, 1.0, 9.81)) {
        Ok(a) => a,
        Err(e) => panic!("params: {e}"),
    }
}

#[divan::bench]
fn two_link_inverse_dynamics(b: divan::Bencher) {
    let a = two_link();
    let mut tau = [0.0; 2];
    b.bench_local(|| {
        let _ = a.inverse_dynamics(
            black_box(&[0.5, 1.0]),
            black_box(&[1.0, 2.0]),
            black_box(&[0.5, -1.0]),
            &mut tau,
        );
        black_box(tau)
    });
}

#[divan::bench]
fn two_link_forward_dynamics(b: divan::Bencher) {
    let a = two_link();
    let mut qdd = [0.0; 2];
    b.bench_local(|| {
        let _ = a.forward_dynamics(
            black_box(&[0.5, 1.0]),
            black_box(&[1.0, 2.0]),
            black_box(&[3.0, -1.0]),
            &mut qdd,
        );
        black_box(qdd)
    });
}

#[divan::bench]
fn arm6_inverse_dynamics(b: divan::Bencher) {
    let m = arm6();
    let mut tau = [0.0; 6];
    b.bench_local(|| {
        let _ = m.inverse_dynamics(black_box(&Q6), black_box(&QD6), black_box(&QDD6), &mut tau);
        black_box(tau)
    });
}

#[divan::bench]
fn arm6_mass_matrix(b: divan::Bencher) {
    let m = arm6();
    let mut bm = DMatrix::zeros(6, 6);
    b.bench_local(|| {
        let _ = m.mass_matrix(black_box(&Q6), &mut bm);
        black_box(bm[(0, 0)])
    });
}

#[divan::bench]
fn arm6_forward_dynamics(b: divan::Bencher) {
    let m = arm6();
    let mut qdd = [0.0; 6];
    b.bench_local(|| {
        let _ = m.forward_dynamics(black_box(&Q6), black_box(&QD6), black_box(&QDD6), &mut qdd);
        black_box(qdd)
    });
}

#[divan::bench]
fn arm6_jacobian(b: divan::Bencher) {
    let m = arm6();
    let mut j = Matrix6xX::zeros(6);
    b.bench_local(|| {
        let _ = m.jacobian(black_box(&Q6), &mut j);
        black_box(j[(0, 0)])
    });
}

#[divan::bench]
fn arm6_inverse_dynamics_controller_step(b: divan::Bencher) {
    let gains = InverseDynamicsGains {
        kp_1_s2: vec![400.0; 6],
        kd_1_s: vec![40.0; 6],
        tau_max_nm: vec![150.0; 6],
    };
    let mut c = match InverseDynamicsController::new(Arc::new(arm6()), &gains) {
        Ok(c) => c,
        Err(e) => panic!("gains: {e}"),
    };
    let (s, mut r) = match (JointState::new(&Q6, &QD6), Reference::hold(&[0.0; 6])) {
        (Ok(s), Ok(r)) => (s, r),
        _ => panic!("state"),
    };
    r.qdd[..6].copy_from_slice(&QDD6);
    let mut out = JointCommand::zeros(6);
    b.bench_local(|| {
        let _ = c.step(black_box(&s), black_box(&r), 1e-3, &mut out);
        black_box(out.tau_nm[0])
    });
}

// Against Pinocchio (benches/model_vs_pinocchio.sh runs these with `--sample-count 7
// --sample-size 200000`, the method of benches/pinocchio/bench.cpp): each call takes the next of
// 256 states (q, q̇, q̈) drawn in [-1, 1) by splitmix64 from seed 1, the same states in the same
// order as the C++ program, on the same chains.

/// The 256 states of benches/pinocchio/bench.cpp for a model of `n` joints.
fn states(n: usize) -> Vec<[[f64; 8]; 3]> {
    let mut s: u64 = 1;
    let mut uniform = move || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 * f64::powi(2.0, -52) - 1.0
    };
    (0..256)
        .map(|_| {
            let mut st = [[0.0; 8]; 3];
            for v in &mut st {
                for x in &mut v[..n] {
                    *x = uniform();
                }
            }
            st
        })
        .collect()
}

fn vendor(file: &str, tool: &str, locked: &[(&str, f64)]) -> ChainModel {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/urdf/vendor")
        .join(file);
    let opts = UrdfOptions {
        tool_link: Some(tool.to_string()),
        locked_positions: locked.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
    };
    match ChainModel::from_urdf_file_with(&p, &opts) {
        Ok(m) => m,
        Err(e) => panic!("fixture: {e}"),
    }
}

/// The chains benches/model_vs_pinocchio.sh gives Pinocchio.
fn pin_model(name: &str) -> ChainModel {
    match name {
        "arm6" => arm6(),
        "ur5" => vendor("ur5_robot.urdf", "tool0", &[]),
        "panda" => vendor(
            "panda.urdf",
            "panda_hand_tcp",
            &[("panda_finger_joint1", 0.03)],
        ),
        _ => panic!("no model {name}"),
    }
}

fn pin_rnea(b: divan::Bencher, name: &str) {
    let m = pin_model(name);
    let n = m.dof();
    let st = states(n);
    let mut tau = [0.0; 8];
    let mut k = 0;
    b.bench_local(|| {
        let [q, qd, qdd] = &st[k & 255];
        k += 1;
        let _ = m.inverse_dynamics(&q[..n], &qd[..n], &qdd[..n], &mut tau[..n]);
        black_box(tau[0])
    });
}

fn pin_crba(b: divan::Bencher, name: &str) {
    let m = pin_model(name);
    let n = m.dof();
    let st = states(n);
    let mut bm = DMatrix::zeros(n, n);
    let mut k = 0;
    b.bench_local(|| {
        let q = &st[k & 255][0];
        k += 1;
        let _ = m.mass_matrix(&q[..n], &mut bm);
        black_box(bm[(0, n - 1)])
    });
}

fn pin_jacobian(b: divan::Bencher, name: &str) {
    let m = pin_model(name);
    let n = m.dof();
    let st = states(n);
    let mut j = Matrix6xX::zeros(n);
    let mut k = 0;
    b.bench_local(|| {
        let q = &st[k & 255][0];
        k += 1;
        let _ = m.jacobian(&q[..n], &mut j);
        black_box(j[(0, 0)])
    });
}

macro_rules! vs_pinocchio {
    ($($model:literal => $rnea:ident, $crba:ident, $jac:ident;)*) => {$(
        #[divan::bench]
        fn $rnea(b: divan::Bencher) {
            pin_rnea(b, $model);
        }
        #[divan::bench]
        fn $crba(b: divan::Bencher) {
            pin_crba(b, $model);
        }
        #[divan::bench]
        fn $jac(b: divan::Bencher) {
            pin_jacobian(b, $model);
        }
    )*};
}

vs_pinocchio! {
    "arm6" => vs_pin_arm6_rnea, vs_pin_arm6_crba, vs_pin_arm6_jacobian;
    "ur5" => vs_pin_ur5_rnea, vs_pin_ur5_crba, vs_pin_ur5_jacobian;
    "panda" => vs_pin_panda_rnea, vs_pin_panda_crba, vs_pin_panda_jacobian;
}
