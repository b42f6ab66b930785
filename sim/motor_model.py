"""Motor physics shared by the simulator's loads: reflected rotor inertia, viscous and Coulomb
friction at the output shaft, encoder quantization and the winding temperature.

Everything is at the output shaft, SI units. Pure functions of the profile's
:class:`~tiltd.motor.profiles.MotorMechanics` / :class:`~tiltd.motor.profiles.Thermal`.
"""

from __future__ import annotations

import math

from tiltd.motor.profiles import MotorMechanics, Thermal


def total_inertia_kg_m2(mech: MotorMechanics, load_inertia_kg_m2: float) -> float:
    """The inertia the torque sees at the output shaft: load + rotor * gear_ratio**2."""
    return load_inertia_kg_m2 + mech.reflected_inertia_kg_m2


def step_joint(q_rad: float, dq_rad_s: float, tau_nm: float, inertia_kg_m2: float,
               mech: MotorMechanics, dt_s: float) -> tuple[float, float]:
    """One semi-implicit Euler step of ``J ddq = tau - b dq - c sign(dq)``.

    Viscous friction is implicit (stable at any step); Coulomb friction is an impulse bounded
    by what stops the joint, so a joint at rest with |tau| below the Coulomb torque sticks
    instead of chattering. Returns the new (q_rad, dq_rad_s).
    """
    denom = inertia_kg_m2 + mech.viscous_nm_s_rad * dt_s
    dq_free = (inertia_kg_m2 * dq_rad_s + tau_nm * dt_s) / denom
    stop = mech.coulomb_nm * dt_s / denom
    if abs(dq_free) <= stop:
        dq_new = 0.0
    else:
        dq_new = dq_free - math.copysign(stop, dq_free)
    return q_rad + dq_new * dt_s, dq_new


def quantize_encoder(q_rad: float, mech: MotorMechanics) -> float:
    """The position an encoder with ``encoder_bits`` per rotor turn reports at the output."""
    step = mech.encoder_step_rad
    return math.floor(q_rad / step + 0.5) * step


def step_temperature(temp_c: float, tau_nm: float, mech: MotorMechanics, thermal: Thermal,
                     dt_s: float) -> float:
    """First-order winding temperature: copper loss (tau / Kt)^2 R through R_th, tau_th."""
    current_a = tau_nm / mech.torque_constant_nm_a
    target_c = thermal.ambient_c + current_a * current_a * thermal.winding_resistance_ohm \
        * thermal.thermal_resistance_c_w
    alpha = min(1.0, dt_s / thermal.time_constant_s)
    return temp_c + (target_c - temp_c) * alpha


def wrap_position(p_rad: float, lo: float, hi: float) -> float:
    """Wrap into [lo, hi) as a firmware with a bounded position field does."""
    span = hi - lo
    return (p_rad - lo) % span + lo
