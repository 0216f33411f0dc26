//! `[zenoh]`: how `cangate run --zenoh` publishes into Zenoh (README.md, "Zenoh and ROS 2").
//! Every key has a default and the section may be left out; it is read by every build and
//! used only by one built with the `zenoh` feature. [`ZenohSection::validate`] checks it once
//! into [`ZenohSettings`], naming the key of a bad value.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// `[zenoh]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSection {
    /// The robot's ROS namespace, without slashes (`arm1`: topics `/arm1/joint_states`, …);
    /// default: the config file's name without its extension, made a valid ROS name.
    #[serde(default)]
    pub namespace: Option<String>,
    /// `ROS_DOMAIN_ID`, the first part of every key (default 0; ROS allows 0 to 232).
    #[serde(default)]
    pub domain_id: Option<i64>,
    /// `sensor_msgs/JointState` at most this often, Hz (default 50).
    #[serde(default)]
    pub joint_state_hz: Option<f64>,
    /// The gateway's state at least this often, Hz, besides each change seen (default 1).
    #[serde(default)]
    pub state_hz: Option<f64>,
    /// Decoded DBC messages to publish, by name (default none).
    #[serde(default)]
    pub signals: Vec<String>,
    /// Each chosen message at most this often, Hz (default 10).
    #[serde(default)]
    pub signal_hz: Option<f64>,
    /// Zenoh's mode, `peer` (default) or `client` (through a router only).
    #[serde(default)]
    pub mode: Option<String>,
    /// Endpoints to connect to (`tcp/127.0.0.1:7447`); `--zenoh-connect` adds to them.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints to listen on; `--zenoh-listen` adds to them.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Multicast scouting (default false: only the endpoints above, as rmw_zenoh does).
    #[serde(default)]
    pub multicast_scouting: Option<bool>,
    /// A Zenoh config file (JSON5, Zenoh's own format: TLS, authentication, access control,
    /// downsampling), relative to this config file; the keys above are set over it.
    #[serde(default)]
    pub config_file: Option<PathBuf>,
    /// Zenoh config keys set last, each a JSON5 value as text:
    /// `"transport/link/tls/root_ca_certificate" = '"ca.pem"'`.
    #[serde(default)]
    pub set: BTreeMap<String, String>,
}

/// Zenoh's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohMode {
    Peer,
    Client,
}

impl ZenohMode {
    /// The name in Zenoh's config.
    pub fn name(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// `[zenoh]`, checked, with its defaults filled in.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSettings {
    pub namespace: String,
    pub domain_id: u32,
    pub joint_state_hz: f64,
    pub state_hz: f64,
    pub signals: Vec<String>,
    pub signal_hz: f64,
    pub mode: ZenohMode,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub multicast_scouting: bool,
    /// Resolved against the config file's directory.
    pub config_file: Option<PathBuf>,
    pub set: BTreeMap<String, String>,
}

/// A bad `[zenoh]` value: the key (`zenoh.namespace`) and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {what}")]
pub struct ZenohTableError {
    pub key: String,
    pub what: String,
}

fn bad(key: &str, what: impl Into<String>) -> ZenohTableError {
    ZenohTableError {
        key: format!("zenoh.{key}"),
        what: what.into(),
    }
}

/// Whether `s` is one ROS name token: letters, digits and `_`, not starting with a digit.
pub fn is_ros_token(s: &str) -> bool {
    let mut c = s.chars();
    matches!(c.next(), Some(f) if f.is_ascii_alphabetic() || f == '_')
        && c.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A valid ROS name token made of a file stem: other characters become `_`, a leading digit
/// gets a `_` before it, an empty stem is `cangate`.
pub fn ros_token_of(stem: &str) -> String {
    let mut s: String = stem
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if s.is_empty() {
        return "cangate".into();
    }
    if s.starts_with(|c: char| c.is_ascii_digit()) {
        s.insert(0, '_');
    }
    s
}

fn rate(key: &str, v: Option<f64>, default: f64) -> Result<f64, ZenohTableError> {
    match v {
        None => Ok(default),
        Some(hz) if hz.is_finite() && hz > 0.0 && hz <= 10_000.0 => Ok(hz),
        Some(hz) => Err(bad(
            key,
            format!("must be above 0 and at most 10000 Hz, not {hz}"),
        )),
    }
}

impl ZenohSection {
    /// Checks the section of the config file at `config_path` (whose name is the default
    /// namespace).
    pub fn validate(&self, config_path: &Path) -> Result<ZenohSettings, ZenohTableError> {
        let namespace = match &self.namespace {
            Some(ns) => {
                let ns = ns.trim_matches('/');
                if ns.is_empty() || !ns.split('/').all(is_ros_token) {
                    return Err(bad(
                        "namespace",
                        format!(
                            "'{ns}' is not a ROS namespace: names of letters, digits and _ \
                             (not starting with a digit), separated by /"
                        ),
                    ));
                }
                ns.to_string()
            }
            None => ros_token_of(
                &config_path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            ),
        };
        let domain_id = match self.domain_id {
            None => 0,
            Some(d @ 0..=232) => d as u32,
            Some(d) => return Err(bad("domain_id", format!("must be 0 to 232, not {d}"))),
        };
        let mode = match self.mode.as_deref() {
            None | Some("peer") => ZenohMode::Peer,
            Some("client") => ZenohMode::Client,
            Some(m) => return Err(bad("mode", format!("'{m}': expected peer or client"))),
        };
        for (key, list) in [("connect", &self.connect), ("listen", &self.listen)] {
            if let Some(e) = list.iter().find(|e| !is_endpoint(e)) {
                return Err(bad(
                    key,
                    format!("'{e}': expected PROTOCOL/ADDRESS, such as tcp/127.0.0.1:7447"),
                ));
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(d) = self.signals.iter().find(|s| !seen.insert(s.as_str())) {
            return Err(bad("signals", format!("'{d}' is listed twice")));
        }
        let dir = config_path.parent().unwrap_or(Path::new("."));
        Ok(ZenohSettings {
            namespace,
            domain_id,
            joint_state_hz: rate("joint_state_hz", self.joint_state_hz, 50.0)?,
            state_hz: rate("state_hz", self.state_hz, 1.0)?,
            signals: self.signals.clone(),
            signal_hz: rate("signal_hz", self.signal_hz, 10.0)?,
            mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            multicast_scouting: self.multicast_scouting.unwrap_or(false),
            config_file: self.config_file.as_ref().map(|p| dir.join(p)),
            set: self.set.clone(),
        })
    }
}

/// Whether `e` looks like a Zenoh endpoint, `PROTOCOL/ADDRESS` (Zenoh checks the rest).
pub fn is_endpoint(e: &str) -> bool {
    matches!(e.split_once('/'), Some((p, a)) if !p.is_empty() && !a.is_empty()
        && p.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn section(toml_text: &str) -> ZenohSection {
        toml::from_str(toml_text).expect("parses")
    }

    #[test]
    fn defaults_are_filled_in_and_the_namespace_comes_from_the_file_name() {
        let s = ZenohSection::default()
            .validate(Path::new("config/arm-6.fd.toml"))
            .expect("valid");
        assert_eq!(s.namespace, "arm_6_fd");
        assert_eq!(s.domain_id, 0);
        assert_eq!(s.joint_state_hz, 50.0);
        assert_eq!(s.state_hz, 1.0);
        assert_eq!(s.signal_hz, 10.0);
        assert_eq!(s.mode, ZenohMode::Peer);
        assert!(!s.multicast_scouting);
        assert_eq!(ros_token_of("7dof"), "_7dof");
        assert_eq!(ros_token_of(""), "cangate");
    }

    #[test]
    fn bad_values_name_their_key() {
        let p = Path::new("c/g.toml");
        for (text, key) in [
            ("namespace = 'a b'", "zenoh.namespace"),
            ("namespace = '1arm'", "zenoh.namespace"),
            ("namespace = '/'", "zenoh.namespace"),
            ("domain_id = 233", "zenoh.domain_id"),
            ("domain_id = -1", "zenoh.domain_id"),
            ("joint_state_hz = 0.0", "zenoh.joint_state_hz"),
            ("signal_hz = nan", "zenoh.signal_hz"),
            ("state_hz = inf", "zenoh.state_hz"),
            ("mode = 'router'", "zenoh.mode"),
            ("connect = ['127.0.0.1:7447']", "zenoh.connect"),
            ("listen = ['tcp/']", "zenoh.listen"),
            ("signals = ['A', 'A']", "zenoh.signals"),
        ] {
            let e = section(text).validate(p).expect_err(text);
            assert_eq!(e.key, key, "{text}: {e}");
        }
        assert!(toml::from_str::<ZenohSection>("nope = 1").is_err());
    }

    #[test]
    fn a_namespace_may_have_several_parts_and_paths_are_relative_to_the_config() {
        let s = section(
            "namespace = '/lab/arm3/'\nconfig_file = 'zenoh.json5'\nmode = 'client'\n\
             connect = ['tls/router:7447']",
        )
        .validate(Path::new("/etc/cangate/g.toml"))
        .expect("valid");
        assert_eq!(s.namespace, "lab/arm3");
        assert_eq!(
            s.config_file.as_deref(),
            Some(Path::new("/etc/cangate/zenoh.json5"))
        );
        assert_eq!(s.mode, ZenohMode::Client);
    }
}
