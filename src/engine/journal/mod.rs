//! The gateway's journal: everything it saw and did, into a recording, in the order it
//! happened, and the reader that takes it back ([`reader`]) for resim.
//!
//! The engine ([`super::Engine`]) lets the [`Journal`] observe every input it feeds the
//! gateway together with what the flush that followed sent or had refused. It writes:
//!
//! | topic | schema | what |
//! | --- | --- | --- |
//! | `/can/<bus>/raw` | `cangate.CanFrame` | every frame handed to the gateway (log time = the `now` it was given), every frame it sent (`"tx":true`), and frames its input queue had no room for (`"dropped":true`) |
//! | `/can/<bus>/<Message>` | `cangate.dbc.<Message>` | the same frames decoded (when the recorder has the database) |
//! | `/gateway/input` | `cangate.GatewayInput` | the control ticks and the other inputs (late, shutdown, reset) |
//! | `/gateway/tx_error` | `cangate.TxError` | a frame the bus refused (the [`Input::TxRefused`] the engine fed back follows from it) |
//! | `/gateway/joint_state` | `cangate.JointState` | per tick: fused position and velocity, reference, error |
//! | `/gateway/command` | `cangate.JointCommand` | per tick: the torque command, the phase, the safety state, the SSM speed override s, the separation and S_p |
//! | `/safety/events` | `cangate.SafetyEvent` | every stop: cause, category, latency, state at the decision |
//! | `/gateway/metrics` | `cangate.GatewayMetrics` | once a second: frame and fault counters |
//! | `/gateway/wrench` | `cangate.ToolWrench` | each compensated F/T sample: the contact wrench at the tool point in base axes (tare and tool weight removed), the contact and its region's limit |
//! | `/tf` | `foxglove.FrameTransforms` | 50 times a second: the pose of every link and the tool |
//! | `/gateway/imu` | `cangate.ImuEstimate` | per IMU sample: the filter's orientation, bias and the residuals against the encoders (gateway/imu.rs) |
//!
//! Every one of these is computed from the gateway's inputs and their `now`, so resim can
//! re-run the inputs and get the same bytes; wall-clock figures (loop lateness, compute time)
//! go on `/gateway/timing`, written by the live loop only. Names in the records (phase, safety
//! state, fault class, input op, refusal kind) are stable serde names, and the recording's
//! metadata carries [`FORMAT_KEY`] = [`FORMAT_VERSION`]: a recording of another format is
//! refused with a message, never misread.
//!
//! [`Input::TxRefused`]: crate::gateway::Input::TxRefused

pub mod reader;
mod writer;

pub use writer::Journal;
pub(crate) use writer::Seq;

use std::sync::Arc;

use crate::record::recorder::Schema;

/// Metadata key (in the "cangate" record) of the journal's format version.
pub const FORMAT_KEY: &str = "journal_format";
/// The journal format this build writes and reads. 3: `late` (with its `late_ns`) replaces
/// `overrun`, the stop policies changed (stream tolerances, overrun tolerance, the momentum
/// observer's step), so a version-2 recording would not re-run to its own outputs; and
/// `/safety/events` names the cause's stream, joint and bus and rounds its values (`cause` is
/// the summary's text; typed fields beside it). 2: the gateway's one input vocabulary; stable
/// names for the phase, the safety state and refusals. (1: before, no key.)
pub const FORMAT_VERSION: u32 = 3;

/// Topic of the gateway's inputs other than frames.
pub const INPUT_TOPIC: &str = "/gateway/input";
/// Topic of frames the bus refused.
pub const TX_ERROR_TOPIC: &str = "/gateway/tx_error";
/// Topic of safety events.
pub const SAFETY_TOPIC: &str = "/safety/events";
/// Topic of the joint state.
pub const JOINT_STATE_TOPIC: &str = "/gateway/joint_state";
/// Topic of the joint commands.
pub const COMMAND_TOPIC: &str = "/gateway/command";
/// Topic of the counters.
pub const METRICS_TOPIC: &str = "/gateway/metrics";
/// Topic of the link frames.
pub const TF_TOPIC: &str = "/tf";
/// Topic of the IMU's estimate and residuals.
pub const IMU_TOPIC: &str = "/gateway/imu";
/// Topic of the compensated F/T wrench.
pub const WRENCH_TOPIC: &str = "/gateway/wrench";
/// Topic of the wall-clock timing figures (live runs only).
pub const TIMING_TOPIC: &str = "/gateway/timing";

pub static INPUT_SCHEMA: Schema = Schema {
    name: "cangate.GatewayInput",
    text: r#"{"title":"cangate.GatewayInput","description":"An input of the gateway other than a received frame","type":"object","properties":{"t_ns":{"type":"integer","description":"the gateway's now, ns"},"op":{"type":"string","enum":["tick","late","shutdown","reset"]},"late_ns":{"type":"integer","description":"late: the first deadline the next tick missed was this long ago, ns"}},"required":["t_ns","op"]}"#,
};

pub static TX_ERROR_SCHEMA: Schema = Schema {
    name: "cangate.TxError",
    text: r#"{"title":"cangate.TxError","description":"A frame the bus refused","type":"object","properties":{"t_ns":{"type":"integer"},"bus":{"type":"string"},"id":{"type":"integer"},"extended":{"type":"boolean"},"error":{"type":"string","enum":["tx_queue_full","would_block","other"]}},"required":["t_ns","bus","id","error"]}"#,
};

pub static SAFETY_SCHEMA: Schema = Schema {
    name: "cangate.SafetyEvent",
    text: r#"{"title":"cangate.SafetyEvent","description":"A stop the safety supervisor decided (a new stop or an escalation)","type":"object","properties":{"t_ns":{"type":"integer","description":"when the supervisor decided, ns"},"class":{"type":"string"},"cause":{"type":"string","description":"the cause in words, with names and rounded values"},"stream":{"type":["string","null"],"description":"the stream's role name, as --fault targets name it"},"message":{"type":["string","null"],"description":"the stream's DBC message"},"signal":{"type":["string","null"],"description":"the DBC signal whose value was refused"},"joint":{"type":["string","null"],"description":"the joint's config name"},"bus":{"type":["string","null"]},"region":{"type":["string","null"],"description":"the body region of a PFL contact"},"check":{"type":["string","null"],"enum":["crc","counter","data_id","length","assembly",null]},"code":{"type":["integer","null"],"description":"a drive's fault code"},"value":{"type":["number","null"],"description":"rounded to its resolution"},"limit":{"type":["number","null"]},"unit":{"type":["string","null"]},"category":{"type":"integer","description":"IEC 60204-1 stop category"},"latency_us":{"type":"number","description":"violating frame (or missed deadline) to the first stop frame, on the gateway's clock"},"state":{"type":"string","description":"supervisor state after the decision"},"q_rad":{"type":"array","items":{"type":["number","null"]}},"qd_rad_s":{"type":"array","items":{"type":["number","null"]}},"tool_speed_m_s":{"type":["number","null"]},"separation_m":{"type":["number","null"]}},"required":["t_ns","class","cause","category","latency_us"]}"#,
};

pub static JOINT_STATE_SCHEMA: Schema = Schema {
    name: "cangate.JointState",
    text: r#"{"title":"cangate.JointState","description":"Fused joint state and reference, per control tick","type":"object","properties":{"t_ns":{"type":"integer"},"name":{"type":"array","items":{"type":"string"}},"position":{"type":"array","items":{"type":["number","null"]},"description":"rad"},"velocity":{"type":"array","items":{"type":["number","null"]},"description":"rad/s"},"reference":{"type":"array","items":{"type":["number","null"]},"description":"rad"},"reference_velocity":{"type":"array","items":{"type":["number","null"]},"description":"rad/s"},"error":{"type":"array","items":{"type":["number","null"]},"description":"reference - position, rad"}},"required":["t_ns","name","position","velocity"]}"#,
};

pub static COMMAND_SCHEMA: Schema = Schema {
    name: "cangate.JointCommand",
    text: r#"{"title":"cangate.JointCommand","description":"The controller's torque command per tick, with the phase and safety state","type":"object","properties":{"t_ns":{"type":"integer"},"phase":{"type":"string"},"safety":{"type":"string"},"effort":{"type":"array","items":{"type":["number","null"]},"description":"N m"},"speed_override":{"type":"number","description":"the SSM speed override s, 0 to 1"},"separation_m":{"type":["number","null"],"description":"the person's separation, m"},"s_p_m":{"type":["number","null"],"description":"the protective separation distance S_p at the override's speed, m"}},"required":["t_ns","phase","safety","effort"]}"#,
};

pub static METRICS_SCHEMA: Schema = Schema {
    name: "cangate.GatewayMetrics",
    text: r#"{"title":"cangate.GatewayMetrics","description":"Counters since the start, once a second","type":"object","properties":{"t_ns":{"type":"integer"},"ticks":{"type":"integer"},"device_faults":{"type":"integer"},"stale_events":{"type":"integer"},"stops":{"type":"integer"},"buses":{"type":"array","items":{"type":"object","properties":{"bus":{"type":"string"},"rx":{"type":"integer"},"tx":{"type":"integer"},"errors":{"type":"integer"},"tx_full":{"type":"integer"},"wire_us":{"type":"number","description":"worst-case wire time of the frames so far, us"}}}}},"required":["t_ns","ticks"]}"#,
};

pub static IMU_SCHEMA: Schema = Schema {
    name: "cangate.ImuEstimate",
    text: r#"{"title":"cangate.ImuEstimate","description":"The IMU's orientation filter and its plausibility check against the encoders, per IMU sample","type":"object","properties":{"t_ns":{"type":"integer","description":"receive time of the sample, ns"},"orientation_xyzw":{"type":"array","items":{"type":"number"},"description":"the link in the filter's world (z up)"},"valid":{"type":"boolean"},"accel_used":{"type":"boolean"},"gyro_bias_rad_s":{"type":"array","items":{"type":"number"}},"rate_residual_rad_s":{"type":"number","description":"|gyro - bias - J q'|"},"tilt_residual_rad":{"type":["number","null"],"description":"filter gravity against forward kinematics"}},"required":["t_ns","orientation_xyzw","valid","rate_residual_rad_s"]}"#,
};

pub static WRENCH_SCHEMA: Schema = Schema {
    name: "cangate.ToolWrench",
    text: r#"{"title":"cangate.ToolWrench","description":"A compensated F/T sample: the wrench the environment applies to the tool, tare and tool weight removed","type":"object","properties":{"t_ns":{"type":"integer","description":"the sample's receive time, ns"},"sample":{"type":"integer","description":"compensated samples so far"},"force_base_n":{"type":"array","items":{"type":"number"},"description":"force, base axes, N"},"torque_tool_base_nm":{"type":"array","items":{"type":"number"},"description":"moment about the tool point, base axes, N·m"},"force_n":{"type":"number"},"region":{"type":["string","null"],"description":"the configured body region (book Table 12.3)"},"contact":{"type":"boolean"},"transient":{"type":"boolean","description":"the contact is younger than 50 ms"},"limit_n":{"type":["number","null"],"description":"the region's force limit that applies now"}},"required":["t_ns","sample","force_base_n","torque_tool_base_nm","force_n","contact","transient"]}"#,
};

pub static TIMING_SCHEMA: Schema = Schema {
    name: "cangate.LoopTiming",
    text: r#"{"title":"cangate.LoopTiming","description":"Wall-clock figures of the control loop since the start, once a second","type":"object","properties":{"t_ns":{"type":"integer"},"lateness_us":{"type":"object","properties":{"p50":{"type":"number"},"p99":{"type":"number"},"max":{"type":"number"}}},"compute_us":{"type":"object","properties":{"p50":{"type":"number"},"p99":{"type":"number"},"max":{"type":"number"}}},"lateness_hist_us":{"type":"array","description":"the lateness histogram: [lower edge of a 1 us bucket, count] of the non-empty buckets","items":{"type":"array","items":{"type":"integer"}}},"compute_hist_us":{"type":"array","description":"the compute-time histogram, as lateness_hist_us","items":{"type":"array","items":{"type":"integer"}}},"overruns":{"type":"integer"},"rx_dropped":{"type":"integer"}},"required":["t_ns"]}"#,
};

/// foxglove.FrameTransforms, as Foxglove publishes its JSON schema.
pub static TF_SCHEMA: Schema = Schema {
    name: "foxglove.FrameTransforms",
    text: r#"{"title":"foxglove.FrameTransforms","description":"An array of FrameTransform messages","$comment":"Generated by https://github.com/foxglove/schemas","type":"object","properties":{"transforms":{"type":"array","items":{"title":"foxglove.FrameTransform","description":"A transform between two reference frames in 3D space","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"description":"Timestamp of transform"},"parent_frame_id":{"type":"string","description":"Name of the parent frame"},"child_frame_id":{"type":"string","description":"Name of the child frame"},"translation":{"title":"foxglove.Vector3","description":"Translation component of the transform","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"rotation":{"title":"foxglove.Quaternion","description":"Rotation component of the transform","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}},"description":"Array of transforms"}}}"#,
};

/// Metadata key (in the "cangate" record): whether the gateway waited for an operator reset
/// after a stop (`true`/`false`), which resim sets up the same way.
pub const WAIT_FOR_RESET_KEY: &str = "wait_for_reset";

/// Attachment media type of the config.
pub const CONFIG_MEDIA_TYPE: &str = "application/toml";
/// Attachment media type of a DBC file (in the config's order).
pub const DBC_MEDIA_TYPE: &str = "text/x-dbc";
/// Attachment media type of the URDF of a URDF model.
pub const URDF_MEDIA_TYPE: &str = "application/xml+urdf";

/// A file the recording attaches could not be read.
#[derive(Debug, thiserror::Error)]
#[error("reading {}: {source}", path.display())]
pub struct OptionsError {
    pub path: std::path::PathBuf,
    pub source: std::io::Error,
}

/// FNV-1a, 64 bits: the config hash in the recording's metadata (identity, not security).
pub fn fnv1a64(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// What a gateway recording carries besides its messages: metadata (version, command, config
/// path and hash) and, as attachments, the config, its DBC files in order and its URDF.
pub fn recording_options(
    loaded: &crate::config::Loaded,
    command: &str,
    t0_ns: u64,
    database: Arc<crate::dbc::Database>,
    lossless: bool,
) -> Result<crate::record::recorder::RecorderOptions, OptionsError> {
    use crate::record::recorder::{AttachmentFile, RecorderOptions};
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
    meta.insert("command".to_string(), command.to_string());
    meta.insert(FORMAT_KEY.to_string(), FORMAT_VERSION.to_string());
    meta.insert("config".to_string(), loaded.path.display().to_string());
    meta.insert(
        "config_fnv1a64".to_string(),
        format!("{:016x}", fnv1a64(loaded.text.as_bytes())),
    );
    let name_of = |p: &std::path::Path| {
        p.file_name().map_or_else(
            || p.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    };
    let mut attachments = vec![AttachmentFile {
        name: name_of(&loaded.path),
        media_type: CONFIG_MEDIA_TYPE.into(),
        data: loaded.text.clone().into_bytes(),
    }];
    let file = |p: std::path::PathBuf, media_type: &str| -> Result<AttachmentFile, OptionsError> {
        let data = crate::files::read_all(&p).map_err(|source| OptionsError {
            path: p.clone(),
            source,
        })?;
        Ok(AttachmentFile {
            name: name_of(&p),
            media_type: media_type.into(),
            data,
        })
    };
    for p in loaded.dbc_paths() {
        attachments.push(file(p, DBC_MEDIA_TYPE)?);
    }
    if let crate::model::ModelConfig::Urdf(u) = &loaded.file.model {
        attachments.push(file(loaded.resolve(&u.path), URDF_MEDIA_TYPE)?);
    }
    Ok(RecorderOptions {
        metadata: meta,
        attachments,
        queue: 1 << 16,
        t0_ns,
        lossless,
        database: Some(database),
    })
}
