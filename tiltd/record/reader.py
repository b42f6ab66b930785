"""Reading tiltd MCAP logs: decoded messages, metadata and attachments, for whole or cut files.

``read_log`` uses the seeking reader on a complete file and falls back to the stream reader
(every record of the complete chunks, then stop) on a truncated one, telling the caller which
happened. Messages come back as ``LoggedMessage`` with the JSON already decoded.
"""

from __future__ import annotations

import json
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from tiltd.errors import RecordError

MCAP0_MAGIC = b"\x89MCAP0\r\n"     # the 8 bytes every MCAP file starts (and ends) with

# What a cut file raises inside mcap's stream reader (short reads, bad lengths, bad zstd).
TRUNCATION_ERRORS: tuple[type[BaseException], ...] = (
    McapError, struct.error, ValueError, EOFError, zlib.error, UnicodeDecodeError, MemoryError,
    IndexError, KeyError,
)
try:  # zstandard raises its own error type on a cut frame
    import zstandard

    TRUNCATION_ERRORS = (*TRUNCATION_ERRORS, zstandard.ZstdError)
except ImportError:  # pragma: no cover - mcap needs it for zstd anyway
    pass


@dataclass(frozen=True, slots=True)
class LoggedMessage:
    """One decoded message of a log."""

    topic: str
    schema: str
    t_ns: int          # MCAP log time
    sequence: int
    message: dict[str, Any]


@dataclass(slots=True)
class LogContents:
    """Everything read from one file."""

    path: Path
    messages: list[LoggedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = True          # False: the file was cut (no footer), only whole chunks read
    error: str = ""                # why reading stopped early

    def topic(self, name: str) -> list[LoggedMessage]:
        """Messages of one topic, in log order."""
        return [m for m in self.messages if m.topic == name]

    def metadata_json(self, name: str) -> Any:
        """A metadata record stored as ``{"json": ...}``, decoded; None when absent."""
        entry = self.metadata.get(name)
        if entry is None:
            return None
        if set(entry) == {"json"}:
            return json.loads(entry["json"])
        return dict(entry)


def check_magic(path: Path) -> None:
    """Raise unless ``path`` starts with the MCAP magic.

    Raises:
        RecordError: missing file, or not an MCAP file.
    """
    if not path.is_file():
        raise RecordError(f"{path}: no such file")
    with open(path, "rb") as f:
        head = f.read(len(MCAP0_MAGIC))
    if head != MCAP0_MAGIC:
        raise RecordError(f"{path}: not an MCAP file (no MCAP magic at the start)")


def iter_records(path: Path) -> Iterator[Any]:
    """Every record of ``path`` in file order (chunks broken up, CRCs checked).

    Checks the magic first (``RecordError``), then stops with the first error: callers catch
    ``TRUNCATION_ERRORS``.
    """
    check_magic(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=max(size, 1))
        yield from reader.records


def stream_log(path: str | Path, topics: Iterable[str] | None = None,
               contents: LogContents | None = None) -> Iterator[LoggedMessage]:
    """Yield the messages of a log (whole or cut) one by one, in file order.

    Metadata and attachments go into ``contents`` as they are met (tiltd writes them before
    the first message, so they are there when the first message is yielded); at the end
    ``contents.complete`` and ``contents.error`` say whether the file was whole.

    Raises:
        RecordError: the file is missing or is not an MCAP file at all.
    """
    path = Path(path)
    check_magic(path)
    wanted = set(topics) if topics is not None else None
    if contents is None:
        contents = LogContents(path)
    schema_names: dict[int, str] = {}
    channels: dict[int, Channel] = {}
    seen_footer = False
    try:
        for record in iter_records(path):
            if isinstance(record, Message):
                channel = channels[record.channel_id]
                if wanted is not None and channel.topic not in wanted:
                    continue
                yield LoggedMessage(channel.topic, schema_names.get(channel.schema_id, ""),
                                    record.log_time, record.sequence, json.loads(record.data))
            elif isinstance(record, Schema):
                schema_names[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                contents.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Attachment):
                contents.attachments[record.name] = bytes(record.data)
            elif isinstance(record, Footer):
                seen_footer = True
    except TRUNCATION_ERRORS as exc:
        contents.error = f"{type(exc).__name__}: {exc}"
    contents.complete = seen_footer and not contents.error


def read_log(path: str | Path, topics: Iterable[str] | None = None) -> LogContents:
    """Read a log (whole or cut) into memory.

    Args:
        path: the MCAP file.
        topics: only keep messages of these topics (all when None).

    Raises:
        RecordError: the file is missing or is not an MCAP file at all.
    """
    contents = LogContents(Path(path))
    contents.messages = list(stream_log(path, topics, contents))
    return contents
