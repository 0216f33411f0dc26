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

    /// The largest residuals so far.
    pub fn summary(&self) -> ImuSummary {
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
        self.model = model;
        self.ctrl = ctrl;
        self.hold = hold;
    }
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
    let name = |j: usize| joints.get(j).cloned().unwrap_or_else(|| format!("joint[{j}]"));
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
