//! `cangate report`: a live run's recording gives an HTML page and a JSON twin whose numbers
//! agree with the run's own summary (max and RMS tracking error, the stop and its cause),
//! byte for byte the same on a second report; a raw-bus recording gives a reduced report that
//! says what is missing; bad files are clear errors. The Chromium test renders the page.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cangate-it-report-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d.join(name)
}

fn cangate(args: &[&str]) -> Output {
    Command::new(CANGATE)
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run cangate")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A 2 s live run of the default demo with an E-stop at 1 s, recorded, with its summary.
fn estop_run(name: &str) -> (PathBuf, serde_json::Value) {
    let _one = crate::resim::live_runs();
    let rec = tmp(&format!("{name}.mcap"));
    let sum = tmp(&format!("{name}.summary.json"));
    let out = cangate(&[
        "run",
        "--duration",
        "2",
        "--fault",
        "estop@1",
        "--record",
        s(&rec),
        "--summary-json",
        s(&sum),
    ]);
    assert!(
        out.status.code().is_some_and(|c| c != 1 && c != 2),
        "{:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = serde_json::from_slice(&std::fs::read(&sum).expect("summary")).expect("json");
    (rec, summary)
}

fn report(rec: &Path, html: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["report", s(rec), "-o", s(html)];
    args.extend_from_slice(extra);
    cangate(&args)
}

fn json_of(html: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(html.with_extension("json")).expect("report.json"))
        .expect("the JSON parses")
}

#[test]
fn a_report_agrees_with_the_runs_summary_and_is_byte_identical() {
    let (rec, summary) = estop_run("estop");
    let (h1, h2) = (tmp("one.html"), tmp("two.html"));
    for h in [&h1, &h2] {
        let out = report(&rec, h, &[]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let r = json_of(&h1);
    assert_eq!(r["tracking_max_rad"], summary["tracking_max_rad"], "{r}");
    assert_eq!(r["tracking_rms_rad"], summary["tracking_rms_rad"], "{r}");
    let stops = r["stops"].as_array().expect("stops");
    let want = summary["stops"].as_array().expect("summary stops");
    assert_eq!(stops.len(), want.len(), "{r}");
    assert_eq!(stops.len(), 1, "one E-stop: {r}");
    for (a, b) in stops.iter().zip(want) {
        assert_eq!(a["cause"], b["cause"]);
        assert_eq!(a["class"], b["class"]);
        assert_eq!(a["category"], b["category"]);
    }
    assert_eq!(stops[0]["class"], "estop");
    assert!(
        r["lateness"]["samples"].as_u64().is_some_and(|n| n > 100),
        "{r}"
    );
    assert!(
        r["buses"]["robot"]["rx"].as_u64().is_some_and(|n| n > 1000),
        "{r}"
    );
    assert!(r["missing"].as_array().is_some_and(Vec::is_empty), "{r}");
    // Every tick is in the timing histograms, the run's last partial second too (the loop
    // records its figures once a second and once more at the end).
    let ticks = r["ticks"].as_u64().expect("ticks");
    assert!(ticks > 1000, "{r}");
    assert_eq!(
        r["lateness"]["samples"].as_u64(),
        Some(ticks),
        "{}",
        r["lateness"]
    );
    // The compute time counts the ticks that followed the trajectory; both histograms are the
    // run's whole, as the summary's figures are.
    for (h, s) in [("lateness", "jitter_us"), ("compute", "compute_us")] {
        for q in ["p50", "p99", "max"] {
            assert_eq!(
                r[h][format!("{q}_us")],
                summary[s][q],
                "{h} {q}: {} vs the summary's {}",
                r[h],
                summary[s]
            );
        }
    }
    // The position curves, reference and actual per joint, decimated as plotted.
    let joints = r["joints"].as_array().expect("joints");
    let curves = r["curves"].as_array().expect("curves");
    assert_eq!(curves.len(), joints.len(), "{r}");
    let duration = r["duration_s"].as_f64().expect("duration");
    for (c, j) in curves.iter().zip(joints) {
        assert_eq!(&c["joint"], j);
        for k in ["reference", "position"] {
            let pts = c[k].as_array().expect("points");
            assert!(
                (1000..=1601).contains(&pts.len()),
                "{j} {k}: {} points",
                pts.len()
            );
            let t: Vec<f64> = pts.iter().filter_map(|p| p[0].as_f64()).collect();
            assert_eq!(t.len(), pts.len());
            assert!(
                t.windows(2).all(|w| w[0] <= w[1]),
                "{j} {k}: times out of order"
            );
            assert!(t[0] >= 0.0 && t[t.len() - 1] <= duration + 1e-9, "{j} {k}");
            assert!(
                pts.iter()
                    .all(|p| p[1].as_f64().is_some_and(f64::is_finite))
            );
        }
    }
    // Same recording, same bytes (the two outputs differ only in their names).
    let read = |p: &Path| std::fs::read(p).expect("read");
    assert_eq!(read(&h1), read(&h2), "the HTML differs between two reports");
    assert_eq!(
        read(&h1.with_extension("json")),
        read(&h2.with_extension("json")),
        "the JSON differs between two reports"
    );
    let html = String::from_utf8(read(&h1)).expect("utf-8");
    assert!(html.contains("<svg") && html.contains("estop: estop (EStop) pressed"));
    for banned in ["<script", "http://", "https://", "<link", "<img"] {
        let outside_svg_ns = html.replace("http://www.w3.org/2000/svg", "");
        assert!(!outside_svg_ns.contains(banned), "the page holds {banned}");
    }
}

#[test]
fn a_raw_bus_recording_gives_a_reduced_report_naming_what_is_missing() {
    let log = tmp("raw.log");
    let lines: String = (0..200)
        .map(|i| {
            format!(
                "({}.{:06}) can0 123#DEADBEEF\n",
                i / 100,
                (i % 100) * 10_000
            )
        })
        .collect();
    std::fs::write(&log, lines).expect("write log");
    let mcap = tmp("raw.mcap");
    let out = cangate(&["convert", s(&log), s(&mcap)]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let html = tmp("raw.html");
    let out = report(&mcap, &html, &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = json_of(&html);
    let missing = r["missing"].to_string();
    assert!(missing.contains("no gateway channels"), "{missing}");
    assert!(missing.contains("no bit rate"), "{missing}");
    assert_eq!(r["buses"]["can0"]["rx"], 200, "{r}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("missing: no gateway channels"));
    // --iso9283 needs the config the recording does not carry: bad input.
    let out = report(&mcap, &html, &["--iso9283"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--iso9283 needs the recording's config")
    );
}

#[test]
fn bad_inputs_are_clear_errors_and_never_a_panic() {
    let text = tmp("not.mcap");
    std::fs::write(&text, "hello\n").expect("write");
    let html = tmp("bad.html");
    let out = report(&text, &html, &[]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not.mcap") && err.contains("not an MCAP"),
        "{err}"
    );
    // The output is the input: refused before anything is written.
    let out = report(&text, &text, &[]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read(&text).expect("read"), b"hello\n");
    // A cut recording: what reads is reported, the damage named, exit 1.
    let (rec, _) = estop_run("cut");
    let bytes = std::fs::read(&rec).expect("read");
    for keep in [8, bytes.len() / 2, bytes.len() - 7] {
        let cut = tmp("cut-part.mcap");
        std::fs::write(&cut, &bytes[..keep]).expect("write");
        let out = report(&cut, &html, &[]);
        assert_eq!(out.status.code(), Some(1), "cut at {keep}: {:?}", out);
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("damaged"),
            "{out:?}"
        );
        assert!(
            json_of(&html)["damage_count"]
                .as_u64()
                .is_some_and(|n| n > 0)
        );
    }
    // --iso9283 on the default demo (no dwells): bad input naming why.
    let out = report(&rec, &html, &["--iso9283"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("dwells"),
        "{out:?}"
    );
}

/// Renders the report in headless Chromium and checks the screenshot is a real rendering:
/// most of the page is white, but the figures put many pixels of several colours on it.
#[test]
#[ignore = "needs chromium: run by .ci/run"]
fn chromium_the_report_renders_with_its_figures() {
    let (rec, _) = estop_run("chromium");
    let html = tmp("chromium.html");
    let out = report(&rec, &html, &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let png = tmp("chromium.png");
    let profile = tmp("chromium-profile");
    let out = Command::new("chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
        ])
        .arg(format!("--user-data-dir={}", s(&profile)))
        .arg(format!("--screenshot={}", s(&png)))
        .arg("--window-size=1200,3000")
        .arg(format!("file://{}", s(&html)))
        .output()
        .unwrap_or_else(|e| panic!("chromium: {e}; install it: apt-get install -y chromium"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&png).expect("the screenshot"),
    ));
    let mut reader = decoder.read_info().expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("a frame");
    assert_eq!((info.width, info.height), (1200, 3000));
    let channels = info.color_type.samples();
    let mut non_white = 0usize;
    let (mut blue, mut orange, mut red_shade) = (0usize, 0usize, 0usize);
    for px in buf[..info.buffer_size()].chunks(channels) {
        let (r, g, b) = (i32::from(px[0]), i32::from(px[1]), i32::from(px[2]));
        if r < 245 || g < 245 || b < 245 {
            non_white += 1;
        }
        // The plots' first two line colours and the latched shading.
        if (r - 31).abs() < 40 && (g - 119).abs() < 40 && (b - 180).abs() < 40 {
            blue += 1;
        }
        if (r - 255).abs() < 30 && (g - 127).abs() < 40 && (b - 14).abs() < 50 {
            orange += 1;
        }
        if r > 230 && (g - 220).abs() < 25 && (b - 220).abs() < 25 && r - g > 10 {
            red_shade += 1;
        }
    }
    let total = (info.width * info.height) as usize;
    assert!(non_white > total / 50, "non-white {non_white} of {total}");
    // Each joint's panel draws its first curve (blue) across the plot's width, about 1000 px
    // at 1200 px: at least one such curve, whatever the antialiasing leaves of its pure colour
    // (1746 and over 2000 blue pixels seen on two machines).
    assert!(
        blue > 1000 && orange > 500 && red_shade > 10_000,
        "blue {blue}, orange {orange}, shade {red_shade}"
    );
}
