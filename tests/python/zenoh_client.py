"""A ROS-2-side reader of `cangate run --zenoh`, written from the formats' descriptions, not
from cangate's code: the Python `eclipse-zenoh` client subscribes (peer mode, one loopback
endpoint, no multicast scouting), and this file decodes what arrives.

- The type hashes are computed here from the message definitions, by REP-2016's rule
  (SHA-256 of the type description's JSON, default values left out, referenced types sorted
  by name), not copied.
- CDR is decoded from the OMG CDR rules (XCDR1, little-endian encapsulation 00 01 00 00,
  each primitive aligned to its size from the end of the 4-byte header).
- The attachment is taken apart by zenoh-ext's own deserializer, as (int64, int64, bytes).
- The keys and liveliness tokens are matched against rmw_zenoh's layouts.

    zenoh_client.py listen ENDPOINT NAMESPACE SECONDS     JSON of what arrived, on stdout
    zenoh_client.py check SAMPLES.json RECORDING.mcap NAMESPACE
                                                           checks, JSON of the findings

`check` exits 1 with the reason on stderr when something does not match.
"""

import hashlib
import json
import math
import re
import struct
import sys
import time


# ---------------------------------------------------------------- REP-2016 type hashes

# type_description_interfaces/msg/FieldType: the ids used here, and the offset of an
# unbounded sequence.
INT32, UINT32, DOUBLE, STRING, NESTED = 6, 7, 11, 17, 1
UNBOUNDED_SEQUENCE = 144


def field(name, type_id, nested=""):
    return {
        "name": name,
        "type": {
            "type_id": type_id,
            "capacity": 0,
            "string_capacity": 0,
            "nested_type_name": nested,
        },
    }


def rihs01(top, referenced):
    desc = {
        "type_description": top,
        "referenced_type_descriptions": sorted(referenced, key=lambda t: t["type_name"]),
    }
    text = json.dumps(desc, separators=(", ", ": "), sort_keys=False, ensure_ascii=True)
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()


TIME = {"type_name": "builtin_interfaces/msg/Time", "fields": [field("sec", INT32), field("nanosec", UINT32)]}
HEADER = {
    "type_name": "std_msgs/msg/Header",
    "fields": [field("stamp", NESTED, "builtin_interfaces/msg/Time"), field("frame_id", STRING)],
}
JOINT_STATE = {
    "type_name": "sensor_msgs/msg/JointState",
    "fields": [
        field("header", NESTED, "std_msgs/msg/Header"),
        field("name", STRING + UNBOUNDED_SEQUENCE),
        field("position", DOUBLE + UNBOUNDED_SEQUENCE),
        field("velocity", DOUBLE + UNBOUNDED_SEQUENCE),
        field("effort", DOUBLE + UNBOUNDED_SEQUENCE),
    ],
}
STRING_MSG = {"type_name": "std_msgs/msg/String", "fields": [field("data", STRING)]}

JOINT_STATE_HASH = rihs01(JOINT_STATE, [TIME, HEADER])
STRING_HASH = rihs01(STRING_MSG, [])
JOINT_STATE_DDS = "sensor_msgs::msg::dds_::JointState_"
STRING_DDS = "std_msgs::msg::dds_::String_"


# ---------------------------------------------------------------- CDR

class Cdr:
    def __init__(self, data):
        if data[:4] != b"\x00\x01\x00\x00":
            raise ValueError("not little-endian plain CDR: header %s" % data[:4].hex())
        self.b = data[4:]
        self.at = 0

    def _take(self, fmt, size):
        self.at += (-self.at) % size
        if self.at + size > len(self.b):
            raise ValueError("CDR ends early")
        (v,) = struct.unpack_from("<" + fmt, self.b, self.at)
        self.at += size
        return v

    def u32(self):
        return self._take("I", 4)

    def i32(self):
        return self._take("i", 4)

    def f64(self):
        return self._take("d", 8)

    def string(self):
        n = self.u32()
        if n == 0 or self.at + n > len(self.b) or self.b[self.at + n - 1] != 0:
            raise ValueError("bad CDR string")
        s = self.b[self.at:self.at + n - 1].decode("utf-8")
        self.at += n
        return s

    def seq(self, item):
        return [item() for _ in range(self.u32())]

    def done(self):
        # Only padding may follow.
        if self.at != len(self.b):
            raise ValueError("%d bytes after the message" % (len(self.b) - self.at))


def joint_state(data):
    c = Cdr(data)
    sec, nanosec = c.i32(), c.u32()
    frame_id = c.string()
    msg = {
        "stamp_ns": sec * 1_000_000_000 + nanosec,
        "frame_id": frame_id,
        "name": c.seq(c.string),
        "position": c.seq(c.f64),
        "velocity": c.seq(c.f64),
        "effort": c.seq(c.f64),
    }
    c.done()
    return msg


def string_msg(data):
    c = Cdr(data)
    s = c.string()
    c.done()
    return s


# ---------------------------------------------------------------- listen

def listen(endpoint, namespace, seconds):
    import zenoh
    from zenoh.ext import Int64, z_deserialize

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    samples = []
    tokens = set()
    with zenoh.open(conf) as session:

        def on_sample(s):
            att = s.attachment
            parsed = None
            if att is not None:
                seq, t_ns, gid = z_deserialize(tuple[Int64, Int64, bytes], att)
                parsed = {"seq": int(seq), "t_ns": int(t_ns), "gid": gid.hex(), "len": len(att.to_bytes())}
            samples.append({"key": str(s.key_expr), "payload": s.payload.to_bytes().hex(), "attachment": parsed})

        def on_token(s):
            if s.kind == zenoh.SampleKind.PUT:
                tokens.add(str(s.key_expr))

        sub = session.declare_subscriber("*/%s/**" % namespace, on_sample)
        lsub = session.liveliness().declare_subscriber("@ros2_lv/**", on_token, history=True)
        print("subscribed", file=sys.stderr, flush=True)
        time.sleep(seconds)
        alive = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/**", timeout=2.0) if r.ok]
        sub.undeclare()
        lsub.undeclare()
    json.dump({"samples": samples, "tokens": sorted(tokens), "alive": sorted(alive)}, sys.stdout)


# ---------------------------------------------------------------- check

def fail(why):
    print(why, file=sys.stderr)
    sys.exit(1)


def recorded_joint_states(path):
    from mcap.reader import make_reader

    out = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=["/gateway/joint_state"]):
            m = json.loads(message.data)
            out[m["t_ns"]] = m
    return out


def same(a, b):
    return (a is None and math.isnan(b)) or (a is not None and a == b)


def check(samples_path, recording, namespace):
    got = json.load(open(samples_path))
    rec = recorded_joint_states(recording)
    ns = namespace
    js_key = "0/%s/joint_states/%s/%s" % (ns, JOINT_STATE_DDS, JOINT_STATE_HASH)
    string_key = lambda topic: "0/%s/%s/%s/%s" % (ns, topic, STRING_DDS, STRING_HASH)
    by_key = {}
    for s in got["samples"]:
        by_key.setdefault(s["key"], []).append(s)
    if js_key not in by_key:
        fail("no sample on %s; keys: %s" % (js_key, sorted(by_key)))
    findings = {"keys": sorted(by_key), "joint_states": 0, "matched": 0, "states": [], "safety": []}
    gids = {}
    for key, ss in by_key.items():
        seqs = []
        for s in ss:
            a = s["attachment"]
            if a is None or a["len"] != 33:
                fail("%s: attachment %s, not 33 bytes" % (key, a))
            seqs.append(a["seq"])
            gids.setdefault(key, set()).add(a["gid"])
        if any(b <= a for a, b in zip(seqs, seqs[1:])) or seqs[0] < 1:
            fail("%s: sequence numbers not increasing from 1: %s" % (key, seqs[:10]))
        if len(gids[key]) != 1 or len(bytes.fromhex(next(iter(gids[key])))) != 16:
            fail("%s: GIDs %s" % (key, gids[key]))
    if len({next(iter(g)) for g in gids.values()}) != len(gids):
        fail("two publishers share a GID: %s" % gids)
    for s in by_key[js_key]:
        m = joint_state(bytes.fromhex(s["payload"]))
        findings["joint_states"] += 1
        if s["attachment"]["t_ns"] != m["stamp_ns"]:
            fail("attachment time %d != stamp %d" % (s["attachment"]["t_ns"], m["stamp_ns"]))
        r = rec.get(m["stamp_ns"])
        if r is None:
            fail("joint state at %d is not in the recording" % m["stamp_ns"])
        if m["name"] != r["name"] or m["frame_id"] != "" or m["effort"] != []:
            fail("joint state %s != recorded %s" % (m, r))
        for field_name in ("position", "velocity"):
            if len(m[field_name]) != len(r[field_name]) or not all(
                same(a, b) for a, b in zip(r[field_name], m[field_name])
            ):
                fail("%s at %d: %s != recorded %s" % (field_name, m["stamp_ns"], m[field_name], r[field_name]))
        findings["matched"] += 1
        findings["names"] = m["name"]
    for s in by_key.get(string_key("gateway/state"), []):
        findings["states"].append(json.loads(string_msg(bytes.fromhex(s["payload"]))))
    for s in by_key.get(string_key("safety/events"), []):
        findings["safety"].append(json.loads(string_msg(bytes.fromhex(s["payload"]))))
    # The ROS graph: the node and a publisher per topic, in rmw_zenoh's token layout.
    node_re = re.compile(r"^@ros2_lv/0/([0-9a-f]+)/(\d+)/\2/NN/%%/%%%s/cangate$" % re.escape(ns.replace("/", "%")))
    nodes = [t for t in got["tokens"] if node_re.match(t)]
    if len(nodes) != 1:
        fail("node token: %s in %s" % (nodes, got["tokens"]))
    zid, nid = node_re.match(nodes[0]).groups()
    pub_prefix = "@ros2_lv/0/%s/%s/" % (zid, nid)
    mangled_ns = "%" + ns.replace("/", "%")
    want = {
        ("%s%%joint_states" % mangled_ns, JOINT_STATE_DDS, JOINT_STATE_HASH),
        ("%s%%safety%%events" % mangled_ns, STRING_DDS, STRING_HASH),
        ("%s%%gateway%%state" % mangled_ns, STRING_DDS, STRING_HASH),
    }
    seen = set()
    for t in got["tokens"]:
        if not t.startswith(pub_prefix) or "/MP/" not in t:
            continue
        parts = t[len(pub_prefix):].split("/")
        # <eid>/MP/<enclave>/<ns>/<node>/<topic>/<type>/<hash>/<qos>
        if len(parts) != 9 or parts[1] != "MP" or parts[2] != "%" or parts[3] != mangled_ns or parts[4] != "cangate":
            fail("publisher token %s" % t)
        if parts[8] != "::,10:,:,:,,":
            fail("QoS %s" % parts[8])
        seen.add((parts[5], parts[6], parts[7]))
    if not want <= seen:
        fail("publisher tokens %s lack %s" % (seen, want - seen))
    findings["zid"] = zid
    findings["hashes"] = {"sensor_msgs/msg/JointState": JOINT_STATE_HASH, "std_msgs/msg/String": STRING_HASH}
    findings["alive_after"] = [t for t in got["alive"] if t.startswith("@ros2_lv/0/%s/" % zid)]
    json.dump(findings, sys.stdout)


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "listen":
        listen(sys.argv[2], sys.argv[3], float(sys.argv[4]))
    elif len(sys.argv) == 5 and sys.argv[1] == "check":
        check(sys.argv[2], sys.argv[3], sys.argv[4])
    else:
        fail(__doc__)
