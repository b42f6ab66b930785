"""The simulator in its own process (``sim.responder = "process"``, the default on the wall
clock): the shared-memory CAN link and the socketcand server bus against python-can's client,
the wire-time model of the paced replies, the daemon on the wall clock against the child on
both transports, faults run in the child, ground truth through shared memory, the child's
life tied to the parent's, config errors, and the plant's vectorized contact forces. No timing
thresholds: late replies are allowed (generous limits)."""

from __future__ import annotations

import asyncio
import math
import subprocess
import sys
import textwrap
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import can
import mujoco
import numpy as np
import pytest
from can.interfaces.socketcand.socketcand import SocketCanDaemonBus

from tiltd.config import load_config
from tiltd.errors import ConfigError
from tiltd.motor.clock import WallClock
from tiltd.motor.codec import Frame
from tiltd.runtime.daemon import EXIT_OK, Daemon, Extras
from tiltd.runtime.scheduler import TickRecord
from tiltd.runtime.sdnotify import Notifier
from tiltd_sim.deploy import build_load, build_motors, motor_specs
from tiltd_sim.remote import SimProcessError, start_sim_process
from tiltd_sim.shmcan import LinkClosed, ShmCanBus, ShmCanLink
from tiltd_sim.socketcand import PeerGone, SocketcandServerBus

REPO = Path(__file__).resolve().parents[2]


def _serve_pair(channel: str = "tiltd-test") -> tuple[SocketcandServerBus, SocketCanDaemonBus]:
    server = SocketcandServerBus(channel=channel)
    failed: list[BaseException] = []

    def accept() -> None:
        try:
            server.accept(10.0)
        except BaseException as exc:  # noqa: BLE001 - re-raised below
            failed.append(exc)

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    client = can.Bus(interface="socketcand", channel=channel, host="127.0.0.1",
                     port=server.port, tcp_tune=True)
    t.join(10.0)
    assert not t.is_alive() and not failed, failed
    return server, client


def test_socketcand_server_round_trips_frames_with_python_cans_client() -> None:
    server, client = _serve_pair()
    try:
        out = [can.Message(arbitration_id=0x001, data=bytes([1, 2, 0xFF]), is_extended_id=False),
               can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
               can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(8)),
                           is_extended_id=True)]
        # client to server, and back: the server's frames to the client
        for tx, rx in ((client, server), (server, client)):
            for msg in out:
                tx.send(msg)
            got = [rx.recv(5.0) for _ in out]
            for sent, msg in zip(out, got):
                assert msg is not None
                assert (msg.arbitration_id, msg.is_extended_id, bytes(msg.data)) == (
                    sent.arbitration_id, sent.is_extended_id, bytes(sent.data))
        assert server.recv(0.05) is None and server.malformed == 0
        client.shutdown()
        with pytest.raises(PeerGone):
            server.recv(5.0)
    finally:
        server.shutdown()


_ECHO = textwrap.dedent("""
    import json, sys
    from tiltd_sim.shmcan import LinkClosed, ShmCanLink
    bus = ShmCanLink.attach(json.loads(sys.argv[1]))
    n = 0
    try:
        while True:
            msg = bus.recv(30.0)
            if msg is None:
                break
            bus.send(msg)
            n += 1
    except LinkClosed as exc:
        print("closed", n, exc, flush=True)
    bus.shutdown()
""")


def _frames() -> list[can.Message]:
    return [can.Message(arbitration_id=0x001, data=bytes([1, 2, 0xFF]), is_extended_id=False),
            can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(8)), is_extended_id=True)]


def _same(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id, a.is_extended_id, a.dlc, bytes(a.data)) == (
        b.arbitration_id, b.is_extended_id, b.dlc, bytes(b.data))


def test_shm_link_round_trips_frames_with_another_process_and_says_bye() -> None:
    import json

    link = ShmCanLink()
    child = subprocess.Popen([sys.executable, "-c", _ECHO, json.dumps(link.child_args())],
                             cwd=REPO, pass_fds=link.fds, stdout=subprocess.PIPE, text=True)
    bus = link.daemon_bus()
    try:
        out = _frames() * 50
        back = []
        for msg in out:
            sent_ns = time.monotonic_ns()
            bus.send(msg)
            got = bus.recv(10.0)
            assert got is not None
            back.append(got)
            # the echo's own send time travels with it: after ours, on the same clock
            assert sent_ns * 1e-9 <= got.timestamp <= time.monotonic_ns() * 1e-9
        assert all(_same(a, b) for a, b in zip(out, back))
        assert bus.recv(0) is None and bus.frames_out == bus.frames_in == len(out)
        bus.shutdown()                               # the bye frame ends the echo
        stdout, _ = child.communicate(timeout=30)
        assert child.returncode == 0
        assert stdout.startswith(f"closed {len(out)} ") and "closed the link" in stdout
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
        bus.shutdown()
        link.close()


def test_shm_link_eventfd_is_readable_exactly_while_frames_wait() -> None:
    import select

    link = ShmCanLink()
    ours = link.daemon_bus()
    theirs = ShmCanLink.attach(link.child_args())
    try:
        def readable() -> bool:
            return bool(select.select([ours.fileno()], [], [], 0)[0])

        assert not readable() and ours.recv(0) is None
        for msg in _frames():
            theirs.send(msg)
        assert readable()
        got = [ours.recv(0) for _ in range(3)]
        assert all(m is not None and _same(m, s) for m, s in zip(got, _frames()))
        assert readable()                  # the counter is cleared by the empty look ...
        assert ours.recv(0) is None
        assert not readable()              # ... after which the loop's reader stays quiet
    finally:
        theirs.shutdown()
        ours.shutdown()
        link.close()


def test_shm_link_hang_up_gives_the_waiting_frames_first() -> None:
    import socket as socket_mod

    link = ShmCanLink()
    ours = link.daemon_bus()
    parent_end, child_end = socket_mod.socketpair()
    theirs = ShmCanLink.attach(link.child_args(), hangup_fd=child_end.fileno())
    try:
        for msg in _frames()[:2]:
            ours.send(msg)
        assert theirs.recv(0.01) is not None          # no hang-up yet: an ordinary read
        parent_end.close()                            # the parent closed (or died)
        last = theirs.recv(5.0)
        assert last is not None and _same(last, _frames()[1])
        with pytest.raises(LinkClosed, match="hang-up"):
            theirs.recv(5.0)
        with pytest.raises(LinkClosed):               # and stays closed
            theirs.recv(0)
    finally:
        child_end.close()
        theirs.shutdown()
        ours.shutdown()
        link.close()


def test_shm_link_full_ring_refuses_the_frame() -> None:
    link = ShmCanLink(n_slots=4)
    ours = link.daemon_bus()
    try:
        for _ in range(4):
            ours.send(_frames()[0])
        with pytest.raises(can.CanOperationError, match="ring full"):
            ours.send(_frames()[0])
        assert ours.dropped == 1 and ours.frames_out == 4
    finally:
        ours.shutdown()
        link.close()


class _Sent(can.BusABC):
    """A bus that keeps what is sent on it (the wire model's test)."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []
        super().__init__(channel="test")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def test_paced_replies_leave_after_the_wire_time_and_the_firmware_latency() -> None:
    from tiltd.motor.codec import MotorCommand, codec_for
    from tiltd_sim.firmware import EmulatedMotors
    from tiltd_sim.loads import InertiaLoad
    from tiltd_sim.wire import CanWire

    cfg = load_config(environ={}, overrides=['sim.plant="inertia"'])
    specs = motor_specs(cfg)
    prof = specs[0].profile
    assert prof.reply_latency_s == pytest.approx(100e-6)
    wire = CanWire(1_000_000)
    cmd_ns, reply_ns = wire.frame_ns(8), wire.frame_ns(6)
    assert (cmd_ns, reply_ns) == (119_000, 101_000)    # mean stuffing, with the IFS
    bus = _Sent()
    emu = EmulatedMotors(bus, {s.motor_id: s.profile for s in specs},
                         InertiaLoad({s.motor_id: s.profile.mechanics for s in specs}))
    emu.wire = wire
    t0 = 1_000_000_000
    codec = codec_for(prof)

    def frame(m: int, special: str | None = None) -> can.Message:
        f = (codec.encode_special(m, special) if special
             else codec.encode_command(m, MotorCommand(kp=1.0)))
        return can.Message(timestamp=t0 * 1e-9, arbitration_id=f.arbitration_id, data=f.data,
                           is_extended_id=False)

    emu.t_ns = t0
    for m in (1, 2):
        emu.handle_message(frame(m, "enter"))
    lat = round(prof.reply_latency_s * 1e9)
    # motor 1's reply is ready after its command and the latency, but the bus carries motor
    # 2's command until 2 * cmd_ns; motor 2's reply queues behind motor 1's
    first_end = max(cmd_ns + lat, 2 * cmd_ns) + reply_ns
    second_end = max(2 * cmd_ns + lat, first_end) + reply_ns
    for t, n in ((first_end - 1, 0), (first_end, 1), (second_end - 1, 1), (second_end, 2)):
        emu._send_due(t0 + t)
        assert len(bus.sent) == n, (t, n)
    assert [codec.reply_motor_id(Frame(m.arbitration_id, bytes(m.data))) for m in bus.sent] \
        == [1, 2]
    bus.shutdown()


def test_socketcand_server_listens_on_loopback_only() -> None:
    with pytest.raises(ValueError, match="loopback"):
        SocketcandServerBus(host="0.0.0.0")


@pytest.mark.parametrize(("transport", "spin_us"), [("shm", 300), ("shm", 0),
                                                   ("socketcand", 300)])
def test_daemon_with_the_process_responder_on_the_wall_clock(transport: str,
                                                              spin_us: int) -> None:
    cfg = load_config(environ={}, overrides=[
        'sim.plant="palm"', "record.enabled=false",
        "zenoh.enabled=false", "control.stop_ramp_s=0.05", f"can.reply_spin_us={spin_us}",
        # a loaded 2-core machine may answer late; this test is about the wiring, not timing
        "can.max_missed=100000", "sim.max_consecutive_overruns=100000",
        *(['can.interface="socketcand"'] if transport == "socketcand" else [])])
    assert cfg.sim.responder == "process" and cfg.sim.wire_timing      # the defaults
    seen: dict[str, Any] = {"ticks": 0, "answered": 0, "modes": [], "truth_q": [], "pid": None}
    daemon: Daemon

    def sink(r: TickRecord) -> None:
        seen["ticks"] += 1
        if r.motors:
            seen["answered"] += 1
        if seen["ticks"] % 100 == 50:
            sim = daemon.deployment.sim
            seen["pid"] = sim.pid
            seen["modes"].append(daemon.deployment.sim_motor_mode())
            truth = sim.load.truth()
            seen["truth_q"].append((truth["q_rad"], {m: s.q_rad for m, s in r.motors.items()}))

    daemon = Daemon(cfg, notifier=Notifier({}), extras=Extras(sinks=[sink]),
                    install_signals=False, deploy=build_motors)
    code = asyncio.run(asyncio.wait_for(daemon.run(2.0), 120))
    assert code == EXIT_OK, daemon.error
    dep = daemon.deployment
    sim = dep.sim
    assert seen["ticks"] > 100 and seen["answered"] > 100
    assert all(st["replies"] > 100 for st in dep.bus.stats().values())
    # the child's own firmware state: in motor mode during the run, out of it after the stop
    assert seen["modes"] and all(m == {1: True, 2: True} for m in seen["modes"])
    assert dep.sim_motor_mode() == {1: False, 2: False}
    assert daemon.report()["exit"]["sim_motor_mode"] == {1: False, 2: False}
    # the child exited cleanly when the daemon stopped
    assert not sim.alive() and sim.process.returncode == 0
    # truth: the plant's values (its joint angles are what the encoders report)
    assert seen["truth_q"] and set(sim.load.motor_ids) == {1, 2}
    for q_truth, q_motor in seen["truth_q"]:
        for i, m in enumerate(sim.load.motor_ids):     # truth's q_rad is in the plant's order
            assert q_truth[i] == pytest.approx(q_motor[m], abs=0.02)
    truth = sim.load.truth()
    assert truth["t_s"] > 1.0 and isinstance(truth["on_table"], bool)
    x, z, theta = sim.load.object_pose()
    assert truth["object_m"] == [x, z] and truth["theta_rad"] == theta
    assert len(sim.load.obj.corners_body_m()) >= 3
    assert sim.snapshots > 1000       # one snapshot per physics step
    # the shared-memory link waits for replies in select; a busy tail keeps the loop's reader
    assert dep.bus.receive == ("select" if transport == "shm" and spin_us == 0 else "loop")
    assert dep.bus.reply_spin_ns == spin_us * 1000
    assert sim.transport == transport
    if transport == "shm":
        assert isinstance(dep.bus.can_bus, ShmCanBus) and sim.link is None   # closed
        assert dep.bus.can_bus.dropped == 0
    else:
        assert isinstance(dep.bus.can_bus, SocketCanDaemonBus)


def test_the_truth_proxy_has_the_plants_keys_and_values() -> None:
    cfg = load_config(environ={}, overrides=['sim.plant="palm"'])
    specs = motor_specs(cfg)
    plant = build_load(cfg, specs)
    remote = start_sim_process({s.motor_id: s.profile for s in specs},
                               partial(build_load, cfg, specs))
    try:
        got = remote.load.truth()      # nobody connected: the plant as built, not stepped
        want = plant.truth()
        assert set(got) == set(want)
        for key, value in want.items():
            if isinstance(value, float) and math.isnan(value):
                assert math.isnan(got[key])
            elif isinstance(value, list):
                assert got[key] == pytest.approx([float(v) for v in value])
            else:
                assert got[key] == pytest.approx(value)
        assert remote.load.object_pose() == pytest.approx(plant.object_pose())
        assert remote.motor_modes() == {1: False, 2: False}
    finally:
        remote.stop()
    assert not remote.alive()
    assert remote.load.truth()["t_s"] == 0.0     # still readable after the stop


def test_a_child_that_fails_to_start_says_why() -> None:
    cfg = load_config(environ={}, overrides=['sim.scenario="no-such-scenario"'])
    specs = motor_specs(cfg)
    with pytest.raises(SimProcessError) as info:
        start_sim_process({s.motor_id: s.profile for s in specs},
                          partial(build_load, cfg, specs), start_timeout_s=60)
    assert "ConfigError" in str(info.value) and "no-such-scenario" in str(info.value)


_PARENT = textwrap.dedent("""
    import sys, time, can
    from functools import partial
    from tiltd.config import load_config
    from tiltd_sim.deploy import build_load, motor_specs
    from tiltd_sim.remote import start_sim_process
    cfg = load_config(environ={}, overrides=['sim.plant="inertia"'])
    specs = motor_specs(cfg)
    stage = sys.argv[1]
    r = start_sim_process({s.motor_id: s.profile for s in specs}, partial(build_load, cfg, specs),
                          transport="socketcand" if "socketcand" in stage else "shm")
    if stage == "connected-socketcand":
        bus = can.Bus(interface="socketcand", channel="tiltd-sim", host="127.0.0.1",
                      port=r.port)
    elif stage == "connected-shm":
        bus = r.daemon_bus()
        bus.send(can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False))
    print(r.pid, flush=True)
    time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    return "State:\tZ" not in state


@pytest.mark.parametrize("stage", ["listening-socketcand", "connected-socketcand",
                                   "listening-shm", "connected-shm"])
def test_the_child_dies_when_the_parent_is_killed(stage: str) -> None:
    parent = subprocess.Popen([sys.executable, "-c", _PARENT, stage], cwd=REPO,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        line = parent.stdout.readline()        # the parent prints once the child listens
        assert line.strip().isdigit(), line
        child = int(line)
        assert _alive(child)
        parent.kill()
        parent.wait(10)
        end = time.monotonic() + 20
        while _alive(child) and time.monotonic() < end:
            time.sleep(0.05)
        assert not _alive(child), f"sim process {child} outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(10)


def test_socketcand_gateway_by_config_uses_python_cans_client() -> None:
    server = SocketcandServerBus(channel="can0")
    t = threading.Thread(target=server.accept, args=(10.0,), daemon=True)
    t.start()
    try:
        cfg = load_config(environ={}, overrides=[
            "sim.enabled=false", 'can.interface="socketcand"', 'can.channel="can0"',
            'can.host="127.0.0.1"', f"can.port={server.port}"])
        dep = build_motors(cfg, WallClock())
        t.join(10.0)
        assert isinstance(dep.bus.can_bus, SocketCanDaemonBus)
        assert dep.bus.receive == "loop" and dep.sim is None
        asyncio.run(asyncio.wait_for(dep.bus.close(), 5))
        with pytest.raises(PeerGone):
            server.recv(5.0)
    finally:
        server.shutdown()


@pytest.mark.parametrize(("sets", "key"), [
    (['sim.responder="fork"'], "sim.responder"),
    (['can.interface="socketcand"', 'can.host="192.168.1.20"'], "can.host"),
    (['can.host="no such host"'], "can.host"),
    (["can.port=70000"], "can.port"),
    (["can.reply_spin_us=800"], "can.reply_spin_us"),
    (["sim.enabled=false", 'can.interface="socketcand"'], "can.port"),
    (['can.interface="socketcand"', 'sim.responder="inline"'], "sim.responder"),
    (['can.interface="socketcand"', "sim.lockstep=true"], "sim.lockstep"),
])
def test_config_errors_name_the_key(sets: list[str], key: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(environ={}, overrides=sets)
    assert info.value.key == key


def test_faults_run_in_the_simulator_process() -> None:
    cfg = load_config(environ={}, overrides=[
        'sim.plant="inertia"', "record.enabled=false", "zenoh.enabled=false",
        "sim.fault_motor=2", "sim.fault_after_s=0.3", "control.stop_ramp_s=0.05",
        "sim.max_consecutive_overruns=100000"])
    daemon = Daemon(cfg, notifier=Notifier({}), install_signals=False, deploy=build_motors)
    code = asyncio.run(asyncio.wait_for(daemon.run(20.0), 120))
    assert code != EXIT_OK
    assert "motor 2" in str(daemon.error) and "missed" in str(daemon.error)
    assert daemon.deployment.sim.transport == "shm"
    report = daemon.report()
    assert report["exit"]["sim_motor_mode"] == {1: False, 2: True}   # the dead motor stays


def _contacts_by_loop(plant: Any) -> dict[str, tuple[float, Any]]:
    """The plant's contact forces as the loop over mj_contactForce gave them (reference)."""
    out: dict[str, tuple[float, Any]] = {"A": (0.0, None), "B": (0.0, None), "C": (0.0, None)}
    f6 = np.zeros(6)
    for i in range(plant.data.ncon):
        con = plant.data.contact[i]
        g1, g2 = int(con.geom1), int(con.geom2)
        if plant._g_obj not in (g1, g2):
            continue
        other = g2 if g1 == plant._g_obj else g1
        key = "A" if other == plant._g_floor else "B" if other == plant._g_wall else "C"
        mujoco.mj_contactForce(plant.model, plant.data, i, f6)
        fn = abs(float(f6[0]))
        prev, pos = out[key]
        if fn > prev:
            pos = np.array([con.pos[0], con.pos[2]])
        out[key] = (prev + fn, pos)
    return out


def test_vectorized_contact_forces_equal_mj_contact_force() -> None:
    cfg = load_config(environ={}, overrides=['sim.plant="palm"'])
    plant = build_load(cfg, motor_specs(cfg))
    assert plant.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    rng = np.random.default_rng(1)
    f6 = np.zeros(6)
    seen_contacts = 0
    for _ in range(400):
        plant.step({1: float(rng.normal(0, 2)), 2: float(rng.normal(0, 2))}, 0.001)
        found = plant._object_forces()
        want = _contacts_by_loop(plant)
        got = plant._contacts()
        for k in "ABC":
            assert got[k][0] == want[k][0]               # identical sums, not just close
            assert (got[k][1] is None) == (want[k][1] is None)
            if want[k][1] is not None:
                assert np.array_equal(got[k][1], want[k][1])
        if found is None:
            continue
        for i in range(plant.data.ncon):                 # efc_force row = mj_contactForce[0]
            mujoco.mj_contactForce(plant.model, plant.data, i, f6)
            assert found[1][i] == abs(f6[0])
            seen_contacts += 1
    assert seen_contacts > 100


_WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from multiprocessing import resource_tracker, shared_memory
    from tiltd_sim.remote import SnapshotBuffer
    shm = shared_memory.SharedMemory(name=sys.argv[1])
    resource_tracker.unregister(shm._name, "shared_memory")
    buf = SnapshotBuffer(shm, 500, owner=False)
    v = np.zeros(500)
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        v[:] = v[0] + 1.0
        buf.write(v)
    buf.close()
""")


def test_snapshots_read_across_processes_are_never_torn() -> None:
    from tiltd_sim.remote import SnapshotBuffer

    shm = SnapshotBuffer.create()
    buf = SnapshotBuffer(shm, 500, owner=True)
    writer = subprocess.Popen([sys.executable, "-c", _WRITER, shm.name, "1.5"], cwd=REPO)
    try:
        end = time.monotonic() + 30
        while buf.written < 100 and time.monotonic() < end:
            time.sleep(0.001)
        assert buf.written >= 100, "the writer never wrote"
        values = set()
        for _ in range(20000):
            snap = buf.read()
            assert snap.min() == snap.max(), "a torn snapshot"   # one write's values only
            values.add(float(snap[0]))
        assert len(values) > 10                  # the reads saw the writer move on
        writer.wait(30)
        assert writer.returncode == 0
    finally:
        if writer.poll() is None:
            writer.kill()
            writer.wait(10)
        buf.close()
