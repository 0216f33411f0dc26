//! What `run` builds from a validated config, built once more by `check`: the device layer
//! (every role resolved against the DBC, with its freshness bounds) and, when every bus is the
//! built-in simulated robot, that robot. A config `check` accepts therefore builds in `run`;
//! each refusal is reported under the config key it names (docs/ARCHITECTURE.md, "Layers":
//! one validated config, and consumers never re-validate).

use crate::config::{Config, Interface, Loaded, Problems};
use crate::dbc::Database;
use crate::devices::DeviceLayer;
use crate::sim::{SimError, SimOptions, SimRobot};

/// Builds the device layer and (on `sim` buses) the simulated robot as `run` does, adding what
/// they refuse to `p`.
pub(super) fn build_as_run(p: &mut Problems, loaded: &Loaded, cfg: &Config, db: &Database) {
    if let Err(e) = DeviceLayer::new(&cfg.roles, db) {
        let (key, what) = split_key(&e.to_string());
        p.add(config_key(cfg, &key), what);
        // The robot resolves the same roles: it would only say it again.
        return;
    }
    if !cfg.buses.iter().all(|b| b.interface == Interface::Sim) {
        return;
    }
    let model = match loaded.file.model.build(loaded.base_dir()) {
        Ok(m) => m,
        // Reported with the model's other checks.
        Err(_) => return,
    };
    // As `run` starts it: at rest at the trajectory's first point.
    let opts = SimOptions {
        q0_rad: loaded.file.trajectory.points_rad.first().cloned(),
        ..SimOptions::default()
    };
    if let Err(e) = SimRobot::with_options(&cfg.sim_spec(), model, db, 1, opts) {
        match e {
            SimError::Config { key, what } => p.add(config_key(cfg, &key), what),
            other => p.add("(simulated robot)", other.to_string()),
        }
    }
}

/// `KEY: what` as the device layer writes its errors, split (no key: the whole text).
fn split_key(text: &str) -> (String, String) {
    match text.split_once(": ") {
        Some((k, what)) if !k.contains(' ') => (k.to_string(), what.to_string()),
        _ => ("(devices)".to_string(), text.to_string()),
    }
}

/// The config's spelling of a role key: `joint[0].encoder` is `joint[0] (shoulder).encoder`.
fn config_key(cfg: &Config, key: &str) -> String {
    if let Some((i, rest)) = key
        .strip_prefix("joint[")
        .and_then(|r| r.split_once(']'))
        .and_then(|(i, rest)| Some((i.parse::<usize>().ok()?, rest)))
        && let Some(j) = cfg.file.joints.get(i)
    {
        return format!("joint[{i}] ({}){rest}", j.name);
    }
    key.to_string()
}
