//! The single integration-test binary (one link, fast CI). One module per area.

mod candump;
mod dbc;
mod decode_cli;
mod devices;
mod model;
mod record;
mod vcan;
