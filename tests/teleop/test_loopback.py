"""Server and client in one process over loopback: acks, refusals, arbitration, telemetry."""

from __future__ import annotations

import asyncio

import pytest

from tests.teleop.harness import call, make_client, served, until
from tiltd.config import TeleopSection
from tiltd.teleop import schemas


def run(coro: object) -> None:
    asyncio.run(asyncio.wait_for(coro, 60))  # type: ignore[arg-type]


def test_jogs_apply_and_clamp() -> None:
    async def body() -> None:
        async with served() as (server, fake, ep):
            client = await call(make_client, ep)
            try:
                assert (await call(client.take)).ok
                r = await call(client.jog, "m1_pos", 1)
                assert r.ok and r.data["q1_rad"] == pytest.approx(0.04)
                for _ in range(3):
                    assert (await call(client.jog, "m2_torque", -1)).ok
                assert fake.tau2_nm == pytest.approx(-0.3)
                # Clamped at the fake limit.
                assert (await call(client.jog, "m2_torque", -1)).ok
                assert fake.tau2_nm == pytest.approx(-0.3)
                # m2_pos needs POS-POS: the daemon refuses, the server forwards the reason.
                r = await call(client.jog, "m2_pos", 1)
                assert not r.ok and r.code == schemas.DAEMON and "pos_pos" in r.reason
                assert (await call(client.mode)).data["mode"] == "pos_pos"
                r = await call(client.jog, "m2_pos", 1, 3)
                assert r.ok and fake.q2_rad == pytest.approx(0.12)
                assert (await call(client.phase, "tilt")).ok and fake.phase == "tilt"
                assert not (await call(client.phase, "fly")).ok
                assert server.counters["acked"] >= 8
                assert server.refusals[schemas.DAEMON] == 2
            finally:
                await call(client.close)
    run(body())


def test_arbitration_and_estop_from_watcher() -> None:
    async def body() -> None:
        async with served() as (_server, fake, ep):
            a = await call(make_client, ep)
            b = await call(make_client, ep)
            try:
                r = await call(b.jog, "m1_pos", 1)
                assert not r.ok and r.code == schemas.NOT_HOLDER
                assert (await call(a.take)).ok
                r = await call(b.take)
                assert not r.ok and r.code == schemas.HELD and a.client_id in r.reason
                assert not (await call(b.jog, "m1_pos", 1)).ok
                assert not (await call(b.release_control)).ok
                assert (await call(a.jog, "m1_pos", 1)).ok
                # Emergency stop from a watcher goes through.
                assert (await call(b.estop)).ok and fake.estopped
                assert (await call(a.release_control)).ok
                assert (await call(b.take)).ok
                assert [c.client for c in fake.commands] == [a.client_id, b.client_id]
            finally:
                await call(a.close)
                await call(b.close)
    run(body())


def test_garbage_is_refused_counted_and_daemon_keeps_running() -> None:
    async def body() -> None:
        async with served() as (_server, fake, ep):
            c = await call(make_client, ep)
            try:
                assert (await call(c.send_raw, b"\xff\x00not json")).code == schemas.MALFORMED
                assert (await call(c.send_raw, b"[1,2]")).code == schemas.MALFORMED
                bad_v = b'{"v":2,"client":"x","seq":1,"op":"abort"}'
                assert (await call(c.send_raw, bad_v)).code == schemas.VERSION
                unk = b'{"v":1,"client":"x","seq":1,"op":"selfdestruct"}'
                r = await call(c.send_raw, unk)
                assert r.code == schemas.UNKNOWN_OP and "selfdestruct" in r.reason
                rng = b'{"v":1,"client":"x","seq":1,"op":"jog","axis":"m1_pos","dir":1,"steps":99}'
                r = await call(c.send_raw, rng)
                assert r.code == schemas.OUT_OF_RANGE and "steps" in r.reason
                extra = b'{"v":1,"client":"x","seq":1,"op":"abort","axis":"m1_pos"}'
                assert (await call(c.send_raw, extra)).code == schemas.INVALID
                assert (await call(c.take)).ok
                # Out of order: replay seq 1.
                old = schemas.encode_command(c.client_id, 1, "abort", token=c.token)
                r = await call(c.send_raw, old)
                assert r.code == schemas.OUT_OF_ORDER and "seq 1" in r.reason
                assert (await call(c.jog, "m1_pos", -1)).ok
                st = await call(c.query, "status")
                assert st["teleop"]["refusals"][schemas.MALFORMED] == 2
                assert st["teleop"]["counters"]["refused"] == 7
                assert st["q1_rad"] == pytest.approx(-0.04)
                assert fake.commands and all(cmd.client == c.client_id for cmd in fake.commands)
                assert (await call(c.query, "config"))["robot"]["name"] == "palm"
            finally:
                await call(c.close)
    run(body())


def test_rate_limit_per_sender() -> None:
    async def body() -> None:
        settings = TeleopSection(rate_limit_hz=2.0)  # burst 1, then one per 0.5 s
        async with served(settings) as (server, _fake, ep):
            a = await call(make_client, ep)
            b = await call(make_client, ep)
            try:
                codes = [(await call(a.take)).code for _ in range(4)]
                assert codes[0] == "ack" and schemas.RATE_LIMITED in codes[1:]
                # Another sender has its own bucket; e-stop is never rate limited.
                assert (await call(b.estop)).ok
                assert (await call(b.estop)).ok
                assert (await call(b.estop)).ok
                assert server.refusals[schemas.RATE_LIMITED] >= 1
            finally:
                await call(a.close)
                await call(b.close)
    run(body())


def test_telemetry_ring_and_events() -> None:
    async def body() -> None:
        async with served(TeleopSection(telemetry_hz=1000)) as (server, _fake, ep):
            c = await call(make_client, ep)
            try:
                assert (await call(c.take)).ok
                sent = 0
                for i in range(200):
                    sent += server.publish_telemetry({"i": i, "q1_rad": 0.0})
                    await asyncio.sleep(0.001)
                newest: list[dict[str, object]] = []

                def got_last() -> bool:
                    t = c.latest_telemetry()
                    if t is not None:
                        newest.append(t)
                    return bool(newest) and newest[-1]["i"] == 199
                await until(got_last, timeout=5.0)
                t = newest[-1]
                assert t["v"] == 1 and len(newest) < 200   # the ring dropped old samples
                assert t["teleop"]["holder"] == c.client_id
                # The ring kept only the newest samples: nothing more to read.
                assert await call(c.latest_telemetry) is None
                assert 0 < sent <= 200
                events = await call(c.events)
                assert any(e["event"] == "control_taken" for e in events)
            finally:
                await call(c.close)
    run(body())


def test_telemetry_is_decimated() -> None:
    async def body() -> None:
        now = [0]
        async with served(TeleopSection(telemetry_hz=100), clock_ns=lambda: now[0]) as (s, _, _e):
            sent = []
            for t_ms in range(100):  # 1 kHz calls for 100 ms of fake time
                now[0] = t_ms * 1_000_000
                sent.append(s.publish_telemetry({"t": t_ms}))
            assert sum(sent) == 10 and sent[0] and sent[10] and not sent[5]
    run(body())


class ListRecorder:
    def __init__(self) -> None:
        self.records: list[tuple[str, int, dict[str, object]]] = []

    def record(self, topic: str, t_ns: int, message: dict[str, object]) -> None:
        self.records.append((topic, t_ns, message))


def test_commands_and_telemetry_are_recorded_in_the_log_schemas() -> None:
    from tiltd import names
    from tiltd.record.schemas import schema_for_topic, validate

    async def body() -> None:
        rec = ListRecorder()
        async with served(recorder=rec, stamp_ns=lambda: 42) as (server, _fake, ep):
            c = await call(make_client, ep)
            try:
                assert (await call(c.take)).ok
                assert (await call(c.jog, "m1_pos", 1)).ok
                assert not (await call(c.send_raw, b"junk")).ok
                assert server.publish_telemetry({"phase": "idle"}, force=True)
            finally:
                await call(c.close)
        teleop = [m for topic, _t, m in rec.records if topic == names.TOPIC_TELEOP]
        assert [m["reply"]["code"] for m in teleop] == ["ack", "ack", schemas.MALFORMED]
        assert teleop[1]["command"]["op"] == "jog" and teleop[2]["command"] == {"raw": "junk"}
        assert all(t == 42 for _topic, t, _m in rec.records)
        for topic, _t, m in rec.records:
            validate(schema_for_topic(topic), m)
        assert any(topic == names.TOPIC_TELEMETRY for topic, _t, _m in rec.records)
    run(body())


def test_control_lease_expires_and_disarms_the_deadman() -> None:
    async def body() -> None:
        now = [0]
        settings = TeleopSection(control_expiry_s=1.0, deadman_s=0.5, deadman_stop_s=1.0)
        async with served(settings, clock_ns=lambda: now[0]) as (server, fake, ep):
            a = await call(make_client, ep, heartbeat_s=0)   # no heartbeats at all
            b = await call(make_client, ep)
            try:
                assert (await call(a.take)).ok
                assert not (await call(b.take)).ok
                now[0] = 2_000_000_000          # past the lease (and past deadman_s)
                await until(lambda: server.deadman.client is None)
                assert not fake.protective       # an expired holder is not watched
                assert (await call(b.take)).ok
                r = await call(a.jog, "m1_pos", 1)
                assert r.code == schemas.NOT_HOLDER and b.client_id in r.reason
            finally:
                await call(a.close)
                await call(b.close)
    run(body())


def test_handler_errors_async_replies_and_bad_returns() -> None:
    import zenoh

    from tests.conftest import free_tcp_port
    from tiltd.teleop.link import safe_config
    from tiltd.teleop.schemas import Command, Reply
    from tiltd.teleop.server import TeleopServer

    async def later() -> Reply:
        await asyncio.sleep(0.05)
        return Reply.ack({"later": True})

    def on_command(cmd: Command) -> object:
        if cmd.op == "abort":
            raise RuntimeError("boom")
        if cmd.op == "release":
            return "not a reply"
        return later()

    async def body() -> None:
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        ses = zenoh.open(safe_config("peer", [ep]))
        server = TeleopServer(ses, "palm", asyncio.get_running_loop(), on_command)  # type: ignore[arg-type]
        c = await call(make_client, ep)
        try:
            assert (await call(c.take)).ok
            r = await call(c.abort)
            assert r.code == schemas.INTERNAL and "boom" in r.reason
            r = await call(c.release)
            assert r.code == schemas.INTERNAL and "str" in r.reason
            r = await call(c.pick_start)
            assert r.ok and r.data == {"later": True}
            assert (await call(c.query, "status"))["teleop"]["refusals"][schemas.INTERNAL] == 2
        finally:
            await call(c.close)
            server.close()
            ses.close()
    run(body())


def test_commands_get_through_while_telemetry_floods_a_reader_that_never_reads() -> None:
    async def body() -> None:
        async with served(TeleopSection(telemetry_hz=1e6)) as (server, fake, ep):
            lazy = await call(make_client, ep)      # subscribed to telemetry, never reads it
            op = await call(make_client, ep)
            try:
                assert (await call(op.take)).ok
                flooding = [True]

                async def flood() -> None:
                    while flooding[0]:
                        for i in range(50):
                            server.publish_telemetry({"i": i, "pad": "x" * 200}, force=True)
                        await asyncio.sleep(0)
                task = asyncio.get_running_loop().create_task(flood())
                for _ in range(20):
                    assert (await call(op.jog, "m1_pos", 1)).ok
                flooding[0] = False
                await asyncio.wait_for(task, 5)
                assert server.counters["telemetry"] > 1000
                assert fake.q1_rad == pytest.approx(0.8)
            finally:
                await call(lazy.close)
                await call(op.close)
    run(body())


def test_client_heartbeat_follows_a_short_deadman() -> None:
    async def body() -> None:
        async with served(TeleopSection(deadman_s=0.1, deadman_stop_s=0.5)) as (server, _f, ep):
            c = await call(make_client, ep)          # default heartbeat 0.1 s
            try:
                assert (await call(c.take)).ok
                assert c._heartbeat_s == pytest.approx(0.02)
                await until(lambda: server.counters["heartbeats"] >= 10)
            finally:
                await call(c.close)
    run(body())


def test_heartbeats_under_the_holders_name_without_its_token_keep_nothing_alive() -> None:
    """The deadman counts only heartbeats that carry the holder's session token: a client that
    copies the holder's name cannot keep its deadman (and so its control) alive."""
    from tiltd.teleop.schemas import encode_heartbeat

    async def body() -> None:
        async with served(TeleopSection(deadman_s=0.3, deadman_stop_s=3.0)) as (server, fake,
                                                                                 ep):
            holder = await call(make_client, ep)
            impostor = await call(make_client, ep, heartbeat_s=0)
            try:
                assert (await call(holder.take)).ok and holder.token is not None
                await until(lambda: server.counters["heartbeats"] >= 3)
                holder._stop.set()                   # the holder's heartbeats stop
                for i in range(20):                  # forged: the holder's name, no token
                    impostor.session.put("tiltd/palm/heartbeat",
                                         encode_heartbeat(holder.client_id, 10_000 + i))
                    await asyncio.sleep(0.05)
                await until(lambda: bool(fake.protective), timeout=5.0)
                assert "no heartbeat" in fake.protective[0]
                assert server.refusals["heartbeat_not_holder"] >= 10
                # the real holder's heartbeat (with its token) re-arms the deadman
                beats = server.counters["heartbeats"]
                await call(holder.heartbeat)
                await until(lambda: server.counters["heartbeats"] > beats)
                assert server.deadman.state.value == "armed"
            finally:
                await call(impostor.close)
                await call(holder.close)
    run(body())


def test_direct_commands_run_on_the_zenoh_thread_and_await_on_the_loop() -> None:
    """direct_commands: on_command is called on the thread that delivered the query (not the
    event loop's) and under the server's lock; a coroutine it returns is awaited on the loop
    and its reply reaches the client; admission (holder, order) works as on the loop."""
    import threading

    import zenoh

    from tests.conftest import free_tcp_port
    from tiltd.teleop.link import safe_config
    from tiltd.teleop.schemas import Command, Reply
    from tiltd.teleop.server import TeleopServer

    loop_thread = threading.get_ident()
    seen: list[tuple[str, bool, bool]] = []
    server_box: list[TeleopServer] = []

    async def later(op: str) -> Reply:
        assert threading.get_ident() == loop_thread
        await asyncio.sleep(0.01)
        return Reply.ack({"later": op})

    def on_command(cmd: Command) -> object:
        owned = server_box[0].lock._is_owned()    # type: ignore[attr-defined]
        seen.append((cmd.op, threading.get_ident() != loop_thread, owned))
        if cmd.op == "estop":
            return Reply.ack({"estop": True})
        return later(cmd.op)

    async def body() -> None:
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        ses = zenoh.open(safe_config("peer", [ep]))
        server = TeleopServer(ses, "palm", asyncio.get_running_loop(), on_command,  # type: ignore[arg-type]
                              direct_commands=True)
        server_box.append(server)
        c = await call(make_client, ep)
        try:
            r = await call(c.jog, "m1_pos", 1)
            assert not r.ok and r.code == schemas.NOT_HOLDER and not seen
            assert (await call(c.take)).ok
            r = await call(c.jog, "m1_pos", 1)
            assert r.ok and r.data == {"later": "jog"}
            r = await call(c.estop)
            assert r.ok and r.data == {"estop": True}
            assert [op for op, _, _ in seen] == ["jog", "estop"]
            assert all(off_loop and owned for _, off_loop, owned in seen), seen
            with server.lock:
                assert server.counters["acked"] >= 3
        finally:
            await call(c.close)
            server.close()
            ses.close()
    run(body())
