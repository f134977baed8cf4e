#!/usr/bin/env python3
"""Independent checker of granflow MCAP recordings.

Uses only the PyPI packages ``mcap`` (1.6), ``mcap-protobuf-support`` (0.6) and
``foxglove-schemas-protobuf`` (0.4):

    pip install mcap==1.6.0 mcap-protobuf-support==0.6.0 foxglove-schemas-protobuf==0.4.0

Checks:
  * a linear pass with CRC validation (chunk and data-section CRCs), summary and footer present,
    summary statistics agree with the linear pass;
  * EVERY message is decoded through the schema embedded in the file
    (``mcap_protobuf.decoder.DecoderFactory``); scene updates are also decoded with the static
    ``foxglove_schemas_protobuf`` class (wire compatibility with Foxglove's definitions);
  * exactly one run header, first, with schema_version 2 (a finite inclination_deg whose
    gravity direction matches, and slab bins); the run_config metadata and the config.toml
    attachment match it;
  * frames: counts (``--expect-frames``), bodies per frame (``--expect-bodies``), packed array
    lengths, unit quaternions, strictly increasing steps;
  * every channel: log_time non-decreasing in file order, publish_time == log_time, and for
    granflow messages log_time == round(step * dt * 1e9);
  * thermo samples: log_time of their step, per-species arrays of one length, and at the step of
    a frame its kinetic energy (translation + rotation) and mass-weighted mean v_x;
  * scene updates: one per ``viz_every`` frames (from the run_config metadata), at the time of a
    frame, frame_id "world", stable entity ids, opaque colours, positive sizes.

Prints a JSON summary (also written to ``--json OUT``) and exits 1 on any failure.
"""

import argparse
import json
import math
import sys
from collections import Counter, defaultdict

try:
    from mcap.reader import make_reader
    from mcap.records import (
        Attachment,
        Channel,
        Chunk,
        ChunkIndex,
        DataEnd,
        Footer,
        Message,
        MessageIndex,
        Metadata,
        Schema,
        Statistics,
    )
    from mcap.stream_reader import StreamReader
    from mcap_protobuf.decoder import DecoderFactory
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
except ImportError as e:  # pragma: no cover
    print(
        f"check_mcap.py: missing package ({e}); pip install mcap==1.6.0 "
        "mcap-protobuf-support==0.6.0 foxglove-schemas-protobuf==0.4.0",
        file=sys.stderr,
    )
    sys.exit(2)

TOPIC_HEADER = "/granflow/header"
TOPIC_FRAME = "/granflow/frame"
TOPIC_CONTACTS = "/granflow/contacts"
TOPIC_VIZ = "/viz/particles"
TOPIC_THERMO = "/granflow/thermo"
EXPECTED_SCHEMA = {
    TOPIC_HEADER: "granflow.v1.RunHeader",
    TOPIC_FRAME: "granflow.v1.Frame",
    TOPIC_CONTACTS: "granflow.v1.ContactRecord",
    TOPIC_VIZ: "foxglove.SceneUpdate",
    TOPIC_THERMO: "granflow.v1.Thermo",
}
QUAT_TOL = 1e-6
MAX_FAILURES_PER_KIND = 5


class Checker:
    def __init__(self):
        self.failures = []
        self._kinds = Counter()

    def fail(self, kind, msg):
        self._kinds[kind] += 1
        if self._kinds[kind] <= MAX_FAILURES_PER_KIND:
            self.failures.append(f"{kind}: {msg}")
        elif self._kinds[kind] == MAX_FAILURES_PER_KIND + 1:
            self.failures.append(f"{kind}: ... (more failures of this kind)")

    def check(self, cond, kind, msg):
        if not cond:
            self.fail(kind, msg)
        return cond


def sim_time_ns(step, dt):
    # Same operations and rounding (ties to even) as granflow's record::sim_time_ns.
    return round(step * dt * 1e9)


def check_frame(c, f, dt, log_time, n_expected):
    n = len(f.id)
    where = f"frame step {f.step}"
    c.check(len(f.species) == n, "layout", f"{where}: {len(f.species)} species for {n} ids")
    for name, per in (("position", 3), ("orientation", 4), ("velocity", 3), ("angular_velocity", 3)):
        got = len(getattr(f, name))
        c.check(got == per * n, "layout", f"{where}: {name} has {got} values, expected {per * n}")
    if len(f.contact_stress):
        c.check(len(f.contact_stress) == 9 * n, "layout", f"{where}: contact_stress has {len(f.contact_stress)} values")
    if len(f.base_force):
        c.check(len(f.base_force) == 3, "layout", f"{where}: base_force has {len(f.base_force)} values")
    if n_expected is not None:
        c.check(n == n_expected, "bodies", f"{where}: {n} bodies, expected {n_expected}")
    o = f.orientation
    for k in range(min(n, len(o) // 4)):
        norm = math.sqrt(o[4 * k] ** 2 + o[4 * k + 1] ** 2 + o[4 * k + 2] ** 2 + o[4 * k + 3] ** 2)
        if not c.check(abs(norm - 1.0) < QUAT_TOL, "quaternion", f"{where}: body {f.id[k]} |q| = {norm}"):
            break
    c.check(
        log_time == sim_time_ns(f.step, dt),
        "log_time",
        f"{where}: log_time {log_time} != round(step*dt*1e9) = {sim_time_ns(f.step, dt)}",
    )
    c.check(math.isclose(f.time, f.step * dt, rel_tol=1e-7, abs_tol=1e-9), "time", f"{where}: time {f.time} != step*dt")


def check_scene(c, scene, static, log_time):
    where = f"scene at {log_time} ns"
    ids = [e.id for e in scene.entities]
    c.check(len(ids) == len(set(ids)), "scene", f"{where}: duplicate entity ids {ids}")
    spheres = 0
    for e in scene.entities:
        c.check(e.frame_id == "world", "scene", f"{where}: entity {e.id} frame_id {e.frame_id!r}")
        c.check(e.id == "base" or e.id.startswith("species-"), "scene", f"{where}: entity id {e.id!r}")
        ts = e.timestamp.seconds * 1_000_000_000 + e.timestamp.nanos
        c.check(ts == log_time, "scene", f"{where}: entity {e.id} timestamp {ts} != log_time")
        for s in e.spheres:
            spheres += 1
            if not c.check(s.color.a == 1.0, "scene", f"{where}: entity {e.id} sphere alpha {s.color.a}"):
                break
            if not c.check(s.size.x > 0 and s.size.x == s.size.y == s.size.z, "scene", f"{where}: sphere size {s.size}"):
                break
    static_spheres = sum(len(e.spheres) for e in static.entities)
    c.check(static_spheres == spheres, "scene", f"{where}: static foxglove class sees {static_spheres} spheres, not {spheres}")
    return spheres


def check_thermo(c, msg, header, log_time, frame, thermo):
    """One thermo sample: its log time, array lengths, and against the frame of its step."""
    where = f"thermo step {msg.step}"
    c.check(log_time == sim_time_ns(msg.step, header.dt), "log_time", f"{where}: log_time {log_time}")
    n = len(msg.species_id)
    c.check(len(msg.mean_vx_species) == n and len(msg.centroid_height) == n, "layout",
            f"{where}: per-species arrays of lengths {n}, {len(msg.mean_vx_species)}, {len(msg.centroid_height)}")
    c.check(msg.kinetic_energy_translational >= 0 and msg.kinetic_energy_rotational >= 0, "thermo",
            f"{where}: negative kinetic energy")
    if frame is not None:
        ke = msg.kinetic_energy_translational + msg.kinetic_energy_rotational
        c.check(abs(ke - frame.kinetic_energy) <= 1e-9 * max(1.0, abs(frame.kinetic_energy)), "thermo",
                f"{where}: kinetic energy {ke} != frame's {frame.kinetic_energy}")
        mass = {s.id: s.mass for s in header.species}
        m = [mass[s] for s in frame.species]
        vx = sum(mk * frame.velocity[3 * k] for k, mk in enumerate(m)) / sum(m) if m else 0.0
        c.check(abs(vx - msg.mean_vx) <= 1e-9 * max(1.0, abs(vx)), "thermo",
                f"{where}: mean v_x {msg.mean_vx} != frame's {vx}")
        thermo["matched_frames"] += 1
    if thermo["count"] == 0:
        thermo["first_step"] = msg.step
    thermo["count"] += 1
    thermo["last_step"] = msg.step


def run(path, expect_frames, expect_bodies):
    c = Checker()
    out = {"file": path, "ok": False}
    factory = DecoderFactory()
    schemas, channels, decoders = {}, {}, {}
    counts = Counter()
    last_time = {}
    records = Counter()
    linear_messages = 0
    header = None
    frames = {"count": 0, "first_step": None, "last_step": None, "bodies": None, "min_bodies": None, "max_bodies": None}
    frame_times = []
    scenes = {"count": 0, "spheres_first": None, "times": []}
    contacts = {"count": 0, "contacts_total": 0}
    thermo = {"count": 0, "matched_frames": 0, "first_step": None, "last_step": None}
    frame_by_step = {}
    metadata, attachments = {}, {}
    stats = None
    last_step = None
    first_message = True

    with open(path, "rb") as f:
        # Pass 1: linear, CRC-validated, every message decoded through the embedded schemas.
        for rec in StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records:
            records[type(rec).__name__] += 1
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                want = EXPECTED_SCHEMA.get(rec.topic)
                sname = schemas[rec.schema_id].name if rec.schema_id in schemas else None
                if want is not None:
                    c.check(sname == want, "schema", f"{rec.topic}: schema {sname!r}, expected {want!r}")
                c.check(rec.message_encoding == "protobuf", "schema", f"{rec.topic}: encoding {rec.message_encoding!r}")
            elif isinstance(rec, Metadata):
                metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Attachment):
                attachments[rec.name] = (rec.media_type, bytes(rec.data))
            elif isinstance(rec, Statistics):
                stats = rec
            elif isinstance(rec, Message):
                linear_messages += 1
                ch = channels.get(rec.channel_id)
                if not c.check(ch is not None, "structure", f"message on unknown channel {rec.channel_id}"):
                    continue
                topic = ch.topic
                counts[topic] += 1
                c.check(rec.publish_time == rec.log_time, "log_time", f"{topic}: publish_time != log_time")
                prev = last_time.get(topic)
                c.check(prev is None or rec.log_time >= prev, "log_time", f"{topic}: log_time {rec.log_time} < previous {prev}")
                last_time[topic] = rec.log_time
                dec = decoders.get(rec.channel_id)
                if dec is None:
                    dec = factory.decoder_for(ch.message_encoding, schemas.get(ch.schema_id))
                    if not c.check(dec is not None, "decode", f"{topic}: no decoder from the embedded schema"):
                        continue
                    decoders[rec.channel_id] = dec
                try:
                    msg = dec(rec.data)
                except Exception as e:  # noqa: BLE001
                    c.fail("decode", f"{topic}: {e}")
                    continue
                if first_message:
                    c.check(topic == TOPIC_HEADER, "structure", f"the first message is on {topic}, not {TOPIC_HEADER}")
                    first_message = False
                if topic == TOPIC_HEADER:
                    c.check(header is None, "structure", "more than one run header")
                    header = msg
                    c.check(msg.schema_version == 2, "schema", f"schema_version {msg.schema_version}, expected 2")
                    beta = math.radians(msg.inclination_deg)
                    g = list(msg.gravity)
                    gn = math.sqrt(sum(x * x for x in g)) if len(g) == 3 else 0.0
                    c.check(gn > 0 and abs(g[0] / gn - math.sin(beta)) < 1e-12 and abs(g[1] / gn + math.cos(beta)) < 1e-12,
                            "schema", f"inclination_deg {msg.inclination_deg} does not match gravity {g}")
                    c.check(msg.HasField("bins") and msg.bins.bin_dy > 0, "schema", "no slab bins in the header")
                    c.check(rec.log_time == 0, "log_time", f"header log_time {rec.log_time}, expected 0")
                elif header is None:
                    c.fail("structure", f"message on {topic} before the run header")
                elif topic == TOPIC_FRAME:
                    check_frame(c, msg, header.dt, rec.log_time, expect_bodies)
                    c.check(last_step is None or msg.step > last_step, "step", f"frame step {msg.step} after {last_step}")
                    last_step = msg.step
                    n = len(msg.id)
                    if frames["count"] == 0:
                        frames["first_step"] = msg.step
                        frames["bodies"] = n
                        frames["first_time"] = msg.time
                        frames["first_body_id"] = msg.id[0] if n else None
                        frames["first_body_position"] = list(msg.position[0:3])
                        frames["first_body_orientation"] = list(msg.orientation[0:4])
                        frames["first_kinetic_energy"] = msg.kinetic_energy
                        frames["first_base_force"] = list(msg.base_force)
                    frames["count"] += 1
                    frames["last_step"] = msg.step
                    frames["last_time"] = msg.time
                    frames["min_bodies"] = n if frames["min_bodies"] is None else min(frames["min_bodies"], n)
                    frames["max_bodies"] = n if frames["max_bodies"] is None else max(frames["max_bodies"], n)
                    frame_times.append(rec.log_time)
                    frame_by_step[msg.step] = msg
                elif topic == TOPIC_THERMO:
                    check_thermo(c, msg, header, rec.log_time, frame_by_step.get(msg.step), thermo)
                elif topic == TOPIC_CONTACTS:
                    m = len(msg.body_i)
                    c.check(len(msg.body_j) == m and len(msg.force) == 3 * m and len(msg.branch) == 3 * m,
                            "layout", f"contact record step {msg.step}: inconsistent array lengths")
                    c.check(rec.log_time == sim_time_ns(msg.step, header.dt), "log_time",
                            f"contacts step {msg.step}: log_time {rec.log_time} != {sim_time_ns(msg.step, header.dt)}")
                    contacts["count"] += 1
                    contacts["contacts_total"] += m
                elif topic == TOPIC_VIZ:
                    static = SceneUpdate.FromString(bytes(rec.data))
                    n_spheres = check_scene(c, msg, static, rec.log_time)
                    if scenes["count"] == 0:
                        scenes["spheres_first"] = n_spheres
                        scenes["entities_first"] = [e.id for e in msg.entities]
                    scenes["count"] += 1
                    scenes["times"].append(rec.log_time)

        # Pass 2: the indexed reader (summary, statistics, metadata and attachment indexes).
        f.seek(0)
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if c.check(summary is not None, "summary", "no summary section"):
            st = summary.statistics
            if c.check(st is not None, "summary", "no statistics record"):
                c.check(st.message_count == linear_messages, "summary",
                        f"statistics count {st.message_count} != {linear_messages} messages read")
                c.check(st.chunk_count == records["Chunk"] or records["Chunk"] == 0, "summary",
                        f"statistics chunk_count {st.chunk_count}")
            c.check(len(summary.chunk_indexes) > 0, "summary", "no chunk indexes")
            indexed_meta = {m.name for m in reader.iter_metadata()}
            c.check("run_config" in indexed_meta, "summary", "run_config metadata not indexed")
            indexed_att = {a.name for a in reader.iter_attachments()}
            c.check("config.toml" in indexed_att, "summary", "config.toml attachment not indexed")
    c.check(records["Footer"] == 1 and records["DataEnd"] == 1, "structure", "missing DataEnd or Footer")
    c.check(records["MessageIndex"] > 0, "structure", "no message indexes")

    # Cross checks.
    c.check(header is not None, "structure", "no run header")
    config = metadata.get("run_config")
    if c.check(config is not None, "metadata", "no run_config metadata") and header is not None:
        c.check(config.get("schema_version") == "2", "metadata", f"run_config schema_version {config.get('schema_version')}")
        c.check(config.get("mobile_count") == str(header.mobile_count), "metadata", "run_config mobile_count differs from the header")
    att = attachments.get("config.toml")
    if c.check(att is not None, "attachment", "no config.toml attachment") and header is not None:
        c.check(att[0] == "application/toml", "attachment", f"media type {att[0]}")
        c.check(att[1].decode("utf-8") == header.config_toml, "attachment", "config.toml differs from header.config_toml")
    if expect_frames is not None:
        c.check(frames["count"] == expect_frames, "frames", f"{frames['count']} frames, expected {expect_frames}")
    if header is not None and expect_bodies is not None:
        c.check(header.mobile_count == expect_bodies, "bodies", f"header mobile_count {header.mobile_count}, expected {expect_bodies}")
    viz_every = int(config.get("recorder.viz_every", "0")) if config else 0
    if viz_every > 0:
        want_times = frame_times[::viz_every]
        c.check(scenes["times"] == want_times, "scene",
                f"{scenes['count']} scenes at {scenes['times'][:5]}..., expected one every {viz_every} frames ({len(want_times)})")
    for topic in (TOPIC_HEADER, TOPIC_FRAME):
        c.check(counts[topic] > 0, "structure", f"no message on {topic}")

    out["thermo"] = thermo
    del scenes["times"]
    out["topics"] = {
        ch.topic: {"messages": counts[ch.topic], "schema": schemas[ch.schema_id].name if ch.schema_id in schemas else ""}
        for ch in channels.values()
    }
    if header is not None:
        out["header"] = {
            "schema_version": header.schema_version,
            "inclination_deg": header.inclination_deg,
            "granflow_version": header.granflow_version,
            "dt": header.dt,
            "sample_every": header.sample_every,
            "mobile_count": header.mobile_count,
            "base_count": len(header.base.id),
            "species": [{"id": s.id, "name": s.name, "components": len(s.components)} for s in header.species],
        }
    out["frames"] = frames
    out["scenes"] = scenes
    out["contacts"] = contacts
    out["records"] = dict(records)
    out["statistics"] = {"message_count": stats.message_count, "chunk_count": stats.chunk_count} if stats else None
    out["failures"] = c.failures
    out["ok"] = not c.failures
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file", help="granflow .mcap recording")
    ap.add_argument("--expect-frames", type=int, default=None, help="expected number of frames")
    ap.add_argument("--expect-bodies", type=int, default=None, help="expected bodies in every frame")
    ap.add_argument("--json", default=None, metavar="OUT", help="also write the JSON summary here")
    args = ap.parse_args()
    try:
        out = run(args.file, args.expect_frames, args.expect_bodies)
    except Exception as e:  # noqa: BLE001 - any reader error means a bad file
        out = {"file": args.file, "ok": False, "failures": [f"read: {type(e).__name__}: {e}"]}
    text = json.dumps(out, indent=2, sort_keys=True)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    if not out["ok"]:
        print(f"check_mcap.py: FAILED ({len(out['failures'])} problems)", file=sys.stderr)
        for msg in out["failures"]:
            print(f"  {msg}", file=sys.stderr)
        return 1
    print(f"check_mcap.py: OK ({args.file})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
