//! Known answers: the book digest's synthetic vectors (ch. 15, n = 5) and constructed clusters
//! whose offset and spread are known in closed form.

use super::*;
use nalgebra::{Translation3, UnitQuaternion};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn the_books_pose_vector() {
    let att = [
        [0.10, 0.0, 0.0],
        [0.0, 0.10, 0.0],
        [-0.10, 0.0, 0.0],
        [0.0, -0.10, 0.0],
        [0.0, 0.0, 0.10],
    ];
    let s = position_stats([0.0; 3], &att).expect("stats");
    assert_eq!(s.n, 5);
    assert!(close(s.barycentre_m[2], 0.02, 1e-12), "{s:?}");
    assert!(close(s.barycentre_m[0], 0.0, 1e-12) && close(s.barycentre_m[1], 0.0, 1e-12));
    assert!(close(s.ap_m, 0.020000, 5e-7), "{s:?}");
    assert!(close(s.ap_xyz_m[2], 0.02, 1e-12), "{s:?}");
    assert!(close(s.l_mean_m, 0.097584, 5e-7), "{s:?}");
    assert!(close(s.s_l_m, 0.009830, 5e-7), "{s:?}");
    assert!(close(s.rp_m, 0.127074, 5e-7), "{s:?}");
}

#[test]
fn the_books_angle_and_distance_vectors() {
    let (ap_c, rp_c) = angle_stats(10.0, &[10.0, 10.2, 9.9, 10.1, 9.8]).expect("angles");
    assert!(close(ap_c, 0.0, 1e-12), "{ap_c}");
    assert!(close(rp_c, 0.474342, 5e-7), "{rp_c}");
    let (ad, rd) = distance_stats(1.0, &[1.001, 0.999, 0.998]).expect("distance");
    // ISO's sign: AD = D̄ − D_c, the book's B = D_c − D̄ = 0.000667.
    assert!(close(ad, -0.000667, 5e-7), "{ad}");
    assert!(close(rd, 0.004583, 5e-7), "{rd}");
}

/// Poses at the command plus a known offset, spread on a sphere of radius r (six points on
/// the axes): AP = |offset|, l_j = r for all j, S_l = 0, RP = r. Orientations c0 ± d about z:
/// AP_c = c0 and RP_c = 3·S of {c0 + d, c0 − d, ...}.
#[test]
fn a_constructed_cluster_has_its_offset_and_spread() {
    let cmd = Isometry3::from_parts(
        Translation3::new(0.45, 0.10, 0.30),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
    );
    let offset = Vector3::new(0.001, -0.002, 0.0005);
    let r = 0.0004;
    let (c0, d) = (0.002, 0.0005);
    let dirs = [
        Vector3::x(),
        -Vector3::x(),
        Vector3::y(),
        -Vector3::y(),
        Vector3::z(),
        -Vector3::z(),
    ];
    let att: Vec<Isometry3<f64>> = dirs
        .iter()
        .enumerate()
        .map(|(j, dir)| {
            let c = if j % 2 == 0 { c0 + d } else { c0 - d };
            let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), c) * cmd.rotation;
            Isometry3::from_parts(
                Translation3::from(cmd.translation.vector + offset + dir * r),
                rot,
            )
        })
        .collect();
    let s = pose_stats(&cmd, &att).expect("stats");
    for k in 0..3 {
        assert!(close(s.position.ap_xyz_m[k], offset[k], 1e-12), "{s:?}");
    }
    assert!(close(s.position.ap_m, offset.norm(), 1e-12), "{s:?}");
    assert!(close(s.position.l_mean_m, r, 1e-12), "{s:?}");
    assert!(s.position.s_l_m < 1e-9, "{s:?}");
    assert!(close(s.position.rp_m, r, 1e-8), "{s:?}");
    // Six values alternating c0 ± d: S = d·sqrt(6/5).
    let s_c = d * (6.0f64 / 5.0).sqrt();
    assert!(close(s.ap_abc_rad[2], c0, 1e-12), "{s:?}");
    assert!(close(s.rp_abc_rad[2], 3.0 * s_c, 1e-12), "{s:?}");
    assert!(
        s.ap_abc_rad[0].abs() < 1e-12 && s.rp_abc_rad[1].abs() < 1e-12,
        "{s:?}"
    );
}

/// Four cycles along A→B, each shifted by the offset o plus ±r across the path and sampled
/// coarsely (samples between the planes): AT = |o|, RT = r on every plane.
#[test]
fn a_constructed_path_has_its_offset_and_spread() {
    let (a, b) = ([0.4, -0.1, 0.2], [0.5, 0.1, 0.35]);
    let (va, vb) = (Vector3::from(a), Vector3::from(b));
    let u = (vb - va).normalize();
    let n1 = u.cross(&Vector3::z()).normalize();
    let n2 = u.cross(&n1);
    let o = n1 * 0.0003 + n2 * 0.0001;
    let r = 0.0002;
    let cycles: Vec<Vec<[f64; 3]>> = [n1, -n1, n2, -n2]
        .iter()
        .map(|e| {
            (0..=37)
                .map(|k| {
                    let t = -0.05 + 1.1 * k as f64 / 37.0;
                    (va + (vb - va) * t + o + e * r).into()
                })
                .collect()
        })
        .collect();
    let s = path_stats(a, b, &cycles, 9).expect("path");
    assert_eq!((s.cycles, s.planes, s.per_plane.len()), (4, 9, 9));
    assert!(close(s.length_m, (vb - va).norm(), 1e-12));
    assert!(close(s.at_m, o.norm(), 1e-12), "{s:?}");
    assert!(close(s.rt_m, r, 1e-9), "{s:?}");
    assert!(s.per_plane.iter().all(|p| p.n == 4), "{s:?}");
}

#[test]
fn too_few_or_bad_samples_are_errors_not_panics() {
    assert!(matches!(
        position_stats([0.0; 3], &[[0.0; 3]]),
        Err(IsoError::TooFew { n: 1, .. })
    ));
    assert!(matches!(
        position_stats([0.0; 3], &[[f64::NAN, 0.0, 0.0], [0.0; 3]]),
        Err(IsoError::NotFinite { .. })
    ));
    assert_eq!(
        path_stats([0.0; 3], [0.0; 3], &[], 9),
        Err(IsoError::EmptyPath)
    );
    assert!(path_stats([0.0; 3], [1.0, 0.0, 0.0], &[vec![]], 3).is_err());
}

#[test]
fn the_cube_points_sit_at_ten_percent_of_the_diagonal() {
    let (c, edge) = ([0.4, 0.0, 0.3], 0.2);
    let p = cube_points(c, edge);
    let l = edge * 3.0f64.sqrt();
    assert_eq!(p[0], c);
    let corners = [
        [-1.0, -1.0, 1.0],
        [1.0, 1.0, 1.0],
        [1.0, 1.0, -1.0],
        [-1.0, -1.0, -1.0],
    ];
    for (k, sgn) in corners.iter().enumerate() {
        let corner = Vector3::from(c) + Vector3::from(*sgn) * (edge / 2.0);
        let d = (Vector3::from(p[k + 1]) - corner).norm();
        assert!(close(d, 0.1 * l, 1e-12), "P{}: {d} vs {}", k + 2, 0.1 * l);
    }
    // All five on the diagonal plane x − y = const through the centre.
    for q in p {
        assert!(close(q[0] - q[1], c[0] - c[1], 1e-12), "{q:?}");
    }
    // P2 and P4 are opposite through P1.
    let mid = (Vector3::from(p[1]) + Vector3::from(p[3])) / 2.0;
    assert!((mid - Vector3::from(c)).norm() < 1e-12);
}
