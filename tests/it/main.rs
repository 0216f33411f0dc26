//! The single integration-test binary (one link, fast CI). One module per area.

mod candump;
mod record;
mod vcan;
