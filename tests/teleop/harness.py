"""Loopback harness: a TeleopServer over a fake daemon, and clients, on 127.0.0.1."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any, TypeVar

import zenoh

from tests.conftest import free_tcp_port
from tests.teleop.fakes import FakeDaemon
from tiltd.config import TeleopSection
from tiltd.teleop.client import TeleopClient
from tiltd.teleop.link import safe_config
from tiltd.teleop.server import TeleopServer

T = TypeVar("T")
TIMEOUT_S = 10.0


async def call(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Run a blocking client call off the loop, under a timeout."""
    return await asyncio.wait_for(asyncio.to_thread(fn, *args, **kwargs), TIMEOUT_S)


async def until(pred: Callable[[], bool], timeout: float = 5.0, step_s: float = 0.01) -> None:
    """Wait (on the loop) until pred() is true."""
    async def poll() -> None:
        while not pred():
            await asyncio.sleep(step_s)
    await asyncio.wait_for(poll(), timeout)


@asynccontextmanager
async def served(settings: TeleopSection | None = None, robot: str = "palm",
                 port: int | None = None, **kw: Any
                 ) -> AsyncIterator[tuple[TeleopServer, FakeDaemon, str]]:
    """A server on its own session listening on a free port; yields (server, fake, endpoint)."""
    port = port or free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    fake = FakeDaemon()
    session = zenoh.open(safe_config("peer", [endpoint]))
    server = TeleopServer(session, robot, asyncio.get_running_loop(), fake.on_command,
                          settings=settings, on_protective_stop=fake.protective_stop,
                          on_controlled_stop=fake.controlled_stop,
                          status=fake.state, config=lambda: {"robot": {"name": robot}},
                          plan=lambda: {"plan": None}, **kw)
    try:
        yield server, fake, endpoint
    finally:
        server.close()
        session.close()


def make_client(endpoint: str, robot: str = "palm", **kw: Any) -> TeleopClient:
    client = TeleopClient(safe_config("peer", [], [endpoint]), robot, **kw)
    if not client.wait_for_daemon(20.0):     # a service process may take a while to start
        client.close()
        raise AssertionError("daemon not visible")
    return client
