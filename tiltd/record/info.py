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


def log_info(path: str | Path) -> LogInfo:
    """Summarise ``path``.

    Raises:
        RecordError: the file is missing or not MCAP.
    """
    path = Path(path)
    check_magic(path)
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
