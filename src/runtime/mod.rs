//! The runtime: the wiring of tasks and the control thread.
//!
//! - [`periodic`]: the fixed-rate loop on absolute deadlines (sleep, then spin).
//! - [`histogram`]: allocation-free latency histograms for jitter and compute time.

pub mod histogram;
pub mod periodic;
