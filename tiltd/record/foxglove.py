"""Foxglove scene messages (JSON flavour of the well-known schemas) for the palm and its world.

Builders return plain dicts for ``Recorder.record`` on ``/tf`` (``foxglove.FrameTransforms``),
``/scene`` (``foxglove.SceneUpdate``) and ``/log`` (``foxglove.Log``). Times are ``{sec, nsec}``
so Foxglove renders them natively.

Frames: the scene plane of ``tiltd.model.kinematics`` (x, z) is the world x-z plane (z up, y into
the picture so that x-y-z is right-handed); ``world`` is that plane's origin, ``palm`` the
effector frame (``PalmPose``), ``object`` the object's centre. Planar poses are
``(x_m, z_m, angle_rad)`` with the angle counter-clockwise from +x towards +z, as in the
kinematics; in 3D that is a rotation about world +y by ``-angle_rad``. Lengths in metres.
"""

from __future__ import annotations

import base64
import math
from collections.abc import Sequence
from typing import Any

FRAME_WORLD = "world"
FRAME_PALM = "palm"
FRAME_OBJECT = "object"

LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = 1, 2, 3, 4, 5
_LINE_STRIP = 0


def ns_to_time(t_ns: int) -> dict[str, int]:
    """Foxglove's ``{sec, nsec}`` time of an integer nanosecond stamp."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _quat_planar(angle_rad: float) -> dict[str, float]:
    # counter-clockwise in (x, z) = rotation about +y by -angle
    half = -0.5 * angle_rad
    return {"x": 0.0, "y": math.sin(half), "z": 0.0, "w": math.cos(half)}


def planar_pose(x_m: float, z_m: float, angle_rad: float = 0.0) -> dict[str, Any]:
    """A Foxglove pose in the scene plane."""
    return {"position": {"x": float(x_m), "y": 0.0, "z": float(z_m)},
            "orientation": _quat_planar(angle_rad)}


def frame_transform(t_ns: int, parent: str, child: str, x_m: float, z_m: float,
                    angle_rad: float = 0.0) -> dict[str, Any]:
    """One ``foxglove.FrameTransform`` of a planar pose."""
    return {"timestamp": ns_to_time(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": float(x_m), "y": 0.0, "z": float(z_m)},
            "rotation": _quat_planar(angle_rad)}


def frame_transforms(t_ns: int, palm_pose: tuple[float, float, float],
                     object_pose: tuple[float, float, float] | None = None) -> dict[str, Any]:
    """``/tf`` message: world -> palm and (when known) world -> object."""
    tfs = [frame_transform(t_ns, FRAME_WORLD, FRAME_PALM, *palm_pose)]
    if object_pose is not None:
        tfs.append(frame_transform(t_ns, FRAME_WORLD, FRAME_OBJECT, *object_pose))
    return {"transforms": tfs}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(t_ns: int, frame_id: str, entity_id: str, **shapes: Any) -> dict[str, Any]:
    entity: dict[str, Any] = {
        "timestamp": ns_to_time(t_ns), "frame_id": frame_id, "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": [],
    }
    entity.update(shapes)
    return entity


def box_entity(t_ns: int, frame_id: str, entity_id: str, size_x_m: float, size_z_m: float,
               depth_m: float = 0.1, color: tuple[float, float, float, float] = (0.8, 0.5, 0.2, 0.8),
               pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict[str, Any]:
    """A box centred on ``pose`` in ``frame_id`` (the object, or a support)."""
    cube = {"pose": planar_pose(*pose), "size": {"x": size_x_m, "y": depth_m, "z": size_z_m},
            "color": _color(*color)}
    return _entity(t_ns, frame_id, entity_id, cubes=[cube])


def polyline_entity(t_ns: int, frame_id: str, entity_id: str,
                    points_xz_m: Sequence[tuple[float, float]], thickness_m: float = 0.004,
                    color: tuple[float, float, float, float] = (0.2, 0.4, 0.9, 1.0)) -> dict[str, Any]:
    """A line strip in the x-z plane (the linkage, the effector's profile)."""
    line = {"type": _LINE_STRIP, "pose": planar_pose(0.0, 0.0), "thickness": thickness_m,
            "scale_invariant": False,
            "points": [{"x": float(x), "y": 0.0, "z": float(z)} for x, z in points_xz_m],
            "color": _color(*color), "colors": [], "indices": []}
    return _entity(t_ns, frame_id, entity_id, lines=[line])


def stl_model_entity(t_ns: int, frame_id: str, entity_id: str, stl: bytes,
                     scale: float = 0.001) -> dict[str, Any]:
    """The effector mesh as an embedded STL model (send once; ``scale`` 0.001 for mm files)."""
    model = {"pose": planar_pose(0.0, 0.0), "scale": {"x": scale, "y": scale, "z": scale},
             "color": _color(0.7, 0.7, 0.75, 1.0), "override_color": False, "url": "",
             "media_type": "model/stl", "data": base64.b64encode(stl).decode()}
    return _entity(t_ns, frame_id, entity_id, models=[model])


def scene_update(entities: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``/scene`` message from entities."""
    return {"deletions": [], "entities": list(entities)}


def palm_scene(t_ns: int, linkage_xz_m: Sequence[tuple[float, float]],
               effector_profile_xz_m: Sequence[tuple[float, float]],
               object_size_m: tuple[float, float] | None = None,
               supports: Sequence[tuple[str, tuple[float, float, float], tuple[float, float]]] = (),
               ) -> dict[str, Any]:
    """A ``/scene`` update of the whole cell.

    Args:
        t_ns: time stamp.
        linkage_xz_m: the five-bar's joint points in ``world`` (ground joints, elbows, tip).
        effector_profile_xz_m: the palm's outline in the ``palm`` frame.
        object_size_m: (width, height) of the object, drawn centred on the ``object`` frame.
        supports: (id, pose (x, z, angle) in world, (width, height)) for the wall and table.
    """
    entities = [polyline_entity(t_ns, FRAME_WORLD, "linkage", linkage_xz_m),
                polyline_entity(t_ns, FRAME_PALM, "effector", effector_profile_xz_m,
                                color=(0.1, 0.7, 0.3, 1.0))]
    if object_size_m is not None:
        entities.append(box_entity(t_ns, FRAME_OBJECT, "object", *object_size_m))
    for support_id, pose, (w_m, h_m) in supports:
        entities.append(box_entity(t_ns, FRAME_WORLD, support_id, w_m, h_m,
                                   depth_m=0.3, color=(0.5, 0.5, 0.5, 0.5), pose=pose))
    return scene_update(entities)


def log_message(t_ns: int, level: int, message: str, name: str = "tiltd") -> dict[str, Any]:
    """``/log`` message (``foxglove.Log``)."""
    return {"timestamp": ns_to_time(t_ns), "level": level, "message": message, "name": name,
            "file": "", "line": 0}
