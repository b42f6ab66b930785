"""The documented deployment files in docs/deploy/ parse, and the cell router's ACL works.

The router, daemon and operator configs are loaded from docs/deploy/ with only endpoints and
certificate paths replaced (loopback, throw-away PKI), so these tests check the documents.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
import zenoh

from tests.conftest import free_tcp_port
from tests.teleop.fakes import FakeDaemon
from tests.teleop.harness import call
from tiltd.errors import TeleopError
from tiltd.teleop.client import TeleopClient
from tiltd.teleop.link import config_from_file
from tiltd.teleop.security import acl_for_robot, make_pki
from tiltd.teleop.server import TeleopServer

DEPLOY = Path(__file__).resolve().parents[2] / "docs" / "deploy"


def test_every_deploy_file_parses_with_scouting_and_gossip_off() -> None:
    files = sorted(DEPLOY.glob("*.json5"))
    assert len(files) >= 5
    for f in files:
        cfg = config_from_file(f)
        assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False, f
        assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False, f
    text = (DEPLOY / "daemon-mtls.json5").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("//"))
    assert json.loads(body)["access_control"] == json.loads(json.dumps(acl_for_robot(
        "palm", operators=["op-alice", "op-bob"], watchers=["dashboard"],
        by="cert_common_names")))


def _load(name: str, pki: dict[str, tuple[Path, Path]], cn: str, side: str,
          endpoint: str) -> zenoh.Config:
    cfg = config_from_file(DEPLOY / name)
    t = "transport/link/tls/"
    cfg.insert_json5(t + "root_ca_certificate", json.dumps(str(pki["ca"][0])))
    cfg.insert_json5(t + f"{side}_certificate", json.dumps(str(pki[cn][0])))
    cfg.insert_json5(t + f"{side}_private_key", json.dumps(str(pki[cn][1])))
    key = "listen/endpoints" if side == "listen" else "connect/endpoints"
    cfg.insert_json5(key, json.dumps([endpoint]))
    return cfg


def test_cell_router_acl(tmp_path: Path) -> None:
    async def body() -> None:
        cns = ["router-cell", "tiltd-cell-a", "tiltd-cell-b", "op-alice", "op-bob", "dashboard"]
        pki = make_pki(tmp_path / "pki", cns)
        ep = f"tls/localhost:{free_tcp_port()}"
        router = zenoh.open(_load("router-cell.json5", pki, "router-cell", "listen", ep))
        loop = asyncio.get_running_loop()
        fakes = {r: FakeDaemon() for r in ("cell-a", "cell-b")}
        sessions, servers, clients = {}, {}, {}
        try:
            for r, fake in fakes.items():
                sessions[r] = zenoh.open(_load("daemon-via-router.json5", pki, f"tiltd-{r}",
                                               "connect", ep))
                servers[r] = TeleopServer(sessions[r], r, loop, fake.on_command)
            for cn in ("op-alice", "op-bob", "dashboard"):
                cfg = _load("operator-mtls.json5", pki, cn, "connect", ep)
                clients[cn] = await call(zenoh.open, cfg)

            def client(cn: str, robot: str) -> TeleopClient:
                return TeleopClient(clients[cn], robot, timeout_s=1.0)
            alice_a = await call(client, "op-alice", "cell-a")
            alice_b = await call(client, "op-alice", "cell-b")
            bob_b = await call(client, "op-bob", "cell-b")
            dash_a = await call(client, "dashboard", "cell-a")
            assert await call(alice_a.wait_for_daemon, 5.0)
            assert await call(bob_b.wait_for_daemon, 5.0)
            assert (await call(alice_a.take)).ok and (await call(alice_a.jog, "m1_pos", 1)).ok
            assert (await call(bob_b.take)).ok
            for denied in (alice_b.take, lambda: dash_a.send("estop"),
                           lambda: dash_a.jog("m1_pos", 1)):
                with pytest.raises(TeleopError):
                    await call(denied)
            assert len(fakes["cell-a"].commands) == 1 and not fakes["cell-a"].estopped
            assert servers["cell-b"].counters["received"] == 1   # bob's take only
            # the dashboard (a watcher) may e-stop on the estop key, one robot at a time
            assert (await call(dash_a.estop)).ok
            assert fakes["cell-a"].estopped and not fakes["cell-b"].estopped
            assert (await call(dash_a.query, "status"))["teleop"]["holder"] == alice_a.client_id
            for c in (alice_a, alice_b, bob_b, dash_a):
                await call(c.close)
        finally:
            for server in servers.values():
                server.close()
            for s in (*sessions.values(), *clients.values()):
                s.close()
            router.close()
    asyncio.run(asyncio.wait_for(body(), 60))
