//! Every profile's sequences on the wire: for each of MyActuator, RobStride, CubeMars, moteus
//! and ODrive, `cangate run` and `cangate sim` as two processes on one vcan interface, and
//! candump's capture checked byte for byte against docs/drives.md: the start-up writes, the
//! enable, the motion commands' fields, the disable, and the drive's answers to them. (The
//! Damiao pair is checked in the parent module, `vcan_profiles.rs`.) The expected bytes are
//! put together here from the documented facts (IDs, command codes, scalings, the fixtures'
//! gains), never by calling a codec.
//!
//! Also the ODrive's watchdog over real sockets: `kill -9` of the gateway, and the simulated
//! axes report WATCHDOG_TIMER_EXPIRED and IDLE in their heartbeats.
//!
//! Fixtures: `tests/fixtures/profiles/<profile>-vcan.toml` (two joints, gentle for qemu TCG as
//! damiao-two-link-vcan.toml says), and `config/examples/odrive-stand.toml` with the edits of
//! [`odrive_stand`].

use super::*;

// ---------------------------------------------------------------------------------------------
// Independent arithmetic (docs/drives.md)
// ---------------------------------------------------------------------------------------------

/// MIT packing, docs/drives.md "MIT packing": `u = trunc((clamp(x, lo, hi) − lo) · (2^bits − 1)
/// / (hi − lo))`.
fn mit_u(x: f64, lo: f64, hi: f64, bits: u32) -> u32 {
    let span = f64::from((1u32 << bits) - 1);
    ((x.clamp(lo, hi) - lo) * span / (hi - lo)) as u32
}

/// Back: `x = u · (hi − lo) / (2^bits − 1) + lo`.
fn mit_x(u: u32, lo: f64, hi: f64, bits: u32) -> f64 {
    f64::from(u) * (hi - lo) / f64::from((1u32 << bits) - 1) + lo
}

/// The five fields of the 8-byte MIT command (p 16 bits, v, kp, kd, t 12 bits each), read
/// with the byte table of docs/drives.md.
fn mit_fields(d: &[u8]) -> [u32; 5] {
    let b = |i: usize| u32::from(d[i]);
    [
        b(0) << 8 | b(1),
        b(2) << 4 | b(3) >> 4,
        (b(3) & 0xF) << 8 | b(4),
        b(5) << 4 | b(6) >> 4,
        (b(6) & 0xF) << 8 | b(7),
    ]
}

/// What an MIT command must carry while a fixture holds its start position: the fixture's
/// gains, zero velocity, a position near 0, a feed-forward torque within `tau_max`. The
/// profile's ranges: `p` ±rad, `v` ±rad/s, `t` ±N·m, kp and kd from 0.
pub(super) struct MitHold {
    pub p: f64,
    pub v: f64,
    pub t: f64,
    pub kp_max: f64,
    pub kd_max: f64,
    pub tau_max: f64,
}

impl MitHold {
    pub fn check(&self, what: &str, d: &[u8], kp: f64, kd: f64) {
        assert_eq!(d.len(), 8, "{what}: {d:02X?} is not 8 bytes");
        let [p, v, k_p, k_d, t] = mit_fields(d);
        let want = (
            mit_u(0.0, -self.v, self.v, 12),
            mit_u(kp, 0.0, self.kp_max, 12),
            mit_u(kd, 0.0, self.kd_max, 12),
        );
        assert_eq!(
            (v, k_p, k_d),
            want,
            "{what}: {d:02X?}: the velocity, kp, kd fields"
        );
        let q = mit_x(p, -self.p, self.p, 16);
        assert!(
            q.abs() < 0.05,
            "{what}: {d:02X?} commands {q} rad, not the hold at 0"
        );
        let tau = mit_x(t, -self.t, self.t, 12);
        assert!(
            tau.abs() < self.tau_max,
            "{what}: {d:02X?} feeds {tau} N·m forward"
        );
    }
}

/// The fixtures' drive gains, both joints (`drive_kp_nm_rad`, `drive_kd_nm_s_rad`).
const KP: f64 = 20.0;
const KD: f64 = 2.0;

// ---------------------------------------------------------------------------------------------
// Reading a capture
// ---------------------------------------------------------------------------------------------

/// A capture and what a failure prints of it.
struct Capture(Vec<Frame>);

impl Capture {
    /// The index of the first frame `pred` takes; a failure names `what`.
    fn first(&self, what: &str, pred: impl Fn(&Frame) -> bool) -> usize {
        self.0
            .iter()
            .position(pred)
            .unwrap_or_else(|| panic!("no {what} in the capture:\n{}", summary(&self.0)))
    }

    /// The first at or after `from`.
    fn first_after(&self, from: usize, what: &str, pred: impl Fn(&Frame) -> bool) -> usize {
        self.0[from..]
            .iter()
            .position(pred)
            .map(|i| i + from)
            .unwrap_or_else(|| panic!("no {what} in the capture:\n{}", summary(&self.0)))
    }

    fn last(&self, what: &str, pred: impl Fn(&Frame) -> bool) -> usize {
        self.0
            .iter()
            .rposition(pred)
            .unwrap_or_else(|| panic!("no {what} in the capture:\n{}", summary(&self.0)))
    }

    fn all(&self, pred: impl Fn(&Frame) -> bool) -> Vec<&Frame> {
        self.0.iter().filter(|f| pred(f)).collect()
    }

    /// Each `(name, index)` comes before the next.
    fn in_order(&self, who: &str, steps: &[(&str, usize)]) {
        for w in steps.windows(2) {
            assert!(
                w[0].1 < w[1].1,
                "{who}: {} (frame {}) not before {} (frame {}):\n{}",
                w[0].0,
                w[0].1,
                w[1].0,
                w[1].1,
                summary(&self.0)
            );
        }
    }
}

fn is(id: CanId, bytes: &[u8]) -> impl Fn(&Frame) -> bool {
    let bytes = bytes.to_vec();
    move |f: &Frame| f.id() == id && f.data() == bytes.as_slice()
}

fn ext(id: u32) -> CanId {
    CanId::Extended(id)
}

fn std_id(id: u32) -> CanId {
    CanId::Standard(id as u16)
}

/// Runs `fixture` (`tests/fixtures/profiles/…`) as two processes on `iface`; the run must end
/// with no stop. The capture.
async fn run_fixture(fixture: &str, iface: &str) -> Capture {
    let cfg = TempConfig::new(&format!("tests/fixtures/profiles/{fixture}"), &[]);
    Capture(run_checked(&cfg, iface, 6).await)
}

// ---------------------------------------------------------------------------------------------
// Damiao DM-J (the pair test is in the parent module)
// ---------------------------------------------------------------------------------------------

/// The Damiao pair's answers and commands, byte for byte (damiao-two-link-vcan.toml: DM8009,
/// PMAX 12.5 rad, VMAX 45 rad/s, TMAX 54 N·m; motor 1 kp 40 kd 4, motor 2 kp 20 kd 2).
pub(super) fn check_damiao_frames(seen: &[Frame], id: u8, kp: f64, kd: f64) {
    let c = Capture(seen.to_vec());
    let (cmd, master) = (std_id(u32::from(id)), std_id(u32::from(id) + 0x10));
    // Each range read is answered with the motor's value, an f32 LE in bytes 4-7.
    for (rid, value) in [(0x15u8, 12.5f32), (0x16, 45.0), (0x17, 54.0)] {
        let mut want = vec![id, 0, 0x33, rid];
        want.extend_from_slice(&value.to_le_bytes());
        c.first(
            &format!("motor {id}'s answer {want:02X?}"),
            is(master, &want),
        );
    }
    let hold = MitHold {
        p: 12.5,
        v: 45.0,
        t: 54.0,
        kp_max: 500.0,
        kd_max: 5.0,
        // The 1 kg, 1 m links hold 19.6 N·m at the shoulder.
        tau_max: 25.0,
    };
    let cmds = c.all(|f| f.id() == cmd && f.data().len() == 8 && f.data()[..7] != [0xFF; 7]);
    assert!(!cmds.is_empty(), "motor {id}: no command");
    for f in cmds {
        hold.check(&format!("Damiao {id}"), f.data(), kp, kd);
    }
}

// ---------------------------------------------------------------------------------------------
// MyActuator RMD-X, V4.3 motion mode (docs/drives.md "MyActuator RMD-X")
// ---------------------------------------------------------------------------------------------

/// `hold`: the fixture's commands (V4.3 ranges, [`KP`], [`KD`], holding at 0) are checked field
/// by field too.
fn check_myactuator(c: &Capture, id: u32, hold: bool) {
    let who = format!("MyActuator {id}");
    let (servo, reply) = (std_id(0x140 + id), std_id(0x240 + id));
    let (motion, motion_reply) = (std_id(0x400 + id), std_id(0x500 + id));
    // 0xB3, the protection time: watchdog_ms 3000 as u32 LE in bytes 4-7; the motor echoes it.
    let mut b3 = [0xB3, 0, 0, 0, 0, 0, 0, 0];
    b3[4..].copy_from_slice(&3000u32.to_le_bytes());
    let set = c.first("0xB3 request", is(servo, &b3));
    let echo = c.first("0xB3 echo", is(reply, &b3));
    // The limp enable: v 0 (2047 on ±45 rad/s), kp = kd = 0, τ raw 2047, at the position.
    let limp = move |f: &Frame| {
        f.id() == motion && f.data().len() == 8 && f.data()[2..] == [0x7F, 0xF0, 0, 0, 0x07, 0xFF]
    };
    let enable = c.first("limp enable", limp);
    let is_cmd = move |f: &Frame| f.id() == motion && !limp(f);
    let first_cmd = c.first("motion command", is_cmd);
    let last_cmd = c.last("motion command", is_cmd);
    let shutdown = c.last("0x80 shutdown", is(servo, &[0x80, 0, 0, 0, 0, 0, 0, 0]));
    c.in_order(
        &who,
        &[
            ("the 0xB3 request", set),
            ("its echo", echo),
            ("the limp enable", enable),
            ("the first command", first_cmd),
            ("the last command", last_cmd),
            ("the shutdown", shutdown),
        ],
    );
    // With the enable, a status-1 request; the motor answers it with its brake released
    // (byte 3 = 1) and no error bits (bytes 6-7), and the motion frames from 0x500 + id.
    c.first_after(enable, "0x9A request after the enable", |f| {
        f.id() == servo && f.data() == [0x9A, 0, 0, 0, 0, 0, 0, 0]
    });
    c.first_after(enable, "status 1 of a running motor", |f| {
        let d = f.data();
        f.id() == reply && d.len() == 8 && d[0] == 0x9A && d[3] == 1 && d[6..] == [0, 0]
    });
    c.first_after(enable, "motion reply", |f| {
        f.id() == motion_reply && f.data().len() == 8 && u32::from(f.data()[0]) == id
    });
    c.first_after(
        shutdown,
        "the shutdown's echo",
        is(reply, &[0x80, 0, 0, 0, 0, 0, 0, 0]),
    );
    if !hold {
        return;
    }
    // V4.3 ranges: p ±12.5 rad, v ±45 rad/s, kp 0..500, kd 0..5, τ ±24 N·m.
    let hold = MitHold {
        p: 12.5,
        v: 45.0,
        t: 24.0,
        kp_max: 500.0,
        kd_max: 5.0,
        tau_max: 6.0,
    };
    for f in c.all(is_cmd) {
        hold.check(&who, f.data(), KP, KD);
    }
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_myactuator_pair_sends_the_documented_frames() {
    let _g = serial().await;
    let c = run_fixture("myactuator-vcan.toml", "vcan0").await;
    assert!(c.0.iter().all(|f| !f.is_fd() && !f.id().is_extended()));
    for id in [1, 2] {
        check_myactuator(&c, id, true);
    }
}

/// `config/examples/arm6-myactuator.toml` made gentle for qemu TCG as [`odrive_stand`] is, on
/// vcan0 and vcan3 (both classic); and at 50 Hz the shoulder joints' position loop moves into
/// the motors (kp 200 N·m/rad, kd 20 N·m·s/rad; V4.4 carries kd up to 50) with low gateway
/// gains, as the wrists' already is: the example's 900 1/s² would oscillate.
fn arm6() -> TempConfig {
    TempConfig::new(
        "config/examples/arm6-myactuator.toml",
        &[
            ("interface = \"can0\"", "interface = \"vcan0\""),
            ("interface = \"can1\"", "interface = \"vcan3\""),
            ("control_rate_hz = 500.0", "control_rate_hz = 50.0"),
            ("enabled = true ", "enabled = false "),
            ("watchdog_ms = 50.0", "watchdog_ms = 3000.0"),
            (
                "kp_1_s2 = [900.0, 900.0, 900.0, 0.0, 0.0, 0.0]",
                "kp_1_s2 = [25.0, 25.0, 25.0, 0.0, 0.0, 0.0]",
            ),
            (
                "kd_1_s = [60.0, 60.0, 60.0, 0.0, 0.0, 0.0]",
                "kd_1_s = [10.0, 10.0, 10.0, 0.0, 0.0, 0.0]",
            ),
            (
                "drive_kp_nm_rad = [0.0, 0.0, 0.0,",
                "drive_kp_nm_rad = [200.0, 200.0, 200.0,",
            ),
            (
                "drive_kd_nm_s_rad = [0.0, 0.0, 0.0,",
                "drive_kd_nm_s_rad = [20.0, 20.0, 20.0,",
            ),
            ("freshness_factor = 20.0", "freshness_factor = 3.0"),
            ("freshness_floor_ms = 20.0", "freshness_floor_ms = 2000.0"),
            (
                "freshness_ceiling_ms = 50.0",
                "freshness_ceiling_ms = 4000.0",
            ),
            (
                "collision_threshold_nm = [20.0, 20.0, 15.0, 6.0, 6.0, 6.0]",
                "collision_threshold_nm = [20.0, 20.0, 15.0, 6.0, 6.0, 6.0]\n\n\
                 [safety.supervisor]\noverrun_count = 25\noverrun_tolerance_ms = 2000.0\n\n\
                 [sim]\nphysics_hz = 1000.0",
            ),
        ],
    )
}

#[tokio::test]
#[ignore = "needs vcan0/vcan3: run tests/vm/run"]
async fn vcan_profiles_arm6_myactuator_runs_on_two_classic_buses() {
    let _g = serial().await;
    let cfg = arm6();
    let cap = Candump::start(&["-d", "-r", "8388608", "vcan0", "vcan3"]).await;
    let (gw, sim) = start_pair(&cfg.0, "vcan3", 9);
    let (status, out, err) = gw.wait(RUN_LIMIT);
    let (st, o, e) = sim.terminate(Duration::from_secs(20));
    let text = cap.finish().await;
    assert!(!text.contains("DROPCOUNT"), "candump lost frames:\n{text}");
    let log = read_log(&text);
    let on = |iface: &str| {
        Capture(
            log.iter()
                .filter(|(i, _, _)| i == iface)
                .map(|(_, f, _)| f.clone())
                .collect(),
        )
    };
    let (a, b) = (on("vcan0"), on("vcan3"));
    assert!(
        status.success() && out.contains("no stops"),
        "the run failed ({status}):\n{out}\n{err}\nthe simulated robot ({st}):\n{o}\n{e}\n\
         vcan0: {}\nvcan3: {}",
        summary(&a.0),
        summary(&b.0)
    );
    // Joints 1-3 on arm_a (vcan0), 4-6 on arm_b (vcan3), and no frame of one bus on the other.
    for (bus, ids, other) in [(&a, [1, 2, 3], [4, 5, 6]), (&b, [4, 5, 6], [1, 2, 3])] {
        assert!(bus.0.iter().all(|f| !f.is_fd() && !f.id().is_extended()));
        for id in ids {
            check_myactuator(bus, id, false);
        }
        for id in other {
            assert!(
                bus.0
                    .iter()
                    .all(|f| f.id().raw() & 0xFF != id || f.id().raw() < 0x140),
                "motor {id}'s frames on the wrong bus"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// RobStride RS01, 29-bit IDs (docs/drives.md "RobStride")
// ---------------------------------------------------------------------------------------------

/// Host 0xFF (the default): requests `type << 24 | 0xFF << 8 | id`.
fn rs_req(kind: u32, id: u32) -> CanId {
    ext(kind << 24 | 0xFF << 8 | id)
}

fn check_robstride(c: &Capture, id: u32) {
    let who = format!("RobStride {id}");
    let zeros = [0u8; 8];
    let run_mode = [0x05, 0x70, 0, 0, 0, 0, 0, 0];
    let stop = c.first("stop (type 4)", is(rs_req(4, id), &zeros));
    let write = c.first("run_mode := 0 (type 0x12)", is(rs_req(0x12, id), &run_mode));
    let read = c.first("run_mode read (type 0x11)", is(rs_req(0x11, id), &run_mode));
    // The answer: type 0x11, the motor's ID in bits 15-8 above the host's, the value 0 (MIT).
    let answer = c.first(
        "run_mode answer",
        is(ext(0x11 << 24 | id << 8 | 0xFF), &run_mode),
    );
    let enable = c.first("enable (type 3)", is(rs_req(3, id), &zeros));
    // Status (type 2) in mode 2 (run, bits 23-22) with no fault bits (21-16).
    let running = c.first("status frame in run mode", |f| {
        f.id() == ext(0x02 << 24 | 2 << 22 | id << 8 | 0xFF) && f.data().len() == 8
    });
    let is_cmd = move |f: &Frame| {
        let raw = f.id().raw();
        f.id().is_extended() && raw >> 24 == 1 && raw & 0xFF == id
    };
    let first_cmd = c.first("motion command (type 1)", is_cmd);
    let last_cmd = c.last("motion command (type 1)", is_cmd);
    let off = c.last("the closing stop", is(rs_req(4, id), &zeros));
    c.in_order(
        &who,
        &[
            ("the stop", stop),
            ("the run_mode write", write),
            ("its read", read),
            ("the answer", answer),
            ("the enable", enable),
            ("the first command", first_cmd),
            ("the last command", last_cmd),
            ("the closing stop", off),
        ],
    );
    c.in_order(
        &who,
        &[
            ("the enable", enable),
            ("run mode", running),
            ("the last command", last_cmd),
        ],
    );
    // The vendor SDK's scaling: u = trunc((x / max + 1) · 0x7FFF), gains trunc(x / max · 0xFFFF).
    // RS01: P 4π, V 44, T 17, kp 500, kd 5.
    let sym = |x: f64, max: f64| ((x / max + 1.0) * f64::from(0x7FFF)) as u32;
    let back = |u: u32, max: f64| (f64::from(u) / f64::from(0x7FFF) - 1.0) * max;
    let gain = |x: f64, max: f64| (x / max * f64::from(0xFFFF)) as u32;
    for f in c.all(is_cmd) {
        let d = f.data();
        assert_eq!(d.len(), 8, "{who}: {f:?}");
        let be = |i: usize| u32::from(d[i]) << 8 | u32::from(d[i + 1]);
        assert_eq!(
            (be(2), be(4), be(6)),
            (sym(0.0, 44.0), gain(KP, 500.0), gain(KD, 5.0)),
            "{who}: {f:?}: the velocity, kp, kd fields"
        );
        let q = back(be(0), 4.0 * std::f64::consts::PI);
        assert!(q.abs() < 0.05, "{who}: {f:?} commands {q} rad");
        let tau = back(f.id().raw() >> 8 & 0xFFFF, 17.0);
        assert!(tau.abs() < 6.0, "{who}: {f:?} feeds {tau} N·m forward");
    }
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_robstride_pair_sends_the_documented_frames() {
    let _g = serial().await;
    let c = run_fixture("robstride-vcan.toml", "vcan0").await;
    assert!(
        c.0.iter().all(|f| !f.is_fd() && f.id().is_extended()),
        "RobStride speaks 29-bit classic frames only:\n{}",
        summary(&c.0)
    );
    for id in [1, 2] {
        check_robstride(&c, id);
    }
}

// ---------------------------------------------------------------------------------------------
// CubeMars AK80-9, V2 MIT mode (docs/drives.md "CubeMars AK")
// ---------------------------------------------------------------------------------------------

fn check_cubemars(c: &Capture, id: u32) {
    let who = format!("CubeMars {id}");
    let can = std_id(id);
    let special = |code: u8| [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, code];
    // Replies come from the driver ID too, with byte 0 = the ID and the error code in byte 7.
    let is_reply =
        move |f: &Frame| f.id() == can && f.data().len() >= 6 && u32::from(f.data()[0]) == id;
    let is_cmd = move |f: &Frame| {
        f.id() == can && f.data().len() == 8 && f.data()[..7] != [0xFF; 7] && !is_reply(f)
    };
    let poll = c.first("exit (FD) poll while disabled", is(can, &special(0xFD)));
    let polled = c.first_after(poll, "an answer to the poll", is_reply);
    let enter = c.first("enter (FC)", is(can, &special(0xFC)));
    let first_cmd = c.first("MIT command", is_cmd);
    let last_cmd = c.last("MIT command", is_cmd);
    let exit = c.last("exit (FD)", is(can, &special(0xFD)));
    c.in_order(
        &who,
        &[
            ("the poll", poll),
            ("its answer", polled),
            ("the enter", enter),
            ("the first command", first_cmd),
            ("the last command", last_cmd),
            ("the exit", exit),
        ],
    );
    c.first_after(enter, "an error-free answer after the enter", |f| {
        is_reply(f) && f.data().len() == 8 && f.data()[7] == 0
    });
    // AK80-9 on V1/V2: P ±12.5 rad, V ±50 rad/s, T ±18 N·m, kp 0..500, kd 0..5.
    let hold = MitHold {
        p: 12.5,
        v: 50.0,
        t: 18.0,
        kp_max: 500.0,
        kd_max: 5.0,
        tau_max: 6.0,
    };
    for f in c.all(is_cmd) {
        hold.check(&who, f.data(), KP, KD);
    }
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_cubemars_pair_sends_the_documented_frames() {
    let _g = serial().await;
    let c = run_fixture("cubemars-vcan.toml", "vcan0").await;
    assert!(c.0.iter().all(|f| !f.is_fd() && !f.id().is_extended()));
    for id in [1, 2] {
        check_cubemars(&c, id);
    }
}

// ---------------------------------------------------------------------------------------------
// moteus, CAN FD register protocol (docs/drives.md "moteus")
// ---------------------------------------------------------------------------------------------

/// The query every frame ends with: read int16 ×4 from 0x000 (mode, position, velocity,
/// torque), read int8 ×3 from 0x00D (voltage, temperature, fault).
const MOTEUS_QUERY: [u8; 5] = [0x14, 0x04, 0x00, 0x13, 0x0D];

/// A position-mode frame: mode 10 (int8), position, velocity, feed-forward, kp and kd scale
/// (int16 ×5 from 0x020), the watchdog 3000 ms (int16 ms at 0x027), the query, padded with
/// NOPs (0x50) to 32 bytes.
fn moteus_position(vals: [i16; 5]) -> Vec<u8> {
    let mut d = vec![0x01, 0x00, 0x0A, 0x04, 0x05, 0x20];
    for v in vals {
        d.extend_from_slice(&v.to_le_bytes());
    }
    d.extend_from_slice(&[0x05, 0x27]);
    d.extend_from_slice(&3000i16.to_le_bytes());
    d.extend_from_slice(&MOTEUS_QUERY);
    d.resize(32, 0x50);
    d
}

fn check_moteus(c: &Capture, id: u32) {
    let who = format!("moteus {id}");
    let (to, from) = (ext(0x8000 | id), std_id(id << 8));
    let mut stop = vec![0x01, 0x00, 0x00];
    stop.extend_from_slice(&MOTEUS_QUERY);
    let versions = c.first("read of 0x101-0x102", is(to, &[0x1A, 0x81, 0x02]));
    // The answer: reply int32 ×2 from 0x101, the register map version 5 in the second.
    let answer = c.first("the versions' answer, map version 5", |f| {
        let d = f.data();
        f.id() == from
            && d.len() >= 11
            && d[..3] == [0x2A, 0x81, 0x02]
            && d[7..11] == 5i32.to_le_bytes()
    });
    // The enable: position NaN (i16::MIN), everything else 0.
    let enable = c.first("enable", is(to, &moteus_position([i16::MIN, 0, 0, 0, 0])));
    let mode10 = c.first_after(enable, "a reply in mode 10", |f| {
        f.id() == from && f.data().len() >= 5 && f.data()[..5] == [0x24, 0x04, 0x00, 0x0A, 0x00]
    });
    let header = [0x01, 0x00, 0x0A, 0x04, 0x05, 0x20];
    let is_cmd = move |f: &Frame| {
        f.id() == to
            && f.data().len() == 32
            && f.data()[..6] == header
            && f.data()[6..8] != [0x00, 0x80]
    };
    let first_cmd = c.first("position command", is_cmd);
    let last_cmd = c.last("position command", is_cmd);
    let off = c.last("the closing stop", is(to, &stop));
    c.in_order(
        &who,
        &[
            ("the version read", versions),
            ("its answer", answer),
            ("the enable", enable),
            ("the first command", first_cmd),
            ("the last command", last_cmd),
            ("the stop", off),
        ],
    );
    c.in_order(
        &who,
        &[
            ("the enable", enable),
            ("mode 10", mode10),
            ("the last command", last_cmd),
        ],
    );
    // kp scale = kp·2π / drive_kp, kd scale = kd·2π / drive_kd (moteus-vcan.toml: kp 5 N·m/rad,
    // kd 0.3 N·m·s/rad, drive_kp 40 N·m/rev, drive_kd 4 N·m·s/rev), int16 at 1/32767,
    // truncated.
    let tau = std::f64::consts::TAU;
    let kp = (5.0 * tau / 40.0 * 32767.0) as i16;
    let kd = (0.3 * tau / 4.0 * 32767.0) as i16;
    for f in c.all(is_cmd) {
        let d = f.data();
        let v = |i: usize| i16::from_le_bytes([d[6 + 2 * i], d[7 + 2 * i]]);
        assert_eq!(
            d,
            moteus_position([v(0), 0, v(2), kp, kd]).as_slice(),
            "{who}: {f:?}: not position mode with velocity 0, kp scale {kp}, kd scale {kd}"
        );
        // int16 scalings: position 0.0001 rev, torque 0.01 N·m.
        let q = f64::from(v(0)) * 0.0001 * tau;
        assert!(q.abs() < 0.05, "{who}: {f:?} commands {q} rad");
        let ff = f64::from(v(2)) * 0.01;
        assert!(ff.abs() < 6.0, "{who}: {f:?} feeds {ff} N·m forward");
    }
}

#[tokio::test]
#[ignore = "needs vcan1: run tests/vm/run"]
async fn vcan_profiles_moteus_pair_sends_the_documented_frames() {
    let _g = serial().await;
    let c = run_fixture("moteus-vcan.toml", "vcan1").await;
    assert!(
        c.0.iter().all(|f| f.is_fd() && f.brs()),
        "moteus: every frame FD with bit-rate switch:\n{}",
        summary(&c.0)
    );
    for id in [1, 2] {
        check_moteus(&c, id);
    }
}

// ---------------------------------------------------------------------------------------------
// ODrive CANSimple, firmware 0.6: the odrive-stand example (docs/drives.md "ODrive CANSimple")
// ---------------------------------------------------------------------------------------------

/// `config/examples/odrive-stand.toml` made gentle for qemu TCG, the way
/// damiao-two-link-vcan.toml says: vcan0, real-time off, 50 Hz, the estimates at 100 Hz, a 3 s
/// watchdog (the simulated axes apply `watchdog_ms` as if set with odrivetool), streams stale
/// after 2 s, 25 late ticks or a 2 s stall for an overrun stop. The physics stays at 4 kHz:
/// the ODrive's velocity loop (gear 8) is unstable at 1-2 kHz on the light elbow
/// (docs/drives.md, "The simulated ODrive").
pub(super) fn odrive_stand() -> TempConfig {
    TempConfig::new(
        "config/examples/odrive-stand.toml",
        &[
            ("interface = \"can0\"", "interface = \"vcan0\""),
            ("control_rate_hz = 1000.0", "control_rate_hz = 50.0"),
            ("enabled = true", "enabled = false"),
            ("watchdog_ms = 50.0", "watchdog_ms = 3000.0"),
            ("feedback_rate_hz = 1000.0", "feedback_rate_hz = 100.0"),
            (
                "healthy_interval_ms = 500.0",
                "healthy_interval_ms = 500.0\nfreshness_factor = 3.0\n\
                 freshness_floor_ms = 2000.0\nfreshness_ceiling_ms = 4000.0",
            ),
            (
                "collision_threshold_nm = [5.0, 3.0]",
                "collision_threshold_nm = [5.0, 3.0]\n\n[safety.supervisor]\n\
                 overrun_count = 25\noverrun_tolerance_ms = 2000.0",
            ),
        ],
    )
}

/// 11-bit `node << 5 | cmd`.
fn od(node: u32, cmd: u32) -> CanId {
    std_id(node << 5 | cmd)
}

fn check_odrive(c: &Capture, node: u32) {
    let who = format!("ODrive node {node}");
    // Set_Controller_Mode: u32 3 (position), u32 1 (passthrough).
    let mode = c.first(
        "Set_Controller_Mode",
        is(od(node, 0x0B), &[3, 0, 0, 0, 1, 0, 0, 0]),
    );
    let heartbeat = move |f: &Frame| f.id() == od(node, 0x01) && f.data().len() == 8;
    // CANSimple acknowledges nothing: a heartbeat after the mode is the node's sign of life.
    let alive = c.first_after(mode, "heartbeat after the controller mode", heartbeat);
    // Set_Axis_State: u32 8 (CLOSED_LOOP_CONTROL), then 1 (IDLE), 8 bytes as the DBCs declare.
    let enable = c.first(
        "Set_Axis_State 8",
        is(od(node, 0x07), &[8, 0, 0, 0, 0, 0, 0, 0]),
    );
    // 0.6 heartbeat: u32 axis error 0, u8 state 8.
    let closed = c.first_after(enable, "heartbeat in CLOSED_LOOP_CONTROL", move |f| {
        heartbeat(f) && f.data()[..5] == [0, 0, 0, 0, 8]
    });
    let is_cmd = move |f: &Frame| f.id() == od(node, 0x0C);
    let first_cmd = c.first("Set_Input_Pos", is_cmd);
    let last_cmd = c.last("Set_Input_Pos", is_cmd);
    let idle = c.last(
        "Set_Axis_State 1",
        is(od(node, 0x07), &[1, 0, 0, 0, 0, 0, 0, 0]),
    );
    c.in_order(
        &who,
        &[
            ("the controller mode", mode),
            ("a heartbeat", alive),
            ("the closed-loop request", enable),
            ("its heartbeat", closed),
            ("the last command", last_cmd),
            ("the IDLE request", idle),
        ],
    );
    c.in_order(
        &who,
        &[
            ("the controller mode", mode),
            ("the first command", first_cmd),
        ],
    );
    // Set_Input_Pos: f32 motor turns, i16 vel_ff × 0.001 rev/s, i16 torque_ff × 0.001 N·m; the
    // joint's q = turns · 2π / 8 (gear_ratio 8). The demo's via points reach 0.9 rad.
    let mut reach = 0.0f64;
    for f in c.all(is_cmd) {
        let d = f.data();
        assert_eq!(d.len(), 8, "{who}: {f:?}");
        let turns = f32::from_le_bytes([d[0], d[1], d[2], d[3]]);
        let q = f64::from(turns) * std::f64::consts::TAU / 8.0;
        let vel = f64::from(i16::from_le_bytes([d[4], d[5]])) * 0.001 * std::f64::consts::TAU / 8.0;
        let ff = f64::from(i16::from_le_bytes([d[6], d[7]])) * 0.001;
        assert!(q.abs() <= 0.95, "{who}: {f:?} commands {q} rad");
        assert!(vel.abs() <= 3.0, "{who}: {f:?} feeds {vel} rad/s forward");
        assert!(
            ff.abs() <= 20.0 / 8.0,
            "{who}: {f:?} feeds {ff} N·m forward at the motor"
        );
        reach = reach.max(q.abs());
    }
    assert!(
        reach > 0.5,
        "{who}: the commands never left the start (at most {reach} rad)"
    );
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_odrive_stand_runs_and_sends_the_documented_frames() {
    let _g = serial().await;
    let cfg = odrive_stand();
    // The demo takes 6 s after the enable.
    let c = Capture(run_checked(&cfg, "vcan0", 9).await);
    assert!(c.0.iter().all(|f| !f.is_fd() && !f.id().is_extended()));
    for node in [0, 1] {
        check_odrive(&c, node);
    }
}

#[tokio::test]
#[ignore = "needs vcan0: run tests/vm/run"]
async fn vcan_profiles_odrive_watchdog_idles_the_axes_of_a_killed_gateway() {
    let _g = serial().await;
    let cfg = odrive_stand();
    let mut bus = open("vcan0", &opts());
    let (mut gw, mut sim) = start_pair(&cfg.0, "vcan0", 9);
    // Wait until node 0 reports CLOSED_LOOP_CONTROL, then kill the gateway.
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        if Instant::now() > end {
            let (st, out, err) = gw.terminate(WAIT);
            panic!("node 0 never reported closed loop; the gateway ({st}):\n{out}\n{err}");
        }
        if let Ok(Ok(BusEvent::Frame(f))) = tokio::time::timeout(WAIT, bus.recv()).await
            && f.id() == od(0, 0x01)
            && f.data().get(4) == Some(&8)
        {
            break;
        }
    }
    gw.kill_hard();
    // The watchdog is 3 s. Within 20 s each axis's heartbeat (streamed; listening does not
    // feed the watchdog) says WATCHDOG_TIMER_EXPIRED (0.6: 0x01000000) and IDLE.
    let mut pending = vec![0u32, 1];
    let mut last = std::collections::BTreeMap::new();
    let end = Instant::now() + Duration::from_secs(20);
    while !pending.is_empty() && Instant::now() < end {
        let Ok(Ok(BusEvent::Frame(f))) = tokio::time::timeout(WAIT, bus.recv()).await else {
            continue;
        };
        for node in pending.clone() {
            if f.id() == od(node, 0x01) && f.data().len() == 8 {
                let d = f.data();
                let error = u32::from_le_bytes([d[0], d[1], d[2], d[3]]);
                last.insert(node, (error, d[4]));
                if error & 0x0100_0000 != 0 && d[4] == 1 {
                    pending.retain(|n| *n != node);
                }
            }
        }
    }
    sim.kill_hard();
    assert!(
        pending.is_empty(),
        "nodes {pending:?} never reported the watchdog's expiry; last (error, state): {last:x?}"
    );
}
