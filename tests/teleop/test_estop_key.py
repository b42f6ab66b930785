"""The e-stop key (tiltd/<robot>/estop): open to any client that reaches it, holder or not,
never rate-limited or refused for its sequence number; malformed payloads refused."""

from __future__ import annotations

import asyncio
import json

from hypothesis import given, settings
from hypothesis import strategies as st

from tests.teleop.harness import call, make_client, served
from tiltd import names
from tiltd.config import TeleopSection
from tiltd.teleop import schemas
from tiltd.teleop.schemas import Command, Refusal, decode_estop, encode_estop


def test_decode_estop() -> None:
    cmd = decode_estop(encode_estop("dash-1", 7, "button"), t_ns=5)
    assert (cmd.op, cmd.client, cmd.seq, cmd.t_ns) == ("estop", "dash-1", 7, 5)
    for bad, code in ((b"", schemas.MALFORMED), (b"[]", schemas.MALFORMED),
                      (b'{"v":2,"client":"a","seq":1}', schemas.VERSION),
                      (b'{"v":1,"client":"a"}', schemas.INVALID),
                      (b'{"v":1,"client":"a","seq":1,"op":"jog"}', schemas.INVALID),
                      (b'{"v":1,"client":"a","seq":-1}', schemas.OUT_OF_RANGE)):
        try:
            decode_estop(bad)
        except Refusal as r:
            assert r.code == code, (bad, r.code)
        else:
            raise AssertionError(f"{bad!r} decoded")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200) | st.dictionaries(
    st.sampled_from(["v", "client", "seq", "reason", "op"]),
    st.none() | st.integers(-3, 3) | st.text(max_size=8), max_size=5).map(
        lambda d: json.dumps(d).encode()))
def test_fuzz_estop_decoding(payload: bytes) -> None:
    try:
        out = decode_estop(payload)
    except Refusal as r:
        assert r.reason
        return
    assert isinstance(out, Command) and out.op == "estop"


def test_estop_key_from_a_non_holder_past_rate_limit_and_order() -> None:
    async def body() -> None:
        async with served(TeleopSection(rate_limit_hz=1.0)) as (server, fake, endpoint):
            holder = await call(make_client, endpoint)
            other = await call(make_client, endpoint, timeout_s=2.0)
            try:
                assert (await call(holder.take)).ok
                # a non-holder's motion command is refused; its e-stop is not
                assert not (await call(other.jog, "m1_pos", 1)).ok
                replies = [await call(other.estop) for _ in range(5)]   # past 1 Hz
                assert all(r.ok for r in replies), replies
                # repeated and out-of-order sequence numbers still stop
                raw = await call(lambda: list(other.session.get(
                    names.key("palm", names.KEY_ESTOP), payload=encode_estop(other.client_id, 1),
                    timeout=2.0)))
                assert json.loads(raw[0].ok.payload.to_bytes())["ok"] is True
                bad = await call(lambda: list(other.session.get(
                    names.key("palm", names.KEY_ESTOP), payload=b'{"v":1}', timeout=2.0)))
                reply = json.loads(bad[0].ok.payload.to_bytes())
                assert reply["ok"] is False and reply["code"] == schemas.INVALID
                assert fake.estopped
                assert [c.op for c in fake.commands].count("estop") == 6
                assert server.counters["estop_key"] == 7
                assert server.refusals[schemas.INVALID] == 1
            finally:
                await call(holder.close)
                await call(other.close)
    asyncio.run(asyncio.wait_for(body(), 60))
