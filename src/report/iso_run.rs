//! ISO 9283 figures of a recorded run (book ch. 15): the attained poses and paths taken from
//! `/gateway/joint_state` through the model's forward kinematics, fed to [`super::iso9283`].
//!
//! **The test cycle** is read from the recording's config: one repetition of its
//! `via_points` trajectory. A *dwell* is two equal consecutive via points (the reference rests
//! there). The first five dwells of the cycle are the command poses P1–P5 (their tool poses
//! by forward kinematics); the first run of at least two pass-through points between two later
//! dwells is the linear path, its command path the straight line between the two dwells'
//! tool positions (each pass-through point must lie within [`PATH_TOLERANCE_M`] of it).
//!
//! **Dwells in the recording** are the runs of ticks whose reference equals a dwell's joint
//! vector (within 1e-9 rad) with zero reference velocity. They are matched in cycle order
//! (a run that matches the first dwell starts a cycle again); only complete cycles count, so
//! the start-up hold and the finishing hold do not add samples.
//!
//! **The attained pose** (ISO: the pose reached after the robot settles): a dwell has settled
//! from the first tick after which every joint's measured speed stays below
//! [`SETTLE_SPEED_RAD_S`] to the end of the dwell, and must stay settled for at least
//! [`SETTLED_MIN_S`]; the attained pose is the forward kinematics of the mean measured joint
//! position over the dwell's last [`ATTAIN_WINDOW_S`]. A dwell that never settles is not
//! used, and counted. **The attained path** of a cycle is the measured tool positions from
//! the end of the path's first dwell to the start of its last.

use nalgebra::Isometry3;
use serde::Serialize;

use super::data::StateRow;
use super::iso9283::{self, IsoError, PathStats, PoseStats};
use crate::model::{ModelError, RobotModel};

/// Every joint slower than this, rad/s: settled.
pub const SETTLE_SPEED_RAD_S: f64 = 0.01;
/// A dwell must stay settled at least this long, s.
pub const SETTLED_MIN_S: f64 = 0.05;
/// The attained pose is the mean over the dwell's last this long, s.
pub const ATTAIN_WINDOW_S: f64 = 0.02;
/// A pass-through point of the linear path lies this close to the straight line, m.
pub const PATH_TOLERANCE_M: f64 = 5e-4;
/// Planes normal to the linear path (see [`iso9283::path_stats`]).
pub const PATH_PLANES: usize = 9;

/// Why the ISO figures cannot be computed.
#[derive(Debug, thiserror::Error)]
pub enum IsoRunError {
    #[error(
        "the trajectory has {0} dwells (two equal consecutive via points); the ISO 9283 cycle needs 5, P1–P5"
    )]
    TooFewDwells(usize),
    #[error("the model: {0}")]
    Model(#[from] ModelError),
    #[error("{0}")]
    Iso(#[from] IsoError),
    #[error("no complete test cycle in the recording (dwells matched in order: {0})")]
    NoCycle(usize),
}

/// One command pose's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseRow {
    pub pose: String,
    /// The command tool position, base frame, m.
    pub command_m: [f64; 3],
    pub stats: PoseStats,
    /// Mean time from the reference's arrival to the settled instant, s.
    pub settle_mean_s: f64,
    /// Dwells of this pose that never settled (not used).
    pub unsettled: usize,
}

/// The linear path's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PathRow {
    pub start_m: [f64; 3],
    pub end_m: [f64; 3],
    /// Pass-through via points of the path.
    pub via_points: usize,
    pub stats: PathStats,
}

/// The ISO 9283 section of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IsoReport {
    /// Complete test cycles in the recording.
    pub cycles: usize,
    pub poses: Vec<PoseRow>,
    pub path: Option<PathRow>,
    /// Why the path figures are missing, when they are.
    pub path_missing: Option<String>,
}

fn same(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

/// The cycle's dwells (index of the first of each pair) and its linear path, if any, as
/// (dwell slot before it, pass-through count).
fn cycle_layout(points: &[Vec<f64>]) -> (Vec<usize>, Option<(usize, usize)>) {
    let dwells: Vec<usize> = (0..points.len().saturating_sub(1))
        .filter(|&k| same(&points[k], &points[k + 1], 1e-12))
        .collect();
    let path = dwells
        .windows(2)
        .enumerate()
        .skip(4)
        .find(|(_, w)| w[1] - w[0] > 3)
        .map(|(s, w)| (s, w[1] - w[0] - 2));
    (dwells, path)
}

/// A run of dwell ticks in the recording: the state rows [start, end).
#[derive(Debug, Clone, Copy)]
struct Episode {
    start: usize,
    end: usize,
}

/// The recording's dwell runs, matched in cycle order, grouped into complete cycles.
fn cycles(states: &[StateRow], slots: &[&[f64]]) -> (Vec<Vec<Episode>>, usize) {
    let at_rest = |s: &StateRow| {
        !s.reference_velocity.is_empty() && s.reference_velocity.iter().all(|v| v.abs() < 1e-9)
    };
    let matching = |s: &StateRow| slots.iter().position(|q| same(&s.reference, q, 1e-9));
    // Runs of ticks at rest on one slot's value (the value, not yet the slot).
    let mut runs: Vec<(usize, usize, usize)> = Vec::new();
    for (i, s) in states.iter().enumerate() {
        let v = if at_rest(s) { matching(s) } else { None };
        match (v, runs.last_mut()) {
            (Some(v), Some(last)) if last.1 == i && slots[last.2] == slots[v] => last.1 = i + 1,
            (Some(v), _) => runs.push((i, i + 1, v)),
            (None, _) => {}
        }
    }
    let mut out: Vec<Vec<Episode>> = Vec::new();
    let mut cur: Vec<Episode> = Vec::new();
    let mut matched = 0;
    for (start, end, _) in runs {
        let expected = cur.len();
        let value = &states[start].reference;
        let slot = if expected < slots.len() && same(value, slots[expected], 1e-9) {
            expected
        } else if same(value, slots[0], 1e-9) {
            cur.clear();
            0
        } else {
            continue;
        };
        if slot == 0 {
            cur.clear();
        }
        matched += 1;
        cur.push(Episode { start, end });
        if cur.len() == slots.len() {
            out.push(std::mem::take(&mut cur));
        }
    }
    (out, matched)
}

/// The attained pose of a dwell and its settling time, or `None` when it never settled.
fn attained(
    states: &[StateRow],
    e: Episode,
    model: &dyn RobotModel,
) -> Result<Option<(Isometry3<f64>, f64)>, IsoRunError> {
    let rows = &states[e.start..e.end];
    let t = |r: &StateRow| r.t_ns as f64 / 1e9;
    let Some(last) = rows.last() else {
        return Ok(None);
    };
    let moving = |r: &StateRow| {
        r.velocity
            .iter()
            .any(|v| v.is_nan() || v.abs() >= SETTLE_SPEED_RAD_S)
    };
    let from = rows.iter().rposition(moving).map_or(0, |i| i + 1);
    if from >= rows.len() || t(last) - t(&rows[from]) < SETTLED_MIN_S {
        return Ok(None);
    }
    let window: Vec<&StateRow> = rows[from..]
        .iter()
        .filter(|r| t(last) - t(r) <= ATTAIN_WINDOW_S)
        .collect();
    let n = last.position.len();
    let mut q = vec![0.0; n];
    for r in &window {
        for (a, p) in q.iter_mut().zip(&r.position) {
            *a += p / window.len() as f64;
        }
    }
    let pose = model.forward_kinematics(&q)?;
    Ok(Some((pose, t(&rows[from]) - t(&rows[0]))))
}

fn position(p: &Isometry3<f64>) -> [f64; 3] {
    p.translation.vector.into()
}

/// The linear path: (the dwell slot it starts from, start, end, pass-through points).
type Line = (usize, [f64; 3], [f64; 3], usize);

/// The linear path's command line, or why there is none.
fn path_line(
    points: &[Vec<f64>],
    dwells: &[usize],
    path: Option<(usize, usize)>,
    model: &dyn RobotModel,
) -> Result<Result<Line, String>, IsoRunError> {
    let Some((slot, via)) = path else {
        return Ok(Err(
            "the cycle has no linear path (a run of pass-through via points between two dwells after P5)".into(),
        ));
    };
    let (ka, kb) = (dwells[slot] + 1, dwells[slot + 1]);
    let a = position(&model.forward_kinematics(&points[ka])?);
    let b = position(&model.forward_kinematics(&points[kb])?);
    let (va, vb) = (nalgebra::Vector3::from(a), nalgebra::Vector3::from(b));
    let u = (vb - va).normalize();
    for (k, p) in points.iter().enumerate().take(kb).skip(ka + 1) {
        let x = nalgebra::Vector3::from(position(&model.forward_kinematics(p)?)) - va;
        let off = (x - u * x.dot(&u)).norm();
        if off.is_nan() || off > PATH_TOLERANCE_M {
            return Ok(Err(format!(
                "via point {k} is {:.2} mm off the straight line between the path's ends: not a linear path",
                off * 1e3
            )));
        }
    }
    Ok(Ok((slot, a, b, via)))
}

/// The ISO 9283 figures of `states` for the cycle `points` (one repetition of the trajectory).
pub fn analyse(
    points: &[Vec<f64>],
    model: &dyn RobotModel,
    states: &[StateRow],
) -> Result<IsoReport, IsoRunError> {
    let (dwells, path) = cycle_layout(points);
    if dwells.len() < 5 {
        return Err(IsoRunError::TooFewDwells(dwells.len()));
    }
    let slots: Vec<&[f64]> = dwells.iter().map(|&k| points[k].as_slice()).collect();
    let (cyc, matched) = cycles(states, &slots);
    if cyc.is_empty() {
        return Err(IsoRunError::NoCycle(matched));
    }
    let mut poses = Vec::new();
    for (p, &k) in dwells.iter().take(5).enumerate() {
        let command = model.forward_kinematics(&points[k])?;
        let mut got = Vec::new();
        let mut settle = 0.0;
        for c in &cyc {
            if let Some((pose, ts)) = attained(states, c[p], model)? {
                got.push(pose);
                settle += ts;
            }
        }
        let stats = iso9283::pose_stats(&command, &got)?;
        poses.push(PoseRow {
            pose: format!("P{}", p + 1),
            command_m: position(&command),
            settle_mean_s: settle / got.len().max(1) as f64,
            unsettled: cyc.len() - got.len(),
            stats,
        });
    }
    let (path, path_missing) = match path_line(points, &dwells, path, model)? {
        Ok((slot, a, b, via)) => {
            let mut tracks = Vec::new();
            for c in &cyc {
                let (from, to) = (c[slot].end, c[slot + 1].start);
                let mut track = Vec::with_capacity(to.saturating_sub(from));
                for r in &states[from..to.max(from)] {
                    track.push(position(&model.forward_kinematics(&r.position)?));
                }
                tracks.push(track);
            }
            let stats = iso9283::path_stats(a, b, &tracks, PATH_PLANES)?;
            (
                Some(PathRow {
                    start_m: a,
                    end_m: b,
                    via_points: via,
                    stats,
                }),
                None,
            )
        }
        Err(why) => (None, Some(why)),
    };
    Ok(IsoReport {
        cycles: cyc.len(),
        poses,
        path,
        path_missing,
    })
}
