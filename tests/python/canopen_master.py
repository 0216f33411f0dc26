#!/usr/bin/env python3
"""python `canopen` (pip) as the CANopen master of one simulated CiA 402 drive.

Usage: canopen_master.py CHANNEL NODE

Run by tests/it/canopen_vcan.rs against `cangate sim --config config/examples/canopen6.toml
--bus CHANNEL`. The object dictionary is built here from CiA 301 / CiA 402 (no EDS from
cangate), so the library decodes every answer with its own idea of the objects. Prints one
`key value` line per result (the test asserts on them) and exits 0; an unexpected error ends it
with a traceback and a non-zero status.
"""

import sys
import time

import canopen
from canopen import objectdictionary as odm


def var(name, index, sub, data_type, access="rw"):
    v = odm.ODVariable(name, index, sub)
    v.data_type = data_type
    v.access_type = access
    return v


def dictionary():
    od = odm.ObjectDictionary()
    od.add_object(var("Producer heartbeat time", 0x1017, 0, odm.UNSIGNED16))
    od.add_object(var("Manufacturer device name", 0x1008, 0, odm.VISIBLE_STRING, "const"))
    od.add_object(var("User string", 0x2100, 0, odm.VISIBLE_STRING))
    od.add_object(var("Statusword", 0x6041, 0, odm.UNSIGNED16, "ro"))
    od.add_object(var("Modes of operation", 0x6060, 0, odm.INTEGER8))
    od.add_object(var("Modes of operation display", 0x6061, 0, odm.INTEGER8, "ro"))
    od.add_object(var("Position actual value", 0x6064, 0, odm.INTEGER32, "ro"))
    od.add_object(var("Missing object", 0x2FFF, 0, odm.UNSIGNED32))
    com = odm.ODRecord("TPDO1 communication parameter", 0x1800)
    com.add_member(var("Highest sub-index supported", 0x1800, 0, odm.UNSIGNED8, "const"))
    com.add_member(var("COB-ID", 0x1800, 1, odm.UNSIGNED32))
    com.add_member(var("Transmission type", 0x1800, 2, odm.UNSIGNED8))
    od.add_object(com)
    mapping = odm.ODRecord("TPDO1 mapping parameter", 0x1A00)
    mapping.add_member(var("Number of mapped objects", 0x1A00, 0, odm.UNSIGNED8))
    for sub in range(1, 9):
        mapping.add_member(var(f"Mapped object {sub}", 0x1A00, sub, odm.UNSIGNED32))
    od.add_object(mapping)
    return od


def main():
    channel, node_id = sys.argv[1], int(sys.argv[2])
    network = canopen.Network()
    network.connect(interface="socketcan", channel=channel)
    try:
        node = canopen.RemoteNode(node_id, dictionary())
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 2.0

        # Expedited download and upload.
        node.sdo["Producer heartbeat time"].raw = 100
        print("heartbeat_ms", node.sdo["Producer heartbeat time"].raw)
        # NMT: the node's state from its heartbeat, before and after NMT start.
        print("nmt_before", node.nmt.wait_for_heartbeat(timeout=5))
        node.sdo["Modes of operation"].raw = 8
        print("mode_display", node.sdo["Modes of operation display"].raw)
        print("statusword", hex(node.sdo["Statusword"].raw))

        # Segmented upload (31 bytes) and a segmented download read back.
        print("device_name", node.sdo["Manufacturer device name"].raw)
        node.sdo["User string"].raw = "written by python canopen"
        print("user_string", node.sdo["User string"].raw)

        # An abort for an object the drive does not have.
        try:
            node.sdo["Missing object"].raw
            print("abort none")
        except canopen.SdoAbortedError as e:
            print("abort", hex(e.code))

        # TPDO1 mapped by python canopen over SDO: statusword + position, on every SYNC.
        tpdo = node.tpdo[1]
        tpdo.clear()
        tpdo.add_variable("Statusword")
        tpdo.add_variable("Position actual value")
        tpdo.cob_id = 0x180 + node_id
        tpdo.trans_type = 1
        tpdo.enabled = True
        tpdo.save()
        seen = []
        tpdo.add_callback(
            lambda m: seen.append((m["Statusword"].raw, m["Position actual value"].raw))
        )
        node.nmt.state = "OPERATIONAL"
        print("nmt_after", node.nmt.wait_for_heartbeat(timeout=5))
        for _ in range(3):
            network.sync.transmit()
            time.sleep(0.5)
        print("tpdo_received", len(seen))
        if seen:
            print("tpdo_statusword", hex(seen[-1][0]))
            print("tpdo_position", seen[-1][1])
        print("position_sdo", node.sdo["Position actual value"].raw)
        node.nmt.state = "PRE-OPERATIONAL"
    finally:
        network.disconnect()


if __name__ == "__main__":
    main()
