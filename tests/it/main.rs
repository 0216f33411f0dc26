//! The single integration-test binary (one link, fast CI). One module per area.

mod alloc;
mod candump;
mod causes;
mod config_check;
mod damage;
mod dbc;
mod dbc_input;
mod dbc_long_names;
mod decode_cli;
mod devices;
mod exits;
mod fuzz;
mod gateway;
mod layers;
mod margins;
mod memory;
mod model;
mod realtime;
mod record;
mod resim;
mod run_sim;
mod safety;
mod sim;
mod sim_table;
mod vcan;
mod vendor_urdf;
