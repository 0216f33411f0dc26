//! Property tests of the models: B(q) symmetric positive definite, forward(inverse(q̈)) = q̈,
//! and the URDF chain equal to the closed form for random two-link parameters.

use nalgebra::{DMatrix, Vector3};
use proptest::prelude::*;

use super::{ChainModel, RobotModel, TwoLinkArm, TwoLinkParams};

fn arm6() -> ChainModel {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/urdf/arm6.urdf");
    ChainModel::from_urdf_file(&p, None).expect("fixture")
}

fn assert_spd(b: &DMatrix<f64>) -> Result<(), TestCaseError> {
    let n = b.nrows();
    for i in 0..n {
        for j in 0..n {
            prop_assert!((b[(i, j)] - b[(j, i)]).abs() <= 1e-12 * (1.0 + b[(i, j)].abs()));
        }
    }
    let eig = b.clone().symmetric_eigen();
    prop_assert!(
        eig.eigenvalues.iter().all(|&l| l > 0.0),
        "eigenvalues {:?}",
        eig.eigenvalues
    );
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn two_link_urdf(l1: f64, l2: f64, m1: f64, m2: f64, r1: f64, r2: f64, i1: f64, i2: f64) -> String {
    // A flat plate in the arm's plane (ixx + iyy = izz): a body's inertia, and the same planar
    // dynamics as izz alone, since both joints turn about z.
    let (h1, h2) = (i1 / 2.0, i2 / 2.0);
    format!(
        r#"<robot name="p"><link name="base"/>
        <link name="s1"><inertial><origin xyz="{r1} 0 0"/><mass value="{m1}"/><inertia ixx="{h1}" ixy="0" ixz="0" iyy="{h1}" iyz="0" izz="{i1}"/></inertial></link>
        <link name="s2"><inertial><origin xyz="{r2} 0 0"/><mass value="{m2}"/><inertia ixx="{h2}" ixy="0" ixz="0" iyy="{h2}" iyz="0" izz="{i2}"/></inertial></link>
        <link name="tip"/>
        <joint name="j1" type="continuous"><axis xyz="0 0 1"/><parent link="base"/><child link="s1"/></joint>
        <joint name="j2" type="continuous"><origin xyz="{l1} 0 0"/><axis xyz="0 0 1"/><parent link="s1"/><child link="s2"/></joint>
        <joint name="jt" type="fixed"><origin xyz="{l2} 0 0"/><parent link="s2"/><child link="tip"/></joint></robot>"#
    )
}

proptest! {
    #[test]
    fn two_link_mass_matrix_spd_and_dynamics_invert(
        l1 in 0.1f64..2.0, l2 in 0.1f64..2.0, m1 in 0.1f64..10.0, m2 in 0.1f64..10.0,
        f1 in 0.05f64..1.0, f2 in 0.05f64..1.0, i1 in 0.0f64..0.5, i2 in 0.001f64..0.5,
        q in prop::array::uniform2(-6.3f64..6.3), qd in prop::array::uniform2(-5.0f64..5.0),
        qdd in prop::array::uniform2(-20.0f64..20.0),
    ) {
        let mut p = TwoLinkParams::book(l1, l2, m1, m2, 9.81);
        p.r1_m = f1 * l1;
        p.r2_m = f2 * l2;
        p.i1_kg_m2 = i1;
        p.i2_kg_m2 = i2;
        let a = TwoLinkArm::new(p).expect("valid");
        let mut b = DMatrix::zeros(2, 2);
        a.mass_matrix(&q, &mut b).expect("sized");
        assert_spd(&b)?;
        let mut tau = [0.0; 2];
        a.inverse_dynamics(&q, &qd, &qdd, &mut tau).expect("sized");
        let mut back = [0.0; 2];
        a.forward_dynamics(&q, &qd, &tau, &mut back).expect("spd");
        for k in 0..2 {
            prop_assert!((back[k] - qdd[k]).abs() < 1e-8 * (1.0 + qdd[k].abs()));
        }
        // The URDF chain with the same parameters agrees with the closed form.
        let chain = ChainModel::from_urdf_str(&two_link_urdf(l1, l2, m1, m2, f1 * l1, f2 * l2, i1, i2), None)
            .expect("urdf")
            .with_gravity(Vector3::new(0.0, -9.81, 0.0))
            .expect("finite");
        let mut tc = [0.0; 2];
        chain.inverse_dynamics(&q, &qd, &qdd, &mut tc).expect("sized");
        for k in 0..2 {
            prop_assert!((tc[k] - tau[k]).abs() < 1e-9 * (1.0 + tau[k].abs()), "{tc:?} vs {tau:?}");
        }
    }

    #[test]
    fn arm6_mass_matrix_spd_and_dynamics_invert(
        q in prop::array::uniform6(-3.2f64..3.2),
        qd in prop::array::uniform6(-3.0f64..3.0),
        qdd in prop::array::uniform6(-10.0f64..10.0),
    ) {
        let m = arm6();
        let mut b = DMatrix::zeros(6, 6);
        m.mass_matrix(&q, &mut b).expect("sized");
        assert_spd(&b)?;
        let mut tau = [0.0; 6];
        m.inverse_dynamics(&q, &qd, &qdd, &mut tau).expect("sized");
        let mut back = [0.0; 6];
        m.forward_dynamics(&q, &qd, &tau, &mut back).expect("spd");
        for k in 0..6 {
            prop_assert!((back[k] - qdd[k]).abs() < 1e-7 * (1.0 + qdd[k].abs()), "{back:?} vs {qdd:?}");
        }
    }

    #[test]
    fn arbitrary_urdf_text_never_panics(s in "\\PC{0,200}") {
        let _ = ChainModel::from_urdf_str(&s, None);
        let wrapped = format!("<robot name=\"x\">{s}</robot>");
        let _ = ChainModel::from_urdf_str(&wrapped, None);
    }
}
