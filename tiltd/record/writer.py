"""The MCAP recorder: a never-blocking ``record()`` for the tick, a writer thread behind it.

``Recorder.record(topic, t_ns, message)`` appends to a bounded in-memory queue and returns; a
full queue drops the message and counts it (per topic). One writer thread encodes messages as
JSON, writes them into MCAP chunks, finishes a chunk at least every ``flush_interval_s`` (so a
SIGKILL loses about that much plus one queue poll), rotates files by size or age, and writes
its own statistics (``/tiltd/recorder``: written, dropped, queue depth) into the log every
``stats_interval_s`` and at close, so drops are visible in the log itself.

Ownership: the caller hands the message dict over; it must not mutate it after ``record``.
Each file starts with the same metadata and attachments (config, firmware profiles, robot
description, versions), so every rotated file explains itself.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

from tiltd import names
from tiltd.config import RecordSection
from tiltd.errors import RecordError
from tiltd.record import schemas
from tiltd.record.mcapfile import (
    COMPRESSION,
    PROFILE,
    McapFile,
    as_metadata,
    default_versions,
    encode_message,
)

__all__ = [
    "PROFILE",
    "Item",
    "Recorder",
    "RecorderStats",
    "default_versions",
    "encode_message",
    "new_log_path",
]

log = logging.getLogger(__name__)

_POLL_S = 0.002          # writer sleep when the queue is empty
_BATCH = 8              # messages between voluntary GIL releases in the writer thread
_DEFERRED = "\0deferred"   # queue marker of record_deferred items (never a real topic)
_ROTATE = "\0rotate"       # queue marker: rotate here (queued by snapshot_due)
_ROTATE_GRACE_S = 1.0      # rotate anyway if no snapshot_due call queued the marker by then
_GATE_TIMEOUT_S = 0.02     # no slack from the loop for this long: write one message anyway

Item = tuple[str, int, Mapping[str, Any]]   # (topic, t_ns, message)


def new_log_path(directory: str | Path) -> Path:
    """A new ``tiltd-YYYYmmddTHHMMSSZ.mcap`` in ``directory`` (created), with ``-2``, ``-3``...
    when a run of the same second, or its rotated files, already has that name: no run
    overwrites another's log.

    Raises:
        RecordError: ``directory`` exists and is not a directory, or cannot be created.
    """
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        raise RecordError(f"record.dir {str(d)!r}: not a directory") from exc
    except OSError as exc:
        raise RecordError(f"record.dir {str(d)!r}: {exc.strerror or exc}") from exc
    stem = time.strftime("tiltd-%Y%m%dT%H%M%SZ", time.gmtime())
    name, n = stem, 1
    while any(d.glob(f"{name}.mcap")) or any(d.glob(f"{name}_[0-9][0-9][0-9].mcap")):
        n += 1
        name = f"{stem}-{n}"
    return d / f"{name}.mcap"


@dataclass(slots=True)
class RecorderStats:
    """Counters of one recorder (cumulative over rotated files)."""

    written: int = 0
    dropped: int = 0
    drops_by_topic: dict[str, int] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)


class Recorder:
    """Records tiltd messages to MCAP without blocking the caller.

    Args:
        path: the file to write, or a directory (a ``tiltd-YYYYmmddTHHMMSSZ.mcap`` file is
            made in it). Rotated files get ``_001``, ``_002``... before the suffix.
        options: chunking, flush cadence, rotation, queue size, compression.
        metadata: MCAP metadata written at the start of every file: name -> dict of strings,
            or any JSON-safe value (stored as ``{"json": ...}``). Conventional names:
            ``tiltd.config`` (effective config), ``tiltd.run`` (object, tilt_control, scenario,
            mode), ``tiltd.controller`` (``factory = NAME`` for replay).
            ``tiltd.versions`` is always added (caller's entries override defaults).
        attachments: files stored at the start of every file: name -> bytes or text
            (e.g. ``config.toml``, ``firmware_profiles/ht8108-j6-mit.toml``, ``robot.toml``).
        clock_ns: the time stamp for attachments (log times of messages are the caller's).

    Raises:
        RecordError: the file cannot be created.
    """

    def __init__(self, path: str | Path, options: RecordSection | None = None, *,
                 metadata: Mapping[str, Any] | None = None,
                 attachments: Mapping[str, bytes | str] | None = None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        self.options = options or RecordSection()
        if self.options.compression not in COMPRESSION:
            raise RecordError(f"record.compression: expected one of zstd, lz4, none, "
                              f"got {self.options.compression!r}")
        path = Path(path)
        if path.is_dir() or (not path.suffix and not path.exists()):
            path = new_log_path(path)
        self._base = path
        versions = default_versions()
        meta: dict[str, dict[str, str]] = {}
        for name, value in (metadata or {}).items():
            meta[name] = as_metadata(value)
        versions.update(meta.get("tiltd.versions", {}))
        meta["tiltd.versions"] = versions
        self._metadata = meta
        self._attachments = {n: (b.encode() if isinstance(b, str) else bytes(b))
                             for n, b in (attachments or {}).items()}
        self._queue: collections.deque[tuple[str, int, Mapping[str, Any]]] = collections.deque()
        self._limit = self.options.queue_size
        self._stats = RecorderStats()
        self._drop_lock = threading.Lock()
        self._closing = threading.Event()
        self._error: BaseException | None = None
        self._attach_t_ns = clock_ns()
        self._last_t_ns: int | None = None     # newest message time seen (caller's clock)
        self._file_index = 0
        self._file_generation = 0          # bumped by the writer on rotation
        self._rotate_wanted_since: float | None = None   # writer: file full or old, monotonic s
        self._rotate_queued = False        # caller: a rotation marker is in the queue
        self._final_metadata: dict[str, dict[str, str]] = {}
        self._snapshot_generation = -1
        self._snapshot_t_ns: int | None = None
        self._file = McapFile(self._base, self.options, self._metadata, self._attachments,
                              self._attach_t_ns)
        self._stats.files.append(self._base)
        # tiltd.runtime.slack.SlackGate (set by the daemon's plug-in): write only in the loop's
        # slack; None: write whenever there is work, yielding between batches
        self.gate: Any = None
        self._thread = threading.Thread(target=self._run, name="tiltd-recorder", daemon=True)
        self._thread.start()

    # -- caller side (the tick) -------------------------------------------------------------

    def record(self, topic: str, t_ns: int, message: Mapping[str, Any]) -> None:
        """Queue one message; never blocks. A full queue (or a closed recorder) drops it."""
        if len(self._queue) < self._limit and not self._closing.is_set():
            self._queue.append((topic, t_ns, message))
            return
        with self._drop_lock:
            self._stats.dropped += 1
            self._stats.drops_by_topic[topic] = self._stats.drops_by_topic.get(topic, 0) + 1

    def record_deferred(self, topic: str, build: Callable[[], Iterable[Item]]) -> None:
        """Queue ``build``; the writer thread calls it and writes the messages it returns.

        For a tick sink that holds only immutable references (frozen dataclasses): the
        conversion to dicts then costs the tick nothing. ``topic`` names the drop counter
        used if the queue is full. An exception in ``build`` drops (and counts) its messages.
        """
        if len(self._queue) < self._limit and not self._closing.is_set():
            self._queue.append((_DEFERRED, 0, (topic, build)))  # type: ignore[arg-type]
            return
        with self._drop_lock:
            self._stats.dropped += 1
            self._stats.drops_by_topic[topic] = self._stats.drops_by_topic.get(topic, 0) + 1

    def snapshot_due(self, t_ns: int) -> bool:
        """True when the next tick should carry the controller ``state``.

        True on the first call, when the writer wants to rotate (the call then queues the
        rotation, so the new file starts with this tick and its state), after a rotation the
        writer forced, and when ``snapshot_interval_s`` of caller time has passed since the last
        True; each True resets the condition. Call it before recording the tick's messages.
        """
        if self._rotate_wanted_since is not None and not self._rotate_queued:
            self._rotate_queued = True
            self._queue.append((_ROTATE, 0, {}))
            self._snapshot_t_ns = t_ns
            self._snapshot_generation = self._file_generation + 1   # the file this tick opens
            return True
        generation = self._file_generation
        interval_ns = int(self.options.snapshot_interval_s * 1e9)
        if (generation != self._snapshot_generation or self._snapshot_t_ns is None
                or t_ns - self._snapshot_t_ns >= interval_ns):
            self._snapshot_generation = generation
            self._snapshot_t_ns = t_ns
            return True
        return False

    @property
    def stats(self) -> RecorderStats:
        """A snapshot of the counters."""
        with self._drop_lock:
            return RecorderStats(self._stats.written, self._stats.dropped,
                                 dict(self._stats.drops_by_topic), list(self._stats.files))

    @property
    def last_written_t_ns(self) -> int | None:
        """Newest message time the writer thread has put into the file (in an open chunk
        until the next flush); None before the first message."""
        return self._last_t_ns

    @property
    def rotation_wanted(self) -> bool:
        """The writer wants to start a new file (size or age): the next :meth:`snapshot_due`
        call makes its tick the new file's first."""
        return self._rotate_wanted_since is not None and not self._rotate_queued

    @property
    def queue_depth(self) -> int:
        return len(self._queue)

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread, if any."""
        return self._error

    def close(self, timeout_s: float = 30.0,
              metadata: Mapping[str, Any] | None = None) -> RecorderStats:
        """Drain the queue, write final statistics (and ``metadata``), finish the file.

        Args:
            metadata: records added at the end of the last file (e.g. the run's outcome),
                same forms as the constructor's.

        Raises:
            RecordError: the writer thread failed or did not finish in ``timeout_s``.
        """
        if not self._closing.is_set():
            self._final_metadata = {n: as_metadata(v) for n, v in (metadata or {}).items()}
        self._closing.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise RecordError(f"{self._base}: writer did not finish within {timeout_s} s")
        if self._error is not None:
            raise RecordError(f"{self._base}: writer failed: {self._error}") from self._error
        return self.stats

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer thread ------------------------------------------------------------------------

    def _stats_t_ns(self) -> int:
        return self._attach_t_ns if self._last_t_ns is None else self._last_t_ns

    def _stats_message(self) -> dict[str, Any]:
        with self._drop_lock:
            return {"t_ns": self._stats_t_ns(), "written": self._stats.written,
                    "dropped": self._stats.dropped, "queue_depth": len(self._queue),
                    "file_index": self._file_index,
                    "drops_by_topic": dict(self._stats.drops_by_topic)}

    def _write_one(self, topic: str, t_ns: int, message: Mapping[str, Any]) -> None:
        try:
            if self.options.validate:
                schemas.validate(schemas.schema_for_topic(topic), message)
            data = encode_message(message)
            self._file.add(topic, t_ns, data)
        except (TypeError, ValueError, RecordError) as exc:
            log.warning("recorder: dropped a message on %s: %s", topic, exc)
            with self._drop_lock:
                self._stats.dropped += 1
                self._stats.drops_by_topic[topic] = self._stats.drops_by_topic.get(topic, 0) + 1
            return
        if self._last_t_ns is None or t_ns > self._last_t_ns:
            self._last_t_ns = t_ns
        self._stats.written += 1

    def _write_deferred(self, topic: str, build: Callable[[], Iterable[Item]]) -> None:
        try:
            items = list(build())
        except Exception as exc:  # noqa: BLE001 - a bad builder must not stop the recording
            log.warning("recorder: deferred build for %s failed: %s", topic, exc)
            with self._drop_lock:
                self._stats.dropped += 1
                self._stats.drops_by_topic[topic] = self._stats.drops_by_topic.get(topic, 0) + 1
            return
        for item_topic, t_ns, message in items:
            self._write_one(item_topic, t_ns, message)

    def _next_path(self) -> Path:
        return self._base.with_name(f"{self._base.stem}_{self._file_index:03d}{self._base.suffix}")

    def _rotate(self) -> None:
        self._file.add(names.TOPIC_RECORDER, self._stats_t_ns(),
                       encode_message(self._stats_message()))
        self._file.close()
        self._file_index += 1
        path = self._next_path()
        self._file = McapFile(path, self.options, self._metadata, self._attachments,
                              self._stats_t_ns())
        with self._drop_lock:
            self._stats.files.append(path)
        self._rotate_wanted_since = None
        self._rotate_queued = False
        self._file_generation += 1

    def _run(self) -> None:
        opts = self.options
        queue = self._queue
        last_flush = last_stats = time.monotonic()
        rotate_bytes = opts.rotate_mb * 1e6
        try:
            while True:
                closing = self._closing.is_set()
                gate = self.gate
                n = 0
                while queue and n < _BATCH:
                    if gate is not None:
                        gate.wait_open(_GATE_TIMEOUT_S)   # returns at once when open
                    topic, t_ns, message = queue.popleft()
                    if topic is _DEFERRED:
                        self._write_deferred(*message)   # type: ignore[arg-type,misc]
                    elif topic is _ROTATE:
                        if self._rotate_wanted_since is not None:
                            self._rotate()
                    else:
                        self._write_one(topic, t_ns, message)
                    n += 1
                now = time.monotonic()
                if now - last_stats >= opts.stats_interval_s:
                    self._file.add(names.TOPIC_RECORDER, self._stats_t_ns(),
                                   encode_message(self._stats_message()))
                    last_stats = now
                if now - last_flush >= opts.flush_interval_s:
                    if gate is not None:
                        gate.wait_open(_GATE_TIMEOUT_S)   # returns at once when open
                    self._file.writer.flush()
                    last_flush = now
                    if self._rotate_wanted_since is None and (
                            self._file.size() >= rotate_bytes
                            or now - self._file.opened_s >= opts.rotate_s):
                        # let the caller pick the tick (snapshot_due), so that the new file
                        # starts with a controller state; force it if nobody does
                        self._rotate_wanted_since = now
                    elif (self._rotate_wanted_since is not None
                          and now - self._rotate_wanted_since >= _ROTATE_GRACE_S):
                        self._rotate()
                if n == 0:
                    if closing:
                        break
                    time.sleep(_POLL_S)
                elif gate is None:
                    time.sleep(0)   # let the tick thread have the GIL between batches
            self._file.add(names.TOPIC_RECORDER, self._stats_t_ns(),
                           encode_message(self._stats_message()))
            stats = self._stats_message()
            self._file.close({**self._final_metadata, "tiltd.recorder": {
                "written": str(stats["written"]), "dropped": str(stats["dropped"]),
                "drops_by_topic": json.dumps(stats["drops_by_topic"]), "clean_close": "true"}})
        except BaseException as exc:   # reported through close()
            log.exception("recorder writer thread failed")
            self._error = exc
            self._closing.set()
