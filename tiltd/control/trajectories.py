"""Ruckig time laws for the controller: jerk-limited motion along a path parameter or in joint
space. One Ruckig instance with its InputParameter/OutputParameter per law, made once and
reused every tick; the current kinematic state always comes from the caller (the controller
state), so each call is a pure function of its arguments and replay is exact.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right
from itertools import pairwise
from math import copysign

from ruckig import InputParameter, OutputParameter, Result, Ruckig


STEP1_MEMO_MAX = 50_000      # entries of a step1 memo (cleared when full)
_WORKING, _FINISHED = Result.Working, Result.Finished   # (an Enum member's lookup: ~0.15 us)


class TimeLaw:
    """Jerk-limited motion of ``dofs`` coordinates towards a target, one tick at a time."""

    def __init__(self, dofs: int, dt_s: float,
                 memo: dict[tuple[float, ...], tuple[float, float, float, bool]] | None = None
                 ) -> None:
        """``memo``: where :meth:`step1` keeps its results by their exact inputs (Ruckig is
        reset before every call: its output is a function of them alone), shared by the laws
        given the same dict: a campaign's trials run the same free moves, approaches, tucks
        and lifts from rest with the same limits, tick for tick. None: no memo (a dict
        growing on the real-time tick would resize there; the daemon's law has a fixed one,
        :meth:`prefill`)."""
        self.dofs = dofs
        self._memo = memo
        self._fixed = False                  # the memo is read, not added to (prefill)
        self._otg = Ruckig(dofs, dt_s)
        self._dt = float(dt_s)
        self._inp = InputParameter(dofs)
        self._out = OutputParameter(dofs)
        self._limits1: tuple[float, float, float] | None = None   # step1's limits, as set
        self._target1: float | None = None                          # step1's target, as set
        # step1's last computed (position, velocity, acceleration, finished), which the input
        # parameter holds as its current state (OutputParameter.pass_to_input)
        self._passed: tuple[float, float, float, bool] | None = None

    def step(self, pos: list[float], vel: list[float], acc: list[float], target: list[float],
             v_max: list[float], a_max: list[float], j_max: list[float]
             ) -> tuple[list[float], list[float], list[float], bool]:
        """(position, velocity, acceleration, finished) one tick later."""
        inp = self._inp
        self._limits1 = self._target1 = self._passed = None
        inp.current_position = pos
        inp.current_velocity = vel
        inp.current_acceleration = acc
        inp.target_position = target
        inp.target_velocity = [0.0] * self.dofs
        inp.target_acceleration = [0.0] * self.dofs
        inp.max_velocity = v_max
        inp.max_acceleration = a_max
        inp.max_jerk = j_max
        # Ruckig keeps the last trajectory and only advances it when the input looks
        # unchanged; reset so every call computes from its arguments alone (bit-exact replay)
        self._otg.reset()
        res = self._otg.update(inp, self._out)
        if res != _WORKING and res != _FINISHED:
            # invalid input (e.g. a state outside the limits): hold where we are
            return list(pos), [0.0] * self.dofs, [0.0] * self.dofs, True
        out = self._out
        return (list(out.new_position), list(out.new_velocity), list(out.new_acceleration),
                res == _FINISHED)

    def step1(self, pos: float, vel: float, acc: float, target: float, v_max: float,
              a_max: float, j_max: float) -> tuple[float, float, float, bool]:
        """:meth:`step` of a one-coordinate law in plain floats: the same Ruckig input, so the
        same numbers (the zero target velocity and acceleration, the limits and the target
        are set only when they change: the input parameter keeps them between calls; so is the
        current state, which is the last result's when the caller passes that result's very
        floats back); with a memo, results kept by their exact inputs."""
        memo = self._memo
        if memo is not None:
            key: tuple[float, ...] = (self._dt, pos, vel, acc, target, v_max, a_max, j_max)
            if not (pos and vel and acc):        # a zero among them: keys tell 0.0 from -0.0
                key += (copysign(1.0, pos), copysign(1.0, vel), copysign(1.0, acc))
            hit = memo.get(key)
            if hit is not None:
                return hit
        inp = self._inp
        if self._limits1 != (v_max, a_max, j_max):
            inp.target_velocity = [0.0]
            inp.target_acceleration = [0.0]
            inp.max_velocity = [v_max]
            inp.max_acceleration = [a_max]
            inp.max_jerk = [j_max]
            self._limits1 = (v_max, a_max, j_max)
        if self._target1 != target or not target:      # (0.0 and -0.0 set apart)
            inp.target_position = [target]
            self._target1 = target
        last = self._passed
        if last is None or pos is not last[0] or vel is not last[1] or acc is not last[2]:
            inp.current_position = [pos]
            inp.current_velocity = [vel]
            inp.current_acceleration = [acc]
        self._otg.reset()
        out = self._out
        res = self._otg.update(inp, out)
        if res != _WORKING and res != _FINISHED:
            got = (pos, 0.0, 0.0, True)
            self._passed = None
        else:
            got = (out.new_position[0], out.new_velocity[0], out.new_acceleration[0],
                   res == _FINISHED)
            out.pass_to_input(inp)
            self._passed = got
        if memo is not None and not self._fixed:
            if len(memo) >= STEP1_MEMO_MAX:
                memo.clear()
            memo[key] = got
        return got

    def prefill(self, limits: list[tuple[float, float, float]], target: float = 1.0) -> int:
        """A memo of :meth:`step1`'s steps from rest (0.0, 0.0, 0.0) to ``target`` under each
        of ``limits`` (v_max, a_max, j_max), tick by tick until finished, made now and fixed:
        later calls read it and add nothing (made before a real-time loop, it does not grow
        on the tick; a step off these paths, e.g. after a wait, is computed). Returns its
        size."""
        self._memo = memo = {} if self._memo is None else self._memo
        self._fixed = False
        for v, a, j in limits:
            s = (0.0, 0.0, 0.0)
            for _ in range(STEP1_MEMO_MAX):
                got = self.step1(s[0], s[1], s[2], target, v, a, j)
                if got[3]:
                    break
                s = got[:3]
        self._fixed = True
        return len(memo)


class PathTable:
    """A joint path's table as plain floats, for the tick: (crank, palm) at and slope at a
    path parameter, the same numbers as ``JointPath.at`` / ``JointPath.slope`` (``np.interp``'s
    formula, ``searchsorted``'s segment) without numpy's per-call overhead on two values."""

    __slots__ = ("_last", "_q0", "_q1", "_s", "path")

    def __init__(self, path: object) -> None:
        self.path = path
        sigma = [float(x) for x in path.sigma]  # type: ignore[attr-defined]
        if any(b <= a for a, b in pairwise(sigma)):
            raise ValueError("path parameter not strictly increasing")
        self._s = sigma
        q = path.q  # type: ignore[attr-defined]
        self._q0 = [float(x) for x in q[:, 0]]
        self._q1 = [float(x) for x in q[:, 1]]
        self._last = len(sigma) - 1

    def at(self, s: float) -> tuple[float, float]:
        """(crank, palm) at ``s`` clamped to [0, 1], interpolated as ``np.interp`` does."""
        s = min(1.0, max(0.0, s))
        xs = self._s
        q0, q1 = self._q0, self._q1
        if s > xs[-1]:
            return q0[-1], q1[-1]
        if s < xs[0]:
            return q0[0], q1[0]
        j = bisect_right(xs, s) - 1
        if j == self._last or xs[j] == s:
            return q0[j], q1[j]
        x0 = xs[j]
        dx = xs[j + 1] - x0
        return ((q0[j + 1] - q0[j]) / dx * (s - x0) + q0[j],
                (q1[j + 1] - q1[j]) / dx * (s - x0) + q1[j])

    def slope(self, s: float) -> tuple[float, float]:
        """dq/dsigma at ``s``: the table's finite difference on the segment ``JointPath.slope``
        takes."""
        i = min(self._last - 1, max(0, bisect_left(self._s, s) - 1))
        ds = self._s[i + 1] - self._s[i]
        return (self._q0[i + 1] - self._q0[i]) / ds, (self._q1[i + 1] - self._q1[i]) / ds

    def at_slope(self, s: float) -> tuple[float, float, float, float]:
        """``(*at(s), *slope(s))`` in one call (the tick's reference and its slope on the same
        parameter): the same numbers."""
        xs = self._s
        q0, q1 = self._q0, self._q1
        last = self._last
        b = bisect_left(xs, s)
        i = b - 1
        i = i if i > 0 else 0                      # min(last - 1, max(0, i))
        i = i if i < last - 1 else last - 1
        ds = xs[i + 1] - xs[i]
        k0 = (q0[i + 1] - q0[i]) / ds
        k1 = (q1[i + 1] - q1[i]) / ds
        c = s if s > 0.0 else 0.0                  # min(1.0, max(0.0, s)) as its comparisons
        c = c if c < 1.0 else 1.0
        if c > xs[-1]:
            return q0[-1], q1[-1], k0, k1
        if c < xs[0]:
            return q0[0], q1[0], k0, k1
        if c is s:
            # bisect_right(xs, s) - 1 from bisect_left's b (xs[0] <= s <= xs[-1], so b <= last)
            j = b if xs[b] == s else b - 1
        else:
            j = bisect_right(xs, c) - 1
        s = c
        if j == last or xs[j] == s:
            return q0[j], q1[j], k0, k1
        x0 = xs[j]
        dx = xs[j + 1] - x0
        return ((q0[j + 1] - q0[j]) / dx * (s - x0) + q0[j],
                (q1[j + 1] - q1[j]) / dx * (s - x0) + q1[j], k0, k1)


class Interp1:
    """``np.interp(x, xs, ys)`` for one scalar ``x`` on a fixed table, in plain floats (the
    same numbers: numpy's segment search and formula); ``xs`` strictly increasing."""

    __slots__ = ("_last", "_xs", "_ys", "xs", "ys")

    def __init__(self, xs: object, ys: object) -> None:
        self.xs, self.ys = xs, ys
        self._xs = [float(x) for x in xs]  # type: ignore[attr-defined]
        self._ys = [float(y) for y in ys]  # type: ignore[attr-defined]
        if len(self._xs) != len(self._ys) or not self._xs:
            raise ValueError("table sizes differ or are empty")
        if any(b <= a for a, b in pairwise(self._xs)):
            raise ValueError("table abscissae not strictly increasing")
        self._last = len(self._xs) - 1

    def __call__(self, x: float) -> float:
        xs, ys = self._xs, self._ys
        if x > xs[-1]:
            return ys[-1]
        if x < xs[0]:
            return ys[0]
        j = bisect_right(xs, x) - 1
        if j == self._last or xs[j] == x:
            return ys[j]
        return (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j]) * (x - xs[j]) + ys[j]
