#!/usr/bin/env python3
"""A Foxglove WebSocket client for cangate's live view, written from the protocol's public
description (foxglove/ws-protocol docs/spec.md; subprotocol `foxglove.sdk.v1` of the SDK's
server), with the `websockets` package. Nothing in cangate is used.

    live_client.py URL SECONDS TOPIC...

Connects (then prints `connected` on stderr), reads `serverInfo` and the `advertise` messages,
subscribes to every TOPIC as soon as it is advertised, and collects binary message-data frames
(opcode 1, subscription id u32 LE, log time u64 LE, payload) until the server closes the
connection or SECONDS pass. Prints one JSON object: the server's name and capabilities, the
topics advertised with their schema names and encodings, and per subscribed topic the log times
and the decoded JSON payloads (at most 400 kept, evenly spread).
"""

import asyncio
import json
import struct
import sys

import websockets


async def collect(url, seconds, wanted):
    out = {"server": None, "channels": {}, "topics": {t: {"log_times": [], "payloads": []} for t in wanted}}
    sub_topic = {}
    next_sub = 1
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        out["subprotocol"] = ws.subprotocol
        # For a test that waits for the client before it makes traffic.
        print("connected", file=sys.stderr, flush=True)
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while True:
            left = end - loop.time()
            if left <= 0:
                break
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=left)
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(msg, str):
                m = json.loads(msg)
                op = m.get("op")
                if op == "serverInfo":
                    out["server"] = {"name": m.get("name"), "capabilities": m.get("capabilities")}
                elif op == "advertise":
                    subs = []
                    for ch in m["channels"]:
                        out["channels"][ch["topic"]] = {
                            "id": ch["id"],
                            "encoding": ch["encoding"],
                            "schemaName": ch["schemaName"],
                            "schemaEncoding": ch.get("schemaEncoding"),
                        }
                        if ch["topic"] in wanted and ch["topic"] not in sub_topic.values():
                            subs.append({"id": next_sub, "channelId": ch["id"]})
                            sub_topic[next_sub] = ch["topic"]
                            next_sub += 1
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if len(msg) < 13 or msg[0] != 1:
                continue
            sub, log_time = struct.unpack_from("<IQ", msg, 1)
            topic = sub_topic.get(sub)
            if topic is None:
                continue
            t = out["topics"][topic]
            t["log_times"].append(log_time)
            t["payloads"].append(json.loads(msg[13:].decode("utf-8")))
    for t in out["topics"].values():
        p = t["payloads"]
        if len(p) > 400:
            step = len(p) / 400
            t["payloads"] = [p[int(i * step)] for i in range(400)]
    return out


def main():
    url, seconds, wanted = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
    print(json.dumps(asyncio.run(collect(url, seconds, wanted))))


if __name__ == "__main__":
    main()
