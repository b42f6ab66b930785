"""Teleop plugged into ``tiltd run``: ``attach(daemon)`` (see ``tiltd.runtime.daemon``).

When ``[zenoh] enabled``, adds to ``daemon.extras``: a task that opens the zenoh session from
``[zenoh]`` and serves ``TeleopServer`` under ``tiltd/<robot.name>/`` with the ``[teleop]``
settings, a tick sink publishing telemetry at ``telemetry_hz``, a loop-event sink publishing
events, and a closer. Teleop commands reach the controller as the typed commands its step reads
(``controller_command``); the reply waits for the tick that consumed the command and is a
refusal when the controller emitted a ``refused`` event on it; while an e-stop waits for its
tick, other commands are refused (the loop keeps only the latest command). The e-stop (``cmd``
or the ``estop`` key) is acked at once;
when the controller does not enter its ``estop`` phase on it (the plain hold controller),
the loop's controlled stop ends the run instead.
On the simulator a session that cannot open (the port is taken) is logged and the run goes on
without teleop; on hardware (``[sim] enabled = false``) it fails the run.
The deadman's protective stop is the loop's hold (``ControlLoop.protective_stop``), its
controlled stop the loop's ramp to zero (``request_stop``); a deadman hold is cleared by the
holder's next motion command once its heartbeats are back.
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

from tiltd.teleop.commands import controller_command, plain
from tiltd.teleop.link import LinkError, config_from_section, open_session
from tiltd.teleop.schemas import Command, Reply
from tiltd.teleop.server import TeleopServer

log = logging.getLogger(__name__)

CONSUME_TIMEOUT_S = 0.5   # a command not consumed by a tick within this is refused
BUS_EVERY = 50            # telemetry messages between two reads of the bus counters


# operator commands that would move the robot and that a protective stop does not execute
REFUSED_IN_PROTECTIVE_STOP = ("jog", "mode", "pick_start")


class DaemonTeleop:
    """The adapter between one ``Daemon`` and its ``TeleopServer``."""

    def __init__(self, daemon: Any) -> None:
        self.daemon = daemon
        self.settings = daemon.cfg.teleop
        rate_hz = float(daemon.cfg.control.rate_hz)
        self.every_ticks = max(1, round(rate_hz / self.settings.telemetry_hz)) \
            if self.settings.telemetry_hz > 0 else 0
        self.server: TeleopServer | None = None
        self._session: Any = None
        self._pending: tuple[str, asyncio.Future[Reply]] | None = None
        self._deadman_hold = False
        self._estop_from: str | None = None
        self._bus: dict[str, Any] | None = None
        self._telemetry_sent = 0

    # ---- daemon hooks ------------------------------------------------------------------
    async def serve(self, daemon: Any) -> None:
        """Side task: open the session, serve until cancelled."""
        cfg = daemon.cfg
        try:
            self._session = await asyncio.to_thread(open_session,
                                                    config_from_section(cfg.zenoh))
        except LinkError as exc:
            if not cfg.sim.enabled:
                raise                        # on hardware an operator must reach the robot
            log.error("teleop unavailable for this simulated run: %s", exc)
            return
        self.server = TeleopServer(
            self._session, cfg.robot.name, asyncio.get_running_loop(), self.on_command,
            settings=self.settings, on_protective_stop=self._protective,
            on_controlled_stop=self._controlled, status=self._status, config=self._config,
            plan=self._plan, recorder=getattr(daemon, "recorder", None),
            stamp_ns=daemon.clock.now_ns)
        log.info("teleop serving tiltd/%s/", cfg.robot.name)
        try:
            await asyncio.Event().wait()
        finally:
            self.close()

    def on_tick(self, record: Any) -> None:
        """Tick sink: resolve a consumed command; telemetry every N ticks (published just
        after the tick)."""
        if self._estop_from is not None and str(getattr(record.inputs, "command", None)) == "estop":
            who, self._estop_from = self._estop_from, None
            if getattr(record.outputs, "phase", None) != "estop" and self.daemon.loop is not None:
                # A controller without an e-stop of its own: stop the run (ramp to zero).
                self.daemon.loop.request_stop(f"emergency stop from {who}")
        if self._pending is not None and getattr(record.inputs, "command", None) is not None:
            text, fut = self._pending
            if str(record.inputs.command) == str(text):
                self._pending = None
                refused = [e for e in getattr(record.outputs, "events", ())
                           if getattr(e, "kind", "") == "refused"]
                if not fut.done():
                    fut.set_result(Reply.refuse(refused[0].reason) if refused else
                                   Reply.ack({"phase": getattr(record.outputs, "phase", None),
                                              "mode": getattr(record.outputs, "jog_mode",
                                                              None)}))
        server = self.server
        if server is None or not self.every_ticks or record.tick % self.every_ticks:
            return
        # built and published just after the tick, when the loop's task next waits (the
        # JSON and the zenoh put are not the tick's work); the record holds references only
        asyncio.get_running_loop().call_soon(self._publish, record, self._timing())

    def _publish(self, record: Any, timing: dict[str, Any]) -> None:
        server = self.server
        if server is None:
            return
        out = record.outputs
        if self._telemetry_sent % BUS_EVERY == 0:        # the bus counters, twice a second
            counters = getattr(getattr(self.daemon, "_motors", None), "counters", None)
            self._bus = counters() if callable(counters) else None
        self._telemetry_sent += 1
        server.publish_telemetry({
            "t_ns": record.deadline_ns, "tick": record.tick, "loop": record.mode,
            "phase": getattr(out, "phase", None), "mode": getattr(out, "jog_mode", None),
            "theta_rad": getattr(out, "theta_rad", None),
            "delta_m": getattr(out, "delta_m", None),
            "motors": {str(i): {"q_rad": m.q_rad, "dq_rad_s": m.dq_rad_s, "tau_nm": m.tau_nm}
                       for i, m in record.motors.items()},
            "lateness_us": record.lateness_ns / 1e3,
            "timing": timing,
            "bus": self._bus,
        }, force=True)

    def _timing(self) -> dict[str, Any]:
        stats = getattr(self.daemon.loop, "stats", None)
        return {k: getattr(stats, k, None) for k in ("ticks", "overruns", "skipped_ticks")}

    def on_loop_event(self, event: Any) -> None:
        if self.server is not None:
            self.server.publish_event({"event": "loop_" + event.kind, "detail": event.detail})

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
            self.server = None
        if self._session is not None:
            self._session.close()
            self._session = None

    # ---- TeleopServer callbacks (on the loop) -----------------------------------------
    def on_command(self, cmd: Command) -> Reply | asyncio.Future[Reply]:
        loop = self.daemon.loop
        if loop is None:
            return Reply.refuse("the daemon is starting")
        text = controller_command(cmd)
        if cmd.op == "estop":
            loop.submit_command(text)
            self._estop_from = cmd.client
            return Reply.ack({"estop": True})
        if loop.stop_requested:
            return Reply.refuse("the daemon is stopping")
        if self._estop_from is not None:
            # the loop keeps one pending command (the latest): never overwrite an e-stop
            return Reply.refuse(f"an emergency stop from {self._estop_from} is pending")
        if self._deadman_hold and loop.protective and self.server is not None \
                and self.server.deadman.state.value == "armed":
            loop.clear_protective_stop()
            self._deadman_hold = False
        if loop.protective and cmd.op in REFUSED_IN_PROTECTIVE_STOP:
            # the loop holds the motors and does not run the controller's commands: say so
            why = next((e.detail for e in reversed(loop.events)
                        if e.kind == "protective_stop"), "latched")
            return Reply.refuse(f"{cmd.op} refused: a protective stop holds the motors ({why});"
                                " nothing moves until it is cleared")
        if self._pending is not None and not self._pending[1].done():
            self._pending[1].set_result(Reply.refuse(f"superseded by {text}"))
        fut: asyncio.Future[Reply] = asyncio.get_running_loop().create_future()
        self._pending = (text, fut)
        loop.submit_command(text)
        return asyncio.ensure_future(self._wait(fut, text))

    async def _wait(self, fut: asyncio.Future[Reply], text: str) -> Reply:
        try:
            return await asyncio.wait_for(asyncio.shield(fut), CONSUME_TIMEOUT_S)
        except TimeoutError:
            if self._pending is not None and self._pending[1] is fut:
                self._pending = None
            return Reply.refuse(f"{text} was not consumed by the loop within "
                                f"{CONSUME_TIMEOUT_S:g} s")

    def _protective(self, reason: str) -> None:
        if self.daemon.loop is not None:
            self._deadman_hold = True
            self.daemon.loop.protective_stop(f"teleop deadman: {reason}")

    def _controlled(self, reason: str) -> None:
        if self.daemon.loop is not None:
            self.daemon.loop.request_stop(f"teleop deadman: {reason}")

    def _status(self) -> dict[str, Any]:
        d = self.daemon
        counters = getattr(getattr(d, "_motors", None), "counters", None)
        return {"status": d.status_text(), "phase": getattr(d.loop, "phase", None),
                "protective": bool(getattr(d.loop, "protective", False)),
                "bus": counters() if callable(counters) else None}

    def _config(self) -> dict[str, Any]:
        try:
            from tiltd.config import to_json
            return dict(json.loads(to_json(self.daemon.cfg)))
        except (TypeError, ValueError, ImportError):  # a config to_json cannot handle
            return {"config": plain(self.daemon.cfg)}

    def _plan(self) -> dict[str, Any]:
        plan = getattr(self.daemon.controller, "plan", None)
        if plan is None:
            return {"plan": None}
        to_dict = getattr(plan, "to_dict", None)
        return {"plan": to_dict() if callable(to_dict) else plain(plan)}


def attach(daemon: Any) -> None:
    """Serve teleop for this run when ``[zenoh] enabled``: from a service process with
    ``[teleop] service = "process"`` on the wall clock (:mod:`tiltd.teleop.process`), else on
    the daemon's loop."""
    cfg = daemon.cfg
    if not cfg.zenoh.enabled:
        return
    if getattr(cfg.teleop, "service", "inline") == "process" and not cfg.sim.lockstep:
        from tiltd.teleop import process

        process.attach(daemon)
        return
    adapter = DaemonTeleop(daemon)
    daemon.teleop = adapter
    daemon.extras.tasks.append(adapter.serve)
    daemon.extras.sinks.append(adapter.on_tick)
    daemon.extras.event_sinks.append(adapter.on_loop_event)
    daemon.extras.closers.append(adapter.close)
