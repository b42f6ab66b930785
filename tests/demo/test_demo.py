"""The main job through the real daemon (MotorBus on the virtual CAN bus, emulated firmware,
MuJoCo palm, pick controller, recorder) in lockstep, against the direct harness.

One ``tiltd demo --lockstep --json`` subprocess (``python -m tiltd``) per module gives the
summary and the log; the direct harness ``run_pick`` runs the same scenario. Both paths must agree: on the outcome, and on
the end-of-tilt error against ground truth within a few ms. Success itself is asserted only
where the direct harness succeeds.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import free_tcp_port
from tiltd import names
from tiltd.config import load_config
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario
from tiltd.record.reader import read_log
from tiltd_sim.campaign import run_pick
from tiltd_sim.demo import run_demo

SUMMARY_KEYS = {"success", "final_phase", "phase_start_s", "phase_durations_s",
                "max_torque_nm", "max_torque_tilt_nm", "tilt_updates", "eot_detected_s",
                "eot_truth_s", "eot_error_ms", "eot_reason", "log_path", "mode", "object",
                "exit_code", "finished", "loop"}
EOT_AGREEMENT_MS = 5.0
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def direct() -> dict[str, Any]:
    return run_pick(load_robot("default"), load_scenario("yoga-90"))


def demo_cli(tmp: Path, *flags: str) -> tuple[int, dict[str, Any], str]:
    """``python -m tiltd demo FLAGS --json`` in ``tmp`` (own zenoh port, log under ``tmp``):
    exit code, summary ({} if none was written), output."""
    out = tmp / "summary.json"
    cmd = [sys.executable, "-m", "tiltd", "demo", *flags, "--json", str(out),
           "--set", f'zenoh.listen=["tcp/127.0.0.1:{free_tcp_port()}"]',
           "--set", f'record.dir="{tmp / "logs"}"']
    env = {k: v for k, v in os.environ.items() if not k.startswith("TILTD_")}
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600,
                          cwd=tmp, env=env)
    summary = json.loads(out.read_text()) if out.exists() else {}
    return proc.returncode, summary, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, dict[str, Any], str, Path]:
    tmp = tmp_path_factory.mktemp("demo")
    return (*demo_cli(tmp, "--lockstep"), tmp)


def test_cli_writes_the_summary_and_exit_code_follows_success(cli_run: Any) -> None:
    code, summary, output, _ = cli_run
    assert summary, output
    assert SUMMARY_KEYS <= set(summary), sorted(SUMMARY_KEYS - set(summary))
    assert code == (0 if summary["success"] else 1), output
    assert ("SUCCESS" if summary["success"] else "FAILED") in output
    assert summary["exit_code"] == 0 and summary["error"] is None   # the daemon itself ran fine
    assert summary["lockstep"] and summary["object"] == "yoga-block"
    assert summary["timing"]["simulator"] == "lockstep, in the daemon's process"
    assert summary["log_path"] and summary["log_path"] in output


def test_the_pick_went_through_the_phases_on_the_daemon(cli_run: Any) -> None:
    _, s, output, _ = cli_run
    assert list(s["phase_start_s"])[:3] == ["slam", "tilt", "tuck"], output
    assert s["eot_reason"].startswith("end of tilt"), s["eot_reason"]
    assert s["tilt_updates"] > 100
    assert all(0.0 < v <= 6.9 for v in s["max_torque_nm"].values()), s["max_torque_nm"]
    assert s["loop"]["overruns"] == 0


def test_daemon_and_direct_harness_agree(cli_run: Any, direct: dict[str, Any]) -> None:
    _, s, _, _ = cli_run
    assert s["success"] == direct["success"], (s["last_event"], direct["events"][-1])
    assert s["final_phase"] == direct["final_phase"]
    assert not math.isnan(direct["eot_error_ms"]) and s["eot_error_ms"] is not None
    assert abs(s["eot_error_ms"] - direct["eot_error_ms"]) <= EOT_AGREEMENT_MS, (
        s["eot_error_ms"], direct["eot_error_ms"])
    assert abs(s["eot_error_ms"]) <= 50.0
    if direct["success"]:
        assert s["success"] and s["finished"] == "held"
    else:
        assert not s["success"]


def test_the_log_has_ticks_truth_and_the_outcome(cli_run: Any) -> None:
    _, s, _, tmp = cli_run
    path = Path(s["log_path"])
    if not path.is_absolute():
        path = tmp / path
    log = read_log(path, topics=[names.TOPIC_TRUTH, names.TOPIC_TICK])
    assert log.complete, log.error
    truth = log.topic(names.TOPIC_TRUTH)
    assert len(truth) > 100                       # the recorder plug-in's 50 Hz truth
    assert {"theta_rad", "delta_m", "force_c_n", "object_com_m", "t_ns"} <= set(
        truth[-1].message)
    ticks = log.topic(names.TOPIC_TICK)
    assert len(ticks) >= s["loop"]["ticks"] - 1
    outcome = log.metadata_json("tiltd.outcome")
    assert outcome is not None and outcome["exit"]["reason"].startswith("demo: ")


def test_run_demo_reports_a_pick_cut_short_as_failure(tmp_path: Path) -> None:
    cfg = load_config(environ={}, overrides=["zenoh.enabled=false", "record.enabled=false"])
    s = run_demo(cfg, lockstep=True, mode="motion", max_pick_s=0.5, timeout_s=120,
                 json_path=tmp_path / "s.json")
    assert not s["success"]
    assert s["finished"].startswith("timeout: pick not over after 0.5 s")
    assert s["mode"] == "motion"                  # the daemon ran the requested tilt mode
    assert s["final_phase"] == "slam" and s["log_path"] is None
    assert s["motors_stopped"]
    assert json.loads((tmp_path / "s.json").read_text())["success"] is False


def test_a_loop_that_never_gets_steady_ends_the_demo_on_the_timeout() -> None:
    from tiltd_sim.demo import DemoWatch

    stops: list[str] = []
    loop = types.SimpleNamespace(steady=asyncio.Event(), request_stop=stops.append,
                                 submit_command=lambda c: stops.append(f"submitted {c}"))
    daemon = types.SimpleNamespace(loop=loop, stop_reason="")
    watch = DemoWatch(hold_s=1.0, timeout_s=0.05, max_pick_s=40.0)

    async def main() -> None:
        await asyncio.wait_for(watch.task(daemon), 10)  # type: ignore[arg-type]

    asyncio.run(main())
    assert watch.finished.startswith("timeout: the loop was not steady")
    assert stops == [f"demo: {watch.finished}"] and daemon.stop_reason == stops[0]


@pytest.mark.parametrize(("detail", "suffix"), [
    ("11 consecutive overruns", ": the loop did not keep 1000 Hz"),
    ("deadman: no heartbeat for 0.5 s", "")])
def test_a_protective_stop_ends_the_demo_with_its_reason(detail: str, suffix: str) -> None:
    from tiltd.runtime.scheduler import LoopEvent
    from tiltd_sim.demo import DemoWatch
    from tiltd_sim.observer import PickObserver

    stops: list[str] = []
    loop = types.SimpleNamespace(protective=True, stop_requested=False,
                                 events=[LoopEvent(5, "protective_stop", detail)],
                                 stats=types.SimpleNamespace(rate_hz=1000),
                                 request_stop=stops.append)
    daemon = types.SimpleNamespace(loop=loop, stop_reason="")
    watch = DemoWatch(hold_s=1.0, timeout_s=60.0, max_pick_s=40.0)
    watch.daemon = daemon  # type: ignore[assignment]
    watch.observer = PickObserver((1, 2), 0.7, 0.003, 0.01)
    watch.submitted_t_ns = 0
    record = types.SimpleNamespace(tick=3, wake_ns=3_000_000, motors={},
                                   outputs=types.SimpleNamespace(phase="protective_stop",
                                                                 events=()))
    watch.on_tick(record)  # type: ignore[arg-type]
    assert watch.finished == f"protective stop ({detail}){suffix}"
    assert stops == [f"demo: {watch.finished}"]
    watch.on_tick(record)  # type: ignore[arg-type]
    assert len(stops) == 1                        # once finished, the sink stays quiet


def test_the_simulator_gets_its_own_protective_stop() -> None:
    from tiltd.config import overrun_limit
    from tiltd_sim.demo import demo_config

    cfg = load_config(environ={})
    robot_limit = cfg.control.max_consecutive_overruns
    assert overrun_limit(cfg) == cfg.sim.max_consecutive_overruns > robot_limit
    assert overrun_limit(demo_config(cfg, strict_timing=True)) == robot_limit
    hw = load_config(environ={}, overrides=["sim.enabled=false", 'can.interface="socketcan"',
                                            'can.channel="can0"'])
    assert overrun_limit(hw) == robot_limit


def test_the_paced_demo_runs_the_loop_with_the_robots_real_time_settings() -> None:
    from tiltd_sim.demo import demo_config

    cfg = load_config(environ={})
    assert not cfg.realtime.sched_fifo and cfg.realtime.switch_interval_us == 0
    paced = demo_config(cfg)
    assert paced.realtime.sched_fifo and paced.realtime.switch_interval_us == 100
    assert paced.realtime.priority == cfg.realtime.priority
    assert demo_config(cfg, realtime=False).realtime == cfg.realtime
    assert demo_config(cfg, lockstep=True).realtime == cfg.realtime     # virtual time
    mine = load_config(environ={}, overrides=["realtime.switch_interval_us=250"])
    assert demo_config(mine).realtime.switch_interval_us == 250


def test_on_the_paced_simulator_a_never_steady_loop_still_gets_its_pick(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import tiltd_sim.demo as demo_mod
    from tiltd_sim.demo import DemoWatch, demo_config

    monkeypatch.setattr(demo_mod, "STEADY_WAIT_S", 0.05)
    monkeypatch.setattr(DemoWatch, "_setup", lambda self, daemon: None)
    cfg = demo_config(load_config(environ={}))
    sent: list[str] = []
    loop = types.SimpleNamespace(steady=asyncio.Event(), request_stop=sent.append,
                                 submit_command=lambda c: sent.append(f"submitted {c}"),
                                 max_consecutive_overruns=cfg.control.max_consecutive_overruns)
    daemon = types.SimpleNamespace(loop=loop, stop_reason="", cfg=cfg,
                                   clock=types.SimpleNamespace(now_ns=lambda: 5))
    watch = DemoWatch(hold_s=1.0, timeout_s=0.3, max_pick_s=40.0)

    async def main() -> None:
        await asyncio.wait_for(watch.task(daemon), 10)  # type: ignore[arg-type]

    asyncio.run(main())
    assert sent[0] == "submitted pick" and watch.steady_at_pick is False
    assert watch.finished == "timeout: 0.3 s wall clock"


def test_the_main_job_paced_by_the_wall_clock_picks(tmp_path: Path) -> None:
    """``tiltd demo`` as the README's first command runs it: the simulator paced by the wall
    clock (its figures against 1 kHz are in the summary; speed itself is a benchmark's, and
    so is the paced pick's success rate: ``bench/bench_demo.py``). On a machine too busy for
    the simulator's process to answer in time the run ends in the fault's safe stop, which the
    summary says; otherwise it picks."""
    code, s, output = demo_cli(tmp_path)
    assert s, output
    assert not s["lockstep"]
    assert list(s["phase_start_s"])[:2] == ["slam", "tilt"], output
    assert s["timing"]["protective_stop_after"] == 1000
    assert s["timing"]["robot_protective_stop_after"] == 10
    # the simulator in its own process by default, answering with the bus's wire time
    assert s["timing"]["simulator"] == "own process, shared memory, wire time at 1000000 bit/s"
    assert "leaked" not in output                 # nothing left for nanobind at shutdown
    if not s["success"]:
        # only the machine's timing may end it: replies the simulator sent too late
        assert code == 1 and "missed" in (s["error"] or ""), output
        assert s["motors_stopped"] and s["bus"]["missed"] > 0, output
        return
    assert code == 0, output
    assert s["finished"] == "held" and list(s["phase_start_s"])[:4] == [
        "slam", "tilt", "tuck", "lift"]
    assert s["eot_reason"].startswith("end of tilt")
    assert s["loop"]["ticks"] > 10_000 and s["motors_stopped"]
