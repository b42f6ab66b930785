"""The operator's side of teleop: send commands, keep the deadman alive, read telemetry.

``TeleopClient`` is synchronous (threads, no event loop) so a terminal client or a script can
use it directly. It declares a liveliness token ``tiltd/<robot>/clients/<id>``, sends a
heartbeat every ``heartbeat_s`` from a Python thread (a frozen or stuck Python stops the
heartbeats, which is what the daemon's deadman watches), numbers its commands, and reads
telemetry through a ``RingChannel`` so a slow reader only ever sees the newest samples.
"""

from __future__ import annotations

import json
import os
import secrets
import threading
import time
from typing import Any, Self

import zenoh

from tiltd import names
from tiltd.errors import TeleopError
from tiltd.teleop import schemas
from tiltd.teleop.link import open_session
from tiltd.teleop.schemas import Reply


def default_client_id(prefix: str = "op") -> str:
    """A client id unique to this process: ``<prefix>-<pid>-<random>``."""
    return f"{prefix}-{os.getpid()}-{secrets.token_hex(3)}"


class TeleopClient:
    """Talk to one robot's daemon. Use as a context manager or call ``close``."""

    def __init__(self, session: zenoh.Session | zenoh.Config, robot: str = names.DEFAULT_ROBOT,
                 *, client_id: str | None = None, heartbeat_s: float = 0.1,
                 timeout_s: float = 2.0, telemetry_ring: int = 8) -> None:
        self._owns_session = isinstance(session, zenoh.Config)
        self.session = open_session(session) if isinstance(session, zenoh.Config) else session
        self.robot = robot
        self.client_id = client_id or default_client_id()
        self.timeout_s = timeout_s
        self.seq = 0
        self.token: str | None = None      # the session token from control_take
        self.sent = 0
        self.acked = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._hb_seq = 0
        self._heartbeat_s = heartbeat_s
        self._token = self.session.liveliness().declare_token(
            names.key(robot, names.KEY_CLIENT_ALIVE) + "/" + self.client_id)
        self._hb_pub = self.session.declare_publisher(
            names.key(robot, names.KEY_HEARTBEAT), congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME, express=True)
        self._telemetry = self.session.declare_subscriber(
            names.key(robot, names.KEY_TELEMETRY), zenoh.handlers.RingChannel(telemetry_ring))
        self._events = self.session.declare_subscriber(
            names.key(robot, names.KEY_EVENTS), zenoh.handlers.RingChannel(64))
        self._hb_thread: threading.Thread | None = None
        if heartbeat_s > 0:
            self._hb_thread = threading.Thread(target=self._heartbeats, name="tiltd-heartbeat",
                                               daemon=True)
            self._hb_thread.start()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _heartbeats(self) -> None:
        while not self._stop.wait(self._heartbeat_s):
            self.heartbeat()

    def heartbeat(self) -> None:
        """Send one heartbeat now (the background thread does this every ``heartbeat_s``)."""
        self._hb_seq += 1
        try:
            self._hb_pub.put(schemas.encode_heartbeat(self.client_id, self._hb_seq, self.token))
        except zenoh.ZError:  # session closing: nothing to beat for
            return

    def send_raw(self, payload: bytes) -> Reply:
        """Send a payload as is (tests, fuzzing). Raises ``TeleopError`` without a reply."""
        return self._query(names.KEY_CMD, payload)

    def _query(self, leaf: str, payload: bytes) -> Reply:
        replies = self.session.get(names.key(self.robot, leaf), payload=payload,
                                   timeout=self.timeout_s)
        for r in replies:
            if r.ok is not None:
                return Reply.from_json(r.ok.payload.to_bytes())
            raise TeleopError(f"daemon error reply: {r.err.payload.to_string() if r.err else '?'}")
        raise TeleopError(f"no reply from tiltd/{self.robot} within {self.timeout_s:g} s "
                          "(daemon down, or access control denies this client)")

    def send(self, op: str, **fields: Any) -> Reply:
        """Send one command with the next sequence number and wait for its reply."""
        with self._lock:
            self.seq += 1
            if self.token is not None and "token" not in fields:
                fields["token"] = self.token
            payload = schemas.encode_command(self.client_id, self.seq, op, **fields)
            self.sent += 1
            reply = self.send_raw(payload)
            if reply.ok:
                self.acked += 1
            return reply

    # Convenience wrappers, one per op.
    def take(self) -> Reply:
        """Take control; beat at least five times per the daemon's deadman time from now on."""
        reply = self.send("control_take")
        token = reply.data.get("token")
        if reply.ok and isinstance(token, str):
            self.token = token                 # the session token: every command carries it
        deadman_s = reply.data.get("deadman_s")
        if reply.ok and isinstance(deadman_s, (int, float)) and deadman_s > 0 \
                and self._heartbeat_s > 0:
            self._heartbeat_s = min(self._heartbeat_s, float(deadman_s) / 5.0)
        return reply

    def release_control(self) -> Reply:
        reply = self.send("control_release")
        if reply.ok:
            self.token = None
        return reply

    def jog(self, axis: str, direction: int, steps: int | None = None) -> Reply:
        return self.send("jog", axis=axis, dir=direction, steps=steps)

    def mode(self, mode: str | None = None) -> Reply:
        return self.send("mode", mode=mode)

    def phase(self, phase: str) -> Reply:
        return self.send("phase", phase=phase)

    def pick_start(self, obj: str | None = None) -> Reply:
        return self.send("pick_start", object=obj)

    def abort(self) -> Reply:
        return self.send("abort")

    def estop(self, reason: str | None = None) -> Reply:
        """Emergency stop on the ``estop`` key: open to watchers too, never rate-limited,
        holder or not. (``send("estop")`` on ``cmd`` works for operators as well.)"""
        with self._lock:                 # held only to number it: never wait behind a command
            self.seq += 1
            self.sent += 1
            payload = schemas.encode_estop(self.client_id, self.seq, reason)
        reply = self._query(names.KEY_ESTOP, payload)
        if reply.ok:
            self.acked += 1
        return reply

    def release(self) -> Reply:
        return self.send("release")

    def query(self, leaf: str) -> dict[str, Any]:
        """Read a queryable (``status``, ``config`` or ``plan``) as a dict."""
        for r in self.session.get(names.key(self.robot, leaf), timeout=self.timeout_s):
            if r.ok is not None:
                return dict(json.loads(r.ok.payload.to_bytes()))
            raise TeleopError(f"{leaf}: {r.err.payload.to_string() if r.err else '?'}")
        raise TeleopError(f"no reply to {leaf} from tiltd/{self.robot}")

    def wait_for_daemon(self, timeout_s: float = 5.0) -> bool:
        """Wait until the daemon's liveliness token is visible (its queryables are then known)."""
        deadline = time.monotonic() + timeout_s
        key = names.key(self.robot, names.KEY_ALIVE)
        while True:
            left = deadline - time.monotonic()
            for r in self.session.liveliness().get(key, timeout=max(0.05, min(0.5, left))):
                if r.ok is not None:
                    return True
            if left <= 0:
                return False
            time.sleep(0.02)

    def latest_telemetry(self) -> dict[str, Any] | None:
        """The newest telemetry sample received since the last call, or None."""
        latest = None
        while (sample := self._telemetry.try_recv()) is not None:
            latest = sample
        return json.loads(latest.payload.to_bytes()) if latest is not None else None

    def events(self) -> list[dict[str, Any]]:
        """Events received since the last call (the ring keeps the newest 64)."""
        out = []
        while (sample := self._events.try_recv()) is not None:
            out.append(json.loads(sample.payload.to_bytes()))
        return out

    def close(self) -> None:
        self._stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=1.0)
        for d in (self._telemetry, self._events, self._hb_pub, self._token):
            try:
                d.undeclare()
            except zenoh.ZError:  # already gone with the session
                continue
        if self._owns_session:
            self.session.close()
