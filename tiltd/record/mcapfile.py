"""One open MCAP file of the recorder, and how tiltd encodes messages and metadata.

``McapFile`` registers schemas and channels lazily (first message of a topic), writes the
start-of-file metadata and attachments, and finishes the file. ``encode_message`` is the JSON
encoding of every tiltd message (orjson: compact, floats exact, NaN as null).
"""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import mcap
import orjson
from mcap.writer import CompressionType, Writer

import tiltd
from tiltd.errors import RecordError
from tiltd.record import schemas

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
               "none": CompressionType.NONE, "": CompressionType.NONE}
PROFILE = "tiltd"


def _json_default(value: Any) -> Any:
    # numpy scalars and arrays, bytes: the caller's dicts may carry them.
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (bytes, bytearray)):
        return value.hex()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


# orjson: strict JSON (NaN and infinities become null, which Foxglove's parser accepts and
# Python's json.dumps would not give), shortest round-trip floats (exact), int keys as
# strings, numpy arrays and dataclasses natively; about 7x faster than json.dumps here.
_ORJSON_OPTIONS = orjson.OPT_NON_STR_KEYS | orjson.OPT_SERIALIZE_NUMPY


def encode_message(message: Mapping[str, Any]) -> bytes:
    """The JSON bytes tiltd stores for one message (compact, floats exact, NaN as null).

    Raises:
        TypeError: a value JSON cannot hold (``orjson.JSONEncodeError`` is a TypeError).
    """
    return orjson.dumps(message, default=_json_default, option=_ORJSON_OPTIONS)


def as_metadata(value: Any) -> dict[str, str]:
    if isinstance(value, Mapping) and all(
        isinstance(k, str) and isinstance(v, str) for k, v in value.items()
    ):
        return dict(value)
    return {"json": json.dumps(value, sort_keys=True, default=_json_default)}


def media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return {".toml": "application/toml", ".json": "application/json", ".stl": "model/stl",
            ".xml": "application/xml", ".txt": "text/plain"}.get(suffix, "text/plain")


# Distributions whose versions go into every log (what a replay on another machine needs).
_VERSIONED = ("tiltd", "numpy", "python-can", "eclipse-zenoh", "mujoco", "ruckig", "clarabel",
              "mcap", "orjson")


def default_versions() -> dict[str, str]:
    """Versions the recorder stores in every file (``tiltd.versions`` metadata)."""
    from importlib import metadata

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in _VERSIONED:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    if out["tiltd"] == "not installed":        # running from a checkout
        out["tiltd"] = str(getattr(tiltd, "__version__", "checkout"))
    out["mcap"] = out["mcap"] if out["mcap"] != "not installed" else str(
        getattr(mcap, "__version__", "unknown"))
    return out


class McapFile:
    """One open MCAP file with its lazily registered channels."""

    def __init__(self, path: Path, options: Any,
                 metadata: Mapping[str, dict[str, str]], attachments: Mapping[str, bytes],
                 t_ns: int) -> None:
        self.path = path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.stream: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordError(f"{path}: cannot open for writing: {exc}") from exc
        self.writer = Writer(self.stream, chunk_size=options.chunk_size,
                             compression=COMPRESSION[options.compression])
        self.writer.start(profile=PROFILE, library=f"tiltd {default_versions()['tiltd']}")
        for name, data in metadata.items():
            self.writer.add_metadata(name, data)
        for name, blob in attachments.items():
            self.writer.add_attachment(t_ns, t_ns, name, media_type(name), blob)
        self.stream.flush()
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.sequence: dict[int, int] = {}
        self.opened_s = time.monotonic()

    def channel(self, topic: str) -> int:
        channel_id = self.channel_ids.get(topic)
        if channel_id is None:
            schema_name = schemas.schema_for_topic(topic)
            schema_id = self.schema_ids.get(schema_name)
            if schema_id is None:
                schema_id = self.writer.register_schema(
                    schema_name, "jsonschema", schemas.schema_bytes(schema_name))
                self.schema_ids[schema_name] = schema_id
            channel_id = self.writer.register_channel(topic, "json", schema_id)
            self.channel_ids[topic] = channel_id
            self.sequence[channel_id] = 0
        return channel_id

    def add(self, topic: str, t_ns: int, data: bytes) -> None:
        channel_id = self.channel(topic)
        seq = self.sequence[channel_id]
        self.sequence[channel_id] = seq + 1
        self.writer.add_message(channel_id, t_ns, data, t_ns, seq)

    def size(self) -> int:
        return self.stream.tell()

    def close(self, metadata: Mapping[str, dict[str, str]] | None = None) -> None:
        for name, data in (metadata or {}).items():
            self.writer.add_metadata(name, data)
        self.writer.finish()
        self.stream.close()
