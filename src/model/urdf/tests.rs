//! Tests of the URDF loader: structures refused, trees reduced to chains.

use super::*;
use crate::model::{LockedJoint, RobotModel};

const GOOD_HEAD: &str = r#"<robot name="t">
  <link name="a"/><link name="b"/><link name="c"/>"#;

fn err_of(xml: &str) -> String {
    match ChainModel::from_urdf_str(xml, None) {
        Ok(_) => "ok".to_string(),
        Err(e) => e.to_string(),
    }
}

#[test]
fn refuses_bad_structures() {
    let branched = format!(
        "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint>\
         <joint name=\"j2\" type=\"revolute\"><parent link=\"a\"/><child link=\"c\"/></joint></robot>"
    );
    let e = err_of(&branched);
    assert!(
        e.contains("several candidate tool links (b, c)") && e.contains("--tool"),
        "{e}"
    );
    let m = ChainModel::from_urdf_str(&branched, Some("c")).expect("a chain to c");
    assert_eq!(m.joint_names(), ["j2"]);
    assert_eq!(
        m.locked(),
        [LockedJoint {
            joint: "j1".into(),
            position: 0.0,
            off_link: "a".into()
        }]
    );
    let missing = format!(
        "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"zz\"/></joint></robot>"
    );
    let e = err_of(&missing);
    assert!(e.contains("joint j1") && e.contains("zz"), "{e}");
    let lp = format!(
        "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint>\
         <joint name=\"j2\" type=\"revolute\"><parent link=\"b\"/><child link=\"c\"/></joint>\
         <joint name=\"j3\" type=\"revolute\"><parent link=\"c\"/><child link=\"a\"/></joint></robot>"
    );
    let e = err_of(&lp);
    assert!(e.contains("loop"), "{e}");
    let two_roots = format!(
        "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint></robot>"
    );
    assert!(err_of(&two_roots).contains("several root links"));
    let nan = format!(
        "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><origin xyz=\"0 NaN 0\"/><parent link=\"a\"/><child link=\"b\"/></joint>\
         <joint name=\"j2\" type=\"revolute\"><parent link=\"b\"/><child link=\"c\"/></joint></robot>"
    );
    let e = err_of(&nan);
    assert!(e.contains("joint j1") && e.contains("finite"), "{e}");
    let badmass = r#"<robot name="t"><link name="a"/><link name="b"><inertial><mass value="-1"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
        <joint name="j1" type="revolute"><parent link="a"/><child link="b"/></joint></robot>"#;
    let e = err_of(badmass);
    assert!(e.contains("link b"), "{e}");
    let floating = r#"<robot name="t"><link name="a"/><link name="b"/>
        <joint name="j1" type="floating"><parent link="a"/><child link="b"/></joint></robot>"#;
    assert!(err_of(floating).contains("joint j1"));
    let zero_axis = r#"<robot name="t"><link name="a"/><link name="b"/>
        <joint name="j1" type="revolute"><axis xyz="0 0 0"/><parent link="a"/><child link="b"/></joint></robot>"#;
    assert!(err_of(zero_axis).contains("axis"));
    assert!(err_of("<robot").starts_with("URDF <string>"));
    assert!(err_of("not xml at all").contains("URDF"));
    let good = format!(
        "{GOOD_HEAD}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/></joint>\
         <joint name=\"j2\" type=\"prismatic\"><parent link=\"b\"/><child link=\"c\"/></joint></robot>"
    );
    assert_eq!(err_of(&good), "ok");
    assert!(
        ChainModel::from_urdf_str(&good, Some("nope"))
            .err()
            .map(|e| e.to_string().contains("nope"))
            .unwrap_or(false)
    );
}

/// A two-link chain whose moving link has inertia `ixx iyy izz ixy`.
fn with_inertia(ixx: f64, iyy: f64, izz: f64, ixy: f64) -> String {
    format!(
        r#"<robot name="t"><link name="a"/><link name="b"><inertial><mass value="1"/><inertia ixx="{ixx}" ixy="{ixy}" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial></link>
        <joint name="j1" type="revolute"><parent link="a"/><child link="b"/></joint></robot>"#
    )
}

#[test]
fn refuses_an_inertia_no_body_has() {
    // izz 3 > ixx 1 + iyy 1: the triangle inequality (the red-team's case).
    let e = err_of(&with_inertia(1.0, 1.0, 3.0, 0.0));
    assert!(
        e.contains("link b") && e.contains("triangle inequality"),
        "{e}"
    );
    // Off-diagonal terms larger than the diagonal allows: a negative principal moment.
    let e = err_of(&with_inertia(1.0, 1.0, 1.0, 2.0));
    assert!(
        e.contains("link b") && e.contains("positive semi-definite"),
        "{e}"
    );
    // A rod (0, I, I), a point mass (0, 0, 0) and a sphere are bodies.
    for (ixx, iyy, izz) in [(0.0, 0.5, 0.5), (0.0, 0.0, 0.0), (0.4, 0.4, 0.4)] {
        assert_eq!(err_of(&with_inertia(ixx, iyy, izz, 0.0)), "ok");
    }
    // A CAD export's rounding just past the edge is allowed.
    assert_eq!(err_of(&with_inertia(0.001, 0.001, 0.0020000001, 0.0)), "ok");
}

#[test]
fn a_urdf_file_is_read_only_when_regular() {
    let e = ChainModel::from_urdf_file(Path::new("/dev/zero"), None)
        .err()
        .map(|e| e.to_string());
    assert_eq!(
        e.as_deref(),
        Some("URDF /dev/zero: not a regular file (a character device)")
    );
}

/// A long fixed side branch (a cable model, a CAD export of many frames) is merged without
/// deep recursion, and without a tool the tip is found in one pass.
#[test]
fn a_long_side_branch_is_merged_iteratively() {
    let n = 5_000;
    let mut xml = String::from(
        r#"<robot name="t"><link name="base"/><link name="l1"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>"#,
    );
    xml.push_str(
        r#"<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/></joint>"#,
    );
    let mut parent = "l1".to_string();
    for k in 0..n {
        let link = format!("c{k}");
        xml.push_str(&format!(
            r#"<link name="{link}"><inertial><origin xyz="0.001 0 0"/><mass value="0.001"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link><joint name="f{k}" type="fixed"><origin xyz="0.0001 0 0"/><parent link="{parent}"/><child link="{link}"/></joint>"#
        ));
        parent = link;
    }
    xml.push_str("</robot>");
    let m = ChainModel::from_urdf_str(&xml, Some("l1")).expect("loads");
    assert!((m.moving_mass_kg() - (1.0 + n as f64 * 0.001)).abs() < 1e-9);
    let auto = ChainModel::from_urdf_str(&xml, None).expect("loads");
    assert_eq!(auto.tool_link(), format!("c{}", n - 1));
}
