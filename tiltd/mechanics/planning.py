"""Secure tilt planning: a straight path from the delta axis to the theta axis inside the
force-closure set (Sec. "Planning" of the paper), with the margin along it.

Owns :class:`TiltPlan`, :func:`evaluate_path` (check a given initial/target pair) and
:func:`best_plan` (the pair whose straight path has the largest smallest margin).

The initial configuration is ``(theta = 0, delta = delta0_m)`` (on the delta axis: the palm
touches the upright object at height delta0 along its edge), the target is
``(theta = theta1_rad, delta = 0)`` (on the theta axis: the object tilted by theta1 with the
palm at its bottom-right corner). The path is the straight segment between them in the
(theta, delta) plane; it is checked at ``samples`` evenly spaced points by the force-closure
LP, and the plan's margin is the smallest margin met (see ``force_closure`` for what the
margin means).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltd.errors import PlanningError
from tiltd.mechanics.force_closure import MARGIN_TOL, BatchSolver, Friction
from tiltd.mechanics.geometry import contact_arrays, theta_range_rad
from tiltd.mechanics.maps import grid_axes, margin_map
from tiltd.model.objects import ObjectProfile


@dataclass(frozen=True, slots=True)
class TiltPlan:
    """A straight tilt path and its margins. ``path`` is (n, 2): (theta_rad, delta_m)."""

    delta0_m: float
    theta1_rad: float
    path: np.ndarray
    margins: np.ndarray
    friction: Friction

    @property
    def min_margin(self) -> float:
        return float(self.margins.min())

    @property
    def secure(self) -> bool:
        """Every sample of the path is in force closure."""
        return bool(self.min_margin > MARGIN_TOL)

    @property
    def initial(self) -> tuple[float, float]:
        return (0.0, self.delta0_m)

    @property
    def target(self) -> tuple[float, float]:
        return (self.theta1_rad, 0.0)

    def to_dict(self) -> dict[str, object]:
        """JSON-safe: degrees for theta, metres for delta; None for -inf margins (invalid
        poses or infeasible LPs)."""
        return {
            "initial": {"theta_deg": 0.0, "delta_m": self.delta0_m},
            "target": {"theta_deg": float(np.degrees(self.theta1_rad)), "delta_m": 0.0},
            "path": [[float(np.degrees(t)), float(d)] for t, d in self.path],
            "margins": [float(m) if np.isfinite(m) else None for m in self.margins],
            "min_margin": self.min_margin if np.isfinite(self.min_margin) else None,
            "secure": self.secure,
        }


def straight_path(delta0_m: float, theta1_rad: float, samples: int = 101) -> np.ndarray:
    """(samples, 2) points (theta_rad, delta_m) from (0, delta0) to (theta1, 0)."""
    s = np.linspace(0.0, 1.0, samples)
    return np.stack([s * theta1_rad, (1.0 - s) * delta0_m], 1)


def evaluate_path(profile: ObjectProfile, alpha_rad: float, friction: Friction,
                  delta0_m: float, theta1_rad: float, samples: int = 101,
                  solver: BatchSolver | None = None) -> TiltPlan:
    """Margins along the straight path from (0, delta0) to (theta1, 0)."""
    path = straight_path(delta0_m, theta1_rad, samples)
    arr = contact_arrays(profile, alpha_rad, path[:, 0], path[:, 1])
    margins = np.full(samples, -np.inf)
    idx = np.flatnonzero(arr.valid)
    if idx.size:
        margins[idx] = (solver or BatchSolver()).margins(
            arr.points[idx], arr.normals[idx], friction.as_array()[None, :])
    return TiltPlan(float(delta0_m), float(theta1_rad), path, margins, friction)


def _interp(field: np.ndarray, th: np.ndarray, de: np.ndarray, q_th: np.ndarray,
            q_de: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``field`` on the uniform grid (th, de) at query points."""
    fi = np.clip((q_th - th[0]) / (th[1] - th[0]), 0, th.size - 1 - 1e-9)
    fj = np.clip((q_de - de[0]) / (de[1] - de[0]), 0, de.size - 1 - 1e-9)
    i0, j0 = fi.astype(int), fj.astype(int)
    wi, wj = fi - i0, fj - j0
    return ((1 - wi) * (1 - wj) * field[i0, j0] + wi * (1 - wj) * field[i0 + 1, j0]
            + (1 - wi) * wj * field[i0, j0 + 1] + wi * wj * field[i0 + 1, j0 + 1])


def best_plan(profile: ObjectProfile, alpha_rad: float, friction: Friction, *,
              theta_target_deg: tuple[float, float] | None = None,
              delta_initial_m: tuple[float, float] | None = None,
              grid: int = 61, samples: int = 101) -> TiltPlan:
    """The initial/target pair whose straight path has the largest smallest margin.

    Candidates are scored on a margin field interpolated from a ``grid`` x ``grid`` LP map,
    then the best candidates are checked exactly (LPs at ``samples`` path points) until one
    passes.

    Args:
        theta_target_deg: allowed range of the target tilt (default: the whole valid range).
        delta_initial_m: allowed range of the initial palm contact (default: the whole edge).

    Raises:
        PlanningError: no candidate path lies inside the force-closure set.
    """
    theta_max = theta_range_rad(profile, alpha_rad)
    if theta_max <= 0.0:
        raise PlanningError(f"no valid tilted pose of {profile.name} at this support angle")
    th, de = grid_axes(profile, grid, grid, theta_max)
    field = margin_map(profile, alpha_rad, friction, th, de)
    field = np.where(np.isfinite(field), field, -1.0)
    lo_t, hi_t = (0.0, theta_max) if theta_target_deg is None else (
        np.radians(theta_target_deg[0]), min(np.radians(theta_target_deg[1]), theta_max))
    lo_d, hi_d = (0.0, profile.side_length_m) if delta_initial_m is None else delta_initial_m
    lo_d, hi_d = max(lo_d, 0.0), min(hi_d, profile.side_length_m)
    if lo_t > hi_t or lo_d > hi_d:
        raise PlanningError("the requested initial/target ranges are empty for this object")
    # Candidates: the grid points inside each range, and the range's ends.
    cand_t = np.unique(np.concatenate([th[(th >= lo_t) & (th <= hi_t)], [lo_t, hi_t]]))
    cand_d = np.unique(np.concatenate([de[(de >= lo_d) & (de <= hi_d)], [lo_d, hi_d]]))
    cand_t = cand_t[cand_t > 0]
    cand_d = cand_d[cand_d > 0]
    if cand_t.size == 0 or cand_d.size == 0:
        raise PlanningError("a tilt needs a target theta > 0 and an initial delta > 0")
    s = np.linspace(0.0, 1.0, 2 * grid)
    tt, dd = np.meshgrid(cand_t, cand_d, indexing="ij")          # (n_t, n_d) pairs
    q_th = tt[..., None] * s
    q_de = dd[..., None] * (1.0 - s)
    score = _interp(field, th, de, q_th, q_de).min(axis=-1)
    order = np.argsort(score, axis=None)[::-1]
    solver = BatchSolver()
    for flat in order[:20]:
        if score.flat[flat] <= MARGIN_TOL:
            break
        i, j = np.unravel_index(flat, score.shape)
        plan = evaluate_path(profile, alpha_rad, friction, float(dd[i, j]), float(tt[i, j]),
                             samples, solver)
        if plan.secure:
            return plan
    raise PlanningError(
        f"no straight tilt path of {profile.name} stays in force closure "
        f"(mu_A={friction.mu_a}, mu_B={friction.mu_b}, mu_C={friction.mu_c})")


def margin_field(profile: ObjectProfile, alpha_rad: float, friction: Friction, grid: int = 41
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta axis, delta axis, margins) of a ``grid`` x ``grid`` LP map over the valid tilts
    and the whole edge; -1 where a pose is invalid (empty axes when no tilt is valid)."""
    theta_max = theta_range_rad(profile, alpha_rad)
    if theta_max <= 0.0:
        return np.zeros(0), np.zeros(0), np.zeros((0, 0))
    th, de = grid_axes(profile, grid, grid, theta_max)
    field = margin_map(profile, alpha_rad, friction, th, de)
    return th, de, np.where(np.isfinite(field), field, -1.0)


def initial_scores(profile: ObjectProfile, alpha_rad: float, friction: Friction,
                   deltas_m: np.ndarray, grid: int = 41,
                   field: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """For each initial contact in ``deltas_m``: the best straight path's smallest margin on
    the interpolated margin field (:func:`margin_field`, one LP map for all; or ``field``) and
    its target tilt. A score is an estimate; :func:`evaluate_path` checks a chosen pair by the
    LP. Scores are -1 where no target gives a positive one."""
    deltas = np.asarray(deltas_m, dtype=float)
    th, de, f = field if field is not None else margin_field(profile, alpha_rad, friction, grid)
    if th.size == 0:
        return np.full(deltas.shape, -1.0), np.zeros(deltas.shape)
    cand_t = th[th > 0]
    s = np.linspace(0.0, 1.0, 2 * th.size)
    tt, dd = np.meshgrid(cand_t, deltas, indexing="ij")
    score = _interp(f, th, de, tt[..., None] * s, dd[..., None] * (1.0 - s)).min(axis=-1)
    best = np.argmax(score, axis=0)
    return score[best, np.arange(deltas.size)], cand_t[best]
