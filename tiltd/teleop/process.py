"""Teleop in its own process (``[teleop] service = "process"`` on the wall clock).

The service process owns everything of teleop: the zenoh session, decoding, validation, rate
limits (also for senders that send garbage: oversized payloads are dropped before they are
copied, malformed ones share one bucket of replies), arbitration, the operator deadman and
the telemetry JSON. Commands and e-stops are handled on the zenoh thread that delivers them
(``TeleopServer(direct_commands=True)``): decoded, admitted and in the core's ring without a
hop to the service's event loop, which only waits for the core's answer and replies. The
core (the daemon's process, where the 1 kHz loop ticks) talks to it only through
fixed-layout shared memory (:mod:`tiltd.runtime.shm`):

- ``in`` ring (service -> core, 128-byte slots): operator commands as the controller's
  command text with a request id, e-stops, and the deadman's protective/controlled stops.
- ``out`` ring (core -> service, 256-byte slots): the reply to a command after the tick that
  consumed it (ack with phase and jog mode, or the controller's refusal), telemetry every
  ``1000 / telemetry_hz`` ticks, loop events, and the status text once a second (from a side
  task, never the tick).
- ``words``: the service's heartbeat (a counter and its monotonic time, bumped every
  ``HEARTBEAT_S`` by a thread of the service's, so it stops when the process dies or its
  interpreter freezes), the time its event loop last ran, the core's tick counter and its
  flags (stopping, protective).

On the tick, :meth:`CoreTeleop.poll` (the loop's command source, just before the controller's
step) pops the service's messages, and :meth:`CoreTeleop.on_tick` (a sink) costs a few counter
reads and, when there is something to do, a few ``struct`` packs: no JSON, no zenoh, no
logging. It also watches the
service's heartbeat: a service that is dead or frozen for ``teleop.deadman_s`` gets the
teleop-loss policy, the same as an operator's deadman: the protective stop (hold), then after
``teleop.deadman_stop_s`` the controlled stop. A service whose event loop is only slow (a
reply blocked behind a flooding client) keeps beating: it answers late, and the operator
deadman it runs judges the holder's heartbeats when it catches up.

Teleop's records for the run's log (``/tiltd/teleop``: each command and its reply) come back
through a fourth ring, 1 KiB a record, drained into the recorder by the core's side task
every 20 ms (never on the tick; a full ring drops). A fifth ring (``docs``, core -> service)
carries the effective config and the controller's plan when they change and the bus counters
(replies, missed, implausible, malformed, late) every 0.5 s, from the same side task: the
service answers ``config`` and ``plan`` queries from the latest, and puts the counters into
telemetry and status (``bus``). As in the in-process adapter, a jog, mode or pick command
that arrives while the loop's protective stop is latched is refused with its reason (the
core answers it on the tick that reads it; the motors are held and would not move).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import logging
import math
import struct
import sys
import threading
import time
from collections.abc import Coroutine
from typing import Any

import zenoh

from tiltd.control.types import OperatorCommand
from tiltd.runtime.shm import ByteRing, Counters, SpscRing
from tiltd.runtime.supervisor import (
    ServiceError,
    ServiceProcess,
    child_failed,
    child_handshake,
    child_ready,
    hang_up_seen,
    start_service,
)
from tiltd.teleop.commands import controller_command, plain
from tiltd.teleop.schemas import Command, Reply

log = logging.getLogger(__name__)

HEARTBEAT_S = 0.01            # the service's event loop beats this often
POLL_S = 0.001                # the service drains the out ring this often
STATUS_PERIOD_S = 0.5         # the core's side task sends the status text this often
CONSUME_TIMEOUT_S = 0.5       # a command not consumed by a tick within this is refused
MAX_PAYLOAD_BYTES = 64 * 1024  # larger queries on cmd/estop are dropped before being copied
MALFORMED_REPLIES_HZ = 50     # replies to undecodable queries (all senders together)
MAX_MOTORS = 4
IN_SLOTS, OUT_SLOTS = 64, 256
REC_SLOTS, REC_BYTES = 512, 1024   # teleop records for the run's log (service -> core)
REC_PER_DRAIN = 64                 # the core's side task takes at most this many per pass
REC_DRAIN_S = 0.02
ANONYMOUS_RECORDS_HZ = 10          # records of refused queries that name no sender

# words
(W_SVC_BEATS, W_SVC_MONO, W_CORE_TICK, W_CORE_FLAGS, W_OVERSIZE, W_MALFORMED_DROPPED,
 W_SVC_LOOP_MONO) = range(7)
N_WORDS = 8
F_STOPPING, F_PROTECTIVE = 1, 2

# in ring (service -> core)
K_CMD, K_ESTOP, K_PROTECTIVE, K_CONTROLLED, K_CLEAR = 1, 2, 3, 4, 5
IN = struct.Struct("<BQ112s")
# out ring (core -> service)
K_ACK, K_TELEMETRY, K_ESTOP_DONE, K_EVENT, K_STATUS = 1, 2, 3, 4, 5
ACK = struct.Struct("<BQB16s16s200s")
TEL = struct.Struct("<BqqB16s16s16sddd" + "qddd" * MAX_MOTORS + "qqq")
EVENT = struct.Struct("<B32s220s")
STATUS = struct.Struct("<BB16s220s")
REC_HEAD = struct.Struct("<q32s")   # t_ns, topic; then the message as JSON
DOCS_BYTES = 1 << 20               # docs ring (core -> service): b"<name>\0" + JSON
DOC_CONFIG, DOC_PLAN, DOC_BUS = b"config", b"plan", b"bus"
# the controller's commands a protective stop does not execute: refused with its reason
_HELD_OPS = {"jog": "jog", "mode": "mode", "pick": "pick_start"}


def _b(text: Any, n: int) -> bytes:
    return str(text).encode("utf-8", "replace")[:n]


def _s(raw: bytes) -> str:
    return raw.rstrip(b"\0").decode("utf-8", "replace")


def _f(x: Any) -> float:
    return math.nan if x is None else float(x)


def _nf(x: float) -> float | None:
    return None if math.isnan(x) else x


# ====================================================================== the core's side


class CoreTeleop:
    """The core's end: the shared memory, the service process, the tick sink."""

    def __init__(self, daemon: Any) -> None:

        cfg = daemon.cfg
        self.daemon = daemon
        settings = cfg.teleop
        rate_hz = float(cfg.control.rate_hz)
        self.every_ticks = max(1, round(rate_hz / settings.telemetry_hz)) \
            if settings.telemetry_hz > 0 else 0
        self.deadman_ns = round(cfg.teleop.deadman_s * 1e9)
        self.stop_ns = round(cfg.teleop.deadman_stop_s * 1e9)
        self.inbox = SpscRing.create(IN_SLOTS, IN.size)
        self.outbox = SpscRing.create(OUT_SLOTS, max(ACK.size, TEL.size, EVENT.size,
                                                     STATUS.size))
        self.words = Counters.create(N_WORDS)
        self.records = SpscRing.create(REC_SLOTS, REC_BYTES)
        # the effective config, the controller's plan and the bus counters, sent by the side
        # task when they change (never the tick): the service answers config/plan queries
        # and puts the counters in telemetry and status from the latest
        self.docs = ByteRing.create(DOCS_BYTES)
        self._docs_sent: dict[bytes, Any] = {}
        self.service: ServiceProcess | None = None
        self.started = False               # the service answered ready
        self._beats = 0
        self._beat_seen_mono = 0
        self._lost = 0                     # 0 ok, 1 protective stop applied, 2 controlled stop
        self._pending: tuple[int, str] | None = None
        self._estop = False
        self.stats = {"commands": 0, "acks": 0, "refusals": 0, "heartbeat_losses": 0,
                      "out_drops": 0}

    # ---- the tick ------------------------------------------------------------------
    def on_tick(self, record: Any) -> None:
        loop = self.daemon.loop
        words = self.words
        words[W_CORE_TICK] = record.tick + 1
        words[W_CORE_FLAGS] = ((F_STOPPING if loop.stop_requested else 0)
                               | (F_PROTECTIVE if loop.protective else 0))
        command = record.inputs.command if record.inputs is not None else None
        if command is not None and (self._pending is not None or self._estop):
            self._consumed(record, str(command))
        if self.started:
            self._watch_heartbeat(loop)
        if self.every_ticks and record.tick % self.every_ticks == 0:
            self._telemetry(record)

    def poll(self) -> None:
        """The loop's command source: the service's messages (at most 4 a tick), applied just
        before the controller's step, so a command is in the step of the tick that reads it."""
        loop, inbox = self.daemon.loop, self.inbox
        for _ in range(4):
            msg = inbox.pop_struct(IN)
            if msg is None:
                break
            self._apply(loop, *msg)        # type: ignore[arg-type]

    def _consumed(self, record: Any, text: str) -> None:
        out = record.outputs
        if self._estop and text == "estop":
            self._estop = False
            if getattr(out, "phase", None) != "estop":
                # a controller without an e-stop of its own: the controlled stop ends the run
                self.daemon.loop.request_stop("emergency stop from teleop")
            self.outbox.push_struct(ACK, K_ESTOP_DONE, 0, 0, b"", b"", b"")
        if self._pending is not None and text == self._pending[1]:
            req = self._pending[0]
            self._pending = None
            refused = [e for e in getattr(out, "events", ())
                       if getattr(e, "kind", "") == "refused"]
            self.outbox.push_struct(ACK, K_ACK, req, 1 if refused else 0,
                                    _b(getattr(out, "phase", ""), 16),
                                    _b(getattr(out, "jog_mode", "") or "", 16),
                                    _b(refused[0].reason, 200) if refused else b"")

    def _apply(self, loop: Any, kind: int, req: int, raw: bytes) -> None:
        text = _s(raw)
        if kind == K_CMD:
            self.stats["commands"] += 1
            command = OperatorCommand.parse(text)
            op = _HELD_OPS.get(command.name)
            if op is not None and loop.protective:
                # the loop holds the motors and would not run it: refused, with the reason
                why = next((e.detail for e in reversed(loop.events)
                            if e.kind == "protective_stop"), "latched")
                self.stats["refusals"] += 1
                self.outbox.push_struct(ACK, K_ACK, req, 1, b"", b"", _b(
                    f"{op} refused: a protective stop holds the motors ({why}); nothing moves "
                    "until it is cleared", 200))
                return
            self._pending = (req, text)
            loop.submit_command(command)
        elif kind == K_ESTOP:
            self._estop = True
            loop.submit_command(OperatorCommand.parse(text))
        elif kind == K_PROTECTIVE:
            loop.protective_stop(f"teleop deadman: {text}")
        elif kind == K_CONTROLLED:
            loop.request_stop(f"teleop deadman: {text}")
        elif kind == K_CLEAR:
            loop.clear_protective_stop()

    def _watch_heartbeat(self, loop: Any) -> None:
        words = self.words
        beats = words[W_SVC_BEATS]
        now = time.monotonic_ns()
        if beats != self._beats:
            self._beats = beats
            self._beat_seen_mono = now
            return
        gap = now - self._beat_seen_mono
        if self._lost == 0 and gap > self.deadman_ns:
            self._lost = 1
            self.stats["heartbeat_losses"] += 1
            loop.protective_stop("teleop service: no heartbeat")
        elif self._lost == 1 and gap > self.deadman_ns + self.stop_ns:
            self._lost = 2
            loop.request_stop("teleop service: no heartbeat")

    def _telemetry(self, record: Any) -> None:
        out = record.outputs
        motors = list(record.motors.items())[:MAX_MOTORS]
        flat: list[Any] = []
        for i in range(MAX_MOTORS):
            if i < len(motors):
                m_id, m = motors[i]
                flat += (m_id, m.q_rad, m.dq_rad_s, m.tau_nm)
            else:
                flat += (0, math.nan, math.nan, math.nan)
        stats = self.daemon.loop.stats
        if not self.outbox.push_struct(
                TEL, K_TELEMETRY, record.deadline_ns, record.tick, len(motors),
                _b(record.mode, 16), _b(getattr(out, "phase", "") or "", 16),
                _b(getattr(out, "jog_mode", "") or "", 16),
                _f(getattr(out, "theta_rad", None)), _f(getattr(out, "delta_m", None)),
                record.lateness_ns / 1e3, *flat,
                stats.ticks, stats.overruns, stats.skipped_ticks):
            self.stats["out_drops"] += 1

    # ---- off the tick ----------------------------------------------------------------
    def on_loop_event(self, event: Any) -> None:
        self.outbox.push_struct(EVENT, K_EVENT, _b(event.kind, 32), _b(event.detail, 220))

    async def serve(self, daemon: Any) -> None:
        """Side task: start the service, send the status, watch that it lives."""
        from tiltd.config import to_json

        cfg = daemon.cfg
        try:
            config = to_json(cfg)
        except (TypeError, ValueError):
            config = "{}"
        plan = getattr(daemon.controller, "plan", None)
        to_dict = getattr(plan, "to_dict", None)
        plan_d = {"plan": to_dict() if callable(to_dict) else None}
        args = (cfg.robot.name, _section(cfg.zenoh), _section(cfg.teleop), config, plan_d,
                self.inbox.name, self.outbox.name, self.words.name,
                self.records.name if getattr(daemon, "recorder", None) is not None else "",
                self.docs.name, logging.getLogger().level)
        try:
            self.service = await asyncio.to_thread(
                start_service, "teleop", "tiltd.teleop.process:service_main", args)
        except ServiceError as exc:
            if not cfg.sim.enabled:
                raise                        # on hardware an operator must reach the robot
            log.error("teleop unavailable for this simulated run: %s", exc)
            return
        self._beat_seen_mono = time.monotonic_ns()
        self.started = True
        log.info("teleop serving tiltd/%s/ from process %d", cfg.robot.name, self.service.pid)
        reported = False
        next_status = 0.0
        while True:
            loop = daemon.loop
            now = time.monotonic()
            if loop is not None and now >= next_status:
                self.outbox.push_struct(STATUS, K_STATUS, 1 if loop.protective else 0,
                                        _b(loop.phase, 16), _b(daemon.status_text(), 220))
                self._send_docs(daemon)
                next_status = now + STATUS_PERIOD_S
            self._drain_records(getattr(daemon, "recorder", None))
            if not reported and not self.service.alive():
                reported = True
                log.error("teleop service process %d died (exit code %s): teleop-loss policy",
                          self.service.pid, self.service.returncode)
            await asyncio.sleep(REC_DRAIN_S)

    def _send_docs(self, daemon: Any) -> None:
        """Off the tick: the config and the plan when they changed, the bus counters."""
        from tiltd.config import to_json

        cfg = daemon.cfg
        if self._docs_sent.get(DOC_CONFIG) is not cfg:
            try:
                self._push_doc(DOC_CONFIG, to_json(cfg).encode())
                self._docs_sent[DOC_CONFIG] = cfg
            except (TypeError, ValueError):
                pass
        plan = getattr(daemon.controller, "plan", None)
        if DOC_PLAN not in self._docs_sent or self._docs_sent[DOC_PLAN] is not plan:
            to_dict = getattr(plan, "to_dict", None)
            doc = {"plan": to_dict() if callable(to_dict) else plain(plan)}
            self._push_doc(DOC_PLAN, json.dumps(doc, default=str).encode())
            self._docs_sent[DOC_PLAN] = plan
        counters = getattr(getattr(daemon, "_motors", None), "counters", None)
        if callable(counters):
            self._push_doc(DOC_BUS, json.dumps(counters(), default=str).encode())

    def _push_doc(self, name: bytes, data: bytes) -> None:
        if len(data) + len(name) + 1 < DOCS_BYTES // 2:
            self.docs.push(name + b"\0" + data)

    def _drain_records(self, recorder: Any) -> None:
        """Off the tick: the service's teleop records into the run's log."""
        if recorder is None:
            return
        for _ in range(REC_PER_DRAIN):
            raw = self.records.pop()
            if raw is None:
                return
            t_ns, topic = REC_HEAD.unpack_from(raw)
            try:
                message = json.loads(raw[REC_HEAD.size:])
            except ValueError:
                continue
            recorder.record(_s(topic), t_ns, message)

    def close(self) -> None:
        if self.service is not None:
            self.service.stop()
            self.service = None
        self.inbox.close()
        self.outbox.close()
        self.words.close()
        self.records.close()
        self.docs.close()


def _section(section: Any) -> dict[str, Any]:
    from dataclasses import asdict

    return asdict(section)


def attach(daemon: Any) -> None:
    """Serve teleop from a service process for this run."""
    adapter = CoreTeleop(daemon)
    daemon.teleop = adapter
    daemon.extras.tasks.append(adapter.serve)
    daemon.extras.sinks.append(adapter.on_tick)
    daemon.extras.sources.append(adapter.poll)
    daemon.extras.event_sinks.append(adapter.on_loop_event)
    daemon.extras.closers.append(adapter.close)


# ====================================================================== the service's side


class _Bucket:
    """A token bucket (zenoh threads share it: a lost update only miscounts one token)."""

    def __init__(self, rate_hz: float, burst: float) -> None:
        self.rate, self.burst = rate_hz, burst
        self.tokens, self.t = burst, time.monotonic()

    def allow(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


def _guarded_server_class(words: Counters, malformed: _Bucket) -> Any:
    from tiltd.teleop import schemas
    from tiltd.teleop.server import TeleopServer

    # refusals of queries that name no sender: one shared bucket of replies
    anonymous = {schemas.MALFORMED, schemas.VERSION, schemas.UNKNOWN_OP, schemas.INVALID,
                 schemas.OUT_OF_RANGE}

    class GuardedServer(TeleopServer):
        """``TeleopServer`` that drops oversized queries before copying them and answers
        undecodable ones from one shared bucket (they name no sender to limit)."""

        def _zcb_cmd(self, query: zenoh.Query) -> None:
            if not _too_large(query):
                super()._zcb_cmd(query)

        def _zcb_estop(self, query: zenoh.Query) -> None:
            if not _too_large(query):
                super()._zcb_estop(query)

        def _reply(self, query: zenoh.Query, reply: Reply, client: str | None,
                   seq: int | None, reply_key: str | None = None) -> None:
            if client is None and not reply.ok and reply.code in anonymous \
                    and not malformed.allow():
                words[W_MALFORMED_DROPPED] = words[W_MALFORMED_DROPPED] + 1
                with contextlib.suppress(zenoh.ZError):
                    query.drop()
                return
            super()._reply(query, reply, client, seq, reply_key)

    def _too_large(query: zenoh.Query) -> bool:
        payload = query.payload
        if payload is not None and len(payload) > MAX_PAYLOAD_BYTES:
            words[W_OVERSIZE] = words[W_OVERSIZE] + 1
            with contextlib.suppress(zenoh.ZError):
                query.drop()
            return True
        return False

    return GuardedServer


class TeleopService:
    """The service process's state: the server, the pending command, the shared memory."""

    def __init__(self, args: tuple[Any, ...]) -> None:
        (self.robot, zenoh_d, teleop_d, self.config_json, self.plan, in_name, out_name,
         words_name, records_name, docs_name, _level) = args
        from tiltd.config import TeleopSection, ZenohSection

        self.zenoh_section = _rebuild(ZenohSection, zenoh_d)
        self.teleop_section = _rebuild(TeleopSection, teleop_d)
        self.inbox = SpscRing.attach(in_name)
        self.outbox = SpscRing.attach(out_name)
        self.words = Counters.attach(words_name, N_WORDS)
        self.records = SpscRing.attach(records_name) if records_name else None
        self.docs = ByteRing.attach(docs_name)
        self.config_doc: dict[str, Any] = _json_or_empty(self.config_json)
        self.bus: dict[str, Any] | None = None
        self.records_dropped = 0
        self._records_lock = threading.Lock()
        self._anonymous_records = _Bucket(ANONYMOUS_RECORDS_HZ, ANONYMOUS_RECORDS_HZ)
        self.server: Any = None
        self._req = 0
        # request id -> the reply to come from the core (thread-safe futures: set on the
        # event loop by drain, superseded on the zenoh thread that delivers the next command)
        self._pending: dict[int, concurrent.futures.Future[Reply]] = {}
        self._latest: int | None = None
        self._estop_from: str | None = None
        self._deadman_hold = False
        self.status: dict[str, Any] = {"status": "starting", "phase": None,
                                       "protective": False}

    # ---- TeleopServer callbacks ------------------------------------------------------
    def on_command(self, cmd: Command) -> Reply | Coroutine[Any, Any, Reply]:
        """A command from the server (on the zenoh thread that delivered it, under the
        server's lock): into the core's ring at once; the reply when a tick has consumed it
        (a coroutine the server awaits on the event loop)."""
        words = self.words
        if words[W_CORE_TICK] == 0:
            return Reply.refuse("the daemon is starting")
        text = str(controller_command(cmd))
        flags = words[W_CORE_FLAGS]
        if cmd.op == "estop":
            if not self.inbox.push_struct(IN, K_ESTOP, 0, _b(text, 112)):
                return Reply.refuse("the core's command ring is full")
            self._estop_from = cmd.client
            return Reply.ack({"estop": True})
        if flags & F_STOPPING:
            return Reply.refuse("the daemon is stopping")
        if self._estop_from is not None:
            return Reply.refuse(f"an emergency stop from {self._estop_from} is pending")
        if self._deadman_hold and flags & F_PROTECTIVE and self.server is not None \
                and self.server.deadman.state.value == "armed":
            self.inbox.push_struct(IN, K_CLEAR, 0, b"")
            self._deadman_hold = False
        if self._latest is not None:
            old = self._pending.pop(self._latest, None)
            if old is not None:
                _resolve(old, Reply.refuse(f"superseded by {text}"))
        self._req += 1
        req = self._req
        fut: concurrent.futures.Future[Reply] = concurrent.futures.Future()
        self._pending[req] = fut           # before the push: the core may answer at once
        if not self.inbox.push_struct(IN, K_CMD, req, _b(text, 112)):
            self._pending.pop(req, None)
            return Reply.refuse("the core's command ring is full")
        self._latest = req
        return self._wait(req, fut, text)

    async def _wait(self, req: int, fut: concurrent.futures.Future[Reply], text: str) -> Reply:
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), CONSUME_TIMEOUT_S)
        except TimeoutError:
            self._pending.pop(req, None)
            return Reply.refuse(f"{text} was not consumed by the loop within "
                                f"{CONSUME_TIMEOUT_S:g} s")

    def _protective(self, reason: str) -> None:
        self._deadman_hold = True
        self.inbox.push_struct(IN, K_PROTECTIVE, 0, _b(reason, 112))

    def _controlled(self, reason: str) -> None:
        self.inbox.push_struct(IN, K_CONTROLLED, 0, _b(reason, 112))

    def record(self, topic: str, t_ns: int, message: dict[str, Any]) -> None:
        """The server's recorder: one record into the core's ring (dropped when full or too
        large for a slot)."""
        ring = self.records
        if ring is None:
            return
        if not message.get("sender") and not self._anonymous_records.allow():
            self.records_dropped += 1      # garbage without a sender: a sample of it only
            return
        data = REC_HEAD.pack(t_ns, _b(topic, 32)) + json.dumps(
            message, separators=(",", ":"), default=str).encode()
        with self._records_lock:           # producers: the zenoh threads and the event loop
            if len(data) > ring.slot_bytes or not ring.push(data):
                self.records_dropped += 1

    def status_now(self) -> dict[str, Any]:
        return {**self.status, "protective": bool(self.words[W_CORE_FLAGS] & F_PROTECTIVE),
                "bus": self.bus}

    def drain_docs(self) -> None:
        while True:
            raw = self.docs.pop()
            if raw is None:
                return
            name, _, data = raw.partition(b"\0")
            try:
                doc = json.loads(data)
            except ValueError:
                continue
            if name == DOC_CONFIG and isinstance(doc, dict):
                self.config_doc = doc
            elif name == DOC_PLAN and isinstance(doc, dict):
                self.plan = doc
            elif name == DOC_BUS and isinstance(doc, dict):
                self.bus = doc

    # ---- the out ring ----------------------------------------------------------------
    def drain(self) -> None:
        outbox = self.outbox
        while True:
            raw = outbox.pop()
            if raw is None:
                return
            kind = raw[0]
            if kind == K_ACK:
                _, req, refused, phase, mode, reason = ACK.unpack_from(raw)
                fut = self._pending.pop(req, None)
                if fut is not None:
                    _resolve(fut, Reply.refuse(_s(reason)) if refused else
                             Reply.ack({"phase": _s(phase) or None,
                                        "mode": _s(mode) or None}))
            elif kind == K_ESTOP_DONE:
                self._estop_from = None
            elif kind == K_TELEMETRY:
                values = TEL.unpack_from(raw)
                self.status["phase"] = _s(values[5]) or None     # fresher than K_STATUS
                self._publish_telemetry(values)
            elif kind == K_EVENT:
                _, ev_kind, detail = EVENT.unpack_from(raw)
                if self.server is not None:
                    self.server.publish_event({"event": "loop_" + _s(ev_kind),
                                               "detail": _s(detail)})
            elif kind == K_STATUS:
                _, protective, phase, text = STATUS.unpack_from(raw)
                self.status = {"status": _s(text), "phase": _s(phase) or None,
                               "protective": bool(protective)}

    def _publish_telemetry(self, v: tuple[Any, ...]) -> None:
        if self.server is None:
            return
        (_, t_ns, tick, n, loop_mode, phase, jog_mode, theta, delta, lateness) = v[:10]
        motors = {}
        for i in range(n):
            m_id, q, dq, tau = v[10 + 4 * i:14 + 4 * i]
            motors[str(m_id)] = {"q_rad": q, "dq_rad_s": dq, "tau_nm": tau}
        ticks, overruns, skipped = v[10 + 4 * MAX_MOTORS:]
        self.server.publish_telemetry({
            "t_ns": t_ns, "tick": tick, "loop": _s(loop_mode), "phase": _s(phase) or None,
            "mode": _s(jog_mode) or None, "theta_rad": _nf(theta), "delta_m": _nf(delta),
            "motors": motors, "lateness_us": lateness,
            "timing": {"ticks": ticks, "overruns": overruns, "skipped_ticks": skipped},
            "bus": self.bus,
        }, force=True)

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
            self.server = None
        for res in (self.inbox, self.outbox, self.words, self.records, self.docs):
            if res is not None:
                res.close()


def _resolve(fut: concurrent.futures.Future[Reply], reply: Reply) -> None:
    """Set a pending command's reply unless it is settled (answered, or timed out)."""
    with contextlib.suppress(concurrent.futures.InvalidStateError):
        fut.set_result(reply)


def _rebuild(cls: Any, d: dict[str, Any]) -> Any:
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return cls(**fields)


async def _serve(conn: Any, svc: TeleopService) -> None:
    from tiltd.teleop.link import LinkError, config_from_section, open_session

    try:
        session = await asyncio.to_thread(open_session, config_from_section(svc.zenoh_section))
    except LinkError as exc:
        child_failed(conn, str(exc))
        return
    cls = _guarded_server_class(svc.words, _Bucket(MALFORMED_REPLIES_HZ, MALFORMED_REPLIES_HZ))
    settings = svc.teleop_section
    server = cls(session, svc.robot, asyncio.get_running_loop(), svc.on_command,
                    settings=settings, on_protective_stop=svc._protective,
                    on_controlled_stop=svc._controlled, status=svc.status_now,
                    config=lambda: dict(svc.config_doc), plan=lambda: dict(svc.plan),
                    recorder=svc if svc.records is not None else None,
                    stamp_ns=time.monotonic_ns, direct_commands=True)
    svc.server = server
    child_ready(conn, {"robot": svc.robot})
    words = svc.words
    stop = threading.Event()
    beat = threading.Thread(target=_beat, args=(words, stop), name="teleop-heartbeat",
                            daemon=True)
    beat.start()
    next_hangup = 0.0
    try:
        while True:
            now = time.monotonic()
            words[W_SVC_LOOP_MONO] = time.monotonic_ns()
            # not under the server's lock: a command on a zenoh thread never waits behind the
            # telemetry's encoding (drain's shared state: atomic dict pops and assignments,
            # thread-safe futures, the records ring's own lock)
            svc.drain()
            svc.drain_docs()
            if now >= next_hangup:
                if hang_up_seen(conn):
                    return
                next_hangup = now + 0.05
            await asyncio.sleep(POLL_S)
    finally:
        stop.set()
        server.close()
        session.close()


def _beat(words: Counters, stop: threading.Event) -> None:
    """The service's heartbeat: the process lives and its interpreter runs."""
    while not stop.is_set():
        words[W_SVC_MONO] = time.monotonic_ns()
        words[W_SVC_BEATS] = words[W_SVC_BEATS] + 1
        stop.wait(HEARTBEAT_S)


def _json_or_empty(text: str) -> dict[str, Any]:
    try:
        return dict(json.loads(text))
    except (TypeError, ValueError):
        return {}


def _switch_interval(config: dict[str, Any]) -> None:
    """The daemon's ``realtime.switch_interval_us`` in this interpreter too: a query's zenoh
    callback thread waits for the GIL behind the service's event loop up to the switch
    interval (Python's default 5 ms), on its way in and its reply's way out."""
    us = (config.get("realtime") or {}).get("switch_interval_us") or 0
    if isinstance(us, (int, float)) and us > 0:
        sys.setswitchinterval(us * 1e-6)


def service_scheduling(config: dict[str, Any], rt_priority: int) -> None:
    """With the daemon's ``realtime.sched_fifo`` on and ``teleop.rt_priority`` > 0: every
    thread of this process (and every thread started later: they inherit it) runs SCHED_FIFO
    at that priority, at most ``realtime.priority - 1`` (none when that is 0), so that a command's path through this process does not
    wait for a CPU behind the ordinary processes (the recorder, the shell) while the loop
    still preempts it. Without the permission the ordinary policy, logged."""
    realtime = config.get("realtime") or {}
    if not realtime.get("sched_fifo"):
        return
    loop_priority = realtime.get("priority")
    if isinstance(loop_priority, int):
        rt_priority = min(rt_priority, loop_priority - 1)
    if rt_priority <= 0:
        return
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(ProcessLookupError):
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(rt_priority))
    except PermissionError:
        log.info("teleop service: no permission for SCHED_FIFO: ordinary scheduling")
    except (AttributeError, OSError) as exc:
        log.warning("teleop service: scheduling policy not set (%s)", exc)


def service_main(fd: int) -> None:
    """The service process's entry point (``tiltd.runtime.supervisor.start_service``)."""
    conn, args = child_handshake(fd)
    logging.basicConfig(level=args[-1] or logging.WARNING,
                        format="%(asctime)s %(levelname)s teleop-service: %(message)s")
    # a terminal's Ctrl-C reaches the whole process group: the daemon decides the end (it
    # hangs up, or stops the service)
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        svc = TeleopService(args)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which decides
        child_failed(conn, f"{type(exc).__name__}: {exc}")
        return
    _switch_interval(svc.config_doc)
    service_scheduling(svc.config_doc, svc.teleop_section.rt_priority)
    try:
        asyncio.run(_serve(conn, svc))
    finally:
        svc.close()
