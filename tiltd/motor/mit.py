"""The MIT impedance law, written once, and the host's torque bound on a command.

``mit_torque`` is the law every MIT firmware runs, ``kp (p - q) + kd (v - dq) + t_ff``: the
host uses it for torque-only firmware and for its bound, the emulated firmware
(:mod:`tiltd_sim.firmware`) and the direct harness (:mod:`tiltd_sim.campaign`) apply it.

``bound_command`` is the last safety step before a command is encoded: from a motor state the
host trusts (position ``q``, velocity ``dq``) it returns a command whose law torque stays
within ``bound_nm``. Feed-forward is clamped to the bound; the velocity reference to the
plausible window (the profile's speed limit) and then to where damping plus feed-forward
stay within the bound; the position reference to where the whole law does. ``margin_nm`` is
taken off the budget first (the position uncertainty of a stale state).
Pure arithmetic: no allocation beyond the returned command, safe on the tick.
"""

from __future__ import annotations

import math

from tiltd.motor.codec.types import MotorCommand


def mit_torque(cmd: MotorCommand, q: float, dq: float) -> float:
    """The MIT impedance law: ``kp (p - q) + kd (v - dq) + t_ff`` (not clamped)."""
    return cmd.kp * (cmd.p_rad - q) + cmd.kd * (cmd.v_rad_s - dq) + cmd.t_ff_nm


def mit_torque_clamped(cmd: MotorCommand, q: float, dq: float, limit_nm: float) -> float:
    """The law clamped to ``±limit_nm`` (what a firmware applies)."""
    tau = mit_torque(cmd, q, dq)
    return min(limit_nm, max(-limit_nm, tau))


def is_finite_command(cmd: MotorCommand) -> bool:
    return (math.isfinite(cmd.p_rad) and math.isfinite(cmd.v_rad_s) and math.isfinite(cmd.kp)
            and math.isfinite(cmd.kd) and math.isfinite(cmd.t_ff_nm))


def bound_command(cmd: MotorCommand, q: float, dq: float, bound_nm: float, *,
                  kp_max: float, kd_max: float, v_max: float,
                  margin_nm: float = 0.0) -> MotorCommand:
    """``cmd`` changed as little as needed so that ``|mit_torque(result, q, dq)| <= bound_nm
    - margin_nm``, with gains in ``[0, kp_max]``, ``[0, kd_max]`` and ``|v| <= v_max``.

    In order: the gains into their ranges; ``t_ff`` into the budget; ``v`` into ``±v_max``,
    then towards ``dq`` until ``|kd (v - dq) + t_ff|`` is within the budget (the damping gain
    lowered only if ``dq`` itself is beyond ``v_max``); last ``p`` into the window where the
    whole law is within the budget. Returns ``cmd`` itself when nothing had to change.
    ``cmd``, ``q`` and ``dq`` must be finite.
    """
    # min/max written as comparisons (the same floats, signed zeros included: min(a, b) is b
    # only if b < a, max(a, b) only if b > a); a builtin call costs more than the test
    budget = bound_nm - margin_nm
    if not budget > 0.0:
        budget = 0.0
    p0, v0, kp0, kd0, t0 = cmd.p_rad, cmd.v_rad_s, cmd.kp, cmd.kd, cmd.t_ff_nm
    kp = kp0 if 0.0 <= kp0 <= kp_max else _clamp(kp0, 0.0, kp_max)
    kd = kd0 if 0.0 <= kd0 <= kd_max else _clamp(kd0, 0.0, kd_max)
    t_ff = t0 if -budget <= t0 <= budget else _clamp(t0, -budget, budget)
    if kp < 1e-9:           # a gain that small acts as none (and would overflow the window)
        kp = 0.0
    if kd < 1e-9:
        kd = 0.0
    v = v0 if -v_max <= v0 <= v_max else _clamp(v0, -v_max, v_max)
    c = kd * (v - dq) + t_ff
    if not -budget <= c <= budget:
        target = budget if c > 0 else -budget
        v = dq + (target - t_ff) / kd            # kd > 0 here: |t_ff| <= budget
        if not -v_max <= v <= v_max:             # dq beyond the window: lower the damping
            v = _clamp(v, -v_max, v_max)
            kd = (target - t_ff) / (v - dq) if v != dq else 0.0
        c = kd * (v - dq) + t_ff
    p = p0
    if kp > 0.0:
        lo, hi = q + (-budget - c) / kp, q + (budget - c) / kp
        if not lo <= p <= hi:
            p = _clamp(p, lo, hi)
    if p == p0 and v == v0 and kp == kp0 and kd == kd0 and t_ff == t0:
        return cmd
    return MotorCommand(p, v, kp, kd, t_ff)


def _clamp(x: float, lo: float, hi: float) -> float:
    """``min(hi, max(lo, x))``, the same float (signed zeros included)."""
    if not x > lo:
        x = lo
    return x if x < hi else hi
