"""Replay check: passes on the unchanged controller, pinpoints a changed gain, handles gaps."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import free_tcp_port
from tests.record import toy
from tests.record.conftest import ToyLog
from tiltd import names
from tiltd.cli import main
from tiltd.errors import RecordError
from tiltd.record import replay
from tiltd.record.reader import read_log


def test_unchanged_controller_replays_bit_for_bit(toy_log: ToyLog) -> None:
    path = toy_log("same", n_ticks=2500)
    result = replay.check_log(str(path))
    assert result.ok and result.first is None
    assert result.ticks_checked == 2500
    assert result.state_checks == 2          # snapshots at 1 s and 2 s were compared too
    assert result.ticks_skipped == 0 and result.gaps == 0


def test_changed_gain_is_pinpointed(toy_log: ToyLog) -> None:
    path = toy_log("gain", n_ticks=1000)
    changed = toy.ToyController(kp=8.0 * (1 + 1e-12))
    result = replay.check_log(str(path), controller=changed)
    assert not result.ok
    first = result.first
    assert first is not None
    # tick 0 has zero error, so the first torque that depends on kp is at tick 1
    assert (first.tick, first.field) == (1, "outputs.commands.1.t_ff_nm")
    logged = read_log(path).topic(names.TOPIC_TICK)[1].message["outputs"]["commands"]["1"]
    assert first.logged == logged["t_ff_nm"]
    assert first.replayed != first.logged
    assert math.isclose(first.replayed, first.logged, rel_tol=1e-9)
    assert "tick 1: outputs.commands.1.t_ff_nm" in first.describe()


def test_changed_integral_gain_shows_in_outputs_not_state(toy_log: ToyLog) -> None:
    path = toy_log("ki", n_ticks=600)
    result = replay.check_log(str(path), controller=toy.ToyController(ki=2.5),
                              max_divergences=5)
    assert len(result.divergences) == 5
    assert all(d.field.startswith("outputs.commands") for d in result.divergences)


def test_gap_in_ticks_resyncs_at_the_next_state(toy_log: ToyLog) -> None:
    path = toy_log("gap", n_ticks=2200)
    ticks = [m.message for m in read_log(path).topic(names.TOPIC_TICK)]
    del ticks[300]
    result = replay.check_ticks(ticks, toy.ToyController())
    assert result.ok and result.gaps == 1
    assert result.ticks_skipped == 1000 - 301    # from the gap to the snapshot at tick 1000
    assert result.ticks_checked == 2199 - result.ticks_skipped


def test_first_difference_is_exact() -> None:
    fd = replay.first_difference
    assert fd({"a": [1.0, 2.0]}, {"a": [1.0, 2.0]}, "x") is None
    assert fd({"a": 0.0}, {"a": -0.0}, "x") == ("x.a", 0.0, -0.0)
    assert fd({"a": math.nan}, {"a": math.nan}, "x") is None
    assert fd({"a": 1}, {"a": 1.0}, "x") == ("x.a", 1, 1.0)
    assert fd({"a": 1}, {"b": 1}, "x") == ("x.a", 1, "<missing>")
    assert fd([1, 2], [1, 2, 3], "x") == ("x.length", 2, 3)
    assert fd({"p": 0.1 + 0.2}, {"p": 0.3}, "x") == ("x.p", 0.1 + 0.2, 0.3)


def test_cli_check_exit_codes(toy_log: ToyLog, capsys: pytest.CaptureFixture[str]) -> None:
    same = toy_log("cli_same", n_ticks=300)
    assert main(["replay", str(same), "--check"]) == 0
    assert "identical" in capsys.readouterr().out
    # the log says kp = 9 but the run used kp = 8: replay builds kp = 9 and must diverge
    other = toy_log("cli_other", n_ticks=300, metadata={"tiltd.config": {"toy": {"kp": 9.0}}})
    assert main(["replay", str(other), "--check"]) == 1
    out = capsys.readouterr().out
    assert "DIVERGENCE tick 1: outputs.commands.1.t_ff_nm" in out
    # an explicit factory overrides the log's
    assert main(["replay", str(other), "--check", "--controller", "nope"]) == 1
    assert "controller factory 'nope': unknown" in capsys.readouterr().err


def test_log_without_ticks_or_factory_raises(tmp_path: Path, toy_log: ToyLog) -> None:
    from tiltd.record.writer import Recorder

    empty = tmp_path / "empty.mcap"
    Recorder(empty).close()
    with pytest.raises(RecordError, match="no /tiltd/tick messages"):
        replay.check_log(str(empty))
    path = toy_log("nofactory", n_ticks=20, metadata={"tiltd.controller": {}})
    with pytest.raises(RecordError, match="no tiltd.controller metadata"):
        replay.check_log(str(path))


def test_publish_log_keeps_order_keys_and_timing(toy_log: ToyLog) -> None:
    msgs = read_log(toy_log("pub", n_ticks=500)).messages
    sent: list[tuple[str, bytes]] = []
    slept: list[float] = []
    result = replay.publish_log(msgs, lambda k, d: sent.append((k, d)), robot="r2", speed=10.0,
                                sleep=slept.append)
    expected = [m for m in msgs if m.topic in replay.PUBLISHED_TOPICS]
    assert result.published == len(sent) == len(expected)
    assert {k for k, _ in sent} == {"tiltd/r2/telemetry", "tiltd/r2/events"}
    assert [json.loads(d) for _, d in sent] == [m.message for m in
                                                sorted(expected, key=lambda m: m.t_ns)]
    # the last message is due 0.5 s of log time / 10 after the first
    assert slept and max(slept) <= 0.05 + 1e-3


def test_publish_over_loopback_zenoh(toy_log: ToyLog) -> None:
    import zenoh

    path = toy_log("zpub", n_ticks=300)
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    sub_session = zenoh.open(replay.loopback_zenoh_config(listen=[endpoint]))
    got: list[bytes] = []
    done = threading.Event()
    sub = sub_session.declare_subscriber("tiltd/palm/telemetry",
                                         lambda s: (got.append(s.payload.to_bytes()),
                                                    len(got) >= 30 and done.set()))
    try:
        result = replay.publish_file(str(path), connect=[endpoint], speed=math.inf)
        assert result.by_key["tiltd/palm/telemetry"] == 30
        assert done.wait(10.0), f"received {len(got)} of 30"
        assert json.loads(got[0])["t_ns"] == 0
    finally:
        sub.undeclare()
        sub_session.close()
    time.sleep(0)


def test_every_rotated_file_replays_from_its_first_snapshot(tmp_path: Path) -> None:
    from tiltd.config import RecordSection
    from tiltd.record.writer import Recorder

    rec = Recorder(tmp_path / "rot.mcap", RecordSection(rotate_mb=0.15, chunk_size=16384),
                   metadata={"tiltd.controller": {"factory": "toy"}})
    run = toy.ToyRun(rec)
    for k in range(3000):
        run.tick(k * 1_000_000)
        if k % 20 == 0:
            time.sleep(0.002)       # let the writer keep up, flush and rotate as ticks go on
    files = rec.close().files
    assert len(files) >= 2
    checked = 0
    for path in files:
        result = replay.check_log(str(path))
        assert result.ok, (path, result.first, result.ticks_checked)
        checked += result.ticks_checked + result.ticks_skipped
    assert checked == 3000
