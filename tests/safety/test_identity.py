"""Real identities in teleop: a client that did not take control cannot act as the holder,
even with the holder's name and sequence numbers (two client processes on loopback)."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import textwrap

from tests.conftest import free_tcp_port
from tests.teleop.fakes import FakeDaemon
from tiltd.teleop import schemas
from tiltd.teleop.link import safe_config
from tiltd.teleop.server import TeleopServer

CLIENT = textwrap.dedent("""
    import json, sys
    from tiltd.teleop.client import TeleopClient
    from tiltd.teleop.link import safe_config
    from tiltd.teleop import schemas
    ep, role = sys.argv[1], sys.argv[2]
    c = TeleopClient(safe_config("client", [], [ep]), "palm", client_id="opA", timeout_s=5.0)
    assert c.wait_for_daemon(10.0)
    out = {}
    if role == "holder":
        out["take"] = c.take().code
        print(json.dumps(out), flush=True)
        sys.stdin.readline()                    # the attacker has had its go
        out = {"jog": c.jog("m1_pos", 1).code, "jog2": c.jog("m1_pos", -1).code,
               "release": c.release_control().code}
    else:
        big = 2 ** 53
        out["jog_name_only"] = c.send_raw(schemas.encode_command("opA", big, "jog",
                                           axis="m1_pos", dir=1)).code
        out["jog_forged"] = c.send_raw(schemas.encode_command("opA", big, "jog", axis="m1_pos",
                                       dir=1, token="0" * 32)).code
        out["release"] = c.send_raw(schemas.encode_command("opA", big, "control_release")).code
        out["take"] = c.send_raw(schemas.encode_command("opA", big, "control_take")).code
        out["copied_seq"] = c.send_raw(schemas.encode_command("opA", 2, "abort")).code
    print(json.dumps(out), flush=True)
    c.close()
""")


def test_a_second_process_with_the_holders_name_cannot_act_or_lock_it_out() -> None:
    async def body() -> None:
        ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        fake = FakeDaemon()
        server = TeleopServer(safe_config("peer", [ep]), "palm", asyncio.get_running_loop(),
                              fake.on_command, status=fake.state,
                              on_protective_stop=fake.protective_stop)
        try:
            holder = await asyncio.create_subprocess_exec(
                sys.executable, "-c", CLIENT, ep, "holder", stdin=subprocess.PIPE,
                stdout=subprocess.PIPE)
            assert holder.stdout is not None and holder.stdin is not None
            first = json.loads(await asyncio.wait_for(holder.stdout.readline(), 60.0))
            assert first == {"take": "ack"}
            attacker = await asyncio.create_subprocess_exec(
                sys.executable, "-c", CLIENT, ep, "attacker", stdout=subprocess.PIPE)
            out, _ = await asyncio.wait_for(attacker.communicate(), 60.0)
            attack = json.loads(out.decode().strip().splitlines()[-1])
            assert attack == {"jog_name_only": schemas.NOT_HOLDER,
                              "jog_forged": schemas.NOT_HOLDER,
                              "release": schemas.NOT_HOLDER, "take": schemas.HELD,
                              "copied_seq": schemas.NOT_HOLDER}
            assert fake.commands == []                  # nothing reached the daemon
            holder.stdin.write(b"go\n")
            await holder.stdin.drain()
            out, _ = await asyncio.wait_for(holder.communicate(), 60.0)
            after = json.loads(out.decode().strip().splitlines()[-1])
            # the real holder is neither impersonated nor locked out by seq 2^53
            assert after == {"jog": "ack", "jog2": "ack", "release": "ack"}
            assert [c.op for c in fake.commands] == ["jog", "jog"]
        finally:
            server.close()
    asyncio.run(asyncio.wait_for(body(), 180.0))
