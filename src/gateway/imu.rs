//! The IMU in the gateway: the orientation filter (`fusion::imu`, `[imu.filter]`) runs on
//! every IMU sample, and its rate and tilt are checked against what the encoders and the
//! kinematics predict at the IMU's link (`fusion::imu_check`, `[imu.check]`). A lasting
//! disagreement is a `plausibility` fault naming the joints whose axis explains it.
//!
//! - The predicted rate is J_ω(q) q̇ at the IMU's link (book ch. 3 and eq. 5.9: the angular
//!   rows of the link's geometric Jacobian). The model gives link poses, not link Jacobians,
//!   so each column is the central difference of the link's rotation in that joint,
//!   (R(q + h eⱼ) R(q − h eⱼ)ᵀ)^∨ / 2h, exact to O(h²) (h = 1 µrad: about 1e-10 rad/s per
//!   rad/s of joint rate, far under any threshold).
//! - The predicted up direction is the model's −g, rotated into the link frame by the link's
//!   forward kinematics (book §2.2); the filter's is qᵀ·ẑ (its world is z up).
//! - `base_imu` (the IMU on the base, link 0): nothing moves it, so its rate is checked against
//!   zero and its tilt is not checked: it *is* the base's tilt. Each time the drives are about
//!   to be enabled, the model's gravity becomes g·(q⁻¹·(−ẑ)) in the base frame, and the
//!   controllers are rebuilt with it (gravity compensation on a base that is not level).

use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;

use super::estimate::Estimate;
use super::{Gateway, GatewayError, controllers};
use crate::config::Config;
use crate::devices::ImuSample;
use crate::fusion::imu::{ImuConfig, ImuEvent, ImuFilter, ImuReading};
use crate::fusion::imu_check::{ImuCheck, ImuResidual, Measured, Predicted, Residuals};
use crate::joints::MAX_JOINTS;
use crate::model::RobotModel;
use crate::safety::{FaultDetail, SafetyInput};

/// The step of the link Jacobian's central differences, rad.
const JAC_STEP_RAD: f64 = 1e-6;
/// The interval assumed for the first sample (no earlier one), s.
const FIRST_DT_S: f64 = 0.01;

/// The IMU's orientation estimate and residuals after one sample (the `/gateway/imu` record).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ImuEstimate {
    /// Receive time of the sample, ns.
    pub t_ns: u64,
    /// The link's orientation in the filter's world (z up), quaternion x, y, z, w.
    pub orientation_xyzw: [f64; 4],
    /// The filter has an orientation (its tilt was taken from gravity).
    pub valid: bool,
    /// The accelerometer passed its gate and corrected the tilt on this sample.
    pub accel_used: bool,
    /// The gyro bias estimate, link frame, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// |ω_gyro − b̂ − J_ω q̇|, rad/s (0 before every joint has reported).
    pub rate_residual_rad_s: f64,
    /// Angle between the filter's and the kinematics' gravity directions, rad (`None`: not
    /// checked: no valid orientation, joints not reported yet, or a base IMU).
    pub tilt_residual_rad: Option<f64>,
}

/// The largest residuals of the run, for the summary.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ImuSummary {
    /// The IMU's link (0: the base).
    pub link: usize,
    /// Samples the filter took.
    pub samples: u64,
    /// Largest rate residual, rad/s, and its threshold.
    pub rate_max_rad_s: f64,
    pub rate_limit_rad_s: f64,
    /// Largest tilt residual, rad, and its threshold (0 for a base IMU: not checked).
    pub tilt_max_rad: f64,
    pub tilt_limit_rad: f64,
    /// The worst residual relative to its threshold: `rate` or `tilt`.
    pub worst: &'static str,
    /// With `base_imu`: the gravity the model was given, base frame, m/s².
    pub base_gravity_m_s2: Option<[f64; 3]>,
    /// The check's first plausibility fault of each residual (rate, tilt), in words, also when
    /// another stop came first and the supervisor kept that one as the cause. For an encoder
    /// slip the tilt names the joint: the rate disagrees only while the arm moves.
    pub rate_fault: Option<String>,
    pub tilt_fault: Option<String>,
}

/// The filter, the check and what they found.
pub struct GatewayImu {
    filter: ImuFilter,
    check: ImuCheck,
    link: usize,
    base: bool,
    model: Arc<dyn RobotModel>,
    last_t_ns: Option<u64>,
    last: ImuEstimate,
    samples: u64,
    rate_max: f64,
    tilt_max: f64,
    base_gravity: Option<Vector3<f64>>,
    /// The first fault of the rate and of the tilt residual.
    first_fault: [Option<FaultDetail>; 2],
}

impl GatewayImu {
    /// The IMU of `cfg` (`None` without an `[imu]`), its filter built from `[imu.filter]`.
    pub(super) fn new(
        cfg: &Config,
        model: &Arc<dyn RobotModel>,
    ) -> Result<Option<Self>, GatewayError> {
        let Some(role) = &cfg.roles.imu else {
            return Ok(None);
        };
        let filter = ImuFilter::new(role.filter.clone().unwrap_or_else(ImuConfig::default))
            .map_err(|e| GatewayError::Imu(e.to_string()))?;
        if role.base_imu && model.gravity_vector().is_none() {
            return Err(GatewayError::Imu(
                "imu.base_imu: the model has no gravity vector to set".into(),
            ));
        }
        Ok(Some(GatewayImu {
            filter,
            check: ImuCheck::new(role.check.clone().unwrap_or_default()),
            link: role.link,
            base: role.base_imu,
            model: model.clone(),
            last_t_ns: None,
            last: ImuEstimate::default(),
            samples: 0,
            rate_max: 0.0,
            tilt_max: 0.0,
            base_gravity: None,
            first_fault: [None; 2],
        }))
    }

    /// The last sample's estimate (`None` before the first).
    pub fn estimate(&self) -> Option<&ImuEstimate> {
        (self.samples > 0).then_some(&self.last)
    }

    /// Samples the filter took (the journal writes each new one).
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The largest residuals so far, and the first fault with the joints' names `joints`.
    pub fn summary(&self, joints: &[String]) -> ImuSummary {
        let c = self.check.config();
        let worst = if self.tilt_max / c.tilt_rad > self.rate_max / c.rate_rad_s {
            ImuResidual::Tilt
        } else {
            ImuResidual::Rate
        };
        ImuSummary {
            link: self.link,
            samples: self.samples,
            rate_max_rad_s: self.rate_max,
            rate_limit_rad_s: c.rate_rad_s,
            tilt_max_rad: self.tilt_max,
            tilt_limit_rad: c.tilt_rad,
            worst: worst.name(),
            base_gravity_m_s2: self.base_gravity.map(|g| [g.x, g.y, g.z]),
            rate_fault: self.first_fault[0].map(|d| fault_text(&d, joints)),
            tilt_fault: self.first_fault[1].map(|d| fault_text(&d, joints)),
        }
    }

    /// What the kinematics predict at the link for (q, q̇), link frame; `None` if the model
    /// cannot say.
    fn predicted(&self, q: &[f64], qd: &[f64]) -> Option<Predicted> {
        let n = q.len().min(MAX_JOINTS);
        let g = self.model.gravity_vector().unwrap_or(-Vector3::z());
        let up_base = -g.try_normalize(1e-9)?;
        let mut p = Predicted {
            omega: Vector3::zeros(),
            up: up_base,
            axes: [Vector3::zeros(); MAX_JOINTS],
            n,
        };
        if self.base {
            return Some(p);
        }
        let r = self.model.link_pose(q, self.link).ok()?.rotation;
        let r_inv = r.inverse();
        p.up = r_inv * up_base;
        let mut qp = [0.0; MAX_JOINTS];
        qp[..n].copy_from_slice(&q[..n]);
        // Joint j moves link k only if j < k (link k is the body joint k moves).
        for j in 0..n.min(self.link) {
            let q0 = qp[j];
            qp[j] = q0 + JAC_STEP_RAD;
            let rp = self.model.link_pose(&qp[..n], self.link).ok()?.rotation;
            qp[j] = q0 - JAC_STEP_RAD;
            let rm = self.model.link_pose(&qp[..n], self.link).ok()?.rotation;
            qp[j] = q0;
            let col = (rp * rm.inverse()).scaled_axis() / (2.0 * JAC_STEP_RAD);
            p.axes[j] = r_inv * col;
            p.omega += p.axes[j] * qd[j];
        }
        Some(p)
    }

    /// One IMU sample received at `t_rx`, with the joint state `(q, q̇)` when every joint has
    /// reported: the filter's step, the check, and a fault when the disagreement lasted.
    fn on_sample(
        &mut self,
        s: &ImuSample,
        t_rx: u64,
        joints: Option<(&[f64], &[f64])>,
    ) -> Option<SafetyInput> {
        let dt = self
            .last_t_ns
            .map_or(FIRST_DT_S, |t0| t_rx.saturating_sub(t0) as f64 * 1e-9);
        let reading = ImuReading {
            gyro_rad_s: Vector3::from(s.gyro_rad_s),
            accel_m_s2: Vector3::from(s.accel_m_s2),
            mag: s.mag_ut.map(Vector3::from),
        };
        // A sample the filter refuses (non-finite, or two with one stamp) changes nothing.
        let out = self.filter.update(&reading, dt.max(1e-6)).ok()?;
        self.last_t_ns = Some(t_rx);
        self.samples += 1;
        let q = out.orientation.quaternion();
        self.last = ImuEstimate {
            t_ns: t_rx,
            orientation_xyzw: [q.i, q.j, q.k, q.w],
            valid: out.valid,
            accel_used: out.accel_used,
            gyro_bias_rad_s: out.gyro_bias_rad_s.into(),
            rate_residual_rad_s: 0.0,
            tilt_residual_rad: None,
        };
        if out.event == ImuEvent::Gap {
            self.check.clear();
        }
        let (q, qd) = joints?;
        let pred = self.predicted(q, qd)?;
        // The gyro in the link frame (the filter's mounting rotation), less its bias estimate.
        let omega = self.filter.mounting() * reading.gyro_rad_s - out.gyro_bias_rad_s;
        let meas = Measured {
            omega,
            up: (out.valid && !self.base).then(|| out.orientation.inverse() * Vector3::z()),
        };
        let (res, trip) = self.check.step(&meas, &pred, dt);
        self.note(&res);
        let trip = trip?;
        self.check.clear();
        let detail = FaultDetail::Imu {
            tilt: trip.residual == ImuResidual::Tilt,
            link: u8::try_from(self.link).unwrap_or(u8::MAX),
            value: trip.value,
            limit: trip.limit,
            joints: trip.joints,
            duration_ms: self.check.config().duration_ms,
        };
        self.first_fault[usize::from(trip.residual == ImuResidual::Tilt)].get_or_insert(detail);
        Some(SafetyInput::ImuDisagrees {
            detail,
            t_rx_ns: t_rx,
        })
    }

    fn note(&mut self, r: &Residuals) {
        self.last.rate_residual_rad_s = r.rate_rad_s;
        self.last.tilt_residual_rad = r.tilt_rad;
        self.rate_max = self.rate_max.max(r.rate_rad_s);
        if let Some(t) = r.tilt_rad {
            self.tilt_max = self.tilt_max.max(t);
        }
    }

    /// The base's gravity vector from a base IMU (base frame, m/s², the model's magnitude),
    /// when the filter has an orientation.
    fn base_gravity(&self) -> Option<Vector3<f64>> {
        if !(self.base && self.last.valid) {
            return None;
        }
        let g = self.model.gravity_vector()?.norm();
        let [x, y, z, w] = self.last.orientation_xyzw;
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        Some(q.inverse() * Vector3::new(0.0, 0.0, -g))
    }
}

impl Estimate {
    /// An IMU sample received at `t_rx` (nothing without an `[imu]`).
    pub(super) fn imu_sample(&mut self, s: &ImuSample, t_rx: u64) -> Option<SafetyInput> {
        let n = self.n;
        let joints = self.have_q[..n]
            .iter()
            .all(|&h| h)
            .then_some((&self.q[..n], &self.qd[..n]));
        self.imu.as_mut()?.on_sample(s, t_rx, joints)
    }
}

impl Gateway {
    /// The IMU's filter and check (`None` without an `[imu]`).
    pub fn imu(&self) -> Option<&GatewayImu> {
        self.est.imu.as_ref()
    }

    /// With `base_imu`: the model takes the base's gravity from the IMU, and the controllers
    /// are rebuilt on it (once per enabling, not per tick). A model or controller that cannot
    /// be rebuilt keeps the old one.
    pub(super) fn take_base_gravity(&mut self) {
        let Some(imu) = self.est.imu.as_mut() else {
            return;
        };
        let Some(g) = imu.base_gravity() else {
            return;
        };
        let Ok(model) = self.model.with_gravity_vector(g) else {
            return;
        };
        let Ok((ctrl, hold)) = controllers(&self.controller_spec, self.n, &model) else {
            return;
        };
        imu.model = model.clone();
        imu.base_gravity = Some(g);
        if let Some(w) = self.est.wrench.as_mut() {
            w.set_gravity(g);
        }
        self.model = model;
        self.ctrl = ctrl;
        self.hold = hold;
    }
}

/// The summary's text of a fault: as the stop's cause would read.
fn fault_text(d: &FaultDetail, joints: &[String]) -> String {
    let q = if matches!(d, FaultDetail::Imu { tilt: true, .. }) {
        crate::safety::Quantity::Position
    } else {
        crate::safety::Quantity::Velocity
    };
    let v = |x: f64| format!("{:.*} {}", q.decimals(), x, q.unit());
    format!("plausibility: {}", words(d, joints, v).0)
}

/// A [`FaultDetail::Imu`] in words, with the joint names: the text and the one joint the
/// fields name (when exactly one is implicated). `v` shows a value of its quantity.
pub(super) fn words(
    d: &FaultDetail,
    joints: &[String],
    v: impl Fn(f64) -> String,
) -> (String, Option<String>) {
    let &FaultDetail::Imu {
        tilt,
        link,
        value,
        limit,
        joints: mask,
        duration_ms,
    } = d
    else {
        return (String::new(), None);
    };
    let name = |j: usize| {
        joints
            .get(j)
            .cloned()
            .unwrap_or_else(|| format!("joint[{j}]"))
    };
    let implicated: Vec<String> = (0..16).filter(|j| mask & (1 << j) != 0).map(name).collect();
    let place = if link == 0 {
        "the base".to_string()
    } else {
        format!("link {link}")
    };
    let what = if tilt {
        "its tilt against forward kinematics"
    } else {
        "its rate against the encoders' J·q̇"
    };
    let who = match implicated.len() {
        0 if link == 0 => "no joint moves the base".to_string(),
        0 => "no single joint's axis explains it".to_string(),
        _ => format!("joint {}", implicated.join(" or ")),
    };
    let text = format!(
        "the IMU on {place} disagrees: {what} is off by {} (limit {}) for {duration_ms} ms; \
         {who}: encoder slip or a broken IMU",
        v(value),
        v(limit)
    );
    let one = (implicated.len() == 1).then(|| implicated[0].clone());
    (text, one)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Loaded, validate};
    use nalgebra::Matrix6xX;

    fn arm6(edits: &[(&str, &str)]) -> Loaded {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/examples/arm6-classic.toml");
        let mut text = std::fs::read_to_string(&path).expect("arm6");
        for (from, to) in edits {
            assert!(text.contains(from), "arm6-classic.toml has no {from:?}");
            text = text.replacen(from, to, 1);
        }
        crate::config::parse(&text, &path).expect("config")
    }

    fn gateway(l: &Loaded) -> Gateway {
        let cfg = validate(l).expect("valid");
        let model: Arc<dyn RobotModel> =
            Arc::from(l.file.model.build(l.base_dir()).expect("model"));
        Gateway::new(&cfg, &l.database().expect("dbc"), model).expect("gateway")
    }

    fn sample(accel: Vector3<f64>, gyro: Vector3<f64>) -> ImuSample {
        ImuSample {
            accel_m_s2: accel.into(),
            gyro_rad_s: gyro.into(),
            mag_ut: None,
            t_ns: 0,
        }
    }

    /// The finite-difference link Jacobian against the model's own analytical tool Jacobian:
    /// the tool is fixed to link 6, so their angular rows (base frame) are the same.
    #[test]
    fn the_link_jacobian_matches_the_models_tool_jacobian() {
        let l = arm6(&[("link = 3\n", "link = 6\n")]);
        let gw = gateway(&l);
        let imu = gw.imu().expect("imu");
        let q = [0.3, -0.7, 1.1, 0.4, -0.9, 0.2];
        let qd = [0.5, -0.2, 0.8, -1.0, 0.3, 0.6];
        let p = imu.predicted(&q, &qd).expect("predicted");
        let mut jac = Matrix6xX::zeros(6);
        gw.model().jacobian(&q, &mut jac).expect("jacobian");
        let r = gw.model().link_pose(&q, 6).expect("pose").rotation;
        let mut w = Vector3::zeros();
        for j in 0..6 {
            let col = Vector3::new(jac[(3, j)], jac[(4, j)], jac[(5, j)]);
            assert!((r * p.axes[j] - col).norm() < 1e-8, "joint {j}");
            w += col * qd[j];
        }
        assert!((r * p.omega - w).norm() < 1e-8);
        // Up is the model's −g in the link frame.
        assert!((r * p.up - Vector3::z()).norm() < 1e-12);
        // On link 3 the wrist joints do not move the IMU.
        let l3 = gateway(&arm6(&[]));
        let p3 = l3.imu().expect("imu").predicted(&q, &qd).expect("p");
        assert!(p3.axes[3..6].iter().all(|a| a.norm() == 0.0));
        assert!(p3.axes[..3].iter().all(|a| (a.norm() - 1.0).abs() < 1e-8));
    }

    /// A level IMU that agrees with the encoders never trips; one whose link is pitched by
    /// 0.3 rad more than the encoders say trips after `duration_ms` and names the joints
    /// with a horizontal axis parallel to the pitch.
    #[test]
    fn a_lasting_tilt_names_the_joints_that_explain_it() {
        let l = arm6(&[]);
        let mut gw = gateway(&l);
        let n = 6;
        let q = [0.0, -0.5, 0.8, 0.0, 0.0, 0.0];
        gw.est.q[..n].copy_from_slice(&q);
        gw.est.have_q[..n].fill(true);
        let r = gw.model().link_pose(&q, 3).expect("pose").rotation;
        let g = 9.80665;
        let truth_up = r.inverse() * Vector3::z();
        for k in 0..100u64 {
            let s = sample(truth_up * g, Vector3::zeros());
            assert!(
                gw.est
                    .imu_sample(&s, 1_000_000_000 + k * 10_000_000)
                    .is_none()
            );
        }
        let sum = gw.imu().expect("imu").summary(&[]);
        assert!(
            sum.tilt_max_rad < 1e-6 && sum.rate_max_rad_s < 1e-9,
            "{sum:?}"
        );
        // Joint 2 (shoulder_lift) really turned 0.3 rad more: the link's true rotation.
        let mut q2 = q;
        q2[1] += 0.3;
        let r2 = gw.model().link_pose(&q2, 3).expect("pose").rotation;
        let up2 = r2.inverse() * Vector3::z();
        let mut trip = None;
        for k in 100..300u64 {
            let s = sample(up2 * g, Vector3::zeros());
            if let Some(t) = gw.est.imu_sample(&s, 1_000_000_000 + k * 10_000_000) {
                trip = Some((k, t));
                break;
            }
        }
        let (k, t) = trip.expect("a plausibility fault");
        let SafetyInput::ImuDisagrees { detail, .. } = t else {
            panic!("{t:?}")
        };
        let FaultDetail::Imu { tilt, joints, .. } = detail else {
            panic!("{detail:?}")
        };
        assert!(tilt, "{detail:?}");
        // shoulder_lift and elbow have parallel horizontal axes; the base's is vertical.
        assert_eq!(joints, 0b110, "{detail:?}");
        // The filter (k_P = 1/s) takes a while to follow, then 200 ms of disagreement.
        assert!(k > 120 && k < 200, "{k}");
        let names: Vec<String> = l.file.joints.iter().map(|j| j.name.clone()).collect();
        let (text, one) = words(&detail, &names, |x| format!("{x:.3}"));
        assert!(text.contains("joint shoulder_lift or elbow"), "{text}");
        assert!(text.ends_with("encoder slip or a broken IMU"), "{text}");
        assert_eq!(one, None);
    }

    /// `base_imu`: the IMU on a base tilted 0.2 rad about x and 0.1 rad about y gives the
    /// model that gravity; its gravity torques are those of the model built with the rotated
    /// gravity vector directly.
    #[test]
    fn a_tilted_base_imu_sets_the_models_gravity() {
        let l = arm6(&[("link = 3\n", "link = 0\nbase_imu = true\n")]);
        let mut gw = gateway(&l);
        let q = [0.2, -0.6, 0.9, 0.3, -0.4, 0.1];
        let mut level = [0.0; 6];
        gw.model().gravity(&q, &mut level).expect("g");
        let tilt = UnitQuaternion::from_euler_angles(0.2, 0.1, 0.0);
        let g = 9.81;
        // At rest the accelerometer reads the reaction to gravity, in the base frame.
        let accel = tilt.inverse() * Vector3::new(0.0, 0.0, 9.80665);
        for k in 0..50u64 {
            let s = sample(accel, Vector3::zeros());
            assert!(
                gw.est
                    .imu_sample(&s, 1_000_000_000 + k * 10_000_000)
                    .is_none()
            );
        }
        gw.take_base_gravity();
        let want = tilt.inverse() * Vector3::new(0.0, 0.0, -g);
        let got = gw.model().gravity_vector().expect("g");
        assert!((got - want).norm() < 1e-9, "{got} vs {want}");
        let expected = l
            .file
            .model
            .build(l.base_dir())
            .expect("model")
            .with_gravity_vector(want)
            .expect("chain");
        let mut a = [0.0; 6];
        let mut b = [0.0; 6];
        gw.model().gravity(&q, &mut a).expect("g");
        expected.gravity(&q, &mut b).expect("g");
        for j in 0..6 {
            assert!((a[j] - b[j]).abs() < 1e-9, "joint {j}: {a:?} vs {b:?}");
        }
        // And it is not the level base's.
        assert!(
            a.iter().zip(&level).any(|(x, y)| (x - y).abs() > 0.5),
            "{a:?} {level:?}"
        );
        let sum = gw.imu().expect("imu").summary(&[]);
        assert_eq!(
            sum.base_gravity_m_s2.map(|v| (v[0] - want.x).abs() < 1e-9),
            Some(true)
        );
    }
}
