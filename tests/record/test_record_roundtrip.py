"""Round trip of every topic, metadata, attachments, drops, rotation and the schemas."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from tiltd import names
from tiltd.config import RecordSection
from tiltd.errors import RecordError
from tiltd.record import foxglove, schemas
from tiltd.record.info import log_info
from tiltd.record.reader import read_log
from tiltd.record.writer import Recorder


def sample_messages(t_ns: int) -> dict[str, dict[str, Any]]:
    """One valid message for every topic tiltd records."""
    cmd = {"motor_id": 1, "p_rad": 0.25, "v_rad_s": 0.0, "kp": 100.0, "kd": 2.4, "t_ff_nm": -0.1}
    state = {"motor_id": 2, "q_rad": -1.0e-3, "dq_rad_s": 0.5, "tau_nm": 1.87,
             "temperature_c": None, "error_code": None, "t_ns": t_ns + 1, "missed": 0}
    return {
        names.TOPIC_TICK: {"t_ns": t_ns, "tick": 7, "inputs": {"q": [0.1, 1e-300]},
                           "outputs": {"phase": "tilt"}, "state": {"x": -0.0},
                           "phase": "tilt", "timing": {"step_ns": 1234}},
        names.TOPIC_MOTOR_CMD: {"t_ns": t_ns, "tick": 7, "commands": [cmd]},
        names.TOPIC_MOTOR_STATE: {"t_ns": t_ns, "tick": 7, "states": [state]},
        names.TOPIC_CAN_RAW: {"t_ns": t_ns, "frames": [
            {"dir": "tx", "arbitration_id": 1, "data_hex": "7fff7ff0", "t_ns": t_ns}]},
        names.TOPIC_ESTIMATE: {"t_ns": t_ns, "theta_rad": 0.3, "delta_m": 0.012},
        names.TOPIC_EVENTS: {"t_ns": t_ns, "kind": "phase", "phase": "tuck", "detail": {}},
        names.TOPIC_TELEOP: {"t_ns": t_ns, "sender": "op1", "command": {"op": "jog_m1"},
                             "reply": {"ok": False, "code": "not_holder"}},
        names.TOPIC_FAULTS: {"t_ns": t_ns, "source": "motor", "kind": "missed",
                             "message": "motor 2 missed 5 replies", "motor_id": 2},
        names.TOPIC_TRUTH: {"t_ns": t_ns, "object_theta_rad": 0.31},
        names.TOPIC_TELEMETRY: {"t_ns": t_ns, "v": 1, "phase": "tilt"},
        names.TOPIC_RECORDER: {"t_ns": t_ns, "written": 1, "dropped": 0, "queue_depth": 0},
        names.TOPIC_SCENE: foxglove.palm_scene(
            t_ns, [(0.0, 0.0), (0.1, 0.2)], [(0.0, 0.0), (0.05, 0.01)], (0.15, 0.3),
            [("wall", (-0.01, 0.5, 0.0), (0.02, 1.0))]),
        names.TOPIC_TF: foxglove.frame_transforms(t_ns, (0.1, 0.2, 0.3), (0.2, 0.15, -0.5)),
        names.TOPIC_LOG: foxglove.log_message(t_ns, foxglove.LOG_WARNING, "hello"),
    }


def test_every_topic_round_trips_exactly(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    sent: list[tuple[str, int, dict[str, Any]]] = []
    with Recorder(path, RecordSection(validate=True),
                  metadata={"tiltd.config": {"robot": {"name": "palm"}},
                            "tiltd.run": {"object": "yoga", "tilt_control": "motion"}},
                  attachments={"robot.toml": "name = 'palm'", "blob.bin": b"\x00\xff"}) as rec:
        for k in range(20):
            for topic, msg in sample_messages(1_000_000 * k).items():
                rec.record(topic, msg["t_ns"] if "t_ns" in msg else 1_000_000 * k, msg)
                sent.append((topic, 1_000_000 * k, msg))
    assert set(schemas.TOPIC_SCHEMAS) == set(sample_messages(0))
    log = read_log(path)
    assert log.complete and not log.error
    got = [(m.topic, m.t_ns, m.message) for m in log.messages if m.topic != names.TOPIC_RECORDER
           or m.message.get("written") == 1]
    assert got == sent
    for m in log.messages:
        assert m.schema == schemas.TOPIC_SCHEMAS[m.topic]
    assert log.metadata_json("tiltd.config") == {"robot": {"name": "palm"}}
    assert log.metadata_json("tiltd.run") == {"object": "yoga", "tilt_control": "motion"}
    assert log.metadata["tiltd.versions"]["tiltd"]
    assert {"python", "python-can", "eclipse-zenoh", "mujoco", "mcap"} <= set(log.metadata["tiltd.versions"])
    assert log.attachments == {"robot.toml": b"name = 'palm'", "blob.bin": b"\x00\xff"}
    # An independent reader (mcap's seeking reader) accepts the file and its summary.
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert summary.statistics.message_count == len(log.messages)
    assert {s.name for s in summary.schemas.values()} == set(schemas.TOPIC_SCHEMAS.values())


def test_schemas_reject_bad_messages() -> None:
    for topic, msg in sample_messages(5).items():
        schemas.validate(schemas.schema_for_topic(topic), msg)
    with pytest.raises(RecordError, match="tiltd.MotorCommands.v1: commands/0"):
        schemas.validate("tiltd.MotorCommands.v1", {"t_ns": 1, "commands": [{"motor_id": 1}]})
    with pytest.raises(RecordError, match="t_ns"):
        schemas.validate("tiltd.Estimate.v1", {"theta_rad": 0.1, "delta_m": 0.0})
    with pytest.raises(RecordError, match="unknown topic"):
        schemas.schema_for_topic("/nope")


def test_invalid_messages_are_dropped_and_counted_not_fatal(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    rec = Recorder(path, RecordSection(validate=True))
    rec.record(names.TOPIC_ESTIMATE, 1, {"t_ns": 1, "theta_rad": "x", "delta_m": 0.0})
    rec.record("/not/a/topic", 2, {"t_ns": 2})
    rec.record(names.TOPIC_ESTIMATE, 3, {"t_ns": 3, "theta_rad": 0.1, "delta_m": 0.0})
    stats = rec.close()
    assert (stats.written, stats.dropped) == (1, 2)
    info = log_info(path)
    assert info.dropped == 2
    assert info.drops_by_topic == {names.TOPIC_ESTIMATE: 1, "/not/a/topic": 1}


def test_full_queue_drops_are_counted_and_written_into_the_log(tmp_path: Path) -> None:
    path = tmp_path / "drops.mcap"
    rec = Recorder(path, RecordSection(queue_size=0))
    for k in range(500):
        rec.record(names.TOPIC_ESTIMATE, k, {"t_ns": k, "theta_rad": 0.0, "delta_m": 0.0})
    stats = rec.close()
    assert stats.dropped == 500 and stats.written == 0
    assert stats.drops_by_topic == {names.TOPIC_ESTIMATE: 500}
    info = log_info(path)
    assert info.dropped == 500
    stats_msgs = read_log(path).topic(names.TOPIC_RECORDER)
    assert stats_msgs[-1].message["dropped"] == 500


def test_small_queue_conserves_messages(tmp_path: Path) -> None:
    path = tmp_path / "small.mcap"
    rec = Recorder(path, RecordSection(queue_size=8))
    n = 20_000
    for k in range(n):
        rec.record(names.TOPIC_ESTIMATE, k, {"t_ns": k, "theta_rad": 0.0, "delta_m": 0.0})
    stats = rec.close()
    assert stats.written + stats.dropped == n
    assert len(read_log(path).topic(names.TOPIC_ESTIMATE)) == stats.written
    assert log_info(path).dropped == stats.dropped


def test_record_after_close_is_dropped(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "c.mcap")
    rec.close()
    rec.record(names.TOPIC_ESTIMATE, 1, {"t_ns": 1, "theta_rad": 0.0, "delta_m": 0.0})
    assert rec.stats.dropped == 1


def test_rotation_by_size_keeps_every_message_and_metadata(tmp_path: Path) -> None:
    base = tmp_path / "rot.mcap"
    rec = Recorder(base, RecordSection(rotate_mb=0.02, flush_interval_s=0.0, chunk_size=4096),
                   metadata={"tiltd.config": {"a": 1}}, attachments={"config.toml": "a = 1"})
    n = 4000
    snapshots = 0
    for k in range(n):
        if rec.snapshot_due(k):
            snapshots += 1
        rec.record(names.TOPIC_ESTIMATE, k, {"t_ns": k, "theta_rad": k * 1e-3, "delta_m": 0.0})
        if k % 200 == 0:
            # give the writer time to rotate while recording goes on
            import time
            time.sleep(0.01)
    stats = rec.close()
    assert len(stats.files) >= 3
    assert stats.files[1] == tmp_path / "rot_001.mcap"
    seen: list[int] = []
    for path in stats.files:
        log = read_log(path)
        assert log.complete
        assert log.metadata_json("tiltd.config") == {"a": 1}
        assert log.attachments == {"config.toml": b"a = 1"}
        seen += [m.message["t_ns"] for m in log.topic(names.TOPIC_ESTIMATE)]
    assert seen == list(range(n))
    assert snapshots >= 2     # the first call, then after rotations


def test_snapshot_due_by_interval(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "s.mcap", RecordSection(snapshot_interval_s=0.5))
    due = [t for t in range(0, 2_000_000_000, 100_000_000) if rec.snapshot_due(t)]
    rec.close()
    assert due == [0, 500_000_000, 1_000_000_000, 1_500_000_000]


def test_directory_path_gets_a_named_file_and_bad_options_raise(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "logs")
    rec.close()
    files = list((tmp_path / "logs").glob("tiltd-*.mcap"))
    assert len(files) == 1
    with pytest.raises(RecordError, match="compression"):
        Recorder(tmp_path / "x.mcap", RecordSection(compression="brotli"))
    (tmp_path / "file").write_text("x")
    with pytest.raises(RecordError, match="cannot open"):
        Recorder(tmp_path / "file" / "x.mcap")


def test_options_from_a_config_section() -> None:
    from tiltd.config import RecordSection

    opts = RecordSection(chunk_size=1024, compression="lz4")
    assert (opts.chunk_size, opts.compression, opts.flush_interval_s) == (1024, "lz4", 0.05)


def test_numpy_values_are_encoded(tmp_path: Path) -> None:
    import numpy as np

    path = tmp_path / "np.mcap"
    with Recorder(path) as rec:
        rec.record(names.TOPIC_TRUTH, 5, {"t_ns": 5, "q": np.array([1.5, 2.0]),
                                          "x": np.float64(0.25)})
    (msg,) = read_log(path).topic(names.TOPIC_TRUTH)
    assert msg.message == {"t_ns": 5, "q": [1.5, 2.0], "x": 0.25}


def test_foxglove_times_are_sec_nsec() -> None:
    assert foxglove.ns_to_time(1_500_000_001) == {"sec": 1, "nsec": 500_000_001}
    # a quarter turn counter-clockwise in the (x, z) plane takes +x to +z
    q = foxglove.frame_transform(0, "world", "palm", 0.0, 0.0, math.pi / 2)["rotation"]
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    # rotate (1, 0, 0) by the quaternion: first column of its rotation matrix
    col = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    assert col == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)
    ent = foxglove.stl_model_entity(0, "palm", "mesh", b"solid x")
    schemas.validate("foxglove.SceneUpdate", foxglove.scene_update([ent]))


def test_shipped_foxglove_layout_names_real_topics_and_panels() -> None:
    import json
    import re

    layout = json.loads((Path(__file__).resolve().parents[2] / "docs" /
                         "foxglove-layout.json").read_text())
    panels = set(layout["configById"])

    def leaves(node: Any) -> list[str]:
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    assert set(leaves(layout["layout"])) == panels
    text = json.dumps(layout["configById"])
    topics = set(re.findall(r'"(/[a-z/]+)[.":]', text))
    assert topics <= set(schemas.TOPIC_SCHEMAS), topics - set(schemas.TOPIC_SCHEMAS)
    assert {"/scene", "/tf", names.TOPIC_MOTOR_STATE, names.TOPIC_TICK} <= topics


def test_open_run_log_from_the_config_section(tmp_path: Path) -> None:
    from dataclasses import replace

    from tiltd.config import RecordSection
    from tiltd.record.runlog import open_run_log

    section = RecordSection(dir="runs", chunk_size=4096)
    assert open_run_log(replace(section, enabled=False)) is None
    rec = open_run_log(section, base_dir=tmp_path, config={"robot": {"name": "palm"}},
                       config_toml="[robot]\n", firmware_profiles={"ht8108-j6-mit": "x = 1"},
                       robot_description=("default.toml", "l1_m = 0.1"),
                       controller_factory="toy",
                       run={"object": "yoga-block", "tilt_control": "motion"},
                       versions={"firmware_1": "J6 v3"})
    assert rec is not None
    assert rec.options.chunk_size == 4096
    stats = rec.close()
    (path,) = stats.files
    assert path.parent == tmp_path / "runs"
    log = read_log(path)
    assert log.metadata_json("tiltd.run") == {"object": "yoga-block", "tilt_control": "motion"}
    assert log.metadata["tiltd.controller"] == {"factory": "toy"}
    assert log.metadata["tiltd.versions"]["firmware_1"] == "J6 v3"
    assert log.metadata["tiltd.versions"]["python"]
    assert set(log.attachments) == {"config.toml", "firmware_profiles/ht8108-j6-mit.toml",
                                    "robot/default.toml"}


def test_encoding_is_strict_json_with_exact_floats() -> None:
    import json

    from tiltd.record.writer import encode_message

    data = encode_message({"nan": math.nan, "inf": -math.inf, "x": 0.1 + 0.2, 3: b"\x01\xff",
                           "t": (1, 2.5), "tiny": 5e-324})
    assert json.loads(data, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}")) == {
        "nan": None, "inf": None, "x": 0.30000000000000004, "3": "01ff", "t": [1, 2.5],
        "tiny": 5e-324}
    with pytest.raises(TypeError):
        encode_message({"o": object()})
