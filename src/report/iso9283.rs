//! ISO 9283 performance figures (book ch. 15): pose accuracy AP and repeatability RP
//! (eqs. 15.1–15.5), distance accuracy AD and repeatability RD (15.6, 15.7), and the path
//! accuracy AT and repeatability RT on a linear path.
//!
//! Pure functions of attained and command poses; no I/O. Conventions (docs/ARCHITECTURE.md,
//! "Reports" in the README says how the recording feeds them):
//!
//! - **Positions** are in the base frame, metres. AP_x = x̄ − x_c, AP_y, AP_z likewise (ISO's
//!   signed components), AP_P = |x̄ − x_c| (15.1), RP = l̄ + 3·S_l with l_j the distance of
//!   the j-th attained position to the barycentre and S_l its sample standard deviation
//!   (n − 1) (15.3, 15.4).
//! - **Orientations**: the deviation of an attained orientation R_j from the command R_c is
//!   the rotation vector of R_j·R_cᵀ, in base axes; its x, y and z components are the angles
//!   a, b and c about the base axes (for the small deviations measured here they are the
//!   book's per-axis angles). AP_a = mean of a_j (the command's own angle is 0 by
//!   construction), RP_a = 3·S_a (15.2, 15.5); b and c likewise.
//! - **Distance**: AD = D̄ − D_c, ISO's sign (the book prints D_c − D̄, eq. 15.6): positive
//!   when the robot goes too far. RD = 3·S_D (15.7).
//! - **Path**: the command path is the segment A→B. It is cut by `planes` planes normal to it
//!   at s_i = L·i/(planes + 1), i = 1..planes (the ends, where the robot accelerates from and
//!   to rest, are left out). Each cycle's attained path crosses each plane once; the crossing
//!   x_ij is interpolated linearly between the two samples either side. Per plane, G_i is the
//!   barycentre of the crossings; AT_P = max_i |G_i − C_i| and RT_P = max_i (l̄_i + 3·S_li)
//!   with l_ij = |x_ij − G_i| (ISO 9283 §8 form of 15.1/15.3 along a path).

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

/// Why a figure cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IsoError {
    #[error("{what}: {n} samples, at least 2 are needed for a spread")]
    TooFew { what: &'static str, n: usize },
    #[error("{what}: a value is not finite")]
    NotFinite { what: &'static str },
    #[error("the command path has zero length")]
    EmptyPath,
}

/// Mean and sample standard deviation (n − 1) of `v`.
pub fn mean_std(v: &[f64], what: &'static str) -> Result<(f64, f64), IsoError> {
    if v.len() < 2 {
        return Err(IsoError::TooFew { what, n: v.len() });
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(IsoError::NotFinite { what });
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    Ok((mean, var.sqrt()))
}

/// Position accuracy and repeatability of one cluster (15.1, 15.3, 15.4).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PositionStats {
    /// Attained positions in the cluster.
    pub n: usize,
    /// The barycentre (x̄, ȳ, z̄), m.
    pub barycentre_m: [f64; 3],
    /// (AP_x, AP_y, AP_z) = barycentre − command, m.
    pub ap_xyz_m: [f64; 3],
    /// AP_P = |barycentre − command|, m.
    pub ap_m: f64,
    /// l̄: mean distance to the barycentre, m.
    pub l_mean_m: f64,
    /// S_l, m.
    pub s_l_m: f64,
    /// RP = l̄ + 3·S_l, m.
    pub rp_m: f64,
}

/// AP and RP of `attained` positions for the command position `command` (15.1, 15.3, 15.4).
pub fn position_stats(command: [f64; 3], attained: &[[f64; 3]]) -> Result<PositionStats, IsoError> {
    let what = "attained positions";
    if attained.len() < 2 {
        return Err(IsoError::TooFew {
            what,
            n: attained.len(),
        });
    }
    let pts: Vec<Vector3<f64>> = attained.iter().map(|p| Vector3::from(*p)).collect();
    if pts.iter().any(|p| !p.iter().all(|x| x.is_finite()))
        || !command.iter().all(|x| x.is_finite())
    {
        return Err(IsoError::NotFinite { what });
    }
    let g = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
    let ap = g - Vector3::from(command);
    let l: Vec<f64> = pts.iter().map(|p| (p - g).norm()).collect();
    let (l_mean, s_l) = mean_std(&l, what)?;
    Ok(PositionStats {
        n: pts.len(),
        barycentre_m: g.into(),
        ap_xyz_m: ap.into(),
        ap_m: ap.norm(),
        l_mean_m: l_mean,
        s_l_m: s_l,
        rp_m: l_mean + 3.0 * s_l,
    })
}

/// Accuracy and repeatability of one angle (15.2, 15.5): (mean − command, 3·S).
pub fn angle_stats(command: f64, attained: &[f64]) -> Result<(f64, f64), IsoError> {
    let (mean, s) = mean_std(attained, "attained angles")?;
    Ok((mean - command, 3.0 * s))
}

/// Distance accuracy and repeatability (15.6, 15.7): (AD = D̄ − D_c, RD = 3·S_D).
pub fn distance_stats(command: f64, attained: &[f64]) -> Result<(f64, f64), IsoError> {
    let (mean, s) = mean_std(attained, "attained distances")?;
    Ok((mean - command, 3.0 * s))
}

/// Pose accuracy and repeatability of one cluster: position and orientation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseStats {
    pub position: PositionStats,
    /// (AP_a, AP_b, AP_c): mean orientation deviation about the base x, y, z axes, rad.
    pub ap_abc_rad: [f64; 3],
    /// (RP_a, RP_b, RP_c) = 3·S about each base axis, rad.
    pub rp_abc_rad: [f64; 3],
}

/// AP and RP of attained tool poses for one command pose.
pub fn pose_stats(
    command: &Isometry3<f64>,
    attained: &[Isometry3<f64>],
) -> Result<PoseStats, IsoError> {
    let c = command.translation.vector;
    let pos: Vec<[f64; 3]> = attained
        .iter()
        .map(|p| p.translation.vector.into())
        .collect();
    let position = position_stats(c.into(), &pos)?;
    let rc_inv = command.rotation.inverse();
    let dev: Vec<Vector3<f64>> = attained
        .iter()
        .map(|p| (p.rotation * rc_inv).scaled_axis())
        .collect();
    let mut ap = [0.0; 3];
    let mut rp = [0.0; 3];
    for k in 0..3 {
        let a: Vec<f64> = dev.iter().map(|d| d[k]).collect();
        (ap[k], rp[k]) = angle_stats(0.0, &a)?;
    }
    Ok(PoseStats {
        position,
        ap_abc_rad: ap,
        rp_abc_rad: rp,
    })
}

/// Path accuracy and repeatability on a linear command path.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PathStats {
    /// Cycles (attained paths) given.
    pub cycles: usize,
    /// Planes normal to the path.
    pub planes: usize,
    /// Length of the command path, m.
    pub length_m: f64,
    /// AT_P: the largest distance of a plane's barycentre from its command point, m.
    pub at_m: f64,
    /// RT_P: the largest l̄_i + 3·S_li, m.
    pub rt_m: f64,
    /// Per plane: (s_i along the path, |G_i − C_i|, l̄_i + 3·S_li, crossings), m.
    pub per_plane: Vec<PlaneStats>,
}

/// One plane of [`PathStats`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlaneStats {
    pub s_m: f64,
    pub at_m: f64,
    pub rt_m: f64,
    pub n: usize,
}

/// Where `path` first crosses the plane at `s` along unit `u` from `a` (linear interpolation).
fn crossing(path: &[[f64; 3]], a: &Vector3<f64>, u: &Vector3<f64>, s: f64) -> Option<[f64; 3]> {
    let along = |p: &[f64; 3]| (Vector3::from(*p) - a).dot(u) - s;
    path.windows(2).find_map(|w| {
        let (d0, d1) = (along(&w[0]), along(&w[1]));
        if d0 <= 0.0 && d1 > 0.0 || d0 >= 0.0 && d1 < 0.0 {
            let t = d0 / (d0 - d1);
            let (p0, p1) = (Vector3::from(w[0]), Vector3::from(w[1]));
            Some((p0 + (p1 - p0) * t).into())
        } else {
            None
        }
    })
}

/// AT and RT of attained paths (one sampled path per cycle) against the line `start` → `end`,
/// cut by `planes` normal planes (see the module's conventions).
pub fn path_stats(
    start: [f64; 3],
    end: [f64; 3],
    cycles: &[Vec<[f64; 3]>],
    planes: usize,
) -> Result<PathStats, IsoError> {
    let (a, b) = (Vector3::from(start), Vector3::from(end));
    let length = (b - a).norm();
    if !length.is_finite() {
        return Err(IsoError::NotFinite {
            what: "the command path",
        });
    }
    if length <= 0.0 {
        return Err(IsoError::EmptyPath);
    }
    let u = (b - a) / length;
    let mut per_plane = Vec::with_capacity(planes);
    for i in 1..=planes {
        let s = length * i as f64 / (planes + 1) as f64;
        let xs: Vec<[f64; 3]> = cycles
            .iter()
            .filter_map(|c| crossing(c, &a, &u, s))
            .collect();
        let c = a + u * s;
        let st = position_stats(c.into(), &xs)?;
        per_plane.push(PlaneStats {
            s_m: s,
            at_m: st.ap_m,
            rt_m: st.rp_m,
            n: st.n,
        });
    }
    let at = per_plane.iter().map(|p| p.at_m).fold(0.0, f64::max);
    let rt = per_plane.iter().map(|p| p.rt_m).fold(0.0, f64::max);
    Ok(PathStats {
        cycles: cycles.len(),
        planes,
        length_m: length,
        at_m: at,
        rt_m: rt,
        per_plane,
    })
}

/// The ISO 9283 test cube's five poses (book §15, Fig. 15.7): P1 the centre, P2–P5 on the
/// diagonal plane through two opposite top edges and two opposite bottom edges, each at 10 %
/// of the cube's diagonal L from its corner along the diagonal towards the centre (L = √3·edge).
/// The plane holds the corners (x−, y−, z−), (x+, y+, z−), (x+, y+, z+), (x−, y−, z+); P2 is
/// near the top one at (x−, y−, z+), then P3, P4, P5 round the plane (P2 and P4 opposite).
pub fn cube_points(centre: [f64; 3], edge_m: f64) -> [[f64; 3]; 5] {
    let h = edge_m / 2.0;
    let c = Vector3::from(centre);
    // Corners of the diagonal plane, in the order P2..P5 take them.
    let corners = [
        Vector3::new(-h, -h, h),
        Vector3::new(h, h, h),
        Vector3::new(h, h, -h),
        Vector3::new(-h, -h, -h),
    ];
    // 10 % of L from a corner towards the centre: the corner scaled by 1 − 0.1·L/|corner|,
    // with |corner| = L/2, so by 0.8.
    let p = |k: usize| -> [f64; 3] { (c + corners[k] * 0.8).into() };
    [centre, p(0), p(1), p(2), p(3)]
}

#[cfg(test)]
mod tests;
