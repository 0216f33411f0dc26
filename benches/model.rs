//! Model and controller benchmarks (budgets: docs/ARCHITECTURE.md, "Performance budgets"):
//! two-link dynamics ≤ 100 ns; 6-joint URDF inverse dynamics ≤ 2 µs; its mass matrix ≤ 5 µs;
//! one 6-joint inverse-dynamics controller step ≤ 10 µs.

use std::path::Path;
use std::sync::Arc;

use cangate::control::{
    Controller, InverseDynamicsController, InverseDynamicsGains, JointState, Reference,
};
use cangate::joints::JointCommand;
use cangate::model::{ChainModel, RobotModel, TwoLinkArm, TwoLinkParams};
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
