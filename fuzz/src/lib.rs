//! The fuzzing harnesses: one function per parser, taking arbitrary bytes. The cargo-fuzz
//! targets (`fuzz/fuzz_targets/*.rs`) call them, and so does the stable replay of the saved
//! corpus in `tests/it/fuzz.rs` (which includes this file as a module), so both run the same
//! code. Each harness must return for any input without panicking; what it computes is thrown
//! away.

use std::convert::Infallible;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use cangate::can::candump::{self, CandumpError, Reader};
use cangate::can::{BusError, BusEvent, CanId, Frame};
use cangate::config::{Config, Loaded};
use cangate::dbc::{Database, LoadOptions};
use cangate::devices::DeviceLayer;
use cangate::gateway::{Gateway, Input, Outbox};
use cangate::model::{ChainModel, RobotModel};

/// The repository's root (the fuzz crate lives in `fuzz/`, the replay in the root crate).
pub fn repo_root() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    if dir.join("dbc/robot.dbc").is_file() {
        dir.to_path_buf()
    } else {
        dir.parent().unwrap_or(dir).to_path_buf()
    }
}

/// The names of the targets, as `fuzz/fuzz_targets/NAME.rs` and `tests/fixtures/fuzz/NAME/`.
pub const TARGETS: &[&str] = &["dbc", "candump", "mcap", "config", "urdf", "device_frame"];

/// Runs the harness called `name` on `data` (for the replay). Unknown names do nothing.
pub fn run(name: &str, data: &[u8]) {
    match name {
        "dbc" => dbc(data),
        "candump" => candump(data),
        "mcap" => mcap(data),
        "config" => config(data),
        "urdf" => urdf(data),
        "device_frame" => device_frame(data),
        _ => {}
    }
}

/// Frame payloads for `len` bytes: zeros, ones, and a pattern.
fn payloads(len: usize) -> [Vec<u8>; 3] {
    [
        vec![0u8; len],
        vec![0xFFu8; len],
        (0..len)
            .map(|i| (i as u8).wrapping_mul(37) ^ 0xA5)
            .collect(),
    ]
}

/// DBC text: loaded strictly and leniently (the first input byte chooses which, so each run
/// costs one parse); then every message decodes three payloads, as a frame by ID and
/// directly, and the values decoded are encoded back.
pub fn dbc(data: &[u8]) {
    let lenient = data.first().is_some_and(|b| b & 1 == 1);
    let text = String::from_utf8_lossy(data);
    let Ok(db) = Database::parse(&text, "fuzz.dbc", &LoadOptions { lenient }) else {
        return;
    };
    let _ = db.warnings().iter().map(ToString::to_string).count();
    let mut out = db.new_decoded();
    for m in db.messages() {
        for bytes in payloads(m.frame_len.max(m.len).min(64)) {
            let frame = if m.is_fd {
                Frame::new_fd(m.id, &bytes, false, false)
            } else {
                Frame::new(m.id, &bytes)
            };
            if let Ok(f) = frame {
                let _ = db.decode(&f, &mut out);
            }
            if m.decode(&bytes, &mut out).is_ok() {
                let values: Vec<(usize, cangate::dbc::Value)> = out
                    .values()
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| v.present)
                    .map(|(i, v)| (i, v.value))
                    .collect();
                let _ = m.encode(values);
            }
        }
    }
}

/// A candump log in memory: every record through the line reader (each one written back in
/// candump notation), and the whole log through the reader `convert` and `replay` use.
pub fn candump(data: &[u8]) {
    let mut reader = Reader::new(data);
    let mut line = Vec::new();
    loop {
        match reader.next_record() {
            Ok(Some(rec)) => {
                line.clear();
                candump::format_event(&rec.event, &mut line);
                let _ = rec.timestamp.as_ns();
            }
            Ok(None) | Err(CandumpError::Io(_)) => break,
            Err(e) => {
                let _ = (e.line(), e.to_string());
            }
        }
    }
    let mut frames = 0u64;
    let _ = cangate::record::logfile::read_candump(
        data,
        "fuzz.log",
        &mut |_bus: &str, _ev: &BusEvent, _t: u64| -> Result<(), Infallible> {
            frames += 1;
            Ok(())
        },
        data.len() as u64,
        &mut |_, _| {},
    );
    let _ = frames;
}

/// MCAP bytes: the raw-frame reader of `convert` and `replay`, and the journal reader of
/// `resim` (with the attached config parsed from memory when there is one).
pub fn mcap(data: &[u8]) {
    let mut frames = 0u64;
    let _ = cangate::record::logfile::read_mcap(
        data,
        "fuzz.mcap",
        &mut |_bus: &str, _ev: &BusEvent, _t: u64| -> Result<(), Infallible> {
            frames += 1;
            Ok(())
        },
        &mut |_, _| {},
    );
    let _ = frames;
    let Ok(j) = cangate::engine::journal::reader::read_journal(data, "fuzz.mcap") else {
        return;
    };
    let _ = (j.recorder_dropped(), j.meta("journal_format"));
    for (name, media, bytes) in &j.attachments {
        if media.contains("toml")
            && let Ok(text) = std::str::from_utf8(bytes)
        {
            let _ = cangate::config::parse(text, &repo_root().join("config").join(name));
        }
    }
}

/// Config text, as if it were `config/fuzz.toml` of the repository (so `../dbc/robot.dbc`
/// and the shipped URDF resolve): parsed, validated, checked against its DBC files and, when
/// it passes, its loop margins computed, as `cangate check` does.
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = repo_root().join("config/fuzz.toml");
    let Ok(loaded) = cangate::config::parse(text, &path) else {
        return;
    };
    let _ = cangate::config::validate(&loaded);
    let report = cangate::config::check::check(&loaded);
    let _ = report.problems.iter().map(ToString::to_string).count();
    if let Some(cfg) = &report.config {
        let _ = cangate::app::check::loop_margins(&loaded, cfg);
    }
}

/// URDF text: the serial chain and, when it builds, its dynamics at q = 0.
pub fn urdf(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(model) = ChainModel::from_urdf_str(text, None) else {
        return;
    };
    let n = model.dof();
    let q = vec![0.0; n];
    let qd = vec![0.1; n];
    let mut v = vec![0.0; n];
    let mut b = nalgebra::DMatrix::zeros(n, n);
    let _ = model.mass_matrix(&q, &mut b);
    let _ = model.gravity(&q, &mut v);
    let _ = model.coriolis(&q, &qd, &mut v);
    let _ = model.forward_kinematics(&q);
    let mut jac = nalgebra::Matrix6xX::zeros(n);
    let _ = model.jacobian(&q, &mut jac);
    let _ = model.inverse_dynamics(&q, &qd, &qd, &mut v);
    let _ = model.forward_dynamics(&q, &qd, &qd, &mut v);
}

/// The shipped config (`config/gateway.toml`), validated, with its DBC and model: built once.
struct Shipped {
    config: Config,
    db: Database,
    model: Arc<dyn RobotModel>,
}

fn shipped() -> &'static Shipped {
    static SHIPPED: OnceLock<Shipped> = OnceLock::new();
    SHIPPED.get_or_init(|| {
        let path = repo_root().join("config/gateway.toml");
        let loaded: Loaded = cangate::config::load(&path).expect("the shipped config loads");
        let db = loaded.database().expect("the shipped DBC loads");
        let model = loaded
            .file
            .model
            .build(loaded.base_dir())
            .expect("the shipped model builds");
        let config = cangate::config::validate(&loaded).expect("the shipped config is valid");
        Shipped {
            config,
            db,
            model: Arc::from(model),
        }
    })
}

/// The length of one record of [`device_frame`]'s input before its data.
pub const DEVICE_RECORD_HEAD: usize = 10;

/// Frames into the device layer and the gateway of the shipped config. The input is a list
/// of records, each `[op, bus, flags, id (4 bytes LE), len, dt (2 bytes LE)]` then `len` data
/// bytes (fewer if the input ends). `flags`: bit 0 extended ID, 1 FD, 2 remote, 3 BRS, 4 an
/// error frame (the ID is its class). `dt` is the time since the previous record in 10 µs.
/// After each frame the gateway gets the input `op` names: 0 a tick, 1 a late tick, 2 a reset,
/// 3 a shutdown, anything else nothing; and the device layer is asked which streams are stale.
pub fn device_frame(data: &[u8]) {
    let s = shipped();
    let Ok(mut dev) = DeviceLayer::new(&s.config.roles, &s.db) else {
        return;
    };
    let Ok(mut gw) = Gateway::new(&s.config, &s.db, s.model.clone()) else {
        return;
    };
    let mut out = Outbox::new();
    let mut now_ns: u64 = 1_000_000_000;
    let mut rest = data;
    while rest.len() >= DEVICE_RECORD_HEAD {
        let (head, tail) = rest.split_at(DEVICE_RECORD_HEAD);
        let [op, bus, flags, i0, i1, i2, i3, len, t0, t1] = head.try_into().unwrap_or([0; 10]);
        let len = usize::from(len).min(tail.len());
        let (bytes, tail) = tail.split_at(len);
        rest = tail;
        now_ns += u64::from(u16::from_le_bytes([t0, t1])) * 10_000;
        let raw_id = u32::from_le_bytes([i0, i1, i2, i3]);
        let bus = usize::from(bus);
        let event = if flags & 0x10 != 0 {
            BusEvent::Error(BusError::from_raw(raw_id, bytes).with_timestamp(now_ns))
        } else {
            let id = if flags & 1 != 0 {
                CanId::extended(raw_id)
            } else {
                CanId::standard(raw_id)
            };
            let Ok(id) = id else { continue };
            let frame = if flags & 4 != 0 {
                Frame::new_remote(id, bytes.len())
            } else if flags & 2 != 0 {
                Frame::new_fd(id, bytes, flags & 8 != 0, false)
            } else {
                Frame::new(id, bytes)
            };
            let Ok(frame) = frame else { continue };
            let frame = frame.with_timestamp(now_ns);
            let _ = dev.on_frame(bus, &frame, now_ns);
            BusEvent::Frame(frame)
        };
        let _ = dev.stale(now_ns).count();
        out.clear();
        let _ = gw.handle(&Input::Frame { bus, event }, now_ns, &mut out);
        let next = match op {
            0 => Input::Tick,
            1 => Input::Late {
                late_ns: u64::from(u16::from_le_bytes([t0, t1])) * 10_000,
            },
            2 => Input::Reset,
            3 => Input::Shutdown,
            _ => continue,
        };
        out.clear();
        let _ = gw.handle(&next, now_ns, &mut out);
    }
}
