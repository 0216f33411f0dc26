//! The simulated robot: dynamics, emulated drives and sensors, fault injection.
