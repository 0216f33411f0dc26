//! Encoder configuration (TOML) and its validation into [`EncoderParams`] (book §7.2.1, §7.2.3).

use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

// ---------------------------------------------------------------------------------------------
// Configuration
// ---------------------------------------------------------------------------------------------

/// What kind of encoder produces the raw value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderKind {
    /// Incremental (quadrature) encoder read through a wrapping hardware counter (§7.2.3.2).
    Incremental,
    /// Absolute encoder giving an N-bit code per revolution (§7.2.3.1).
    Absolute,
}

/// Edges counted per line of an incremental encoder (§7.2.3.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decoding {
    /// Rising edges of A only: n_c counts per revolution.
    X1,
    /// Both edges of A: 2·n_c.
    X2,
    /// Every edge of A and B: 4·n_c (the book's "four times the nominal resolution").
    X4,
}

impl Decoding {
    /// Counts per line.
    pub const fn multiplier(self) -> u64 {
        match self {
            Decoding::X1 => 1,
            Decoding::X2 => 2,
            Decoding::X4 => 4,
        }
    }
}

/// How an absolute encoder's turns are handled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Turns {
    /// Single turn: the angle comes from the current code alone, wrapped into [−π, π) of the
    /// sensor shaft after the zero offset. Only allowed when |gear_ratio| = 1 (a geared
    /// single-turn sensor is ambiguous modulo 2π/kr, §7.2.1).
    Single,
    /// Turns are counted by unwrapping the code from sample to sample (like a counter), so the
    /// shaft must move less than half a revolution between samples. Starts at turn 0.
    Counted,
}

/// Joint-level sign: whether a positive count means a positive joint angle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CountDirection {
    /// Positive counts → positive joint angle.
    Normal,
    /// Positive counts → negative joint angle.
    Reversed,
}

impl CountDirection {
    /// +1.0 or −1.0.
    pub const fn sign(self) -> f64 {
        match self {
            CountDirection::Normal => 1.0,
            CountDirection::Reversed => -1.0,
        }
    }
}

fn default_bandwidth_hz() -> f64 {
    20.0
}
fn default_max_dt_s() -> f64 {
    0.1
}

/// Encoder configuration as read from the config file (TOML), before validation.
///
/// ```toml
/// kind = "incremental"
/// lines_per_rev = 1000     # n_c
/// decoding = "x4"          # default
/// counter_bits = 16
/// gear_ratio = 100.0       # kr: sensor turns per joint turn; 1.0 on the joint side
/// direction = "normal"
/// zero_offset_counts = 0
/// velocity_bandwidth_hz = 20.0
/// velocity_max_dt_s = 0.1
/// ```
/// An absolute encoder uses `kind = "absolute"`, `bits`, `gray` and `turns` instead of
/// `lines_per_rev`, `decoding` and `counter_bits`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Incremental or absolute.
    pub kind: EncoderKind,
    /// Incremental only: lines (slots) per revolution, n_c > 0.
    #[serde(default)]
    pub lines_per_rev: Option<u32>,
    /// Incremental only: edge decoding, default ×4.
    #[serde(default)]
    pub decoding: Option<Decoding>,
    /// Incremental only: width of the wrapping hardware counter, 8, 16 or 32.
    #[serde(default)]
    pub counter_bits: Option<u8>,
    /// Absolute only: code width N, 1..=32.
    #[serde(default)]
    pub bits: Option<u8>,
    /// Absolute only: the code is Gray coded (default false: plain binary).
    #[serde(default)]
    pub gray: bool,
    /// Absolute only: single turn or counted turns (default counted).
    #[serde(default)]
    pub turns: Option<Turns>,
    /// kr, sensor-shaft revolutions per joint revolution: θ = θm / kr (§7.2.1). 1.0 for a
    /// joint-side sensor. Finite and non-zero; a negative value also reverses the sign.
    pub gear_ratio: f64,
    /// Joint-level sign.
    pub direction: CountDirection,
    /// The raw (unwrapped) count at which the joint angle is zero.
    #[serde(default)]
    pub zero_offset_counts: i64,
    /// Velocity observer bandwidth (natural frequency ω_n = 2π·f), Hz, > 0.
    #[serde(default = "default_bandwidth_hz")]
    pub velocity_bandwidth_hz: f64,
    /// Sample gaps longer than this reinitialise the velocity observer, s, > 0.
    #[serde(default = "default_max_dt_s")]
    pub velocity_max_dt_s: f64,
}

/// A config value that failed validation; names the field.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("encoder config: `{field}`: {reason}")]
pub struct EncoderConfigError {
    /// The offending field, as spelled in the config file.
    pub field: &'static str,
    /// What is wrong with it.
    pub reason: &'static str,
}

fn cfg_err(field: &'static str, reason: &'static str) -> EncoderConfigError {
    EncoderConfigError { field, reason }
}

/// The sensor-specific part of a validated config.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Sensor {
    Incremental { counter_bits: u8 },
    Absolute { bits: u8, gray: bool, turns: Turns },
}

/// A validated encoder configuration (built by [`EncoderConfig::validate`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncoderParams {
    pub(super) sensor: Sensor,
    /// Counts per sensor-shaft revolution.
    counts_per_rev: u64,
    /// Joint radians per count, including gear ratio and direction.
    pub(super) rad_per_count: f64,
    pub(super) zero_offset_counts: i64,
    pub(super) bandwidth_hz: f64,
    pub(super) max_dt_s: f64,
}

impl EncoderConfig {
    /// Checks every field and precomputes the conversion. Errors name the field.
    pub fn validate(&self) -> Result<EncoderParams, EncoderConfigError> {
        if !self.gear_ratio.is_finite() || self.gear_ratio == 0.0 {
            return Err(cfg_err("gear_ratio", "must be finite and non-zero"));
        }
        // Keeps every angle finite: |counts| ≤ 2^63 times at most 2π·10^6 rad per count.
        if !(1e-6..=1e6).contains(&self.gear_ratio.abs()) {
            return Err(cfg_err("gear_ratio", "magnitude must be within 1e-6..=1e6"));
        }
        let (sensor, counts_per_rev) = match self.kind {
            EncoderKind::Incremental => self.validate_incremental()?,
            EncoderKind::Absolute => self.validate_absolute()?,
        };
        if !self.velocity_bandwidth_hz.is_finite() || self.velocity_bandwidth_hz <= 0.0 {
            return Err(cfg_err("velocity_bandwidth_hz", "must be finite and > 0"));
        }
        if !self.velocity_max_dt_s.is_finite() || self.velocity_max_dt_s <= 0.0 {
            return Err(cfg_err("velocity_max_dt_s", "must be finite and > 0"));
        }
        // §7.2.3.2 / §7.2.1: joint resolution = 2π / (counts_per_rev · kr).
        let rad_per_count = self.direction.sign() * TAU / (counts_per_rev as f64 * self.gear_ratio);
        Ok(EncoderParams {
            sensor,
            counts_per_rev,
            rad_per_count,
            zero_offset_counts: self.zero_offset_counts,
            bandwidth_hz: self.velocity_bandwidth_hz,
            max_dt_s: self.velocity_max_dt_s,
        })
    }

    /// The incremental-only fields (§7.2.3.2): the sensor and its counts per revolution.
    fn validate_incremental(&self) -> Result<(Sensor, u64), EncoderConfigError> {
        if self.bits.is_some() {
            return Err(cfg_err("bits", "only for kind = \"absolute\""));
        }
        if self.gray {
            return Err(cfg_err("gray", "only for kind = \"absolute\""));
        }
        if self.turns.is_some() {
            return Err(cfg_err("turns", "only for kind = \"absolute\""));
        }
        let lines = self.lines_per_rev.ok_or(cfg_err(
            "lines_per_rev",
            "required for an incremental encoder",
        ))?;
        if lines == 0 {
            return Err(cfg_err("lines_per_rev", "must be > 0"));
        }
        let counter_bits = self.counter_bits.ok_or(cfg_err(
            "counter_bits",
            "required for an incremental encoder",
        ))?;
        if !matches!(counter_bits, 8 | 16 | 32) {
            return Err(cfg_err("counter_bits", "must be 8, 16 or 32"));
        }
        Ok((
            Sensor::Incremental { counter_bits },
            u64::from(lines) * self.decoding.unwrap_or(Decoding::X4).multiplier(),
        ))
    }

    /// The absolute-only fields (§7.2.3.1): the sensor and its counts per revolution.
    fn validate_absolute(&self) -> Result<(Sensor, u64), EncoderConfigError> {
        if self.lines_per_rev.is_some() {
            return Err(cfg_err("lines_per_rev", "only for kind = \"incremental\""));
        }
        if self.counter_bits.is_some() {
            return Err(cfg_err("counter_bits", "only for kind = \"incremental\""));
        }
        if self.decoding.is_some() {
            return Err(cfg_err("decoding", "only for kind = \"incremental\""));
        }
        let bits = self
            .bits
            .ok_or(cfg_err("bits", "required for an absolute encoder"))?;
        if !(1..=32).contains(&bits) {
            return Err(cfg_err("bits", "must be 1..=32"));
        }
        let turns = self.turns.unwrap_or(Turns::Counted);
        if turns == Turns::Single && self.gear_ratio.abs() != 1.0 {
            return Err(cfg_err(
                "turns",
                "\"single\" needs |gear_ratio| = 1: a geared single-turn sensor is ambiguous modulo 2π/kr",
            ));
        }
        Ok((
            Sensor::Absolute {
                bits,
                gray: self.gray,
                turns,
            },
            1u64 << bits,
        ))
    }
}

impl EncoderParams {
    /// Counts per revolution of the sensor shaft (4·n_c for ×4, 2^N for absolute).
    pub fn counts_per_rev(&self) -> u64 {
        self.counts_per_rev
    }
    /// Joint radians per count (signed: includes direction and the sign of kr).
    pub fn rad_per_count(&self) -> f64 {
        self.rad_per_count
    }
}
