"""JSON Schemas of every message tiltd writes to its MCAP logs, and which topic carries which.

tiltd's own messages use versioned schema names ``tiltd.<Type>.v1``; the scene uses Foxglove's
well-known names (``foxglove.SceneUpdate``, ``foxglove.FrameTransforms``, ``foxglove.Log``) with
``{sec, nsec}`` times so Foxglove renders them natively. Every message is a JSON object encoded
as UTF-8 (MCAP message encoding ``json``, schema encoding ``jsonschema``).

The message layout per topic (what the daemon must record, and what replay and reports read):

``/tiltd/tick`` (``tiltd.Tick.v1``), one per control tick:
    ``tick`` (int, counts from 0), ``t_ns`` (tick deadline), ``inputs`` (``ControllerInputs
    .to_dict()``, exactly what was passed to ``step``), ``outputs`` (``ControllerOutputs
    .to_dict()``, exactly what ``step`` returned), optional ``state`` (``ControllerState
    .to_dict()`` of the state *before* this step; required on the first tick of a file and
    whenever ``Recorder.snapshot_due`` says so), optional ``phase`` (str), optional
    ``mode`` (the loop's: running, protective_stop, stopping), optional ``timing``
    (``wake_late_ns``; free-form otherwise).
``/tiltd/motor/command`` (``tiltd.MotorCommands.v1``): ``tick``, ``commands``: list of
    ``{motor_id, p_rad, v_rad_s, kp, kd, t_ff_nm}`` as sent.
``/tiltd/motor/state`` (``tiltd.MotorStates.v1``): ``tick``, ``states``: list of
    ``{motor_id, q_rad, dq_rad_s, tau_nm, temperature_c, error_code, t_ns, missed}``.
``/tiltd/can/raw`` (``tiltd.CanFrames.v1``): ``frames``: list of ``{dir: "tx"|"rx",
    arbitration_id, data_hex, t_ns}``, the frames since the previous tick.
``/tiltd/estimate`` (``tiltd.Estimate.v1``): ``theta_rad``, ``delta_m``.
``/tiltd/events`` (``tiltd.Event.v1``): ``kind`` (``"phase"``, ``"command"``, ``"result"``,
    ...), optional ``phase``, ``detail`` (object). A ``"result"`` event carries
    ``detail.success`` (bool); a ``"command"`` event counts one set-point command (autonomous
    runs; teleop runs count ``/tiltd/teleop`` messages instead).
``/tiltd/teleop`` (``tiltd.Teleop.v1``): ``sender``, ``command`` (object), ``reply`` (object,
    ``reply.ok`` true when accepted).
``/tiltd/faults`` (``tiltd.Fault.v1``): ``source``, ``kind``, ``message``, optional ``motor_id``.
``/sim/truth`` (``tiltd.Truth.v1``): free-form ground truth from the simulator.
``/tiltd/telemetry`` (``tiltd.Telemetry.v1``): each telemetry dict exactly as published on
    ``tiltd/<robot>/telemetry`` (``replay --publish`` re-publishes it).
``/tiltd/recorder`` (``tiltd.RecorderStats.v1``): written by the recorder itself.

All tiltd messages carry ``t_ns`` (int); the MCAP log time of a message is that ``t_ns``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import jsonschema

from tiltd import names
from tiltd.errors import RecordError

_INT: dict[str, Any] = {"type": "integer"}
_NUM: dict[str, Any] = {"type": "number"}
_NUM_OR_NULL: dict[str, Any] = {"type": ["number", "null"]}
_OBJ: dict[str, Any] = {"type": "object"}
_STR: dict[str, Any] = {"type": "string"}


def _msg(title: str, props: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": {"t_ns": _INT, **props},
        "required": ["t_ns", *required],
    }


_MOTOR_COMMAND = {
    "type": "object",
    "properties": {"motor_id": _INT, "p_rad": _NUM, "v_rad_s": _NUM, "kp": _NUM, "kd": _NUM,
                   "t_ff_nm": _NUM},
    "required": ["motor_id", "p_rad", "v_rad_s", "kp", "kd", "t_ff_nm"],
}
_MOTOR_STATE = {
    "type": "object",
    "properties": {"motor_id": _INT, "q_rad": _NUM, "dq_rad_s": _NUM, "tau_nm": _NUM,
                   "temperature_c": _NUM_OR_NULL, "error_code": {"type": ["integer", "null"]},
                   "t_ns": _INT, "missed": _INT},
    "required": ["motor_id", "q_rad", "dq_rad_s", "tau_nm"],
}
_FRAME = {
    "type": "object",
    "properties": {"dir": {"enum": ["tx", "rx"]}, "arbitration_id": _INT,
                   "data_hex": {"type": "string", "pattern": "^[0-9a-f]*$"}, "t_ns": _INT},
    "required": ["dir", "arbitration_id", "data_hex"],
}

TILTD_SCHEMAS: dict[str, dict[str, Any]] = {
    "tiltd.Tick.v1": _msg("one control tick: controller inputs, outputs, state", {
        "tick": _INT, "inputs": _OBJ, "outputs": _OBJ, "state": {"type": ["object", "null"]},
        "phase": _STR, "mode": _STR, "timing": _OBJ}, ["tick", "inputs", "outputs"]),
    "tiltd.MotorCommands.v1": _msg("motor commands as sent", {
        "tick": _INT, "commands": {"type": "array", "items": _MOTOR_COMMAND}}, ["commands"]),
    "tiltd.MotorStates.v1": _msg("decoded motor replies", {
        "tick": _INT, "states": {"type": "array", "items": _MOTOR_STATE}}, ["states"]),
    "tiltd.CanFrames.v1": _msg("raw CAN frames, both directions", {
        "tick": _INT, "frames": {"type": "array", "items": _FRAME}}, ["frames"]),
    "tiltd.Estimate.v1": _msg("estimated tilt configuration", {
        "theta_rad": _NUM, "delta_m": _NUM}, ["theta_rad", "delta_m"]),
    "tiltd.Event.v1": _msg("phase transitions, commands, results", {
        "kind": _STR, "phase": _STR, "detail": _OBJ}, ["kind"]),
    "tiltd.Teleop.v1": _msg("a teleop command and its reply", {
        "sender": _STR, "command": _OBJ, "reply": _OBJ}, ["command", "reply"]),
    "tiltd.Fault.v1": _msg("a fault", {
        "source": _STR, "kind": _STR, "message": _STR, "motor_id": _INT},
        ["source", "kind", "message"]),
    "tiltd.Truth.v1": _msg("simulator ground truth", {}, []),
    "tiltd.Telemetry.v1": _msg("telemetry as published on zenoh", {}, []),
    "tiltd.RecorderStats.v1": _msg("recorder statistics", {
        "written": _INT, "dropped": _INT, "queue_depth": _INT, "file_index": _INT,
        "drops_by_topic": {"type": "object", "additionalProperties": _INT}},
        ["written", "dropped", "queue_depth"]),
}

# Foxglove well-known schemas, JSON flavour (trimmed to the fields tiltd writes).
_TIME = {"type": "object", "properties": {"sec": _INT, "nsec": _INT}, "required": ["sec", "nsec"]}
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}
_FRAME_TRANSFORM = {
    "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": _STR, "child_frame_id": _STR,
                   "translation": _VEC3, "rotation": _QUAT},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}
_PRIMITIVE = {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}
_LINE = {"type": "object", "properties": {
    "type": _INT, "pose": _POSE, "thickness": _NUM, "scale_invariant": {"type": "boolean"},
    "points": {"type": "array", "items": _VEC3}, "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR}, "indices": {"type": "array", "items": _INT}}}
_ENTITY = {
    "type": "object",
    "properties": {
        "timestamp": _TIME, "frame_id": _STR, "id": _STR, "lifetime": _TIME,
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": {"type": "object"}},
        "arrows": {"type": "array"}, "cubes": {"type": "array", "items": _PRIMITIVE},
        "spheres": {"type": "array", "items": _PRIMITIVE},
        "cylinders": {"type": "array", "items": _PRIMITIVE},
        "lines": {"type": "array", "items": _LINE},
        "triangles": {"type": "array"}, "texts": {"type": "array"}, "models": {"type": "array"},
    },
    "required": ["timestamp", "frame_id", "id"],
}
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms", "type": "object",
        "properties": {"transforms": {"type": "array", "items": _FRAME_TRANSFORM}},
        "required": ["transforms"],
    },
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate", "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {"type": "array", "items": _ENTITY},
        },
        "required": ["entities"],
    },
    "foxglove.Log": {
        "title": "foxglove.Log", "type": "object",
        "properties": {"timestamp": _TIME, "level": _INT, "message": _STR, "name": _STR,
                       "file": _STR, "line": _INT},
        "required": ["timestamp", "level", "message"],
    },
}

ALL_SCHEMAS: dict[str, dict[str, Any]] = {**TILTD_SCHEMAS, **FOXGLOVE_SCHEMAS}

# Which schema each known topic carries.
TOPIC_SCHEMAS: dict[str, str] = {
    names.TOPIC_TICK: "tiltd.Tick.v1",
    names.TOPIC_MOTOR_CMD: "tiltd.MotorCommands.v1",
    names.TOPIC_MOTOR_STATE: "tiltd.MotorStates.v1",
    names.TOPIC_CAN_RAW: "tiltd.CanFrames.v1",
    names.TOPIC_ESTIMATE: "tiltd.Estimate.v1",
    names.TOPIC_EVENTS: "tiltd.Event.v1",
    names.TOPIC_TELEOP: "tiltd.Teleop.v1",
    names.TOPIC_FAULTS: "tiltd.Fault.v1",
    names.TOPIC_TRUTH: "tiltd.Truth.v1",
    names.TOPIC_RECORDER: "tiltd.RecorderStats.v1",
    names.TOPIC_TELEMETRY: "tiltd.Telemetry.v1",
    names.TOPIC_SCENE: "foxglove.SceneUpdate",
    names.TOPIC_TF: "foxglove.FrameTransforms",
    names.TOPIC_LOG: "foxglove.Log",
}

_VALIDATORS: dict[str, jsonschema.protocols.Validator] = {}


def schema_for_topic(topic: str) -> str:
    """The schema name a topic carries.

    Raises:
        RecordError: the topic is not one of tiltd's topics.
    """
    try:
        return TOPIC_SCHEMAS[topic]
    except KeyError:
        raise RecordError(f"unknown topic {topic!r}: add it to tiltd.names and "
                          f"tiltd.record.schemas.TOPIC_SCHEMAS") from None


def schema_bytes(schema_name: str) -> bytes:
    """The JSON Schema text of ``schema_name``, as stored in the MCAP schema record."""
    return json.dumps(ALL_SCHEMAS[schema_name], sort_keys=True).encode()


def validate(schema_name: str, message: Mapping[str, Any]) -> None:
    """Check one message against its schema.

    Raises:
        RecordError: the message does not match (the error names schema and field).
    """
    validator = _VALIDATORS.get(schema_name)
    if validator is None:
        cls = jsonschema.validators.validator_for(ALL_SCHEMAS[schema_name])
        cls.check_schema(ALL_SCHEMAS[schema_name])
        validator = cls(ALL_SCHEMAS[schema_name])
        _VALIDATORS[schema_name] = validator
    error = jsonschema.exceptions.best_match(validator.iter_errors(message))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top)"
        raise RecordError(f"{schema_name}: {where}: {error.message}")
