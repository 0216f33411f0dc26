//! `cangate model`: evaluate a robot model (two-link arm from a config, or a URDF chain) at one
//! state and print the tool pose, Jacobian, gravity torques, mass matrix, the rigid-body
//! inverse-dynamics torques and, apart, the joint friction. A thin shell: file reading and
//! printing here, the maths in [`crate::model`].

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use nalgebra::{DMatrix, Matrix6xX};
use serde::Deserialize;

use crate::model::{LockedJoint, ModelConfig, RobotModel, UrdfModelConfig, locked_summary};

/// Arguments of `cangate model`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ModelArgs {
    /// TOML config file with a `[model]` table (kind = "two_link" | "urdf"); default, without
    /// `--urdf`: the built-in `config/gateway.toml`.
    #[arg(long, value_name = "F", conflicts_with = "urdf")]
    pub config: Option<PathBuf>,
    /// URDF file (a tree: the model is the chain from its root to the tool link).
    #[arg(long, value_name = "F")]
    pub urdf: Option<PathBuf>,
    /// Joint positions, comma-separated, rad (revolute) or m (prismatic).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub q: Vec<f64>,
    /// Joint velocities, comma-separated, rad/s or m/s (default zeros).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub qd: Option<Vec<f64>>,
    /// Joint accelerations, comma-separated, rad/s² or m/s² (default zeros).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub qdd: Option<Vec<f64>>,
    /// Tool link (URDF only): the chain runs from the root to it; default: the tree's one tip.
    #[arg(long, value_name = "LINK")]
    pub tool: Option<String>,
    /// Positions of locked side-branch joints (URDF only), comma-separated JOINT=VALUE, rad or
    /// m; the others are locked at 0.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "JOINT=Q",
        allow_hyphen_values = true
    )]
    pub lock: Option<Vec<String>>,
    /// Armature per model joint (URDF only), comma-separated, kg·m².
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub armature: Option<Vec<f64>>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// A config file as far as this command cares: only the `[model]` table is read.
#[derive(Deserialize)]
struct ModelFile {
    model: ModelConfig,
}

/// Read a config file's `[model]` table.
pub fn load_model_config(path: &Path) -> anyhow::Result<ModelConfig> {
    let text = crate::files::read_text_capped(path, crate::files::CONFIG_MAX, "config file")
        .map_err(|e| anyhow::anyhow!("--config {e}"))?;
    let file: ModelFile =
        toml::from_str(&text).with_context(|| format!("--config {}", path.display()))?;
    Ok(file.model)
}

fn build_model(args: &ModelArgs) -> anyhow::Result<Box<dyn RobotModel>> {
    let default = args
        .urdf
        .is_none()
        .then(|| PathBuf::from(crate::files::embedded::DEFAULT_CONFIG));
    match (args.config.as_ref().or(default.as_ref()), &args.urdf) {
        (Some(cfg), None) => {
            for (flag, given) in [
                ("--tool", args.tool.is_some()),
                ("--lock", args.lock.is_some()),
                ("--armature", args.armature.is_some()),
            ] {
                if given {
                    bail!(
                        "{flag} applies to --urdf only (a config sets `tool_link`, \
                         `locked_positions` and `armature_kg_m2` in its [model] table)"
                    );
                }
            }
            let mc = load_model_config(cfg)?;
            let base = cfg.parent().unwrap_or_else(|| Path::new("."));
            mc.build(base)
                .with_context(|| format!("--config {}: [model]", cfg.display()))
        }
        (None, Some(urdf)) => {
            if let Some(bad) = args.armature.iter().flatten().find(|x| !x.is_finite()) {
                bail!("--armature: values must be finite, got {bad}");
            }
            let u = UrdfModelConfig {
                path: urdf.clone(),
                tool_link: args.tool.clone(),
                gravity_m_s2: None,
                locked_positions: locked_positions(args.lock.as_deref())?,
                armature_kg_m2: args.armature.clone(),
                rotor_inertia_kg_m2: None,
                gear_ratio: None,
            };
            let m = u.build_chain(urdf).map_err(|e| match e {
                crate::model::ModelError::InvalidParam { field, reason }
                    if field.starts_with("armature_kg_m2") =>
                {
                    anyhow::anyhow!("--armature: {reason}")
                }
                e => anyhow::Error::new(e).context("--urdf"),
            })?;
            Ok(Box::new(m))
        }
        _ => bail!("give exactly one of --config F or --urdf F"),
    }
}

/// `--lock j1=0.04,j2=0` as joint positions.
fn locked_positions(
    given: Option<&[String]>,
) -> anyhow::Result<std::collections::BTreeMap<String, f64>> {
    let mut out = std::collections::BTreeMap::new();
    for item in given.unwrap_or_default() {
        let Some((joint, v)) = item.split_once('=') else {
            bail!("--lock: expected JOINT=VALUE, got '{item}'");
        };
        let q: f64 = v
            .trim()
            .parse()
            .ok()
            .filter(|q: &f64| q.is_finite())
            .with_context(|| format!("--lock {joint}: '{v}' is not a finite number"))?;
        if out.insert(joint.trim().to_string(), q).is_some() {
            bail!("--lock: joint {joint} is given twice");
        }
    }
    Ok(out)
}

fn vector(flag: &str, given: Option<&[f64]>, n: usize) -> anyhow::Result<Vec<f64>> {
    match given {
        None => Ok(vec![0.0; n]),
        Some(v) if v.len() != n => {
            bail!(
                "{flag}: expected {n} comma-separated values (one per joint), got {}",
                v.len()
            )
        }
        Some(v) => {
            if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
                bail!("{flag}: values must be finite, got {bad}");
            }
            Ok(v.to_vec())
        }
    }
}

/// Everything the command prints, in the shape of its JSON output.
#[derive(Debug, serde::Serialize)]
pub struct ModelReport {
    /// Tool pose in the base frame, 4x4 homogeneous matrix, rows (translation in m).
    pub tool_pose: Vec<Vec<f64>>,
    /// Geometric Jacobian, 6 rows (linear m/s, then angular rad/s) x dof.
    pub jacobian: Vec<Vec<f64>>,
    /// g(q), N·m.
    pub gravity: Vec<f64>,
    /// B(q), dof x dof rows, kg·m².
    pub mass_matrix: Vec<Vec<f64>>,
    /// The rigid-body inverse dynamics τ = B q̈ + C q̇ + g (B with the armature), N·m: what
    /// Pinocchio's `rnea` computes. Friction is not in it.
    pub tau: Vec<f64>,
    /// The model's joint friction and damping at q̇ (URDF `<dynamics damping friction>`, or the
    /// config's), N·m: what a friction-compensating controller adds to `tau`.
    pub tau_friction: Vec<f64>,
    /// Side-branch joints of a URDF tree locked by the loader.
    pub locked: Vec<LockedJoint>,
}

/// Evaluate the model chosen by `args` at its state.
pub fn evaluate(args: &ModelArgs) -> anyhow::Result<(Box<dyn RobotModel>, ModelReport)> {
    let model = build_model(args)?;
    let n = model.dof();
    let q = vector("--q", Some(&args.q), n)?;
    let qd = vector("--qd", args.qd.as_deref(), n)?;
    let qdd = vector("--qdd", args.qdd.as_deref(), n)?;
    let pose = model.forward_kinematics(&q)?.to_homogeneous();
    let mut jac = Matrix6xX::zeros(n);
    model.jacobian(&q, &mut jac)?;
    let mut gravity = vec![0.0; n];
    model.gravity(&q, &mut gravity)?;
    let mut b = DMatrix::zeros(n, n);
    model.mass_matrix(&q, &mut b)?;
    let mut tau = vec![0.0; n];
    model.inverse_dynamics(&q, &qd, &qdd, &mut tau)?;
    let mut tau_friction = vec![0.0; n];
    model.friction(&qd, &mut tau_friction)?;
    let rows = |r: usize, c: usize, f: &dyn Fn(usize, usize) -> f64| -> Vec<Vec<f64>> {
        (0..r).map(|i| (0..c).map(|j| f(i, j)).collect()).collect()
    };
    let report = ModelReport {
        tool_pose: rows(4, 4, &|i, j| pose[(i, j)]),
        jacobian: rows(6, n, &|i, j| jac[(i, j)]),
        gravity,
        mass_matrix: rows(n, n, &|i, j| b[(i, j)]),
        tau,
        tau_friction,
        locked: model.locked().to_vec(),
    };
    Ok((model, report))
}

/// Run the command, writing to `out`. Returns the exit code (0); usage errors (bad files,
/// wrong-length vectors) are returned as `Err` naming the flag or file.
pub fn run_to(args: &ModelArgs, out: &mut dyn Write) -> anyhow::Result<u8> {
    let (model, r) = evaluate(args)?;
    if args.json {
        serde_json::to_writer(&mut *out, &r)?;
        writeln!(out)?;
        return Ok(crate::exit::OK);
    }
    let fmt_row = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:>12.6}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    writeln!(out, "joints: {}", model.joint_names().join(", "))?;
    if let Some(line) = locked_summary(&r.locked) {
        writeln!(out, "{line}")?;
    }
    writeln!(out, "tool pose (base frame, m):")?;
    for row in &r.tool_pose {
        writeln!(out, "  {}", fmt_row(row))?;
    }
    writeln!(out, "jacobian (rows vx vy vz wx wy wz):")?;
    for row in &r.jacobian {
        writeln!(out, "  {}", fmt_row(row))?;
    }
    writeln!(out, "gravity g(q) [N·m]:\n  {}", fmt_row(&r.gravity))?;
    writeln!(out, "mass matrix B(q) [kg·m²]:")?;
    for row in &r.mass_matrix {
        writeln!(out, "  {}", fmt_row(row))?;
    }
    writeln!(
        out,
        "tau = B qdd + C qd + g (rigid body) [N·m]:\n  {}",
        fmt_row(&r.tau)
    )?;
    writeln!(
        out,
        "tau_friction (joint friction and damping at qd) [N·m]:\n  {}",
        fmt_row(&r.tau_friction)
    )?;
    Ok(crate::exit::OK)
}

/// Run the command on stdout.
pub fn run(args: &ModelArgs) -> anyhow::Result<u8> {
    let stdout = std::io::stdout();
    let mut lock = stdout.lock();
    run_to(args, &mut lock)
}
