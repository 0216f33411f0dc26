//! `run --zenoh` (src/app/zenoh.rs, feature `zenoh`): the usage rules in every build, and
//! what reaches a Zenoh peer nobody here wrote: the Python `eclipse-zenoh` client
//! (tests/python/zenoh_client.py, which decodes the CDR and computes the type hashes itself).
//!
//! The tests that need a binary built with the feature take it from `CANGATE_ZENOH_BIN`
//! (.ci/run builds one, so that the test binary itself stays the default build's), else from
//! this build when it has the feature; without either they are ignored.

use std::path::Path;
use std::process::Command;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

/// A cangate built with the `zenoh` feature.
fn zenoh_bin() -> String {
    match std::env::var("CANGATE_ZENOH_BIN") {
        Ok(b) => b,
        Err(_) if cfg!(feature = "zenoh") => CANGATE.to_string(),
        Err(_) => panic!(
            "needs a cangate built with `--features zenoh`: set CANGATE_ZENOH_BIN to one, or \
             run the tests with --features zenoh"
        ),
    }
}

#[test]
fn zenoh_endpoints_need_zenoh() {
    let out = Command::new(CANGATE)
        .args([
            "run",
            "--zenoh-connect",
            "tcp/127.0.0.1:7447",
            "--no-record",
        ])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--zenoh"));
}

#[cfg(not(feature = "zenoh"))]
#[test]
fn zenoh_in_a_build_without_the_feature_is_a_clear_error() {
    let d = tempfile::tempdir().expect("tempdir");
    let rec = d.path().join("run.mcap");
    let out = Command::new(CANGATE)
        .args(["run", "--zenoh", "--duration", "1", "--record"])
        .arg(&rec)
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("built without the zenoh feature") && err.contains("--features zenoh"),
        "{err}"
    );
    assert!(!rec.exists(), "nothing is recorded after bad usage");
}

#[test]
fn without_zenoh_the_summary_has_no_zenoh_key() {
    let _g = crate::resim::live_runs();
    let d = tempfile::tempdir().expect("tempdir");
    let summary = d.path().join("s.json");
    let out = Command::new(CANGATE)
        .args(["run", "--duration", "0.3", "--no-record", "--summary-json"])
        .arg(&summary)
        .output()
        .expect("runs");
    // Over before the drives are enabled (exit 1, not started): the summary is written.
    assert!(out.status.code().is_some());
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&summary).expect("summary")).expect("JSON");
    assert!(v.get("live").is_some(), "{v}");
    assert!(v.get("zenoh").is_none(), "{v}");
    assert!(!String::from_utf8_lossy(&out.stdout).contains("zenoh"));
}

/// A config file beside the built-in one (its DBC found through an absolute path) with
/// `zenoh_table` as its `[zenoh]` table.
fn config_with(dir: &Path, name: &str, zenoh_table: &str) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("config/gateway.toml")).expect("config");
    let dbc = root.join("dbc/robot.dbc");
    let text = text.replace(
        "\"../dbc/robot.dbc\"",
        &format!("{:?}", dbc.display().to_string()),
    );
    let p = dir.join(name);
    std::fs::write(&p, format!("{text}\n[zenoh]\n{zenoh_table}\n")).expect("write");
    p
}

#[test]
#[cfg_attr(
    not(feature = "zenoh"),
    ignore = "needs a zenoh build: CANGATE_ZENOH_BIN, as .ci/run sets it"
)]
fn zenoh_bin_bad_settings_are_bad_usage_naming_the_key() {
    let d = tempfile::tempdir().expect("tempdir");
    for (table, flag, want) in [
        ("namespace = 'a b'", None, "zenoh.namespace"),
        (
            "signals = ['NoSuchMessage']",
            None,
            "no message 'NoSuchMessage'",
        ),
        ("", Some("nonsense"), "--zenoh-connect 'nonsense'"),
    ] {
        let cfg = config_with(d.path(), "g.toml", table);
        let mut c = Command::new(zenoh_bin());
        c.args(["run", "--zenoh", "--no-record", "--config"])
            .arg(&cfg);
        if let Some(f) = flag {
            c.args(["--zenoh-connect", f]);
        }
        let out = c.output().expect("runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{table}: {err}");
        assert!(err.contains(want), "{table}: {err}");
    }
}

/// A free TCP port on loopback (free when asked; nothing else here takes ports by number).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// The run's exit code, stdout and summary, waited for at most a minute.
fn finish(child: std::process::Child, summary: &Path) -> (Option<i32>, String, serde_json::Value) {
    let (code, out) = crate::live::finish(child);
    let v = serde_json::from_slice(&std::fs::read(summary).expect("the summary")).expect("JSON");
    (code, out, v)
}

/// Starts `cangate run --zenoh` with `args` and waits for its `zenoh: /NS zid Z` line.
fn start(args: &[&str], summary: &Path) -> (std::process::Child, String) {
    use std::io::BufRead;
    let mut child = Command::new(zenoh_bin())
        .args(["run", "--zenoh"])
        .args(args)
        .arg("--summary-json")
        .arg(summary)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("cangate starts");
    let mut lines = std::io::BufReader::new(child.stderr.take().expect("stderr")).lines();
    let mut seen = Vec::new();
    let line = loop {
        match lines.next() {
            Some(Ok(l)) if l.starts_with("zenoh: ") => break l,
            Some(Ok(l)) => seen.push(l),
            _ => panic!("no `zenoh: …` line on stderr: {seen:?}"),
        }
    };
    std::thread::spawn(move || for _ in lines {});
    (child, line)
}

#[test]
#[cfg_attr(
    not(feature = "zenoh"),
    ignore = "needs a zenoh build: CANGATE_ZENOH_BIN, as .ci/run sets it"
)]
fn zenoh_bin_with_no_peer_publishes_and_the_run_ends_as_without() {
    let _g = crate::resim::live_runs();
    let d = tempfile::tempdir().expect("tempdir");
    let summary = d.path().join("s.json");
    let (child, line) = start(&["--duration", "3", "--no-record"], &summary);
    let (code, out, v) = finish(child, &summary);
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("  no stops"), "{out}");
    let z = &v["zenoh"];
    assert_eq!(z["namespace"], "gateway", "{z}");
    assert_eq!(
        line,
        format!("zenoh: /gateway zid {}", z["zid"].as_str().expect("zid"))
    );
    // 2.5 s of joint states at 50 Hz once running, and the state at least once a second.
    assert!(z["published"].as_u64() >= Some(100), "{z}");
    assert_eq!(z["errors"], 0, "{z}");
    assert!(z["dropped"].is_u64(), "{z}");
    let want = format!(
        "zenoh /gateway (zid {}): {} samples published, {} dropped by the zenoh queue, 0 refused \
         by zenoh",
        z["zid"].as_str().unwrap_or(""),
        z["published"],
        z["dropped"]
    );
    assert!(out.contains(&want), "no `{want}` in {out}");
}

#[test]
#[ignore = "needs python3 with eclipse-zenoh and mcap (pip) and a zenoh build (CANGATE_ZENOH_BIN, or \
            --features zenoh): .ci/run runs it with --ignored python_"]
fn python_zenoh_peer_decodes_joint_states_and_losing_it_never_stops_the_loop() {
    use std::process::Stdio;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let client = root.join("tests/python/zenoh_client.py");
    let loaded = cangate::config::load(&root.join("config/gateway.toml")).expect("config");
    let joints: Vec<String> = loaded.file.joints.iter().map(|j| j.name.clone()).collect();
    let _g = crate::resim::live_runs();
    let d = tempfile::tempdir().expect("tempdir");
    let summary = d.path().join("s.json");
    let rec = d.path().join("run.mcap");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let rec_arg = rec.display().to_string();
    let (child, _) = start(
        &[
            "--config",
            "config/gateway.toml",
            "--zenoh-listen",
            &endpoint,
            "--duration",
            "7",
            "--record",
            &rec_arg,
        ],
        &summary,
    );
    // A first peer subscribes and is killed mid-run (its TCP link just goes away).
    let mut victim = Command::new("python3")
        .arg(&client)
        .args(["listen", &endpoint, "gateway", "60"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    {
        use std::io::BufRead;
        let err = victim.stderr.take().expect("stderr");
        let first = std::io::BufReader::new(err).lines().next();
        assert!(
            matches!(&first, Some(Ok(l)) if l == "subscribed"),
            "the Python client did not subscribe (pip install eclipse-zenoh): {first:?}"
        );
    }
    std::thread::sleep(std::time::Duration::from_millis(500));
    victim.kill().expect("kill");
    let _ = victim.wait();
    // A second one listens for 3 s.
    let py = Command::new("python3")
        .arg(&client)
        .args(["listen", &endpoint, "gateway", "3"])
        .output()
        .expect("python3 runs");
    let (code, out, v) = finish(child, &summary);
    assert!(
        py.status.success(),
        "the Python client failed: {}",
        String::from_utf8_lossy(&py.stderr)
    );
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains("  no stops"),
        "losing a peer caused a stop: {out}"
    );
    let samples = d.path().join("samples.json");
    std::fs::write(&samples, &py.stdout).expect("write");
    let check = Command::new("python3")
        .arg(&client)
        .arg("check")
        .arg(&samples)
        .arg(&rec)
        .arg("gateway")
        .output()
        .expect("python3 runs");
    assert!(
        check.status.success(),
        "the check failed: {}",
        String::from_utf8_lossy(&check.stderr)
    );
    let f: serde_json::Value = serde_json::from_slice(&check.stdout).expect("findings");
    let z = &v["zenoh"];
    assert_eq!(f["zid"], z["zid"], "{f}");
    let n = f["joint_states"].as_u64().unwrap_or(0);
    // 3 s at 50 Hz, less the client's start-up.
    assert!(n >= 50, "{f}");
    assert_eq!(f["matched"], n, "{f}");
    assert_eq!(f["names"], serde_json::json!(joints), "{f}");
    assert!(z["published"].as_u64() >= Some(n), "{z}");
    assert_eq!(z["errors"], 0, "{z}");
    let states = f["states"].as_array().expect("states");
    assert!(
        states
            .iter()
            .any(|s| s["phase"].is_string() && s["safety"].is_string()),
        "{f}"
    );
    assert!(
        f["safety"].as_array().is_some_and(Vec::is_empty),
        "no stop: {f}"
    );
    assert_eq!(
        f["hashes"]["sensor_msgs/msg/JointState"],
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    );
    assert!(
        f["alive_after"].as_array().is_some_and(|a| a.len() >= 4),
        "the node and its publishers are alive while it runs: {f}"
    );
}

#[test]
fn fleet_in_a_build_without_the_feature_is_a_clear_error() {
    if cfg!(feature = "zenoh") {
        return;
    }
    let out = Command::new(CANGATE)
        .args(["fleet", "--wait", "0"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("built without the zenoh feature"));
}

#[test]
#[cfg_attr(
    not(feature = "zenoh"),
    ignore = "needs a zenoh build: CANGATE_ZENOH_BIN, as .ci/run sets it"
)]
fn zenoh_bin_fleet_lists_two_gateways_under_their_namespaces() {
    let _g = crate::resim::live_runs();
    let d = tempfile::tempdir().expect("tempdir");
    let mut runs = Vec::new();
    let mut endpoints = Vec::new();
    for ns in ["arm1", "arm2"] {
        let cfg = config_with(
            d.path(),
            &format!("{ns}.toml"),
            &format!("namespace = '{ns}'"),
        );
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let summary = d.path().join(format!("{ns}.json"));
        let cfg_arg = cfg.display().to_string();
        let (child, line) = start(
            &[
                "--config",
                &cfg_arg,
                "--zenoh-listen",
                &endpoint,
                "--duration",
                "4",
                "--no-record",
            ],
            &summary,
        );
        assert!(line.starts_with(&format!("zenoh: /{ns} zid ")), "{line}");
        runs.push((child, summary, line));
        endpoints.push(endpoint);
    }
    // Both are past their start-up (0.5 s) and have published a state.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let out = Command::new(zenoh_bin())
        .args([
            "fleet",
            "--wait",
            "1.5",
            "--connect",
            &endpoints[0],
            "--connect",
            &endpoints[1],
        ])
        .output()
        .expect("fleet runs");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    for (child, summary, line) in runs {
        let (code, run_out, _) = finish(child, summary.as_path());
        assert!(code.is_some(), "{run_out}");
        let zid = line.rsplit(' ').next().unwrap_or("");
        let ns = line
            .strip_prefix("zenoh: /")
            .and_then(|l| l.split(' ').next())
            .unwrap_or("");
        let want = format!("/{ns}  zid {zid}  phase ");
        assert!(
            text.lines()
                .any(|l| l.starts_with(&want) && l.contains("  safety ")),
            "no `{want}…` line in {text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    assert_eq!(out.status.code(), Some(0), "{text}");
    assert!(text.ends_with("2 robots\n"), "{text}");
}
