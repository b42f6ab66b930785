"""Loopback security: credentials required, ACL keeps unauthorised commands from the handler."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
import zenoh

from tests.conftest import free_tcp_port
from tests.teleop.fakes import FakeDaemon
from tests.teleop.harness import call, until
from tiltd.errors import TeleopError
from tiltd.teleop.client import TeleopClient
from tiltd.teleop.link import LinkError, open_session, safe_config
from tiltd.teleop.schemas import encode_heartbeat
from tiltd.teleop.security import acl_for_robot, make_pki, tls_inserts
from tiltd.teleop.server import TeleopServer

USERS = {"daemon": "d-pw", "alice": "a-pw", "watcher": "w-pw"}


def _daemon_config(endpoint: str, tmp_path: Path, extra: dict[str, object]) -> zenoh.Config:
    dictionary = tmp_path / "users.txt"
    dictionary.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    acl = acl_for_robot("palm", operators=["alice"], watchers=["watcher"])
    return safe_config("peer", [endpoint], user="daemon", password=USERS["daemon"], extra={
        "transport/auth/usrpwd/dictionary_file": str(dictionary), "access_control": acl,
        **extra})


def test_credentials_and_acl(tmp_path: Path) -> None:
    async def body() -> None:
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        fake = FakeDaemon()
        session = zenoh.open(_daemon_config(ep, tmp_path, {}))
        server = TeleopServer(session, "palm", asyncio.get_running_loop(), fake.on_command,
                              status=fake.state, on_protective_stop=fake.protective_stop)
        try:
            with pytest.raises(LinkError):
                await call(open_session, safe_config("client", [], [ep]))
            with pytest.raises(LinkError):
                await call(TeleopClient, safe_config("client", [], [ep], user="alice",
                                                     password="wrong"))
            alice = await call(TeleopClient, safe_config("client", [], [ep], user="alice",
                                                         password=USERS["alice"]))
            watcher = await call(TeleopClient, safe_config("client", [], [ep], user="watcher",
                                                           password=USERS["watcher"]),
                                 "palm", timeout_s=1.0)
            try:
                assert await call(alice.wait_for_daemon, 5.0)
                assert (await call(alice.take)).ok
                assert (await call(alice.jog, "m1_pos", 1)).ok
                assert len(fake.commands) == 1
                received = server.counters["received"]
                # Authenticated but not an operator: the queries never reach the daemon,
                # e-stop on cmd included ...
                for send in (watcher.take, lambda: watcher.send("estop"),
                             lambda: watcher.jog("m1_pos", 1)):
                    with pytest.raises(TeleopError, match="no reply"):
                        await call(send)
                assert server.counters["received"] == received and len(fake.commands) == 1
                assert not fake.estopped
                # ... but it may watch: status and telemetry reach it.
                assert (await call(watcher.query, "status"))["q1_rad"] == pytest.approx(0.04)
                server.publish_telemetry({"phase": "idle"}, force=True)
                # It cannot inject telemetry: its put is dropped at the daemon's node.
                watcher.session.put("tiltd/palm/telemetry", b'{"v":1,"phase":"forged"}')
                await asyncio.sleep(0.3)
                t = await call(alice.latest_telemetry)
                assert t is not None and t["phase"] == "idle"
                assert await call(watcher.latest_telemetry) is not None
                # Nor can it keep the holder's deadman alive with forged heartbeats.
                alice._stop.set()  # alice's heartbeat thread stops
                for i in range(15):
                    watcher.session.put("tiltd/palm/heartbeat", encode_heartbeat(
                        alice.client_id, 10_000 + i))
                    await asyncio.sleep(0.05)
                await until(lambda: bool(fake.protective), timeout=5.0)
                assert "no heartbeat" in fake.protective[0]
                assert all(c.client == alice.client_id for c in fake.commands)
                # ... but the e-stop key is open to watchers: it reaches the daemon.
                reply = await call(watcher.estop, "dashboard button")
                assert reply.ok and fake.estopped
                assert server.counters["estop_key"] == 1
                assert [c.op for c in fake.commands] == ["jog", "estop"]
                assert fake.commands[-1].client == watcher.client_id
            finally:
                await call(alice.close)
                await call(watcher.close)
        finally:
            server.close()
            session.close()
    asyncio.run(asyncio.wait_for(body(), 60))


def test_mutual_tls_with_cert_identities(tmp_path: Path) -> None:
    async def body() -> None:
        pki = make_pki(tmp_path / "pki", ["tiltd-daemon", "op-alice", "intruder"])
        ca = pki["ca"][0]
        ep = f"tls/localhost:{free_tcp_port()}"
        acl = acl_for_robot("palm", operators=["op-alice"], by="cert_common_names")
        cert, key = pki["tiltd-daemon"]
        session = zenoh.open(safe_config("peer", [ep], extra={
            **tls_inserts(ca, cert=cert, key=key, mtls=True, listening=True),
            "access_control": acl}))
        fake = FakeDaemon()
        server = TeleopServer(session, "palm", asyncio.get_running_loop(), fake.on_command)

        def client_cfg(cn: str | None, mtls: bool = True) -> zenoh.Config:
            c, k = pki[cn] if cn else (None, None)
            return safe_config("client", [], [ep], extra=tls_inserts(ca, cert=c, key=k,
                                                                       mtls=mtls))
        try:
            # No client certificate: the mTLS handshake fails.
            with pytest.raises(LinkError):
                await call(open_session, client_cfg(None, mtls=False))
            # Plain TCP to a TLS listener: no.
            with pytest.raises(LinkError):
                await call(open_session, safe_config("client", [], [ep.replace("tls/", "tcp/")]))
            alice = await call(TeleopClient, client_cfg("op-alice"))
            intruder = await call(TeleopClient, client_cfg("intruder"), "palm", timeout_s=1.0)
            try:
                assert await call(alice.wait_for_daemon, 5.0)
                assert (await call(alice.take)).ok
                # not in the ACL at all: neither key reaches the daemon
                for send in (intruder.estop, lambda: intruder.send("estop")):
                    with pytest.raises(TeleopError):
                        await call(send)
                await until(lambda: server.counters["acked"] == 1)
                assert server.counters["received"] == 1 and not fake.estopped
            finally:
                await call(alice.close)
                await call(intruder.close)
        finally:
            server.close()
            session.close()
    asyncio.run(asyncio.wait_for(body(), 60))
