"""The physics plant: MuJoCo palm, linkage and object, driven by torques at the motor shafts.

``PalmPlant`` implements the ``Load`` protocol the emulated firmware drives
(``step(tau_nm, dt_s)``, ``joint_state(motor_id)``, ``motor_ids``): torques go to the two motor
hinges; encoders read the hinges. Rotor inertia is joint armature, gear losses are damping and
frictionloss (from the firmware profile's mechanics). ``truth()`` gives ground truth (object
pose, theta, delta, contact forces, outcome) for tests and logs only. ``contact_toggles()``
is the scene health check: contact on/off changes per second per support (chatter shows as
dozens a second).

The scenario (object, support angle, overrides) comes from :mod:`tiltd.model.scenario`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np

from tiltd.control.geometry import ObjectLike, SceneGeometry
from tiltd.model.kinematics import Kinematics
from tiltd.model.robot import RobotDescription
from tiltd.model.scenario import Scenario, pick_scenario, resolve_object
from tiltd_sim.scene import MotorMechanics, ScenePhysics, build_mjcf


class PalmPlant:
    """MuJoCo palm + object; a ``Load`` for the emulated motors."""

    def __init__(self, robot: RobotDescription, scenario: Scenario,
                 obj: ObjectLike | None = None,
                 mechanics: Mapping[int, MotorMechanics] | None = None,
                 q0: tuple[float, float] = (0.0, 0.0),
                 physics: ScenePhysics = ScenePhysics()) -> None:
        self.robot = robot
        self.kin = Kinematics(robot)
        self.scenario = scenario
        self.obj = resolve_object(scenario, obj)
        self.geom = SceneGeometry(self.obj, scenario.support_angle_rad,
                                  wall_gap_m=scenario.placement_m)
        self.motor_ids = self.kin.ids
        mech = mechanics or {}
        m = (mech.get(self.kin.ids[0], MotorMechanics()), mech.get(self.kin.ids[1],
                                                                    MotorMechanics()))
        x0 = self.geom.pose(0.0).ax_m
        self.xml = build_mjcf(self.kin, self.obj, support_angle_rad=scenario.support_angle_rad,
                              object_x_m=x0, mu_support=self.obj.mu_support,
                              mu_palm=self.obj.mu_palm, mass_kg=self.obj.mass_kg, mech=m,
                              timestep_s=scenario.timestep_s, physics=physics)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        jid = lambda n: int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n))
        self._qadr = {self.kin.ids[0]: int(self.model.jnt_qposadr[jid("m1")]),
                      self.kin.ids[1]: int(self.model.jnt_qposadr[jid("m2")])}
        self._vadr = {self.kin.ids[0]: int(self.model.jnt_dofadr[jid("m1")]),
                      self.kin.ids[1]: int(self.model.jnt_dofadr[jid("m2")])}
        self._act = {self.kin.ids[0]: 0, self.kin.ids[1]: 1}
        self._obj_adr = [int(self.model.jnt_qposadr[jid(n)]) for n in ("obj_x", "obj_z", "obj_th")]
        gid = lambda n: int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, n))
        self._g_obj, self._g_floor, self._g_wall = gid("object"), gid("floor"), gid("wall")
        self._x0 = x0
        self._side_dir = tuple(self.geom.side_dir_body.tolist())   # D -> top, body frame
        # (geom1, geom2) -> the object's support code (0 A floor, 1 B wall, 2 C palm, 3 none)
        ng = self.model.ngeom
        self._support_lut = np.full((ng, ng), 3, dtype=np.intp)
        for other in range(ng):
            code = 0 if other == self._g_floor else 1 if other == self._g_wall else 2
            self._support_lut[self._g_obj, other] = self._support_lut[other, self._g_obj] = code
        # the object's contacts per support (A, B, C) as the scene's contact sensors give them
        # after each step: their numbers (three values side by side), and per support the
        # force of each contact in contact order in the contact frame, normal first (the
        # elliptic cone's efc_force[efc_address], as _object_forces reads it; 0 if excluded)
        self._sensordata = self.data.sensordata          # MjData's fixed buffer: a view kept
        sadr = lambda n: int(self.model.sensor_adr[int(mujoco.mj_name2id(
            self.model, mujoco.mjtObj.mjOBJ_SENSOR, n))])
        self._found_adr = sadr("found_a")
        if (sadr("found_b"), sadr("found_c")) != (self._found_adr + 1, self._found_adr + 2):
            raise ValueError("the scene's found_* contact sensors are not side by side")
        self._force_adr = tuple(sadr(f"force_{k}") for k in "abc")
        if self.model.opt.cone != mujoco.mjtCone.mjCONE_ELLIPTIC:
            raise ValueError("the palm plant reads contact forces for elliptic cones "
                             "(sim/scene.py's option)")
        self._palm_body = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "palm"))
        # views on MjData's fixed buffers (the constraint arrays move every step: not these),
        # and memoryviews on the same memory: indexing one gives (or stores) a plain float
        # without making a numpy scalar
        self._qpos, self._qvel, self._ctrl = self.data.qpos, self.data.qvel, self.data.ctrl
        self._qpos_f, self._qvel_f = memoryview(self._qpos), memoryview(self._qvel)
        self._ctrl_f: Any = memoryview(self._ctrl)     # (typeshed's stores take ints only)
        self._sensordata_f = memoryview(self._sensordata)
        self._xpos = self.data.xpos
        self._xpos_f = memoryview(self._xpos.reshape(-1))      # (nbody, 3) row after row
        self._m1, self._m2 = self.kin.ids
        self._q1, self._q2 = self._qadr[self._m1], self._qadr[self._m2]
        self._v1, self._v2 = self._vadr[self._m1], self._vadr[self._m2]
        self._act1, self._act2 = self._act[self._m1], self._act[self._m2]
        self.t_s = 0.0
        self._on = [False, False, False]        # per support A, B, C: in contact (> 0.05 N)
        self._toggles = [0, 0, 0]               # ... and its on/off changes so far
        self._steps = 0
        self._palm_loaded = False               # the last step's palm force sum > 0
        self._palm_loaded_at = -1               # ... valid while _steps equals this
        if q0 != (0.0, 0.0):
            self.set_motor_angles(q0)
        mujoco.mj_forward(self.model, self.data)

    # --- Load protocol -----------------------------------------------------------------------
    def step(self, tau_nm: Mapping[int, float], dt_s: float) -> None:
        """Apply output-shaft torques for ``dt_s`` (whole physics steps)."""
        ctrl, act = self._ctrl_f, self._act
        for mid, tau in tau_nm.items():
            ctrl[act[mid]] = float(tau)
        n = max(1, round(dt_s / self.dt))
        model, data, step, track = self.model, self.data, mujoco.mj_step, self._track_contacts
        for _ in range(n):
            step(model, data)
            self._steps += 1
            track()
        self.t_s += n * self.dt

    def step_torques(self, tau1: float, tau2: float) -> tuple[float, float, float, float]:
        """:meth:`step` for one physics step with torques ``tau1``, ``tau2`` (floats) of the
        motors in ``motor_ids`` order (the harness's tick: no mapping; the same step).
        Returns :meth:`joint_states` after the step."""
        ctrl = self._ctrl_f
        ctrl[self._act1] = tau1
        ctrl[self._act2] = tau2
        mujoco.mj_step(self.model, self.data)
        self._steps += 1
        self._track_contacts()
        self.t_s += self.dt                # step: n * dt with n = 1
        qp, qv = self._qpos_f, self._qvel_f
        return qp[self._q1], qv[self._v1], qp[self._q2], qv[self._v2]

    def joint_state(self, motor_id: int) -> tuple[float, float]:
        return self._qpos_f[self._qadr[motor_id]], self._qvel_f[self._vadr[motor_id]]

    def joint_states(self) -> tuple[float, float, float, float]:
        """(q, dq) of both motors in ``motor_ids`` order: (q1, dq1, q2, dq2)."""
        qp, qv = self._qpos_f, self._qvel_f
        return qp[self._q1], qv[self._v1], qp[self._q2], qv[self._v2]

    # --- set-up --------------------------------------------------------------------------------
    def set_motor_angles(self, q: tuple[float, float]) -> None:
        """Place the linkage at motor angles ``q`` (before a run; solves the loop joints)."""
        for mid, qi in zip(self.kin.ids, q):
            self.data.qpos[self._qadr[mid]] = qi
        # close the loop: passive joints follow from the parallelogram
        a1, a2 = self.kin.crank_angles(q)
        a1_0, a2_0 = self.kin.crank_angles((0.0, 0.0))
        jp = lambda n: int(self.model.jnt_qposadr[
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n)])
        self.data.qpos[jp("pin")] = (a2 - a2_0) - (a1 - a1_0)
        self.data.qpos[jp("kjoint")] = (a1 - a1_0) - (a2 - a2_0)
        self.data.qpos[jp("kjoint2")] = (a1 - a1_0) - (a2 - a2_0)
        mujoco.mj_forward(self.model, self.data)
        self._palm_loaded_at = -1

    # --- ground truth --------------------------------------------------------------------------
    def object_pose(self) -> tuple[float, float, float]:
        """(x of corner A, z of corner A, theta) of the object."""
        q, (ax, az, ath) = self._qpos_f, self._obj_adr
        return self._x0 + q[ax], q[az], q[ath]

    def palm_centre(self) -> np.ndarray:
        """The palm arc's centre (palm frame origin) in the scene, from the simulation."""
        x = self.data.xpos[self._palm_body]
        return np.array([float(x[0]), float(x[2])])

    def palm_pose(self) -> tuple[float, float, float]:
        """(x, z, phi) of the palm frame from the simulation (compare with FK)."""
        x = self.data.xpos[self._palm_body]
        r = self.data.xmat[self._palm_body].reshape(3, 3)
        return float(x[0]), float(x[2]), math.atan2(float(r[2, 0]), float(r[0, 0]))

    def _contacts(self) -> dict[str, tuple[float, np.ndarray | None]]:
        """Normal force and position of the object's contacts with floor (A), wall (B), palm (C).

        Per support: the sum of the normal forces and the position of the contact whose force
        first exceeds the sum so far (summed in contact order, as ``mj_contactForce`` in a loop
        would give them).
        """
        out: dict[str, tuple[float, np.ndarray | None]] = {"A": (0.0, None), "B": (0.0, None),
                                                           "C": (0.0, None)}
        found = self._object_forces()
        if found is None:
            return out
        key, fn = found
        pos = self.data.contact.pos
        names = ("A", "B", "C")
        for i, (k, f) in enumerate(zip(key.tolist(), fn.tolist())):
            if k == 3:
                continue
            prev, p = out[names[k]]
            if f > prev:
                p = np.array([pos[i, 0], pos[i, 2]])
            out[names[k]] = (prev + f, p)
        return out

    def _object_forces(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Per contact: the support it is (0 A floor, 1 B wall, 2 C palm, 3 not the object's)
        and its normal force magnitude; None without contacts. Vectorized over
        ``data.contact``: with the scene's elliptic cones the normal force is
        ``efc_force[efc_address]``, the first component ``mj_contactForce`` returns."""
        d = self.data
        if d.ncon == 0:
            return None
        con = d.contact
        key = self._support_lut[con.geom[:, 0], con.geom[:, 1]]
        adr = con.efc_address
        fn = np.abs(d.efc_force[adr])
        if adr.min() < 0:  # excluded contacts have no constraint rows: no force
            fn[adr < 0] = 0.0
        return key, fn

    def _track_contacts(self) -> None:
        """After a step, per support from the contact sensors: whether it is in contact (the
        sum of its normal forces in contact order above 0.05 N: ``_on``) and its on/off changes
        (``_toggles``); whether the palm's sum is above 0 (``_palm_loaded``)."""
        sd = self._sensordata_f
        a = self._found_adr
        was = self._on
        fadr = self._force_adr
        palm = False
        for i in (0, 1, 2):
            n = sd[a + i]
            if n:
                # the sum of |normal force| in contact order (0.0 + the first: the first);
                # partial sums of magnitudes only grow, so once one is past 0.05 the rest
                # cannot change either answer
                f0 = fadr[i]
                total = abs(sd[f0])
                if total <= 0.05 and n != 1.0:
                    for f in sd[f0 + 3:f0 + 3 * int(n):3]:
                        total += abs(f)
                        if total > 0.05:
                            break
                on = total > 0.05
                if i == 2:
                    palm = total > 0.0
            else:
                on = False
            if on is not was[i]:
                self._toggles[i] += 1
                was[i] = on
        self._palm_loaded, self._palm_loaded_at = palm, self._steps

    def contact_toggles(self) -> dict[str, float]:
        """Contact on/off changes per second of simulated time, per support (A, B, C)."""
        t = max(self._steps * self.dt, 1e-9)
        return {k: v / t for k, v in zip(("A", "B", "C"), self._toggles, strict=True)}

    def _force_sums(self) -> tuple[float, float, float]:
        """The sum of |normal force| of the object's contacts per support (A, B, C) in contact
        order, from the contact sensors: the sums of :meth:`_contacts`."""
        sd, a = self._sensordata_f, self._found_adr
        sums = [0.0, 0.0, 0.0]
        for i, f0 in enumerate(self._force_adr):
            total = 0.0
            for f in sd[f0:f0 + 3 * int(sd[a + i]):3]:
                total += abs(f)
            sums[i] = total
        return sums[0], sums[1], sums[2]

    def _delta(self, ax: float, az: float, c: float, s: float) -> float:
        """The true delta (where the side is tangent to the palm's arc, from the true palm
        pose) of the object with corner A at (``ax``, ``az``) and cos, sin of its theta:
        (palm centre - D) . t, D from the real pose (the side frame assumes A on the table
        touching the wall), t the side's direction (the products of
        ``SceneGeometry.side_frame_f``; the sum as numpy's two-element dot makes it)."""
        t0, t1 = self._side_dir
        tx, tz = c * t0 - s * t1, s * t0 + c * t1
        b = self.obj.bottom_m
        xp, i = self._xpos_f, 3 * self._palm_body
        px, pz = xp[i], xp[i + 2]
        v0, v1 = px - (ax + c * b), pz - (az + s * b)
        return v0 * tx + v1 * tz

    def tilt_truth(self) -> tuple[float, float]:
        """(``theta_rad``, ``delta_m``) of :meth:`truth` alone (the same numbers), for the
        harness's tick-by-tick end-of-tilt truth."""
        q, (ax_adr, az_adr, th_adr) = self._qpos_f, self._obj_adr
        th = q[th_adr]
        if self._palm_loaded_at == self._steps:
            on_palm = self._palm_loaded       # a sum of magnitudes: > 0 iff one of them is
        else:
            on_palm = self._force_sums()[2] > 0.0
        if not on_palm:
            return th, math.nan
        return th, self._delta(self._x0 + q[ax_adr], q[az_adr], math.cos(th), math.sin(th))

    def truth(self) -> dict[str, Any]:
        """Ground truth for tests and logs (never for the controller)."""
        ax, az, th = self.object_pose()
        fa, fb, fc = self._force_sums()
        c, s = math.cos(th), math.sin(th)
        delta = self._delta(ax, az, c, s) if fc > 0.0 else math.nan
        cx, cz = self.obj.com_m
        return {
            "t_s": self.t_s, "theta_rad": th, "delta_m": delta,
            "object_m": [ax, az], "object_com_m": [ax + c * cx - s * cz, az + s * cx + c * cz],
            "force_a_n": fa, "force_b_n": fb, "force_c_n": fc,
            "on_table": fa > 0.0, "on_wall": fb > 0.0, "on_palm": fc > 0.0,
            "q_rad": [self.joint_state(m)[0] for m in self.motor_ids],
        }


def plant_from_config(cfg: Any) -> PalmPlant:
    """The palm plant for a deployment config (``tiltd.config.DaemonConfig``): robot from
    ``robot.description``, scenario from ``sim.scenario``, rotor inertia and gear losses from
    each motor's firmware profile; the linkage starts at the pick's home pose."""
    from tiltd.control.controller import PickController
    from tiltd.model.robot import load_robot
    from tiltd.motor.profiles import load_profile

    robot = load_robot(cfg.robot.description)
    scenario = pick_scenario(cfg)
    mech: dict[int, MotorMechanics] = {}
    for m in cfg.motors:
        pm = load_profile(m.profile).mechanics
        mech[int(m.id)] = MotorMechanics(pm.rotor_inertia_kg_m2, pm.gear_ratio,
                                         pm.viscous_nm_s_rad, pm.coulomb_nm)
    obj = resolve_object(scenario)
    home = PickController(robot, obj, scenario.support_angle_rad).home_q()
    return PalmPlant(robot, scenario, obj, mech, q0=(float(home[0]), float(home[1])))

