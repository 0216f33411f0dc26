//! The runtime: the wiring of tasks and the control thread.
//!
//! - [`periodic`]: the fixed-rate loop on absolute deadlines (sleep, then spin).
//! - [`gateway`]: the steppable core: frames in, ticks, frames out (device layer, fusion,
//!   controller, safety supervisor, start-up and stop sequences).
//! - [`run`]: the gateway on real threads, buses and clock; the run summary.
//! - [`lockstep`]: the gateway and the simulated robot on one simulated clock, no threads.
//! - [`journal`]: the gateway's inputs, outputs, state and safety events into a recording.
//! - [`histogram`]: allocation-free latency histograms for jitter and compute time.

pub mod gateway;
pub mod histogram;
pub mod journal;
pub mod lockstep;
pub mod periodic;
pub mod run;
