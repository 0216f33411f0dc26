//! cangate: a drive and sensor gateway for robot arms over CAN.
//!
//! # Layout
//!
//! - [`can`]: the `Frame` type, bus errors, the async `CanBus` trait with its SocketCAN and
//!   in-process virtual backends, and the candump log format.
//! - [`dbc`]: DBC files (parsed by can-dbc) compiled into an allocation-free codec; decoded
//!   signals as JSON.
//! - [`devices`]: DBC messages ↔ typed samples and commands; freshness; E2E; multi-frame assembly.
//! - [`sim`]: the simulated robot: dynamics, emulated drives and sensors, fault injection.
//! - [`model`]: the `RobotModel` trait, the book's two-link arm, serial chains from URDF.
//! - [`fusion`]: joint state from encoders, orientation from an IMU, wrenches, external torque.
//! - [`control`]: trajectories (book ch. 9) and joint-, task-space and force controllers (ch. 10).
//! - [`safety`]: the safety supervisor: stop categories, limits, SSM and PFL (ch. 11-12), latch.
//! - [`record`]: MCAP recording, reading candump and MCAP logs, replay on absolute deadlines,
//!   resim (a gateway recording re-run and compared bit for bit).
//! - [`runtime`]: the gateway: its steppable core (frames in, ticks, frames out), the control
//!   thread on absolute deadlines, rx tasks, the simulated robot's thread, metrics, summary,
//!   and the journal that records its inputs and outputs.
//! - [`cmd`]: one file per command-line subcommand; the thin shells over the pure cores.
//! - [`config`]: the TOML config (serde, unknown keys refused), validation, checks against the DBC.
//! - [`cli`]: the clap definitions.
//! - [`joints`]: `MAX_JOINTS` and `JointCommand`, the joint vocabulary every layer shares.
//! - [`clock`]: the injected `Clock` (system wall clock, or manual for tests and resim).
//! - [`exit`]: exit codes shared by the binary and the tests.

pub mod can;
pub mod cli;
pub mod clock;
pub mod cmd;
pub mod config;
pub mod control;
pub mod dbc;
pub mod devices;
pub mod exit;
pub mod fusion;
pub mod joints;
pub mod model;
pub mod record;
pub mod runtime;
pub mod safety;
pub mod sim;
