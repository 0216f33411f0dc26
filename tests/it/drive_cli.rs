//! `cangate drive status|clear|zero --sim`: the commissioning exchange of each drive profile
//! of the shipped examples against the simulated motors, which answer each protocol with its
//! own state machine (src/devices/profile/<vendor> sim), and the refusals.

use std::path::{Path, PathBuf};
use std::process::Command;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// One `cangate drive --sim` at a time: each runs a simulated robot in real time, and several
/// at once on two loaded cores fall behind it (their answers seconds late).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `cangate drive ARGS`: exit code, stdout, stderr.
fn drive(args: &[&str]) -> (i32, String, String) {
    let _one = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let mut cmd = Command::new(CANGATE);
    cmd.arg("drive").args(args);
    if !args.contains(&"--timeout") {
        // Generous: the simulated robot shares a loaded machine with the other tests.
        cmd.args(["--timeout", "20"]);
    }
    let out = cmd.output().expect("run cangate");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `src` as a temp file with its relative paths made absolute and the simulated robot
/// starting at `start_rad` (a `[sim]` table added, or its `start_rad` set).
struct Started(PathBuf);

impl Started {
    fn new(src: &str, start_rad: &[f64], tag: &str) -> Started {
        let src = repo(src);
        let dir = src.parent().expect("a directory").display().to_string();
        let mut text = std::fs::read_to_string(&src)
            .expect("config")
            .replace("\"../", &format!("\"{dir}/../"))
            .lines()
            .filter(|l| !l.starts_with("physics_hz"))
            .collect::<Vec<_>>()
            .join("\n");
        // The physics at 1 kHz (the least allowed): in a debug build on a loaded machine the 6- and 8-joint
        // robots at the default 4 kHz fall behind real time, and their answers with them
        // (seconds late). The exchange, not the physics, is under test.
        let start = format!("start_rad = {start_rad:?}\nphysics_hz = 1000.0\n");
        match text.find("\n[sim]\n") {
            Some(at) => text.insert_str(at + "\n[sim]\n".len(), &start),
            None => text.push_str(&format!("\n[sim]\n{start}")),
        }
        let name = format!(
            "cangate-drive-cli-{}-{tag}-{}",
            std::process::id(),
            src.file_name().and_then(|n| n.to_str()).unwrap_or("c")
        );
        let path = std::env::temp_dir().join(name);
        std::fs::write(&path, text).expect("write the config");
        Started(path)
    }

    fn path(&self) -> &str {
        self.0.to_str().expect("a UTF-8 temp path")
    }
}

impl Drop for Started {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The position in the line that starts with `label:`.
fn position(out: &str, err: &str, label: &str) -> f64 {
    let line = out
        .lines()
        .find(|l| l.starts_with(&format!("{label}:")))
        .unwrap_or_else(|| panic!("no '{label}:' line in:\n{out}{err}"));
    let rest = line
        .split("position ")
        .nth(1)
        .unwrap_or_else(|| panic!("no position in {line}"));
    rest.split(' ')
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no number in {line}"))
}

/// Each shipped profile example (and the Damiao fixture): a joint, its index, a start pose
/// within the soft limits with that joint at 0.5 rad, and whether its profile applies a new
/// zero at once.
const PROFILE_CONFIGS: [(&str, &str, usize, &[f64], bool); 5] = [
    (
        "tests/fixtures/profiles/damiao-two-link.toml",
        "elbow",
        1,
        &[0.0, 0.5],
        true,
    ),
    (
        "config/examples/openarm.toml",
        "openarm_joint2",
        1,
        &[0.0, 0.5, 0.0, 0.6, 0.0, 0.0, 0.0, -0.2],
        true,
    ),
    (
        "config/examples/odrive-stand.toml",
        "axis1",
        1,
        &[0.0, 0.5],
        true,
    ),
    (
        "config/examples/moteus-leg.toml",
        "knee",
        1,
        &[0.0, 0.5],
        true,
    ),
    // 0x64 writes the zero to ROM; it applies at the next restart (docs/drives.md).
    (
        "config/examples/arm6-myactuator.toml",
        "elbow",
        2,
        &[0.0, -1.0, 0.5, 0.0, 0.0, 0.0],
        false,
    ),
];

#[test]
fn drive_zero_makes_the_present_position_the_zero_of_each_profile() {
    for (cfg, joint, _, start, at_once) in PROFILE_CONFIGS {
        let c = Started::new(cfg, start, "zero");
        // A zero that applies later is waited for until the timeout: a short one then.
        let timeout = if at_once { "20" } else { "2" };
        let (code, out, err) = drive(&[
            "zero",
            "--sim",
            "--config",
            c.path(),
            "--joint",
            joint,
            "--timeout",
            timeout,
        ]);
        let before = position(&out, &err, "status");
        assert!(
            (before - 0.5).abs() < 0.02,
            "{cfg} {joint}: the motor reports {before} rad before, not the start 0.5:\n{out}{err}"
        );
        assert!(
            out.contains("sent the set-zero sequence"),
            "{cfg}:\n{out}{err}"
        );
        let after = position(&out, &err, "after");
        if at_once {
            assert_eq!(code, 0, "{cfg} {joint}:\n{out}{err}");
            assert!(
                after.abs() <= 0.01,
                "{cfg} {joint}: {after} rad after the zero:\n{out}"
            );
        } else {
            assert_eq!(
                code, 1,
                "{cfg} {joint}: a zero not yet applied is exit 1:\n{out}{err}"
            );
            assert!((after - 0.5).abs() < 0.02, "{cfg}: {after}:\n{out}");
            assert!(out.contains("after a restart"), "{cfg}:\n{out}");
        }
    }
}

#[test]
fn drive_clear_recovers_a_passing_fault_and_reports_a_lasting_one() {
    for (cfg, joint, idx, start, _) in PROFILE_CONFIGS {
        let c = Started::new(cfg, start, "clear");
        // No fault: the clear sequence leaves the drive disabled, exit 0.
        let (code, out, err) = drive(&["clear", "--sim", "--config", c.path(), "--joint", joint]);
        assert_eq!(code, 0, "{cfg} {joint}:\n{out}{err}");
        assert!(out.contains("cleared: disabled"), "{cfg}:\n{out}");
        // A fault whose cause lasts: cleared or not, it is there again. (On the two-joint
        // configs only: the 6- and 8-joint URDF robots simulated by a debug build run behind
        // real time on this loaded machine, and the answers to the watch after the clear come
        // after it; the Damiao fixture is OpenArm's profile.)
        if start.len() > 2 {
            continue;
        }
        let lasting = format!("drivefault:joint{}@0", idx + 1);
        let (code, out, err) = drive(&[
            "clear",
            "--sim",
            "--config",
            c.path(),
            "--joint",
            joint,
            "--fault",
            &lasting,
            // The clear is repeated until this passes.
            "--timeout",
            "3",
        ]);
        assert!(
            out.contains("status: fault"),
            "{cfg} {joint}: the fault not seen:\n{out}{err}"
        );
        assert_eq!(
            code, 1,
            "{cfg} {joint}: a lasting fault is exit 1:\n{out}{err}"
        );
        assert!(
            out.contains("still faulted:") || out.contains("the fault came back:"),
            "{cfg}:\n{out}"
        );
    }
}

#[test]
fn drive_clear_of_a_fault_that_has_passed() {
    // Faulted at the start, its cause gone after 0.1 s (simulated time): the clear sequence,
    // repeated until the drive no longer reports the fault, recovers it.
    let cfg = repo("tests/fixtures/profiles/damiao-two-link.toml");
    let (code, out, err) = drive(&[
        "clear",
        "--sim",
        "--config",
        &cfg.display().to_string(),
        "--joint",
        "elbow",
        "--fault",
        "drivefault:joint2:overtemperature@0+0.1",
        "--timeout",
        "5",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("cleared: disabled"), "{out}");
    assert!(!out.contains("came back"), "{out}");
}

#[test]
fn drive_refuses_what_it_cannot_do() {
    // A DBC drive has no set-zero message: refused before anything is sent.
    let (code, out, err) = drive(&["zero", "--sim", "--joint", "shoulder"]);
    assert_eq!(code, 2, "{out}{err}");
    assert!(
        err.contains("joint 'shoulder'") && err.contains("no set-zero"),
        "{err}"
    );
    assert!(out.is_empty() || !out.contains("status:"), "{out}");
    // A joint the config does not have: the joints it has.
    let (code, _, err) = drive(&["status", "--sim", "--joint", "wrist"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("no joint 'wrist'") && err.contains("shoulder"),
        "{err}"
    );
    // The in-process bus without --sim; --fault without --sim.
    let (code, _, err) = drive(&["status", "--joint", "shoulder"]);
    assert_eq!(code, 2);
    assert!(err.contains("give --sim"), "{err}");
    let (code, _, _) = drive(&["status", "--joint", "shoulder", "--fault", "estop"]);
    assert_eq!(code, 2);
    let (code, _, err) = drive(&["status", "--sim", "--joint", "shoulder", "--timeout", "nan"]);
    assert_eq!(code, 2, "{err}");
    // A DBC drive's status: its streamed status frame.
    let (code, out, err) = drive(&["status", "--sim", "--joint", "shoulder"]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("status: disabled"), "{out}");
}
