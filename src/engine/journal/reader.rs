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
use crate::record::logfile::{Damage, prescan};
use crate::record::mcap_sink::bus_of_raw_topic;
use crate::record::raw_json::{self, Direction};
use crate::record::recorder::END_METADATA;

/// Why a recording could not be re-run.
#[derive(Debug, thiserror::Error)]
pub enum ResimError {
    #[error("{path}: {what}")]
    Input { path: String, what: String },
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
    /// What was wrong with the file, if anything.
    pub damage: Vec<Damage>,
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

/// Attachments and metadata are top-level records.
fn read_top_level(buf: &[u8], j: &mut Journaled) {
    let Ok(reader) =
        mcap::read::LinearReader::new_with_options(buf, mcap::read::Options::IgnoreEndMagic.into())
    else {
        return;
    };
    for rec in reader {
        match rec {
            Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                j.attachments
                    .push((header.name, header.media_type, data.into_owned()))
            }
            Ok(mcap::records::Record::Metadata(m)) => j.metadata.push((m.name, m.metadata)),
            Ok(_) => {}
            Err(_) => break,
        }
    }
}

fn classify(ch: Option<&mcap::Channel<'_>>, j: &mut Journaled, buses: &mut BusIndex) -> Chan {
    let Some(ch) = ch else {
        return Chan::Other;
    };
    let schema = ch.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("");
    if schema == raw_json::SCHEMA_NAME {
        match bus_of_raw_topic(&ch.topic) {
            Some(b) => Chan::Raw(buses.of(j, b)),
            None => Chan::Other,
        }
    } else if ch.topic == INPUT_TOPIC {
        Chan::Input
    } else if ch.topic == TX_ERROR_TOPIC {
        Chan::TxError
    } else if ch.topic == SAFETY_TOPIC {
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

/// Reads the journal of a gateway recording held in memory. Damage (a cut or corrupt chunk) is
/// reported, and everything before it is used.
pub fn read_journal(buf: &[u8], path: &str) -> Result<Journaled, ResimError> {
    let bad = |what: String| ResimError::Input {
        path: path.to_string(),
        what,
    };
    if !buf.starts_with(b"\x89MCAP0\r\n") {
        return Err(bad("not an MCAP file (no MCAP magic)".into()));
    }
    let mut j = Journaled::default();
    let (clean, damage) = prescan(buf);
    let cut = !damage.is_empty();
    j.damage = damage;
    let buf: &[u8] = &clean;
    read_top_level(buf, &mut j);
    let mut stream = mcap::read::RawMessageStream::new_with_options(
        buf,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(|e| bad(format!("not a readable MCAP file: {e}")))?;
    let mut chans: HashMap<u16, Chan> = HashMap::new();
    let mut buses = BusIndex::default();
    let mut n = 0u64;
    loop {
        let msg = match stream.next() {
            None => break,
            Some(Ok(m)) => m,
            Some(Err(_)) if cut => break,
            Some(Err(e)) => {
                j.damage.push(Damage {
                    location: format!("after message {n}"),
                    what: format!("{e}; the rest of the file is unreadable"),
                });
                break;
            }
        };
        n += 1;
        let cid = msg.header.channel_id;
        chans
            .entry(cid)
            .or_insert_with(|| classify(stream.get_channel(cid).as_deref(), &mut j, &mut buses));
        let chan = chans.get(&cid).unwrap_or(&Chan::Other);
        if let Err(e) = take(chan, &msg.data, msg.header.log_time, &mut j, &mut buses) {
            j.damage.push(Damage {
                location: format!("message {n} (log time {} ns)", msg.header.log_time),
                what: e.to_string(),
            });
        }
    }
    check_is_journal(&j).map_err(|e| bad(e.to_string()))?;
    Ok(j)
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

/// The config a recording was made with, extracted from its attachments into `dir`.
pub fn attached_config(j: &Journaled, dir: &Path) -> Result<Loaded, ResimError> {
    let cfg_err = |what: String| ResimError::Config(what);
    let Some((name, _, text)) = j.attachments.iter().find(|a| a.1 == CONFIG_MEDIA_TYPE) else {
        return Err(cfg_err(
            "the recording carries no config attachment; pass --config".into(),
        ));
    };
    std::fs::create_dir_all(dir).map_err(|e| cfg_err(format!("{}: {e}", dir.display())))?;
    let write = |file: &str, data: &[u8]| -> Result<PathBuf, ResimError> {
        // Only the file name: an attachment name never leaves the directory.
        let base = Path::new(file)
            .file_name()
            .map_or_else(|| "attachment".into(), |n| n.to_string_lossy().into_owned());
        let p = dir.join(base);
        std::fs::write(&p, data).map_err(|e| cfg_err(format!("{}: {e}", p.display())))?;
        Ok(p)
    };
    let text = String::from_utf8(text.clone())
        .map_err(|_| cfg_err(format!("the attached config {name} is not UTF-8 text")))?;
    let cfg_path = write(name, text.as_bytes())?;
    let mut loaded = crate::config::parse(&text, &cfg_path)
        .map_err(|e| cfg_err(format!("the attached config: {e}")))?;
    let mut dbc = Vec::new();
    for (i, (n, _, data)) in j
        .attachments
        .iter()
        .filter(|a| a.1 == DBC_MEDIA_TYPE)
        .enumerate()
    {
        dbc.push(write(&format!("{i}-{n}"), data)?);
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
            return Err(cfg_err(
                "the config's model is a URDF, but the recording carries none; pass --config"
                    .into(),
            ));
        };
        u.path = write(n, data)?;
    }
    Ok(loaded)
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
