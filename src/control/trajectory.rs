//! Joint trajectories (book ch. 9). Each is planned once (allocating at most at construction)
//! and sampled at any time t in s without allocating. Before t = 0 a trajectory holds its
//! start, after its duration it holds its end (velocity and acceleration zero).

use super::ControlError;

mod quintic;
mod trapezoid;
mod via;

pub use quintic::Quintic;
pub use trapezoid::{SyncTrapezoid, Trapezoid};
pub use via::ViaPoints;

/// A planned joint trajectory.
pub trait Trajectory: Send + Sync {
    /// Number of joints.
    fn dof(&self) -> usize;
    /// Duration in s.
    fn duration_s(&self) -> f64;
    /// Position (rad or m), velocity and acceleration of every joint at `t_s`.
    fn sample(
        &self,
        t_s: f64,
        q: &mut [f64],
        qd: &mut [f64],
        qdd: &mut [f64],
    ) -> Result<(), ControlError>;
}

fn bad(field: impl Into<String>, reason: impl Into<String>) -> ControlError {
    ControlError::InvalidParam {
        field: field.into(),
        reason: reason.into(),
    }
}

fn check_out(n: usize, q: &[f64], qd: &[f64], qdd: &[f64]) -> Result<(), ControlError> {
    super::check_n("q", n, q.len())?;
    super::check_n("qd", n, qd.len())?;
    super::check_n("qdd", n, qdd.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn trapezoid_table_rows() {
        // Computed from eqs. (9.9)–(9.13) (the book prints no numbers):
        // (q_i, q_f, t_f, |q''_c|) -> t_c, q'_c, q(t_c), q(t_f/2), q(t_f − t_c).
        let rows = [
            (
                0.0, 1.0, 2.0, 2.0, 0.292893, 0.585786, 0.085786, 0.5, 0.914214,
            ),
            (0.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5),
            (
                1.0, -0.5, 3.0, 1.0, 0.633975, -0.633975, 0.799038, 0.25, -0.299038,
            ),
            (0.0, 90.0, 4.0, 30.0, 1.0, 30.0, 15.0, 45.0, 75.0),
        ];
        for (qi, qf, tf, a, tc, vc, qtc, qm, qtftc) in rows {
            let p = Trapezoid::new(qi, qf, tf, a).expect("feasible");
            assert!(close(p.t_c_s(), tc, 1e-6), "t_c {}", p.t_c_s());
            assert!(close(p.cruise_velocity(), vc, 1e-6));
            assert!(close(p.sample(tc).0, qtc, 1e-6));
            assert!(close(p.sample(tf / 2.0).0, qm, 1e-9));
            assert!(close(p.sample(tf - tc).0, qtftc, 1e-6));
            assert_eq!(p.sample(0.0), (qi, 0.0, 0.0));
            assert_eq!(p.sample(tf), (qf, 0.0, 0.0));
            // Continuity at the phase boundaries.
            for tb in [tc, tf - tc] {
                let (a0, v0, _) = p.sample(tb - 1e-9);
                let (a1, v1, _) = p.sample(tb + 1e-9);
                assert!(close(a0, a1, 1e-7) && close(v0, v1, 1e-6));
            }
        }
        assert!(matches!(
            Trapezoid::new(0.0, 1.0, 2.0, 0.9),
            Err(ControlError::Infeasible(_))
        ));
        assert!(Trapezoid::new(0.0, 1.0, 0.0, 1.0).is_err());
        assert!(Trapezoid::new(0.0, 1.0, 2.0, f64::NAN).is_err());
        let still = Trapezoid::new(0.3, 0.3, 1.0, 1.0).expect("degenerate");
        assert_eq!(still.sample(0.5), (0.3, 0.0, 0.0));
    }

    #[test]
    fn sync_trapezoid_arrives_together_and_honours_limits() {
        let p = SyncTrapezoid::new(
            &[0.0, 1.0, 0.0],
            &[2.0, 0.5, 0.0],
            &[1.0, 2.0, 1.0],
            &[2.0, 1.0, 1.0],
            None,
        )
        .expect("plan");
        // Joint 0: Δ = 2 ≥ v²/a = 0.5 → 2/1 + 1/2 = 2.5 s. Joint 1: Δ = .5 < 4 → 2√.5 = 1.414 s.
        assert!(close(p.duration_s(), 2.5, 1e-12));
        let (mut q, mut qd, mut qdd) = ([0.0; 3], [0.0; 3], [0.0; 3]);
        p.sample(2.5, &mut q, &mut qd, &mut qdd).expect("sample");
        assert_eq!(q, [2.0, 0.5, 0.0]);
        p.sample(1.25, &mut q, &mut qd, &mut qdd).expect("sample");
        assert!(
            close(qd[0], 1.0, 1e-12),
            "slowest joint cruises at its limit"
        );
        assert!(matches!(
            SyncTrapezoid::new(&[0.0], &[2.0], &[1.0], &[2.0], Some(2.0)),
            Err(ControlError::Infeasible(_))
        ));
        assert!(SyncTrapezoid::new(&[0.0], &[2.0], &[0.0], &[2.0], None).is_err());
        // Triangular: Δ = 0.25 < v²/a → t = 2 sqrt(0.25/1) = 1, peak 0.5.
        let tri = SyncTrapezoid::new(&[0.0], &[0.25], &[1.0], &[1.0], None).expect("plan");
        assert!(close(tri.duration_s(), 1.0, 1e-12));
        tri.sample(0.5, &mut q[..1], &mut qd[..1], &mut qdd[..1])
            .expect("sample");
        assert!(close(qd[0], 0.5, 1e-9));
        let none = SyncTrapezoid::new(&[0.3], &[0.3], &[1.0], &[1.0], None).expect("plan");
        none.sample(0.1, &mut q[..1], &mut qd[..1], &mut qdd[..1])
            .expect("sample");
        assert_eq!(q[0], 0.3);
    }

    #[test]
    fn via_points_test_vector() {
        // Computed from eqs. (9.14)–(9.40), end corrections included: q = [0, 1, 3, 2],
        // t = [0, 2, 4, 6], |q''| = 4.
        let pts: [&[f64]; 4] = [&[0.0], &[1.0], &[3.0], &[2.0]];
        let v = ViaPoints::new(&pts, &[0.0, 2.0, 4.0, 6.0], &[4.0]).expect("plan");
        let want = [
            (0.0, 0.0),
            (0.1, 0.02),
            (1.0, 0.483315),
            (2.0, 1.0073),
            (3.0, 2.0),
            (4.0, 2.928115),
            (5.0, 2.483315),
            (5.9, 2.02),
            (6.0, 2.0),
        ];
        let (mut q, mut qd, mut qdd) = ([0.0], [0.0], [0.0]);
        for (t, qw) in want {
            v.sample(t, &mut q, &mut qd, &mut qdd).expect("sample");
            assert!(close(q[0], qw, 1e-6), "q({t}) = {} want {qw}", q[0]);
        }
        v.sample(1.0, &mut q, &mut qd, &mut qdd).expect("sample");
        assert!(close(qd[0], 0.516685, 1e-6));
        v.sample(3.0, &mut q, &mut qd, &mut qdd).expect("sample");
        assert!(close(qd[0], 1.0, 1e-12));
        // Continuity of q and qd everywhere.
        let mut prev = (0.0, 0.0);
        for i in 0..=60000 {
            let t = i as f64 * 1e-4;
            v.sample(t, &mut q, &mut qd, &mut qdd).expect("sample");
            if i > 0 {
                assert!(
                    (q[0] - prev.0).abs() < 1e-3 && (qd[0] - prev.1).abs() < 4.0 * 1e-4 + 1e-9,
                    "t {t}"
                );
            }
            assert!(qdd[0].abs() <= 4.0 + 1e-12);
            prev = (q[0], qd[0]);
        }
        // Infeasible: too small an acceleration.
        assert!(matches!(
            ViaPoints::new(&pts, &[0.0, 2.0, 4.0, 6.0], &[0.1]),
            Err(ControlError::Infeasible(_))
        ));
        assert!(ViaPoints::new(&pts, &[0.0, 2.0, 2.0, 6.0], &[4.0]).is_err());
        // Two points fall back to the §9.1 trapezoid.
        let two = ViaPoints::new(&[&[0.0], &[1.0]], &[0.0, 2.0], &[2.0]).expect("plan");
        two.sample(0.292893, &mut q, &mut qd, &mut qdd)
            .expect("sample");
        assert!(close(q[0], 0.085786, 1e-6));
        two.sample(1.0, &mut q, &mut qd, &mut qdd).expect("sample");
        assert!(close(q[0], 0.5, 1e-9));
    }

    #[test]
    fn quintic_ends_and_limits() {
        let p = Quintic::with_limits(&[0.0, 1.0], &[1.0, -1.0], &[1.0, 1.0], &[2.0, 2.0])
            .expect("plan");
        let (mut q, mut qd, mut qdd) = ([0.0; 2], [0.0; 2], [0.0; 2]);
        p.sample(p.duration_s(), &mut q, &mut qd, &mut qdd)
            .expect("sample");
        assert!(close(q[0], 1.0, 1e-12) && close(q[1], -1.0, 1e-12) && qd[0].abs() < 1e-12);
        p.sample(p.duration_s() / 2.0, &mut q, &mut qd, &mut qdd)
            .expect("sample");
        assert!(qd[1].abs() <= 1.0 + 1e-12 && close(q[1], 0.0, 1e-12));
        for i in 0..1000 {
            p.sample(
                i as f64 * p.duration_s() / 1000.0,
                &mut q,
                &mut qd,
                &mut qdd,
            )
            .expect("sample");
            assert!(
                qd.iter().all(|v| v.abs() <= 1.0 + 1e-9)
                    && qdd.iter().all(|a| a.abs() <= 2.0 + 1e-9)
            );
        }
    }

    proptest! {
        #[test]
        fn sync_trapezoid_never_exceeds_limits(
            qi in prop::collection::vec(-3.0f64..3.0, 3),
            qf in prop::collection::vec(-3.0f64..3.0, 3),
            v in prop::collection::vec(0.1f64..5.0, 3),
            a in prop::collection::vec(0.1f64..10.0, 3),
            stretch in 1.0f64..2.0,
        ) {
            let p0 = SyncTrapezoid::new(&qi, &qf, &v, &a, None).expect("plan");
            let p = SyncTrapezoid::new(&qi, &qf, &v, &a, Some(p0.duration_s() * stretch)).expect("plan");
            let (mut q, mut qd, mut qdd) = ([0.0; 3], [0.0; 3], [0.0; 3]);
            let tf = p.duration_s();
            for i in 0..=200 {
                let t = tf * i as f64 / 200.0;
                p.sample(t, &mut q, &mut qd, &mut qdd).expect("sample");
                for j in 0..3 {
                    prop_assert!(qd[j].abs() <= v[j] * (1.0 + 1e-9), "v {} > {}", qd[j], v[j]);
                    prop_assert!(qdd[j].abs() <= a[j] * (1.0 + 1e-12));
                    let lo = qi[j].min(qf[j]) - 1e-9;
                    let hi = qi[j].max(qf[j]) + 1e-9;
                    prop_assert!(q[j] >= lo && q[j] <= hi);
                }
            }
            p.sample(tf, &mut q, &mut qd, &mut qdd).expect("sample");
            for j in 0..3 {
                prop_assert!((q[j] - qf[j]).abs() < 1e-9);
            }
        }
    }
}
