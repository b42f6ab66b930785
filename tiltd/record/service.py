"""Recording plugged into ``tiltd run``: ``attach(daemon)`` (see ``tiltd.runtime.daemon``).

When ``[record] enabled``, opens the run log (``tiltd.record.runlog``) with the effective
config (JSON and TOML), the firmware profile files of the configured motors, the robot
description file when there is one, the replay factory of the daemon's controller and the
run facts (``daemon.run_info`` if another part set it: object, tilt_control, ...), then adds
a tick sink, a loop-event sink and a closer to ``daemon.extras``, and sets
``daemon.recorder`` so that plug-ins attached later (teleop) can ``record()`` their topics
(``/tiltd/teleop``, ``/tiltd/telemetry``, ``/tiltd/faults``). With a loadable robot
description the log also gets the Foxglove scene (``/tf`` 50 Hz, ``/scene`` 10 Hz; in
simulated runs also the object's outline, the supports, the world -> object transform and
``/sim/truth`` at 50 Hz, read from the plant on the loop thread); with a
motor bus that has ``frame_hook`` (``tiltd.motor.bus.MotorBus``), every raw frame
(``/tiltd/can/raw``, one message per tick). At close: a daemon error as a ``/tiltd/faults``
message and ``daemon.report()`` as metadata ``tiltd.outcome``.

The tick sink costs the tick one closure and one deque append: the ``TickRecord`` holds
immutable references, and ``tiltd.record.convert`` turns it into messages on the writer
thread. The controller state is not part of ``TickRecord``: ``attach`` wraps the daemon's
controller in a ``StateTap`` that remembers the state each step received, and the sink logs
it as ``state`` when ``snapshot_due`` (first tick, every second, after a rotation). Replay
starts at tick 0 or at any snapshot and compares the later snapshots.

Replay factories, by the name a log carries (:data:`REPLAY_FACTORIES`): ``hold`` (the daemon's
hold controller), ``pick`` (the pick as ``tiltd.control.pick.attach`` builds it from the logged
config), ``pick-motion`` and ``pick-motion-force`` (the pick in that tilt mode).
"""

from __future__ import annotations

import importlib.resources
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tiltd import names
from tiltd.control.pick import attach as attach_pick
from tiltd.errors import RecordError
from tiltd.record.convert import (
    SceneConverter,
    TickConverter,
    frames_message,
    loop_event_message,
    to_jsonable,
)
from tiltd.record.process import truth_reader
from tiltd.record.runlog import open_run_log
from tiltd.record.writer import Recorder

log = logging.getLogger(__name__)

HOLD_FACTORY = "hold"        # replay factory names written into logs (see REPLAY_FACTORIES)
PLUGIN_FACTORY = "pick"


def _profile_text(name_or_path: str) -> tuple[str, str] | None:
    try:
        if name_or_path.endswith(".toml") or "/" in name_or_path:
            p = Path(name_or_path)
            return p.name, p.read_text(encoding="utf-8")
        try:
            res = importlib.resources.files("tiltd.firmware_profiles").joinpath(
                f"{name_or_path}.toml")
            return f"{name_or_path}.toml", res.read_text(encoding="utf-8")
        except (ModuleNotFoundError, FileNotFoundError):
            p = Path(__file__).resolve().parents[2] / "firmware_profiles" / f"{name_or_path}.toml"
            return p.name, p.read_text(encoding="utf-8")
    except OSError as exc:
        log.warning("firmware profile %s not attached: %s", name_or_path, exc)
        return None


def _robot_text(description: str) -> tuple[str, str] | None:
    candidates = [Path(description)] if description.endswith(".toml") or "/" in description \
        else [Path(__file__).resolve().parents[1] / "data" / "robots" / f"{description}.toml"]
    for p in candidates:
        if p.is_file():
            return p.name, p.read_text(encoding="utf-8")
    return None


class StateTap:
    """Wraps the daemon's controller to remember the state each ``step`` received.

    The loop's ``TickRecord`` has no controller state; with this tap the tick sink can log
    ``state`` (before the step) when ``Recorder.snapshot_due`` says so, which makes every
    rotated file replayable from its first snapshot and lets replay compare states. Costs
    the tick one attribute store. Everything else is delegated to the wrapped controller.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.last_state_before_step: Any = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def make_inputs(self, t_ns: int, motors: Mapping[int, Any], command: Any | None) -> Any:
        return self.inner.make_inputs(t_ns, motors, command)

    def initial_state(self, inputs: Any) -> Any:
        return self.inner.initial_state(inputs)

    def step(self, state: Any, inputs: Any) -> tuple[Any, Any]:
        self.last_state_before_step = state
        return self.inner.step(state, inputs)


class FrameTap:
    """The motor bus's ``frame_hook``: collects raw frames until the tick sink takes them.

    One tuple append per frame on the caller's thread; the frames of a tick (and of the
    start-up before the first tick) go out with that tick as ``/tiltd/can/raw``.
    """

    def __init__(self, chain: Callable[[str, int, Any], None] | None = None) -> None:
        self.frames: list[tuple[str, int, Any]] = []
        self.chain = chain

    def __call__(self, direction: str, t_ns: int, frame: Any) -> None:
        self.frames.append((direction, t_ns, frame))
        if self.chain is not None:
            self.chain(direction, t_ns, frame)

    def take(self) -> list[tuple[str, int, Any]]:
        frames, self.frames = self.frames, []
        return frames


class RecordingSink:
    """The daemon-facing adapter: tick and event sinks feeding one ``Recorder``."""

    def __init__(self, recorder: Recorder, controller: Any = None,
                 scene: SceneConverter | None = None, daemon: Any = None,
                 frames: FrameTap | None = None, truth: Any = None,
                 truth_every: int = 20) -> None:
        self.recorder = recorder
        self.controller = controller
        self.daemon = daemon
        self.frames = frames
        self.truth = truth              # the simulated plant (``truth()``, ``object_pose()``)
        self.truth_every = truth_every
        self._converter = TickConverter(scene)
        self._failed = False
        # the plant's truth is the simulator's work: left out of the tick's CPU budget
        self._read_truth = truth_reader(truth, daemon)

    def on_tick(self, record: Any) -> None:
        """Tick sink: defer the conversion to the writer thread. A writer that failed (disk
        full, I/O error) ends the run: see :meth:`_recording_failed`."""
        if self.recorder.error is not None:
            if not self._failed:
                self._recording_failed(self.recorder.error)
            return
        state = None
        if self.controller is not None and self.recorder.snapshot_due(int(record.deadline_ns)):
            state = getattr(self.controller, "last_state_before_step", None)
        frames = self.frames.take() if self.frames is not None else None
        truth = None
        if self.truth is not None and record.tick % self.truth_every == 0:
            # read now, on the loop thread: the plant moves on (about 40 us at 50 Hz)
            truth = self._read_truth()
        convert = self._converter.tick_messages
        self.recorder.record_deferred(names.TOPIC_TICK,
                                      lambda: convert(record, state, frames, truth))

    def _recording_failed(self, exc: BaseException) -> None:
        """The policy for a recording failure: a run is not carried on unlogged. The daemon
        gets the error (summary, report, exit 1) and the loop its controlled stop (torque
        ramped to zero, motors out of motor mode), whose ``stopping`` event names the cause."""
        self._failed = True
        reason = f"recording failed: {type(exc).__name__}: {exc}"
        daemon = self.daemon
        if daemon is None:
            return
        if getattr(daemon, "error", None) is None:
            daemon.error = RecordError(reason)
        loop = getattr(daemon, "loop", None)
        if loop is not None:
            loop.request_stop(reason)

    def on_event(self, event: Any) -> None:
        if self.recorder.error is not None:
            return
        topic, t_ns, message = loop_event_message(event)
        self.recorder.record(topic, t_ns, message)

    def close(self) -> None:
        """Closer: the daemon's error as a fault, its run report as ``tiltd.outcome``."""
        metadata: dict[str, Any] = {}
        if self.frames is not None and self.frames.frames:      # the stop's frames
            last = self.frames.take()
            t_last = int(last[-1][1])
            self.recorder.record(names.TOPIC_CAN_RAW, t_last,
                                 {"t_ns": t_last, "frames": frames_message(last)})
        daemon = self.daemon
        if daemon is not None:
            t_ns = self.recorder.last_written_t_ns or 0
            error = getattr(daemon, "error", None)
            if error is not None:
                self.recorder.record(names.TOPIC_FAULTS, t_ns, {
                    "t_ns": t_ns, "source": "daemon", "kind": type(error).__name__,
                    "message": str(error)})
            try:
                # plus ``daemon.run_result`` (e.g. {"success": True}) if a plug-in set it
                metadata["tiltd.outcome"] = to_jsonable(
                    {**daemon.report(), **(getattr(daemon, "run_result", None) or {})})
            except Exception as exc:  # noqa: BLE001 - the outcome is extra; the log must close
                log.warning("run report not recorded: %s", exc)
        stats = self.recorder.close(metadata=metadata)
        log.info("recorded %d messages (%d dropped) to %s", stats.written, stats.dropped,
                 ", ".join(str(p) for p in stats.files))


def _run_facts(cfg: Any, controller: Any) -> dict[str, Any]:
    """``tiltd.run``: sim or robot, the scenario's object, support angle and friction, the
    controller's tilt mode (each only when it can be found; reports group by these)."""
    run: dict[str, Any] = {"mode": "sim" if cfg.sim.enabled else "robot"}
    mode = getattr(getattr(controller, "p", None), "mode", None)
    if isinstance(mode, str):
        run["tilt_control"] = mode
    if not cfg.sim.enabled:
        return run
    run["scenario"] = cfg.sim.scenario
    try:
        from tiltd.model.scenario import pick_scenario, resolve_object

        scenario = pick_scenario(cfg)
        run["object"] = str(resolve_object(scenario).name)
        run["alpha_deg"] = math.degrees(float(scenario.support_angle_rad))
        mu_s, mu_p = float(scenario.mu_support), float(scenario.mu_palm)
        run["friction"] = {"mu_a": mu_s, "mu_b": mu_s, "mu_c": mu_p}
    except Exception as exc:  # noqa: BLE001 - run facts are for reports; the log goes on
        log.info("scenario facts not recorded: %s", exc)
    return run


def _tap_frames(daemon: Any) -> FrameTap | None:
    """Hook a FrameTap into the motor bus when it offers ``frame_hook`` (``tiltd.motor.bus``)."""
    bus = getattr(daemon, "_motors", None)
    if bus is None or not hasattr(bus, "frame_hook"):
        return None
    tap = FrameTap(bus.frame_hook)
    bus.frame_hook = tap
    return tap


def _plant_of(daemon: Any) -> Any:
    """The simulated plant (``tiltd_sim.plant.PalmPlant``) when the run has one."""
    load = getattr(getattr(getattr(daemon, "deployment", None), "sim", None), "load", None)
    if callable(getattr(load, "truth", None)) and callable(getattr(load, "object_pose", None)):
        return load
    return None


def _scene_for(description: str, plant: Any = None,
               alpha_deg: float | None = None) -> SceneConverter | None:
    try:
        from tiltd.model.robot import load_robot

        outline = None
        corners = getattr(getattr(plant, "obj", None), "corners_body_m", None)
        if callable(corners):
            outline = [(float(x), float(z)) for x, z in corners()]
        alpha = math.radians(alpha_deg) if alpha_deg is not None else None
        return SceneConverter(load_robot(description), object_outline_m=outline,
                              support_angle_rad=alpha)
    except Exception as exc:  # noqa: BLE001 - the scene is optional; the log is not
        log.warning("no Foxglove scene in the log (robot %r): %s", description, exc)
        return None


def controller_class_of(controller: Any) -> str:
    """``module.QualName`` of the controller (through wrappers that have ``inner``)."""
    while hasattr(controller, "inner") and not isinstance(controller, type):
        controller = controller.inner
    cls = type(controller)
    return f"{cls.__module__}.{cls.__qualname__}"


def replay_factory_of(controller: Any) -> str | None:
    """The replay factory spec of a controller: its ``replay_factory`` attribute, the hold
    controller's, else the one that rebuilds the controller through the control plug-in."""
    from tiltd.runtime.controller import HoldController

    factory = getattr(controller, "replay_factory", None)
    if factory is None:
        factory = HOLD_FACTORY if isinstance(controller, HoldController) else PLUGIN_FACTORY
    return str(factory)


def attach(daemon: Any) -> None:
    """Open the run log and plug the recorder into the daemon (no-op when disabled): in its
    own process with ``[record] service = "process"`` on the wall clock
    (:mod:`tiltd.record.process`), else a writer thread in the daemon's process (lockstep
    runs always: they stay in one process and deterministic)."""
    cfg = daemon.cfg
    if not cfg.record.enabled:
        return
    from tiltd.config import to_toml

    controller = daemon.controller
    factory = replay_factory_of(controller)
    profiles = {}
    for motor in cfg.motors:
        found = _profile_text(motor.profile)
        if found is not None:
            profiles[found[0]] = found[1]
    run = _run_facts(cfg, controller)
    run.update(getattr(daemon, "run_info", None) or {})
    log_args: dict[str, Any] = {
        "config": cfg.to_dict(), "config_toml": to_toml(cfg), "firmware_profiles": profiles,
        "robot_description": _robot_text(cfg.robot.description),
        "controller_factory": factory, "run": run,
        "controller_class": controller_class_of(controller)}
    if getattr(cfg.record, "service", "inline") == "process" and not cfg.sim.lockstep:
        _attach_process(daemon, log_args, run)
        return
    recorder = open_run_log(cfg.record, **log_args)
    if recorder is None:
        return
    recorder.gate = getattr(daemon, "slack_gate", None)   # write in the loop's slack
    tap = StateTap(controller)
    daemon.controller = tap
    frames = _tap_frames(daemon)
    plant = _plant_of(daemon)
    scene = _scene_for(cfg.robot.description, plant, run.get("alpha_deg"))
    sink = RecordingSink(recorder, tap, scene, daemon, frames, plant if scene else None)
    daemon.recorder = recorder          # for later plug-ins (teleop: /tiltd/teleop, telemetry)
    daemon.extras.sinks.append(sink.on_tick)
    daemon.extras.event_sinks.append(sink.on_event)
    daemon.extras.closers.append(sink.close)
    log.info("recording to %s", recorder.stats.files[0])


def _attach_process(daemon: Any, log_args: dict[str, Any], run: dict[str, Any]) -> None:
    from tiltd.record import process
    from tiltd.record.runlog import run_attachments, run_metadata

    cfg = daemon.cfg
    tap = StateTap(daemon.controller)
    daemon.controller = tap
    frames = _tap_frames(daemon)
    plant = _plant_of(daemon)
    outline = None
    corners = getattr(getattr(plant, "obj", None), "corners_body_m", None)
    if callable(corners):
        outline = [(float(x), float(z)) for x, z in corners()]
    spec = process.LogSpec(
        directory=Path(cfg.record.dir), options=cfg.record,
        metadata=run_metadata(log_args["config"], run, log_args["controller_factory"], None,
                              log_args["controller_class"]),
        attachments=run_attachments(log_args["config_toml"], log_args["firmware_profiles"],
                                    log_args["robot_description"]),
        description=cfg.robot.description, outline=outline, alpha_deg=run.get("alpha_deg"))
    process.attach(daemon, spec, tap, frames, plant)


# -- replay factories --------------------------------------------------------------------------

def config_from_dict(config: Mapping[str, Any]) -> Any:
    """A ``DaemonConfig`` from its ``to_dict()`` (the logged ``tiltd.config``)."""
    import dataclasses
    import typing

    from tiltd.config import DaemonConfig, MotorSection

    def build(cls: Any, values: Mapping[str, Any]) -> Any:
        names_ = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: tuple(v) if isinstance(v, list) else v
                      for k, v in values.items() if k in names_})

    hints = typing.get_type_hints(DaemonConfig)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(DaemonConfig):
        if f.name not in config:
            continue
        if f.name == "motors":
            kwargs["motors"] = tuple(build(MotorSection, m) for m in config["motors"])
        else:
            kwargs[f.name] = build(hints[f.name], config[f.name])
    return DaemonConfig(**kwargs)


def plugin_replay_controller(config: Mapping[str, Any]) -> Any:
    """Replay factory of the pick: rebuild it the way ``tiltd run`` did, through
    :func:`tiltd.control.pick.attach` on a stand-in daemon with the logged config, and take the
    state and inputs classes (with ``from_dict``) from the type hints of its
    ``step(state, inputs)``."""
    import inspect
    import types
    import typing

    from tiltd.record.controllers import DataclassController

    stand_in = types.SimpleNamespace(cfg=config_from_dict(config), controller=None,
                                     run_info=None)
    attach_pick(stand_in)      # module attribute: a test may give another pick
    controller = stand_in.controller
    if controller is None:
        raise RecordError("tiltd.control.pick.attach installed no controller to replay")
    step = type(controller).step
    params = list(inspect.signature(step).parameters)[1:3]
    hints = typing.get_type_hints(step)
    state_cls, inputs_cls = hints[params[0]], hints[params[1]]
    return DataclassController(controller.step, state_cls, inputs_cls)


def _replay_in_mode(config: Mapping[str, Any], mode: str) -> Any:
    """The pick's replay controller with its tilt in ``mode``."""
    from dataclasses import replace

    from tiltd.control.controller import PickController
    from tiltd.record.controllers import DataclassController

    rc = plugin_replay_controller(config)
    wrapper = rc.step_fn.__self__
    p = wrapper.inner
    inner = PickController(p.robot, p.geom.obj, p.geom.alpha, replace(p.p, mode=mode),
                           dt_s=p.dt)
    return DataclassController(wrapper.with_inner(inner).step, rc.state_cls, rc.inputs_cls)


def motion_replay_controller(config: Mapping[str, Any]) -> Any:
    """Replay factory of logs whose pick ran the motion tilt mode."""
    return _replay_in_mode(config, "motion")


def motion_force_replay_controller(config: Mapping[str, Any]) -> Any:
    """Replay factory of logs whose pick ran the motion-force tilt mode."""
    return _replay_in_mode(config, "motion-force")


# -- replay of the hold controller ----------------------------------------------------------

@dataclass(frozen=True, slots=True)
class _LoggedMotor:
    q_rad: float


class HoldReplay:
    """``ReplayController`` over ``tiltd.runtime.controller.HoldController``."""

    def __init__(self, kp: float, kd: float) -> None:
        from tiltd.runtime.controller import HoldController

        self.inner = HoldController(kp, kd)

    def inputs_from_dict(self, d: Mapping[str, Any]) -> Any:
        from tiltd.runtime.controller import HoldInputs

        motors = {int(k): _LoggedMotor(float(v["q_rad"])) for k, v in d["motors"].items()}
        return HoldInputs(int(d["t_ns"]), motors, d.get("command"))

    def state_from_dict(self, d: Mapping[str, Any]) -> Any:
        from tiltd.runtime.controller import HoldState

        return HoldState(tuple(sorted((int(k), float(v)) for k, v in d["q_hold_rad"].items())))

    def initial_state(self, inputs: Any) -> Any:
        return self.inner.initial_state(inputs)

    def step(self, state: Any, inputs: Any) -> tuple[Any, Any]:
        return self.inner.step(state, inputs)


def hold_replay_controller(config: Mapping[str, Any]) -> HoldReplay:
    """Replay factory: the hold controller with the logged ``control.hold_kp/hold_kd``."""
    control = dict(config.get("control", {}))
    return HoldReplay(float(control.get("hold_kp", 100.0)), float(control.get("hold_kd", 2.4)))


# Every replay factory, by the name a log's ``tiltd.controller`` metadata carries. The dotted
# names are what logs written before the names existed carry.
REPLAY_FACTORIES: dict[str, Callable[[Mapping[str, Any]], Any]] = {
    "hold": hold_replay_controller,
    "pick": plugin_replay_controller,
    "pick-motion": motion_replay_controller,
    "pick-motion-force": motion_force_replay_controller,
    "tiltd.record.attach:hold_replay_controller": hold_replay_controller,
    "tiltd.record.attach:plugin_replay_controller": plugin_replay_controller,
    "tiltd.control.manual:motion_replay_controller": motion_replay_controller,
    "tiltd.control.manual:motion_force_replay_controller": motion_force_replay_controller,
    "tiltd.demo:motion_replay_controller": motion_replay_controller,
    "tiltd.demo:motion_force_replay_controller": motion_force_replay_controller,
}
