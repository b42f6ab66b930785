"""Pure parts: decoding, rate limits, arbitration, deadman state machine."""

from __future__ import annotations

import json

import pytest

from tiltd.teleop import schemas
from tiltd.teleop.arbitration import Arbiter
from tiltd.teleop.deadman import Deadman, DeadmanState
from tiltd.teleop.ratelimit import RateLimiter
from tiltd.teleop.schemas import Refusal, Reply, decode_command, encode_command

MS = 1_000_000


def test_decode_every_op() -> None:
    for op in schemas.OPS:
        fields = {"phase": {"phase": "tilt"}, "jog": {"axis": "m1_pos", "dir": -1}}.get(op, {})
        cmd = decode_command(encode_command("op-1", 7, op, **fields))
        assert (cmd.client, cmd.seq, cmd.op) == ("op-1", 7, op)
    cmd = decode_command(encode_command("a", 1, "jog", axis="m2_torque", dir=-1, steps=2),
                         jog_m2_torque_nm=0.1)
    assert cmd.delta == pytest.approx(-0.2) and cmd.axis == "m2_torque"
    assert decode_command(encode_command("a", 1, "mode", mode="pos_pos")).mode == "pos_pos"
    assert decode_command(encode_command("a", 1, "mode")).mode is None
    assert set(cmd.to_dict()) >= {"client", "seq", "op", "delta"}


@pytest.mark.parametrize("payload, code, needle", [
    (b"", schemas.MALFORMED, "not JSON"),
    (b"{", schemas.MALFORMED, "not JSON"),
    (b'"abort"', schemas.MALFORMED, "object"),
    (b"x" * 5000, schemas.MALFORMED, "exceeds"),
    (b'{"v":1,"client":"a","seq":1}', schemas.INVALID, "op"),
    (b'{"v":1,"client":"a b","seq":1,"op":"abort"}', schemas.INVALID, "client"),
    (b'{"v":1,"client":"a","seq":-1,"op":"abort"}', schemas.OUT_OF_RANGE, "seq"),
    (b'{"v":1,"client":"a","seq":1.5,"op":"abort"}', schemas.INVALID, "seq"),
    (b'{"v":1,"client":"a","seq":1,"op":"jog","axis":"m1_pos"}', schemas.INVALID, "dir"),
    (b'{"v":1,"client":"a","seq":1,"op":"jog","axis":"m1_pos","dir":5}', schemas.OUT_OF_RANGE,
     "dir"),
    (b'{"v":1,"client":"a","seq":1,"op":"jog","axis":"m3","dir":1}', schemas.INVALID, "axis"),
    (b'{"v":1,"client":"a","seq":1,"op":"phase"}', schemas.INVALID, "phase"),
    (b'{"v":1,"client":"a","seq":1,"op":"phase","phase":"Tilt!"}', schemas.INVALID, "phase"),
    (b'{"v":1,"client":"a","seq":1,"op":"abort","dir":1}', schemas.INVALID, ""),
    (b'{"v":1,"client":"a","seq":1,"op":"abort","x":1}', schemas.INVALID, "x"),
    (b'{"v":"1","client":"a","seq":1,"op":"abort"}', schemas.VERSION, "version"),
    (b'{"client":"a","seq":1,"op":"abort"}', schemas.INVALID, "v"),
    (b'{"v":1,"client":"a","seq":1,"op":"fly"}', schemas.UNKNOWN_OP, "fly"),
])
def test_refusals_name_the_problem(payload: bytes, code: str, needle: str) -> None:
    with pytest.raises(Refusal) as info:
        decode_command(payload)
    assert info.value.code == code
    assert needle in info.value.reason


def test_refusal_keeps_ids_when_readable() -> None:
    with pytest.raises(Refusal) as info:
        decode_command(b'{"v":1,"client":"op-9","seq":4,"op":"jog","axis":"m1_pos"}')
    assert (info.value.client, info.value.seq) == ("op-9", 4)


def test_reply_round_trip() -> None:
    r = Reply.refuse("nope", schemas.NOT_HOLDER, {"holder": "b"})
    back = Reply.from_json(r.to_json("a", 3))
    assert back == r
    assert json.loads(Reply.ack().to_json(None, None))["ok"] is True


def test_rate_limiter_refills_per_sender() -> None:
    rl = RateLimiter(rate_hz=10, burst=2)
    assert rl.allow("a", 0) and rl.allow("a", 0) and not rl.allow("a", 0)
    assert rl.allow("b", 0)
    assert not rl.allow("a", 50 * MS)   # half a token
    assert rl.allow("a", 100 * MS)      # one token after 0.1 s
    assert not rl.allow("a", 100 * MS)
    assert rl.allow("a", 10_000 * MS) and rl.allow("a", 10_000 * MS)
    assert not rl.allow("a", 10_000 * MS)  # refill capped at burst
    small = RateLimiter(rate_hz=1, max_senders=3)
    for s in "wxyz":
        small.allow(s, 0)
    assert len(small) == 3


def test_arbiter_take_release_expiry() -> None:
    arb = Arbiter(expiry_s=1.0)
    assert arb.take("a", 0)[0]
    ta = arb.token(0)
    ok, why = arb.take("b", 0)
    assert not ok and "a" in why
    assert not arb.check("a", 900 * MS)                # the name alone is not the holder
    assert arb.check("a", 900 * MS, ta) and not arb.check("b", 900 * MS, ta)
    assert not arb.take("b", 1800 * MS)[0]           # lease refreshed at 0.9 s
    assert arb.holder(2000 * MS) is None               # expired 1 s after the last command
    assert arb.take("b", 2000 * MS)[0]
    tb = arb.token(2000 * MS)
    assert tb != ta
    assert not arb.release("a", 2000 * MS, ta)[0] and not arb.release("b", 2000 * MS)[0]
    assert arb.release("b", 2000 * MS, tb)[0] and arb.holder(2000 * MS) is None
    arb.take("c", 0)
    assert arb.revoke() == "c" and arb.holder(0) is None


def test_deadman_levels() -> None:
    dm = Deadman(timeout_s=0.5, stop_s=2.0)
    assert dm.poll(10_000 * MS) is None                # idle: nothing
    dm.arm("a", 0)
    assert dm.poll(400 * MS) is None
    assert dm.beat("b", 400 * MS) is None              # not the holder: ignored
    assert dm.poll(501 * MS) is DeadmanState.PROTECTIVE
    assert dm.poll(600 * MS) is None
    assert dm.beat("a", 700 * MS) is DeadmanState.ARMED  # heartbeat back: re-armed
    assert dm.poll(1100 * MS) is None
    assert dm.poll(1201 * MS) is DeadmanState.PROTECTIVE
    assert dm.poll(2701 * MS) is DeadmanState.STOPPED
    assert dm.beat("a", 2800 * MS) is None and dm.state is DeadmanState.STOPPED
    dm.arm("a", 3000 * MS)
    assert dm.vanished("a") is DeadmanState.PROTECTIVE and dm.trips == 3
    assert dm.vanished("a") is None
    with pytest.raises(ValueError):
        Deadman(1.0, 0.5)
