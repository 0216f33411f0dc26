//! The single integration-test binary (one link, fast CI). One module per area.

mod candump;
mod dbc;
mod decode_cli;
mod model;
mod record;
mod safety;
