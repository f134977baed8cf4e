#!/usr/bin/env python3
"""A granflow recording (``trajectory.mcap``) as numpy arrays.

Reads with the official ``mcap`` and ``mcap-protobuf-support`` packages, decoding every message
through the schemas embedded in the file (no granflow code, no generated classes)::

    pip install mcap==1.6.0 mcap-protobuf-support==0.6.0 numpy==2.4.6

Use (with ``tools/`` on ``sys.path`` or ``PYTHONPATH``)::

    from granflow_mcap import load
    rec = load("runs/run-0001/trajectory.mcap")
    rec.position.shape          # (frames, bodies, 3)
    rec.header["dt"], rec.header["box"]["lx"], rec.time[-1]

Arrays of :class:`Recording` (F frames, N mobile bodies, in the order of the file, which is id
order; every frame must hold the same bodies):

==================  ==============  ===================================================
``step``            (F,)            time step index (int64)
``time``            (F,)            ``step * dt`` [sqrt(d/g)], granflow's one clock
``kinetic_energy``  (F,)            translational + rotational [m g d]
``id``              (F, N)          body ids (uint32)
``species``         (F, N)          species ids (uint32), see ``header["species"]``
``position``        (F, N, 3)       centre of mass, UNWRAPPED across periodic x, z [d]
``velocity``        (F, N, 3)       [sqrt(g d)]
``omega``           (F, N, 3)       angular velocity, space frame [sqrt(g/d)]
``orientation``     (F, N, 4)       unit quaternion x, y, z, w (body to space)
==================  ==============  ===================================================

``header`` is a dict of the run header: ``schema_version``, ``granflow_version``, ``dt``
[sqrt(d/g)], ``sample_every`` [steps], ``inclination_deg``, ``gravity`` (3 values [g]),
``damping``, ``mobile_count``, ``box`` (``lx``, ``ly``, ``lz`` [d], ``periodic_x``,
``periodic_z``), ``species`` (list of dicts: ``id``, ``name``, ``mass`` [m], ``volume`` [d^3],
``inertia`` [m d^2], ``components`` (list of (offset (3,) [d], diameter [d])), ``frozen``,
``geometric_diameter`` [d]), ``base`` (the frozen base: ``id`` (B,), ``species`` (B,),
``position`` (B, 3), ``orientation`` (B, 4)), ``bins`` (``bin_dy``, ``y_min`` [d] or None) and
``config_toml`` (the run's configuration text).

A truncated recording (a killed run, no final MCAP magic) is read up to its last complete chunk,
as granflow reads it, with a ``UserWarning``; the warning is also in ``rec.warnings``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings as _warnings

import numpy as np
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

TOPIC_HEADER = "/granflow/header"
TOPIC_FRAME = "/granflow/frame"
MAGIC = b"\x89MCAP0\r\n"

__all__ = ["Recording", "load", "header_dict"]


@dataclasses.dataclass
class Recording:
    """A recording's header and frames as arrays (see the module documentation)."""

    path: str
    header: dict
    step: np.ndarray
    time: np.ndarray
    kinetic_energy: np.ndarray
    id: np.ndarray
    species: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    omega: np.ndarray
    orientation: np.ndarray
    warnings: list

    @property
    def frames(self) -> int:
        """Number of frames."""
        return len(self.step)

    @property
    def bodies(self) -> int:
        """Number of mobile bodies in each frame."""
        return self.id.shape[1]


def _vec(values, k):
    return np.asarray(values, dtype=np.float64).reshape(-1, k)


def _inclination(h) -> float:
    """The inclination [deg]: the header's (schema 2); for a schema-1 file, as granflow completes
    it, from the embedded configuration's ``chute.angle_deg``, else from the gravity vector."""
    if "inclination_deg" in h.DESCRIPTOR.fields_by_name:
        return h.inclination_deg
    try:
        return float(tomllib.loads(h.config_toml)["chute"]["angle_deg"])
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
        g = list(h.gravity)
        return math.degrees(math.atan2(g[0], -g[1])) if len(g) == 3 else math.nan


def _bins(h):
    if "bins" not in h.DESCRIPTOR.fields_by_name or not h.HasField("bins"):
        return None
    return {"bin_dy": h.bins.bin_dy, "y_min": h.bins.y_min}


def header_dict(h) -> dict:
    """The decoded ``granflow.v1.RunHeader`` message ``h`` as a dict of plain values."""
    b = h.box
    base = h.base
    return {
        "schema_version": h.schema_version,
        "granflow_version": h.granflow_version,
        "dt": h.dt,
        "sample_every": h.sample_every,
        "inclination_deg": _inclination(h),
        "gravity": list(h.gravity),
        "damping": h.damping,
        "mobile_count": h.mobile_count,
        "box": {"lx": b.lx, "ly": b.ly, "lz": b.lz, "periodic_x": b.periodic_x, "periodic_z": b.periodic_z},
        "species": [
            {
                "id": s.id,
                "name": s.name,
                "mass": s.mass,
                "volume": s.volume,
                "inertia": list(s.inertia),
                "components": [(np.asarray(c.offset, dtype=np.float64), c.diameter) for c in s.components],
                "frozen": s.frozen,
                "geometric_diameter": s.geometric_diameter,
            }
            for s in h.species
        ],
        "base": {
            "id": np.asarray(base.id, dtype=np.uint32),
            "species": np.asarray(base.species, dtype=np.uint32),
            "position": _vec(base.position, 3),
            "orientation": _vec(base.orientation, 4),
        },
        "bins": _bins(h),
        "config_toml": h.config_toml,
    }


def _messages(path, warn):
    """(topic, decoded message) of the header and frame topics, in file order; a cut file ends
    the iteration with a warning."""
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        f.seek(max(size - len(MAGIC), 0))
        finished = size >= 2 * len(MAGIC) and f.read(len(MAGIC)) == MAGIC
        f.seek(0)
        yield from _decoded(f, path, finished, warn)


def _decoded(f, path, finished, warn):
    schemas, channels, decoders = {}, {}, {}
    factory = DecoderFactory()
    reader = StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True)
    try:
        for rec in reader.records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels[rec.channel_id]
                if ch.topic not in (TOPIC_HEADER, TOPIC_FRAME):
                    continue
                dec = decoders.get(rec.channel_id)
                if dec is None:
                    dec = decoders[rec.channel_id] = factory.decoder_for(ch.message_encoding, schemas[ch.schema_id])
                yield ch.topic, dec(rec.data)
    except (EndOfFile, RecordLengthLimitExceeded) as e:
        if finished:
            raise
        why = type(e).__name__ + (f": {e}" if str(e) else "")
        warn(f"{path}: truncated recording (the run was not finished), read up to the last complete chunk ({why})")


def load(path, every: int = 1) -> Recording:
    """Reads the recording at ``path``: the header and every ``every``-th frame as arrays."""
    if every < 1:
        raise ValueError(f"every = {every}: must be at least 1")
    found = []

    def warn(msg):
        found.append(msg)
        _warnings.warn(msg, stacklevel=3)

    header, frames, k = None, [], 0
    for topic, msg in _messages(path, warn):
        if topic == TOPIC_HEADER:
            if header is not None:
                raise ValueError(f"{path}: a second run header")
            header = msg
        elif header is None:
            raise ValueError(f"{path}: a frame before the run header")
        else:
            if k % every == 0:
                frames.append(msg)
            k += 1
    if header is None:
        raise ValueError(f"{path}: no granflow run header (not a granflow recording?)")
    return _stack(str(path), header, frames, found)


def _stack(path, header, frames, found) -> Recording:
    """The frames' packed arrays stacked into (frames, bodies, k) arrays."""
    n = len(frames[0].id) if frames else int(header.mobile_count)
    ids = np.zeros((len(frames), n), dtype=np.uint32)
    for i, f in enumerate(frames):
        if len(f.id) != n:
            raise ValueError(f"{path}: frame {i} has {len(f.id)} bodies, the first {n}")
        ids[i] = np.asarray(f.id, dtype=np.uint32)
    if len(frames) and not (ids == ids[0]).all():
        raise ValueError(f"{path}: the frames do not hold the same bodies in the same order")

    def arr(field, k):
        out = np.zeros((len(frames), n, k), dtype=np.float64)
        for i, f in enumerate(frames):
            out[i] = _vec(getattr(f, field), k)
        return out

    step = np.asarray([f.step for f in frames], dtype=np.int64)
    return Recording(
        path=path,
        header=header_dict(header),
        step=step,
        # the same IEEE product as granflow's step as f64 * dt
        time=step.astype(np.float64) * header.dt,
        kinetic_energy=np.asarray([f.kinetic_energy for f in frames], dtype=np.float64),
        id=ids,
        species=np.asarray([np.asarray(f.species, dtype=np.uint32) for f in frames], dtype=np.uint32).reshape(len(frames), n),
        position=arr("position", 3),
        velocity=arr("velocity", 3),
        omega=arr("angular_velocity", 3),
        orientation=arr("orientation", 4),
        warnings=found,
    )


if __name__ == "__main__":
    import sys

    r = load(sys.argv[1])
    print(f"{r.path}: {r.frames} frames of {r.bodies} bodies, t = {r.time[0] if r.frames else '-'} .. "
          f"{r.time[-1] if r.frames else '-'}, dt = {r.header['dt']}, box {r.header['box']}")
