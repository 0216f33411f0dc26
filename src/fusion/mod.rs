//! Sensor fusion (pure): joint state from encoders, orientation from an IMU, wrenches, external torque.

pub mod encoder;
pub mod imu;
pub mod wrench;
