//! Test support, in one place (hidden from the docs): nothing in the product uses it.
//!
//! - [`lockstep`]: the gateway and the simulated robot on one simulated clock, no threads
//!   (the integration tests, resim tests and the gateway benchmark);
//! - [`sensor_encoder`]: typed sensor values → frames with alive counters and CRCs, for tests
//!   that script frames without physics.

pub mod lockstep;
pub mod sensor_encoder;
