"""Encodings of the session file's messages: topics, binary sample batches, json schemas.

The layout is described for people in ``docs/session-format.md``; this module is its single
source of truth in code. The writer and the reader both import it, so they cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
import types
import typing
from dataclasses import asdict
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.stream import SAMPLE_UNITS, Event, Health

#: Identifies our files: the MCAP header's ``library`` field starts with this.
LIBRARY_PREFIX = "wbv-lab-daq-session"
FORMAT_VERSION = 3
PROFILE = ""

RAW_PREFIX = "/raw/"
SAMPLES_PREFIX = "/samples/"
PREVIEW_PREFIX = "/preview/"
EVENTS_TOPIC = "/events"
HEALTH_TOPIC = "/health"
#: A checked copy of every metadata record (metadata records themselves have no CRC).
METADATA_TOPIC = "/metadata"

#: Metadata records that identify a session; each also has its copy on METADATA_TOPIC.
IDENTITY = ("session", "subject", "rig", "protocol")
#: Written by the writer at close: per placement counts of the sample batches
#: (``counts.SensorStats.to_record``), so that opening a complete file needs no sample chunk.
SENSORS_RECORD = "sensors"
#: Written by ``copy_trials_from``: where a resumed session's copied trials came from.
RESUME_RECORD = "resume"
#: Written by ``recover``: the file it was recovered from and what was lost there.
RECOVERED_RECORD = "recovered"

#: Message encodings of our two custom binary channels (no schema record: self-described).
RAW_ENCODING = "wbv.raw-bytes"
SAMPLES_ENCODING = "wbv.sample-batch.v2"

PREVIEW_RATE_HZ = 50.0

# Sample batch header: magic, first_index, n, number of columns, length of the names field.
# Version 2 ("WSB2") stores t_ns as differences (the first one absolute): the sample-time model's
# times step by the same ~625000 ns, which zstd then packs to almost nothing, where absolute
# int64 times cost ~3 bytes per sample. Version 1 ("WSB1", absolute times) is still read.
_SB_MAGIC = b"WSB2"
_SB_MAGIC_V1 = b"WSB1"
SB_MAGICS = (_SB_MAGIC, _SB_MAGIC_V1)
_SB_HEAD = struct.Struct("<4sqIHH")


def encode_samples(first_index: int, t_ns: NDArray[np.int64], columns: dict[str, Any]) -> bytes:
    """Encode one sample batch: header, int64 ``t_ns`` differences (the first one is the
    first time itself), then one float32 block per column.

    The names field is padded so the arrays start 8-byte aligned.
    """
    names = ",".join(columns).encode("ascii")
    pad = (-(_SB_HEAD.size + len(names))) % 8
    n = int(t_ns.shape[0])
    head = _SB_HEAD.pack(_SB_MAGIC, int(first_index), n, len(columns), len(names) + pad)
    t = np.asarray(t_ns, dtype="<i8")
    dt = np.empty(n, dtype="<i8")
    dt[:1] = t[:1]
    np.subtract(t[1:], t[:-1], out=dt[1:])
    parts = [head, names, b"\0" * pad, dt.tobytes()]
    for arr in columns.values():
        col = np.asarray(arr, dtype="<f4")
        if col.shape != (n,):
            raise ValueError(f"a column has shape {col.shape}, the batch has {n} samples")
        parts.append(col.tobytes())
    return b"".join(parts)


def samples_header(
    buf: bytes | memoryview, offset: int = 0
) -> tuple[int, int, tuple[str, ...], int]:
    """Parse a sample batch header: (first_index, n, column names, offset of the t_ns array)."""
    magic, first_index, n, _ncols, names_len = _SB_HEAD.unpack_from(buf, offset)
    if magic not in SB_MAGICS:
        raise ValueError("not a sample batch message")
    start = offset + _SB_HEAD.size
    raw_names = bytes(buf[start : start + names_len]).rstrip(b"\0").decode("ascii")
    names = tuple(raw_names.split(",")) if raw_names else ()
    return int(first_index), int(n), names, start + names_len


def decode_samples(
    buf: bytes | memoryview, offset: int = 0
) -> tuple[int, NDArray[np.int64], tuple[str, ...], NDArray[np.float32]]:
    """Decode a sample batch: (first_index, t_ns, names, (ncols, n) float32); the columns are
    not copied."""
    first_index, n, names, data = samples_header(buf, offset)
    t_ns = np.frombuffer(buf, dtype="<i8", count=n, offset=data)
    if bytes(buf[offset : offset + 4]) == _SB_MAGIC:
        t_ns = np.cumsum(t_ns, dtype=np.int64)
    block = np.frombuffer(buf, dtype="<f4", count=n * len(names), offset=data + 8 * n)
    return first_index, t_ns, names, block.reshape(len(names), n)


def _timestamp(t_ns: int) -> dict[str, int]:
    # Foxglove reads {sec, nsec} objects named "timestamp" as the message time.
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def encode_event(event: Event) -> bytes:
    """Event as json (with a Foxglove ``timestamp``)."""
    d = asdict(event)
    d["timestamp"] = _timestamp(event.t_ns)
    return json.dumps(d, separators=(",", ":"), default=str).encode()


def decode_event(data: bytes | memoryview) -> Event:
    """Inverse of :func:`encode_event`."""
    d = json.loads(bytes(data))
    d.pop("timestamp", None)
    return Event(**d)


def encode_health(health: Health) -> bytes:
    """Health as json (with a Foxglove ``timestamp``)."""
    d = asdict(health)
    d["timestamp"] = _timestamp(health.t_ns)
    return json.dumps(d, separators=(",", ":")).encode()


def decode_health(data: bytes | memoryview) -> Health:
    """Inverse of :func:`encode_health`."""
    d = json.loads(bytes(data))
    d.pop("timestamp", None)
    return Health(**d)


def encode_preview(t_ns: int, names: list[str], values: list[float]) -> bytes:
    """One preview sample as json: ``timestamp``, ``t_ns`` and one number per column."""
    sec, nsec = divmod(t_ns, 1_000_000_000)
    fields = "".join(
        f',"{k}":{v:.6g}' if math.isfinite(v) else f',"{k}":null'
        for k, v in zip(names, values, strict=True)
    )
    return f'{{"timestamp":{{"sec":{sec},"nsec":{nsec}}},"t_ns":{t_ns}{fields}}}'.encode()


_PREVIEW_FORMATS: dict[tuple[str, ...], str] = {}


def encode_preview_row(t_ns: int, names: tuple[str, ...], values: list[float]) -> bytes:
    """Same bytes as :func:`encode_preview`, with one cached %-format per column set.

    This runs ~200 times per second of session; json.dumps or per-value f-strings are slow.
    """
    fmt = _PREVIEW_FORMATS.get(names)
    if fmt is None:
        fmt = _PREVIEW_FORMATS[names] = (
            '{"timestamp":{"sec":%d,"nsec":%d},"t_ns":%d'
            + "".join(f',"{k}":%.6g' for k in names) + "}")
    if not all(map(math.isfinite, values)):
        return encode_preview(t_ns, list(names), values)
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return (fmt % (sec, nsec, t_ns, *values)).encode()


_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}

_JSON_TYPES: dict[Any, str] = {int: "integer", float: "number", str: "string", bool: "boolean",
                               type(None): "null", dict: "object"}


def dataclass_schema(cls: type, title: str, description: str) -> dict[str, Any]:
    """The json schema of ``cls``'s messages (``asdict`` and a Foxglove ``timestamp``),
    generated from its fields: their types, and the ``StrEnum`` that a field's
    ``metadata["enum"]`` names for its allowed values. Fields without a default are required.
    """
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = {"timestamp": _TIME}
    required = ["timestamp"]
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        parts = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
        names = [_JSON_TYPES[typing.get_origin(t) or t] for t in parts]
        prop: dict[str, Any] = {"type": names[0] if len(names) == 1 else names}
        enum = f.metadata.get("enum")
        if enum is not None:
            prop["enum"] = [m.value for m in enum] + ([None] if "null" in names else [])
        props[f.name] = prop
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    return {"title": title, "description": description, "type": "object",
            "properties": props, "required": required}


EVENT_SCHEMA = dataclass_schema(Event, "wbv.Event",
                                "A session event; times are session-clock integer ns.")
HEALTH_SCHEMA = dataclass_schema(
    Health, "wbv.Health",
    "Sensor health over the last ~1 s; counters are totals since start.")

PREVIEW_SCHEMA: dict[str, Any] = {
    "title": "wbv.PreviewSample",
    "description": f"One decimated sample (~{PREVIEW_RATE_HZ:g} Hz). Units: {SAMPLE_UNITS}.",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "t_ns": {"type": "integer"},
        **{name: {"type": "number"} for name in SAMPLE_UNITS},
    },
}

METADATA_SCHEMA: dict[str, Any] = {
    "title": "wbv.Metadata",
    "description": "A checked copy of the metadata record of the same name.",
    "type": "object",
    "properties": {
        "name": {"type": "string"},
        "metadata": {"type": "object", "additionalProperties": {"type": "string"}},
    },
}

#: Schema name -> jsonschema of the json channels.
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "wbv.Event": EVENT_SCHEMA,
    "wbv.Health": HEALTH_SCHEMA,
    "wbv.PreviewSample": PREVIEW_SCHEMA,
    "wbv.Metadata": METADATA_SCHEMA,
}


def chunk_group(topic: str) -> str:
    """Which chunks a topic's messages go in (format version 3).

    Each placement's sample batches have chunks of their own; raw bytes have theirs, the
    preview its own, and events, health and the metadata copies share small ones. A reader
    that wants one placement's samples decompresses only those chunks, and opening a
    complete file decompresses only the small ``meta`` ones.
    """
    if topic.startswith(SAMPLES_PREFIX):
        return topic
    if topic.startswith(RAW_PREFIX):
        return RAW_GROUP
    if topic.startswith(PREVIEW_PREFIX):
        return PREVIEW_GROUP
    return META_GROUP


RAW_GROUP = "raw"
PREVIEW_GROUP = "preview"
META_GROUP = "meta"
#: zstd level per group: 3 (mcap's own default) for what every analysis reads; 1 for raw
#: bytes and preview, rarely read back, where level 3 costs ~0.3 ms more per session-second for
#: ~5 % fewer bytes.
ZSTD_LEVELS = {RAW_GROUP: 1, PREVIEW_GROUP: 1}
ZSTD_LEVEL = 3


def is_meta_topic(topic: str) -> bool:
    """Events, health and metadata copies: read whenever a file is opened."""
    return topic in (EVENTS_TOPIC, HEALTH_TOPIC, METADATA_TOPIC)


def encode_metadata_copy(name: str, data: dict[str, str]) -> bytes:
    """The METADATA_TOPIC message of one metadata record."""
    return json.dumps({"name": name, "metadata": data}, separators=(",", ":")).encode()


def decode_metadata_copy(data: bytes | memoryview) -> tuple[str, dict[str, str]]:
    """Inverse of :func:`encode_metadata_copy` (raises ValueError if it is not one)."""
    d = json.loads(bytes(data))
    name, meta = d["name"], d["metadata"]
    if not isinstance(name, str) or not isinstance(meta, dict):
        raise ValueError("not a metadata copy")
    return name, {str(k): str(v) for k, v in meta.items()}


def channel_spec(topic: str) -> tuple[str, str | None, dict[str, str]]:
    """(message encoding, json schema name or None, channel metadata) of a topic."""
    units = json.dumps(SAMPLE_UNITS)
    if topic.startswith(RAW_PREFIX):
        meta = {"placement": topic[len(RAW_PREFIX) :], "log_time": "host receive time, ns"}
        return RAW_ENCODING, None, meta
    if topic.startswith(SAMPLES_PREFIX):
        meta = {"placement": topic[len(SAMPLES_PREFIX) :], "units": units,
                "log_time": "time of the first sample, ns"}
        return SAMPLES_ENCODING, None, meta
    if topic.startswith(PREVIEW_PREFIX):
        return "json", "wbv.PreviewSample", {"placement": topic[len(PREVIEW_PREFIX) :],
                                             "units": units}
    if topic == EVENTS_TOPIC:
        return "json", "wbv.Event", {}
    if topic == HEALTH_TOPIC:
        return "json", "wbv.Health", {}
    if topic == METADATA_TOPIC:
        return "json", "wbv.Metadata", {}
    raise ValueError(f"unknown session topic {topic!r}")
