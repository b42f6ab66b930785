"""The tick journal: every tick, written by a recorder process that outlives the core.

With ``[record] journal = true`` (wall clock), the core copies each tick into a
shared-memory ring (:class:`tiltd.runtime.shm.SpscRing`, one fixed-layout ``struct`` per tick:
tick, deadline, wake, loop mode, phase, and per motor the reply's position, velocity and
torque and the command sent), about 3 us on the tick. A journal process
(:func:`journal_main`) drains the ring into an MCAP file ``<record.dir>/journal-<stamp>.mcap``
(topic ``/tiltd/journal``, JSON), chunked small. When the core dies (SIGKILL, systemd's
watchdog) the journal process sees its hang-up line close, drains what the ring still holds,
which is every tick up to the kill, and closes the file cleanly (summary and all). A
journal process that dies is restarted by the core's side task, on a new file; ticks the
full ring refused meanwhile are counted (``drops``) and each restart is logged with the gap.

This is beside the full log (``tiltd.record.service``), not instead of it: the full log's
writer still runs in the core's process and loses its unwritten tail on a crash.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import struct
import time
from pathlib import Path
from typing import Any

from tiltd.runtime.shm import SpscRing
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

TOPIC = "/tiltd/journal"
MAX_MOTORS = 4
SLOTS = 8192                  # 8 s of ticks at 1 kHz: a restart fits in the ring
CHUNK_BYTES = 16 * 1024
POLL_S = 0.0005
WATCH_S = 0.1
TICK = struct.Struct("<qqqB16s16s" + "q8d" * MAX_MOTORS)

_SCHEMA = {
    "type": "object",
    "properties": {
        "tick": {"type": "integer"}, "deadline_ns": {"type": "integer"},
        "wake_ns": {"type": "integer"}, "mode": {"type": "string"},
        "phase": {"type": "string"}, "motors": {"type": "object"},
    },
}
_MOTOR_FIELDS = ("q_rad", "dq_rad_s", "tau_nm", "p_rad", "v_rad_s", "kp", "kd", "t_ff_nm")


def _b(text: Any, n: int) -> bytes:
    return str(text).encode("utf-8", "replace")[:n]


class JournalSink:
    """The core's end: the ring, the tick sink, the journal process and its restarts."""

    def __init__(self, daemon: Any) -> None:
        self.daemon = daemon
        self.dir = Path(daemon.cfg.record.dir)
        self.ring = SpscRing.create(SLOTS, TICK.size)
        self.process: ServiceProcess | None = None
        self.files: list[Path] = []
        self.restarts = 0
        self._nan_motor = (0, *([math.nan] * 8))

    def on_tick(self, record: Any) -> None:
        """Tick sink: one ``struct`` pack into the ring (a full ring counts a drop)."""
        flat: list[Any] = []
        n = 0
        sent = record.sent
        for m_id, m in record.motors.items():
            if n == MAX_MOTORS:
                break
            c = sent.get(m_id)
            if c is None:
                flat += (m_id, m.q_rad, m.dq_rad_s, m.tau_nm, *([math.nan] * 5))
            else:
                flat += (m_id, m.q_rad, m.dq_rad_s, m.tau_nm, c.p_rad, c.v_rad_s, c.kp, c.kd,
                         c.t_ff_nm)
            n += 1
        for _ in range(n, MAX_MOTORS):
            flat += self._nan_motor
        self.ring.push_struct(TICK, record.tick, record.deadline_ns, record.wake_ns, n,
                              _b(record.mode, 16),
                              _b(getattr(record.outputs, "phase", "") or "", 16), *flat)

    def _start(self) -> ServiceProcess:
        self.dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        path = self.dir / f"journal-{stamp}-{os.getpid()}-{len(self.files)}.mcap"
        proc = start_service("journal", "tiltd.runtime.journal:journal_main",
                             (self.ring.name, str(path), logging.getLogger().level))
        self.files.append(path)
        return proc

    async def supervise(self, daemon: Any) -> None:
        """Side task: start the journal process; restart it when it dies."""
        while True:
            if self.process is None or not self.process.alive():
                if self.process is not None:
                    self.restarts += 1
                    log.error("journal process %d died (exit code %s): restarting; %d ticks "
                              "refused by the full ring so far", self.process.pid,
                              self.process.returncode, self.ring.drops)
                try:
                    self.process = await asyncio.to_thread(self._start)
                except ServiceError as exc:
                    log.error("journal unavailable: %s", exc)
                    self.process = None
                    await asyncio.sleep(1.0)
                    continue
            await asyncio.sleep(WATCH_S)

    def close(self) -> None:
        """Closer: the journal process drains the ring and closes its file, then we unlink."""
        if self.process is not None:
            self.process.stop(grace_s=5.0)
            self.process = None
        if self.ring.drops:
            log.warning("journal: %d ticks refused by the full ring", self.ring.drops)
        self.ring.close()


def attach(daemon: Any) -> None:
    """Journal every tick from a recorder process (wall clock runs). The process is started
    here, before the loop ticks, so that the journal holds the run from its first tick."""
    sink = JournalSink(daemon)
    try:
        sink.process = sink._start()
    except ServiceError as exc:
        log.error("journal unavailable: %s", exc)
        sink.ring.close()
        return
    daemon.journal = sink
    daemon.extras.sinks.append(sink.on_tick)
    daemon.extras.tasks.append(sink.supervise)
    daemon.extras.closers.append(sink.close)


# ---------------------------------------------------------------------- the journal process

def _message(v: tuple[Any, ...]) -> dict[str, Any]:
    tick, deadline, wake, n, mode, phase = v[:6]
    motors = {}
    for i in range(n):
        rec = v[6 + 9 * i:15 + 9 * i]
        motors[str(rec[0])] = {k: (None if math.isnan(x) else x)
                               for k, x in zip(_MOTOR_FIELDS, rec[1:], strict=True)}
    return {"tick": tick, "deadline_ns": deadline, "wake_ns": wake,
            "mode": mode.rstrip(b"\0").decode(), "phase": phase.rstrip(b"\0").decode(),
            "motors": motors}


def journal_main(fd: int) -> None:
    """The journal process: drain the ring into MCAP until the core hangs up, then drain
    what is left and close the file."""
    from mcap.writer import CompressionType, Writer

    conn, (ring_name, path, level) = child_handshake(fd)
    logging.basicConfig(level=level or logging.WARNING,
                        format="%(asctime)s %(levelname)s journal: %(message)s")
    try:
        ring = SpscRing.attach(ring_name)
        fh = open(path, "wb")  # noqa: SIM115 - closed below, after the drain
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which decides
        child_failed(conn, f"{type(exc).__name__}: {exc}")
        return
    writer = Writer(fh, chunk_size=CHUNK_BYTES, compression=CompressionType.NONE)
    writer.start(profile="tiltd", library="tiltd journal")
    schema = writer.register_schema("tiltd.Journal", "jsonschema",
                                    json.dumps(_SCHEMA).encode())
    channel = writer.register_channel(TOPIC, "json", schema)
    child_ready(conn, {"path": path})
    written = 0
    next_watch = 0.0

    def drain() -> int:
        n = 0
        while True:
            v = ring.pop_struct(TICK)
            if v is None:
                return n
            t, tick = int(v[1]), int(v[0])  # type: ignore[call-overload]
            writer.add_message(channel, log_time=t, publish_time=t,
                               data=json.dumps(_message(v), separators=(",", ":")).encode(),
                               sequence=tick & 0xFFFFFFFF)
            n += 1

    try:
        while True:
            written += drain()
            now = time.monotonic()
            if now >= next_watch:
                if hang_up_seen(conn):
                    break
                next_watch = now + 0.01
            time.sleep(POLL_S)
        written += drain()                 # everything the core wrote before it went
    finally:
        writer.finish()
        fh.close()
        ring.close()
    log.info("journal: %d ticks to %s", written, path)
