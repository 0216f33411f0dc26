//! cangate: a drive and sensor gateway for robot arms over CAN.
//!
//! # Layout
//!
//! `docs/ARCHITECTURE.md` describes the layers, the data flow of one frame and one tick, and
//! the rules that hold them apart. From the leaves up (a module imports only those to its
//! left):
//!
//! - leaves: [`joints`] (`MAX_JOINTS`, `JointCommand`), [`can`] (frames, bus errors, SocketCAN and the in-process virtual bus, candump),
//!   [`dbc`] (DBC files compiled into an allocation-free codec), [`model`] (the `RobotModel`
//!   trait, the book's two-link arm, serial chains from URDF), [`clock`], [`exit`], [`files`]
//!   (bounded reads, outputs that never destroy an input);
//! - domain: [`control`] (trajectories, book ch. 9, and controllers, ch. 10), [`fusion`]
//!   (joint state from encoders; orientation, wrenches and external torque), [`safety`] (the
//!   supervisor: stop categories, limits, SSM and PFL, ch. 11-12), [`devices`] (DBC messages ↔
//!   typed samples and commands, freshness, E2E), [`sim`] (the simulated robot), [`record`]
//!   (MCAP recording, candump and MCAP readers, replay of raw frames);
//! - [`config`]: the TOML config (serde, unknown keys refused), validation, checks against the
//!   DBC;
//! - [`gateway`]: the pure core: one [`gateway::Input`] in, an [`gateway::Outbox`] out;
//! - [`engine`]: the one loop that drives it (live, resim), ports, the journal;
//! - [`report`]: `cangate report`'s figures, HTML page and JSON twin, and ISO 9283 (ch. 15);
//! - [`app`]: the command layer and composition root (one file per subcommand, the clap
//!   definitions, the run summary); `harness` (hidden): test support (lockstep).

pub mod app;
pub mod can;
pub mod clock;
pub mod config;
pub mod control;
pub mod dbc;
pub mod devices;
pub mod engine;
pub mod exit;
pub mod files;
pub mod fusion;
pub mod gateway;
#[doc(hidden)]
pub mod harness;
pub mod joints;
pub mod model;
pub mod record;
pub mod report;
pub mod safety;
pub mod sim;
