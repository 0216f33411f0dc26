//! The device layer: DBC messages ↔ typed samples and commands, freshness, E2E checks,
//! multi-frame assembly.
//!
//! - [`e2e`]: CRC-8 SAE J1850 with a data ID, shared by receiver and simulated sender.

pub mod e2e;
