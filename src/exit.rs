//! Exit codes of the `cangate` binary (docs/ARCHITECTURE.md, "Exit codes").

/// The command did what it was asked.
pub const OK: u8 = 0;
/// A runtime failure (I/O, a bus that went away, a corrupt file met mid-way).
pub const RUNTIME: u8 = 1;
/// Bad usage, config or DBC: nothing was sent to any bus.
pub const USAGE: u8 = 2;
/// The run ended in a protective stop.
pub const PROTECTIVE_STOP: u8 = 3;
/// The run ended in an emergency stop.
pub const EMERGENCY_STOP: u8 = 4;
/// The run was interrupted by a signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT) and stopped in a
/// controlled way; a stop that ended it before the signal keeps its own code (3 or 4).
pub const INTERRUPTED: u8 = 5;
