//! The vcan tier: `cangate stats --bus` and `cangate monitor --once --bus` on real SocketCAN,
//! against frames can-utils sends (`cangen` at fixed IDs and gaps, `cansend`). (A submodule of
//! `vcan`: it shares its helpers and its lock.)

use super::*;

const CANGATE: &str = env!("CARGO_BIN_EXE_cangate");

/// `cangen IFACE -I ID -L 8 -D i -g GAP_MS -n N`: N frames of one ID, GAP_MS apart.
fn cangen(iface: &str, id: &str, gap_ms: u32, n: u32) -> Background {
    Background::spawn(Command::new("cangen").args([
        iface,
        "-I",
        id,
        "-L",
        "8",
        "-D",
        "i",
        "-g",
        &gap_ms.to_string(),
        "-n",
        &n.to_string(),
    ]))
}

/// The `stats --json` entry of `id_hex` on `bus`.
fn entry<'a>(v: &'a serde_json::Value, bus: &str, id_hex: &str) -> &'a serde_json::Value {
    v["buses"]
        .as_array()
        .and_then(|b| b.iter().find(|b| b["bus"] == bus))
        .and_then(|b| b["ids"].as_array())
        .and_then(|ids| ids.iter().find(|e| e["id_hex"] == id_hex))
        .unwrap_or_else(|| panic!("no {bus} {id_hex} in {v}"))
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_stats_counts_and_periods_of_what_cangen_sends() {
    let _g = serial().await;
    let before = raw_listeners("vcan0");
    let stats = Background::spawn(Command::new(CANGATE).args([
        "stats",
        "--bus",
        "vcan0",
        "--duration",
        "4",
        "--json",
    ]));
    wait_for_listener("vcan0", before, WAIT);
    // 0x123 every 10 ms and 0x456 every 20 ms, 1.5 s each, at once.
    let a = cangen("vcan0", "123", 10, 150);
    let b = cangen("vcan0", "456", 20, 75);
    for g in [a, b] {
        let (st, _, err) = g.wait(Duration::from_secs(10));
        assert!(st.success(), "cangen: {err}");
    }
    let (st, out, err) = stats.wait(Duration::from_secs(10));
    assert!(st.success(), "stats: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("stats --json");
    for (id, n, gap_us) in [("123", 150, 10_000.0), ("456", 75, 20_000.0)] {
        let e = entry(&v, "vcan0", id);
        assert_eq!(e["count"], n, "{id}: {e}");
        // The median period is the gap cangen keeps (it sleeps the gap after each frame, so a
        // little more, more still under an emulated CPU).
        let p50 = e["period_us"]["p50"].as_f64().expect("p50");
        assert!(
            (gap_us..=1.25 * gap_us).contains(&p50),
            "{id}: median period {p50} µs, cangen's gap {gap_us} µs: {e}"
        );
        assert!(e["period_us"]["p99"].as_f64() >= Some(p50), "{e}");
    }
    let ids = v["buses"][0]["ids"].as_array().expect("ids");
    assert_eq!(ids.len(), 2, "only what was sent: {v}");
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_stats_monitor_once_shows_a_decoded_dbc_message() {
    let _g = serial().await;
    let dbc = concat!(env!("CARGO_MANIFEST_DIR"), "/dbc/robot.dbc");
    let before = raw_listeners("vcan0");
    let mon = Background::spawn(
        Command::new(CANGATE).args(["monitor", "--once", "--bus", "vcan0", "--dbc", dbc]),
    );
    wait_for_listener("vcan0", before, WAIT);
    // EStop (ID 5): Pressed = 1, PressedInv = 0, AliveCounter = 3, Crc = 0xAB.
    for _ in 0..3 {
        run_tool("cansend", &["vcan0", "005#31000000000000AB"]);
        std::thread::sleep(Duration::from_millis(50));
    }
    let (st, out, err) = mon.wait(Duration::from_secs(10));
    assert!(st.success(), "monitor: {err}");
    let row = out
        .lines()
        .find(|l| l.contains("EStop"))
        .unwrap_or_else(|| panic!("no EStop row in:\n{out}"));
    assert!(
        row.contains("Pressed=1, PressedInv=0, AliveCounter=3, Crc=171"),
        "{row}"
    );
    assert!(row.contains("31 00 00 00 00 00 00 AB"), "{row}");
    // bus, ID, name, count: the three frames sent.
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(
        cols.get(..4),
        Some(&["vcan0", "005", "EStop", "3"][..]),
        "{row}"
    );
}
