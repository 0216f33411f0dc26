//! The files built into the binary (docs/ARCHITECTURE.md, "Files"): the default config, the
//! shipped example configs, `dbc/robot.dbc` and the URDFs those configs name, each under the
//! path it has in the repository, below the root [`ROOT`] (`<built-in>/config/gateway.toml`).
//!
//! A path whose first component is `<built-in>` names one of them: [`super::read_capped`]
//! serves it from here (with the same size bound as a file on disk), so a built-in config's
//! relative references (`../dbc/robot.dbc`) resolve to the built-in files as they resolve to
//! the checkout's on disk. Any other path, `./<built-in>/…` included, is read from disk. A
//! built-in path that names no built-in file, or leads out of the root with `..`, is an error
//! ([`NotBuiltIn`]), never a read from disk.
//!
//! `include_bytes!` makes cargo rebuild when one of the files changes: the built-in default
//! is the checkout's `config/gateway.toml` at build time.

use std::path::{Component, Path, PathBuf};

/// The first component of every built-in file's path.
pub const ROOT: &str = "<built-in>";

/// The built-in default config: the checkout's `config/gateway.toml` at build time.
pub const DEFAULT_CONFIG: &str = "<built-in>/config/gateway.toml";

/// One built-in file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BuiltIn {
    /// Its path below [`ROOT`], `/`-separated (the path it has in the repository).
    pub path: &'static str,
    /// Its bytes.
    pub data: &'static [u8],
}

macro_rules! built_in {
    ($($path:literal),* $(,)?) => {
        &[$(BuiltIn { path: $path, data: include_bytes!(concat!("../../", $path)) }),*]
    };
}

/// Every built-in file.
pub const FILES: &[BuiltIn] = built_in![
    "config/gateway.toml",
    "config/vcan.toml",
    "config/examples/arm6-classic.toml",
    "config/examples/arm6-fd.toml",
    "config/examples/arm6-myactuator.toml",
    "config/examples/canopen6.toml",
    "config/examples/hand-guiding.toml",
    "config/examples/iso9283.toml",
    "config/examples/moteus-leg.toml",
    "config/examples/odrive-stand.toml",
    "config/examples/openarm.toml",
    "config/examples/task-space.toml",
    "dbc/robot.dbc",
    "tests/fixtures/urdf/arm6.urdf",
    "tests/fixtures/urdf/vendor/openarm_v10.urdf",
];

/// Where the example configs are, below [`ROOT`].
const EXAMPLES: &str = "config/examples/";

/// A built-in path that names no built-in file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {why}", path.display())]
pub struct NotBuiltIn {
    /// The path as given.
    pub path: PathBuf,
    /// Why, with the files there are.
    pub why: String,
}

/// True when `path`'s first component is [`ROOT`].
pub fn is_built_in(path: &Path) -> bool {
    matches!(path.components().next(), Some(Component::Normal(c)) if c == ROOT)
}

/// `path` below [`ROOT`] with `.` and `..` taken out lexically (the built-in files have no
/// symlinks), `/`-separated; `None` when `path` is not built-in or leads out of the root.
fn below_root(path: &Path) -> Option<String> {
    let mut parts: Vec<&str> = Vec::new();
    let mut comps = path.components();
    if !matches!(comps.next(), Some(Component::Normal(c)) if c == ROOT) {
        return None;
    }
    for c in comps {
        match c {
            Component::Normal(n) => parts.push(n.to_str()?),
            Component::CurDir => {}
            Component::ParentDir => {
                parts.pop()?;
            }
            Component::RootDir | Component::Prefix(_) => return None,
        }
    }
    Some(parts.join("/"))
}

/// `path` with `.` and `..` taken out when it is built-in and stays below the root
/// (`<built-in>/config/../dbc/robot.dbc` → `<built-in>/dbc/robot.dbc`, for messages); any
/// other path as it is.
pub fn normalize(path: &Path) -> PathBuf {
    match below_root(path) {
        Some(rel) if is_built_in(path) => Path::new(ROOT).join(rel),
        _ => path.to_path_buf(),
    }
}

/// The built-in file `path` names: `None` when `path` is not a built-in path (read it from
/// disk), an error when it is one but names no built-in file.
pub fn lookup(path: &Path) -> Option<Result<&'static BuiltIn, NotBuiltIn>> {
    if !is_built_in(path) {
        return None;
    }
    let not = |why: String| NotBuiltIn {
        path: path.to_path_buf(),
        why,
    };
    let Some(rel) = below_root(path) else {
        return Some(Err(not(format!(
            "leads out of the files built into cangate (they are {})",
            listing()
        ))));
    };
    Some(FILES.iter().find(|f| f.path == rel).ok_or_else(|| {
        not(format!(
            "not a file built into cangate (they are {})",
            listing()
        ))
    }))
}

/// The built-in files' paths, for a message.
fn listing() -> String {
    let names: Vec<String> = FILES.iter().map(|f| format!("{ROOT}/{}", f.path)).collect();
    names.join(", ")
}

/// The names of the built-in example configs (`arm6-fd` for `config/examples/arm6-fd.toml`).
pub fn examples() -> impl Iterator<Item = &'static str> {
    FILES.iter().filter_map(|f| {
        f.path
            .strip_prefix(EXAMPLES)
            .and_then(|n| n.strip_suffix(".toml"))
    })
}

/// The built-in path of the example config `name`, if there is one.
pub fn example_path(name: &str) -> Option<PathBuf> {
    let rel = format!("{EXAMPLES}{name}.toml");
    FILES
        .iter()
        .any(|f| f.path == rel)
        .then(|| Path::new(ROOT).join(rel))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reference_resolves_through_dot_dot_to_the_built_in_file() {
        let dbc = lookup(Path::new("<built-in>/config/../dbc/robot.dbc"))
            .expect("built-in")
            .expect("found");
        assert_eq!(dbc.path, "dbc/robot.dbc");
        let urdf = lookup(Path::new(
            "<built-in>/config/examples/./../../tests/fixtures/urdf/arm6.urdf",
        ))
        .expect("built-in")
        .expect("found");
        assert_eq!(urdf.path, "tests/fixtures/urdf/arm6.urdf");
        assert_eq!(
            normalize(Path::new("<built-in>/config/../dbc/robot.dbc")),
            Path::new("<built-in>/dbc/robot.dbc")
        );
    }

    #[test]
    fn a_reference_outside_the_built_in_set_is_a_clear_error() {
        let e = lookup(Path::new("<built-in>/config/../dbc/other.dbc"))
            .expect("built-in")
            .expect_err("not there");
        let text = e.to_string();
        assert!(
            text.starts_with(
                "<built-in>/config/../dbc/other.dbc: not a file built into cangate (they are "
            ),
            "{text}"
        );
        assert!(text.contains("<built-in>/dbc/robot.dbc"), "{text}");
        let e = lookup(Path::new("<built-in>/config/../../etc/passwd"))
            .expect("built-in")
            .expect_err("outside");
        assert!(
            e.to_string()
                .contains("leads out of the files built into cangate"),
            "{e}"
        );
        // A directory is not a file.
        assert!(
            lookup(Path::new("<built-in>/config"))
                .expect("built-in")
                .is_err()
        );
        assert!(lookup(Path::new("<built-in>")).expect("built-in").is_err());
    }

    #[test]
    fn only_a_path_starting_with_the_root_is_built_in() {
        for disk in [
            "config/gateway.toml",
            "./<built-in>/config/gateway.toml",
            "/<built-in>/config/gateway.toml",
            "x/<built-in>/config/gateway.toml",
            "<built-in>x/config/gateway.toml",
        ] {
            assert!(lookup(Path::new(disk)).is_none(), "{disk}");
            assert_eq!(normalize(Path::new(disk)), Path::new(disk));
        }
        assert!(lookup(Path::new(DEFAULT_CONFIG)).is_some_and(|r| r.is_ok()));
    }

    #[test]
    fn the_built_in_files_are_the_checkout_s() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        for f in FILES {
            let disk = std::fs::read(root.join(f.path)).expect("checkout file");
            assert_eq!(disk, f.data, "{}", f.path);
        }
        let names: Vec<&str> = examples().collect();
        assert!(
            names.contains(&"arm6-fd") && names.contains(&"openarm"),
            "{names:?}"
        );
        assert_eq!(
            example_path("arm6-fd"),
            Some(PathBuf::from("<built-in>/config/examples/arm6-fd.toml"))
        );
        assert_eq!(example_path("gateway"), None);
        // Every shipped example is built in (`cangate config init --example`).
        for e in std::fs::read_dir(root.join(EXAMPLES))
            .expect("examples")
            .flatten()
        {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(stem) = name.strip_suffix(".toml") {
                assert!(names.contains(&stem), "{name} is not built in");
            }
        }
    }
}
