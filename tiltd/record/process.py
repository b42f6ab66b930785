"""The recorder in its own process (``[record] service = "process"``, the wall clock's default).

The core (the daemon's process, where the 1 kHz loop ticks) writes each tick into one
shared-memory byte ring (:class:`tiltd.runtime.shm.ByteRing`) in a fixed layout
(:mod:`tiltd.record.tickcodec`: ``struct.pack_into`` in place; no pickling, no lock, no
JSON on the tick but a controller-state snapshot once a second). A recorder process
(:func:`recorder_main`) drains the ring, rebuilds the ticks and writes the run's MCAP log
with the same :class:`tiltd.record.writer.Recorder` and the same converter
(:class:`tiltd.record.convert.TickConverter`) as the in-process recorder: same channels,
schemas, metadata and attachments, and ``tiltd replay --check`` replays it bit for bit.

- **The core dies** (SIGKILL, systemd's watchdog): the recorder sees its hang-up line close
  (:mod:`tiltd.runtime.supervisor`), drains what the ring still holds, which is every tick up
  to the kill, and closes the file cleanly (``tiltd.outcome`` then says the daemon ended
  without closing the log).
- **The recorder dies**: the core's side task restarts it on a new file in ``record.dir``
  (same metadata and attachments; the first tick it gets carries a state snapshot, so the new
  file replays on its own). The gap is counted and logged: a ``recorder_restarted`` event on
  the log and ``tiltd/<robot>/events``, ``recorder`` in ``--stats-json``; the ring holds about
  20 s of ticks, ticks a full ring refused are counted. The dead recorder's file is cut
  (``tiltd log recover`` keeps its complete chunks).
- **A recording failure** (disk full, I/O error): the recorder reports it and exits; the core
  keeps today's policy (``docs/safety.md``): the daemon's error, the loop's controlled stop
  (``recording failed: ...``), exit 1; no restart.

Other writers of the log (teleop's records, telemetry, the daemon's fault at close) call
:meth:`CoreRecorder.record` from the loop's thread off the tick: one JSON message into the same
ring (one producer: the loop's thread; calls from other threads wait in a queue that the side
task moves into the ring).
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import logging
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import orjson

from tiltd import names
from tiltd.errors import RecordError
from tiltd.record.tickcodec import (
    EVENT,
    MESSAGE,
    R_EVENT,
    R_MESSAGE,
    R_OUTCOME,
    R_TICK,
    TickPacker,
    TickUnpacker,
    pack_event,
    pack_message,
)
from tiltd.runtime.shm import ByteRing, Counters
from tiltd.runtime.supervisor import (
    ServiceError,
    ServiceProcess,
    child_failed,
    child_handshake,
    child_ready,
    hang_up_seen,
    start_service,
)

log = logging.getLogger(__name__)

RING_BYTES = 16 << 20          # about 20 s of ticks of the pick
WATCH_S = 0.05                 # the core's side task: liveness, failures, queued records
POLL_S = 0.001                 # the recorder drains the ring this often when it is empty
STOP_GRACE_S = 20.0            # the recorder's drain and close at the end of a run
(W_WANT_STATE, W_TAKEN, W_FAILED, W_RESTARTS, W_GAP) = range(5)
N_WORDS = 8


def truth_reader(plant: Any, daemon: Any) -> Callable[[], Any]:
    """``(plant.truth(), plant.object_pose())``, through the deployment's CPU excluder when it
    has one (``tiltd.runtime.budget``: the simulator's work is not the core's)."""
    def read() -> Any:
        return (plant.truth(), plant.object_pose())

    budget = getattr(getattr(daemon, "deployment", None), "cpu_budget", None)
    return budget.wrap(read) if budget is not None and plant is not None else read


@dataclasses.dataclass
class LogSpec:
    """What every file of the run's log starts with, and the scene's inputs."""

    directory: Path
    options: Any                          # RecordSection
    metadata: dict[str, Any]
    attachments: dict[str, str | bytes]
    description: str = ""
    outline: list[tuple[float, float]] | None = None
    alpha_deg: float | None = None


class CoreRecorder:
    """The core's end: the ring, the tick and event sinks, the process and its restarts.

    Also what ``daemon.recorder`` is for other parts: :meth:`record` (teleop's records,
    telemetry) and :attr:`error`.
    """

    def __init__(self, daemon: Any, spec: LogSpec, tap: Any, frames: Any, truth: Any,
                 truth_every: int = 20) -> None:
        self.daemon = daemon
        self.spec = spec
        self.tap = tap                      # StateTap: the state before the step
        self.frames = frames                # FrameTap or None
        self.truth = truth                  # the simulated plant or None
        self.truth_every = truth_every
        self._read_truth = truth_reader(truth, daemon)
        self.ring = ByteRing.create(RING_BYTES)
        self.words = Counters.create(N_WORDS)
        self.packer = TickPacker(self.ring)
        self.process: ServiceProcess | None = None
        self.files: list[Path] = []
        self.restarts = 0
        self.gaps: list[dict[str, Any]] = []
        self.error: BaseException | None = None
        self.messages_refused = 0
        self._tid = threading.get_ident()
        self._foreign: collections.deque[tuple[str, int, bytes]] = collections.deque(
            maxlen=10_000)
        self._snapshot_ns = self.spec.options.snapshot_interval_s * 1e9
        self._last_snapshot: int | None = None
        self._want_seen = 0
        self._failed = False

    # ---- the tick --------------------------------------------------------------------
    def on_tick(self, record: Any) -> None:
        """Tick sink: one record into the ring (the state with it when a snapshot is due)."""
        state = None
        t = record.deadline_ns
        want = self.words[W_WANT_STATE]
        if (self._last_snapshot is None or want != self._want_seen
                or t - self._last_snapshot >= self._snapshot_ns):
            self._last_snapshot = t
            self._want_seen = want
            state = self.tap.last_state_before_step if self.tap is not None else None
        frames = self.frames.take() if self.frames is not None else None
        truth = None
        if self.truth is not None and record.tick % self.truth_every == 0:
            truth = self._read_truth()
        self.packer.pack(record, state, frames, truth)

    def on_event(self, event: Any) -> None:
        if not pack_event(self.ring, int(event.t_ns), str(event.kind), str(event.detail)):
            self.messages_refused += 1

    # ---- other writers (off the tick) ------------------------------------------------
    def record(self, topic: str, t_ns: int, message: Any) -> None:
        """One message for ``topic`` (JSON), from the loop's thread; other threads queue."""
        from tiltd.record.mcapfile import encode_message

        try:
            data = encode_message(message)
        except (TypeError, ValueError) as exc:
            log.warning("recorder: dropped a message on %s: %s", topic, exc)
            self.messages_refused += 1
            return
        if threading.get_ident() != self._tid:
            self._foreign.append((topic, int(t_ns), data))
            return
        if not pack_message(self.ring, topic, int(t_ns), data):
            self.messages_refused += 1

    def _flush_foreign(self) -> None:
        while self._foreign:
            topic, t_ns, data = self._foreign.popleft()
            if not pack_message(self.ring, topic, t_ns, data):
                self.messages_refused += 1

    # ---- the process -----------------------------------------------------------------
    def start(self) -> None:
        """Start (or restart) the recorder on a new file. Raises RecordError."""
        from tiltd.record.writer import new_log_path

        path = new_log_path(self.spec.directory)
        spec = self.spec
        restart = None
        if self.files:
            restart = {"previous": str(self.files[-1]), "taken": self.words[W_TAKEN],
                       "refused": self.packer.refused, "restarts": self.restarts}
        args = (self.ring.name, self.words.name, str(path), dataclasses.asdict(spec.options),
                spec.metadata, spec.attachments, spec.description, spec.outline,
                spec.alpha_deg, restart, logging.getLogger().level)
        try:
            self.process = start_service("recorder", "tiltd.record.process:recorder_main", args)
        except ServiceError as exc:
            raise RecordError(f"recorder: {exc}") from exc
        self.files.append(path)

    async def supervise(self, daemon: Any) -> None:
        """Side task: failures reported by the recorder, restarts, queued records."""
        while True:
            self._flush_foreign()
            proc = self.process
            if proc is not None and not self._failed:
                why = _failure(proc)
                if why is not None:
                    self._recording_failed(why)
                elif not proc.alive():
                    self.restarts += 1
                    detail = (f"recorder process {proc.pid} died (exit code {proc.returncode}); "
                              f"restarted on a new file after tick {self.words[W_TAKEN]}; "
                              f"{self.packer.refused} ticks refused by the full ring so far")
                    log.error("%s", detail)
                    try:
                        await asyncio.to_thread(self.start)
                    except RecordError as exc:
                        self._recording_failed(str(exc))
                        continue
                    self.gaps.append({"after_tick": self.words[W_TAKEN],
                                      "ticks_refused": self.packer.refused})
                    event = getattr(daemon, "event", None)
                    if callable(event):
                        event("recorder_restarted", detail)
            await asyncio.sleep(WATCH_S)

    def _recording_failed(self, why: str) -> None:
        """The policy for a recording failure (docs/safety.md): the daemon's error, the
        loop's controlled stop, exit 1."""
        self._failed = True
        reason = f"recording failed: {why}"
        self.error = RecordError(reason)
        log.error("%s", reason)
        daemon = self.daemon
        if getattr(daemon, "error", None) is None:
            daemon.error = self.error
        loop = getattr(daemon, "loop", None)
        if loop is not None:
            loop.request_stop(reason)

    def summary(self) -> dict[str, Any]:
        """The ``recorder`` section of ``--stats-json``."""
        return {"service": "process", "files": [str(p) for p in self.files],
                "restarts": self.restarts, "gaps": list(self.gaps),
                "ticks_refused": self.packer.refused,
                "messages_refused": self.messages_refused,
                "error": None if self.error is None else str(self.error)}

    def close(self) -> None:
        """Closer: the stop's frames, the daemon's fault and outcome, then the recorder drains
        the ring and closes the file."""
        from tiltd.record.convert import frames_message, to_jsonable
        from tiltd.record.mcapfile import encode_message

        self._flush_foreign()
        daemon = self.daemon
        if self.frames is not None and self.frames.frames:
            last = self.frames.take()
            t_last = int(last[-1][1])
            self.record(names.TOPIC_CAN_RAW, t_last,
                        {"t_ns": t_last, "frames": frames_message(last)})
        t_ns = int(getattr(getattr(daemon, "loop", None), "last_tick_ns", 0) or 0)
        error = getattr(daemon, "error", None)
        if error is not None:
            self.record(names.TOPIC_FAULTS, t_ns, {
                "t_ns": t_ns, "source": "daemon", "kind": type(error).__name__,
                "message": str(error)})
        try:
            outcome = to_jsonable({**daemon.report(),
                                   **(getattr(daemon, "run_result", None) or {})})
            pack_message(self.ring, "tiltd.outcome", t_ns, encode_message(outcome),
                         kind=R_OUTCOME)
        except Exception as exc:  # noqa: BLE001 - the outcome is extra; the log must close
            log.warning("run report not recorded: %s", exc)
        if self.process is not None:
            code = self.process.stop(grace_s=STOP_GRACE_S)
            if code not in (0, None) and not self._failed:
                log.error("recorder process exited with code %s", code)
            self.process = None
        if self.packer.refused:
            log.warning("recorder: %d ticks refused by the full ring", self.packer.refused)
        log.info("recorded to %s", ", ".join(str(p) for p in self.files))
        self.ring.close()
        self.words.close()


def _failure(proc: ServiceProcess) -> str | None:
    """A failure the recorder reported on its line (never blocks)."""
    try:
        if proc.conn.poll(0):
            what, info = proc.conn.recv()
            if what == "failed":
                return str(info)
    except (EOFError, OSError):
        pass
    return None


def attach(daemon: Any, spec: LogSpec, tap: Any, frames: Any, truth: Any) -> CoreRecorder:
    """Start the recorder process (before the loop ticks) and plug its sinks into the run.

    Raises:
        RecordError: the log cannot be created or the recorder did not start.
    """
    core = CoreRecorder(daemon, spec, tap, frames, truth)
    try:
        core.start()
    except RecordError:
        core.ring.close()
        core.words.close()
        raise
    daemon.recorder = core
    daemon.extras.sinks.append(core.on_tick)
    daemon.extras.event_sinks.append(core.on_event)
    daemon.extras.tasks.append(core.supervise)
    daemon.extras.closers.append(core.close)
    reports = getattr(daemon, "reports", None)
    if isinstance(reports, dict):
        reports["recorder"] = core.summary
    log.info("recording to %s from process %d", core.files[0], core.process.pid
             if core.process is not None else 0)
    return core


# ====================================================================== the recorder process


class _Drain:
    """The recorder process's state: the ring, the writer, the converter."""

    def __init__(self, args: tuple[Any, ...]) -> None:
        from tiltd.config import RecordSection
        from tiltd.record.convert import TickConverter
        from tiltd.record.writer import Recorder

        (ring_name, words_name, path, options, metadata, attachments, description, outline,
         alpha_deg, restart, _level) = args
        self.ring = ByteRing.attach(ring_name)
        self.words = Counters.attach(words_name, N_WORDS)
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in options.items()}
        self.recorder = Recorder(Path(path), RecordSection(**fields), metadata=metadata,
                                 attachments=attachments)
        self.converter = TickConverter(_scene(description, outline, alpha_deg))
        self.unpacker = TickUnpacker()
        self.outcome: dict[str, Any] | None = None
        self.restart = restart
        self.ticks = 0
        self._want_rotation_sent = False
        self.words[W_WANT_STATE] = self.words[W_WANT_STATE] + 1   # this file starts replayable

    def drain(self, limit: int = 1 << 30) -> int:
        ring, rec, n = self.ring, self.recorder, 0
        while n < limit:
            raw = ring.pop()
            if raw is None:
                break
            kind = raw[0]
            if kind == R_TICK:
                t = self.unpacker.tick(raw)
                if self.ticks == 0 and self.restart is not None:
                    self._gap_event(t)
                if t.state is not None:
                    rec.snapshot_due(t.deadline_ns)          # a rotation starts on this tick
                    self._want_rotation_sent = False
                for topic, t_ns, message in self.converter.tick_messages(
                        t, t.state, t.frames, t.truth):
                    rec.record(topic, t_ns, message)
                self.words[W_TAKEN] = t.tick + 1
                self.ticks += 1
            elif kind == R_EVENT:
                _, t_ns, lk = EVENT.unpack_from(raw)
                k = raw[EVENT.size:EVENT.size + lk].decode("utf-8", "replace")
                d = raw[EVENT.size + lk:].decode("utf-8", "replace")
                rec.record(names.TOPIC_EVENTS, t_ns, {"t_ns": t_ns, "kind": k,
                                                      "detail": {"text": d}})
            elif kind in (R_MESSAGE, R_OUTCOME):
                _, t_ns, lt = MESSAGE.unpack_from(raw)
                topic = raw[MESSAGE.size:MESSAGE.size + lt].decode("utf-8", "replace")
                try:
                    message = orjson.loads(raw[MESSAGE.size + lt:])
                except orjson.JSONDecodeError:
                    continue
                if kind == R_OUTCOME:
                    self.outcome = message
                else:
                    rec.record(topic, t_ns, message)
            n += 1
        if rec.rotation_wanted and not self._want_rotation_sent:
            self._want_rotation_sent = True           # the core's next tick brings a state
            self.words[W_WANT_STATE] = self.words[W_WANT_STATE] + 1
        return n

    def _gap_event(self, t: Any) -> None:
        r = self.restart
        gap = max(0, int(t.tick) - int(r["taken"]))
        self.words[W_GAP] = self.words[W_GAP] + gap
        self.recorder.record(names.TOPIC_EVENTS, int(t.deadline_ns), {
            "t_ns": int(t.deadline_ns), "kind": "recorder_gap",
            "detail": {"previous_file": r["previous"], "last_tick_taken": int(r["taken"]) - 1,
                       "first_tick_here": int(t.tick), "gap_ticks": gap,
                       "ticks_refused_by_the_ring": int(r["refused"]),
                       "restarts": int(r["restarts"])}})

    def close(self) -> None:
        outcome = self.outcome
        if outcome is None:
            outcome = {"exit": {"reason": "the daemon ended without closing the log "
                                          "(killed?); every tick it wrote is here",
                                "error": None}}
        try:
            self.recorder.close(metadata={"tiltd.outcome": outcome})
        finally:
            self.ring.close()
            self.words.close()


def _scene(description: str, outline: Any, alpha_deg: float | None) -> Any:
    if not description:
        return None
    import math

    from tiltd.record.convert import SceneConverter

    try:
        from tiltd.model.robot import load_robot

        alpha = math.radians(alpha_deg) if alpha_deg is not None else None
        return SceneConverter(load_robot(description),
                              object_outline_m=[tuple(p) for p in outline] if outline else None,
                              support_angle_rad=alpha)
    except Exception as exc:  # noqa: BLE001 - the scene is optional; the log is not
        log.warning("no Foxglove scene in the log (robot %r): %s", description, exc)
        return None


def recorder_main(fd: int) -> None:
    """The recorder process: drain the ring into the log until the core hangs up (or dies),
    then drain what is left and close the file."""
    conn, args = child_handshake(fd)
    logging.basicConfig(level=args[-1] or logging.WARNING,
                        format="%(asctime)s %(levelname)s recorder: %(message)s")
    # the terminal's Ctrl-C reaches the whole process group: the daemon decides the end;
    # a file size limit is an I/O error to report, not a signal that kills the recorder
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    term = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: term.set())
    try:
        drain = _Drain(args)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which decides
        child_failed(conn, f"{type(exc).__name__}: {exc}")
        return
    child_ready(conn, {"path": args[2]})
    failed = False
    next_watch = 0.0
    try:
        while True:
            n = drain.drain(4096)
            error = drain.recorder.error
            if error is not None:
                failed = True
                drain.words[W_FAILED] = 1
                child_failed(conn, f"{type(error).__name__}: {error}")
                break
            now = time.monotonic()
            if now >= next_watch:
                if hang_up_seen(conn) or term.is_set():
                    break
                next_watch = now + 0.01
            if n == 0:
                time.sleep(POLL_S)
        if not failed:
            drain.drain()                   # everything the core wrote before it went
    finally:
        try:
            drain.close()
        except RecordError as exc:
            if not failed:
                child_failed(conn, str(exc))
            log.error("%s", exc)
            raise SystemExit(1) from None
    if failed:
        raise SystemExit(1)
