//! The binary on its own, as `cargo install` leaves it (README.md, top and "Configs"): copied
//! into an empty directory and run from another empty one, nothing of the checkout in reach.
//! With no `--config` every command uses the built-in default (`<built-in>/config/gateway.toml`,
//! its DBC built in too); `config print` and `config init` write it out. The `#[ignore]`d
//! `install_from_cargo_install` runs the same on the binary that `cargo install` put under
//! `$CANGATE_INSTALLED_BIN` (.ci/run).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use super::model::matf;

const BUILT: &str = env!("CARGO_BIN_EXE_cangate");

/// The checkout's default config, which the binary must carry byte for byte.
fn checkout_config() -> Vec<u8> {
    std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml"))
        .expect("the checkout's config/gateway.toml")
}

fn run(bin: &Path, cwd: &Path, args: &[&str]) -> Output {
    Command::new(bin)
        .args(args)
        .current_dir(cwd)
        .env_remove("RUST_LOG")
        .output()
        .unwrap_or_else(|e| panic!("{} {args:?}: {e}", bin.display()))
}

fn text(o: &Output) -> String {
    format!(
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Runs `args` in `cwd` and requires exit `code`; the whole output.
fn expect(bin: &Path, cwd: &Path, args: &[&str], code: i32) -> (Output, String) {
    let o = run(bin, cwd, args);
    let t = text(&o);
    assert_eq!(
        o.status.code(),
        Some(code),
        "cangate {args:?} in {}: {t}",
        cwd.display()
    );
    (o, t)
}

fn empty_dir() -> tempfile::TempDir {
    tempfile::tempdir().expect("tempdir")
}

/// Everything a new user does with the installed binary, from empty directories.
fn works_on_its_own(bin: &Path) {
    let cwd = empty_dir();
    let here = cwd.path();

    let (_, t) = expect(bin, here, &["check"], 0);
    assert!(
        t.contains("<built-in>/config/gateway.toml: ok: 2 joints"),
        "{t}"
    );

    // The demo runs: it completes its 2 s, or, on a loaded host (CI shares its cores), a host
    // stall makes an input stale and the supervisor stops it (exit 3, the cause named);
    // anything else (the config or its DBC not found: exit 2) fails.
    let o = run(bin, here, &["run", "--duration", "2", "--record", "r.mcap"]);
    let t = text(&o);
    assert!(t.contains("the drives are enabled after"), "{t}");
    match o.status.code() {
        Some(0) => assert!(
            t.contains("run completed after") && t.contains("no stops"),
            "{t}"
        ),
        Some(3) => assert!(t.contains("category 1 — stale:"), "{t}"),
        _ => panic!("cangate run in {}: {t}", here.display()),
    }

    // resim of that recording, from another empty directory.
    let elsewhere = empty_dir();
    let rec = here.join("r.mcap");
    let rec = rec.to_str().expect("utf-8 path");
    let (_, t) = expect(
        bin,
        elsewhere.path(),
        &["resim", rec, "--check", "-o", "again.mcap"],
        0,
    );
    assert!(t.contains("with the recording's own config"), "{t}");
    assert!(t.contains("— identical"), "{t}");

    // The book's two-link arm at θ = (30°, 60°): the tool at (cos 30° + cos 90°, sin 30° + 1).
    let (o, t) = expect(
        bin,
        here,
        &["model", "--q", "0.5235988,1.0471976", "--json"],
        0,
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect(&t);
    let pose = matf(&v["tool_pose"]);
    assert!((pose[0][3] - 3f64.sqrt() / 2.0).abs() < 1e-6, "{t}");
    assert!((pose[1][3] - 1.5).abs() < 1e-6, "{t}");

    let (o, _) = expect(bin, here, &["config", "print"], 0);
    assert!(
        o.stdout == checkout_config(),
        "config print differs from config/gateway.toml"
    );
    let printed = String::from_utf8(o.stdout).expect("utf-8");
    let loaded = cangate::config::parse(&printed, Path::new("printed.toml")).expect("parses");
    assert_eq!(loaded.file.joints.len(), 2);

    let (_, t) = expect(bin, here, &["config", "init", "D"], 0);
    assert!(t.contains("wrote D/config/gateway.toml"), "{t}");
    assert!(t.contains("wrote D/dbc/robot.dbc"), "{t}");
    let (_, t) = expect(
        bin,
        here,
        &["check", "--config", "D/config/gateway.toml"],
        0,
    );
    assert!(t.contains("D/config/gateway.toml: ok: 2 joints"), "{t}");

    // A second init leaves an edited file alone and names it.
    let edited = here.join("D/config/gateway.toml");
    std::fs::write(&edited, b"# mine\n").expect("edit");
    let (_, t) = expect(bin, here, &["config", "init", "D"], 2);
    assert!(
        t.contains("D/config/gateway.toml: exists; nothing was written (--force overwrites)"),
        "{t}"
    );
    assert_eq!(std::fs::read(&edited).expect("read"), b"# mine\n");
    expect(bin, here, &["config", "init", "D", "--force"], 0);
    assert!(std::fs::read(&edited).expect("read") == checkout_config());

    // Only what the commands wrote is there.
    let mut names: Vec<String> = std::fs::read_dir(here)
        .expect("dir")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["D", "r.mcap"]);
}

#[test]
fn the_binary_alone_runs_checks_models_and_writes_its_default() {
    let bin_dir = empty_dir();
    let bin: PathBuf = bin_dir.path().join("cangate");
    std::fs::copy(BUILT, &bin).expect("copy the binary");
    works_on_its_own(&bin);
}

#[test]
#[ignore = "needs cargo install: run by .ci/run"]
fn install_from_cargo_install() {
    let Some(bin) = std::env::var_os("CANGATE_INSTALLED_BIN") else {
        panic!(
            "CANGATE_INSTALLED_BIN is not set: run `cargo install --locked --debug --path . \
             --root DIR` and set it to DIR/bin/cangate (.ci/run does)"
        );
    };
    let bin = PathBuf::from(bin);
    assert!(
        bin.is_file(),
        "CANGATE_INSTALLED_BIN={}: no such file (did `cargo install` run?)",
        bin.display()
    );
    works_on_its_own(&bin);
}
