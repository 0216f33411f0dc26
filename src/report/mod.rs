//! The run report (`cangate report`): figures and a summary from a gateway recording, as one
//! self-contained HTML page with inline SVG ([`html`]) and a JSON twin with every number
//! ([`Report`], serialized). ISO 9283 figures (book ch. 15) are in [`iso9283`] (the formulas)
//! and [`iso_run`] (the attained poses and paths taken from a recording).
//!
//! Deterministic: nothing depends on the clock or on randomness, maps are ordered, and floats
//! are written by `serde_json` (shortest round-trip form) in the JSON and with fixed decimals
//! in the HTML, so the same recording gives the same bytes.
//!
//! Times in the report are seconds from the first `/gateway/joint_state` message.

pub mod data;
pub mod html;
pub mod iso9283;
pub mod iso_run;
pub mod plots;
mod series;

use std::collections::BTreeMap;

use serde::Serialize;

pub use data::RunData;
pub use series::{LOAD_WINDOW_NS, bus_load, decimate, histogram_bins, latched_intervals};

/// The bit rates of a bus (from the recording's config), for its load.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Bitrates {
    pub nominal: u32,
    pub data: u32,
}

/// One stop in the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stop {
    pub t_s: f64,
    pub class: String,
    pub cause: String,
    pub category: u8,
    pub latency_us: f64,
}

/// Frames of one bus.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusSummary {
    pub rx: u64,
    pub tx: u64,
    pub dropped: u64,
    pub errors: u64,
    /// Mean load over the recording, % (worst-case bit stuffing); `None` without bit rates.
    pub load_mean_pct: Option<f64>,
    pub load_max_pct: Option<f64>,
    /// The load per window: (window start s, %), or frames per second without bit rates.
    pub load_window_s: f64,
    pub load: Vec<[f64; 2]>,
    /// Whether `load` is in % (true) or frames/s (false, the bit rate being unknown).
    pub load_is_pct: bool,
}

/// A histogram as drawn: (bin lower edge µs, bin width µs, count).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Hist {
    pub bin_us: f64,
    pub bins: Vec<[f64; 2]>,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub samples: u64,
}

/// The report's numbers (the JSON twin).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The recording's name as given.
    pub recording: String,
    /// Metadata the recording carries (the "cangate" record).
    pub metadata: BTreeMap<String, String>,
    pub joints: Vec<String>,
    pub duration_s: f64,
    pub ticks: u64,
    /// Max |reference − position| per joint while running (the summary's tracking max), rad.
    pub tracking_max_rad: Vec<f64>,
    pub tracking_rms_rad: Vec<f64>,
    pub stops: Vec<Stop>,
    /// Intervals where the supervisor was not running (stopping, stopped, holding, reset
    /// pending): (start s, end s, state at the start).
    pub latched: Vec<(f64, f64, String)>,
    pub lateness: Option<Hist>,
    pub compute: Option<Hist>,
    pub overruns: Option<u64>,
    pub buses: BTreeMap<String, BusSummary>,
    /// Frames the gateway's queue had no room for, plus messages the recorder dropped.
    pub drops: u64,
    /// The ISO 9283 figures (`--iso9283`).
    pub iso9283: Option<iso_run::IsoReport>,
    /// What the report could not show, and why.
    pub missing: Vec<String>,
    /// Damage found in the file (the first 100) and the count.
    pub damage: Vec<String>,
    pub damage_count: u64,
    /// Per joint, the reference and the measured position over time as the HTML plots them:
    /// `[t s, rad]` pairs, decimated to about 1600 points each (each bucket's lowest
    /// and highest value kept).
    pub curves: Vec<JointCurves>,
}

/// One joint's position curves (the report's JSON twin).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointCurves {
    pub joint: String,
    pub reference: Vec<(f64, f64)>,
    pub position: Vec<(f64, f64)>,
}

/// Per-joint max and RMS of the tracking error over the ticks the gateway followed the
/// trajectory on, as the run's summary counts them: the ticks in the `running` phase but the
/// first of each stretch (the tick that enters the phase does not track yet).
fn tracking(d: &RunData, n: usize) -> (Vec<f64>, Vec<f64>) {
    let running: std::collections::BTreeSet<u64> = d
        .commands
        .windows(2)
        .filter(|w| w[0].phase == "running" && w[1].phase == "running")
        .map(|w| w[1].t_ns)
        .collect();
    let mut max = vec![0.0f64; n];
    let mut sq = vec![0.0f64; n];
    let mut k = 0u64;
    for s in d.states.iter().filter(|s| running.contains(&s.t_ns)) {
        k += 1;
        for (j, e) in s.error.iter().take(n).enumerate() {
            if e.is_finite() {
                max[j] = max[j].max(e.abs());
                sq[j] += e * e;
            }
        }
    }
    let rms = sq
        .iter()
        .map(|s| if k == 0 { 0.0 } else { (s / k as f64).sqrt() })
        .collect();
    (max, rms)
}

fn hist(buckets: &[[u64; 2]], q: Option<data::Quantiles>) -> Option<Hist> {
    let q = q?;
    let (bin_us, bins) = histogram_bins(buckets, 60);
    Some(Hist {
        bin_us,
        bins,
        p50_us: q.p50,
        p99_us: q.p99,
        max_us: q.max,
        samples: buckets.iter().map(|b| b[1]).sum(),
    })
}

/// The "cangate" metadata record and the recorder's dropped count.
fn metadata(d: &RunData) -> (BTreeMap<String, String>, u64) {
    let mut meta = BTreeMap::new();
    let mut dropped = 0;
    for (name, kv) in &d.metadata {
        if name == "cangate" {
            meta.extend(kv.iter().map(|(k, v)| (k.clone(), v.clone())));
        }
        if let Some(n) = kv.get("dropped").and_then(|v| v.parse::<u64>().ok()) {
            dropped += n;
        }
    }
    (meta, dropped)
}

/// The report of `d` (`name` as the recording is named), with each bus's bit rates when the
/// recording's config gave them.
pub fn build(name: &str, d: &RunData, bitrates: &BTreeMap<String, Bitrates>) -> Report {
    let joints: Vec<String> = d.states.first().map(|s| s.name.clone()).unwrap_or_default();
    let n = joints.len();
    let (t0, t1) = d.span_ns().unwrap_or((0, 0));
    let rel = |t: u64| t.saturating_sub(t0) as f64 / 1e9;
    let (tracking_max_rad, tracking_rms_rad) = tracking(d, n);
    let mut missing = Vec::new();
    if !d.has_gateway() {
        missing.push(
            "no gateway channels (/gateway/joint_state, /gateway/command): a recording of raw \
             buses (`cangate record`) has no joint, tracking, torque or stop figures"
                .to_string(),
        );
    }
    let timing = d.timing.as_ref();
    if timing.is_none() && d.has_gateway() {
        missing.push(
            "no /gateway/timing: lateness and compute time are written by a live run only \
             (not by resim)"
                .into(),
        );
    }
    let (meta, rec_dropped) = metadata(d);
    let mut buses = BTreeMap::new();
    for (bus, f) in &d.buses {
        buses.insert(bus.clone(), bus_load(f, bitrates.get(bus), t0, t1));
        if !bitrates.contains_key(bus) {
            missing.push(format!(
                "bus {bus}: no bit rate (the recording carries no config naming it): load \
                 shown as frames per second"
            ));
        }
    }
    let drops = d.buses.values().map(|b| b.dropped).sum::<u64>() + rec_dropped;
    Report {
        recording: name.to_string(),
        metadata: meta,
        joints: joints.clone(),
        duration_s: rel(t1),
        ticks: d.states.len() as u64,
        tracking_max_rad,
        tracking_rms_rad,
        stops: d
            .events
            .iter()
            .map(|e| Stop {
                t_s: rel(e.t_ns),
                class: e.class.clone(),
                cause: e.cause.clone(),
                category: e.category,
                latency_us: e.latency_us,
            })
            .collect(),
        latched: latched_intervals(&d.commands, t0, t1),
        lateness: timing.and_then(|t| hist(&t.lateness_hist_us, t.lateness_us)),
        compute: timing.and_then(|t| hist(&t.compute_hist_us, t.compute_us)),
        overruns: timing.map(|t| t.overruns),
        buses,
        drops,
        iso9283: None,
        missing,
        damage: d.damage.iter().map(|(l, w)| format!("{l}: {w}")).collect(),
        damage_count: d.damage_count,
        curves: joints
            .iter()
            .enumerate()
            .map(|(j, name)| JointCurves {
                joint: name.clone(),
                reference: series::joint_series(d, t0, j, |s| &s.reference),
                position: series::joint_series(d, t0, j, |s| &s.position),
            })
            .collect(),
    }
}

impl Report {
    /// The JSON twin (pretty, with a final newline).
    pub fn to_json(&self) -> String {
        // Plain data (strings, numbers, maps with string keys): serialization does not fail;
        // a non-finite float is written as null.
        let mut s =
            serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"));
        s.push('\n');
        s
    }
}
