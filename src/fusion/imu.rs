//! Orientation of a link from an IMU (gyro, accelerometer, optional magnetometer): a Mahony
//! filter with gyro-bias estimation and an accelerometer gate.
//!
//! Book references (§7.2.6, and Appendix A, "Acceleration in circular motion"):
//! - (7.12) orientation is the integral of the gyro rate from an initial orientation; a constant
//!   gyro bias b integrates into a linear drift b·t, so the bias must be estimated.
//! - (7.8) the accelerometer gives the inclination only at rest; on a moving link it measures
//!   g + a_r + a_t (7.9)-(7.11, A.13), so its tilt is used only when | |a| − g | is below a
//!   threshold (optionally also when |ω| is small), and each update says whether it was used.
//! - The accelerometer cannot observe rotation about gravity (heading); a magnetometer can
//!   (§7.2.6; the tilt-compensated heading used here is standard, not in the book).
//! - The book names a Kalman filter for the fusion and gives no equations; this is the simpler
//!   nonlinear complementary (Mahony) filter, a common alternative not in the book.
//!
//! Frames and conventions:
//! - World: z up (gravity along −z), x along the horizontal component of the magnetic field
//!   (magnetic north), y = z × x (west). Rotations are right-handed (§2.2).
//! - The orientation is the unit quaternion q of the link in the world: v_world = q · v_link.
//! - Roll/pitch/yaw are the aerospace ones (roll about x, pitch about y, yaw about z,
//!   R = Rz(yaw)·Ry(pitch)·Rx(roll), nalgebra's `from_euler_angles`), not the book's RPY naming
//!   (which calls the rotation about z roll and the one about x yaw, ch. 4, Fig. 4.4).
//! - The accelerometer reads specific force: at rest a_link = qᵀ·(0, 0, +g).
//! - A fixed mounting rotation (sensor frame → link frame) is applied to all three sensors.
//!
//! Pure code: time comes in as `dt_s`; no allocation; no panic on any input (non-finite input
//! is an [`ImuError`] and leaves the filter unchanged).

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s².
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

// ---------------------------------------------------------------------------------------------
// Closed-form tilt and heading (§7.2.6)
// ---------------------------------------------------------------------------------------------

/// Roll and pitch (rad) of a link at rest from its accelerometer (link frame, m/s²), §7.2.6:
/// roll = atan2(a_y, a_z), pitch = atan2(−a_x, √(a_y² + a_z²)). The 3-axis form of (7.8).
/// `None` if the vector is zero or not finite. Meaningless on an accelerating link.
pub fn tilt_from_accel(accel_m_s2: &Vector3<f64>) -> Option<(f64, f64)> {
    let n = accel_m_s2.norm();
    if !n.is_finite() || n == 0.0 {
        return None;
    }
    let a = accel_m_s2;
    let roll = a.y.atan2(a.z);
    let pitch = (-a.x).atan2((a.y * a.y + a.z * a.z).sqrt());
    Some((roll, pitch))
}

/// Tilt-compensated magnetic heading (yaw, rad) from a magnetometer reading in the link frame
/// and the link's roll and pitch (standard, not in the book's §7.2.6): level the field,
/// m' = Ry(pitch)·Rx(roll)·m, then ψ = atan2(−m'_y, m'_x). In this module's z-up frame this is
/// the yaw about +z from magnetic north. `None` if the field has no horizontal component or the
/// input is not finite.
pub fn tilt_compensated_heading(mag: &Vector3<f64>, roll_rad: f64, pitch_rad: f64) -> Option<f64> {
    let level = UnitQuaternion::from_euler_angles(roll_rad, pitch_rad, 0.0) * mag;
    let h = level.x.hypot(level.y);
    if !h.is_finite() || h <= 1e-6 * level.norm() || h == 0.0 {
        return None;
    }
    Some((-level.y).atan2(level.x))
}

// ---------------------------------------------------------------------------------------------
// Configuration
// ---------------------------------------------------------------------------------------------

fn d_kp() -> f64 {
    1.0
}
fn d_ki() -> f64 {
    0.05
}
fn d_g() -> f64 {
    STANDARD_GRAVITY_M_S2
}
fn d_gate() -> f64 {
    0.5
}
fn d_mag_weight() -> f64 {
    1.0
}
fn d_bias_time() -> f64 {
    2.0
}
fn d_max_bias() -> f64 {
    0.2
}
fn d_max_dt() -> f64 {
    0.1
}

/// IMU filter configuration (serde; unknown fields are rejected).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    /// Proportional correction gain k_P, 1/s (≥ 0). Roughly the crossover frequency between gyro
    /// and accelerometer/magnetometer, rad/s.
    #[serde(default = "d_kp")]
    pub kp: f64,
    /// Integral (bias) gain k_I, 1/s² (≥ 0). 0 disables bias learning by the integral term.
    #[serde(default = "d_ki")]
    pub ki: f64,
    /// Magnitude of gravity, m/s² (> 0).
    #[serde(default = "d_g")]
    pub gravity_m_s2: f64,
    /// The accelerometer is used only when | |a| − g | is below this, m/s² (> 0).
    #[serde(default = "d_gate")]
    pub accel_gate_m_s2: f64,
    /// If set, the accelerometer is also used only when the bias-corrected |ω| is below this,
    /// rad/s (> 0): centripetal and tangential acceleration grow with ω and ω̇ (7.9, 7.10).
    #[serde(default)]
    pub accel_gate_gyro_rad_s: Option<f64>,
    /// Sensor → link rotation as roll, pitch, yaw, rad (R = Rz·Ry·Rx). Applied to all sensors.
    #[serde(default)]
    pub mounting_rpy_rad: [f64; 3],
    /// Use the magnetometer for heading when a reading is given.
    #[serde(default)]
    pub use_magnetometer: bool,
    /// Weight of the magnetometer error relative to the accelerometer error (≥ 0).
    #[serde(default = "d_mag_weight")]
    pub mag_weight: f64,
    /// If set, the gyro bias is also learned while stationary: the accelerometer passes its gate
    /// and the bias-corrected |ω| is below this, rad/s (> 0). This also learns the heading
    /// (z) bias that gravity alone cannot observe. Caveat: a rotation slower than this
    /// threshold that also keeps |a| ≈ g is taken for bias (bounded by `max_bias_rad_s`), so keep
    /// the threshold near the gyro noise level.
    #[serde(default)]
    pub stationary_gyro_rad_s: Option<f64>,
    /// Time constant of the stationary bias learning, s (> 0).
    #[serde(default = "d_bias_time")]
    pub bias_learn_time_s: f64,
    /// Each bias component is clamped to ±this, rad/s (> 0): anti-windup.
    #[serde(default = "d_max_bias")]
    pub max_bias_rad_s: f64,
    /// A gap longer than this is not integrated; the orientation becomes invalid until the
    /// accelerometer re-initialises the tilt, s (> 0).
    #[serde(default = "d_max_dt")]
    pub max_dt_s: f64,
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            kp: d_kp(),
            ki: d_ki(),
            gravity_m_s2: d_g(),
            accel_gate_m_s2: d_gate(),
            accel_gate_gyro_rad_s: None,
            mounting_rpy_rad: [0.0; 3],
            use_magnetometer: false,
            mag_weight: d_mag_weight(),
            stationary_gyro_rad_s: None,
            bias_learn_time_s: d_bias_time(),
            max_bias_rad_s: d_max_bias(),
            max_dt_s: d_max_dt(),
        }
    }
}

/// A config value that failed validation; names the field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("imu config: `{field}`: {reason}")]
pub struct ImuConfigError {
    /// The offending field, as spelled in the config file.
    pub field: &'static str,
    /// What is wrong with it.
    pub reason: &'static str,
}

fn check(ok: bool, field: &'static str, reason: &'static str) -> Result<(), ImuConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ImuConfigError { field, reason })
    }
}

fn pos(x: f64) -> bool {
    x.is_finite() && x > 0.0
}
fn nonneg(x: f64) -> bool {
    x.is_finite() && x >= 0.0
}

impl ImuConfig {
    /// Checks every field. Errors name the field.
    pub fn validate(&self) -> Result<(), ImuConfigError> {
        check(nonneg(self.kp), "kp", "must be finite and >= 0")?;
        check(nonneg(self.ki), "ki", "must be finite and >= 0")?;
        check(
            pos(self.gravity_m_s2),
            "gravity_m_s2",
            "must be finite and > 0",
        )?;
        check(
            pos(self.accel_gate_m_s2),
            "accel_gate_m_s2",
            "must be finite and > 0",
        )?;
        check(
            self.accel_gate_gyro_rad_s.is_none_or(pos),
            "accel_gate_gyro_rad_s",
            "must be finite and > 0",
        )?;
        check(
            self.mounting_rpy_rad.iter().all(|x| x.is_finite()),
            "mounting_rpy_rad",
            "must be finite",
        )?;
        check(
            nonneg(self.mag_weight),
            "mag_weight",
            "must be finite and >= 0",
        )?;
        check(
            self.stationary_gyro_rad_s.is_none_or(pos),
            "stationary_gyro_rad_s",
            "must be finite and > 0",
        )?;
        check(
            pos(self.bias_learn_time_s),
            "bias_learn_time_s",
            "must be finite and > 0",
        )?;
        check(
            pos(self.max_bias_rad_s),
            "max_bias_rad_s",
            "must be finite and > 0",
        )?;
        check(pos(self.max_dt_s), "max_dt_s", "must be finite and > 0")?;
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Filter
// ---------------------------------------------------------------------------------------------

/// One IMU sample in the sensor frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuReading {
    /// Angular velocity, rad/s.
    pub gyro_rad_s: Vector3<f64>,
    /// Specific force (gravity reaction plus linear acceleration, 7.11), m/s².
    pub accel_m_s2: Vector3<f64>,
    /// Magnetic field, any unit (only its direction is used); `None` if not sampled.
    pub mag: Option<Vector3<f64>>,
}

/// A rejected IMU sample. The filter state is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum ImuError {
    /// An input was NaN or infinite (or overflowed when rotated into the link frame, or
    /// when multiplied by dt).
    #[error("imu input `{field}` is not finite")]
    NonFinite {
        /// Which input.
        field: &'static str,
    },
    /// `dt_s` was NaN, infinite, zero or negative.
    #[error("sample interval dt_s = {dt_s} s is not finite and > 0")]
    InvalidDt {
        /// The value received.
        dt_s: f64,
    },
}

/// What the filter did on an update.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImuEvent {
    /// Normal step: gyro integrated, corrections applied where the sensors allowed.
    Tracked,
    /// The tilt (and, with a usable magnetometer, the heading) was set directly from this
    /// sample: on the first usable sample and after a gap.
    Initialised,
    /// The gap since the last sample exceeded `max_dt_s`: nothing integrated, orientation held
    /// and flagged invalid until the accelerometer can re-initialise it.
    Gap,
    /// No valid orientation yet (no usable accelerometer sample since start or the last gap);
    /// the gyro is integrated but the output is flagged invalid.
    WaitingForGravity,
}

/// The filter output after one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuOutput {
    /// Link orientation in the world (v_world = q · v_link), unit norm.
    pub orientation: UnitQuaternion<f64>,
    /// False until the tilt has been taken from gravity (at start and after a gap).
    pub valid: bool,
    /// The accelerometer passed its gate and corrected the tilt on this sample.
    pub accel_used: bool,
    /// The magnetometer corrected the heading on this sample.
    pub mag_used: bool,
    /// The stationary bias learning ran on this sample.
    pub stationary: bool,
    /// Current gyro bias estimate in the link frame, rad/s.
    pub gyro_bias_rad_s: Vector3<f64>,
    /// What happened.
    pub event: ImuEvent,
}

/// One sample checked and in the link frame; `omega` = ω_gyro − b̂.
struct Inputs {
    gyro: Vector3<f64>,
    accel: Vector3<f64>,
    mag: Option<Vector3<f64>>,
    omega: Vector3<f64>,
}

/// The bias clamped to ±`max_b` per axis. Non-finite only with absurd gains (overflow); then
/// the old estimate is kept.
fn clamp_bias(b: Vector3<f64>, old: Vector3<f64>, max_b: f64) -> Vector3<f64> {
    if b.iter().all(|x| x.is_finite()) {
        b.map(|x| x.clamp(-max_b, max_b))
    } else {
        old
    }
}

/// Mahony orientation filter for one IMU.
///
/// Per step (Mahony et al. 2008, passive complementary filter on SO(3)), all in the link frame:
/// - measured and estimated gravity directions â = a/|a| and v̂ = qᵀ·ẑ give the error
///   e_a = â × v̂ (only if the accelerometer passes its gate);
/// - the magnetometer error uses only the field's horizontal part in the world,
///   h = horizontal(q·m̂), e_m = qᵀ·(h × x̂), so it corrects heading and never tilt;
/// - e = e_a + w_m·e_m; bias b̂ ← b̂ − k_I·e·dt (clamped); ω = ω_gyro − b̂ + k_P·e;
/// - q ← q ⊗ exp(ω·dt) (exact for constant ω over the step), then renormalised.
#[derive(Clone, Debug)]
pub struct ImuFilter {
    cfg: ImuConfig,
    mount: UnitQuaternion<f64>,
    q: UnitQuaternion<f64>,
    bias: Vector3<f64>,
    valid: bool,
}

impl ImuFilter {
    /// Validates `cfg` and builds a filter with no orientation yet (invalid until the first
    /// sample whose accelerometer passes the gate).
    pub fn new(cfg: ImuConfig) -> Result<Self, ImuConfigError> {
        cfg.validate()?;
        let [r, p, y] = cfg.mounting_rpy_rad;
        Ok(Self {
            mount: UnitQuaternion::from_euler_angles(r, p, y),
            cfg,
            q: UnitQuaternion::identity(),
            bias: Vector3::zeros(),
            valid: false,
        })
    }

    /// Sets the orientation (link in world) and marks it valid.
    pub fn set_orientation(&mut self, q: UnitQuaternion<f64>) {
        self.q = q;
        self.valid = true;
    }

    /// Sets the gyro bias estimate (link frame, rad/s), e.g. from a previous run.
    pub fn set_gyro_bias(&mut self, bias_rad_s: Vector3<f64>) {
        if bias_rad_s.iter().all(|x| x.is_finite()) {
            let m = self.cfg.max_bias_rad_s;
            self.bias = bias_rad_s.map(|x| x.clamp(-m, m));
        }
    }

    /// Current orientation (link in world).
    pub fn orientation(&self) -> UnitQuaternion<f64> {
        self.q
    }

    /// The sensor → link mounting rotation (`mounting_rpy_rad`).
    pub fn mounting(&self) -> UnitQuaternion<f64> {
        self.mount
    }

    /// Current gyro bias estimate (link frame), rad/s.
    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.bias
    }

    fn output(
        &self,
        accel_used: bool,
        mag_used: bool,
        stationary: bool,
        event: ImuEvent,
    ) -> ImuOutput {
        ImuOutput {
            orientation: self.q,
            valid: self.valid,
            accel_used,
            mag_used,
            stationary,
            gyro_bias_rad_s: self.bias,
            event,
        }
    }

    /// Feeds one sample taken `dt_s` after the previous one.
    pub fn update(&mut self, s: &ImuReading, dt_s: f64) -> Result<ImuOutput, ImuError> {
        let Inputs {
            gyro,
            accel,
            mag,
            omega,
        } = self.checked_inputs(s, dt_s)?;

        if dt_s > self.cfg.max_dt_s {
            self.valid = false;
            return Ok(self.output(false, false, false, ImuEvent::Gap));
        }

        let (a_norm, accel_ok, mag_dir) = self.gates(&accel, &omega, mag);

        if !self.valid {
            return Ok(self.initialise(&accel, accel_ok, mag_dir, &omega, dt_s));
        }

        let (err, mag_used) = self.correction(&accel, a_norm, accel_ok, mag_dir);
        let stationary = self.learn_bias(&gyro, &err, accel_ok, dt_s);
        let omega = gyro - self.bias + self.cfg.kp * err;
        self.integrate(&omega, dt_s);
        Ok(self.output(accel_ok, mag_used, stationary, ImuEvent::Tracked))
    }

    /// Checks `dt_s` and the sample, and rotates it into the link frame; ω = ω_gyro − b̂.
    fn checked_inputs(&self, s: &ImuReading, dt_s: f64) -> Result<Inputs, ImuError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(ImuError::InvalidDt { dt_s });
        }
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
        let gyro = self.mount * s.gyro_rad_s;
        if !finite(&s.gyro_rad_s) || !finite(&gyro) {
            return Err(ImuError::NonFinite {
                field: "gyro_rad_s",
            });
        }
        let accel = self.mount * s.accel_m_s2;
        if !finite(&s.accel_m_s2) || !finite(&accel) {
            return Err(ImuError::NonFinite {
                field: "accel_m_s2",
            });
        }
        let mag = match s.mag {
            Some(m) => {
                let ml = self.mount * m;
                if !finite(&m) || !finite(&ml) {
                    return Err(ImuError::NonFinite { field: "mag" });
                }
                Some(ml)
            }
            None => None,
        };
        let omega = gyro - self.bias;
        if !(omega * dt_s).norm().is_finite() {
            return Err(ImuError::NonFinite {
                field: "gyro_rad_s·dt_s",
            });
        }
        Ok(Inputs {
            gyro,
            accel,
            mag,
            omega,
        })
    }

    /// |a|, whether the accelerometer passes its gate (§7.2.6, book caveat; 7.11), and the
    /// magnetometer direction if it is used.
    fn gates(
        &self,
        accel: &Vector3<f64>,
        omega: &Vector3<f64>,
        mag: Option<Vector3<f64>>,
    ) -> (f64, bool, Option<Vector3<f64>>) {
        let a_norm = accel.norm();
        let accel_ok = a_norm.is_finite()
            && a_norm > 0.0
            && (a_norm - self.cfg.gravity_m_s2).abs() < self.cfg.accel_gate_m_s2
            && self
                .cfg
                .accel_gate_gyro_rad_s
                .is_none_or(|w| omega.norm() < w);
        let mag_dir = match mag {
            Some(m) if self.cfg.use_magnetometer => {
                let n = m.norm();
                if n.is_finite() && n > 0.0 {
                    Some(m / n)
                } else {
                    None
                }
            }
            _ => None,
        };
        (a_norm, accel_ok, mag_dir)
    }

    /// No orientation yet: integrate the gyro until the accelerometer passes its gate, then
    /// snap the tilt from gravity (7.8); heading from the magnetometer, else keep yaw.
    fn initialise(
        &mut self,
        accel: &Vector3<f64>,
        accel_ok: bool,
        mag_dir: Option<Vector3<f64>>,
        omega: &Vector3<f64>,
        dt_s: f64,
    ) -> ImuOutput {
        if !accel_ok {
            self.integrate(omega, dt_s);
            return self.output(false, false, false, ImuEvent::WaitingForGravity);
        }
        let (roll, pitch) = tilt_from_accel(accel).unwrap_or((0.0, 0.0));
        let mag_yaw = mag_dir.and_then(|m| tilt_compensated_heading(&m, roll, pitch));
        let yaw = mag_yaw.unwrap_or_else(|| self.q.euler_angles().2);
        self.q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        self.valid = true;
        self.output(true, mag_yaw.is_some(), false, ImuEvent::Initialised)
    }

    /// The error e = e_a + w_m·e_m and whether the magnetometer contributed.
    fn correction(
        &self,
        accel: &Vector3<f64>,
        a_norm: f64,
        accel_ok: bool,
        mag_dir: Option<Vector3<f64>>,
    ) -> (Vector3<f64>, bool) {
        let mut err = Vector3::zeros();
        if accel_ok {
            let v_est = self.q.inverse() * Vector3::z();
            err += (accel / a_norm).cross(&v_est);
        }
        let mut mag_used = false;
        if let Some(m) = mag_dir {
            let h = self.q * m;
            let hh = h.x.hypot(h.y);
            // Skip when the field is (nearly) vertical: no heading information.
            if hh > 0.1 {
                let h_dir = Vector3::new(h.x / hh, h.y / hh, 0.0);
                let e_world = h_dir.cross(&Vector3::x());
                err += self.cfg.mag_weight * (self.q.inverse() * e_world);
                mag_used = true;
            }
        }
        (err, mag_used)
    }

    /// Bias learning: the integral term along the observed directions, then (when stationary)
    /// a low-pass of the raw rate towards the bias. Returns whether the sample was stationary.
    fn learn_bias(
        &mut self,
        gyro: &Vector3<f64>,
        err: &Vector3<f64>,
        accel_ok: bool,
        dt_s: f64,
    ) -> bool {
        // Integral term: learns the bias along the observed directions.
        let max_b = self.cfg.max_bias_rad_s;
        self.bias = clamp_bias(self.bias - self.cfg.ki * dt_s * err, self.bias, max_b);
        // Stationary learning: low-pass the raw rate towards the bias.
        let mut stationary = false;
        if let Some(thr) = self.cfg.stationary_gyro_rad_s
            && accel_ok
            && (gyro - self.bias).norm() < thr
        {
            let k = (dt_s / self.cfg.bias_learn_time_s).min(1.0);
            self.bias = clamp_bias(self.bias + k * (gyro - self.bias), self.bias, max_b);
            stationary = true;
        }
        stationary
    }

    /// q ← q ⊗ exp(ω dt), renormalised (7.12 as a quaternion integral). Keeps the old q if the
    /// step would not be finite.
    fn integrate(&mut self, omega: &Vector3<f64>, dt_s: f64) {
        let step = UnitQuaternion::from_scaled_axis(omega * dt_s);
        let q = (self.q * step).into_inner();
        let n = q.norm();
        if n.is_finite() && n > 0.5 {
            self.q = UnitQuaternion::new_normalize(q);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const G: f64 = STANDARD_GRAVITY_M_S2;

    /// Ideal readings for a link at rest with orientation `q` (link in world).
    fn at_rest(q: &UnitQuaternion<f64>, mag_world: Option<Vector3<f64>>) -> ImuReading {
        ImuReading {
            gyro_rad_s: Vector3::zeros(),
            accel_m_s2: q.inverse() * Vector3::new(0.0, 0.0, G),
            mag: mag_world.map(|m| q.inverse() * m),
        }
    }

    /// Earth-like field: horizontal along +x (north), 60° dip (down = −z).
    fn field() -> Vector3<f64> {
        let dip = 60f64.to_radians();
        Vector3::new(dip.cos(), 0.0, -dip.sin()) * 50e-6
    }

    fn tilt_error(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        let ua = a.inverse() * Vector3::z();
        let ub = b.inverse() * Vector3::z();
        ua.angle(&ub)
    }

    fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
        q.euler_angles().2
    }

    struct Rng(u64);
    impl Rng {
        /// Uniform in [−1, 1).
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            2.0 * ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64)
                - 1.0
        }
        fn vec(&mut self, s: f64) -> Vector3<f64> {
            Vector3::new(self.next(), self.next(), self.next()) * s
        }
    }

    #[test]
    fn closed_form_tilt_and_heading() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.4, 1.1);
        let s = at_rest(&q, Some(field()));
        let (roll, pitch) = tilt_from_accel(&s.accel_m_s2).expect("tilt");
        assert!((roll - 0.3).abs() < 1e-12 && (pitch + 0.4).abs() < 1e-12);
        let yaw = tilt_compensated_heading(&s.mag.expect("mag"), roll, pitch).expect("heading");
        assert!((yaw - 1.1).abs() < 1e-12, "{yaw}");
        assert!(tilt_from_accel(&Vector3::zeros()).is_none());
        assert!(tilt_compensated_heading(&Vector3::new(0.0, 0.0, 1.0), 0.0, 0.0).is_none());
    }

    #[test]
    fn static_imu_converges_to_true_tilt_from_wrong_start() {
        let truth = UnitQuaternion::from_euler_angles(0.35, -0.25, 0.0);
        let mut f = ImuFilter::new(ImuConfig {
            kp: 2.0,
            ..Default::default()
        })
        .expect("cfg");
        f.set_orientation(UnitQuaternion::identity());
        let mut rng = Rng(1);
        let mut out = None;
        for _ in 0..1000 {
            let mut s = at_rest(&truth, None);
            s.accel_m_s2 += rng.vec(0.05); // accelerometer noise
            out = Some(f.update(&s, 0.01).expect("ok"));
        }
        let out = out.expect("ran");
        assert!(out.valid && out.accel_used);
        let e = tilt_error(&out.orientation, &truth);
        assert!(e < 5e-3, "tilt error {e}");
    }

    #[test]
    fn first_usable_sample_initialises() {
        let truth = UnitQuaternion::from_euler_angles(-0.5, 0.2, 0.0);
        let mut f = ImuFilter::new(ImuConfig::default()).expect("cfg");
        // A shaken first sample is refused; the output is flagged invalid.
        let mut s = at_rest(&truth, None);
        s.accel_m_s2 *= 1.5;
        let o = f.update(&s, 0.01).expect("ok");
        assert!(!o.valid && o.event == ImuEvent::WaitingForGravity);
        let o = f.update(&at_rest(&truth, None), 0.01).expect("ok");
        assert!(o.valid && o.event == ImuEvent::Initialised);
        assert!(tilt_error(&o.orientation, &truth) < 1e-12);
    }

    #[test]
    fn integral_term_learns_tilt_axis_bias_and_bounds_drift() {
        // Level link at rest, gyro bias on x and y. Without correction the tilt drifts b·t
        // (§7.2.6: integrated bias is linear drift).
        let bias = Vector3::new(0.02, -0.015, 0.0);
        let truth = UnitQuaternion::identity();
        let mut s = at_rest(&truth, None);
        s.gyro_rad_s = bias;
        let mut open = ImuFilter::new(ImuConfig {
            kp: 0.0,
            ki: 0.0,
            ..Default::default()
        })
        .expect("cfg");
        let mut f = ImuFilter::new(ImuConfig {
            kp: 1.0,
            ki: 0.1,
            ..Default::default()
        })
        .expect("cfg");
        open.set_orientation(truth);
        f.set_orientation(truth);
        let mut max_err_late: f64 = 0.0;
        for k in 0..6000 {
            open.update(&s, 0.01).expect("ok");
            let o = f.update(&s, 0.01).expect("ok");
            if k > 4500 {
                max_err_late = max_err_late.max(tilt_error(&o.orientation, &truth));
            }
        }
        let open_err = tilt_error(&open.orientation(), &truth);
        assert!(
            (open_err - bias.norm() * 60.0).abs() < 0.05,
            "open-loop drift {open_err}"
        );
        assert!(
            (f.gyro_bias() - bias).norm() < 1e-3,
            "bias {:?}",
            f.gyro_bias()
        );
        // k_P = 1, k_I = 0.1: slow pole at ≈ −0.11 1/s, so allow 45 s to settle.
        assert!(max_err_late < 5e-4, "tilt error {max_err_late}");
    }

    #[test]
    fn stationary_learning_and_magnetometer_learn_all_three_bias_axes() {
        let bias = Vector3::new(0.01, -0.02, 0.03);
        let truth = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.7);
        for (name, cfg) in [
            (
                "stationary",
                ImuConfig {
                    stationary_gyro_rad_s: Some(0.1),
                    ki: 0.0,
                    ..Default::default()
                },
            ),
            (
                "magnetometer",
                ImuConfig {
                    use_magnetometer: true,
                    ki: 0.1,
                    ..Default::default()
                },
            ),
        ] {
            let mut f = ImuFilter::new(cfg).expect("cfg");
            let mut s = at_rest(&truth, Some(field()));
            s.gyro_rad_s = bias; // no mounting rotation: sensor frame = link frame
            let mut o = f.update(&s, 0.01).expect("ok");
            for _ in 0..6000 {
                o = f.update(&s, 0.01).expect("ok");
            }
            assert!(
                (o.gyro_bias_rad_s - bias).norm() < 1e-3,
                "{name}: bias {:?}",
                o.gyro_bias_rad_s
            );
            assert!(tilt_error(&o.orientation, &truth) < 2e-3, "{name}");
            if name == "magnetometer" {
                assert!(o.mag_used);
                assert!((yaw_of(&o.orientation) - 0.7).abs() < 2e-3, "{name}: yaw");
            } else {
                assert!(o.stationary);
            }
        }
    }

    #[test]
    fn accelerometer_ignored_under_strong_linear_acceleration() {
        let truth = UnitQuaternion::from_euler_angles(0.2, 0.1, 0.0);
        let mut f = ImuFilter::new(ImuConfig::default()).expect("cfg");
        f.set_orientation(truth);
        let mut s = at_rest(&truth, None);
        s.accel_m_s2 += Vector3::new(6.0, 0.0, 0.0); // link accelerating sideways: | |a| − g | ≈ 1.9
        for _ in 0..500 {
            let o = f.update(&s, 0.01).expect("ok");
            assert!(!o.accel_used);
        }
        // The gyro (zero) kept the orientation; a filter that trusted the accelerometer would
        // have tilted by ~atan(6/9.8) ≈ 0.55 rad.
        assert!(tilt_error(&f.orientation(), &truth) < 1e-12);
        // Back at rest it is used again.
        assert!(
            f.update(&at_rest(&truth, None), 0.01)
                .expect("ok")
                .accel_used
        );
        // Optional gyro gate: fast rotation also blocks the accelerometer.
        let mut f = ImuFilter::new(ImuConfig {
            accel_gate_gyro_rad_s: Some(0.5),
            ..Default::default()
        })
        .expect("cfg");
        f.set_orientation(truth);
        let mut s = at_rest(&truth, None);
        s.gyro_rad_s = Vector3::new(0.0, 0.0, 2.0);
        assert!(!f.update(&s, 0.01).expect("ok").accel_used);
    }

    #[test]
    fn heading_from_magnetometer_converges() {
        let truth = UnitQuaternion::from_euler_angles(0.25, -0.15, -2.0);
        // k_I = k_P²/4 makes the correction loop critically damped.
        let mut f = ImuFilter::new(ImuConfig {
            use_magnetometer: true,
            kp: 1.0,
            ki: 0.25,
            ..Default::default()
        })
        .expect("cfg");
        f.set_orientation(UnitQuaternion::from_euler_angles(0.25, -0.15, 0.5)); // 2.5 rad off in heading
        let mut o = f.update(&at_rest(&truth, Some(field())), 0.01).expect("ok");
        for _ in 0..4000 {
            o = f.update(&at_rest(&truth, Some(field())), 0.01).expect("ok");
        }
        assert!(o.mag_used);
        assert!(
            o.orientation.angle_to(&truth) < 1e-3,
            "error {}",
            o.orientation.angle_to(&truth)
        );
        // Without the magnetometer the heading stays where it was (unobservable from gravity).
        let mut f = ImuFilter::new(ImuConfig::default()).expect("cfg");
        f.set_orientation(UnitQuaternion::from_euler_angles(0.25, -0.15, 0.5));
        for _ in 0..2000 {
            f.update(&at_rest(&truth, Some(field())), 0.01).expect("ok");
        }
        assert!((yaw_of(&f.orientation()) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn mounting_rotation_applies_to_all_sensors() {
        // The sensor is mounted rotated 90° about x and 30° about z relative to the link.
        let mount = UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.5);
        let truth = UnitQuaternion::from_euler_angles(-0.3, 0.4, 1.2);
        let cfg = ImuConfig {
            mounting_rpy_rad: [std::f64::consts::FRAC_PI_2, 0.0, 0.5],
            use_magnetometer: true,
            ..Default::default()
        };
        let mut f = ImuFilter::new(cfg).expect("cfg");
        let link = at_rest(&truth, Some(field()));
        let sensor = ImuReading {
            gyro_rad_s: Vector3::zeros(),
            accel_m_s2: mount.inverse() * link.accel_m_s2,
            mag: link.mag.map(|m| mount.inverse() * m),
        };
        let o = f.update(&sensor, 0.01).expect("ok");
        assert_eq!(o.event, ImuEvent::Initialised);
        assert!(o.orientation.angle_to(&truth) < 1e-9);
        // A link-frame rate of 0.1 rad/s about z, as the rotated sensor reports it, integrates
        // about the link's z axis.
        let mut s2 = sensor;
        s2.gyro_rad_s = mount.inverse() * Vector3::new(0.0, 0.0, 0.1);
        let mut f2 = ImuFilter::new(ImuConfig {
            kp: 0.0,
            ki: 0.0,
            ..f.cfg.clone()
        })
        .expect("cfg");
        f2.set_orientation(truth);
        for _ in 0..100 {
            f2.update(&s2, 0.01).expect("ok");
        }
        let expect = truth * UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.1));
        assert!(f2.orientation().angle_to(&expect) < 1e-9);
    }

    #[test]
    fn tracks_a_rotating_link() {
        // Link spins about world z at 1 rad/s while tilted; gyro and accelerometer consistent.
        let tilt = UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0);
        let w_world = Vector3::new(0.0, 0.0, 1.0);
        let mut f = ImuFilter::new(ImuConfig::default()).expect("cfg");
        let mut truth = tilt;
        f.set_orientation(truth);
        for _ in 0..1000 {
            let dt = 0.005;
            let w_link = truth.inverse() * w_world;
            truth = UnitQuaternion::from_scaled_axis(w_world * dt) * truth;
            let s = ImuReading {
                gyro_rad_s: w_link,
                accel_m_s2: truth.inverse() * Vector3::new(0.0, 0.0, G),
                mag: None,
            };
            f.update(&s, dt).expect("ok");
        }
        assert!(
            f.orientation().angle_to(&truth) < 0.01,
            "{}",
            f.orientation().angle_to(&truth)
        );
    }

    #[test]
    fn gap_invalidates_then_gravity_reinitialises() {
        let truth = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let mut f = ImuFilter::new(ImuConfig::default()).expect("cfg");
        f.set_orientation(truth);
        let o = f.update(&at_rest(&truth, None), 5.0).expect("ok");
        assert!(!o.valid && o.event == ImuEvent::Gap);
        let o = f.update(&at_rest(&truth, None), 0.01).expect("ok");
        assert!(o.valid && o.event == ImuEvent::Initialised);
        assert!(
            o.orientation.angle_to(&truth) < 1e-9,
            "heading kept, tilt from gravity"
        );
    }

    #[test]
    fn non_finite_input_is_an_error_and_changes_nothing() {
        let mut f = ImuFilter::new(ImuConfig::default()).expect("cfg");
        let truth = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        f.update(&at_rest(&truth, None), 0.01).expect("ok");
        let before = f.orientation();
        let mut s = at_rest(&truth, None);
        s.gyro_rad_s.x = f64::NAN;
        assert_eq!(
            f.update(&s, 0.01),
            Err(ImuError::NonFinite {
                field: "gyro_rad_s"
            })
        );
        let mut s = at_rest(&truth, None);
        s.accel_m_s2.z = f64::INFINITY;
        assert_eq!(
            f.update(&s, 0.01),
            Err(ImuError::NonFinite {
                field: "accel_m_s2"
            })
        );
        let mut s = at_rest(&truth, None);
        s.mag = Some(Vector3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(
            f.update(&s, 0.01),
            Err(ImuError::NonFinite { field: "mag" })
        );
        assert!(matches!(
            f.update(&at_rest(&truth, None), f64::NAN),
            Err(ImuError::InvalidDt { .. })
        ));
        let mut s = at_rest(&truth, None);
        s.gyro_rad_s.x = 1e300;
        assert!(f.update(&s, 0.01).is_err());
        assert_eq!(f.orientation(), before);
    }

    #[test]
    fn config_validation_names_fields_and_toml_parses() {
        let bad = |c: ImuConfig| c.validate().err().map(|e| e.field);
        assert_eq!(
            bad(ImuConfig {
                kp: -1.0,
                ..Default::default()
            }),
            Some("kp")
        );
        assert_eq!(
            bad(ImuConfig {
                gravity_m_s2: 0.0,
                ..Default::default()
            }),
            Some("gravity_m_s2")
        );
        assert_eq!(
            bad(ImuConfig {
                accel_gate_m_s2: f64::NAN,
                ..Default::default()
            }),
            Some("accel_gate_m_s2")
        );
        assert_eq!(
            bad(ImuConfig {
                mounting_rpy_rad: [0.0, f64::INFINITY, 0.0],
                ..Default::default()
            }),
            Some("mounting_rpy_rad")
        );
        assert_eq!(
            bad(ImuConfig {
                max_dt_s: 0.0,
                ..Default::default()
            }),
            Some("max_dt_s")
        );
        assert_eq!(
            bad(ImuConfig {
                stationary_gyro_rad_s: Some(-0.1),
                ..Default::default()
            }),
            Some("stationary_gyro_rad_s")
        );
        let c: ImuConfig = toml::from_str(
            "kp = 2.0\nuse_magnetometer = true\nmounting_rpy_rad = [0.0, 0.0, 1.5707963]\n",
        )
        .expect("parses");
        assert!(c.validate().is_ok() && c.use_magnetometer);
        assert!(toml::from_str::<ImuConfig>("kpp = 2.0\n").is_err());
    }

    proptest! {
        // 64 cases of up to 400 updates each: ~13 000 random updates (2.7 s at 256 in debug).
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// The quaternion stays unit-norm over many random updates, and nothing panics.
        #[test]
        fn quaternion_stays_unit(
            samples in prop::collection::vec(
                (prop::array::uniform3(-20.0f64..20.0), prop::array::uniform3(-30.0f64..30.0),
                 prop::option::of(prop::array::uniform3(-1.0f64..1.0)), 1e-4f64..0.05),
                1..400),
            use_mag in any::<bool>(),
        ) {
            let mut f = ImuFilter::new(ImuConfig {
                use_magnetometer: use_mag, ki: 0.2, kp: 5.0,
                stationary_gyro_rad_s: Some(0.5), ..Default::default()
            }).expect("cfg");
            for (g, a, m, dt) in samples {
                let s = ImuReading { gyro_rad_s: Vector3::from(g), accel_m_s2: Vector3::from(a), mag: m.map(Vector3::from) };
                let o = f.update(&s, dt).expect("finite input");
                prop_assert!((o.orientation.into_inner().norm() - 1.0).abs() < 1e-12);
                prop_assert!(o.gyro_bias_rad_s.iter().all(|b| b.abs() <= 0.2));
            }
        }

    }

    proptest! {
        /// Extreme but valid gains and intervals: no panic, unit norm, finite bias.
        #[test]
        fn extreme_gains_never_panic(
            kp in 0.0f64..1e308, ki in 0.0f64..1e308, max_dt in 1e-300f64..1e308,
            samples in prop::collection::vec(
                (prop::array::uniform3(-1e6f64..1e6), prop::array::uniform3(-1e6f64..1e6), 1e-300f64..1e300),
                1..50),
        ) {
            let mut f = ImuFilter::new(ImuConfig {
                kp, ki, max_dt_s: max_dt, stationary_gyro_rad_s: Some(1e300), ..Default::default()
            }).expect("cfg");
            for (g, a, dt) in samples {
                let s = ImuReading { gyro_rad_s: Vector3::from(g), accel_m_s2: Vector3::from(a), mag: None };
                if let Ok(o) = f.update(&s, dt) {
                    prop_assert!((o.orientation.into_inner().norm() - 1.0).abs() < 1e-12);
                    prop_assert!(o.gyro_bias_rad_s.iter().all(|b| b.is_finite()));
                }
            }
        }

        /// Arbitrary (including non-finite) input never panics.
        #[test]
        fn never_panics(vals in prop::collection::vec(any::<f64>(), 10)) {
            let mut f = ImuFilter::new(ImuConfig { use_magnetometer: true, ..Default::default() }).expect("cfg");
            let s = ImuReading {
                gyro_rad_s: Vector3::new(vals[0], vals[1], vals[2]),
                accel_m_s2: Vector3::new(vals[3], vals[4], vals[5]),
                mag: Some(Vector3::new(vals[6], vals[7], vals[8])),
            };
            if let Ok(o) = f.update(&s, vals[9]) {
                prop_assert!((o.orientation.into_inner().norm() - 1.0).abs() < 1e-12);
            }
        }
    }
}
