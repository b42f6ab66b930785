"""The object catalogue: trapezoid profiles, mass and friction defaults of the objects to tilt.

Owns the parsing and validation of ``tiltd/data/objects.toml`` (or any catalogue file of the
same shape) into frozen :class:`ObjectProfile` records. The planner and the simulator both read
objects through this module.

Object frame (body frame): origin at the bottom-left corner (the corner that rests on support
#1 next to support #2), ``u`` along the bottom edge away from support #2, ``v`` towards the top
edge. The trapezoid is symmetric: its top edge overhangs the bottom edge by
``(top_m - bottom_m) / 2`` on each side.
"""

from __future__ import annotations

import logging
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from tiltd.errors import ConfigError

log = logging.getLogger(__name__)
_DEFAULT_SOURCE = "tiltd/data/objects.toml"
_SHAPES = ("prism", "frustum")


@dataclass(frozen=True, slots=True)
class ObjectProfile:
    """One catalogue entry: the planar trapezoid model of an object, in SI units."""

    name: str
    bottom_m: float
    top_m: float
    height_m: float
    depth_m: float
    mass_kg: float
    com_m: tuple[float, float]   # centre of mass (u, v) in the object frame
    mu_support: float            # friction at A and B
    mu_palm: float               # friction at C
    shape: str = "prism"
    description: str = ""
    estimate: bool = True
    source: str = ""
    source_file: str = field(default="", compare=False)   # the catalogue file it came from

    @property
    def overhang_m(self) -> float:
        """How far the top edge overhangs the bottom edge on each side (m)."""
        return 0.5 * (self.top_m - self.bottom_m)

    @property
    def side_length_m(self) -> float:
        """Length of a slanted side edge (m): the range of delta along the palm-side edge."""
        return float(np.hypot(self.overhang_m, self.height_m))

    def corners_body_m(self) -> np.ndarray:
        """Corners in the object frame, shape (4, 2): bottom-left, bottom-right, top-right,
        top-left (counter-clockwise)."""
        d = self.overhang_m
        return np.array(
            [[0.0, 0.0], [self.bottom_m, 0.0], [self.bottom_m + d, self.height_m],
             [-d, self.height_m]]
        )

    def to_dict(self) -> dict[str, object]:
        """A JSON-safe dict of the profile (for logs and plan files)."""
        return {
            "name": self.name, "shape": self.shape, "bottom_m": self.bottom_m,
            "top_m": self.top_m, "height_m": self.height_m, "depth_m": self.depth_m,
            "mass_kg": self.mass_kg, "com_m": list(self.com_m), "mu_support": self.mu_support,
            "mu_palm": self.mu_palm, "estimate": self.estimate,
        }


def trapezoid_centroid_m(bottom_m: float, top_m: float, height_m: float) -> tuple[float, float]:
    """Centroid (u, v) of the symmetric trapezoid in the object frame."""
    v = height_m * (bottom_m + 2.0 * top_m) / (3.0 * (bottom_m + top_m))
    return (0.5 * bottom_m, v)


def make_profile(
    name: str,
    bottom_m: float,
    top_m: float,
    height_m: float,
    *,
    depth_m: float = 0.1,
    mass_kg: float = 1.0,
    com_m: tuple[float, float] | None = None,
    mu_support: float = 0.1,
    mu_palm: float = 0.1,
    shape: str = "prism",
    source: str = "<code>",
) -> ObjectProfile:
    """Build and validate a profile from numbers (tests, scripts, the ``--object`` override).

    Raises:
        ConfigError: a value is out of range (names ``source``, the key and the expectation).
    """
    entry: dict[str, object] = {
        "bottom_m": bottom_m, "top_m": top_m, "height_m": height_m, "depth_m": depth_m,
        "mass_kg": mass_kg, "mu_support": mu_support, "mu_palm": mu_palm, "shape": shape,
    }
    if com_m is not None:
        entry["com_m"] = list(com_m)
    return _parse_entry(name, entry, source)


def _number(entry: dict[str, object], key: str, where: str, *, minimum: float,
            strict: bool, default: float | None = None) -> float:
    value = entry.get(key, default)
    if value is None:
        raise ConfigError(where, key, "missing; expected a number")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(where, key, f"expected a number, got {value!r}")
    x = float(value)
    if not np.isfinite(x) or (x <= minimum if strict else x < minimum):
        cmp = ">" if strict else ">="
        raise ConfigError(where, key, f"expected a finite number {cmp} {minimum}, got {x}")
    return x


def _parse_entry(name: str, entry: dict[str, object], source: str) -> ObjectProfile:
    where = f"{source} [objects.{name}]"
    known = {"description", "shape", "bottom_m", "top_m", "height_m", "depth_m", "mass_kg",
             "com_m", "mu_support", "mu_palm", "estimate", "source"}
    for key in entry:
        if key not in known:
            raise ConfigError(where, key, f"unknown key; expected one of {sorted(known)}")
    bottom = _number(entry, "bottom_m", where, minimum=0.0, strict=True)
    top = _number(entry, "top_m", where, minimum=0.0, strict=True)
    if top < bottom:
        raise ConfigError(where, "top_m", f"expected top_m >= bottom_m ({bottom}), got {top}")
    height = _number(entry, "height_m", where, minimum=0.0, strict=True)
    depth = _number(entry, "depth_m", where, minimum=0.0, strict=True, default=0.1)
    mass = _number(entry, "mass_kg", where, minimum=0.0, strict=True)
    mu_s = _number(entry, "mu_support", where, minimum=0.0, strict=False, default=0.1)
    mu_p = _number(entry, "mu_palm", where, minimum=0.0, strict=False, default=0.1)
    shape = entry.get("shape", "prism")
    if shape not in _SHAPES:
        raise ConfigError(where, "shape", f"expected one of {list(_SHAPES)}, got {shape!r}")
    com_raw = entry.get("com_m")
    if com_raw is None:
        com = trapezoid_centroid_m(bottom, top, height)
    else:
        if (not isinstance(com_raw, list) or len(com_raw) != 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool)
                           for c in com_raw)):
            raise ConfigError(where, "com_m", f"expected [u, v] in metres, got {com_raw!r}")
        com = (float(com_raw[0]), float(com_raw[1]))
        if not 0.0 <= com[1] <= height:
            raise ConfigError(where, "com_m", f"expected 0 <= v <= height_m, got {com[1]}")
    estimate = entry.get("estimate", True)
    if not isinstance(estimate, bool):
        raise ConfigError(where, "estimate", f"expected true or false, got {estimate!r}")
    return ObjectProfile(
        name=name, bottom_m=bottom, top_m=top, height_m=height, depth_m=depth, mass_kg=mass,
        com_m=com, mu_support=mu_s, mu_palm=mu_p, shape=str(shape),
        description=str(entry.get("description", "")), estimate=estimate,
        source=str(entry.get("source", "")), source_file=source,
    )


def load_catalogue(path: str | Path | None = None) -> dict[str, ObjectProfile]:
    """Read a catalogue file (default: the packaged ``tiltd/data/objects.toml``).

    Raises:
        ConfigError: unreadable file, bad TOML, or an invalid entry.
    """
    if path is None:
        source = _DEFAULT_SOURCE
        text = resources.files("tiltd.data").joinpath("objects.toml").read_text("utf-8")
    else:
        source = str(path)
        try:
            text = Path(path).read_text("utf-8")
        except OSError as exc:
            raise ConfigError(source, "<file>", f"cannot read: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<toml>", f"invalid TOML: {exc}") from exc
    objects = data.get("objects")
    if not isinstance(objects, dict) or not objects:
        raise ConfigError(source, "objects", "expected a table [objects.<name>] per object")
    out: dict[str, ObjectProfile] = {}
    for name, entry in objects.items():
        if not isinstance(entry, dict):
            raise ConfigError(source, f"objects.{name}", "expected a table")
        out[name] = _parse_entry(name, entry, source)
    return out


def load_catalogues(paths: Iterable[str | Path] = ()) -> dict[str, ObjectProfile]:
    """The packaged catalogue with the user's catalogue files over it, in order.

    A user entry with the name of an earlier one replaces it (a warning says which file
    shadows which).

    Raises:
        ConfigError: an unreadable or malformed file (names the file, the object and the key).
    """
    out = dict(load_catalogue())
    seen: set[Path] = set()
    for path in paths:
        if Path(path).resolve() in seen:
            continue
        seen.add(Path(path).resolve())
        for name, prof in load_catalogue(path).items():
            if name in out:
                log.warning("%s: object %r shadows the one from %s", path, name,
                            out[name].source_file or _DEFAULT_SOURCE)
            out[name] = prof
    return out


def get_object(name: str, path: str | Path | None = None, *,
               catalogues: Iterable[str | Path] = ()) -> ObjectProfile:
    """One object by name from the packaged catalogue and the user's files (``path`` and
    ``catalogues``; see :func:`load_catalogues`).

    Raises:
        ConfigError: no such object (the message lists the known names and the files read).
    """
    files = ([path] if path is not None else []) + list(catalogues)
    catalogue = load_catalogues(files)
    try:
        return catalogue[name]
    except KeyError:
        read = ", ".join([_DEFAULT_SOURCE] + [str(f) for f in files])
        raise ConfigError(read, f"objects.{name}",
                          f"unknown object; expected one of {sorted(catalogue)}") from None
