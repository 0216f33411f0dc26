//! rmw_zenoh's wire format, as far as `run --zenoh` needs it (README.md, "Zenoh and ROS 2"):
//! the data keys, the liveliness tokens that put a publisher in the ROS graph, the
//! attachment every sample carries, and the CDR of the two message types published
//! (`sensor_msgs/msg/JointState` and `std_msgs/msg/String`). Pure functions of their inputs;
//! the tests pin them byte for byte, and tests/python/zenoh_client.py checks them against an
//! independent reader.

use serde::Deserialize;

/// The DDS type name and RIHS01 type hash (REP-2016: SHA-256 of the type description) of
/// `sensor_msgs/msg/JointState`, as the generated ROS code has it. The Python test computes
/// the hash again from the message definition.
pub const JOINT_STATE_TYPE: (&str, &str) = (
    "sensor_msgs::msg::dds_::JointState_",
    "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
);

/// The same for `std_msgs/msg/String`.
pub const STRING_TYPE: (&str, &str) = (
    "std_msgs::msg::dds_::String_",
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
);

/// The QoS part of a publisher's token: reliable, volatile, keep last 10 (only the depth
/// differs from rmw_zenoh's defaults, so only it is written), the string rmw_zenoh gives a
/// `/joint_states` publisher with the default ROS QoS.
pub const QOS: &str = "::,10:,:,:,,";

/// The node name cangate appears as in the ROS graph (in its robot's namespace).
pub const NODE_NAME: &str = "cangate";

/// The data key of `topic` (fully qualified, `/arm1/joint_states`) of type `ty`:
/// `<domain>/<topic without its outer slashes>/<DDS type>/<RIHS01 hash>`.
pub fn data_key(domain: u32, topic: &str, ty: (&str, &str)) -> String {
    format!("{domain}/{}/{}/{}", topic.trim_matches('/'), ty.0, ty.1)
}

/// A name as liveliness tokens write it: every `/` becomes `%`.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The liveliness token of the node `/<ns>/cangate` (enclave `/`), node id `nid`, of the
/// session `zid`: `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/%/%<ns>/cangate`.
pub fn node_token(domain: u32, zid: &str, nid: u32, ns: &str) -> String {
    format!(
        "@ros2_lv/{domain}/{zid}/{nid}/{nid}/NN/%/{}/{NODE_NAME}",
        mangle(&format!("/{ns}"))
    )
}

/// The liveliness token of the node's publisher `eid` of `topic` of type `ty`:
/// `@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP/%/%<ns>/cangate/<topic mangled>/<type>/<hash>/<qos>`.
pub fn publisher_token(
    domain: u32,
    zid: &str,
    nid: u32,
    eid: u32,
    ns: &str,
    topic: &str,
    ty: (&str, &str),
) -> String {
    format!(
        "@ros2_lv/{domain}/{zid}/{nid}/{eid}/MP/%/{}/{NODE_NAME}/{}/{}/{}/{QOS}",
        mangle(&format!("/{ns}")),
        mangle(topic),
        ty.0,
        ty.1
    )
}

/// The attachment of a sample: the publisher's sequence number (i64 LE), the source
/// timestamp (i64 LE, ns since the Unix epoch) and the publisher's GID as a byte sequence
/// (its length, 16, as one LEB128 byte, then the 16 bytes): 33 bytes, as rmw_zenoh writes
/// them with Zenoh's serializer.
pub fn attachment(seq: i64, t_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut a = [0u8; 33];
    a[..8].copy_from_slice(&seq.to_le_bytes());
    a[8..16].copy_from_slice(&t_ns.to_le_bytes());
    a[16] = 16;
    a[17..].copy_from_slice(gid);
    a
}

/// A CDR (XCDR1, little-endian) writer: the encapsulation header `00 01 00 00`, then each
/// primitive aligned to its size, counted from the end of the header.
pub struct Cdr<'a> {
    out: &'a mut Vec<u8>,
}

impl<'a> Cdr<'a> {
    /// Clears `out` and writes the encapsulation header.
    pub fn new(out: &'a mut Vec<u8>) -> Cdr<'a> {
        out.clear();
        out.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
        Cdr { out }
    }

    fn align(&mut self, n: usize) {
        while !(self.out.len() - 4).is_multiple_of(n) {
            self.out.push(0);
        }
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    /// A string: its length with the terminating NUL (u32), its bytes, the NUL. A length
    /// that does not fit a u32 is written empty.
    pub fn string(&mut self, s: &str) {
        let Ok(n) = u32::try_from(s.len() + 1) else {
            self.u32(1);
            self.out.push(0);
            return;
        };
        self.u32(n);
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }

    /// A sequence's length (capped at u32::MAX; the callers' sequences are short).
    fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    pub fn strings<S: AsRef<str>>(&mut self, v: &[S]) {
        self.len(v.len());
        for s in v {
            self.string(s.as_ref());
        }
    }

    pub fn f64s(&mut self, v: &[f64]) {
        self.len(v.len());
        for x in v {
            self.f64(*x);
        }
    }
}

/// The recorder's joint state (`/gateway/joint_state`, `cangate.JointState`), the part
/// published; a value the gateway has none for (JSON `null`) is NaN. Numbers are read by
/// `str::parse` (correctly rounded: the recorder's shortest digits give back the very f64);
/// serde_json's own float reading can be one unit in the last place off.
#[derive(Debug, Clone, Deserialize, PartialEq)]
pub struct JointStateJson {
    pub t_ns: u64,
    pub name: Vec<String>,
    #[serde(deserialize_with = "nan_for_null")]
    pub position: Vec<f64>,
    #[serde(deserialize_with = "nan_for_null")]
    pub velocity: Vec<f64>,
}

fn nan_for_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    let v: Vec<Option<&'de serde_json::value::RawValue>> = Vec::deserialize(d)?;
    v.into_iter()
        .map(|x| match x {
            None => Ok(f64::NAN),
            Some(r) => r.get().parse().map_err(serde::de::Error::custom),
        })
        .collect()
}

/// `sensor_msgs/msg/JointState` in CDR: the header (stamp = `t_ns`, empty `frame_id`), the
/// names, positions and velocities, and no efforts (the message allows an empty array).
pub fn joint_state_cdr(js: &JointStateJson, out: &mut Vec<u8>) {
    let mut c = Cdr::new(out);
    // The stamp's `sec` is an int32 in ROS 2 (builtin_interfaces/Time): it holds Unix
    // seconds until 2038.
    c.i32((js.t_ns / 1_000_000_000) as i32);
    c.u32((js.t_ns % 1_000_000_000) as u32);
    c.string("");
    c.strings(&js.name);
    c.f64s(&js.position);
    c.f64s(&js.velocity);
    c.f64s(&[]);
}

/// `std_msgs/msg/String` in CDR.
pub fn string_cdr(s: &str, out: &mut Vec<u8>) {
    Cdr::new(out).string(s);
}

/// The text of a `std_msgs/msg/String` in CDR (`None`: not one).
pub fn string_from_cdr(b: &[u8]) -> Option<String> {
    let body = b.strip_prefix(&[0x00, 0x01, 0x00, 0x00])?;
    let n = u32::from_le_bytes(body.get(..4)?.try_into().ok()?) as usize;
    let text = body.get(4..4 + n.checked_sub(1)?)?;
    (body.get(4 + n - 1) == Some(&0)).then(|| String::from_utf8_lossy(text).into_owned())
}

/// The namespace of a node token of cangate's (`@ros2_lv/<d>/<zid>/<nid>/<nid>/NN/%/%<ns>/cangate`)
/// and the session's zid; `None` for any other token.
pub fn cangate_node(token: &str) -> Option<(String, String)> {
    let p: Vec<&str> = token.split('/').collect();
    match p.as_slice() {
        ["@ros2_lv", _, zid, nid, id, "NN", _, ns, NODE_NAME] if nid == id => Some((
            ns.replace('%', "/").trim_matches('/').to_string(),
            zid.to_string(),
        )),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_and_tokens_follow_rmw_zenoh() {
        assert_eq!(
            data_key(0, "/arm1/joint_states", JOINT_STATE_TYPE),
            "0/arm1/joint_states/sensor_msgs::msg::dds_::JointState_/\
             RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
        );
        assert_eq!(
            node_token(3, "ab12", 0, "lab/arm1"),
            "@ros2_lv/3/ab12/0/0/NN/%/%lab%arm1/cangate"
        );
        assert_eq!(
            publisher_token(0, "ab12", 0, 2, "arm1", "/arm1/safety/events", STRING_TYPE),
            "@ros2_lv/0/ab12/0/2/MP/%/%arm1/cangate/%arm1%safety%events/\
             std_msgs::msg::dds_::String_/\
             RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,"
        );
    }

    #[test]
    fn the_attachment_is_33_bytes() {
        let gid: [u8; 16] = std::array::from_fn(|i| i as u8 + 1);
        let a = attachment(7, -2, &gid);
        assert_eq!(a[..8], [7, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(a[8..16], [0xfe, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff]);
        assert_eq!(a[16], 16);
        assert_eq!(a[17..], gid);
    }

    #[test]
    fn numbers_are_read_exactly() {
        // serde_json's default reading gives 0.23624071123832815 for this one.
        let text = "0.23624071123832818";
        let js: JointStateJson = serde_json::from_str(&format!(
            r#"{{"t_ns":1,"name":["a","b"],"position":[{text},-1e-300],"velocity":[null,5]}}"#
        ))
        .expect("parses");
        assert_eq!(
            js.position[0].to_bits(),
            text.parse::<f64>().expect("f64").to_bits()
        );
        assert_eq!(js.position[1], -1e-300);
        assert!(js.velocity[0].is_nan());
        assert_eq!(js.velocity[1], 5.0);
        let bad = r#"{"t_ns":1,"name":["a"],"position":["x"],"velocity":[]}"#;
        assert!(serde_json::from_str::<JointStateJson>(bad).is_err());
    }

    #[test]
    fn a_string_is_length_bytes_nul() {
        let mut b = Vec::new();
        string_cdr("hi", &mut b);
        assert_eq!(b, [0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]);
        assert_eq!(string_from_cdr(&b).as_deref(), Some("hi"));
        for bad in [&b[..10], &b[1..], &[0, 1, 0, 0, 0, 0, 0, 0][..]] {
            assert_eq!(string_from_cdr(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn node_tokens_of_cangate_give_the_namespace() {
        let t = node_token(0, "ab12", 0, "lab/arm1");
        assert_eq!(
            cangate_node(&t),
            Some(("lab/arm1".to_string(), "ab12".to_string()))
        );
        let p = publisher_token(
            0,
            "ab12",
            0,
            1,
            "arm1",
            "/arm1/joint_states",
            JOINT_STATE_TYPE,
        );
        assert_eq!(cangate_node(&p), None);
        assert_eq!(cangate_node("@ros2_lv/0/z/1/1/NN/%/%arm1/talker"), None);
    }

    #[test]
    fn a_joint_state_is_aligned_after_the_header() {
        let js: JointStateJson = serde_json::from_str(
            r#"{"t_ns":1500000000,"name":["j"],"position":[1.0],"velocity":[null],"error":[0]}"#,
        )
        .expect("parses");
        let mut b = Vec::new();
        joint_state_cdr(&js, &mut b);
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&1i32.to_le_bytes()); // sec
        want.extend_from_slice(&500_000_000u32.to_le_bytes()); // nanosec
        want.extend_from_slice(&[1, 0, 0, 0, 0]); // frame_id "" (offset 8)
        want.extend_from_slice(&[0, 0, 0]); // to 16
        want.extend_from_slice(&[1, 0, 0, 0, 2, 0, 0, 0, b'j', 0]); // name (16..26)
        want.extend_from_slice(&[0, 0]); // to 28
        want.extend_from_slice(&[1, 0, 0, 0]); // position count (28..32)
        want.extend_from_slice(&1.0f64.to_le_bytes()); // 32..40, aligned 8
        want.extend_from_slice(&[1, 0, 0, 0]); // velocity count (40..44)
        want.extend_from_slice(&[0, 0, 0, 0]); // to 48
        want.extend_from_slice(&f64::NAN.to_le_bytes());
        want.extend_from_slice(&[0, 0, 0, 0]); // effort: none
        assert_eq!(b, want);
    }
}
