"""The daemon's side of teleop: commands in, telemetry and events out, over one zenoh session.

``TeleopServer`` declares, under ``tiltd/<robot>/``:
``cmd`` (queryable: one JSON command per query, one JSON reply), ``estop`` (queryable: the
e-stop channel that watchers may use too; no arbitration, ordering or rate limit), ``heartbeat`` (subscriber),
``clients/**`` (liveliness subscriber), ``status`` / ``config`` / ``plan`` (queryables),
``telemetry`` and ``events`` (publishers, congestion control DROP so the loop never blocks),
and the daemon's liveliness token ``alive``.

Threading: zenoh callbacks run on zenoh's threads and only call
``loop.call_soon_threadsafe``; decoding, arbitration, rate limits, the deadman and the
daemon's ``on_command`` all run on the event loop. ``on_command(cmd)`` returns a ``Reply``
or an awaitable of one; it is called only for schema-valid, in-order, rate-allowed commands,
and for motion commands only from the control holder (``estop`` from anyone who reaches the
queryable: access control decides who that is).

With ``direct_commands=True`` the ``cmd`` and ``estop`` queries are handled on the zenoh
thread that delivers them (decoding, admission and ``on_command``), without the hop to the
event loop; an awaitable that ``on_command`` returns is then awaited on the loop. Every
handler, on either thread, runs under :attr:`TeleopServer.lock` (an ``RLock``), and so must
the owner's own calls into the server from the loop (``publish_telemetry``,
``publish_event``, ``stats``). ``on_command`` must then be safe to call off the loop: it
must not touch asyncio objects (return a coroutine, not a future).
"""

from __future__ import annotations

import asyncio
import inspect
import json
import logging
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Awaitable, Callable
from typing import Any

import zenoh

from tiltd import names
from tiltd.config import TeleopSection
from tiltd.teleop import schemas
from tiltd.teleop.arbitration import Arbiter
from tiltd.teleop.deadman import Deadman, DeadmanState
from tiltd.teleop.link import open_session
from tiltd.teleop.ratelimit import RateLimiter
from tiltd.teleop.schemas import Command, Refusal, Reply

__all__ = ["TeleopServer"]

log = logging.getLogger(__name__)

OnCommand = Callable[[Command], "Reply | Awaitable[Reply]"]
StopAction = Callable[[str], None]
Provider = Callable[[], dict[str, Any]]


def _closed_handler(*_args: Any) -> Any:
    """What a closed server's callbacks point at (never called: handlers check ``_closed``)."""
    raise RuntimeError("teleop server closed")


class TeleopServer:
    """Serve one robot's teleop key space. Build on the event loop's thread, then ``close``."""

    def __init__(self, session: zenoh.Session | zenoh.Config, robot: str,
                 loop: asyncio.AbstractEventLoop, on_command: OnCommand, *,
                 settings: TeleopSection | None = None,
                 on_protective_stop: StopAction | None = None,
                 on_controlled_stop: StopAction | None = None,
                 status: Provider | None = None, config: Provider | None = None,
                 plan: Provider | None = None,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 recorder: Any | None = None,
                 stamp_ns: Callable[[], int] | None = None,
                 direct_commands: bool = False) -> None:
        self._owns_session = isinstance(session, zenoh.Config)
        self.session = open_session(session) if isinstance(session, zenoh.Config) else session
        self.robot = robot
        self.loop = loop
        self.settings = settings or TeleopSection()
        self._on_command = on_command
        self._on_protective = on_protective_stop
        self._on_controlled = on_controlled_stop
        self._providers = {names.KEY_STATUS: status, names.KEY_CONFIG: config,
                           names.KEY_PLAN: plan}
        self._now_ns = clock_ns              # deadman, rate limits, expiry: wall monotonic
        self._stamp_ns = stamp_ns or clock_ns  # t_ns of events and records: the daemon clock
        self._recorder = recorder            # anything with record(topic, t_ns, message)
        s = self.settings
        self.arbiter = Arbiter(s.control_expiry_s)
        self.deadman = Deadman(s.deadman_s, s.deadman_stop_s)
        self.limiter = RateLimiter(s.rate_limit_hz)
        self._last_seq: OrderedDict[str, int] = OrderedDict()
        self.counters: Counter[str] = Counter()     # received, acked, refused, heartbeats, ...
        self.refusals: Counter[str] = Counter()     # by refusal code
        self._telemetry_period_ns = int(1e9 / s.telemetry_hz) if s.telemetry_hz > 0 else 0
        self._last_telemetry_ns: int | None = None
        self._closed = False
        self._direct = direct_commands
        self._loop_thread = threading.get_ident()
        self.lock = threading.RLock()       # every handler runs under it (see the module doc)
        self._tasks: set[asyncio.Task[None]] = set()
        self._poll_handle: asyncio.TimerHandle | None = None

        def key(leaf: str) -> str:
            return names.key(robot, leaf)
        ses = self.session
        drop = zenoh.CongestionControl.DROP
        self._pub_telemetry = ses.declare_publisher(key(names.KEY_TELEMETRY),
                                                    congestion_control=drop,
                                                    priority=zenoh.Priority.DATA)
        self._pub_events = ses.declare_publisher(key(names.KEY_EVENTS), congestion_control=drop,
                                                 priority=zenoh.Priority.DATA_HIGH, express=True)
        self._decls: list[Any] = [
            ses.declare_queryable(key(names.KEY_CMD), self._zcb_cmd),
            ses.declare_queryable(key(names.KEY_ESTOP), self._zcb_estop),
            ses.declare_subscriber(key(names.KEY_HEARTBEAT), self._zcb_heartbeat),
            ses.liveliness().declare_subscriber(key(names.KEY_CLIENT_ALIVE) + "/**",
                                                self._zcb_client_alive, history=True),
        ]
        for leaf in self._providers:
            self._decls.append(ses.declare_queryable(key(leaf), self._make_zcb_provider(leaf)))
        self._token = ses.liveliness().declare_token(key(names.KEY_ALIVE))
        self._cmd_key = key(names.KEY_CMD)
        self._estop_key = key(names.KEY_ESTOP)
        self._schedule_poll()

    # ---- zenoh threads: hand off only -------------------------------------------------
    def _zcb_cmd(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if self._direct:
            self._guarded(self._handle_cmd, (query, payload, self._now_ns()))
        else:
            self._handoff(self._handle_cmd, query, payload, self._now_ns())

    def _zcb_estop(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if self._direct:
            self._guarded(self._handle_estop, (query, payload, self._now_ns()))
        else:
            self._handoff(self._handle_estop, query, payload, self._now_ns())

    def _zcb_heartbeat(self, sample: zenoh.Sample) -> None:
        self._handoff(self._handle_heartbeat, sample.payload.to_bytes(), self._now_ns())

    def _zcb_client_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            client = str(sample.key_expr).rsplit("/", 1)[-1]
            self._handoff(self._handle_vanished, client)

    def _make_zcb_provider(self, leaf: str) -> Callable[[zenoh.Query], None]:
        def zcb(query: zenoh.Query) -> None:
            self._handoff(self._handle_provider, query, leaf)
        return zcb

    def _handoff(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            self.loop.call_soon_threadsafe(self._guarded, fn, args)
        except RuntimeError:  # loop closed: the daemon is going down
            pass

    def _guarded(self, fn: Callable[..., None], args: tuple[Any, ...]) -> None:
        with self.lock:
            if self._closed:
                return
            try:
                fn(*args)
            except Exception:  # never let one message take the server down
                self.counters["handler_errors"] += 1
                log.exception("teleop handler %s failed", getattr(fn, "__name__", fn))

    # ---- event loop -------------------------------------------------------------------
    def _handle_cmd(self, query: zenoh.Query, payload: bytes, t_ns: int) -> None:
        self.counters["received"] += 1
        try:
            cmd = self._admit(payload, t_ns)
        except Refusal as r:
            self._refused(r.code, r.reason, r.client, r.seq)
            reply = Reply.refuse(r.reason, r.code)
            self._record(r.client, {"raw": payload[:512].decode("utf-8", "replace")}, reply,
                         r.seq)
            self._reply(query, reply, r.client, r.seq)
            return
        if cmd.op in schemas.CONTROL_OPS:
            reply = self._control(cmd)
            self._record(cmd.client, cmd.to_dict(), reply, cmd.seq)
            self._reply(query, reply, cmd.client, cmd.seq)
            return
        self._dispatch(query, cmd, self._cmd_key)

    def _dispatch(self, query: zenoh.Query, cmd: Command, reply_key: str) -> None:
        """Hand an admitted command to the daemon; reply when its answer is there."""
        try:
            result = self._on_command(cmd)
        except Exception as exc:
            log.exception("on_command raised for %s", cmd)
            result = Reply.refuse(f"handler error: {exc}", schemas.INTERNAL)
        if inspect.isawaitable(result):
            if threading.get_ident() == self._loop_thread:
                self._start_finish(query, cmd, result, reply_key)
            else:                               # direct_commands: on a zenoh thread
                try:
                    self.loop.call_soon_threadsafe(self._start_finish, query, cmd, result,
                                                   reply_key)
                except RuntimeError:            # loop closed: the daemon is going down
                    close = getattr(result, "close", None)
                    if close is not None:
                        close()
        else:
            self._complete(query, cmd, result, reply_key)

    def _start_finish(self, query: zenoh.Query, cmd: Command, pending: Awaitable[Reply],
                      reply_key: str) -> None:
        task = self.loop.create_task(self._finish(query, cmd, pending, reply_key))
        self._tasks.add(task)                   # keep a reference until it is done
        task.add_done_callback(self._tasks.discard)

    def _handle_estop(self, query: zenoh.Query, payload: bytes, t_ns: int) -> None:
        """The e-stop key: any client the ACL lets query it, holder or not, never rate-limited
        or refused for its sequence number (a repeated e-stop is harmless)."""
        self.counters["received"] += 1
        self.counters["estop_key"] += 1
        try:
            cmd = schemas.decode_estop(payload, t_ns=t_ns)
        except Refusal as r:
            self._refused(r.code, r.reason, r.client, r.seq)
            reply = Reply.refuse(r.reason, r.code)
            self._record(r.client, {"raw": payload[:512].decode("utf-8", "replace")}, reply,
                         r.seq)
            self._reply(query, reply, r.client, r.seq, self._estop_key)
            return
        log.warning("emergency stop from %s (estop key)", cmd.client)
        self._dispatch(query, cmd, self._estop_key)

    async def _finish(self, query: zenoh.Query, cmd: Command, pending: Awaitable[Reply],
                      reply_key: str | None = None) -> None:
        try:
            reply = await pending
        except Exception as exc:
            log.exception("on_command raised for %s", cmd)
            reply = Reply.refuse(f"handler error: {exc}", schemas.INTERNAL)
        with self.lock:
            self._complete(query, cmd, reply, reply_key)

    def _complete(self, query: zenoh.Query, cmd: Command, reply: Any,
                  reply_key: str | None = None) -> None:
        if not isinstance(reply, Reply):
            reply = Reply.refuse(f"handler returned {type(reply).__name__}", schemas.INTERNAL)
        if reply.ok:
            self.counters["acked"] += 1
            self.counters["accepted_" + cmd.op] += 1
        else:
            self._refused(reply.code, reply.reason, cmd.client, cmd.seq)
        self._record(cmd.client, cmd.to_dict(), reply, cmd.seq)
        self._reply(query, reply, cmd.client, cmd.seq, reply_key)

    def _record(self, client: str | None, command: dict[str, Any], reply: Reply,
                seq: int | None) -> None:
        if self._recorder is None:
            return
        msg = {"t_ns": self._stamp_ns(), "sender": client or "", "command": command,
               "reply": {"ok": reply.ok, "code": reply.code, "reason": reply.reason,
                         "seq": seq}}
        try:
            self._recorder.record(names.TOPIC_TELEOP, msg["t_ns"], msg)
        except Exception:
            log.exception("recording a teleop message failed")

    def _admit(self, payload: bytes, t_ns: int) -> Command:
        s = self.settings
        cmd = schemas.decode_command(payload, t_ns=t_ns, jog_m1_rad=s.jog_m1_rad,
                                     jog_m2_torque_nm=s.jog_m2_torque_nm, jog_m2_rad=s.jog_m2_rad)
        # identity first: a motion command or a release must carry the holder's session
        # token, so a client that only copies the holder's name is refused here, before its
        # sequence number is remembered anywhere
        if cmd.op in schemas.MOTION_OPS and not self.arbiter.check(cmd.client, t_ns, cmd.token):
            holder = self.arbiter.holder(t_ns)
            who = f"{holder.client} holds control" if holder else "nobody holds control"
            raise Refusal(schemas.NOT_HOLDER, f"{cmd.op} needs control ({who}) and its session "
                          "token; send control_take first", cmd.client, cmd.seq)
        # sequence numbers are scoped to the session token (a token's commands come from the
        # one client that holds it); without one, to the name; control_take is not ordered
        # (taking is idempotent, and a high seq sent under someone's name must not lock them
        # out of taking control)
        seq_key = f"token:{cmd.token}" if cmd.token is not None else f"client:{cmd.client}"
        ordered = cmd.op != "control_take"
        last = self._last_seq.get(seq_key) if ordered else None
        if last is not None and cmd.seq <= last:
            raise Refusal(schemas.OUT_OF_ORDER, f"seq {cmd.seq} is not above the last accepted "
                          f"seq {last} from {cmd.client}", cmd.client, cmd.seq)
        if cmd.op != "estop" and not self.limiter.allow(cmd.client, t_ns):
            raise Refusal(schemas.RATE_LIMITED, f"more than {s.rate_limit_hz:g} commands/s from "
                          f"{cmd.client}", cmd.client, cmd.seq)
        if ordered:
            self._last_seq.pop(seq_key, None)
            self._last_seq[seq_key] = cmd.seq
            while len(self._last_seq) > 4096:
                self._last_seq.popitem(last=False)
        return cmd

    def _control(self, cmd: Command) -> Reply:
        token = None
        if cmd.op == "control_take":
            ok, reason = self.arbiter.take(cmd.client, cmd.t_ns, cmd.token)
            if ok:
                token = self.arbiter.token(cmd.t_ns)
                # the session's commands are ordered from the take's seq on
                key = f"token:{token}"
                self._last_seq[key] = max(cmd.seq, self._last_seq.get(key, -1))
                self.deadman.arm(cmd.client, cmd.t_ns)
                self.publish_event({"event": "control_taken", "client": cmd.client})
        else:
            ok, reason = self.arbiter.release(cmd.client, cmd.t_ns, cmd.token)
            if ok:
                self.deadman.disarm()
                self.publish_event({"event": "control_released", "client": cmd.client})
        if ok:
            self.counters["acked"] += 1
            data: dict[str, Any] = {"holder": cmd.client if cmd.op == "control_take" else None,
                                    "deadman_s": self.settings.deadman_s}
            if token is not None:
                data["token"] = token      # only in the reply to the taker's own query
            return Reply.ack(data, reason)
        code = schemas.HELD if cmd.op == "control_take" else schemas.NOT_HOLDER
        self._refused(code, reason, cmd.client, cmd.seq)
        return Reply.refuse(reason, code)

    def _refused(self, code: str, reason: str, client: str | None, seq: int | None) -> None:
        self.counters["refused"] += 1
        self.refusals[code] += 1
        n = self.counters["refused"]
        if n <= 20 or n % 100 == 0:  # a flood of garbage must not flood the log
            log.warning("teleop refusal #%d from %s seq %s: %s: %s", n, client, seq, code, reason)

    def _reply(self, query: zenoh.Query, reply: Reply, client: str | None,
               seq: int | None, reply_key: str | None = None) -> None:
        try:
            query.reply(reply_key or self._cmd_key, reply.to_json(client, seq))
        except zenoh.ZError as exc:  # the querier may have gone away
            log.debug("reply failed: %s", exc)
        finally:
            query.drop()

    def _handle_heartbeat(self, payload: bytes, t_ns: int) -> None:
        try:
            client, _seq, token = schemas.decode_heartbeat_token(payload)
        except Refusal as r:
            self.counters["bad_heartbeats"] += 1
            self.refusals["heartbeat_" + r.code] += 1
            return
        if client == self.deadman.client and not self.arbiter.is_holder(client, t_ns, token):
            # the holder's name without its session token: keeps nothing alive
            self.counters["bad_heartbeats"] += 1
            self.refusals["heartbeat_" + schemas.NOT_HOLDER] += 1
            return
        self.counters["heartbeats"] += 1
        if self.deadman.beat(client, t_ns) is DeadmanState.ARMED:
            self.publish_event({"event": "deadman_rearmed", "client": client})

    def _handle_vanished(self, client: str) -> None:
        if self.deadman.vanished(client) is DeadmanState.PROTECTIVE:
            self._protective(f"liveliness token of {client} vanished")

    def _schedule_poll(self) -> None:
        if not self._closed:
            period_s = min(0.02, self.settings.deadman_s / 10)
            self._poll_handle = self.loop.call_later(period_s, self._poll)

    def _poll(self) -> None:
        with self.lock:
            self._poll_locked()
        self._schedule_poll()

    def _poll_locked(self) -> None:
        t_ns = self._now_ns()
        if self.deadman.client is not None and self.arbiter.holder(t_ns) is None \
                and self.deadman.state is DeadmanState.ARMED:
            # The holder's lease expired: nobody holds control, nothing left to watch.
            self.publish_event({"event": "control_expired", "client": self.deadman.client})
            self.deadman.disarm()
        state = self.deadman.poll(t_ns)
        if state is DeadmanState.PROTECTIVE:
            self._protective(f"no heartbeat from {self.deadman.client} for "
                             f"{self.settings.deadman_s:g} s")
        elif state is DeadmanState.STOPPED:
            client = self.arbiter.revoke()
            self.counters["controlled_stops"] += 1
            reason = f"no heartbeat from {client} for {self.settings.deadman_stop_s:g} s"
            log.warning("deadman: controlled stop: %s", reason)
            self.publish_event({"event": "deadman_controlled_stop", "client": client,
                                "reason": reason})
            self._call_action(self._on_controlled, reason)
            self.deadman.disarm()

    def _protective(self, reason: str) -> None:
        self.counters["protective_stops"] += 1
        log.warning("deadman: protective stop: %s", reason)
        self.publish_event({"event": "deadman_protective_stop", "client": self.deadman.client,
                            "reason": reason})
        self._call_action(self._on_protective, reason)

    def _call_action(self, action: StopAction | None, reason: str) -> None:
        if action is None:
            return
        try:
            action(reason)
        except Exception:
            log.exception("deadman action raised")

    def _handle_provider(self, query: zenoh.Query, leaf: str) -> None:
        try:
            provider = self._providers[leaf]
            data = provider() if provider is not None else {}
            if leaf == names.KEY_STATUS:
                data = {**data, "teleop": self.stats()}
            query.reply(names.key(self.robot, leaf), json.dumps(data, default=str).encode())
        except Exception as exc:
            log.exception("%s provider failed", leaf)
            query.reply_err(json.dumps({"error": str(exc)}).encode())
        finally:
            query.drop()

    # ---- public API (call on the loop's thread) ---------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters, refusals by code, holder and deadman state (JSON-safe)."""
        holder = self.arbiter.holder(self._now_ns())
        return {"counters": dict(self.counters), "refusals": dict(self.refusals),
                "holder": holder.client if holder else None,
                "deadman": self.deadman.state.value}

    def publish_telemetry(self, message: dict[str, Any], *, force: bool = False) -> bool:
        """Publish telemetry, decimated to ``telemetry_hz``; never blocks. True if sent."""
        if self._closed:
            return False
        t_ns = self._now_ns()
        last = self._last_telemetry_ns
        if not force and last is not None and t_ns - last < self._telemetry_period_ns:
            return False
        self._last_telemetry_ns = t_ns
        holder = self.arbiter.holder(t_ns)
        msg = {"v": schemas.SCHEMA_VERSION, **message,
               "teleop": {"holder": holder.client if holder else None,
                          "deadman": self.deadman.state.value,
                          "acked": self.counters["acked"], "refused": self.counters["refused"]}}
        self._pub_telemetry.put(json.dumps(msg, separators=(",", ":"), default=str).encode())
        self.counters["telemetry"] += 1
        if self._recorder is not None:
            stamp = int(msg.get("t_ns", 0)) or self._stamp_ns()
            self._recorder.record(names.TOPIC_TELEMETRY, stamp, {"t_ns": stamp, **msg})
        return True

    def publish_event(self, message: dict[str, Any]) -> None:
        """Publish one event (phase change, fault, deadman); never blocks."""
        if self._closed:
            return
        msg = {"v": schemas.SCHEMA_VERSION, "t_ns": self._stamp_ns(), **message}
        self._pub_events.put(json.dumps(msg, separators=(",", ":"), default=str).encode())

    def close(self) -> None:
        """Undeclare everything (and close the session if this server opened it)."""
        if self._closed:
            return
        self._closed = True
        if self._poll_handle is not None:
            self._poll_handle.cancel()
        for d in (*self._decls, self._token, self._pub_telemetry, self._pub_events):
            try:
                d.undeclare()
            except zenoh.ZError as exc:  # already gone with the session
                log.debug("undeclare: %s", exc)
        if self._owns_session:
            self.session.close()
        # Zenoh may drop a declared callback (a bound method of this server) later, from its
        # own threads: until then this server stays alive. Let it hold nothing of the daemon
        # then (closed, no handler runs): left alive at interpreter exit, the controller's
        # Ruckig objects were reported by nanobind as leaked instances on stderr.
        self._on_command = self._on_protective = self._on_controlled = _closed_handler
        self._providers = dict.fromkeys(self._providers, _closed_handler)
        self._recorder = None
