//! `cangate check [--config F]`: validate the config and its DBC files together, and print
//! the worst-case bus load per bus. Exit 0 with a summary, or 2 with every problem found.

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::config::check::{MAX_BUS_LOAD, check};
use crate::config::{Config, ControllerSpec, Loaded};
use crate::control::margin::{GatewayLaw, JointLoop, Margin};
use crate::exit;

/// The host stall the margins allow for on top of the loop's own delay, s.
pub const STALL_S: f64 = 0.003;
/// The phase margin a shipped loop keeps, degrees.
pub const MIN_PHASE_MARGIN_DEG: f64 = 45.0;
/// The drive's own cycle, s: the simulated robot's physics step (real drives close their
/// loops faster).
const DRIVE_CYCLE_S: f64 = 1.0 / 4000.0;

/// One joint's loop margins, over the inertia it sees across its workspace.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMargins {
    pub joint: String,
    /// The smallest and the largest inertia seen, kg·m².
    pub inertia: [f64; 2],
    /// The phase margin at each.
    pub margins: [Option<Margin>; 2],
    /// The delay assumed: 1.5 periods plus [`STALL_S`], s.
    pub delay_s: f64,
}

impl JointMargins {
    /// The worse of the two margins, degrees (`None`: no loop).
    pub fn worst_deg(&self) -> Option<f64> {
        self.margins
            .iter()
            .flatten()
            .map(|m| m.phase_margin_deg)
            .reduce(f64::min)
    }
}

/// The linearised margins of every joint's loop (docs/ARCHITECTURE.md, "Control loop
/// margins"). The inertia range is sampled over the joints' soft limits: the smallest is
/// 1/(B⁻¹)ᵢᵢ (the other joints free), the largest Bᵢᵢ (the others held).
pub fn loop_margins(loaded: &Loaded, cfg: &Config) -> anyhow::Result<Vec<JointMargins>> {
    let model = loaded.file.model.build(loaded.base_dir())?;
    let n = cfg.dof();
    let joints = &loaded.file.joints;
    let mut lo = vec![f64::INFINITY; n];
    let mut hi = vec![0.0f64; n];
    let mut b = nalgebra::DMatrix::zeros(n, n);
    let mut rng = crate::sim::rng::SplitMix64::new(1);
    for k in 0..512 {
        // The middle of the limits first, then poses drawn across them.
        let q: Vec<f64> = joints
            .iter()
            .map(|j| {
                let [a, z] = j.limits.soft_position_rad;
                let u = if k == 0 { 0.5 } else { rng.uniform() };
                a + (z - a) * u
            })
            .collect();
        model.mass_matrix(&q, &mut b)?;
        let Some(inv) = b.clone().try_inverse() else {
            continue;
        };
        for i in 0..n {
            lo[i] = lo[i].min(1.0 / inv[(i, i)]);
            hi[i] = hi[i].max(b[(i, i)]);
        }
    }
    let delay_s = 1.5 / cfg.control_rate_hz + STALL_S;
    let gain = |v: &[f64], i: usize| v.get(i).copied().unwrap_or(0.0);
    let mut out = Vec::with_capacity(n);
    for (i, j) in joints.iter().enumerate() {
        let law = match &cfg.controller {
            ControllerSpec::Pd {
                kp_nm_rad,
                kd_nm_s_rad,
                ..
            }
            | ControllerSpec::PdGravity {
                kp_nm_rad,
                kd_nm_s_rad,
                ..
            } => GatewayLaw::Torque {
                kp: gain(kp_nm_rad, i),
                kd: gain(kd_nm_s_rad, i),
            },
            ControllerSpec::InverseDynamics {
                kp_1_s2, kd_1_s, ..
            } => GatewayLaw::Acceleration {
                kp: gain(kp_1_s2, i),
                kd: gain(kd_1_s, i),
            },
            // The task-space loop is the same acceleration law on each task axis (book
            // 10.38): every joint's margin is judged with the stiffest axis.
            ControllerSpec::TaskSpace {
                kp_1_s2, kd_1_s, ..
            }
            | ControllerSpec::Admittance {
                kp_1_s2, kd_1_s, ..
            } => {
                let k = (0..6).fold(0, |b, k| if kp_1_s2[k] > kp_1_s2[b] { k } else { b });
                GatewayLaw::Acceleration {
                    kp: kp_1_s2[k],
                    kd: kd_1_s[k],
                }
            }
        };
        let l = JointLoop {
            law,
            drive_kp: gain(&cfg.drive_gains.kp_nm_rad, i),
            drive_kd: gain(&cfg.drive_gains.kd_nm_s_rad, i),
            delay_s,
            drive_delay_s: DRIVE_CYCLE_S,
            // A profile drive's feedback gives the velocity itself: no observer lag.
            observer_hz: j
                .encoder
                .as_ref()
                .map_or(1e6, |e| e.sensor.velocity_bandwidth_hz),
        };
        let inertia = [lo[i], hi[i]];
        out.push(JointMargins {
            joint: j.name.clone(),
            inertia,
            margins: inertia.map(|m| l.margin(m)),
            delay_s,
        });
    }
    Ok(out)
}

/// `x` with three significant digits.
fn sig3(x: f64) -> String {
    let digits = if x > 0.0 && x.is_finite() {
        (2 - x.log10().floor() as i32).clamp(0, 12) as usize
    } else {
        0
    };
    format!("{x:.digits$}")
}

/// The margins as `check` prints them; the joints below [`MIN_PHASE_MARGIN_DEG`] as warnings.
fn print_margins(loaded: &Loaded, cfg: &Config, out: &mut String) {
    let margins = match loop_margins(loaded, cfg) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("warning: control loop margins not computed: {e}");
            return;
        }
    };
    let Some(first) = margins.first() else { return };
    let _ = writeln!(
        out,
        "control loop margins (delay {:.1} ms: 1.5 periods + a {:.0} ms host stall):",
        first.delay_s * 1e3,
        STALL_S * 1e3
    );
    let show = |m: &Option<Margin>| match m {
        Some(m) => format!(
            "{:.0}° at {:.0} rad/s",
            m.phase_margin_deg, m.crossover_rad_s
        ),
        None => "no loop".to_string(),
    };
    for m in &margins {
        let _ = writeln!(
            out,
            "  {:<12} inertia {}–{} kg·m²: phase margin {} / {}",
            m.joint,
            sig3(m.inertia[0]),
            sig3(m.inertia[1]),
            show(&m.margins[0]),
            show(&m.margins[1])
        );
        if let Some(w) = m.worst_deg()
            && w < MIN_PHASE_MARGIN_DEG
        {
            eprintln!(
                "warning: joint {}: phase margin {w:.0}° < {MIN_PHASE_MARGIN_DEG:.0}° with {:.1} ms of \
                 delay; the loop may oscillate on a loaded host (lower the gains, use \
                 inverse_dynamics, or close the fast loop in the drive)",
                m.joint,
                m.delay_s * 1e3
            );
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// The config file (default: the built-in `config/gateway.toml`; `cangate config print`).
    #[arg(long, default_value = crate::files::embedded::DEFAULT_CONFIG)]
    pub config: PathBuf,
}

pub fn run(args: &CheckArgs) -> anyhow::Result<u8> {
    let mut out = String::new();
    let loaded = match crate::config::load(&args.config) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(exit::USAGE);
        }
    };
    let report = check(&loaded);
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let cfg = &loaded.file;
    for l in &report.loads {
        let rate = match l.data_bitrate {
            Some(d) => format!("{} / {} bit/s FD", l.bitrate, d),
            None if l.fd => format!("{} bit/s FD", l.bitrate),
            None => format!("{} bit/s", l.bitrate),
        };
        let _ = writeln!(
            out,
            "bus {}: worst-case load {:.1} % of {rate} ({:.0} frames/s; budget {:.0} %)",
            l.bus,
            l.load * 100.0,
            l.frames_per_s,
            MAX_BUS_LOAD * 100.0
        );
        for it in l.items.iter().take(6) {
            let _ = writeln!(
                out,
                "  {:<20} {:>7.0}/s  {:>5.1} %",
                it.message,
                it.frames_per_s,
                it.load * 100.0
            );
        }
    }
    if !report.ok() {
        for p in &report.problems {
            eprintln!("error: {p}");
        }
        eprintln!(
            "{}: {} problem(s)",
            args.config.display(),
            report.problems.len()
        );
        super::emit(&out)?;
        return Ok(exit::USAGE);
    }
    if let Some(c) = &report.config {
        print_margins(&loaded, c, &mut out);
    }
    if let Some(l) = (loaded.file.model.build(loaded.base_dir()).ok())
        .and_then(|m| crate::model::locked_summary(m.locked()))
    {
        let _ = writeln!(out, "model: {l}");
    }
    let joints: Vec<&str> = cfg.joints.iter().map(|j| j.name.as_str()).collect();
    let _ = writeln!(
        out,
        "{}: ok: {} joints ({}), {} bus(es), controller {} at {} Hz, {} DBC message(s)",
        args.config.display(),
        joints.len(),
        joints.join(", "),
        cfg.buses.len(),
        report.config.as_ref().map_or("?", |c| c.controller.kind()),
        cfg.gateway.control_rate_hz,
        report.db.as_ref().map_or(0, |d| d.messages().len())
    );
    super::emit(&out)?;
    Ok(exit::OK)
}
