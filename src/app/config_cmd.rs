//! `cangate config print|init|list`: the configs built into the binary
//! ([`crate::files::embedded`]) written out as a starting point for a user's own.
//!
//! `print` writes the default config (or `--example NAME`) to stdout. `init DIR` writes the
//! config with the DBC and URDF files it names into DIR, each at the path it has in the
//! repository (`DIR/config/gateway.toml`, `DIR/dbc/robot.dbc`), so that its relative
//! references hold and `cangate check --config DIR/config/gateway.toml` works at once. A file
//! that exists is left alone and the command refused (exit 2) unless `--force`; every file is
//! written through [`crate::files::Output`] (a temporary file, then a rename).

use std::io::Write as _;
use std::path::{Path, PathBuf};

use super::{OutputError, usage};
use crate::exit;
use crate::files::embedded::{self, BuiltIn};

/// Arguments of `cangate config`.
#[derive(clap::Args, Debug)]
pub struct ConfigArgs {
    #[command(subcommand)]
    pub action: ConfigAction,
}

/// What `cangate config` does.
#[derive(clap::Subcommand, Debug)]
pub enum ConfigAction {
    /// Write the built-in default config (config/gateway.toml) to stdout.
    Print {
        /// A built-in example instead (`cangate config list` names them).
        #[arg(long, value_name = "NAME")]
        example: Option<String>,
    },
    /// Write the built-in config and the DBC and URDF files it names into DIR, in the
    /// repository's layout (DIR/config/gateway.toml, DIR/dbc/robot.dbc).
    Init {
        /// The directory (created when missing).
        dir: PathBuf,
        /// A built-in example instead of the default (DIR/config/examples/NAME.toml).
        #[arg(long, value_name = "NAME")]
        example: Option<String>,
        /// Overwrite files that exist.
        #[arg(long)]
        force: bool,
    },
    /// List the files built into the binary and the example names.
    List,
}

pub fn run(args: &ConfigArgs) -> anyhow::Result<u8> {
    match &args.action {
        ConfigAction::Print { example } => {
            let f = built_in(&config_path(example.as_deref())?)?;
            std::io::stdout().write_all(f.data).map_err(OutputError)?;
        }
        ConfigAction::Init {
            dir,
            example,
            force,
        } => init(dir, example.as_deref(), *force)?,
        ConfigAction::List => {
            let mut out = String::new();
            for f in embedded::FILES {
                out.push_str(&format!(
                    "{}/{} ({} bytes)\n",
                    embedded::ROOT,
                    f.path,
                    f.data.len()
                ));
            }
            let names: Vec<&str> = embedded::examples().collect();
            out.push_str(&format!(
                "examples (--example NAME): {}\n",
                names.join(", ")
            ));
            std::io::stdout()
                .write_all(out.as_bytes())
                .map_err(OutputError)?;
        }
    }
    Ok(exit::OK)
}

/// The built-in path of the default config, or of the example `name` (an unknown name is bad
/// usage, with the names there are).
fn config_path(example: Option<&str>) -> anyhow::Result<PathBuf> {
    match example {
        None => Ok(PathBuf::from(embedded::DEFAULT_CONFIG)),
        Some(name) => embedded::example_path(name).ok_or_else(|| {
            let names: Vec<&str> = embedded::examples().collect();
            usage(format!(
                "--example {name:?}: no such built-in example (there are {})",
                names.join(", ")
            ))
        }),
    }
}

/// The built-in file at `path`; one that is not there is bad usage, named.
fn built_in(path: &Path) -> anyhow::Result<&'static BuiltIn> {
    match embedded::lookup(path) {
        Some(Ok(f)) => Ok(f),
        Some(Err(e)) => Err(usage(e.to_string())),
        None => Err(usage(format!(
            "{}: not a file built into cangate",
            path.display()
        ))),
    }
}

/// The built-in config at `config` and every built-in file it names (its DBC files, its
/// URDF), in that order.
pub fn with_references(config: &Path) -> anyhow::Result<Vec<&'static BuiltIn>> {
    let loaded = crate::config::load(config).map_err(|e| usage(e.to_string()))?;
    let mut files = vec![built_in(config)?];
    let mut refs = loaded.dbc_paths();
    if let crate::model::ModelConfig::Urdf(u) = &loaded.file.model {
        refs.push(loaded.resolve(&u.path));
    }
    for r in refs {
        let f = built_in(&r)?;
        if !files.contains(&f) {
            files.push(f);
        }
    }
    Ok(files)
}

/// `cangate config init DIR`: every file checked first (nothing is written when one exists
/// without `--force`), then each written beside its target and renamed into place.
fn init(dir: &Path, example: Option<&str>, force: bool) -> anyhow::Result<()> {
    let config = config_path(example)?;
    let files = with_references(&config)?;
    let target = |f: &BuiltIn| dir.join(f.path);
    if !force
        && let Some(there) = files
            .iter()
            .map(|f| target(f))
            .find(|t| std::fs::symlink_metadata(t).is_ok())
    {
        return Err(usage(format!(
            "{}: exists; nothing was written (--force overwrites)",
            there.display()
        )));
    }
    let mut written = String::new();
    for f in &files {
        let t = target(f);
        write_one(&t, f.data).map_err(|e| usage(format!("{}: {e}", t.display())))?;
        written.push_str(&format!("wrote {}\n", t.display()));
    }
    let shown = dir.join(files[0].path);
    written.push_str(&format!(
        "check it with: cangate check --config {}\n",
        shown.display()
    ));
    std::io::stdout()
        .write_all(written.as_bytes())
        .map_err(OutputError)?;
    Ok(())
}

/// Writes `data` to `target` through a temporary file in its directory (created when
/// missing).
fn write_one(target: &Path, data: &[u8]) -> std::io::Result<()> {
    if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    let mut out = crate::files::Output::create(target)?;
    out.file().write_all(data)?;
    out.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_in_config_names_only_built_in_files() {
        let mut configs = vec![PathBuf::from(embedded::DEFAULT_CONFIG)];
        configs.push(PathBuf::from("<built-in>/config/vcan.toml"));
        configs.extend(embedded::examples().filter_map(embedded::example_path));
        for c in &configs {
            let files = with_references(c).unwrap_or_else(|e| panic!("{}: {e}", c.display()));
            assert!(!files.is_empty());
        }
        let arm6: Vec<&str> = with_references(&embedded::example_path("arm6-fd").expect("arm6"))
            .expect("arm6-fd")
            .iter()
            .map(|f| f.path)
            .collect();
        assert_eq!(
            arm6,
            [
                "config/examples/arm6-fd.toml",
                "dbc/robot.dbc",
                "tests/fixtures/urdf/arm6.urdf"
            ]
        );
    }

    #[test]
    fn init_refuses_an_existing_file_without_force() {
        let d = tempfile::tempdir().expect("tempdir");
        let dir = d.path().join("mine");
        init(&dir, None, false).expect("first init");
        let dbc = dir.join("dbc/robot.dbc");
        std::fs::write(&dbc, b"edited").expect("edit");
        let e = init(&dir, None, false).expect_err("refused");
        assert!(
            e.to_string()
                .ends_with("config/gateway.toml: exists; nothing was written (--force overwrites)"),
            "{e}"
        );
        assert_eq!(std::fs::read(&dbc).expect("read"), b"edited");
        init(&dir, None, true).expect("forced");
        assert_eq!(
            std::fs::read(&dbc).expect("read"),
            embedded::lookup(Path::new("<built-in>/dbc/robot.dbc"))
                .expect("built-in")
                .expect("found")
                .data
        );
        let e = init(&dir, Some("nope"), false).expect_err("unknown");
        assert!(e.to_string().contains("no such built-in example"), "{e}");
    }
}
