//! The wrench from a 6-axis force-torque (wrist) sensor: calibration, tare, tool-weight
//! compensation, and the wrench in the sensor, tool and base frames.
//!
//! Book references (§7.3.3):
//! - (7.17)/(7.18) calibration: [f; μ] = K·U. The book's example has 8 bridges (K is 6×8); this
//!   module takes the common commercial form of 6 pre-combined channels and a 6×6 K, or a wrench
//!   already in engineering units.
//! - Tare: w = K(U − U₀); here the zero is captured as a wrench bias (K is linear, so this is the
//!   same), and the expected tool weight at the tare pose is excluded from it, so taring with the
//!   tool mounted and then compensating the tool weight does not count the weight twice.
//! - Frame change (not in ch. 7; it follows from the transforms of ch. 2): with ᵉR_s and ᵉp_s
//!   the rotation and the sensor origin in frame e, f_e = R f_s and μ_e = R μ_s + p × (R f_s);
//!   6×6 form [[R, 0], [S(p)R, R]].
//! - Tool gravity: f_g = m_t·R_s0·g₀ (g₀ the gravity vector in the base frame, e.g. (0, 0, −g)),
//!   μ_g = c × f_g with c the tool's centre of mass in the sensor frame; subtract both.
//!
//! Convention: a wrench is a force (N) and a moment (N·m) about the origin of the frame it is
//! expressed in. The sensor reports the wrench the tool side exerts on it, so after tool-weight
//! compensation the reading is the external (contact) wrench acting on the tool.
//!
//! Pure code; no allocation; no panic. Non-finite input is a [`WrenchError`] and leaves the tare
//! unchanged.

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::imu::STANDARD_GRAVITY_M_S2;

/// A force and a moment about the origin of the frame they are expressed in.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Wrench {
    /// Force, N.
    pub force_n: Vector3<f64>,
    /// Moment about the frame origin, N·m.
    pub torque_nm: Vector3<f64>,
}

/// The skew-symmetric matrix S(p) with S(p)·v = p × v.
pub fn skew(p: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -p.z, p.y, p.z, 0.0, -p.x, -p.y, p.x, 0.0)
}

/// The 6×6 wrench transform [[R, 0], [S(p)R, R]] for the pose `b_from_a` of frame A in frame B
/// (from the transforms of ch. 2): w_B = X·w_A, with w = [f; μ].
pub fn wrench_transform_matrix(b_from_a: &Isometry3<f64>) -> Matrix6<f64> {
    let r = b_from_a.rotation.to_rotation_matrix().into_inner();
    let p = b_from_a.translation.vector;
    let mut x = Matrix6::zeros();
    x.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    x.fixed_view_mut::<3, 3>(3, 0).copy_from(&(skew(&p) * r));
    x.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    x
}

impl Wrench {
    /// A wrench from its force (N) and moment (N·m).
    pub const fn new(force_n: Vector3<f64>, torque_nm: Vector3<f64>) -> Self {
        Self { force_n, torque_nm }
    }

    /// The zero wrench.
    pub fn zero() -> Self {
        Self::default()
    }

    /// From [f_x f_y f_z μ_x μ_y μ_z] (the order of 7.17).
    pub fn from_vector6(v: &Vector6<f64>) -> Self {
        Self {
            force_n: v.fixed_rows::<3>(0).into_owned(),
            torque_nm: v.fixed_rows::<3>(3).into_owned(),
        }
    }

    /// As [f_x f_y f_z μ_x μ_y μ_z].
    pub fn to_vector6(&self) -> Vector6<f64> {
        let (f, m) = (&self.force_n, &self.torque_nm);
        Vector6::new(f.x, f.y, f.z, m.x, m.y, m.z)
    }

    /// True if all six components are finite.
    pub fn is_finite(&self) -> bool {
        self.force_n
            .iter()
            .chain(self.torque_nm.iter())
            .all(|x| x.is_finite())
    }

    /// This wrench (given in frame A, about A's origin) expressed in frame B about B's origin,
    /// where `b_from_a` is the pose of A in B: f' = R f, m' = R m + p × (R f) (from ch. 2).
    pub fn transformed(&self, b_from_a: &Isometry3<f64>) -> Self {
        let f = b_from_a.rotation * self.force_n;
        let m = b_from_a.rotation * self.torque_nm + b_from_a.translation.vector.cross(&f);
        Self {
            force_n: f,
            torque_nm: m,
        }
    }

    /// This wrench with its axes rotated by `rot`, about the same point (no lever arm).
    pub fn rotated(&self, rot: &UnitQuaternion<f64>) -> Self {
        Self {
            force_n: rot * self.force_n,
            torque_nm: rot * self.torque_nm,
        }
    }
}

impl std::ops::Sub for Wrench {
    type Output = Wrench;
    fn sub(self, o: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n - o.force_n,
            torque_nm: self.torque_nm - o.torque_nm,
        }
    }
}

impl std::ops::Add for Wrench {
    type Output = Wrench;
    fn add(self, o: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n + o.force_n,
            torque_nm: self.torque_nm + o.torque_nm,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Configuration
// ---------------------------------------------------------------------------------------------

fn d_gravity() -> [f64; 3] {
    [0.0, 0.0, -STANDARD_GRAVITY_M_S2]
}

/// F/T sensor configuration (serde; unknown fields are rejected).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FtConfig {
    /// The 6×6 calibration matrix K, row by row (rows f_x … μ_z, columns the six gauge
    /// channels), N or N·m per channel unit (7.17). Omit when the sensor reports engineering units.
    #[serde(default)]
    pub calibration: Option<[[f64; 6]; 6]>,
    /// Position of the tool frame's origin in the sensor frame, m.
    #[serde(default)]
    pub sensor_to_tool_xyz_m: [f64; 3],
    /// Orientation of the tool frame in the sensor frame as roll, pitch, yaw (R = Rz·Ry·Rx), rad.
    #[serde(default)]
    pub sensor_to_tool_rpy_rad: [f64; 3],
    /// Mass of everything beyond the sensor (tool, flange, gripper), kg, ≥ 0.
    #[serde(default)]
    pub tool_mass_kg: f64,
    /// Centre of mass of that load in the sensor frame, m.
    #[serde(default)]
    pub tool_com_sensor_m: [f64; 3],
    /// Gravity in the base frame, m/s² (default (0, 0, −9.80665)).
    #[serde(default = "d_gravity")]
    pub gravity_base_m_s2: [f64; 3],
    /// If set, a gauge channel with |value| ≥ this flags the reading as saturated (channel units).
    #[serde(default)]
    pub gauge_limit: Option<f64>,
}

impl Default for FtConfig {
    fn default() -> Self {
        Self {
            calibration: None,
            sensor_to_tool_xyz_m: [0.0; 3],
            sensor_to_tool_rpy_rad: [0.0; 3],
            tool_mass_kg: 0.0,
            tool_com_sensor_m: [0.0; 3],
            gravity_base_m_s2: d_gravity(),
            gauge_limit: None,
        }
    }
}

/// A config value that failed validation; names the field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("force-torque config: `{field}`: {reason}")]
pub struct FtConfigError {
    /// The offending field, as spelled in the config file.
    pub field: &'static str,
    /// What is wrong with it.
    pub reason: &'static str,
}

/// A rejected reading or tare request. The tare is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum WrenchError {
    /// An input was NaN or infinite.
    #[error("force-torque input `{field}` is not finite")]
    NonFinite {
        /// Which input: "gauges", "wrench" or "sensor_pose".
        field: &'static str,
    },
    /// Gauge channels were given but no calibration matrix is configured.
    #[error("raw gauge channels given but no `calibration` matrix is configured")]
    NoCalibration,
}

/// The compensated wrench in every frame of interest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WrenchReading {
    /// External wrench in the sensor frame, about the sensor origin.
    pub sensor: Wrench,
    /// External wrench in the tool frame, about the tool origin.
    pub tool: Wrench,
    /// External wrench in the base frame, about the base origin.
    pub base: Wrench,
    /// External wrench about the tool origin, with base-frame axes (what a Cartesian force
    /// controller in the base frame usually wants).
    pub tool_in_base_axes: Wrench,
    /// A gauge channel was at or beyond `gauge_limit`: the values are not trustworthy.
    pub saturated: bool,
}

/// A force-torque sensor: calibration, tare, tool-weight compensation and frame changes.
#[derive(Clone, Debug)]
pub struct FtSensor {
    k: Option<Matrix6<f64>>,
    sensor_to_tool: Isometry3<f64>,
    tool_to_sensor: Isometry3<f64>,
    tool_mass_kg: f64,
    tool_com_m: Vector3<f64>,
    gravity_base: Vector3<f64>,
    gauge_limit: Option<f64>,
    bias: Wrench,
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn pose_is_finite(p: &Isometry3<f64>) -> bool {
    p.translation.vector.iter().all(|x| x.is_finite())
        && p.rotation.coords.iter().all(|x| x.is_finite())
}

impl FtSensor {
    /// Validates `cfg` and builds the sensor with a zero tare.
    pub fn new(cfg: &FtConfig) -> Result<Self, FtConfigError> {
        let err = |field, reason| FtConfigError { field, reason };
        let k = match &cfg.calibration {
            Some(rows) => {
                if !rows.iter().flatten().all(|x| x.is_finite()) {
                    return Err(err("calibration", "must be finite"));
                }
                Some(Matrix6::from_fn(|i, j| rows[i][j]))
            }
            None => None,
        };
        if !finite3(&cfg.sensor_to_tool_xyz_m) {
            return Err(err("sensor_to_tool_xyz_m", "must be finite"));
        }
        if !finite3(&cfg.sensor_to_tool_rpy_rad) {
            return Err(err("sensor_to_tool_rpy_rad", "must be finite"));
        }
        if !(cfg.tool_mass_kg.is_finite() && cfg.tool_mass_kg >= 0.0) {
            return Err(err("tool_mass_kg", "must be finite and >= 0"));
        }
        if !finite3(&cfg.tool_com_sensor_m) {
            return Err(err("tool_com_sensor_m", "must be finite"));
        }
        if !finite3(&cfg.gravity_base_m_s2) {
            return Err(err("gravity_base_m_s2", "must be finite"));
        }
        if cfg.gauge_limit.is_some_and(|l| !(l.is_finite() && l > 0.0)) {
            return Err(err("gauge_limit", "must be finite and > 0"));
        }
        let [x, y, z] = cfg.sensor_to_tool_xyz_m;
        let [r, p, yw] = cfg.sensor_to_tool_rpy_rad;
        let sensor_to_tool = Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yw),
        );
        Ok(Self {
            k,
            sensor_to_tool,
            tool_to_sensor: sensor_to_tool.inverse(),
            tool_mass_kg: cfg.tool_mass_kg,
            tool_com_m: Vector3::from(cfg.tool_com_sensor_m),
            gravity_base: Vector3::from(cfg.gravity_base_m_s2),
            gauge_limit: cfg.gauge_limit,
            bias: Wrench::zero(),
        })
    }

    /// The current tare (sensor offset) in the sensor frame.
    pub fn bias(&self) -> Wrench {
        self.bias
    }

    /// Forgets the tare.
    pub fn clear_tare(&mut self) {
        self.bias = Wrench::zero();
    }

    /// The pose of the tool frame in the sensor frame.
    pub fn sensor_to_tool(&self) -> &Isometry3<f64> {
        &self.sensor_to_tool
    }

    /// The tool's weight as the sensor sees it, in the sensor frame, for the sensor's pose in
    /// the base frame (not in the book): f_g = m·R_s0·g₀, μ_g = c × f_g.
    pub fn tool_gravity_wrench(&self, sensor_in_base: &Isometry3<f64>) -> Wrench {
        let f = self.tool_mass_kg * (sensor_in_base.rotation.inverse() * self.gravity_base);
        Wrench {
            force_n: f,
            torque_nm: self.tool_com_m.cross(&f),
        }
    }

    fn calibrate(&self, gauges: &[f64; 6]) -> Result<(Wrench, bool), WrenchError> {
        if !gauges.iter().all(|x| x.is_finite()) {
            return Err(WrenchError::NonFinite { field: "gauges" });
        }
        let k = self.k.as_ref().ok_or(WrenchError::NoCalibration)?;
        let saturated = self
            .gauge_limit
            .is_some_and(|l| gauges.iter().any(|g| g.abs() >= l));
        let w = Wrench::from_vector6(&(k * Vector6::from_column_slice(gauges)));
        if !w.is_finite() {
            return Err(WrenchError::NonFinite { field: "gauges" });
        }
        Ok((w, saturated))
    }

    /// The gravity vector in the base frame, m/s² (for a base that is not level: a base IMU).
    /// A zero taken before keeps its meaning: it is re-based so that the reading it was taken
    /// from, at `tare_pose`, still compensates to zero with the new tool weight.
    pub fn set_gravity_base(&mut self, g: Vector3<f64>, tare_pose: Option<&Isometry3<f64>>) {
        let at_rest = tare_pose.map(|p| (self.bias + self.tool_gravity_wrench(p), p));
        self.gravity_base = g;
        if let Some((raw, p)) = at_rest {
            self.bias = raw - self.tool_gravity_wrench(p);
        }
    }

    /// Captures the current reading (engineering units, sensor frame) as the zero, taken with
    /// the sensor at `sensor_in_base` and no external load. The expected tool weight at that
    /// pose is not part of the zero.
    pub fn tare_wrench(
        &mut self,
        raw: &Wrench,
        sensor_in_base: &Isometry3<f64>,
    ) -> Result<(), WrenchError> {
        if !raw.is_finite() {
            return Err(WrenchError::NonFinite { field: "wrench" });
        }
        if !pose_is_finite(sensor_in_base) {
            return Err(WrenchError::NonFinite {
                field: "sensor_pose",
            });
        }
        self.bias = *raw - self.tool_gravity_wrench(sensor_in_base);
        Ok(())
    }

    /// Like [`FtSensor::tare_wrench`], from raw gauge channels.
    pub fn tare_gauges(
        &mut self,
        gauges: &[f64; 6],
        sensor_in_base: &Isometry3<f64>,
    ) -> Result<(), WrenchError> {
        let (w, _) = self.calibrate(gauges)?;
        self.tare_wrench(&w, sensor_in_base)
    }

    /// The external wrench from a reading in engineering units (sensor frame), with the sensor
    /// at `sensor_in_base` (from forward kinematics).
    pub fn update_wrench(
        &self,
        raw: &Wrench,
        sensor_in_base: &Isometry3<f64>,
    ) -> Result<WrenchReading, WrenchError> {
        if !raw.is_finite() {
            return Err(WrenchError::NonFinite { field: "wrench" });
        }
        self.finish(raw, sensor_in_base, false)
    }

    /// The external wrench from six raw gauge channels, through the calibration matrix.
    pub fn update_gauges(
        &self,
        gauges: &[f64; 6],
        sensor_in_base: &Isometry3<f64>,
    ) -> Result<WrenchReading, WrenchError> {
        let (w, saturated) = self.calibrate(gauges)?;
        self.finish(&w, sensor_in_base, saturated)
    }

    fn finish(
        &self,
        raw: &Wrench,
        sensor_in_base: &Isometry3<f64>,
        saturated: bool,
    ) -> Result<WrenchReading, WrenchError> {
        if !pose_is_finite(sensor_in_base) {
            return Err(WrenchError::NonFinite {
                field: "sensor_pose",
            });
        }
        let sensor = *raw - self.bias - self.tool_gravity_wrench(sensor_in_base);
        let tool = sensor.transformed(&self.tool_to_sensor);
        let base = sensor.transformed(sensor_in_base);
        let tool_in_base_axes =
            tool.rotated(&(sensor_in_base.rotation * self.sensor_to_tool.rotation));
        let out = WrenchReading {
            sensor,
            tool,
            base,
            tool_in_base_axes,
            saturated,
        };
        if !(base.is_finite() && tool.is_finite() && tool_in_base_axes.is_finite()) {
            // Only reachable through overflow of huge finite inputs.
            return Err(WrenchError::NonFinite { field: "wrench" });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::FRAC_PI_2;

    fn close(a: &Wrench, b: &Wrench, tol: f64) -> bool {
        (a.to_vector6() - b.to_vector6()).amax() < tol
    }

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn hand_computed_base_transform() {
        // Sensor 0.1 m above the base origin, turned 90° about z. A 1 N force along sensor x is
        // along base y; its moment about the base origin is p × f = (0,0,0.1) × (0,1,0) = (−0.1,0,0).
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.1),
            UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2),
        );
        let w = Wrench::new(v(1.0, 0.0, 0.0), v(0.0, 0.0, 0.5)).transformed(&pose);
        assert!(
            close(&w, &Wrench::new(v(0.0, 1.0, 0.0), v(-0.1, 0.0, 0.5)), 1e-12),
            "{w:?}"
        );
        // The 6×6 form agrees.
        let x = wrench_transform_matrix(&pose)
            * Wrench::new(v(1.0, 0.0, 0.0), v(0.0, 0.0, 0.5)).to_vector6();
        assert!(close(&Wrench::from_vector6(&x), &w, 1e-12));
    }

    #[test]
    fn contact_at_tool_tip_has_no_moment_in_tool_frame() {
        // Tool tip 0.2 m along sensor z. A 5 N push along x at the tip: the sensor sees
        // f = (5,0,0) and μ = r × f = (0,0,0.2) × (5,0,0) = (0,1,0). In the tool frame the moment
        // about the tip vanishes.
        let s = FtSensor::new(&FtConfig {
            sensor_to_tool_xyz_m: [0.0, 0.0, 0.2],
            gravity_base_m_s2: [0.0; 3],
            ..Default::default()
        })
        .expect("cfg");
        let r = s
            .update_wrench(
                &Wrench::new(v(5.0, 0.0, 0.0), v(0.0, 1.0, 0.0)),
                &Isometry3::identity(),
            )
            .expect("ok");
        assert!(
            close(
                &r.tool,
                &Wrench::new(v(5.0, 0.0, 0.0), v(0.0, 0.0, 0.0)),
                1e-12
            ),
            "{:?}",
            r.tool
        );
        // The same tip with the tool frame turned 90° about sensor x (R_st = Rx(90°): tool y =
        // sensor z, tool z = sensor −y). A 3 N push along sensor y at the tip: μ_s = (−0.6,0,0).
        let s = FtSensor::new(&FtConfig {
            sensor_to_tool_xyz_m: [0.0, 0.0, 0.2],
            sensor_to_tool_rpy_rad: [FRAC_PI_2, 0.0, 0.0],
            gravity_base_m_s2: [0.0; 3],
            ..Default::default()
        })
        .expect("cfg");
        let r = s
            .update_wrench(
                &Wrench::new(v(0.0, 3.0, 0.0), v(-0.6, 0.0, 0.0)),
                &Isometry3::identity(),
            )
            .expect("ok");
        // In the tool frame: 3 N along −z, no moment about the tip.
        assert!(
            close(
                &r.tool,
                &Wrench::new(v(0.0, 0.0, -3.0), v(0.0, 0.0, 0.0)),
                1e-12
            ),
            "{:?}",
            r.tool
        );
    }

    #[test]
    fn hand_computed_tool_gravity() {
        // 2 kg at (0,0,0.1) in the sensor frame; sensor turned 90° about base x. Gravity
        // (0,0,−9.81) in the sensor frame is Rx(90°)ᵀ·g = (0,−9.81,0): f_g = (0,−19.62,0),
        // μ_g = c × f_g = (1.962, 0, 0).
        let s = FtSensor::new(&FtConfig {
            tool_mass_kg: 2.0,
            tool_com_sensor_m: [0.0, 0.0, 0.1],
            gravity_base_m_s2: [0.0, 0.0, -9.81],
            ..Default::default()
        })
        .expect("cfg");
        let pose = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_euler_angles(FRAC_PI_2, 0.0, 0.0),
        );
        let g = s.tool_gravity_wrench(&pose);
        assert!(
            close(
                &g,
                &Wrench::new(v(0.0, -19.62, 0.0), v(1.962, 0.0, 0.0)),
                1e-12
            ),
            "{g:?}"
        );
    }

    /// A base tilted after the tare (its gravity learnt from a base IMU): the reading the tare
    /// was taken from still compensates to zero, and at another pose the tool's weight is the
    /// tilted gravity's, hand-computed.
    #[test]
    fn a_new_gravity_re_bases_the_tare() {
        let mut s = FtSensor::new(&FtConfig {
            tool_mass_kg: 2.0,
            tool_com_sensor_m: [0.0, 0.0, 0.1],
            gravity_base_m_s2: [0.0, 0.0, -9.81],
            ..Default::default()
        })
        .expect("cfg");
        let at_tare = Isometry3::identity();
        // The sensor at rest reads the tilted gravity's weight plus a bias of 1 N along x.
        let tilted = v(0.0, -9.81 * 0.2f64.sin(), -9.81 * 0.2f64.cos());
        let raw = Wrench::new(
            v(1.0, 0.0, 0.0) + 2.0 * tilted,
            v(0.0, 0.0, 0.1).cross(&(2.0 * tilted)),
        );
        s.tare_wrench(&raw, &at_tare).expect("tare");
        s.set_gravity_base(tilted, Some(&at_tare));
        let r = s.update_wrench(&raw, &at_tare).expect("ok");
        assert!(close(&r.sensor, &Wrench::zero(), 1e-12), "{:?}", r.sensor);
        // Turned 90° about x, the weight is Rx(90°)ᵀ·(2 kg · g_tilted).
        let turned = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_euler_angles(FRAC_PI_2, 0.0, 0.0),
        );
        let f = 2.0 * v(0.0, tilted.z, -tilted.y);
        let g = s.tool_gravity_wrench(&turned);
        assert!(
            close(&g, &Wrench::new(f, v(0.0, 0.0, 0.1).cross(&f)), 1e-12),
            "{g:?}"
        );
    }

    #[test]
    fn calibration_matrix_tare_and_saturation() {
        // K: forces 10 N per channel unit, moments 0.5 N·m per unit, with a little crosstalk.
        let mut rows = [[0.0; 6]; 6];
        for (i, row) in rows.iter_mut().enumerate() {
            row[i] = if i < 3 { 10.0 } else { 0.5 };
        }
        rows[0][1] = 0.2;
        let mut s = FtSensor::new(&FtConfig {
            calibration: Some(rows),
            gauge_limit: Some(9.5),
            ..Default::default()
        })
        .expect("cfg");
        let id = Isometry3::identity();
        let r = s
            .update_gauges(&[1.0, 2.0, 0.0, 0.0, 0.0, 4.0], &id)
            .expect("ok");
        assert!(
            close(
                &r.sensor,
                &Wrench::new(v(10.4, 20.0, 0.0), v(0.0, 0.0, 2.0)),
                1e-12
            ),
            "{:?}",
            r.sensor
        );
        assert!(!r.saturated);
        // Tare captures the reading; the same reading then gives zero.
        s.tare_gauges(&[1.0, 2.0, 0.0, 0.0, 0.0, 4.0], &id)
            .expect("ok");
        let r = s
            .update_gauges(&[1.0, 2.0, 0.0, 0.0, 0.0, 4.0], &id)
            .expect("ok");
        assert!(close(&r.sensor, &Wrench::zero(), 1e-12));
        assert!(
            s.update_gauges(&[0.0, 0.0, 9.6, 0.0, 0.0, 0.0], &id)
                .expect("ok")
                .saturated
        );
        // Errors, not panics.
        assert_eq!(
            s.update_gauges(&[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], &id),
            Err(WrenchError::NonFinite { field: "gauges" })
        );
        let plain = FtSensor::new(&FtConfig::default()).expect("cfg");
        assert_eq!(
            plain.update_gauges(&[0.0; 6], &id),
            Err(WrenchError::NoCalibration)
        );
        let bad_pose = Isometry3::from_parts(
            Translation3::new(f64::NAN, 0.0, 0.0),
            UnitQuaternion::identity(),
        );
        assert_eq!(
            plain.update_wrench(&Wrench::zero(), &bad_pose),
            Err(WrenchError::NonFinite {
                field: "sensor_pose"
            })
        );
    }

    #[test]
    fn config_validation_names_fields() {
        let bad = |c: FtConfig| FtSensor::new(&c).err().map(|e| e.field);
        assert_eq!(
            bad(FtConfig {
                tool_mass_kg: -1.0,
                ..Default::default()
            }),
            Some("tool_mass_kg")
        );
        assert_eq!(
            bad(FtConfig {
                tool_com_sensor_m: [0.0, f64::NAN, 0.0],
                ..Default::default()
            }),
            Some("tool_com_sensor_m")
        );
        assert_eq!(
            bad(FtConfig {
                gauge_limit: Some(0.0),
                ..Default::default()
            }),
            Some("gauge_limit")
        );
        let mut k = [[0.0; 6]; 6];
        k[2][3] = f64::INFINITY;
        assert_eq!(
            bad(FtConfig {
                calibration: Some(k),
                ..Default::default()
            }),
            Some("calibration")
        );
        let c: FtConfig =
            toml::from_str("tool_mass_kg = 1.2\ntool_com_sensor_m = [0.0, 0.0, 0.05]\n")
                .expect("parses");
        assert!(FtSensor::new(&c).is_ok());
        assert!(toml::from_str::<FtConfig>("tool_mas_kg = 1.2\n").is_err());
    }

    fn arb_pose() -> impl Strategy<Value = Isometry3<f64>> {
        (
            prop::array::uniform3(-2.0f64..2.0),
            prop::array::uniform3(-std::f64::consts::PI..std::f64::consts::PI),
        )
            .prop_map(|(t, r)| {
                Isometry3::from_parts(
                    Translation3::new(t[0], t[1], t[2]),
                    UnitQuaternion::from_euler_angles(r[0], r[1], r[2]),
                )
            })
    }

    fn arb_wrench() -> impl Strategy<Value = Wrench> {
        (
            prop::array::uniform3(-100.0f64..100.0),
            prop::array::uniform3(-20.0f64..20.0),
        )
            .prop_map(|(f, m)| Wrench::new(Vector3::from(f), Vector3::from(m)))
    }

    proptest! {
        /// Sensor → tool → sensor is the identity, and `transformed` equals the 6×6 form.
        #[test]
        fn transform_roundtrip_is_identity(w in arb_wrench(), t in arb_pose()) {
            let back = w.transformed(&t.inverse()).transformed(&t);
            prop_assert!(close(&back, &w, 1e-9));
            let x = wrench_transform_matrix(&t) * w.to_vector6();
            prop_assert!(close(&Wrench::from_vector6(&x), &w.transformed(&t), 1e-9));
        }

        /// A tool at rest reads ~zero in any orientation, after a tare taken in another pose
        /// with a sensor offset present.
        #[test]
        fn tool_at_rest_reads_zero_in_any_pose(
            tare_pose in arb_pose(), pose in arb_pose(), offset in arb_wrench(),
            mass in 0.0f64..10.0, com in prop::array::uniform3(-0.2f64..0.2),
            tool_xyz in prop::array::uniform3(-0.3f64..0.3), tool_rpy in prop::array::uniform3(-3.0f64..3.0),
        ) {
            let mut s = FtSensor::new(&FtConfig {
                tool_mass_kg: mass, tool_com_sensor_m: com,
                sensor_to_tool_xyz_m: tool_xyz, sensor_to_tool_rpy_rad: tool_rpy,
                ..Default::default()
            }).expect("cfg");
            let reading_at = |s: &FtSensor, p: &Isometry3<f64>| offset + s.tool_gravity_wrench(p);
            s.tare_wrench(&reading_at(&s, &tare_pose), &tare_pose).expect("ok");
            let r = s.update_wrench(&reading_at(&s, &pose), &pose).expect("ok");
            for w in [r.sensor, r.tool, r.base, r.tool_in_base_axes] {
                prop_assert!(close(&w, &Wrench::zero(), 1e-9), "{:?}", w);
            }
        }
    }
}
