"""Recording plugged into ``tiltd run`` (attach), the TickRecord conversion, hold replay."""

from __future__ import annotations

import asyncio
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from tiltd import names
from tiltd.app import build_daemon
from tiltd.motor.codec.types import MotorCommand
from tiltd.record import replay, schemas
from tiltd.record import service as record_service
from tiltd.record.convert import TickConverter, loop_event_message, to_jsonable
from tiltd.record.info import log_info
from tiltd.record.reader import read_log
from tiltd.record.service import HoldReplay, hold_replay_controller
from tiltd_sim.deploy import build_motors as sim_deploy


def _run_daemon_no_log(tmp_path: Path, *extra: str) -> Any:
    """The in-process run of ``_run_daemon`` without looking for a log; returns the daemon."""
    from tiltd.config import load_config

    cfg = load_config(None, environ={}, overrides=[
        "sim.lockstep=true", 'sim.plant="inertia"', "zenoh.enabled=false",
        f'record.dir="{tmp_path / "logs"}"', *extra])
    d = build_daemon(cfg, install_signals=False, deploy=sim_deploy,
                     parts=(record_service.attach,))
    code = asyncio.run(asyncio.wait_for(d.run(0.05), 60.0))
    assert code == 0, d.error
    assert getattr(d, "recorder", None) is None
    return d


def _run_daemon(tmp_path: Path, *extra: str, duration_s: float = 0.2,
                expect_ok: bool = True) -> Path:
    """``tiltd run`` in this process, lockstep, the inertia plant, and of the plug-ins only
    recording: the daemon's own hold controller, whatever state the pick's code is in."""
    from tiltd.config import load_config

    overrides = ["sim.lockstep=true", 'sim.plant="inertia"', "zenoh.enabled=false",
                 f'record.dir="{tmp_path / "logs"}"', *extra]
    cfg = load_config(None, environ={}, overrides=overrides)
    d = build_daemon(cfg, install_signals=False, deploy=sim_deploy,
                     parts=(record_service.attach,))

    async def run() -> int:
        return await asyncio.wait_for(d.run(duration_s), 60.0)

    code = asyncio.run(run())
    assert (code == 0) == expect_ok, d.error
    (path,) = (tmp_path / "logs").glob("tiltd-*.mcap")
    return path


def test_tiltd_run_records_a_log_that_replays_exactly(tmp_path: Path) -> None:
    path = _run_daemon(tmp_path, "control.hold_kp=80.0", duration_s=1.0)
    info = log_info(path)
    assert info.complete and info.dropped == 0
    counts = {t.topic: t.messages for t in info.topics}
    n_ticks = counts[names.TOPIC_TICK]
    assert n_ticks > 300
    assert counts[names.TOPIC_MOTOR_CMD] == counts[names.TOPIC_MOTOR_STATE] == n_ticks
    log = read_log(path)
    assert log.metadata["tiltd.controller"] == {
        "factory": "hold",
        "class": "tiltd.runtime.controller.HoldController"}
    # raw frames: each tick's 2 commands and 2 replies (start-up frames come with tick 0,
    # the stop's after the last tick)
    raw = log.topic(names.TOPIC_CAN_RAW)
    assert len(raw) == n_ticks + 1
    mid = raw[n_ticks // 2].message
    assert sorted((f["dir"], f["arbitration_id"]) for f in mid["frames"]) == [
        ("rx", 0), ("rx", 0), ("tx", 1), ("tx", 2)]
    assert all(len(f["data_hex"]) in (12, 16) for f in mid["frames"])
    assert log.metadata_json("tiltd.config")["control"]["hold_kp"] == 80.0
    assert "config.toml" in log.attachments
    assert any(n.startswith("firmware_profiles/") for n in log.attachments)
    outcome = log.metadata_json("tiltd.outcome")
    assert outcome["exit"]["error"] is None and outcome["ticks"] == n_ticks
    kinds = [m.message["kind"] for m in log.topic(names.TOPIC_EVENTS)]
    assert "stopping" in kinds and "stopped" in kinds
    ticks = [m.message["tick"] for m in log.topic(names.TOPIC_TICK)]
    assert ticks == list(range(n_ticks))
    # the Foxglove scene from the robot description: /tf at 50 Hz, /scene at 10 Hz
    tfs, scenes = log.topic(names.TOPIC_TF), log.topic(names.TOPIC_SCENE)
    assert len(tfs) == (n_ticks + 19) // 20 and len(scenes) == (n_ticks + 99) // 100
    schemas.validate("foxglove.FrameTransforms", tfs[0].message)
    schemas.validate("foxglove.SceneUpdate", scenes[0].message)
    (linkage,) = scenes[0].message["entities"][0]["lines"]
    first, last = linkage["points"][0], linkage["points"][-1]
    assert first == last                     # the parallelogram O-J-P-K closes
    assert tfs[0].message["transforms"][0]["child_frame_id"] == "palm"

    # the state tap logs the controller state on the first tick and every second
    with_state = [m.message["tick"] for m in log.topic(names.TOPIC_TICK) if "state" in m.message]
    assert with_state[:2] == [0, 1000]
    result = replay.check_log(str(path))             # factory and gains from the log
    assert result.ok and result.ticks_checked == n_ticks
    assert result.state_checks == len(with_state) - 1 >= 1
    changed = replay.check_log(str(path), controller=HoldReplay(kp=100.0, kd=2.4))
    assert changed.first is not None
    assert (changed.first.tick, changed.first.field) == (0, "outputs.commands.1.kp")
    assert (changed.first.logged, changed.first.replayed) == (80.0, 100.0)


def test_a_failed_run_logs_the_fault_and_its_outcome(tmp_path: Path) -> None:
    path = _run_daemon(tmp_path, "sim.fault_motor=2", "sim.fault_after_s=0.1", duration_s=1.0,
                       expect_ok=False)
    log = read_log(path)
    assert log.complete
    (fault,) = log.topic(names.TOPIC_FAULTS)
    assert fault.message["source"] == "daemon" and fault.message["kind"] == "MotorFault"
    assert "MotorFault" in log.metadata_json("tiltd.outcome")["exit"]["error"]


def test_the_tiltd_run_command_leaves_a_complete_log(tmp_path: Path, monkeypatch: Any) -> None:
    # the real command line (in this process), with only the record plug-in so that the
    # other plug-ins' state of the day does not decide this test
    import tiltd.app
    from tiltd.cli import main

    monkeypatch.setattr(tiltd.app, "daemon_parts", lambda: (record_service.attach,))
    monkeypatch.delenv("TILTD_CONFIG", raising=False)
    code = main(["run", "--duration", "0.1", "--lockstep", "--set", "zenoh.enabled=false",
                 "--set", 'sim.plant="inertia"', "--set", f"record.dir={tmp_path / 'logs'}"])
    assert code == 0
    (path,) = (tmp_path / "logs").glob("tiltd-*.mcap")
    info = log_info(path)
    assert info.complete and info.dropped == 0
    assert {"tiltd.config", "tiltd.run", "tiltd.outcome"} <= set(info.metadata)
    assert "config.toml" in info.attachments


def test_record_disabled_writes_nothing(tmp_path: Path) -> None:
    _run_daemon_no_log(tmp_path, "record.enabled=false")
    assert not (tmp_path / "logs").exists()


def test_tick_conversion_of_a_tick_record() -> None:
    state = SimpleNamespace(motor_id=1, q_rad=0.5, dq_rad_s=0.0, tau_nm=1.25,
                            temperature_c=None, error_code=None, t_ns=7, missed=0)
    outputs = SimpleNamespace(
        phase="tilt", commands={1: MotorCommand(p_rad=0.5, kp=10.0)},
        to_dict=lambda: {"phase": "tilt", "estimate": {"theta_rad": 0.2, "delta_m": 0.01},
                         "events": [{"kind": "command", "phase": "tilt"}]})
    record = SimpleNamespace(tick=3, deadline_ns=3_000_000, wake_ns=3_000_050,
                             motors={1: state}, sent={1: MotorCommand(t_ff_nm=0.1)},
                             commands=outputs.commands, inputs={"t_ns": 3_000_000, "x": (1, 2)},
                             outputs=outputs, mode="running")
    conv = TickConverter()
    items = conv.tick_messages(record)
    topics = [t for t, _, _ in items]
    assert topics == [names.TOPIC_TICK, names.TOPIC_MOTOR_CMD, names.TOPIC_MOTOR_STATE,
                      names.TOPIC_ESTIMATE, names.TOPIC_EVENTS, names.TOPIC_EVENTS]
    tick = items[0][2]
    assert tick["inputs"] == {"t_ns": 3_000_000, "x": [1, 2]}
    assert tick["timing"] == {"wake_late_ns": 50} and tick["mode"] == "running"
    assert items[1][2]["commands"][0]["t_ff_nm"] == 0.1
    assert items[2][2]["states"][0]["tau_nm"] == 1.25
    assert items[3][2] == {"t_ns": 3_000_000, "theta_rad": 0.2, "delta_m": 0.01}
    assert items[4][2]["kind"] == "phase" and items[5][2]["kind"] == "command"
    # no phase event on the next tick in the same phase
    assert [t for t, _, _ in conv.tick_messages(record)].count(names.TOPIC_EVENTS) == 1
    ev = loop_event_message(SimpleNamespace(t_ns=5, kind="protective_stop", detail="x"))
    assert ev == (names.TOPIC_EVENTS, 5, {"t_ns": 5, "kind": "protective_stop",
                                          "detail": {"text": "x"}})
    assert to_jsonable({1: (2.5,), "o": object}) == {"1": [2.5], "o": str(object)}


def test_hold_replay_factory_reads_the_logged_gains() -> None:
    ctl = hold_replay_controller({"control": {"hold_kp": 55.0, "hold_kd": 1.5}})
    inputs = ctl.inputs_from_dict({"t_ns": 0, "motors": {"1": {"q_rad": 0.25}}, "command": None})
    state = ctl.initial_state(inputs)
    _, out = ctl.step(state, inputs)
    assert out.commands[1] == MotorCommand(p_rad=0.25, kp=55.0, kd=1.5)
    assert ctl.state_from_dict(to_jsonable(state)) == state


def test_replay_sim_reruns_a_lockstep_run_identically(tmp_path: Path) -> None:
    from tiltd.cli import main
    from tiltd_sim.simreplay import replay_in_sim

    path = _run_daemon(tmp_path)
    out = tmp_path / "rerun.mcap"
    cmp = replay_in_sim(path, out)
    assert out.is_file() and cmp.sim_path == str(out)
    assert cmp.ticks_sim == cmp.ticks_logged == cmp.ticks_compared > 300
    assert cmp.same_outcome and cmp.phases_sim == ["hold"]
    assert cmp.max_dq_rad == {1: 0.0, 2: 0.0} and cmp.max_dtau_nm == {1: 0.0, 2: 0.0}
    # the rerun's log replays through the controller check too
    assert replay.check_log(str(out)).ok
    assert main(["replay", str(path), "--sim", "--tolerance-rad", "0"]) == 0


def test_command_replayer_feeds_logged_commands_by_tick() -> None:
    from tiltd_sim.simreplay import _CommandReplayer

    seen: list[object] = []

    class Inner:
        def make_inputs(self, t_ns: int, motors: object, command: object) -> int:
            seen.append(command)
            return t_ns

        def command_from_dict(self, d: dict[str, object]) -> tuple[str, object]:
            return ("cmd", d["op"])

    stops: list[str] = []
    daemon = SimpleNamespace(loop=SimpleNamespace(request_stop=stops.append))
    wrapper = _CommandReplayer(Inner(), {1: {"op": "jog"}, 3: {"op": "tilt"}}, 2, daemon)
    for k in range(4):
        wrapper.make_inputs(k, {}, "live")
    assert seen == ["live", ("cmd", "jog"), "live", ("cmd", "tilt")]
    assert wrapper.replayed == 2 and stops == ["replay: the log stopped here"]


def test_config_from_dict_round_trips() -> None:
    from dataclasses import replace

    from tiltd.config import DaemonConfig
    from tiltd.record.service import config_from_dict

    cfg = DaemonConfig()
    cfg = replace(cfg, control=replace(cfg.control, hold_kp=55.0),
                  realtime=replace(cfg.realtime, cpu_affinity=(1,)))
    assert config_from_dict(cfg.to_dict()) == cfg


def test_plugin_replay_factory_rebuilds_the_plugged_controller(tmp_path: Path,
                                                               monkeypatch: Any) -> None:
    from tests.record import toy_plugin
    from tests.record.toy import ToyController, ToyRun
    from tiltd.config import DaemonConfig
    from tiltd.record import service as record_attach
    from tiltd.record.writer import Recorder

    monkeypatch.setattr(record_attach, "attach_pick", toy_plugin.attach)
    assert record_attach.replay_factory_of(ToyController()) == record_attach.PLUGIN_FACTORY
    config = DaemonConfig().to_dict()
    config["control"]["hold_kp"] = 80.0
    paths = {}
    for name, kp_logged in (("same", 80.0), ("changed", 90.0)):
        config["control"]["hold_kp"] = kp_logged
        path = tmp_path / f"{name}.mcap"
        rec = Recorder(path, metadata={"tiltd.config": config, "tiltd.controller": {
            "factory": record_attach.PLUGIN_FACTORY}})
        run = ToyRun(rec, ToyController(kp=8.0))
        for k in range(400):
            run.tick(k * 1_000_000)
        rec.close()
        paths[name] = path
    assert replay.check_log(str(paths["same"])).ok
    changed = replay.check_log(str(paths["changed"]))
    assert changed.first is not None and changed.first.field == "outputs.commands.1.t_ff_nm"


def test_scene_with_object_supports_and_truth() -> None:
    import math

    from tiltd.model.robot import load_robot
    from tiltd.record.convert import SceneConverter

    scene = SceneConverter(load_robot("default"), object_outline_m=[(0, 0), (0.2, 0), (0.2, 0.1)],
                           support_angle_rad=math.radians(61.0))
    motors = {1: SimpleNamespace(q_rad=0.0), 2: SimpleNamespace(q_rad=0.3)}
    items = scene.messages(5, 0, motors)
    assert [t for t, _, _ in items] == [names.TOPIC_TF, names.TOPIC_SCENE]
    entities = {e["id"]: e for e in items[1][2]["entities"]}
    assert set(entities) == {"linkage", "effector", "object", "table", "wall"}
    obj = entities["object"]["lines"][0]["points"]
    assert obj[0] == obj[-1] and len(obj) == 4 and entities["object"]["frame_id"] == "object"
    wall_end = entities["wall"]["lines"][0]["points"][1]
    assert math.degrees(math.atan2(wall_end["z"], wall_end["x"])) == pytest.approx(61.0)
    schemas.validate("foxglove.SceneUpdate", items[1][2])
    truth = scene.truth_messages(7, {"theta_rad": 0.2, "delta_m": math.nan}, (0.01, 0.0, 0.2))
    assert truth[0][:2] == (names.TOPIC_TRUTH, 7) and truth[0][2]["theta_rad"] == 0.2
    assert truth[1][2]["transforms"][0]["child_frame_id"] == "object"
    schemas.validate("tiltd.Truth.v1", truth[0][2])
    schemas.validate("foxglove.FrameTransforms", truth[1][2])
    assert scene.messages(5, 7, motors) == []      # neither a /tf nor a /scene tick
