"""The MuJoCo plant: the Load protocol, FK agreement with the closed linkage, scene health."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltd.errors import ConfigError
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario
from tiltd.motor.codec.types import MotorCommand
from tiltd_sim.campaign import default_firmware, mit_torque
from tiltd_sim.plant import PalmPlant

LIMIT_NM = default_firmware().torque_limit_nm   # what the firmware applies at most

ROBOT = load_robot("coaxial-press")  # the first design; the default (scoop) is in test_scoop.py


def _hold(plant: PalmPlant, q_ref: dict[int, float], seconds: float,
          t_ff: dict[int, float] | None = None) -> None:
    for _ in range(int(seconds * 1000)):
        tau = {}
        for mid in plant.motor_ids:
            q, dq = plant.joint_state(mid)
            cmd = MotorCommand(q_ref[mid], 0.0, 100.0, 2.4, (t_ff or {}).get(mid, 0.0))
            tau[mid] = mit_torque(cmd, q, dq, LIMIT_NM)
        plant.step(tau, 0.001)


def test_load_protocol_and_fk_agree_with_the_closed_linkage() -> None:
    plant = PalmPlant(ROBOT, load_scenario("yoga-90"), q0=(0.05, 0.3))
    assert set(plant.motor_ids) == {1, 2}
    q = {m: plant.joint_state(m)[0] for m in plant.motor_ids}
    _hold(plant, q, 0.5)
    qn = tuple(plant.joint_state(m)[0] for m in plant.kin.ids)
    fk = plant.kin.fk(qn)
    x, z, phi = plant.palm_pose()
    assert math.hypot(x - fk.x_m, z - fk.z_m) < 1e-3      # loop closure holds (stiff equality)
    assert abs(math.remainder(phi - fk.phi_rad, 2 * math.pi)) < 0.01


def test_torque_moves_the_joint_in_its_direction() -> None:
    plant = PalmPlant(ROBOT, load_scenario("yoga-90"), q0=(0.05, 0.4))
    q0 = plant.joint_state(1)[0]
    for _ in range(50):
        plant.step({1: 1.5, 2: 0.0}, 0.001)
    assert plant.joint_state(1)[0] > q0
    assert plant.joint_state(1)[1] > 0.0


def test_scene_does_not_chatter_while_pressing() -> None:
    """Palm pressing the object into the wall for 1.5 s: contacts stay on (no 0<->F flicker)."""
    plant = PalmPlant(ROBOT, load_scenario("yoga-90"))
    q = {m: plant.joint_state(m)[0] for m in plant.motor_ids}
    _hold(plant, q, 1.5, t_ff={2: 0.8})
    tr = plant.truth()
    assert tr["on_table"] and tr["on_wall"] and tr["on_palm"]
    toggles = plant.contact_toggles()
    assert all(v < 3.0 for v in toggles.values()), toggles
    assert abs(tr["theta_rad"]) < 0.01                   # pressing alone does not tilt it


def test_object_rests_without_creep() -> None:
    plant = PalmPlant(ROBOT, load_scenario("yoga-90"), q0=(0.05, 0.4))
    q = {m: plant.joint_state(m)[0] for m in plant.motor_ids}
    _hold(plant, q, 0.3)
    a = plant.object_pose()
    _hold(plant, q, 1.0)
    b = plant.object_pose()
    assert np.hypot(b[0] - a[0], b[1] - a[1]) < 2e-4


def test_scenario_errors_name_the_key(tmp_path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nobject = "yoga-block"\nsupport_angle_deg = 5\n')
    with pytest.raises(ConfigError, match="support_angle_deg"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match="no packaged scenario"):
        load_scenario("nope")
