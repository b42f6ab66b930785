"""``tiltd log recover``: turn a cut MCAP log (crash, SIGKILL, full disk) into a valid one.

mcap's stream reader yields the records of every complete, CRC-valid chunk and then fails at
the cut; everything read until then (schemas, channels, messages, metadata, attachments) is
copied into a new, properly finished file with a summary and indexes. The Python mcap package
has no recover function of its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from tiltd.errors import RecordError
from tiltd.record.reader import TRUNCATION_ERRORS, check_magic, iter_records
from tiltd.record.writer import PROFILE


@dataclass(frozen=True, slots=True)
class RecoverResult:
    """What a recovery kept."""

    messages: int
    channels: int
    attachments: int
    metadata: int
    first_t_ns: int | None
    last_t_ns: int | None
    was_complete: bool     # the input had its footer (nothing was lost)
    error: str             # why reading stopped early ("" when complete)


def recover(src: str | Path, dst: str | Path, chunk_size: int = 1 << 20) -> RecoverResult:
    """Copy every record that survived in ``src`` into a new valid file ``dst``.

    Raises:
        RecordError: ``src`` is missing or not MCAP, or ``dst`` is ``src``.
    """
    src, dst = Path(src), Path(dst)
    check_magic(src)
    if dst.exists() and dst.resolve() == src.resolve():
        raise RecordError(f"{dst}: the output must not be the input")
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    pending_channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    n_msgs = n_att = n_meta = 0
    first: int | None = None
    last: int | None = None
    complete = False
    error = ""
    try:
        out = open(dst, "wb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise RecordError(f"{dst}: cannot open for writing: {exc}") from exc
    with out:
        writer = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library="tiltd recover")

        def channel_id(old: int) -> int:
            new = channel_map.get(old)
            if new is None:
                channel = pending_channels[old]
                schema_id = 0
                if channel.schema_id:
                    if channel.schema_id not in schema_map:
                        s = schemas[channel.schema_id]
                        schema_map[channel.schema_id] = writer.register_schema(
                            s.name, s.encoding, s.data)
                    schema_id = schema_map[channel.schema_id]
                new = writer.register_channel(channel.topic, channel.message_encoding,
                                              schema_id, dict(channel.metadata))
                channel_map[old] = new
            return new

        try:
            for record in iter_records(src):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    pending_channels[record.id] = record
                elif isinstance(record, Message):
                    writer.add_message(channel_id(record.channel_id), record.log_time,
                                       record.data, record.publish_time, record.sequence)
                    n_msgs += 1
                    first = record.log_time if first is None else min(first, record.log_time)
                    last = record.log_time if last is None else max(last, record.log_time)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                    n_meta += 1
                elif isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name,
                                          record.media_type, record.data)
                    n_att += 1
                elif isinstance(record, Footer):
                    complete = True
        except TRUNCATION_ERRORS as exc:
            error = f"{type(exc).__name__}: {exc}"
        writer.finish()
    return RecoverResult(n_msgs, len(channel_map), n_att, n_meta, first, last,
                         complete and not error, error)
