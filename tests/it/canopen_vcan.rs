//! `config/examples/canopen6.toml` as two processes (`cangate run` + `cangate sim`) on vcan0,
//! gentle for qemu TCG, and candump's capture checked against docs/drives.md ("CiA 402"): the
//! start-up SDOs of every node (NMT pre-operational, heartbeats, 0x6007, the PDO mapping,
//! 0x60C2, 0x6060 and its read-back, 0x6076), NMT start, the 0x06 → 0x07 → 0x0F enable through
//! RPDO1, the TPDOs after SYNC, one SYNC per cycle, the gateway's heartbeat, and the final
//! disable. The expected bytes are put together here from the documented facts, never by
//! calling the codec. And python `canopen` (pip) as the master of one simulated drive
//! (tests/python/canopen_master.py). (A submodule of `vcan_drives.rs`: its capture helpers.)

use super::*;

/// The example made gentle for qemu TCG as `odrive_stand` is: vcan0, real-time off, 50 Hz
/// (0x60C2 = 20 ms), the drives' heartbeat at 1 s and their consumer time of the gateway's 3 s,
/// streams stale after 2 s, 25 late ticks or a 2 s stall for an overrun stop, the acceleration
/// limits 10× (the TPDOs arrive with TCG's jitter), physics at 1 kHz.
fn canopen6() -> TempConfig {
    TempConfig::new(
        "config/examples/canopen6.toml",
        &[
            ("interface = \"sim\"", "interface = \"vcan0\""),
            ("control_rate_hz = 400.0", "control_rate_hz = 50.0"),
            ("enabled = true", "enabled = false"),
            ("watchdog_ms = 100.0", "watchdog_ms = 3000.0"),
            ("heartbeat_ms = 100", "heartbeat_ms = 1000"),
            ("acceleration_rad_s2 = 20.0", "acceleration_rad_s2 = 200.0"),
            (
                "healthy_interval_ms = 500.0",
                "healthy_interval_ms = 500.0\nfreshness_factor = 3.0\n\
                 freshness_floor_ms = 2000.0\nfreshness_ceiling_ms = 4000.0",
            ),
            (
                "collision_threshold_nm = [20.0, 20.0, 15.0, 6.0, 6.0, 6.0]",
                "collision_threshold_nm = [200.0, 200.0, 200.0, 50.0, 50.0, 50.0]\n\n\
                 [safety.supervisor]\noverrun_count = 25\noverrun_tolerance_ms = 2000.0\n\n\
                 [sim]\nphysics_hz = 1000.0",
            ),
        ],
    )
}

/// An expedited SDO download to `node`: `0x20 | (4 − n) << 2 | 0b11`, index LE, sub, data.
fn sdo_write(node: u32, index: u16, sub: u8, v: &[u8]) -> (CanId, Vec<u8>) {
    let mut d = vec![0x20 | (((4 - v.len()) as u8) << 2) | 0b11];
    d.extend_from_slice(&index.to_le_bytes());
    d.push(sub);
    d.extend_from_slice(v);
    d.resize(8, 0);
    (std_id(0x600 + node), d)
}

fn check_node(c: &Capture, node: u32) {
    let who = format!("CiA 402 node {node}");
    let want = |what: &str, (id, d): (CanId, Vec<u8>)| c.first(what, is(id, &d));
    let pre_op = c.first("NMT pre-operational", is(std_id(0), &[0x80, node as u8]));
    let steps = [
        (
            "0x1017 = 1000 ms",
            sdo_write(node, 0x1017, 0, &1000u16.to_le_bytes()),
        ),
        (
            "0x1016:01 = node 0x7F, 3000 ms",
            sdo_write(node, 0x1016, 1, &((0x7Fu32 << 16) | 3000).to_le_bytes()),
        ),
        (
            "0x6007 = 1",
            sdo_write(node, 0x6007, 0, &1i16.to_le_bytes()),
        ),
        (
            "RPDO1 disabled",
            sdo_write(node, 0x1400, 1, &((0x200 + node) | 1 << 31).to_le_bytes()),
        ),
        ("RPDO1 on SYNC", sdo_write(node, 0x1400, 2, &[1])),
        ("0x1600:00 = 0", sdo_write(node, 0x1600, 0, &[0])),
        (
            "0x1600:01 = controlword",
            sdo_write(node, 0x1600, 1, &0x6040_0010u32.to_le_bytes()),
        ),
        (
            "0x1600:02 = target position",
            sdo_write(node, 0x1600, 2, &0x607A_0020u32.to_le_bytes()),
        ),
        ("0x1600:00 = 2", sdo_write(node, 0x1600, 0, &[2])),
        (
            "RPDO1 enabled",
            sdo_write(node, 0x1400, 1, &(0x200 + node).to_le_bytes()),
        ),
        (
            "0x1A00:01 = statusword",
            sdo_write(node, 0x1A00, 1, &0x6041_0010u32.to_le_bytes()),
        ),
        (
            "0x1A00:02 = position actual",
            sdo_write(node, 0x1A00, 2, &0x6064_0020u32.to_le_bytes()),
        ),
        (
            "TPDO1 enabled",
            sdo_write(node, 0x1800, 1, &(0x180 + node).to_le_bytes()),
        ),
        ("0x60C2:01 = 20", sdo_write(node, 0x60C2, 1, &[20])),
        (
            "0x60C2:02 = -3",
            sdo_write(node, 0x60C2, 2, &(-3i8).to_le_bytes()),
        ),
        ("0x6060 = 8", sdo_write(node, 0x6060, 0, &[8])),
    ];
    let mut order = vec![("NMT pre-operational", pre_op)];
    for (what, f) in steps {
        order.push((what, want(what, f)));
    }
    let read = c.first(
        "0x6061 read",
        is(std_id(0x600 + node), &[0x40, 0x61, 0x60, 0, 0, 0, 0, 0]),
    );
    let shows = c.first(
        "0x6061 shows 8",
        is(std_id(0x580 + node), &[0x4F, 0x61, 0x60, 0, 8, 0, 0, 0]),
    );
    let rated: u32 = if node <= 3 { 600 } else { 200 };
    let mut r = vec![0x43, 0x76, 0x60, 0];
    r.extend_from_slice(&rated.to_le_bytes());
    let torque = c.first("0x6076 answered", is(std_id(0x580 + node), &r));
    let start = c.first("NMT start", is(std_id(0), &[0x01, node as u8]));
    let operational = c.first_after(
        start,
        "heartbeat operational",
        is(std_id(0x700 + node), &[0x05]),
    );
    order.extend([
        ("0x6061 read", read),
        ("0x6061 shows 8", shows),
        ("0x6076 answered", torque),
        ("NMT start", start),
        ("heartbeat operational", operational),
    ]);
    c.in_order(&who, &order);
    // The enable: controlword 0x06, 0x07, 0x0F in RPDO1 (6 bytes), then a TPDO in operation
    // enabled (statusword & 0x6F = 0x27), and the last RPDO disables (0x00).
    let rpdo = move |cw: u16| {
        move |f: &Frame| {
            f.id() == std_id(0x200 + node)
                && f.data().len() == 6
                && f.data()[..2] == cw.to_le_bytes()
        }
    };
    let shutdown = c.first("controlword 0x06", rpdo(0x06));
    let switch_on = c.first_after(shutdown, "controlword 0x07", rpdo(0x07));
    let enable = c.first_after(switch_on, "controlword 0x0F", rpdo(0x0F));
    let enabled = c.first_after(enable, "TPDO1 in operation enabled", move |f| {
        f.id() == std_id(0x180 + node)
            && f.data().len() == 6
            && u16::from_le_bytes([f.data()[0], f.data()[1]]) & 0x6F == 0x27
    });
    let last = c.last("RPDO1", move |f| f.id() == std_id(0x200 + node));
    c.in_order(
        &who,
        &[
            ("heartbeat operational", operational),
            ("controlword 0x06", shutdown),
            ("controlword 0x07", switch_on),
            ("controlword 0x0F", enable),
            ("operation enabled", enabled),
            ("the last RPDO1", last),
        ],
    );
    assert_eq!(
        c.0[last].data()[..2],
        [0, 0],
        "{who}: the last RPDO1 is not a disable"
    );
    // The CSP targets: increments = q · 16384 · 100 / 2π; the demo stays within ±3.1 rad and
    // moves every joint by 0.3 rad at least.
    let per_rad = 16384.0 * 100.0 / std::f64::consts::TAU;
    let mut lo = f64::MAX;
    let mut hi = f64::MIN;
    for f in c.all(rpdo(0x0F)) {
        let d = f.data();
        let q = f64::from(i32::from_le_bytes([d[2], d[3], d[4], d[5]])) / per_rad;
        assert!(q.abs() <= 3.1, "{who}: {f:?} commands {q} rad");
        lo = lo.min(q);
        hi = hi.max(q);
    }
    assert!(hi - lo > 0.3, "{who}: the targets span only {lo}..{hi} rad");
}

/// The gateway may start before `cangate sim` listens: its first SDOs then go unheard, and the
/// drives' boot-ups restart the start-up (docs/drives.md, "Start-up"); the checks take the
/// first of each frame, so a repeated start-up still has to be in order.
#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_canopen6_two_process_run_sends_the_documented_frames() {
    let _g = serial().await;
    let cfg = canopen6();
    // The start-up (25 SDOs a node, one per 20 ms) and the demo's 6 s.
    let c = Capture(run_checked(&cfg, "vcan0", 12).await);
    assert!(c.0.iter().all(|f| !f.is_fd() && !f.id().is_extended()));
    for node in 1..=6 {
        check_node(&c, node);
    }
    // One SYNC per cycle (50 Hz) and the gateway's heartbeat every second.
    let syncs = c
        .all(|f| f.id() == std_id(0x080) && f.data().is_empty())
        .len();
    assert!(
        (300..=700).contains(&syncs),
        "{syncs} SYNCs in 12 s at 50 Hz"
    );
    let hb = c.all(is(std_id(0x77F), &[0x05])).len();
    assert!((8..=14).contains(&hb), "{hb} gateway heartbeats in 12 s");
}

/// python `canopen` (pip; an implementation nobody here wrote) as the CANopen master of node 1
/// of `cangate sim` with canopen6's drives on vcan0 (tests/python/canopen_master.py, its object
/// dictionary built there from CiA 301 / 402): NMT and the heartbeat's state, expedited SDO
/// download and upload (0x1017, 0x6060 / 0x6061, the statusword), a segmented upload (0x1008,
/// the 31-byte device name) and a segmented download read back (0x2100), the abort of an object
/// the drive lacks, and TPDO1 mapped by the library over SDO, sent after each of its SYNCs and
/// decoded by its PDO map. The expected values are the simulated drive's documented ones
/// (docs/drives.md, "CiA 402"), written out here.
#[tokio::test]
#[ignore = "needs vcan0 and python3 with canopen: run tests/vm/run"]
async fn vcan_python_canopen_master_configures_and_reads_a_simulated_drive() {
    let _g = serial().await;
    let cfg = TempConfig::new(
        "config/examples/canopen6.toml",
        &[
            ("enabled = true", "enabled = false"),
            (
                "collision_threshold_nm = [20.0, 20.0, 15.0, 6.0, 6.0, 6.0]",
                "collision_threshold_nm = [20.0, 20.0, 15.0, 6.0, 6.0, 6.0]\n\n\
                 [sim]\nphysics_hz = 1000.0",
            ),
        ],
    );
    let mut sim = Command::new(CANGATE);
    sim.arg("sim")
        .arg("--config")
        .arg(&cfg.0)
        .args(["--bus", "vcan0"]);
    let sim = listening("vcan0", &mut sim);
    let mut py = Command::new("python3");
    py.arg(repo("tests/python/canopen_master.py"))
        .args(["vcan0", "1"]);
    let (st, out, err) = Background::spawn(&mut py).wait(Duration::from_secs(120));
    let (sst, so, se) = sim.terminate(Duration::from_secs(20));
    let all = format!("python ({st}):\n{out}\n{err}\nsim ({sst}):\n{so}\n{se}");
    assert!(
        st.success(),
        "{all}\n(pip install canopen for the host's python3)"
    );
    eprintln!("{out}");
    let got: std::collections::HashMap<&str, &str> =
        out.lines().filter_map(|l| l.split_once(' ')).collect();
    let want = |k: &str| {
        *got.get(k)
            .unwrap_or_else(|| panic!("python printed no `{k}`:\n{all}"))
    };
    assert_eq!(want("heartbeat_ms"), "100", "{all}");
    assert_eq!(want("nmt_before"), "PRE-OPERATIONAL", "{all}");
    assert_eq!(want("mode_display"), "8", "{all}");
    // Switch on disabled, remote (bit 9): 0x0250.
    assert_eq!(want("statusword"), "0x250", "{all}");
    assert_eq!(
        want("device_name"),
        "cangate simulated CiA 402 drive",
        "{all}"
    );
    assert_eq!(want("user_string"), "written by python canopen", "{all}");
    // "Object does not exist in the object dictionary" (CiA 301).
    assert_eq!(want("abort"), "0x6020000", "{all}");
    assert_eq!(want("nmt_after"), "OPERATIONAL", "{all}");
    assert_eq!(want("tpdo_received"), "3", "one TPDO per SYNC:\n{all}");
    assert_eq!(want("tpdo_statusword"), "0x250", "{all}");
    // Joint 1 (the base's yaw, limp and level) stays near 0: the TPDO's position and an SDO
    // read right after it within 0.1 rad (16384 · 100 increments per turn).
    let per_rad = 16384.0 * 100.0 / std::f64::consts::TAU;
    let pdo: f64 = want("tpdo_position").parse().expect("a number");
    let sdo: f64 = want("position_sdo").parse().expect("a number");
    assert!(
        (pdo - sdo).abs() < 0.1 * per_rad && pdo.abs() < std::f64::consts::PI * per_rad,
        "{all}"
    );
}
