"""Teleop wire messages: versioned JSON schemas, the decoded ``Command`` and the ``Reply``.

Every message is one JSON object with ``"v": 1`` (``SCHEMA_VERSION``). A command is sent as
the payload of a zenoh query on ``tiltd/<robot>/cmd`` and answered by one reply (an
acknowledgement or a refusal naming the problem). Heartbeats are puts on
``tiltd/<robot>/heartbeat``. Decoding never raises anything but ``Refusal``: a malformed,
unknown, out-of-range or wrong-version message becomes a refusal with a code and a reason.

Jog deltas are in SI units: ``m1_pos`` and ``m2_pos`` in rad, ``m2_torque`` in N m. The server
fills ``Command.delta`` from the configured step sizes; the client only sends a direction.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import jsonschema

from tiltd.errors import TeleopError

SCHEMA_VERSION = 1
MAX_MESSAGE_BYTES = 4096

# Operations the server handles itself (arbitration) and those it hands to the daemon.
CONTROL_OPS = ("control_take", "control_release")
DAEMON_OPS = ("pick_start", "phase", "abort", "estop", "release", "jog", "mode")
OPS = CONTROL_OPS + DAEMON_OPS
# Commands that move the robot: accepted only from the control holder.
MOTION_OPS = ("pick_start", "phase", "abort", "release", "jog", "mode")
JOG_AXES = ("m1_pos", "m2_torque", "m2_pos")
MODES = ("pos_t", "pos_pos")

# Refusal codes (stable strings; docs/teleop.md lists them).
MALFORMED = "malformed"          # not JSON, not an object, too large
VERSION = "version"              # unsupported "v"
UNKNOWN_OP = "unknown_op"
INVALID = "invalid"              # fails the schema (missing/extra/wrong-typed field)
OUT_OF_RANGE = "out_of_range"    # a number outside its bounds
OUT_OF_ORDER = "out_of_order"    # seq not above the sender's last accepted seq
RATE_LIMITED = "rate_limited"
NOT_HOLDER = "not_holder"        # a motion command from a client that does not hold control
HELD = "held"                    # control_take while someone else holds control
DAEMON = "daemon"                # the daemon refused (reason from the daemon)
INTERNAL = "internal"            # the daemon's handler raised

_CLIENT = {"type": "string", "pattern": "^[A-Za-z0-9_.:-]{1,64}$"}
_SEQ = {"type": "integer", "minimum": 0, "maximum": 2**53}

COMMAND_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "tiltd.TeleopCommand.v1",
    "title": "tiltd teleop command, version 1",
    "type": "object",
    "required": ["v", "client", "seq", "op"],
    "additionalProperties": False,
    "properties": {
        "v": {"const": SCHEMA_VERSION},
        "client": _CLIENT,
        "seq": _SEQ,
        "op": {"enum": list(OPS)},
        "phase": {"type": "string", "pattern": "^[a-z][a-z0-9_]{0,31}$"},
        "axis": {"enum": list(JOG_AXES)},
        "dir": {"type": "integer", "enum": [-1, 1]},
        "steps": {"type": "integer", "minimum": 1, "maximum": 10},
        "mode": {"enum": list(MODES)},
        "object": {"type": "string", "pattern": "^[A-Za-z0-9_.-]{1,64}$"},
        "token": {"type": "string", "pattern": "^[0-9a-f]{32}$"},
    },
    "allOf": [
        {"if": {"properties": {"op": {"const": "phase"}}}, "then": {"required": ["phase"]}},
        {"if": {"properties": {"op": {"const": "jog"}}}, "then": {"required": ["axis", "dir"]}},
        {
            "if": {"properties": {"op": {"not": {"const": "jog"}}}},
            "then": {"not": {"anyOf": [{"required": [k]} for k in ("axis", "dir", "steps")]}},
        },
    ],
}

HEARTBEAT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "tiltd.TeleopHeartbeat.v1",
    "type": "object",
    "required": ["v", "client", "seq"],
    "additionalProperties": False,
    # token: the holder's session token (control_take's reply); the deadman counts only
    # heartbeats that carry it, so a client that copies the holder's name keeps nothing alive
    "properties": {"v": {"const": SCHEMA_VERSION}, "client": _CLIENT, "seq": _SEQ,
                   "token": {"type": "string", "pattern": "^[0-9a-f]{32}$"}},
}

# A query on tiltd/<robot>/estop: the e-stop channel every authorised client may use (the ACL
# lets watchers query it but not cmd). Not subject to arbitration, ordering or rate limits.
ESTOP_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "tiltd.TeleopEstop.v1",
    "type": "object",
    "required": ["v", "client", "seq"],
    "additionalProperties": False,
    "properties": {"v": {"const": SCHEMA_VERSION}, "client": _CLIENT, "seq": _SEQ,
                   "reason": {"type": "string", "maxLength": 200}},
}

REPLY_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "tiltd.TeleopReply.v1",
    "type": "object",
    "required": ["v", "ok", "code", "reason"],
    "properties": {
        "v": {"const": SCHEMA_VERSION},
        "client": {"type": ["string", "null"]},
        "seq": {"type": ["integer", "null"]},
        "ok": {"type": "boolean"},
        "code": {"type": "string"},
        "reason": {"type": "string"},
        "data": {"type": "object"},
    },
}

_COMMAND_VALIDATOR = jsonschema.Draft202012Validator(COMMAND_SCHEMA)
_HEARTBEAT_VALIDATOR = jsonschema.Draft202012Validator(HEARTBEAT_SCHEMA)
_REPLY_VALIDATOR = jsonschema.Draft202012Validator(REPLY_SCHEMA)
_ESTOP_VALIDATOR = jsonschema.Draft202012Validator(ESTOP_SCHEMA)
_RANGE_VALIDATORS = {"minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"}


class Refusal(TeleopError):
    """A message refused before or by the daemon; ``code`` is one of the codes above."""

    def __init__(self, code: str, reason: str, client: str | None = None,
                 seq: int | None = None) -> None:
        self.code = code
        self.reason = reason
        self.client = client
        self.seq = seq
        super().__init__(f"{code}: {reason}")


@dataclass(frozen=True, slots=True)
class Command:
    """A decoded, schema-valid command. ``delta`` is the jog step in SI units (rad or N m)."""

    client: str
    seq: int
    op: str
    t_ns: int = 0                 # arrival time (server monotonic clock)
    phase: str | None = None
    axis: str | None = None
    delta: float = 0.0            # signed jog step: rad for *_pos, N m for m2_torque
    mode: str | None = None       # target mode; None with op "mode" means toggle
    object: str | None = None
    token: str | None = None      # the session token control_take issued (holder's commands)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__slots__}  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True)
class Reply:
    """What ``on_command`` returns: an acknowledgement or a refusal with a reason."""

    ok: bool
    code: str = "ack"
    reason: str = ""
    data: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def ack(data: dict[str, Any] | None = None, reason: str = "") -> Reply:
        return Reply(True, "ack", reason, dict(data or {}))

    @staticmethod
    def refuse(reason: str, code: str = DAEMON, data: dict[str, Any] | None = None) -> Reply:
        return Reply(False, code, reason, dict(data or {}))

    def to_json(self, client: str | None, seq: int | None) -> bytes:
        msg = {"v": SCHEMA_VERSION, "client": client, "seq": seq, "ok": self.ok,
               "code": self.code, "reason": self.reason, "data": self.data}
        return json.dumps(msg, separators=(",", ":"), default=str).encode()

    @staticmethod
    def from_json(payload: bytes) -> Reply:
        """Parse a reply (client side). Raises ``TeleopError`` on a malformed reply."""
        try:
            msg = json.loads(payload)
            _REPLY_VALIDATOR.validate(msg)
        except (ValueError, jsonschema.ValidationError) as exc:
            raise TeleopError(f"malformed reply from the daemon: {exc}") from None
        return Reply(msg["ok"], msg["code"], msg["reason"], dict(msg.get("data") or {}))


def _parse_object(payload: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    if len(payload) > MAX_MESSAGE_BYTES:
        raise Refusal(MALFORMED, f"message of {len(payload)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        text = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
        msg = json.loads(text)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise Refusal(MALFORMED, f"not JSON: {exc}") from None
    if not isinstance(msg, dict):
        raise Refusal(MALFORMED, f"expected a JSON object, got {type(msg).__name__}")
    return msg


def _ids(msg: dict[str, Any]) -> tuple[str | None, int | None]:
    client = msg.get("client")
    seq = msg.get("seq")
    return (client if isinstance(client, str) and len(client) <= 64 else None,
            seq if isinstance(seq, int) and not isinstance(seq, bool) else None)


def _check(validator: jsonschema.Draft202012Validator, msg: dict[str, Any]) -> None:
    client, seq = _ids(msg)
    if "v" in msg and msg["v"] != SCHEMA_VERSION:
        raise Refusal(VERSION, f"unsupported schema version {msg['v']!r}, this daemon speaks "
                      f"v{SCHEMA_VERSION}", client, seq)
    if "op" in msg and validator is _COMMAND_VALIDATOR and msg["op"] not in OPS:
        raise Refusal(UNKNOWN_OP, f"unknown op {str(msg['op'])[:40]!r}; known: {', '.join(OPS)}",
                      client, seq)
    error = jsonschema.exceptions.best_match(validator.iter_errors(msg))
    if error is None:
        return
    where = "/".join(str(p) for p in error.absolute_path) or "(message)"
    code = OUT_OF_RANGE if error.validator in _RANGE_VALIDATORS else INVALID
    if error.validator == "enum" and where == "dir":
        code = OUT_OF_RANGE
    raise Refusal(code, f"{where}: {error.message[:200]}", client, seq)


_MAX_SEQ = 2**53
_VALID_SHAPES: OrderedDict[str, None] = OrderedDict()  # commands known valid, seq set to 0


def _check_command(msg: dict[str, Any]) -> None:
    """Validate a command, memoizing valid shapes: jsonschema costs ~100-250 us a message
    here, and an operator's commands repeat the same few shapes with only ``seq`` changing.
    The schema has no rule that depends on the value of ``seq`` beyond its range."""
    seq = msg.get("seq")
    if type(seq) is not int or not 0 <= seq <= _MAX_SEQ:
        _check(_COMMAND_VALIDATOR, msg)
        return
    try:
        shape = json.dumps({**msg, "seq": 0}, sort_keys=True)
    except (TypeError, ValueError):
        _check(_COMMAND_VALIDATOR, msg)
        return
    if shape in _VALID_SHAPES:
        _VALID_SHAPES.move_to_end(shape)
        return
    _check(_COMMAND_VALIDATOR, msg)
    _VALID_SHAPES[shape] = None
    if len(_VALID_SHAPES) > 512:
        _VALID_SHAPES.popitem(last=False)


def decode_command(payload: bytes | bytearray | memoryview | str, *, t_ns: int = 0,
                   jog_m1_rad: float = 0.04, jog_m2_torque_nm: float = 0.1,
                   jog_m2_rad: float = 0.04) -> Command:
    """Decode and validate one command; the step sizes turn a jog direction into a delta.

    Raises:
        Refusal: for anything that is not a valid version-1 command.
    """
    msg = _parse_object(payload)
    _check_command(msg)
    delta = 0.0
    if msg["op"] == "jog":
        step = {"m1_pos": jog_m1_rad, "m2_torque": jog_m2_torque_nm, "m2_pos": jog_m2_rad}
        delta = float(msg["dir"]) * float(msg.get("steps", 1)) * step[msg["axis"]]
    return Command(client=msg["client"], seq=msg["seq"], op=msg["op"], t_ns=t_ns,
                   phase=msg.get("phase"), axis=msg.get("axis"), delta=delta,
                   mode=msg.get("mode"), object=msg.get("object"), token=msg.get("token"))


def decode_heartbeat(payload: bytes | bytearray | memoryview | str) -> tuple[str, int]:
    """Decode a heartbeat into ``(client, seq)``. Raises ``Refusal``."""
    client, seq, _token = decode_heartbeat_token(payload)
    return client, seq


def decode_heartbeat_token(payload: bytes | bytearray | memoryview | str
                           ) -> tuple[str, int, str | None]:
    """Decode a heartbeat into ``(client, seq, token)`` (token None when it carries none).
    Raises ``Refusal``."""
    msg = _parse_object(payload)
    _check(_HEARTBEAT_VALIDATOR, msg)
    return msg["client"], msg["seq"], msg.get("token")


def decode_estop(payload: bytes | bytearray | memoryview | str, *, t_ns: int = 0) -> Command:
    """Decode an e-stop message (key ``estop``) into an ``estop`` Command. Raises ``Refusal``."""
    msg = _parse_object(payload)
    _check(_ESTOP_VALIDATOR, msg)
    return Command(client=msg["client"], seq=msg["seq"], op="estop", t_ns=t_ns)


def encode_estop(client: str, seq: int, reason: str | None = None) -> bytes:
    """The JSON payload of an e-stop on the ``estop`` key (client side)."""
    msg: dict[str, Any] = {"v": SCHEMA_VERSION, "client": client, "seq": seq}
    if reason:
        msg["reason"] = reason[:200]
    return json.dumps(msg, separators=(",", ":")).encode()


def encode_command(client: str, seq: int, op: str, **fields: Any) -> bytes:
    """The JSON payload of a command (client side; not validated here)."""
    msg = {"v": SCHEMA_VERSION, "client": client, "seq": seq, "op": op}
    msg.update({k: v for k, v in fields.items() if v is not None})
    return json.dumps(msg, separators=(",", ":")).encode()


def encode_heartbeat(client: str, seq: int, token: str | None = None) -> bytes:
    """A heartbeat (client side); the holder's carry its session token."""
    msg: dict[str, Any] = {"v": SCHEMA_VERSION, "client": client, "seq": seq}
    if token is not None:
        msg["token"] = token
    return json.dumps(msg, separators=(",", ":")).encode()
