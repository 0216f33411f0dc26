//! `cangate monitor`: the `--once` snapshot, the refusal without a terminal, and the live
//! table driven under tmux (send-keys, capture-pane) as a user would.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cangate-it-monitor-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Encoder_J1 every 1 ms up to 100 ms, EStop every 10 ms up to 50 ms: at the end of the log
/// the E-stop's last frame is 50 ms old, five periods: stale.
fn small_log() -> PathBuf {
    let mut s = String::new();
    let mut lines = Vec::new();
    for i in 0..=100u64 {
        lines.push((i * 1000, format!("201#{:02X}00000060000000", i)));
    }
    for i in 0..=5u64 {
        lines.push((i * 10_000, "005#A2000000000000A3".to_string()));
    }
    lines.sort_by_key(|l| l.0);
    for (t, f) in lines {
        let _ = writeln!(s, "(1700000000.{t:06}) can0 {f}");
    }
    let p = tmp("small.log");
    std::fs::write(&p, s).expect("write");
    p
}

#[test]
fn monitor_once_prints_a_decoded_snapshot_with_stale_flags() {
    let log = small_log();
    let out = Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args(["monitor", "--once", "--dbc", "dbc/robot.dbc"])
        .arg(&log)
        .current_dir(root())
        .output()
        .expect("monitor runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("can0: load "), "{text}");
    assert!(text.contains("0 error frames"), "{text}");
    let row = |name: &str| {
        text.lines()
            .find(|l| l.contains(name))
            .unwrap_or_else(|| panic!("no {name} row in\n{text}"))
            .to_string()
    };
    let enc = row("Encoder_J1");
    assert!(enc.contains(" 101 "), "count: {enc}");
    assert!(enc.contains("1000.0"), "rate: {enc}");
    assert!(enc.contains("Counts_J1=100 counts"), "decoded: {enc}");
    assert!(!enc.contains("STALE"), "{enc}");
    let estop = row("EStop");
    assert!(estop.contains("STALE"), "{estop}");
    assert!(estop.contains("Pressed=0"), "{estop}");
}

#[test]
fn monitor_without_a_terminal_says_to_use_once() {
    let log = small_log();
    let out = Command::new(env!("CARGO_BIN_EXE_cangate"))
        .arg("monitor")
        .arg(&log)
        .output()
        .expect("monitor runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("stdout is not a terminal"), "{err}");
    assert!(err.contains("--once"), "{err}");
}

/// tmux on its own server socket, so the test sees no other session.
struct Tmux {
    socket: String,
    session: String,
}

impl Tmux {
    fn cmd(&self, args: &[&str]) -> String {
        let out = Command::new("tmux")
            .args(["-L", &self.socket])
            .args(args)
            .output()
            .expect("tmux runs (install it: apt-get install -y tmux)");
        assert!(
            out.status.success(),
            "tmux {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn screen(&self) -> String {
        self.cmd(&["capture-pane", "-p", "-t", &self.session])
    }

    /// Waits (generously: this is not a timing test) until the screen satisfies `ok`.
    fn wait_for(&self, what: &str, ok: impl Fn(&str) -> bool) -> String {
        let start = Instant::now();
        loop {
            let s = self.screen();
            if ok(&s) {
                return s;
            }
            if start.elapsed() > Duration::from_secs(60) {
                panic!("timed out waiting for {what}; the screen:\n{s}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", &self.session];
        args.extend_from_slice(keys);
        self.cmd(&args);
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .output();
    }
}

#[test]
#[ignore = "needs tmux (apt-get install -y tmux): run by .ci/run"]
fn tmux_monitor_shows_decoded_rows_filters_pauses_and_restores_the_terminal() {
    // A recording of `cangate run` (the demo), converted to a candump log.
    let log = tmp("tmux.log");
    let conv = Command::new(env!("CARGO_BIN_EXE_cangate"))
        .args(["convert", "tests/fixtures/recordings/default-nominal.mcap"])
        .arg(&log)
        .current_dir(root())
        .output()
        .expect("convert");
    assert!(conv.status.success(), "{conv:?}");
    let t = Tmux {
        socket: format!("cangate-it-{}", std::process::id()),
        session: "monitor".into(),
    };
    // After the monitor: its exit code and the terminal's line discipline (raw mode undone:
    // `icanon` and `echo`, not `-icanon` and `-echo`).
    let shell = format!(
        "cd {root} && {bin} monitor {log} --dbc dbc/robot.dbc; echo EXITED:$?; \
         stty -a | tr ' ;' '\\n\\n' | grep -E '^-?(icanon|echo)$' | sed 's/^/MODE:/'; echo CHECKED; sleep 600",
        root = root().display(),
        bin = env!("CARGO_BIN_EXE_cangate"),
        log = log.display()
    );
    t.cmd(&[
        "new-session",
        "-d",
        "-s",
        "monitor",
        "-x",
        "220",
        "-y",
        "50",
        &shell,
    ]);
    let s = t.wait_for("the decoded table", |s| {
        s.contains("Encoder_J1") && s.contains("DriveCmd_J1") && s.contains("Counts_J1=")
    });
    assert!(s.contains("robot: load "), "{s}");
    assert!(s.contains("error frames"), "{s}");
    assert!(s.contains("PosCmd_J1=") && s.contains(" rad"), "{s}");
    assert_eq!(
        t.cmd(&["display", "-p", "-t", "monitor", "#{alternate_on}"])
            .trim(),
        "1"
    );

    t.keys(&["/"]);
    t.keys(&["-l", "Encoder_J"]);
    t.keys(&["Enter"]);
    let s = t.wait_for("only the encoder rows", |s| {
        s.contains("filter: Encoder_J") && !s.contains("DriveCmd_J1")
    });
    let rows: Vec<&str> = s.lines().filter(|l| l.starts_with("robot ")).collect();
    assert!(rows.len() >= 2, "{s}");
    assert!(rows.iter().all(|l| l.contains("Encoder_J")), "{s}");

    t.keys(&["Space"]);
    t.wait_for("the paused marker", |s| s.contains("PAUSED"));

    t.keys(&["q"]);
    let s = t.wait_for("the monitor to exit", |s| s.contains("CHECKED"));
    assert!(s.contains("EXITED:0"), "{s}");
    assert!(s.contains("MODE:icanon") && s.contains("MODE:echo"), "{s}");
    assert!(
        !s.contains("MODE:-icanon") && !s.contains("MODE:-echo"),
        "{s}"
    );
    assert!(!s.contains("Encoder_J1"), "the table is gone: {s}");
    assert_eq!(
        t.cmd(&["display", "-p", "-t", "monitor", "#{alternate_on}"])
            .trim(),
        "0"
    );
    assert_eq!(
        t.cmd(&["display", "-p", "-t", "monitor", "#{cursor_flag}"])
            .trim(),
        "1"
    );
}

/// The terminal goes away under the monitor (its tmux server killed: SIGHUP, the tty at
/// end-of-file): the monitor ends instead of spinning on the dead terminal.
#[test]
#[ignore = "needs tmux (apt-get install -y tmux): run by .ci/run"]
fn tmux_monitor_ends_when_its_terminal_goes_away() {
    let t = Tmux {
        socket: format!("cangate-it-hup-{}", std::process::id()),
        session: "monitor".into(),
    };
    let cmd = format!(
        "{bin} monitor {rec} --dbc {dbc} --rate 4",
        bin = env!("CARGO_BIN_EXE_cangate"),
        rec = root()
            .join("tests/fixtures/recordings/default-nominal.mcap")
            .display(),
        dbc = root().join("dbc/robot.dbc").display()
    );
    t.cmd(&[
        "new-session",
        "-d",
        "-s",
        "monitor",
        "-x",
        "200",
        "-y",
        "50",
        &cmd,
    ]);
    t.wait_for("the table", |s| s.contains("Encoder_J1"));
    let pid: u32 = t
        .cmd(&["display", "-p", "-t", "monitor", "#{pane_pid}"])
        .trim()
        .parse()
        .expect("the pane's pid");
    t.cmd(&["kill-server"]);
    // Generous: not a timing test. Gone, or a zombie nobody reaps, is ended.
    let start = Instant::now();
    let ended = loop {
        let state = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok();
        let alive = state.as_deref().is_some_and(|s| {
            s.rsplit(')')
                .next()
                .and_then(|r| r.split_whitespace().next())
                != Some("Z")
        });
        if !alive {
            break true;
        }
        if start.elapsed() > Duration::from_secs(30) {
            break false;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    if !ended {
        let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
    }
    assert!(
        ended,
        "cangate monitor (pid {pid}) still runs 30 s after its terminal went away"
    );
}
