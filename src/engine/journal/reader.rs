//! The journal's reader: a gateway recording back into its inputs (with their `now`), the
//! frames the gateway sent or had refused, and its safety events.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use super::{
    CONFIG_MEDIA_TYPE, DBC_MEDIA_TYPE, FORMAT_KEY, FORMAT_VERSION, INPUT_TOPIC, SAFETY_TOPIC,
    TX_ERROR_TOPIC, URDF_MEDIA_TYPE,
};
use crate::can::{BusEvent, Frame};
use crate::config::Loaded;
use crate::gateway::{Input, Op, TxErrorKind};
use crate::record::logfile::Damage;
use crate::record::mcap_read::{self, Damages, Item, MAGIC};
use crate::record::mcap_sink::bus_of_raw_topic;
use crate::record::raw_json::{self, Direction};
use crate::record::recorder::END_METADATA;

/// Why a recording could not be re-run.
#[derive(Debug, thiserror::Error)]
pub enum ResimError {
    #[error("{path}: {what}")]
    Input { path: String, what: String },
    /// The file is damaged, and what is left of it cannot be re-run as it is.
    #[error("{path}: {what}")]
    Damaged { path: String, what: String },
    #[error("{0}")]
    Config(String),
    #[error("{path}: {what}")]
    Output { path: String, what: String },
    /// Writing the output recording failed (the error names the file).
    #[error(transparent)]
    Record(#[from] crate::record::recorder::RecordError),
}

/// One output of the gateway, as recorded.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// A frame sent on bus `bus` (timestamp = the gateway's now).
    Sent { bus: usize, frame: Frame },
    /// A frame the bus refused.
    Refused {
        bus: usize,
        id: u32,
        extended: bool,
        kind: TxErrorKind,
        now_ns: u64,
    },
}

/// A gateway recording, read.
#[derive(Debug, Default)]
pub struct Journaled {
    /// Bus names, in order of first appearance.
    pub buses: Vec<String>,
    /// The inputs with the `now` each was given (bus indices into `buses`). Refusals are not
    /// among them: they follow from the `Refused` outputs.
    pub inputs: Vec<(u64, Input)>,
    pub outputs: Vec<Output>,
    /// The safety events' JSON, as recorded.
    pub events: Vec<Vec<u8>>,
    /// Attachments: (name, media type, data).
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// The metadata records: (name, key/values).
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Frames that never reached the gateway (its input queue was full).
    pub dropped_frames: u64,
    /// What was wrong with the file, if anything (the first 100 problems).
    pub damage: Vec<Damage>,
    /// How many problems there were in all.
    pub damage_count: u64,
    /// Attachments lost to damage: (name, media type).
    pub lost_attachments: Vec<(String, String)>,
}

impl Journaled {
    /// Messages the live recorder had no room for, when the file says (its end record).
    pub fn recorder_dropped(&self) -> Option<u64> {
        self.metadata
            .iter()
            .find(|(n, _)| n == END_METADATA)
            .and_then(|(_, kv)| kv.get("dropped"))
            .and_then(|v| v.parse().ok())
    }

    /// A value of the "cangate" metadata record.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(n, _)| n == "cangate")
            .and_then(|(_, kv)| kv.get(key))
            .map(String::as_str)
    }
}

#[derive(serde::Deserialize)]
struct OpJson {
    t_ns: u64,
    op: Op,
    #[serde(default)]
    late_ns: u64,
}

#[derive(serde::Deserialize)]
struct TxErrorJson<'a> {
    t_ns: u64,
    bus: &'a str,
    id: u32,
    #[serde(default)]
    extended: bool,
    error: TxErrorKind,
}

enum Chan {
    Raw(usize),
    Input,
    TxError,
    Safety,
    Other,
}

/// Bus names to indices, in order of first appearance.
#[derive(Default)]
struct BusIndex(HashMap<String, usize>);

impl BusIndex {
    fn of(&mut self, j: &mut Journaled, name: &str) -> usize {
        if let Some(&i) = self.0.get(name) {
            return i;
        }
        j.buses.push(name.to_string());
        self.0.insert(name.to_string(), j.buses.len() - 1);
        j.buses.len() - 1
    }
}

fn classify(topic: &str, schema: &str, j: &mut Journaled, buses: &mut BusIndex) -> Chan {
    if schema == raw_json::SCHEMA_NAME {
        match bus_of_raw_topic(topic) {
            Some(b) => Chan::Raw(buses.of(j, b)),
            None => Chan::Other,
        }
    } else if topic == INPUT_TOPIC {
        Chan::Input
    } else if topic == TX_ERROR_TOPIC {
        Chan::TxError
    } else if topic == SAFETY_TOPIC {
        Chan::Safety
    } else {
        Chan::Other
    }
}

/// Why one message of a journal channel cannot be read (it becomes damage).
#[derive(Debug, thiserror::Error)]
enum MessageError {
    #[error(transparent)]
    Raw(#[from] raw_json::RawJsonError),
    #[error("an error frame marked as sent")]
    SentErrorFrame,
    #[error("bad {topic} message: {source}")]
    Json {
        topic: &'static str,
        source: serde_json::Error,
    },
}

/// Takes one message of a journal channel into `j`; what cannot be read is damage.
fn take(
    chan: &Chan,
    data: &[u8],
    log_time: u64,
    j: &mut Journaled,
    buses: &mut BusIndex,
) -> Result<(), MessageError> {
    let json_err = |topic| move |source| MessageError::Json { topic, source };
    match chan {
        Chan::Raw(bus) => match raw_json::decode_dir(data)? {
            (event, Direction::Rx) => j.inputs.push((log_time, Input::Frame { bus: *bus, event })),
            (BusEvent::Frame(frame), Direction::Tx) => {
                j.outputs.push(Output::Sent { bus: *bus, frame })
            }
            (BusEvent::Error(_), Direction::Tx) => {
                return Err(MessageError::SentErrorFrame);
            }
            (_, Direction::RxDropped) => j.dropped_frames += 1,
        },
        Chan::Input => {
            let op: OpJson = serde_json::from_slice(data).map_err(json_err(INPUT_TOPIC))?;
            j.inputs.push((op.t_ns, op.op.input(op.late_ns)));
        }
        Chan::TxError => {
            let t: TxErrorJson<'_> =
                serde_json::from_slice(data).map_err(json_err(TX_ERROR_TOPIC))?;
            let bus = buses.of(j, t.bus);
            j.outputs.push(Output::Refused {
                bus,
                id: t.id,
                extended: t.extended,
                kind: t.error,
                now_ns: t.t_ns,
            });
        }
        Chan::Safety => j.events.push(data.to_vec()),
        Chan::Other => {}
    }
    Ok(())
}

/// Reads the journal of a gateway recording held in memory. Damage (a cut file, a corrupt
/// chunk, attachment or record) is reported, and everything it leaves readable is used.
pub fn read_journal(buf: &[u8], path: &str) -> Result<Journaled, ResimError> {
    let bad = |what: String| ResimError::Input {
        path: path.to_string(),
        what,
    };
    if buf.is_empty() {
        return Err(ResimError::Damaged {
            path: path.to_string(),
            what: "the file is empty (0 bytes): a recording cut short before anything was \
                   written (as by a full disk)"
                .into(),
        });
    }
    if !buf.starts_with(MAGIC) {
        return Err(bad("not an MCAP file (no MCAP magic)".into()));
    }
    let mut j = Journaled::default();
    let mut chans: HashMap<u16, Chan> = HashMap::new();
    let mut buses = BusIndex::default();
    let mut bad_messages = Damages::default();
    let mut n = 0u64;
    let walked = mcap_read::walk(
        buf,
        &mut |item| {
            match item {
                Item::Message {
                    topic,
                    schema,
                    header,
                    data,
                } => {
                    n += 1;
                    let chan = chans
                        .entry(header.channel_id)
                        .or_insert_with(|| classify(topic, schema, &mut j, &mut buses));
                    if let Err(e) = take(chan, data, header.log_time, &mut j, &mut buses) {
                        bad_messages.push(
                            format!("message {n} (log time {} ns)", header.log_time),
                            e.to_string(),
                        );
                    }
                }
                Item::Attachment {
                    name,
                    media_type,
                    data,
                } => j
                    .attachments
                    .push((name.to_string(), media_type.to_string(), data.to_vec())),
                Item::Metadata { name, entries } => {
                    j.metadata.push((name.to_string(), entries.clone()))
                }
            }
            Ok::<(), std::convert::Infallible>(())
        },
        &mut |_, _| {},
    );
    let walked = match walked {
        Ok(w) => w,
        Err(never) => match never {},
    };
    let mut damage = walked.damage;
    let unlisted = bad_messages.count - bad_messages.list.len() as u64;
    for d in bad_messages.list {
        damage.push(d.location, d.what);
    }
    damage.count += unlisted;
    j.damage = damage.list;
    j.damage_count = damage.count;
    j.lost_attachments = walked.lost_attachments;
    check_is_journal(&j).map_err(|e| not_a_journal(&j, path, e))?;
    Ok(j)
}

/// Why `j` cannot be re-run: a damaged file is called damaged, with what was lost (never "not
/// a run recording"); another format is said as such.
fn not_a_journal(j: &Journaled, path: &str, e: NotAJournal) -> ResimError {
    match j.damage.first() {
        Some(first) if !matches!(e, NotAJournal::Format(_)) => ResimError::Damaged {
            path: path.to_string(),
            what: format!(
                "the recording is damaged, and no gateway journal could be read from what is \
                 left ({}): {first}{}",
                e.short(),
                more(j.damage_count)
            ),
        },
        _ => ResimError::Input {
            path: path.to_string(),
            what: e.to_string(),
        },
    }
}

/// ", and N more problems" after the first of `count`.
fn more(count: u64) -> String {
    match count {
        0 | 1 => String::new(),
        2 => "; and 1 more problem".into(),
        n => format!("; and {} more problems", n - 1),
    }
}

/// Why a recording is not a journal resim can re-run.
#[derive(Debug, thiserror::Error)]
enum NotAJournal {
    #[error(
        "no gateway journal in this file (no {INPUT_TOPIC} ticks or received frames): \
         resim needs a recording made by `cangate run`; `cangate replay` plays other files"
    )]
    NoInputs,
    #[error(
        "no {INPUT_TOPIC} channel: this is a bus recording (`cangate record` or `convert`), \
         not a gateway run; resim needs a recording made by `cangate run`"
    )]
    NoTicks,
    #[error(
        "this gateway recording has journal format {0}, and this cangate reads format \
         {FORMAT_VERSION} only (the recording is from another version of cangate: re-run it \
         with that version, or record it again); `cangate replay` still plays its frames"
    )]
    Format(String),
}

impl NotAJournal {
    /// What is missing, in a few words (for a damaged file, whose damage is the cause).
    fn short(&self) -> String {
        match self {
            NotAJournal::NoInputs => format!("no {INPUT_TOPIC} ticks or received frames"),
            NotAJournal::NoTicks => format!("no {INPUT_TOPIC} ticks"),
            NotAJournal::Format(v) => format!("journal format {v}, not {FORMAT_VERSION}"),
        }
    }
}

/// A recording resim can re-run: a gateway journal, of this build's format.
fn check_is_journal(j: &Journaled) -> Result<(), NotAJournal> {
    if j.inputs.is_empty() {
        return Err(NotAJournal::NoInputs);
    }
    if !j.inputs.iter().any(|(_, i)| matches!(i, Input::Tick)) {
        return Err(NotAJournal::NoTicks);
    }
    let version = j.meta(FORMAT_KEY).unwrap_or("1");
    if version != FORMAT_VERSION.to_string() {
        return Err(NotAJournal::Format(version.to_string()));
    }
    Ok(())
}

/// The config a recording was made with, and the private directory that holds its DBC
/// files and URDF (removed when this is dropped).
#[derive(Debug)]
pub struct AttachedConfig {
    pub loaded: Loaded,
    /// Keeps the directory until the resim is done.
    pub dir: tempfile::TempDir,
}

/// Writes `data` as the new file `dir/name` (only the name's last component: an attachment
/// never leaves the directory); never through an existing file or symlink.
/// `sub`: in the new subdirectory `dbc-<sub>` (DBC files keep their names).
fn write_new(dir: &Path, sub: Option<usize>, name: &str, data: &[u8]) -> std::io::Result<PathBuf> {
    use std::io::Write;
    let dir = match sub {
        Some(i) => {
            let d = dir.join(format!("dbc-{i}"));
            std::fs::create_dir(&d)?;
            d
        }
        None => dir.to_path_buf(),
    };
    let base = Path::new(name)
        .file_name()
        .map_or_else(|| "attachment".into(), |n| n.to_string_lossy().into_owned());
    let p = dir.join(base);
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&p)?
        .write_all(data)?;
    Ok(p)
}

/// The config a recording was made with, extracted from its attachments into a fresh private
/// directory (a new random name, created exclusively, mode 0700), whose files are created new
/// (`O_EXCL`, so never through a symlink): nothing is written through a path another user
/// prepared.
/// `path` names the recording in errors.
pub fn attached_config(j: &Journaled, path: &str) -> Result<AttachedConfig, ResimError> {
    let cfg_err = |what: String| ResimError::Config(what);
    let lost = |media: &str| {
        j.lost_attachments
            .iter()
            .find(|(_, m)| m == media)
            .map(|(n, _)| n.clone())
    };
    let damaged = |what: String| ResimError::Damaged {
        path: path.to_string(),
        what,
    };
    let Some((name, _, text)) = j.attachments.iter().find(|a| a.1 == CONFIG_MEDIA_TYPE) else {
        return Err(match lost(CONFIG_MEDIA_TYPE) {
            Some(n) => damaged(format!(
                "its config attachment {} is damaged; pass --config",
                mcap_read::shown(&n)
            )),
            None => cfg_err("the recording carries no config attachment; pass --config".into()),
        });
    };
    let dir = tempfile::Builder::new()
        .prefix("cangate-resim-")
        .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o700))
        .tempdir()
        .map_err(|e| {
            cfg_err(format!(
                "creating a private directory for the attachments: {e}"
            ))
        })?;
    let write = |sub: Option<usize>, file: &str, data: &[u8]| {
        write_new(dir.path(), sub, file, data)
            .map_err(|e| cfg_err(format!("{}: {e}", dir.path().display())))
    };
    let text = String::from_utf8(text.clone())
        .map_err(|_| cfg_err(format!("the attached config {name} is not UTF-8 text")))?;
    let cfg_path = write(None, name, text.as_bytes())?;
    let mut loaded = crate::config::parse(&text, &cfg_path)
        .map_err(|e| cfg_err(format!("the attached config: {e}")))?;
    let mut dbc = Vec::new();
    for (i, (n, _, data)) in j
        .attachments
        .iter()
        .filter(|a| a.1 == DBC_MEDIA_TYPE)
        .enumerate()
    {
        dbc.push(write(Some(i), n, data)?);
    }
    if let Some(n) = lost(DBC_MEDIA_TYPE) {
        return Err(damaged(format!(
            "its DBC attachment {} is damaged; pass --config",
            mcap_read::shown(&n)
        )));
    }
    if dbc.len() != loaded.file.gateway.dbc.len() {
        return Err(cfg_err(format!(
            "the config names {} DBC files but the recording carries {}; pass --config",
            loaded.file.gateway.dbc.len(),
            dbc.len()
        )));
    }
    loaded.file.gateway.dbc = dbc;
    if let crate::model::ModelConfig::Urdf(u) = &mut loaded.file.model {
        let Some((n, _, data)) = j.attachments.iter().find(|a| a.1 == URDF_MEDIA_TYPE) else {
            return Err(match lost(URDF_MEDIA_TYPE) {
                Some(n) => damaged(format!(
                    "its URDF attachment {} is damaged; pass --config",
                    mcap_read::shown(&n)
                )),
                None => cfg_err(
                    "the config's model is a URDF, but the recording carries none; \
                                 pass --config"
                        .into(),
                ),
            });
        };
        u.path = write(None, n, data)?;
    }
    Ok(AttachedConfig { loaded, dir })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn a_bad_message_names_its_channel_or_field() {
        let mut j = Journaled::default();
        let mut buses = BusIndex::default();
        let e = take(&Chan::Input, b"{\"t_ns\":1}", 0, &mut j, &mut buses).expect_err("bad op");
        assert!(
            e.to_string().starts_with("bad /gateway/input message: "),
            "{e}"
        );
        assert!(
            e.source()
                .is_some_and(|s| s.downcast_ref::<serde_json::Error>().is_some())
        );
        let raw =
            br#"{"t_ns":0,"id":1,"extended":false,"rtr":false,"fd":false,"len":1,"data":"A!=="}"#;
        let e = take(&Chan::Raw(0), raw, 0, &mut j, &mut buses).expect_err("bad data");
        assert!(e.to_string().starts_with("data: "), "{e}");
        assert!(j.inputs.is_empty() && j.outputs.is_empty());
    }

    #[test]
    fn a_file_that_is_no_journal_says_why() {
        let e = read_journal(b"not mcap", "in.mcap").expect_err("no magic");
        assert_eq!(e.to_string(), "in.mcap: not an MCAP file (no MCAP magic)");
        let mut j = Journaled::default();
        let e = check_is_journal(&j).expect_err("empty");
        assert!(
            e.to_string()
                .starts_with("no gateway journal in this file (no /gateway/input")
        );
        j.inputs.push((0, Input::Tick));
        j.metadata.push((
            "cangate".into(),
            BTreeMap::from([(FORMAT_KEY.to_string(), "0".to_string())]),
        ));
        let e = check_is_journal(&j).expect_err("old format");
        assert!(
            e.to_string()
                .starts_with("this gateway recording has journal format 0, "),
            "{e}"
        );
    }
}
