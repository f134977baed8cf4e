#!/usr/bin/env python3
"""A Foxglove WebSocket client for granflow's live view (`granflow run --live`), for tests and a
quick look from a terminal.

Connects with the Foxglove SDK subprotocol, reads the server's channel advertisements, subscribes
to the 3D scene, the thermo samples and the run header, decodes each message with the schema the
server advertised (thermo and header through the embedded FileDescriptorSet; scenes also with the
static `foxglove_schemas_protobuf` class), then disconnects and prints a JSON summary.

    pip install websockets==13.1 protobuf foxglove-schemas-protobuf==0.4.0
    python3 tools/foxglove_live_client.py ws://127.0.0.1:8765 --scenes 3 --thermo 3
"""

import argparse
import asyncio
import base64
import json
import math
import struct
import sys

try:
    import websockets
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
except ImportError as e:  # pragma: no cover
    print(f"foxglove_live_client.py: missing package ({e}); pip install websockets==13.1 "
          "protobuf foxglove-schemas-protobuf==0.4.0", file=sys.stderr)
    sys.exit(2)

SUBPROTOCOLS = ["foxglove.sdk.v1"]
WANTED = ("/viz/particles", "/granflow/thermo", "/granflow/header")


def message_class(channel):
    """The protobuf class of a channel, from the schema the server advertised."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


async def watch(url, want_scenes, want_thermo, timeout):
    out = {"url": url, "channels": {}, "scenes": 0, "thermo": [], "headers": 0, "spheres": None}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        out["subprotocol"] = ws.subprotocol
        subs, classes = {}, {}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while out["scenes"] < want_scenes or len(out["thermo"]) < want_thermo or out["headers"] < 1:
            left = deadline - loop.time()
            if left <= 0:
                break
            try:
                raw = await asyncio.wait_for(ws.recv(), left)
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "serverInfo":
                    out["server"] = msg.get("name")
                if msg.get("op") == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        out["channels"][ch["topic"]] = ch["schemaName"]
                        if ch["topic"] in WANTED and ch["id"] not in [c for c, _ in subs.values()]:
                            sid = len(subs) + 1
                            subs[sid] = (ch["id"], ch["topic"])
                            classes[sid] = message_class(ch)
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            if raw[0] != 0x01:  # only message data
                continue
            sid, log_time = struct.unpack_from("<IQ", raw, 1)
            payload = raw[13:]
            topic = subs[sid][1]
            msg = classes[sid].FromString(payload)
            if topic == "/viz/particles":
                static = SceneUpdate.FromString(payload)
                n = sum(len(e.spheres) for e in static.entities)
                out["spheres"] = n if out["spheres"] is None else max(out["spheres"], n)
                out["scenes"] += 1
            elif topic == "/granflow/thermo":
                out["thermo"].append({
                    "step": msg.step, "time": msg.time, "log_time_ns": log_time,
                    "kinetic_energy": msg.kinetic_energy_translational + msg.kinetic_energy_rotational,
                    "mean_vx": msg.mean_vx, "species": len(msg.species_id),
                    # NaN at the first sample (no speed yet): JSON has no NaN
                    "body_steps_per_second": msg.body_steps_per_second
                    if math.isfinite(msg.body_steps_per_second) else None,
                })
            elif topic == "/granflow/header":
                out["headers"] += 1
                out["mobile_count"] = msg.mobile_count
                out["dt"] = msg.dt
    out["ok"] = out["scenes"] >= want_scenes and len(out["thermo"]) >= want_thermo and out["headers"] >= 1
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url")
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--thermo", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=60.0)
    a = ap.parse_args()
    out = asyncio.run(watch(a.url, a.scenes, a.thermo, a.timeout))
    print(json.dumps(out))
    sys.exit(0 if out["ok"] else 1)


if __name__ == "__main__":
    main()
