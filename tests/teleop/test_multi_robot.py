"""Two daemons with different robot names and two clients through one zenoh router."""

from __future__ import annotations

import asyncio

import zenoh

from tests.conftest import free_tcp_port
from tests.teleop.fakes import FakeDaemon
from tests.teleop.harness import call, until
from tiltd.teleop.client import TeleopClient
from tiltd.teleop.link import safe_config
from tiltd.teleop.server import TeleopServer


def test_robots_do_not_see_each_others_commands() -> None:
    async def body() -> None:
        router_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        router = zenoh.open(safe_config("router", [router_ep]))
        loop = asyncio.get_running_loop()
        fakes = {"cell-a": FakeDaemon(), "cell-b": FakeDaemon()}
        sessions = {r: zenoh.open(safe_config("client", [], [router_ep])) for r in fakes}
        servers = {r: TeleopServer(sessions[r], r, loop, fakes[r].on_command) for r in fakes}
        clients: dict[str, TeleopClient] = {}
        try:
            for r in fakes:
                clients[r] = await call(TeleopClient, safe_config("client", [], [router_ep]), r)
                assert await call(clients[r].wait_for_daemon, 5.0)
            for r, c in clients.items():
                assert (await call(c.take)).ok
                for _ in range(3 if r == "cell-a" else 5):
                    assert (await call(c.jog, "m1_pos", 1)).ok
            assert len(fakes["cell-a"].commands) == 3 and len(fakes["cell-b"].commands) == 5
            for r, fake in fakes.items():
                assert {c.client for c in fake.commands} == {clients[r].client_id}
                assert servers[r].arbiter.holder(servers[r]._now_ns()).client == \
                    clients[r].client_id  # type: ignore[union-attr]
            # Each command query is answered by exactly one daemon: its own.
            replies = await call(lambda: list(sessions["cell-a"].get(
                "tiltd/cell-b/status", timeout=2.0)))
            assert len(replies) == 1
            # An e-stop on cell-b leaves cell-a alone.
            assert (await call(clients["cell-b"].estop)).ok
            await until(lambda: fakes["cell-b"].estopped)
            assert not fakes["cell-a"].estopped
            # Both daemons heard each heartbeat only from their own client.
            assert servers["cell-a"].deadman.client == clients["cell-a"].client_id
            assert servers["cell-b"].deadman.client == clients["cell-b"].client_id
        finally:
            for c in clients.values():
                await call(c.close)
            for r in fakes:
                servers[r].close()
                sessions[r].close()
            router.close()
    asyncio.run(asyncio.wait_for(body(), 60))
