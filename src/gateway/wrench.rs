//! The F/T sensor in the gateway: the tare at start-up, the tool's weight removed at every pose,
//! the contact wrench in the tool and base frames, and the contact classified for the body
//! region's limits (book §12.3.4, Table 12.3, eq. 12.2).
//!
//! - **Tare.** While no drive is enabled and every joint stands still, [`TARE_SAMPLES`]
//!   samples are averaged into the sensor's bias: the reading minus the tool's weight at that
//!   pose ([`FtSensor::tare_wrench`]). It happens during the start-up's healthy interval,
//!   which does not end before it ([`Estimate::wrench_ready`]); before it there is no
//!   compensated wrench.
//! - **Compensation.** Each sample, with the sensor's pose from forward kinematics (the tool
//!   frame times the sensor's mounting `[ft] sensor_xyz_m`, `sensor_rpy_rad`), less the bias
//!   and the weight of `tool_mass_kg` at `tool_com_m`, is the wrench the environment applies
//!   to the tool ([`crate::fusion::wrench`]); [`Estimate::tool_wrench_base`] gives it about the
//!   tool point in base axes.
//! - **Contact.** A compensated force above [`CONTACT_ONSET_N`] is a contact. It is transient
//!   while it is younger than [`TRANSIENT_NS`] (book §12.3.4: transient contact lasts
//!   "< 50 ms"), quasi-static after that; the supervisor checks it against the region's limits
//!   (F_QS, or F_T = 2 F_QS by eq. 12.2) on every tick, and names the region. An explicit
//!   `ft.force_limit_n` (or `safety.supervisor.contact_force_limit_n`) is a cap on every
//!   sample as well (`contact_force`); without a region (a config from before regions) that
//!   cap is the only contact limit.

use std::sync::Arc;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::config::Config;
use crate::devices::{DriveState, WrenchSample};
use crate::fusion::wrench::{FtConfig, FtSensor, Wrench, WrenchReading};
use crate::model::RobotModel;
use crate::safety::{BodyRegion, ContactInput, SafetyInput};

use super::estimate::Estimate;
use super::{Gateway, GatewayError};

/// Samples averaged into the tare (100 ms at the sensor's 100 Hz).
pub const TARE_SAMPLES: u32 = 10;
/// Every joint at or below this speed counts as standing still for the tare, rad/s.
pub const TARE_STILL_RAD_S: f64 = 0.01;
/// A compensated force above this is a contact, N: 100 σ of the simulated sensor's force
/// noise, under 4 % of every Table 12.3 force. A low onset starts the transient window early,
/// which is the strict side (the quasi-static limit applies sooner).
pub const CONTACT_ONSET_N: f64 = 5.0;
/// A contact is transient while younger than this, ns (book §12.3.4: "< 50 ms").
pub const TRANSIENT_NS: u64 = 50_000_000;

/// The compensated wrench of the last sample, for the recording (`/gateway/wrench`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct WrenchStatus {
    /// The sample's receive time, ns.
    pub t_ns: u64,
    /// Compensated samples so far (a new one each time this changes).
    pub sample: u64,
    /// The force the environment applies to the tool, base axes, N.
    pub force_base_n: [f64; 3],
    /// Its moment about the tool point, base axes, N·m.
    pub torque_tool_base_nm: [f64; 3],
    /// |force|, N.
    pub force_n: f64,
    /// The configured body region (`None`: only the explicit cap applies).
    pub region: Option<BodyRegion>,
    /// A contact (force above 5 N, `CONTACT_ONSET_N`).
    pub contact: bool,
    /// The contact is transient (younger than 50 ms, book §12.3.4).
    pub transient: bool,
    /// The region's force limit that applies now, N (0: no contact permissible).
    pub limit_n: Option<f64>,
}

/// The F/T sensor's state in the estimate.
pub(super) struct ToolWrench {
    sensor: FtSensor,
    model: Arc<dyn RobotModel>,
    /// The sensor's pose in the tool frame.
    sensor_in_tool: Isometry3<f64>,
    region: Option<BodyRegion>,
    /// An explicit cap is configured: every sample goes to the supervisor's frame check.
    capped: bool,
    tare_sum: Wrench,
    tare_n: u32,
    tared: bool,
    /// The sensor's pose when the tare was taken.
    tare_pose: Option<Isometry3<f64>>,
    reading: Option<WrenchReading>,
    status: Option<WrenchStatus>,
    contact_since_ns: Option<u64>,
    /// The largest compensated force so far, N.
    worst_n: f64,
}

impl ToolWrench {
    /// The sensor of `cfg`'s `[ft]` (none without one).
    pub fn new(cfg: &Config, model: &Arc<dyn RobotModel>) -> Result<Option<Self>, GatewayError> {
        let Some(ft) = &cfg.roles.ft else {
            return Ok(None);
        };
        let region = ft.body_region;
        let [x, y, z] = ft.sensor_xyz_m;
        let [r, p, yw] = ft.sensor_rpy_rad;
        let sensor_in_tool = Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yw),
        );
        let tool_in_sensor = sensor_in_tool.inverse();
        let (t, q) = (tool_in_sensor.translation.vector, tool_in_sensor.rotation);
        let (roll, pitch, yaw) = q.euler_angles();
        let sensor = FtSensor::new(&FtConfig {
            sensor_to_tool_xyz_m: [t.x, t.y, t.z],
            sensor_to_tool_rpy_rad: [roll, pitch, yaw],
            tool_mass_kg: ft.tool_mass_kg,
            tool_com_sensor_m: ft.tool_com_m,
            gravity_base_m_s2: cfg.file.model.gravity_vector_m_s2(),
            ..FtConfig::default()
        })?;
        Ok(Some(Self {
            sensor,
            model: model.clone(),
            sensor_in_tool,
            region,
            capped: ft.force_limit_n.is_some()
                || cfg.file.safety.supervisor.contact_force_limit_n.is_some(),
            tare_sum: Wrench::zero(),
            tare_n: 0,
            tared: false,
            tare_pose: None,
            reading: None,
            status: None,
            contact_since_ns: None,
            worst_n: 0.0,
        }))
    }

    /// The region's force limit for a contact now, N (0: none permissible).
    fn limit_n(&self, transient: bool) -> Option<f64> {
        let r = self.region?;
        Some(r.limits(transient).map_or(0.0, |l| l.force_n))
    }

    /// One tare sample: the reading less the tool's weight at `pose`, averaged.
    fn tare_step(&mut self, raw: &Wrench, pose: &Isometry3<f64>) {
        let w = *raw - self.sensor.tool_gravity_wrench(pose);
        self.tare_sum = self.tare_sum + w;
        self.tare_n += 1;
        if self.tare_n >= TARE_SAMPLES {
            let k = 1.0 / f64::from(self.tare_n);
            let bias = Wrench::new(self.tare_sum.force_n * k, self.tare_sum.torque_nm * k);
            // The bias plus the weight at this pose is what the sensor would read at rest.
            let at_rest = bias + self.sensor.tool_gravity_wrench(pose);
            self.tared = self.sensor.tare_wrench(&at_rest, pose).is_ok();
            self.tare_pose = self.tared.then_some(*pose);
        }
    }

    /// One compensated sample received at `t_ns`; the contact it is part of, classified.
    fn compensate(&mut self, raw: &Wrench, pose: &Isometry3<f64>, t_ns: u64) -> Option<f64> {
        let r = self.sensor.update_wrench(raw, pose).ok()?;
        let f = r.tool_in_base_axes.force_n;
        let mag = f.norm();
        if mag > CONTACT_ONSET_N {
            self.contact_since_ns.get_or_insert(t_ns);
        } else {
            self.contact_since_ns = None;
        }
        self.worst_n = self.worst_n.max(mag);
        let transient = self.transient(t_ns);
        let m = r.tool_in_base_axes.torque_nm;
        self.status = Some(WrenchStatus {
            t_ns,
            sample: self.status.map_or(1, |s| s.sample + 1),
            force_base_n: [f.x, f.y, f.z],
            torque_tool_base_nm: [m.x, m.y, m.z],
            force_n: mag,
            region: self.region,
            contact: self.contact_since_ns.is_some(),
            transient,
            limit_n: self.limit_n(transient),
        });
        self.reading = Some(r);
        Some(mag)
    }

    /// The base's gravity from a base IMU (`gateway/imu.rs`): the tool's weight is computed
    /// with it from now on, and the tare taken at start-up is re-based on it.
    pub(super) fn set_gravity(&mut self, g: Vector3<f64>) {
        self.sensor.set_gravity_base(g, self.tare_pose.as_ref());
    }

    fn transient(&self, t_ns: u64) -> bool {
        self.contact_since_ns
            .is_some_and(|t0| t_ns.saturating_sub(t0) < TRANSIENT_NS)
    }
}

impl Estimate {
    /// With the F/T sensor of `cfg` (none without `[ft]`).
    pub fn with_wrench(
        mut self,
        cfg: &Config,
        model: &Arc<dyn RobotModel>,
    ) -> Result<Self, GatewayError> {
        self.wrench = ToolWrench::new(cfg, model)?;
        Ok(self)
    }

    /// The wrench the environment applies to the tool, at the tool point, in the base frame,
    /// the bias and the tool's weight removed; `None` before the tare (or without `[ft]`).
    pub fn tool_wrench_base(&self) -> Option<Wrench> {
        let w = self.wrench.as_ref()?;
        w.reading.filter(|_| w.tared).map(|r| r.tool_in_base_axes)
    }

    /// Whether the start-up may go on: the F/T sensor is tared, or there is none.
    pub fn wrench_ready(&self) -> bool {
        self.wrench.as_ref().is_none_or(|w| w.tared)
    }

    /// The last compensated sample, for the recording.
    pub fn wrench_status(&self) -> Option<WrenchStatus> {
        self.wrench.as_ref().and_then(|w| w.status)
    }

    /// The largest compensated contact force so far, N (`None` before the tare).
    pub fn worst_contact_force_n(&self) -> Option<f64> {
        self.wrench.as_ref().filter(|w| w.tared).map(|w| w.worst_n)
    }

    /// The tick's contact for the supervisor: a contact on the configured body region, with
    /// its force and whether it is still transient.
    pub fn contact_input(&self) -> Option<ContactInput> {
        let w = self.wrench.as_ref()?;
        let s = w.status?;
        let region = w.region?;
        s.contact.then_some(ContactInput {
            region,
            force_n: s.force_n,
            pressure_n_cm2: None,
            transient: s.transient,
        })
    }

    /// A force-torque sample received at `t_rx`: a tare step while the robot stands still
    /// with its drives off, else the compensated wrench. With an explicit cap
    /// (`ft.force_limit_n`) the compensated force goes to the supervisor's frame check.
    pub(super) fn on_wrench(&mut self, s: &WrenchSample, t_rx: u64) -> Option<SafetyInput> {
        let n = self.n;
        if !self.have_q[..n].iter().all(|&h| h) {
            return None;
        }
        let still = self.qd[..n].iter().all(|v| v.abs() <= TARE_STILL_RAD_S);
        let off = self.drive[..n].iter().all(|d| *d != DriveState::Enabled);
        let w = self.wrench.as_mut()?;
        let tool = w.model.forward_kinematics(&self.q[..n]).ok()?;
        let pose = tool * w.sensor_in_tool;
        let raw = Wrench::new(s.force_n.into(), s.torque_nm.into());
        if !w.tared {
            if still && off {
                w.tare_step(&raw, &pose);
            } else {
                // Moving, or carried by its drives: start the average over.
                w.tare_sum = Wrench::zero();
                w.tare_n = 0;
            }
            return None;
        }
        let mag = w.compensate(&raw, &pose, t_rx);
        let f = w.reading.map_or([f64::NAN; 3], |r| {
            let f = r.tool_in_base_axes.force_n;
            [f.x, f.y, f.z]
        });
        (w.capped || mag.is_none()).then_some(SafetyInput::Wrench {
            force_n: f,
            t_rx_ns: t_rx,
        })
    }
}

impl Gateway {
    /// The F/T sensor's last compensated sample (`None` before the tare or without `[ft]`).
    pub fn wrench(&self) -> Option<WrenchStatus> {
        self.est.wrench_status()
    }

    /// The wrench the environment applies to the tool, at the tool point, in base axes, the
    /// bias and the tool's weight removed (`None` before the tare or without `[ft]`).
    pub fn tool_wrench_base(&self) -> Option<Wrench> {
        self.est.tool_wrench_base()
    }

    /// The largest compensated contact force of the run so far, N (`None` before the tare or
    /// without `[ft]`).
    pub fn worst_contact_force_n(&self) -> Option<f64> {
        self.est.worst_contact_force_n()
    }
}
