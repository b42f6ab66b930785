"""Reports (table and plots) and the log CLI (info, recover) on toy runs."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest

from tests.record.conftest import ToyLog
from tiltd import names
from tiltd.cli import main
from tiltd.record import report
from tiltd.record.reader import read_log

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _max_tau(path: Path, motor_id: int) -> float:
    return max(abs(s["tau_nm"]) for m in read_log(path).topic(names.TOPIC_MOTOR_STATE)
               for s in m.message["states"] if s["motor_id"] == motor_id)


def test_results_table_groups_runs_like_the_paper(toy_log: ToyLog) -> None:
    from tests.record.toy import ToyController

    motion = {"tiltd.run": {"object": "yoga", "tilt_control": "motion"}}
    force = {"tiltd.run": {"object": "yoga", "tilt_control": "motion-force"}}
    paths = [toy_log("m1", 700, metadata=motion),
             toy_log("m2", 700, ToyController(kp=12.0), metadata=motion, success=False),
             toy_log("m3", 900, ToyController(kp=10.0), metadata=motion),
             toy_log("f1", 600, metadata=force)]
    runs = [report.summarise_run(p) for p in paths]
    rows = report.results_table(runs)
    assert [(r.object, r.tilt_control, r.successes, r.trials) for r in rows] == [
        ("yoga", "motion", 2, 3), ("yoga", "motion-force", 1, 1)]
    taus = [_max_tau(p, 1) for p in paths[:3]]
    assert rows[0].max_tau_mean_nm[1] == pytest.approx(statistics.fmean(taus))
    assert rows[0].max_tau_sd_nm[1] == pytest.approx(statistics.stdev(taus))
    assert rows[1].max_tau_sd_nm[2] == 0.0
    # commands: accepted teleop commands (one every 100 ticks at tick 50, 150, ...)
    assert [r.commands for r in runs] == [7, 7, 9, 6]
    # teleop commands at ticks 50, 150, ...; the toy's tilt phase is ticks 250..499
    assert [r.commands_tilt for r in runs] == [3, 3, 3, 3]
    assert rows[0].commands_tilt_mean == 3.0
    assert len(runs[0].tau_at_command_nm[1]) == 7
    assert [p for p, _, _ in runs[0].phases] == ["approach", "tilt", "tuck"]
    text = report.format_table(rows)
    assert "2/3" in text and "motion-force" in text


def test_plots_are_written(toy_log: ToyLog, tmp_path: Path) -> None:
    runs = [report.summarise_run(toy_log("p1", 800)), report.summarise_run(toy_log("p2", 500))]
    paths = report.plot_runs(runs, tmp_path / "plots")
    assert [p.name for p in paths] == ["torque_vs_command.png", "torque_vs_time.png",
                                       "phase_timeline.png", "theta_delta_path.png"]
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000


def test_cli_report_json_and_plots(toy_log: ToyLog, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = toy_log("r", 400, metadata={"tiltd.run": {"object": "box", "tilt_control": "motion"}})
    assert main(["report", str(path), "--json", "--plot", str(tmp_path / "pl")]) == 0
    out = capsys.readouterr().out
    rows = json.loads(out[: out.rindex("}") + 1])["rows"]
    assert rows[0]["object"] == "box" and rows[0]["successes"] == 1
    assert (tmp_path / "pl" / "phase_timeline.png").exists()


def test_cli_info_and_recover(toy_log: ToyLog, tmp_path: Path,
                              capsys: pytest.CaptureFixture[str]) -> None:
    path = toy_log("i", 500, chunk_size=4096, validate=True)   # every toy message checked
    assert main(["log", "info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    counts = {t["topic"]: t["messages"] for t in info["topics"]}
    assert counts[names.TOPIC_TICK] == 500 and counts[names.TOPIC_MOTOR_STATE] == 500
    assert info["complete"] and info["dropped"] == 0
    assert info["duration_s"] == pytest.approx(0.5)
    assert "config.toml" in info["attachments"]

    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["log", "info", str(cut)]) == 0
    assert "CUT" in capsys.readouterr().out
    fixed = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(cut), str(fixed)]) == 0
    assert "input was cut" in capsys.readouterr().out
    assert main(["log", "info", str(fixed)]) == 0
    assert "status:    complete" in capsys.readouterr().out
    assert main(["log", "info", str(tmp_path / "none.mcap")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_force_closure_map_of_a_catalogue_object(toy_log: ToyLog) -> None:
    run = report.summarise_run(toy_log("fc", 300, metadata={"tiltd.run": {
        "object": "yoga-block", "tilt_control": "motion", "friction": {"mu_c": 0.2}}}))
    fc = report.force_closure_map_for(run, n_grid=20)
    assert fc is not None
    theta, delta, closed = fc
    assert closed.shape == (len(theta), len(delta)) == (20, 20)
    assert 0 < closed.sum() < closed.size
    run.object = "not-in-the-catalogue"
    assert report.force_closure_map_for(run) is None


def test_info_from_the_summary_matches_a_full_scan(toy_log: ToyLog) -> None:
    from tiltd.record.info import log_info

    path = toy_log("scan", 1200, chunk_size=4096)
    fast, full = log_info(path), log_info(path, full_scan=True)
    assert fast.complete and full.complete
    assert [(t.topic, t.schema, t.messages) for t in fast.topics] == \
        [(t.topic, t.schema, t.messages) for t in full.topics]
    assert (fast.messages, fast.first_t_ns, fast.last_t_ns, fast.dropped) == \
        (full.messages, full.first_t_ns, full.last_t_ns, full.dropped)
    assert fast.metadata == full.metadata and fast.attachments == full.attachments
    assert fast.topics[0].first_t_ns is None and full.topics[0].first_t_ns is not None


def test_success_from_the_outcome_metadata(tmp_path: Path) -> None:
    from tiltd.record.writer import Recorder

    path = tmp_path / "o.mcap"
    rec = Recorder(path, metadata={"tiltd.run": {"object": "box", "tilt_control": "motion"}})
    rec.record(names.TOPIC_MOTOR_STATE, 1, {"t_ns": 1, "states": [
        {"motor_id": 1, "q_rad": 0.0, "dq_rad_s": 0.0, "tau_nm": -1.5}]})
    rec.close(metadata={"tiltd.outcome": {"success": True, "exit": {"reason": "held"}}})
    run = report.summarise_run(path)
    assert run.success is True and run.max_tau_nm == {1: 1.5}


def _autonomous_log(path: Path) -> Path:
    """An autonomous run: 100 idle ticks with a 4.9 Nm spike at tick 2 (the motors settling),
    then slam, tilt and hold; motor 2 presses 1.4 Nm in the tilt, 1.6 Nm at one slam tick."""
    from tiltd.record.writer import Recorder

    rec = Recorder(path, metadata={"tiltd.run": {"object": "yoga-block",
                                                 "tilt_control": "motion-force"},
                                   "tiltd.controller": {"factory": "pick"}})
    phases = ["idle"] * 100 + ["slam"] * 100 + ["tilt"] * 300 + ["hold"] * 50
    for k, phase in enumerate(phases):
        t_ns = 1_000_000 * (k + 1)
        tau1 = 4.9 if k == 2 else (0.8 if phase == "tilt" else 0.3)
        tau2 = 1.4 if phase == "tilt" else (1.6 if k == 150 else 0.2)
        rec.record(names.TOPIC_TICK, t_ns, {"t_ns": t_ns, "tick": k, "phase": phase,
                                            "inputs": {"command": "pick" if k == 100 else None}})
        rec.record(names.TOPIC_MOTOR_STATE, t_ns, {"t_ns": t_ns, "tick": k, "states": [
            {"motor_id": 1, "q_rad": 0.0, "dq_rad_s": 0.0, "tau_nm": -tau1},
            {"motor_id": 2, "q_rad": 0.0, "dq_rad_s": 0.0, "tau_nm": tau2}]})
    rec.record(names.TOPIC_EVENTS, 600_000_000, {"t_ns": 600_000_000, "kind": "result",
                                                 "detail": {"success": True}})
    rec.close()
    return path


def test_maxima_are_over_the_tilt_and_the_pick_never_start_up(tmp_path: Path) -> None:
    run = report.summarise_run(_autonomous_log(tmp_path / "auto.mcap"))
    assert run.phases_known and not run.teleop and run.driven == "autonomous"
    assert run.max_tau_tilt_nm == pytest.approx({1: 0.8, 2: 1.4})
    assert run.max_tau_nm == pytest.approx({1: 0.8, 2: 1.6})      # the spike at tick 2 is idle
    assert (run.updates, run.updates_tilt) == (450, 300)
    rows = report.results_table([run])
    assert rows[0].driven == "autonomous" and rows[0].updates_tilt_mean == 300.0
    text = report.format_table(rows, [run])
    assert "autonomous: 450 ± 0 / 300 ± 0 control updates" in text
    assert "4.90" not in text and "1.40 ± 0.00" in text
    assert rows[0].to_dict()["commands_mean"] is None            # no operator commands


def test_a_log_without_phases_falls_back_to_the_whole_log_and_says_so(tmp_path: Path) -> None:
    from tiltd.record.writer import Recorder

    path = tmp_path / "nophase.mcap"
    rec = Recorder(path)
    for k, tau in enumerate((4.0, 1.0)):
        rec.record(names.TOPIC_MOTOR_STATE, k + 1, {"t_ns": k + 1, "states": [
            {"motor_id": 1, "q_rad": 0.0, "dq_rad_s": 0.0, "tau_nm": tau}]})
    rec.close()
    run = report.summarise_run(path)
    assert not run.phases_known and run.max_tau_nm == {1: 4.0} and run.max_tau_tilt_nm == {}
    text = report.format_table(report.results_table([run]), [run])
    assert "no phases in these logs" in text and "no outcome in these logs" in text
    assert " 0/0 " in text


def test_plots_of_an_autonomous_run_have_no_command_panel(tmp_path: Path) -> None:
    run = report.summarise_run(_autonomous_log(tmp_path / "auto.mcap"))
    paths = report.plot_runs([run], tmp_path / "plots")
    assert [p.name for p in paths] == ["torque_vs_time.png", "phase_timeline.png"]
    assert report.plot_title([run], "phase timeline") == \
        "yoga-block, motion-force (autonomous)\nphase timeline"


def test_cli_report_json_to_a_file_or_stdout(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    log = _autonomous_log(tmp_path / "auto.mcap")
    assert main(["report", str(log), "--json"]) == 0
    out, err = capsys.readouterr()
    data = json.loads(out)                                     # stdout: the JSON alone
    assert data["rows"][0]["driven"] == "autonomous" and "Traceback" not in err
    assert data["runs"][0]["max_tau_tilt_nm"] == {"1": pytest.approx(0.8),
                                                  "2": pytest.approx(1.4)}
    target = tmp_path / "r.json"
    assert main(["report", str(log), "--json", str(target)]) == 0
    assert json.loads(target.read_text())["rows"] == data["rows"]
    assert "autonomous" in capsys.readouterr().out              # the table as well


def test_the_tilt_by_hand_is_the_teleop_stretch_after_the_slam() -> None:
    phases = ["idle", "slam", "teleop", "teleop", "tuck", "teleop", "lift", None, "tilt"]
    assert report.tilt_ticks(phases) == [False, False, True, True, False, False, False, False,
                                         True]
