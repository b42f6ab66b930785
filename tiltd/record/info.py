"""``tiltd log info``: what a log holds (topics, counts, duration, drops), whole or cut.

One pass over the records with the stream reader, so a cut file is summarised too (up to its
last complete chunk, flagged ``complete = False``). Drops come from the last
``/tiltd/recorder`` message the recorder wrote into the log itself.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema

from tiltd import names
from tiltd.record.reader import TRUNCATION_ERRORS, check_magic, iter_records


@dataclass(slots=True)
class TopicInfo:
    topic: str
    schema: str
    messages: int = 0
    first_t_ns: int | None = None
    last_t_ns: int | None = None


@dataclass(slots=True)
class LogInfo:
    """Summary of one log file."""

    path: str
    size_bytes: int
    profile: str = ""
    library: str = ""
    complete: bool = False
    error: str = ""
    messages: int = 0
    first_t_ns: int | None = None
    last_t_ns: int | None = None
    dropped: int | None = None          # None: the log has no recorder statistics
    drops_by_topic: dict[str, int] = field(default_factory=dict)
    topics: list[TopicInfo] = field(default_factory=list)
    metadata: list[str] = field(default_factory=list)
    attachments: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        if self.first_t_ns is None or self.last_t_ns is None:
            return 0.0
        return (self.last_t_ns - self.first_t_ns) / 1e9

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["duration_s"] = self.duration_s
        return d


_SUMMARY_ERRORS: tuple[type[BaseException], ...] = (*TRUNCATION_ERRORS, OSError)


def _info_from_summary(path: Path) -> LogInfo | None:
    """A complete file's summary from its summary section (no chunk read but the last one
    holding recorder statistics); None when the file has no usable summary."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            header = reader.get_header()
            stats = summary.statistics
            info = LogInfo(str(path), path.stat().st_size, header.profile, header.library,
                           complete=True)
            for channel_id, channel in summary.channels.items():
                schema = summary.schemas.get(channel.schema_id)
                info.topics.append(TopicInfo(channel.topic, schema.name if schema else "",
                                             stats.channel_message_counts.get(channel_id, 0)))
            info.topics.sort(key=lambda t: t.topic)
            info.messages = stats.message_count
            if stats.message_count:
                info.first_t_ns, info.last_t_ns = stats.message_start_time, stats.message_end_time
            info.metadata = list(dict.fromkeys(m.name for m in summary.metadata_indexes))
            info.attachments = list(dict.fromkeys(a.name for a in summary.attachment_indexes))
            last: dict[str, Any] | None = None
            for m in reader.iter_metadata():
                if m.name == "tiltd.recorder" and "dropped" in m.metadata:
                    last = {"dropped": int(m.metadata["dropped"]), "drops_by_topic":
                            json.loads(m.metadata.get("drops_by_topic", "{}"))}
            if last is None and any(t.topic == names.TOPIC_RECORDER for t in info.topics):
                for _, _, msg in reader.iter_messages(topics=[names.TOPIC_RECORDER],
                                                      reverse=True):
                    last = json.loads(msg.data)
                    break
    except _SUMMARY_ERRORS:   # a cut file: the seeking reader cannot start
        return None
    if last is not None:
        info.dropped = int(last.get("dropped", 0))
        info.drops_by_topic = dict(last.get("drops_by_topic", {}))
    return info


def log_info(path: str | Path, full_scan: bool = False) -> LogInfo:
    """Summarise ``path``: from the summary section when the file is complete (fast), else
    (or with ``full_scan``) by reading every record up to the cut, which also gives per-topic
    first and last times.

    Raises:
        RecordError: the file is missing or not MCAP.
    """
    path = Path(path)
    check_magic(path)
    if not full_scan:
        fast = _info_from_summary(path)
        if fast is not None:
            return fast
    info = LogInfo(str(path), path.stat().st_size)
    schema_names: dict[int, str] = {}
    by_channel: dict[int, TopicInfo] = {}
    last_stats: dict[str, Any] | None = None
    try:
        for record in iter_records(path):
            if isinstance(record, Message):
                ti = by_channel[record.channel_id]
                ti.messages += 1
                t = record.log_time
                ti.first_t_ns = t if ti.first_t_ns is None else min(ti.first_t_ns, t)
                ti.last_t_ns = t if ti.last_t_ns is None else max(ti.last_t_ns, t)
                if ti.topic == names.TOPIC_RECORDER:
                    last_stats = json.loads(record.data)
            elif isinstance(record, Channel) and record.id not in by_channel:
                by_channel[record.id] = TopicInfo(record.topic,
                                                  schema_names.get(record.schema_id, ""))
            elif isinstance(record, Schema) and record.id not in schema_names:
                schema_names[record.id] = record.name
            elif isinstance(record, Header):
                info.profile, info.library = record.profile, record.library
            elif isinstance(record, Metadata) and record.name not in info.metadata:
                info.metadata.append(record.name)
                if record.name == "tiltd.recorder" and "dropped" in record.metadata:
                    last_stats = {"dropped": int(record.metadata["dropped"]),
                                  "drops_by_topic": json.loads(
                                      record.metadata.get("drops_by_topic", "{}"))}
            elif isinstance(record, Attachment) and record.name not in info.attachments:
                info.attachments.append(record.name)
            elif isinstance(record, Footer):
                info.complete = True
    except TRUNCATION_ERRORS as exc:
        info.error = f"{type(exc).__name__}: {exc}"
        info.complete = False
    info.topics = sorted(by_channel.values(), key=lambda t: t.topic)
    info.messages = sum(t.messages for t in info.topics)
    firsts = [t.first_t_ns for t in info.topics if t.first_t_ns is not None]
    lasts = [t.last_t_ns for t in info.topics if t.last_t_ns is not None]
    info.first_t_ns = min(firsts) if firsts else None
    info.last_t_ns = max(lasts) if lasts else None
    if last_stats is not None:
        info.dropped = int(last_stats.get("dropped", 0))
        info.drops_by_topic = dict(last_stats.get("drops_by_topic", {}))
    return info


def format_info(info: LogInfo) -> str:
    """A human-readable summary."""
    lines = [
        f"file:      {info.path} ({info.size_bytes} bytes)",
        f"status:    {'complete' if info.complete else 'CUT: ' + (info.error or 'no footer')}",
        f"duration:  {info.duration_s:.3f} s  ({info.messages} messages)",
        f"dropped:   {'unknown' if info.dropped is None else info.dropped}"
        + (f"  {info.drops_by_topic}" if info.drops_by_topic else ""),
        f"metadata:  {', '.join(info.metadata) or '-'}",
        f"attach.:   {', '.join(info.attachments) or '-'}",
        "topics:",
    ]
    width = max((len(t.topic) for t in info.topics), default=5)
    for t in info.topics:
        lines.append(f"  {t.topic:<{width}}  {t.messages:>9}  {t.schema}")
    return "\n".join(lines)
