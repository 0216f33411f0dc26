//! The IMU against the encoders: the pure part of the plausibility check the gateway runs on
//! every IMU sample (`gateway/imu.rs` feeds it).
//!
//! Two residuals, both in the IMU's link frame:
//! - **rate**: the gyro's angular velocity (less the filter's bias estimate) against the one
//!   the encoders and the kinematics predict at the link, ω = J_ω(q) q̇, the angular rows of
//!   the link's geometric Jacobian (book ch. 3 and eq. 5.9: each joint between the base and the
//!   link adds its axis times its rate; joints beyond the link add nothing);
//! - **tilt**: the angle between the filter's gravity direction in the link frame and the one
//!   forward kinematics gives, Rᵀ·ẑ_up (book §2.2: the link's rotation in the base frame). Only
//!   the tilt is compared: an accelerometer cannot observe rotation about gravity (book §7.2.6).
//!
//! A residual above its threshold fills a leaky bucket (time over it adds, time under it
//! drains); a full bucket (`duration_ms` of net disagreement) is a fault. The joints it
//! implicates are those whose axis explains the residual: for the rate, the axis (in the link
//! frame) parallel to the residual; for the tilt, the axis whose component perpendicular to
//! gravity is parallel to the tilt error (a rotation about a vertical axis does not tilt).
//!
//! Pure code: no allocation, no panic on any input (non-finite values count as no evidence).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::joints::MAX_JOINTS;

/// |cos| between a residual and a joint axis above which the joint is implicated (25.8°).
pub const IMPLICATE_COS: f64 = 0.9;
/// A joint axis whose component perpendicular to gravity is shorter than this (of a unit axis)
/// cannot explain a tilt (its rotation moves gravity by less than a fifth of the angle).
const MIN_TILT_LEVER: f64 = 0.2;

fn d_rate() -> f64 {
    0.2
}
fn d_tilt() -> f64 {
    0.12
}
fn d_duration() -> f64 {
    200.0
}

/// `[imu.check]`: thresholds and duration of the IMU plausibility check.
///
/// The defaults are set against the simulated IMU (gyro noise 0.002 rad/s and bias up to
/// about 0.015 rad/s; accelerometer noise 0.02 m/s², bias about 0.05 m/s² per axis) on the
/// shipped demos (tests/it/imu_fusion.rs measures the worst residuals over several seeds):
/// - `rate_rad_s` 0.5: the nominal rate residual is dominated by the time between the gyro
///   sample and the encoder state it is compared with (up to one IMU period, 10 ms, times a
///   joint acceleration of up to 20 rad/s² is 0.2 rad/s) and the α-β velocity observer's lag;
///   0.5 rad/s is well above that and still a sixth of the joints' 3 rad/s velocity limit.
/// - `tilt_rad` 0.12 (6.9°): the filter's tilt follows the accelerometer with k_P = 1 s⁻¹
///   while its gate admits readings with up to 0.5 m/s² of linear acceleration (0.05 rad of
///   direction error), and an accelerometer bias of 0.05 m/s² per axis tilts it by up to
///   0.01 rad; 0.12 rad is more than twice that sum.
/// - `duration_ms` 200: a disagreement must outlast a trajectory's acceleration phase
///   transient (the approach's quintic, about 100 ms of peak acceleration) before it stops
///   the robot; an encoder that slipped stays offset, a stuck gyro stays stuck, so a real
///   fault fills the bucket anyway.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuCheckConfig {
    /// Rate residual threshold, rad/s (> 0).
    #[serde(default = "d_rate")]
    pub rate_rad_s: f64,
    /// Tilt residual threshold, rad (> 0).
    #[serde(default = "d_tilt")]
    pub tilt_rad: f64,
    /// Net time over a threshold that is a fault, ms (> 0).
    #[serde(default = "d_duration")]
    pub duration_ms: f64,
}

impl Default for ImuCheckConfig {
    fn default() -> Self {
        ImuCheckConfig {
            rate_rad_s: d_rate(),
            tilt_rad: d_tilt(),
            duration_ms: d_duration(),
        }
    }
}

impl ImuCheckConfig {
    /// The first field that is not finite and > 0: (its key, its value).
    pub fn invalid(&self) -> Option<(&'static str, f64)> {
        [
            ("rate_rad_s", self.rate_rad_s),
            ("tilt_rad", self.tilt_rad),
            ("duration_ms", self.duration_ms),
        ]
        .into_iter()
        .find(|(_, v)| !(v.is_finite() && *v > 0.0))
    }
}

/// Which residual.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ImuResidual {
    /// Gyro rate against J_ω q̇, rad/s.
    Rate,
    /// Filter tilt against forward kinematics, rad.
    Tilt,
}

impl ImuResidual {
    /// A stable snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            ImuResidual::Rate => "rate",
            ImuResidual::Tilt => "tilt",
        }
    }
}

/// A lasting disagreement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuTrip {
    /// Which residual.
    pub residual: ImuResidual,
    /// Its size at the decision (rad/s or rad).
    pub value: f64,
    /// Its threshold.
    pub limit: f64,
    /// Bit j: joint j's axis explains it.
    pub joints: u16,
}

/// What the link's kinematics predict, in the IMU's link frame.
#[derive(Clone, Copy, Debug)]
pub struct Predicted {
    /// Angular velocity J_ω q̇, rad/s.
    pub omega: Vector3<f64>,
    /// The up direction (against gravity), unit.
    pub up: Vector3<f64>,
    /// Per joint, its angular Jacobian column (its axis for a revolute joint, zero for a
    /// prismatic one or one beyond the link), `n` of them.
    pub axes: [Vector3<f64>; MAX_JOINTS],
    /// Number of joints.
    pub n: usize,
}

/// What the IMU says, in its link frame.
#[derive(Clone, Copy, Debug)]
pub struct Measured {
    /// Gyro rate less the bias estimate, rad/s.
    pub omega: Vector3<f64>,
    /// The filter's up direction, unit; `None` while the filter has no valid orientation.
    pub up: Option<Vector3<f64>>,
}

/// The residuals of one sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Residuals {
    /// |ω_gyro − J_ω q̇|, rad/s.
    pub rate_rad_s: f64,
    /// Angle between the two up directions, rad (`None`: no valid filter orientation).
    pub tilt_rad: Option<f64>,
}

/// The joints (bit j) whose axis `axes[j]` is parallel to `r` within [`IMPLICATE_COS`]; with
/// `up`, only the axes' parts perpendicular to it count (a tilt error).
pub fn implicated(r: &Vector3<f64>, axes: &[Vector3<f64>], up: Option<&Vector3<f64>>) -> u16 {
    let rn = r.norm();
    if !(rn.is_finite() && rn > 0.0) {
        return 0;
    }
    let mut mask = 0u16;
    for (j, a) in axes.iter().enumerate().take(16) {
        let a = match up {
            Some(u) => a - u * a.dot(u),
            None => *a,
        };
        let an = a.norm();
        let lever_ok = up.is_none() || an >= MIN_TILT_LEVER;
        if an.is_finite() && an > 1e-9 && lever_ok && (a.dot(r) / (an * rn)).abs() >= IMPLICATE_COS
        {
            mask |= 1 << j;
        }
    }
    mask
}

/// A leaky bucket: time over the threshold fills it, time under drains it.
#[derive(Clone, Copy, Debug, Default)]
struct Bucket {
    level_s: f64,
}

impl Bucket {
    fn step(&mut self, over: bool, dt_s: f64, full_s: f64) -> bool {
        let dt = if dt_s.is_finite() { dt_s.max(0.0) } else { 0.0 };
        self.level_s = if over {
            (self.level_s + dt).min(full_s)
        } else {
            (self.level_s - dt).max(0.0)
        };
        over && self.level_s >= full_s
    }
}

/// The check's state: the two buckets.
#[derive(Clone, Debug)]
pub struct ImuCheck {
    cfg: ImuCheckConfig,
    rate: Bucket,
    tilt: Bucket,
}

impl ImuCheck {
    /// A check with no evidence yet.
    pub fn new(cfg: ImuCheckConfig) -> Self {
        ImuCheck {
            cfg,
            rate: Bucket::default(),
            tilt: Bucket::default(),
        }
    }

    /// The thresholds.
    pub fn config(&self) -> &ImuCheckConfig {
        &self.cfg
    }

    /// Forgets the evidence (the drives were disabled, or a gap in the samples).
    pub fn clear(&mut self) {
        self.rate = Bucket::default();
        self.tilt = Bucket::default();
    }

    /// One sample `dt_s` after the last: its residuals, and a trip when a bucket is full.
    pub fn step(&mut self, m: &Measured, p: &Predicted, dt_s: f64) -> (Residuals, Option<ImuTrip>) {
        let full_s = self.cfg.duration_ms * 1e-3;
        let n = p.n.min(MAX_JOINTS);
        let r_rate = m.omega - p.omega;
        let rate = r_rate.norm();
        let mut res = Residuals {
            rate_rad_s: if rate.is_finite() { rate } else { 0.0 },
            tilt_rad: None,
        };
        let mut trip = None;
        if self
            .rate
            .step(rate.is_finite() && rate > self.cfg.rate_rad_s, dt_s, full_s)
        {
            trip = Some(ImuTrip {
                residual: ImuResidual::Rate,
                value: rate,
                limit: self.cfg.rate_rad_s,
                joints: implicated(&r_rate, &p.axes[..n], None),
            });
        }
        let Some(up_m) = m.up else {
            return (res, trip);
        };
        // The rotation that takes the predicted up to the measured one: its axis is the
        // rotation the link made that the encoders did not see (or the IMU invented).
        let e = p.up.cross(&up_m);
        let tilt = e.norm().atan2(p.up.dot(&up_m));
        if !tilt.is_finite() {
            return (res, trip);
        }
        res.tilt_rad = Some(tilt);
        if self.tilt.step(tilt > self.cfg.tilt_rad, dt_s, full_s) && trip.is_none() {
            trip = Some(ImuTrip {
                residual: ImuResidual::Tilt,
                value: tilt,
                limit: self.cfg.tilt_rad,
                joints: implicated(&e, &p.axes[..n], Some(&p.up)),
            });
        }
        (res, trip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn pred(axes: &[Vector3<f64>], qd: &[f64], up: Vector3<f64>) -> Predicted {
        let mut p = Predicted {
            omega: Vector3::zeros(),
            up,
            axes: [Vector3::zeros(); MAX_JOINTS],
            n: axes.len(),
        };
        for (j, a) in axes.iter().enumerate() {
            p.axes[j] = *a;
            p.omega += a * qd[j];
        }
        p
    }

    #[test]
    fn agreement_never_trips_and_a_lasting_rate_error_names_the_joint() {
        let axes = [Vector3::z(), Vector3::y(), Vector3::y()];
        let p = pred(&axes, &[0.5, -0.3, 0.2], Vector3::z());
        let mut c = ImuCheck::new(ImuCheckConfig::default());
        let m = Measured {
            omega: p.omega + Vector3::new(0.01, -0.01, 0.005),
            up: Some(Vector3::z()),
        };
        for _ in 0..1000 {
            let (r, t) = c.step(&m, &p, 0.01);
            assert!(t.is_none() && r.rate_rad_s < 0.02 && r.tilt_rad.unwrap_or(1.0) < 1e-9);
        }
        // The gyro sees joint 1 (about z) turn 1 rad/s faster than its encoder says.
        let bad = Measured {
            omega: p.omega + Vector3::z(),
            up: Some(Vector3::z()),
        };
        let mut tripped_at = None;
        for k in 0..100 {
            if let (_, Some(t)) = c.step(&bad, &p, 0.01) {
                tripped_at = Some((k, t));
                break;
            }
        }
        let (k, t) = tripped_at.expect("a trip");
        // 200 ms at 10 ms per sample: the 20th sample fills the bucket.
        assert_eq!(k, 19);
        assert_eq!(t.residual, ImuResidual::Rate);
        assert!((t.value - 1.0).abs() < 1e-12 && t.limit == 0.2);
        assert_eq!(t.joints, 0b001);
    }

    #[test]
    fn a_tilt_about_a_horizontal_axis_names_the_parallel_joints_only() {
        // Joint 1 vertical, joints 2 and 3 about y (parallel), joint 4 about x.
        let axes = [Vector3::z(), Vector3::y(), Vector3::y(), Vector3::x()];
        let p = pred(&axes, &[0.0; 4], Vector3::z());
        // The link really is pitched by 0.2 rad about y (joint 2 or 3 slipped).
        let up_m = UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0).inverse() * Vector3::z();
        let m = Measured {
            omega: Vector3::zeros(),
            up: Some(up_m),
        };
        let mut c = ImuCheck::new(ImuCheckConfig::default());
        let mut trip = None;
        for _ in 0..30 {
            let (r, t) = c.step(&m, &p, 0.01);
            assert!((r.tilt_rad.expect("tilt") - 0.2).abs() < 1e-12);
            trip = trip.or(t);
        }
        let t = trip.expect("a trip");
        assert_eq!(t.residual, ImuResidual::Tilt);
        assert_eq!(t.joints, 0b0110);
    }

    #[test]
    fn noise_around_the_threshold_drains_the_bucket() {
        let p = pred(&[Vector3::z()], &[0.0], Vector3::z());
        let mut c = ImuCheck::new(ImuCheckConfig::default());
        for k in 0..10_000 {
            // Over the threshold one sample in three: never 200 ms net.
            let w = if k % 3 == 0 { 0.6 } else { 0.0 };
            let m = Measured {
                omega: Vector3::new(0.0, 0.0, w),
                up: None,
            };
            assert!(c.step(&m, &p, 0.01).1.is_none(), "{k}");
        }
    }

    #[test]
    fn non_finite_input_is_no_evidence_and_bad_config_is_named() {
        let p = pred(&[Vector3::z()], &[0.0], Vector3::z());
        let mut c = ImuCheck::new(ImuCheckConfig::default());
        let m = Measured {
            omega: Vector3::new(f64::NAN, 0.0, 0.0),
            up: Some(Vector3::new(f64::INFINITY, 0.0, 0.0)),
        };
        for _ in 0..100 {
            let (r, t) = c.step(&m, &p, f64::NAN);
            assert!(t.is_none() && r.rate_rad_s == 0.0 && r.tilt_rad.is_none());
        }
        assert_eq!(implicated(&Vector3::zeros(), &[Vector3::z()], None), 0);
        let bad = ImuCheckConfig {
            tilt_rad: -1.0,
            ..Default::default()
        };
        assert_eq!(bad.invalid(), Some(("tilt_rad", -1.0)));
        assert_eq!(ImuCheckConfig::default().invalid(), None);
    }
}
