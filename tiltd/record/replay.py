"""Replay of logs: the controller check (bit for bit) and re-publishing telemetry on zenoh.

**The contract with the daemon** (topic ``/tiltd/tick``, see ``tiltd.record.schemas``): each
tick message holds ``tick`` (consecutive ints), ``inputs`` (``ControllerInputs.to_dict()``,
what ``step`` received), ``outputs`` (``ControllerOutputs.to_dict()``, what ``step`` returned)
and, on the first tick of a file and whenever ``Recorder.snapshot_due`` is true, ``state``
(``ControllerState.to_dict()`` *before* the step). The metadata record ``tiltd.controller``
names the replay factory: ``{"factory": NAME}`` (see :func:`load_factory`); the factory is called
with the effective config (metadata ``tiltd.config``, decoded JSON) and returns an object with
``step(state, inputs) -> (state, outputs)``, ``state_from_dict(d)`` and ``inputs_from_dict(d)``
(``DataclassController`` adapts classes that have ``from_dict``); with ``initial_state(inputs)``
as well, a log that starts at tick 0 replays without a logged state, as the daemon's loop
starts. (``tiltd.record.service`` logs the state on tick 0, every second and at rotations.)

``check_log`` starts at the first tick that carries a state (or tick 0, see above), steps the
controller with every logged input and compares ``outputs.to_dict()`` with the logged outputs and, where a later tick
carries a state, the replayed state with it. Comparison is exact: floats by their IEEE bits
(after the same JSON round trip the log applied, which is lossless for floats). A gap in tick
numbers (dropped records) stops exact replay until the next tick with a state. Ticks logged
in loop mode ``protective_stop`` are stepped but not compared (the loop logged its hold
outputs there).
"""

from __future__ import annotations

import itertools
import json
import math
import struct
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tiltd import names
from tiltd.errors import RecordError
from tiltd.record.controllers import ReplayController
from tiltd.record.reader import LogContents, LoggedMessage, read_log, stream_log
from tiltd.record.writer import encode_message

# Loop modes in which the daemon logs its own outputs instead of the controller's.
OVERRIDDEN_MODES = frozenset({"protective_stop"})


@dataclass(frozen=True, slots=True)
class Divergence:
    """The first place where replay and log disagree."""

    tick: int
    field: str          # dotted path, e.g. "outputs.commands.1.t_ff_nm"
    logged: Any
    replayed: Any

    def describe(self) -> str:
        return (f"tick {self.tick}: {self.field}: logged {self.logged!r}, "
                f"replayed {self.replayed!r}")


@dataclass(slots=True)
class CheckResult:
    ticks_checked: int = 0
    ticks_skipped: int = 0           # before the first state, or in gaps until a state
    state_checks: int = 0
    gaps: int = 0
    ticks_overridden: int = 0        # stepped, but the log holds the loop's outputs
    divergences: list[Divergence] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.divergences and self.ticks_checked > 0

    @property
    def first(self) -> Divergence | None:
        return self.divergences[0] if self.divergences else None


def _same_float(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)


def first_difference(logged: Any, replayed: Any, path: str) -> tuple[str, Any, Any] | None:
    """The first leaf where two JSON values differ (exactly), as (path, logged, replayed)."""
    if isinstance(logged, dict) and isinstance(replayed, dict):
        for key in sorted(set(logged) | set(replayed), key=str):
            if key not in logged or key not in replayed:
                return (f"{path}.{key}", logged.get(key, "<missing>"),
                        replayed.get(key, "<missing>"))
            diff = first_difference(logged[key], replayed[key], f"{path}.{key}")
            if diff is not None:
                return diff
        return None
    if isinstance(logged, list) and isinstance(replayed, list):
        for i, (a, b) in enumerate(zip(logged, replayed, strict=False)):
            diff = first_difference(a, b, f"{path}.{i}")
            if diff is not None:
                return diff
        if len(logged) != len(replayed):
            return (f"{path}.length", len(logged), len(replayed))
        return None
    if isinstance(logged, float) and isinstance(replayed, float):
        return None if _same_float(logged, replayed) else (path, logged, replayed)
    if type(logged) is not type(replayed) or logged != replayed:
        return (path, logged, replayed)
    return None


def _as_logged(obj: Any) -> Any:
    """``obj.to_dict()`` after the JSON round trip the recorder applies."""
    d = obj.to_dict() if hasattr(obj, "to_dict") else obj
    return json.loads(encode_message(d))


_EXTRA_FACTORIES: dict[str, Callable[[Mapping[str, Any]], ReplayController]] = {}


def register_factory(name: str,
                     factory: Callable[[Mapping[str, Any]], ReplayController]) -> None:
    """Make ``factory`` the replay factory of logs that name ``name`` (a controller of yours)."""
    _EXTRA_FACTORIES[name] = factory


def load_factory(spec: str) -> Callable[[Mapping[str, Any]], ReplayController]:
    """The replay factory a log names: one of ``tiltd.record.service.REPLAY_FACTORIES`` or
    one given to :func:`register_factory`.

    Raises:
        RecordError: no factory has that name.
    """
    from tiltd.record.service import REPLAY_FACTORIES

    table = {**REPLAY_FACTORIES, **_EXTRA_FACTORIES}
    try:
        return table[spec]
    except KeyError:
        known = ", ".join(k for k in table if ":" not in k)
        raise RecordError(f"controller factory {spec!r}: unknown (known: {known})") from None


def controller_for_log(contents: LogContents, factory_spec: str | None = None,
                       config: Mapping[str, Any] | None = None) -> ReplayController:
    """Build the replay controller a log names (or ``factory_spec``), with its config."""
    spec = factory_spec
    if spec is None:
        meta = contents.metadata.get("tiltd.controller", {})
        spec = meta.get("factory")
        if spec is None and "json" in meta:
            spec = json.loads(meta["json"]).get("factory")
    if not spec:
        raise RecordError(f"{contents.path}: no tiltd.controller metadata naming a factory; "
                          f"pass --controller NAME")
    cfg = config if config is not None else (contents.metadata_json("tiltd.config") or {})
    return load_factory(spec)(cfg)


def check_ticks(ticks: Iterable[Mapping[str, Any]], controller: ReplayController,
                max_divergences: int = 1) -> CheckResult:
    """Replay logged tick messages through ``controller`` and compare exactly."""
    result = CheckResult()
    state: Any = None
    expected_tick: int | None = None
    for msg in ticks:
        tick = int(msg["tick"])
        logged_state = msg.get("state")
        if expected_tick is not None and tick != expected_tick:
            result.gaps += 1
            state = None
        if logged_state is not None:
            if state is not None:
                diff = first_difference(logged_state, _as_logged(state), "state")
                result.state_checks += 1
                if diff is not None:
                    result.divergences.append(Divergence(tick, *diff))
                    if len(result.divergences) >= max_divergences:
                        return result
            state = controller.state_from_dict(logged_state)
        inputs = None
        if state is None and tick == 0 and hasattr(controller, "initial_state"):
            inputs = controller.inputs_from_dict(msg["inputs"])
            state = controller.initial_state(inputs)     # what the daemon's loop does
        if state is None:
            result.ticks_skipped += 1
            expected_tick = tick + 1
            continue
        if inputs is None:
            inputs = controller.inputs_from_dict(msg["inputs"])
        state, outputs = controller.step(state, inputs)
        expected_tick = tick + 1
        if msg.get("mode") in OVERRIDDEN_MODES:
            result.ticks_overridden += 1      # the loop replaced the outputs: nothing to compare
            continue
        result.ticks_checked += 1
        diff = first_difference(msg["outputs"], _as_logged(outputs), "outputs")
        if diff is not None:
            result.divergences.append(Divergence(tick, *diff))
            if len(result.divergences) >= max_divergences:
                return result
    return result


def check_log(path: str, controller: ReplayController | None = None,
              factory_spec: str | None = None, max_divergences: int = 1) -> CheckResult:
    """``tiltd replay FILE --check``: replay the controller of ``path`` against its log.

    Streams the ticks (memory does not grow with the log's length); a cut log is checked up
    to its last complete chunk.

    Raises:
        RecordError: unreadable log, no tick messages, or no controller to build.
    """
    contents = LogContents(Path(path))
    ticks = (m.message for m in stream_log(path, [names.TOPIC_TICK], contents))
    first = next(ticks, None)            # metadata precede the first message in tiltd logs
    if first is None:
        raise RecordError(f"{path}: no {names.TOPIC_TICK} messages to replay")
    ctl = controller if controller is not None else controller_for_log(contents, factory_spec)
    return check_ticks(itertools.chain([first], ticks), ctl, max_divergences)


# -- publish ----------------------------------------------------------------------------------

PUBLISHED_TOPICS: dict[str, str] = {
    names.TOPIC_TELEMETRY: names.KEY_TELEMETRY,
    names.TOPIC_EVENTS: names.KEY_EVENTS,
}


def loopback_zenoh_config(connect: Sequence[str] = (), listen: Sequence[str] = ()) -> Any:
    """A zenoh peer config: multicast scouting and gossip off, the given tcp endpoints only."""
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("peer"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return cfg


@dataclass(slots=True)
class PublishResult:
    published: int = 0
    by_key: dict[str, int] = field(default_factory=dict)
    duration_s: float = 0.0


def publish_log(messages: Sequence[LoggedMessage], put: Callable[[str, bytes], None],
                robot: str = names.DEFAULT_ROBOT, speed: float = 1.0,
                stop: threading.Event | None = None,
                sleep: Callable[[float], None] = time.sleep) -> PublishResult:
    """Put each telemetry/event message on its live key at its logged time / ``speed``.

    ``speed <= 0`` or ``math.inf`` publishes as fast as possible.
    """
    chosen = sorted((m for m in messages if m.topic in PUBLISHED_TOPICS), key=lambda m: m.t_ns)
    result = PublishResult()
    if not chosen:
        return result
    t0_log = chosen[0].t_ns
    t0 = time.monotonic()
    for m in chosen:
        if stop is not None and stop.is_set():
            break
        if speed > 0 and not math.isinf(speed):
            due = t0 + (m.t_ns - t0_log) / 1e9 / speed
            delay = due - time.monotonic()
            if delay > 0:
                sleep(delay)
        key = names.key(robot, PUBLISHED_TOPICS[m.topic])
        put(key, encode_message(m.message))
        result.published += 1
        result.by_key[key] = result.by_key.get(key, 0) + 1
    result.duration_s = time.monotonic() - t0
    return result


def publish_file(path: str, connect: Sequence[str], listen: Sequence[str] = (),
                 robot: str | None = None, speed: float = 1.0,
                 settle_s: float = 0.5) -> PublishResult:
    """``tiltd replay FILE --publish``: open a loopback zenoh session and publish the log.

    ``settle_s`` waits after opening so that subscribers' declarations arrive before the
    first put (zenoh drops puts nobody is known to want yet).
    """
    import zenoh

    contents = read_log(path, topics=list(PUBLISHED_TOPICS))
    if robot is None:
        cfg = contents.metadata_json("tiltd.config") or {}
        robot = str(cfg.get("robot", {}).get("name", names.DEFAULT_ROBOT))
    session = zenoh.open(loopback_zenoh_config(connect, listen))
    try:
        publishers: dict[str, Any] = {}
        for leaf in PUBLISHED_TOPICS.values():
            key = names.key(robot, leaf)
            publishers[key] = session.declare_publisher(key)
        time.sleep(settle_s)

        def put(key: str, data: bytes) -> None:
            pub = publishers.get(key)
            if pub is None:
                pub = publishers[key] = session.declare_publisher(key)
            pub.put(data)

        result = publish_log(contents.messages, put, robot=robot, speed=speed)
        for pub in publishers.values():
            pub.undeclare()
        return result
    finally:
        session.close()
