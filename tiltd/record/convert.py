"""From the daemon's per-tick objects to the logged messages (runs on the writer thread).

``tick_messages`` maps one ``tiltd.runtime.scheduler.TickRecord`` to the per-tick topics of
``tiltd.record.schemas``: ``/tiltd/tick`` (inputs, outputs, phase, loop mode, timing),
``/tiltd/motor/command`` (the commands this tick's exchange sent), ``/tiltd/motor/state``
(the replies), ``/tiltd/can/raw`` (the raw frames since the previous tick, when given), ``/tiltd/estimate`` (when the outputs carry theta/delta) and ``/tiltd/events``
(the outputs' events and phase changes), and with a ``SceneConverter`` the Foxglove scene
(``/tf``, ``/scene``) from the motor positions. ``to_jsonable`` turns controller objects into JSON
values: ``to_dict()`` where defined, dataclass fields otherwise, mapping keys as strings.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tiltd import names
from tiltd.record import foxglove

Item = tuple[str, int, dict[str, Any]]


def to_jsonable(obj: Any) -> Any:
    """A JSON-safe copy of ``obj`` (floats kept exactly; plain objects by their public
    attributes; anything else as ``str``)."""
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    to_dict = getattr(obj, "to_dict", None)
    if callable(to_dict):
        return to_jsonable(to_dict())
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "__dict__") and not isinstance(obj, type) and not callable(obj):
        return {k: to_jsonable(v) for k, v in vars(obj).items() if not k.startswith("_")}
    return str(obj)


def _estimate(outputs: dict[str, Any]) -> tuple[float, float] | None:
    if outputs.get("estimate_valid") is False:      # the controller says it has none now
        return None
    est = outputs.get("estimate")
    source = est if isinstance(est, dict) else outputs
    theta, delta = source.get("theta_rad"), source.get("delta_m")
    if (isinstance(theta, (int, float)) and isinstance(delta, (int, float))
            and math.isfinite(theta) and math.isfinite(delta)):
        return float(theta), float(delta)
    return None


class SceneConverter:
    """``/tf`` (world -> palm) and ``/scene`` (linkage, palm outline) from motor positions.

    Uses ``tiltd.model.kinematics`` on a ``tiltd.model.robot.RobotDescription``; ``/tf`` every
    ``tf_every`` ticks, ``/scene`` every ``scene_every`` ticks (defaults: 50 Hz and 10 Hz).
    """

    def __init__(self, robot: Any, tf_every: int = 20, scene_every: int = 100,
                 object_outline_m: list[tuple[float, float]] | None = None,
                 support_angle_rad: float | None = None) -> None:
        from tiltd.model.kinematics import Kinematics, outline

        self.kin = Kinematics(robot)
        self.parallel_m = float(robot.parallel_m)
        self.outline = [(float(x), float(z)) for x, z in outline(robot.palm)]
        self.tf_every, self.scene_every = tf_every, scene_every
        self.object_outline = object_outline_m
        self.supports: list[tuple[str, list[tuple[float, float]]]] = []
        if support_angle_rad is not None:
            a = float(support_angle_rad)      # wall from corner A at this angle to the table
            self.supports = [("table", [(-0.05, 0.0), (0.6, 0.0)]),
                             ("wall", [(0.0, 0.0), (0.4 * math.cos(a), 0.4 * math.sin(a))])]

    def truth_messages(self, t_ns: int, truth: Mapping[str, Any],
                       object_pose: tuple[float, float, float]) -> list[Item]:
        """``/sim/truth`` and the world -> object transform (simulated runs)."""
        x, z, theta = (float(v) for v in object_pose)
        return [(names.TOPIC_TRUTH, t_ns, {"t_ns": t_ns, **to_jsonable(truth)}),
                (names.TOPIC_TF, t_ns, {"transforms": [foxglove.frame_transform(
                    t_ns, foxglove.FRAME_WORLD, foxglove.FRAME_OBJECT, x, z, theta)]})]

    def messages(self, t_ns: int, tick: int, motors: Mapping[int, Any]) -> list[Item]:
        if tick % self.tf_every and tick % self.scene_every:
            return []
        i_crank, i_palm = self.kin.ids
        if i_crank not in motors or i_palm not in motors:
            return []
        q = (float(motors[i_crank].q_rad), float(motors[i_palm].q_rad))
        pose = self.kin.fk(q)
        items: list[Item] = []
        if tick % self.tf_every == 0:
            items.append((names.TOPIC_TF, t_ns, foxglove.frame_transforms(
                t_ns, (float(pose.x_m), float(pose.z_m), float(pose.phi_rad)))))
        if tick % self.scene_every == 0:
            o = self.kin.o
            j = self.kin.pin_world(q)
            _, a_palm = self.kin.crank_angles(q)
            k = o + self.parallel_m * np.array([math.cos(a_palm), math.sin(a_palm)])
            p = j + (k - o)
            linkage = [(float(v[0]), float(v[1])) for v in (o, j, p, k, o)]
            scene = foxglove.palm_scene(t_ns, linkage, self.outline)
            if self.object_outline:
                closed = [*self.object_outline, self.object_outline[0]]
                scene["entities"].append(foxglove.polyline_entity(
                    t_ns, foxglove.FRAME_OBJECT, "object", closed, color=(0.9, 0.5, 0.1, 1.0)))
            for support_id, line in self.supports:
                scene["entities"].append(foxglove.polyline_entity(
                    t_ns, foxglove.FRAME_WORLD, support_id, line, thickness_m=0.006,
                    color=(0.4, 0.4, 0.4, 1.0)))
            items.append((names.TOPIC_SCENE, t_ns, scene))
        return items


class TickConverter:
    """Stateful across ticks (phase changes), used from the writer thread only."""

    def __init__(self, scene: SceneConverter | None = None) -> None:
        self.last_phase: str | None = None
        self.scene = scene

    def tick_messages(self, record: Any, state: Any = None,
                      frames: list[tuple[str, int, Any]] | None = None,
                      truth: tuple[Mapping[str, Any], tuple[float, float, float]] | None = None,
                      ) -> list[Item]:
        """The messages of one tick (``record`` is a ``TickRecord``; ``state`` the controller
        state before the step when the caller has it, else None; ``frames`` the raw CAN
        frames since the previous tick as ``(dir, t_ns, Frame)``)."""
        t_ns = int(record.deadline_ns)
        outputs = to_jsonable(record.outputs)
        if not isinstance(outputs, dict):
            outputs = {"value": outputs}
        phase = str(getattr(record.outputs, "phase", outputs.get("phase", "")))
        tick: dict[str, Any] = {
            "t_ns": t_ns, "tick": int(record.tick), "inputs": to_jsonable(record.inputs),
            "outputs": outputs, "phase": phase, "mode": str(record.mode),
            "timing": {"wake_late_ns": int(record.wake_ns - record.deadline_ns)},
        }
        if not isinstance(tick["inputs"], dict):
            tick["inputs"] = {"value": tick["inputs"]}
        if state is not None:
            tick["state"] = to_jsonable(state)
        items: list[Item] = [(names.TOPIC_TICK, t_ns, tick)]
        items.append((names.TOPIC_MOTOR_CMD, t_ns, {"t_ns": t_ns, "tick": int(record.tick),
                      "commands": [{"motor_id": int(i), **to_jsonable(c)}
                                   for i, c in sorted(record.sent.items())]}))
        items.append((names.TOPIC_MOTOR_STATE, t_ns, {"t_ns": t_ns, "tick": int(record.tick),
                      "states": [{"motor_id": int(i), **to_jsonable(s)}
                                 for i, s in sorted(record.motors.items())]}))
        if frames:
            items.append((names.TOPIC_CAN_RAW, t_ns, {"t_ns": t_ns, "tick": int(record.tick),
                                                      "frames": frames_message(frames)}))
        est = _estimate(outputs)
        if est is not None:
            items.append((names.TOPIC_ESTIMATE, t_ns, {"t_ns": t_ns, "theta_rad": est[0],
                                                       "delta_m": est[1]}))
        if phase != self.last_phase:
            items.append((names.TOPIC_EVENTS, t_ns, {"t_ns": t_ns, "kind": "phase",
                                                     "phase": phase,
                                                     "detail": {"from": self.last_phase}}))
            self.last_phase = phase
        for ev in outputs.get("events", []) or []:
            if isinstance(ev, dict) and isinstance(ev.get("kind"), str):
                items.append((names.TOPIC_EVENTS, t_ns, {"t_ns": t_ns, **ev}))
        if self.scene is not None:
            items.extend(self.scene.messages(t_ns, int(record.tick), record.motors))
            if truth is not None:
                items.extend(self.scene.truth_messages(t_ns, *truth))
        return items


def frames_message(frames: list[tuple[str, int, Any]]) -> list[dict[str, Any]]:
    """``/tiltd/can/raw`` frame entries from ``(dir, t_ns, Frame)`` tuples."""
    return [{"dir": d, "arbitration_id": int(f.arbitration_id), "data_hex": bytes(f.data).hex(),
             "t_ns": int(t)} for d, t, f in frames]


def loop_event_message(event: Any) -> Item:
    """A ``LoopEvent`` (protective stop, stopping, stopped) as an ``/tiltd/events`` message."""
    t_ns = int(event.t_ns)
    return (names.TOPIC_EVENTS, t_ns, {"t_ns": t_ns, "kind": str(event.kind),
                                       "detail": {"text": str(event.detail)}})
