"""The simulator in its own process: start it, and read its ground truth through shared memory.

:func:`start_sim_process` starts a child (a fresh interpreter, no fork of the daemon's
threads) that runs :func:`tiltd_sim.serve.serve_process`: the emulated firmware and its load,
paced to the wall clock. The frames cross on ``transport``: ``"shm"`` (the default), two
shared-memory rings with an eventfd each (:class:`tiltd_sim.shmcan.ShmCanLink`; the daemon's
bus is :meth:`RemoteSim.daemon_bus`), or ``"socketcand"``, a socketcand server
(:class:`tiltd_sim.socketcand.SocketcandServerBus`) on loopback that the daemon connects to
with python-can's ``socketcand`` client, as it would to a CAN gateway. The parent waits, with a
timeout, until the child is ready (and, for socketcand, gets its port).

Ground truth crosses the boundary in a :class:`SnapshotBuffer`: one
``multiprocessing.shared_memory`` block of float64, written by the child after every physics
step under a sequence lock (odd count = being written), read by the parent in a few
microseconds, with no thread and no pickling per tick. What a snapshot holds is fixed at
start-up by a :class:`TruthLayout` the child derives from its load's first ``truth()`` (so new
truth keys need no change here), plus ``object_pose()`` and each motor's motor-mode flag.
:class:`RemoteSim` is the parent's stand-in for ``EmulatedMotors``: ``.load.truth()``,
``.load.object_pose()``, ``.load.obj`` and ``.motors[m].motor_mode``, what the demo, the
recorder and ``Deployment.sim_motor_mode`` read. Truth is for tests and logs, never the
controller.

Lifetime: the child dies with the parent. It ignores SIGINT/SIGTERM (the daemon's controlled
stop still needs it to answer the exit frames) and ends when the daemon closes the link (its
"bye" frame, or the socketcand connection's end) or when its end of the start-up socket pair
reports a hang-up (the parent closed it, or died: the
kernel closes a dead process's descriptors). :meth:`RemoteSim.stop` closes it, waits, then
kills if it must. The snapshot stays readable after the stop (a private copy).
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing.connection
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import can
import numpy as np

from tiltd.errors import BusError
from tiltd.motor.profiles import FirmwareProfile

log = logging.getLogger(__name__)

SHM_BYTES = 8192                 # 1022 float64 values after the 2-value header
_HEADER = 2                      # [sequence count, snapshots written]


class SimProcessError(BusError):
    """The simulator process did not start, or died."""


@dataclass(frozen=True, slots=True)
class TruthLayout:
    """Where each truth key lives in a snapshot: ``(key, kind, offset, length)`` with kind
    ``"f"`` (float), ``"b"`` (bool) or ``"l"`` (list of floats); then the object pose (3) and
    the motor-mode flags, one per motor id."""

    fields: tuple[tuple[str, str, int, int], ...]
    pose_offset: int                 # -1: the load has no object_pose()
    motor_ids: tuple[int, ...]
    mode_offset: int
    size: int

    @classmethod
    def of(cls, truth: Mapping[str, Any] | None, has_pose: bool,
           motor_ids: Sequence[int]) -> TruthLayout:
        fields = []
        off = 0
        for key, value in (truth or {}).items():
            if isinstance(value, (bool, np.bool_)):
                kind, n = "b", 1
            elif isinstance(value, (int, float, np.integer, np.floating)):
                kind, n = "f", 1
            elif isinstance(value, (list, tuple, np.ndarray)) and all(
                    isinstance(v, (int, float, np.integer, np.floating)) for v in value):
                kind, n = "l", len(value)
            else:
                log.warning("sim process: truth key %r (%s) is not a number or a list of "
                            "numbers: not shared", key, type(value).__name__)
                continue
            fields.append((str(key), kind, off, n))
            off += n
        pose = off if has_pose else -1
        off += 3 if has_pose else 0
        return cls(tuple(fields), pose, tuple(motor_ids), off, off + len(motor_ids))

    def to_dict(self) -> dict[str, Any]:
        return {"fields": [list(f) for f in self.fields], "pose_offset": self.pose_offset,
                "motor_ids": list(self.motor_ids), "mode_offset": self.mode_offset,
                "size": self.size}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TruthLayout:
        return cls(tuple((str(k), str(t), int(o), int(n)) for k, t, o, n in d["fields"]),
                   int(d["pose_offset"]), tuple(int(m) for m in d["motor_ids"]),
                   int(d["mode_offset"]), int(d["size"]))

    def fill(self, out: np.ndarray, truth: Mapping[str, Any] | None,
             pose: Sequence[float] | None, modes: Mapping[int, bool]) -> None:
        """Write one snapshot's values into ``out`` (length ``size``)."""
        if truth is not None:
            for key, kind, off, n in self.fields:
                v = truth.get(key, math.nan)
                if kind == "l":
                    out[off:off + n] = v
                else:
                    out[off] = v
        if pose is not None and self.pose_offset >= 0:
            out[self.pose_offset:self.pose_offset + 3] = pose
        for i, m in enumerate(self.motor_ids):
            out[self.mode_offset + i] = 1.0 if modes.get(m) else 0.0

    def truth(self, snap: np.ndarray) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, kind, off, n in self.fields:
            if kind == "f":
                out[key] = float(snap[off])
            elif kind == "b":
                out[key] = bool(snap[off] != 0.0)
            else:
                out[key] = snap[off:off + n].tolist()
        return out


class SnapshotBuffer:
    """A sequence-locked float64 snapshot in shared memory: one writer, any readers."""

    def __init__(self, shm: shared_memory.SharedMemory, size: int, owner: bool) -> None:
        if (_HEADER + size) * 8 > shm.size:
            raise SimProcessError(f"sim process: a snapshot of {size} values does not fit in "
                                  f"{shm.size} bytes of shared memory")
        self.shm = shm
        self.size = size
        self.owner = owner
        self._arr: np.ndarray | None = np.ndarray((_HEADER + size,), dtype=np.float64,
                                                  buffer=shm.buf)
        self._last = np.zeros(size)
        self._kept: np.ndarray | None = None    # the final copy, after close()
        self._written_kept = 0
        self.retries = 0

    @classmethod
    def create(cls, nbytes: int = SHM_BYTES) -> shared_memory.SharedMemory:
        shm = shared_memory.SharedMemory(create=True, size=nbytes)
        np.ndarray((nbytes // 8,), dtype=np.float64, buffer=shm.buf)[:] = 0.0
        return shm

    def write(self, values: np.ndarray) -> None:
        a = self._arr
        assert a is not None
        a[0] += 1.0                     # odd: being written
        a[_HEADER:_HEADER + self.size] = values
        a[1] += 1.0
        a[0] += 1.0                     # even: consistent

    @property
    def written(self) -> int:
        """How many snapshots the writer has completed (0: none yet)."""
        a = self._arr
        return int(a[1]) if a is not None else self._written_kept

    def read(self) -> np.ndarray:
        """The latest consistent snapshot (a copy); the previous one if the writer keeps
        being mid-write (it never holds the lock for more than a copy of ~100 floats)."""
        if self._kept is not None:
            return self._kept.copy()
        a = self._arr
        assert a is not None
        for _ in range(1000):
            s1 = a[0]
            if s1 % 2.0 == 0.0:
                snap = a[_HEADER:_HEADER + self.size].copy()
                if a[0] == s1:
                    self._last = snap
                    return snap.copy()
            self.retries += 1
        return self._last.copy()

    def close(self) -> None:
        """Keep the last snapshot privately, release the mapping (and unlink if owner)."""
        if self._arr is None:
            return
        self._kept = self.read()
        self._written_kept = int(self._arr[1])
        self._arr = None
        self.shm.close()
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


class RemoteLoad:
    """The parent's stand-in for the child's load (``motor_ids`` only)."""

    def __init__(self, motor_ids: Sequence[int]) -> None:
        self.motor_ids = tuple(motor_ids)


class RemotePlant(RemoteLoad):
    """The parent's stand-in for ``PalmPlant``: ground truth from the latest snapshot."""

    def __init__(self, motor_ids: Sequence[int], layout: TruthLayout, buf: SnapshotBuffer,
                 obj: Any) -> None:
        super().__init__(motor_ids)
        self._layout = layout
        self._buf = buf
        self.obj = obj                  # the object (catalogue profile), sent once at start

    def truth(self) -> dict[str, Any]:
        """Ground truth after the child's latest physics step (tests and logs only)."""
        return self._layout.truth(self._buf.read())

    def object_pose(self) -> tuple[float, float, float]:
        o = self._layout.pose_offset
        s = self._buf.read()
        return float(s[o]), float(s[o + 1]), float(s[o + 2])


class RemoteMotorState:
    """One emulated motor's firmware state as the child last wrote it (motor mode only)."""

    def __init__(self, motor_id: int, sim: RemoteSim) -> None:
        self.motor_id = motor_id
        self._sim = sim

    @property
    def motor_mode(self) -> bool:
        return self._sim.motor_modes()[self.motor_id]


class RemoteSim:
    """The child process's handle: its port, ground truth, motor modes, and ``stop()``."""

    def __init__(self, process: subprocess.Popen[bytes],
                 conn: multiprocessing.connection.Connection,
                 buf: SnapshotBuffer, layout: TruthLayout, port: int, obj: Any,
                 has_truth: bool, load_motor_ids: Sequence[int]) -> None:
        self.process = process
        self.port = port
        self._conn: multiprocessing.connection.Connection | None = conn
        self._buf = buf
        self._layout = layout
        self.load: RemoteLoad = (RemotePlant(load_motor_ids, layout, buf, obj) if has_truth
                                 else RemoteLoad(load_motor_ids))
        self.motors = {m: RemoteMotorState(m, self) for m in layout.motor_ids}
        self.link: Any = None           # tiltd_sim.shmcan.ShmCanLink with transport "shm"
        self.transport = "socketcand"

    def daemon_bus(self, channel: str = "tiltd-sim") -> can.BusABC:
        """The daemon's side of the shared-memory link (transport ``"shm"``)."""
        if self.link is None:
            raise SimProcessError("the simulator process serves socketcand: connect to "
                                  f"127.0.0.1:{self.port}")
        return self.link.daemon_bus(channel)

    @property
    def pid(self) -> int:
        return int(self.process.pid)

    def alive(self) -> bool:
        return self.process.poll() is None

    @property
    def snapshots(self) -> int:
        """How many snapshots the child has written (it writes one per physics step)."""
        return self._buf.written

    def motor_modes(self) -> dict[int, bool]:
        s = self._buf.read()
        o = self._layout.mode_offset
        return {m: bool(s[o + i] != 0.0) for i, m in enumerate(self._layout.motor_ids)}

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the child (hang-up, join; terminate, then kill if it lingers); keep the last
        snapshot readable. Safe to call twice."""
        if self._conn is not None:
            self._conn.close()          # the child's hang-up descriptor fires
            self._conn = None
        p = self.process
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("sim process %d did not end within %g s: killing it", p.pid, timeout_s)
            p.kill()            # it ignores SIGTERM on purpose (see the module docstring)
            p.wait(5.0)
        if p.returncode != 0:
            log.warning("sim process %d exited with code %s", p.pid, p.returncode)
        self._buf.close()
        if self.link is not None:
            self.link.close()
            self.link = None


def start_sim_process(profiles: Mapping[int, FirmwareProfile], load_factory: Callable[[], Any],
                      *, seed: int = 0, channel: str = "tiltd-sim", transport: str = "shm",
                      host: str = "127.0.0.1", port: int = 0, start_timeout_s: float = 60.0,
                      accept_timeout_s: float = 30.0, rt_priority: int = 0,
                      wire_bitrate: int = 0, faults: tuple[Any, int] | None = None
                      ) -> RemoteSim:
    """Start the simulator process and wait until it listens.

    The child is a fresh interpreter (``python -c``, not a fork of the daemon and its threads,
    and not ``multiprocessing`` spawn, which would re-import the caller's ``__main__``); its
    arguments go pickled over a socket pair that then stays open as its hang-up line.

    Args:
        profiles: firmware profile per motor id.
        load_factory: picklable callable that builds the load in the child (the MuJoCo
            plant is built there, not here).
        channel: the CAN channel's name.
        transport: ``"shm"`` (shared-memory rings) or ``"socketcand"`` (a server on
            ``host``:``port``, loopback; port 0 picks a free one).
        start_timeout_s: how long to wait for the child to listen.
        accept_timeout_s: how long the child then waits for the daemon to connect.
        rt_priority: > 0: the child runs SCHED_FIFO at this priority (as the daemon's loop
            does with ``realtime.sched_fifo``), so it answers before ordinary processes.
        wire_bitrate: > 0: replies after the frames' wire time at this bitrate plus the
            profiles' ``reply_latency_s`` (:mod:`tiltd_sim.wire`); 0: at once.
        faults: ``(config, start_ns)``: the config's fault schedule, run in the child.

    Raises:
        SimProcessError: the child failed, died or did not listen in time (the message says
            which, with the child's own error when it sent one).
    """
    if transport not in ("shm", "socketcand"):
        raise SimProcessError(f"simulator process: transport {transport!r}: expected shm or "
                              "socketcand")
    from tiltd_sim.shmcan import ShmCanLink

    shm = SnapshotBuffer.create()
    link = ShmCanLink() if transport == "shm" else None
    where: dict[str, Any] = ({"kind": "shm", **link.child_args()} if link is not None
                             else {"kind": "socketcand", "host": host, "port": port})
    ours, theirs = socket.socketpair()
    code = f"from tiltd_sim.serve import child_main; child_main({theirs.fileno()})"
    t0 = time.monotonic()
    try:
        proc = subprocess.Popen([sys.executable, "-c", code],
                                pass_fds=[theirs.fileno(), *(link.fds if link else ())],
                                stdin=subprocess.DEVNULL)
    except BaseException:
        ours.close()
        shm.close()
        shm.unlink()
        if link is not None:
            link.close()
        raise
    finally:
        theirs.close()                  # so the parent sees EOF if the child dies
    conn = multiprocessing.connection.Connection(ours.detach())
    buf: SnapshotBuffer | None = None

    def fail(why: str) -> SimProcessError:
        if proc.poll() is None:
            proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(2.0)
        conn.close()
        if buf is not None:
            buf.close()
        else:
            shm.close()
            shm.unlink()
        if link is not None:
            link.close()
        return SimProcessError(f"simulator process (sim.responder = \"process\"): {why}")

    try:
        conn.send((shm.name, dict(profiles), load_factory, seed, channel, where,
                   accept_timeout_s, rt_priority, wire_bitrate, faults))
        if not conn.poll(start_timeout_s):
            raise fail(f"not listening within {start_timeout_s:g} s")
        what, info = conn.recv()
    except (EOFError, OSError):
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(2.0)
        raise fail(f"died during start-up (exit code {proc.returncode})") from None
    if what != "ready":
        raise fail(f"start-up failed in the child: {info}")
    layout = TruthLayout.from_dict(info["layout"])
    buf = SnapshotBuffer(shm, layout.size, owner=True)
    log.info("sim process %d ready, %s (%.2f s to start)", proc.pid, info["transport"],
             time.monotonic() - t0)
    remote = RemoteSim(proc, conn, buf, layout, int(info["port"]), info.get("obj"),
                       bool(info["has_truth"]), tuple(info["load_motor_ids"]))
    remote.link = link
    remote.transport = transport
    return remote
