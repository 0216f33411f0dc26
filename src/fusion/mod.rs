//! Sensor fusion (pure): joint state from encoders, orientation from an IMU, wrenches, external
//! torque.
//!
//! Every type here is a plain struct with no I/O and no clock reads: the sample interval `dt_s`
//! is passed in, nothing allocates per update, and no input panics (non-finite input is a typed
//! error, and the state is left unchanged). Formulas cite the sections and equations of the
//! book, ch. 7 (docs/ARCHITECTURE.md, "The textbook").
//!
//! - [`encoder`]: counts → joint angle and velocity. ×1/×2/×4 quadrature (and an A/B state
//!   decoder), 8/16/32-bit counter unwrap into an `i64`, absolute encoders with Gray decoding,
//!   zero offset, direction, multi-turn, gear ratio θ = θm/kr (§7.2.1, §7.2.3), a validated
//!   serde config, and an α-β tracking observer for velocity (§7.2.5).
//! - [`imu`]: link orientation (unit quaternion) from gyro, accelerometer and optional
//!   magnetometer with a Mahony filter: gyro-bias learning, accelerometer gated on
//!   | |a| − g |, tilt-compensated heading, sensor → link mounting rotation (§7.2.6).
//! - [`wrench`]: 6-axis F/T sensor: 6×6 calibration, tare, tool-weight compensation, the
//!   wrench in sensor, tool and base frames with the lever arm m' = Rm + p × Rf (§7.3.3).
//! - [`external_torque`](mod@external_torque): τ_ext = τ_meas − τ_model, motor current → joint torque
//!   (τ = kr·k_t·i), and a per-joint threshold collision detector with low-pass and debounce
//!   (§7.3.4).
//! - [`momentum`]: τ_ext by a generalized-momentum observer, which needs no accelerations
//!   (used by the gateway's collision detection).

pub mod encoder;
pub mod external_torque;
pub mod imu;
pub mod imu_check;
pub mod momentum;
pub mod wrench;

pub use encoder::{
    EncoderConfig, EncoderConfigError, EncoderError, EncoderState, JointEncoder, QuadratureDecoder,
    VelocityObserver,
};
pub use external_torque::{
    CollisionConfig, CollisionDetector, CollisionStatus, ExternalTorqueError, JointMask,
    external_torque, motor_current_to_joint_torque,
};
pub use imu::{ImuConfig, ImuError, ImuFilter, ImuOutput, ImuReading};
pub use wrench::{FtConfig, FtSensor, Wrench, WrenchError, WrenchReading};
