"""The deadman against a real client process: killed, frozen (SIGSTOP), frozen then thawed."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
from pathlib import Path

from tests.teleop.harness import served, until
from tiltd.config import TeleopSection
from tiltd.teleop.deadman import DeadmanState
from tiltd.teleop.server import TeleopServer

REPO = Path(__file__).resolve().parents[2]
SETTINGS = TeleopSection(deadman_s=0.5, deadman_stop_s=1.5)


def spawn_holder(endpoint: str, client_id: str, tmp_path: Path) -> subprocess.Popen[bytes]:
    script = tmp_path / f"{client_id}.txt"
    script.write_text("take\nexpect ok\nsleep 60\n")
    return subprocess.Popen(
        [sys.executable, "-m", "tiltd", "teleop", "--connect", endpoint, "--client-id",
         client_id, "--script", str(script)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(REPO)})


async def holder_is(server: TeleopServer, client_id: str, proc: subprocess.Popen[bytes]) -> None:
    def held() -> bool:
        assert proc.poll() is None, proc.communicate()
        h = server.arbiter.holder(server._now_ns())
        return h is not None and h.client == client_id
    await until(held, timeout=30.0)


def finish(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
    proc.wait(timeout=10)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


def test_killed_client_protective_then_controlled_stop(tmp_path: Path) -> None:
    async def body() -> None:
        # A generous deadman here: the check that heartbeats keep it armed must not depend
        # on this shared machine never stalling a process for half a second.
        settings = TeleopSection(deadman_s=1.5, deadman_stop_s=2.5)
        async with served(settings) as (server, fake, ep):
            proc = spawn_holder(ep, "victim", tmp_path)
            try:
                await holder_is(server, "victim", proc)
                await asyncio.sleep(2.0)         # heartbeats keep it armed past deadman_s
                assert not fake.protective and server.deadman.state is DeadmanState.ARMED
                proc.kill()
                await until(lambda: bool(fake.protective), timeout=5.0)
                assert "liveliness" in fake.protective[0] and not fake.controlled
                await until(lambda: bool(fake.controlled), timeout=5.0)
                assert "victim" in fake.controlled[0]
                assert server.arbiter.holder(server._now_ns()) is None
                assert server.counters["protective_stops"] == 1
            finally:
                finish(proc)
    asyncio.run(asyncio.wait_for(body(), 60))


def test_frozen_client_trips_on_heartbeat_timeout(tmp_path: Path) -> None:
    async def body() -> None:
        async with served(SETTINGS) as (server, fake, ep):
            proc = spawn_holder(ep, "frozen", tmp_path)
            try:
                await holder_is(server, "frozen", proc)
                proc.send_signal(signal.SIGSTOP)
                await until(lambda: bool(fake.protective), timeout=5.0)
                # Frozen, not dead: the token is still there, the heartbeat is what tripped.
                assert "no heartbeat" in fake.protective[0]
                await until(lambda: bool(fake.controlled), timeout=5.0)
                assert len(fake.protective) == 1
            finally:
                finish(proc)
    asyncio.run(asyncio.wait_for(body(), 60))


def test_thawed_client_rearms_without_controlled_stop(tmp_path: Path) -> None:
    async def body() -> None:
        settings = TeleopSection(deadman_s=0.5, deadman_stop_s=5.0)
        async with served(settings) as (server, fake, ep):
            proc = spawn_holder(ep, "thawed", tmp_path)
            try:
                await holder_is(server, "thawed", proc)
                proc.send_signal(signal.SIGSTOP)
                await until(lambda: bool(fake.protective), timeout=5.0)
                proc.send_signal(signal.SIGCONT)
                await until(lambda: server.deadman.state is DeadmanState.ARMED, timeout=5.0)
                await asyncio.sleep(0.3)
                assert not fake.controlled
                assert server.arbiter.holder(server._now_ns()).client == "thawed"  # type: ignore[union-attr]
            finally:
                finish(proc)
    asyncio.run(asyncio.wait_for(body(), 60))
