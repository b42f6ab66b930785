"""MJCF for the planar pick scene, built from a robot description, an object and a scenario.

Owns the MuJoCo model text: table (support #1) and wall (support #2) as planes, the object as
a planar body (slide x, slide z, hinge), and the palm on its closed parallelogram five-bar
(two coaxial motor hinges at O, the loops closed by ``equality connect``: the palm motor's
crank has two arms 90 deg apart, each with a coupler, so the linkage has no dead point). The palm's arc is
a row of y-axis capsules whose envelope is the arc (ripple < 0.05 mm), its tail a box, so flat
faces meet flat faces with box-box contacts. The object's contacts with the supports are
explicit pairs; the palm's with the object, the table and the wall MuJoCo's own collision (the
same contacts as explicit pairs: see ``build_mjcf``); condim 3, elliptic cones. Settings that mattered in the prototype: 1 ms step, implicitfast, Newton,
elliptic cones, solimp dmin 0.5 (no chatter), a noslip pass (no creep); the solver's settings
and the arc's spacing are :class:`ScenePhysics`.

Scene plane x-z; every hinge turns about -y so positive angles are counter-clockwise seen with
x to the right and z up, as everywhere in tiltd. The scenario is plain data
(``tiltd/data/scenarios/*.toml``, see :mod:`tiltd_sim.plant`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltd.control.geometry import ObjectLike, SceneGeometry
from tiltd.model.kinematics import Kinematics, arc_point, tail_direction

CAPSULE_R_M = 0.008
CONTACT_SLOTS_FLAT = 50       # MuJoCo's mjMAXCONPAIR: the most contacts one geom pair makes


@dataclass(frozen=True, slots=True)
class ScenePhysics:
    """The solver and discretization settings of the scene (not of the robot or the object).

    ``arc_step_rad``: the spacing of the capsules that make the palm's arc (envelope ripple
    ``(r - capsule) (1 - cos(step / 2))``, 0.009 mm at 3 deg); ``noslip_iterations``: MuJoCo's
    noslip pass after the main solve (0 lets resting contacts creep); ``solver_tolerance``:
    the Newton solver's. The defaults are where a campaign's results stop changing against a
    finer reference (``bench/bench_physics.py``; figures in docs/results/pick.md)."""

    arc_step_rad: float = math.radians(3.0)
    noslip_iterations: int = 1
    solver_tolerance: float = 1e-6


@dataclass(frozen=True, slots=True)
class MotorMechanics:
    """Output-shaft mechanics of one motor, from its firmware profile."""

    rotor_inertia_kg_m2: float = 1.2e-4
    gear_ratio: float = 6.0
    viscous_nm_s_rad: float = 0.02
    coulomb_nm: float = 0.08

    @property
    def armature_kg_m2(self) -> float:
        """Reflected rotor inertia at the output shaft."""
        return self.rotor_inertia_kg_m2 * self.gear_ratio ** 2


def _quat_y(angle_rad: float) -> str:
    """Quaternion for a counter-clockwise rotation by ``angle_rad`` in the x-z plane."""
    return f"{math.cos(angle_rad / 2):.9f} 0 {-math.sin(angle_rad / 2):.9f} 0"


def _v(x: float, z: float, y: float = 0.0) -> str:
    return f"{x:.6f} {y:.6f} {z:.6f}"


def object_mesh_vertices(obj: ObjectLike) -> np.ndarray:
    """Vertices of the object's extruded trapezoid (body frame: origin at corner A)."""
    geom = SceneGeometry(obj)
    h = 0.5 * obj.depth_m
    return np.array([[p[0], s * h, p[1]] for s in (-1.0, 1.0) for p in geom.corners_body])


def build_mjcf(kin: Kinematics, obj: ObjectLike, *, support_angle_rad: float,
               object_x_m: float, mu_support: float, mu_palm: float, mass_kg: float,
               mech: tuple[MotorMechanics, MotorMechanics], timestep_s: float = 0.001,
               physics: ScenePhysics = ScenePhysics(), solimp_dmin: float = 0.5,
               solref_s: float = 0.005, solref_damping: float = 2.0,
               object_palm_pairs: bool = False, support_palm_pairs: bool = False) -> str:
    """The MJCF text of the scene (object standing untilted ``object_x_m`` from the origin).
    ``object_palm_pairs``: the object's contacts with the palm as explicit pairs too (the
    form the scene's own collision of the two stands in for: the same contacts);
    ``support_palm_pairs``: the palm's contacts with the table and the wall as explicit pairs
    (the same stand-in)."""
    rb = kin.robot
    palm = rb.palm
    a1_0, a2_0 = kin.crank_angles((0.0, 0.0))
    phi0 = a2_0 + rb.mount_rad
    l1, l2 = rb.crank_m, rb.parallel_m
    pin = np.array(rb.pin_m)
    # palm body in the crank frame: pin at (l1, 0); frame angle phi0 - a1_0
    rel = phi0 - a1_0
    c, s = math.cos(rel), math.sin(rel)
    palm_pos = np.array([l1, 0.0]) - np.array([c * pin[0] - s * pin[1], s * pin[0] + c * pin[1]])
    # two couplers, from two arms of the palm motor's crank 90 deg apart (a double
    # parallelogram, like a locomotive's side rods): one loop is always far from its dead point
    p_conn = pin + l2 * np.array([math.cos(-rb.mount_rad), math.sin(-rb.mount_rad)])
    p_conn2 = pin + l2 * np.array([math.cos(math.pi / 2 - rb.mount_rad),
                                   math.sin(math.pi / 2 - rb.mount_rad)])
    w = 0.5 * palm.width_m
    solimp = f"{solimp_dmin} 0.95 0.001 0.5 2"
    solref = f"{solref_s} {solref_damping}"   # stiff, over-damped: no chatter, ~0.1 mm sink
    # object against the palm's arc and tail: MuJoCo's own collision (contype / conaffinity:
    # object 2 -> palm 2, nothing else), so its midphase tests only the palm geoms whose boxes
    # reach the object (explicit pairs run the narrow phase on every arc capsule near it,
    # ~60 a step). The contacts, their parameters and their order are those of the explicit
    # pairs they replace: condim 3 both; friction the larger of the two geoms' (the object's
    # 0: the palm's mu_palm, 0.005, 0.0001); solref and solimp mixed half and half from equal
    # values; no margin or gap; the palm's contacts after every pair's, in geom order.
    fr_palm_geom = f"{mu_palm} 0.005 0.0001"
    palm_contact = (f'contype="0" conaffinity="2" condim="3" friction="{fr_palm_geom}" '
                    f'solref="{solref_s} {solref_damping}"')
    object_contact = (f'contype="2" conaffinity="0" condim="3" friction="0 0 0" '
                      f'solref="{solref_s} {solref_damping}"')
    # the palm against the table and the wall: MuJoCo's own collision too (table and wall 4 ->
    # palm 4), so the midphase skips the palm geoms far from them (explicit pairs ran the
    # narrow phase on all ~120 every step). Table and wall take priority over the palm, so
    # those contacts have the supports' parameters, as the pairs gave them: condim 3,
    # friction mu_support (both tangents), 0.005, 0.0001 (both rolls), the supports' solref
    # and solimp, no margin or gap
    fr_support_geom = f"{mu_support} 0.005 0.0001"
    support_contact = (f'contype="4" conaffinity="0" priority="1" condim="3" '
                       f'friction="{fr_support_geom}" solimp="{solimp}" '
                       f'solref="{solref_s} {solref_damping}"')
    if support_palm_pairs:
        support_contact = ""
    else:
        palm_contact = palm_contact.replace('conaffinity="2"', 'conaffinity="6"')
    if object_palm_pairs:
        palm_contact = object_contact = ""
        if not support_palm_pairs:
            palm_contact = 'contype="0" conaffinity="4"'
    geoms_palm: list[str] = []
    names_palm: list[str] = []
    a = palm.arc_from_rad
    i = 0
    rr = palm.arc_radius_m - CAPSULE_R_M
    while a <= palm.arc_to_rad + 1e-9:
        x, z = rr * math.cos(a), rr * math.sin(a)
        name = f"arc{i}"
        geoms_palm.append(f'<geom name="{name}" type="capsule" size="{CAPSULE_R_M}" '
                          f'fromto="{_v(x, z, -w)} {_v(x, z, w)}" mass="0" rgba=".2 .5 .8 1" '
                          f'{palm_contact}/>')
        names_palm.append(name)
        a += physics.arc_step_rad
        i += 1
    junction = arc_point(palm, palm.arc_to_rad)
    t = tail_direction(palm)
    n_out = np.array([math.cos(palm.arc_to_rad), math.sin(palm.arc_to_rad)])
    th = palm.thickness_m
    centre = junction + 0.5 * palm.tail_length_m * t - 0.5 * th * n_out
    tail_ang = math.atan2(t[1], t[0])
    geoms_palm.append(f'<geom name="tail" type="box" size="{0.5 * palm.tail_length_m:.6f} {w} '
                      f'{0.5 * th:.6f}" pos="{_v(*centre)}" quat="{_quat_y(tail_ang)}" mass="0" '
                      f'rgba=".2 .5 .8 1" {palm_contact}/>')
    names_palm.append("tail")
    geoms_palm.append(f'<geom name="palm_mass" type="sphere" size="0.01" pos="{_v(0, 0)}" '
                      f'mass="{palm.mass_kg}" contype="0" conaffinity="0" rgba="0 0 0 0"/>')
    verts = object_mesh_vertices(obj)
    vert_txt = " ".join(f"{v:.6f}" for v in verts.ravel())
    wall_n = np.array([math.sin(support_angle_rad), -math.cos(support_angle_rad)])
    pairs: list[str] = []
    fr_s = f"{mu_support} {mu_support} 0.005 0.0001 0.0001"
    for g in ("floor", "wall"):
        pairs.append(f'<pair geom1="object" geom2="{g}" condim="3" friction="{fr_s}" '
                     f'solimp="{solimp}" solref="{solref}"/>')
    for g in names_palm:
        if object_palm_pairs:
            pairs.append(f'<pair geom1="object" geom2="{g}" condim="3" '
                         f'friction="{mu_palm} {mu_palm} 0.005 0.0001 0.0001" '
                         f'solimp="{solimp}" solref="{solref}"/>')
        if support_palm_pairs:
            pairs.append(f'<pair geom1="floor" geom2="{g}" condim="3" friction="{fr_s}" '
                         f'solimp="{solimp}" solref="{solref}"/>')
            pairs.append(f'<pair geom1="wall" geom2="{g}" condim="3" friction="{fr_s}" '
                         f'solimp="{solimp}" solref="{solref}"/>')
    m1, m2 = mech
    mc, mp = rb.motor("crank"), rb.motor("palm")
    ax1 = "0 -1 0" if mc.direction > 0 else "0 1 0"
    ax2 = "0 -1 0" if mp.direction > 0 else "0 1 0"
    lm = rb.link_mass_kg
    o = rb.base_m
    # the object's contacts per support (A floor, B wall, C palm) for PalmPlant to read after
    # each step: their number (found_*, side by side), and their forces in contact order
    # (force_*), a slot for every contact the scene's pairs can make (one per capsule pair
    # with the mesh, up to mjMAXCONPAIR for a pair of flat faces)
    n_slots = len(names_palm) + CONTACT_SLOTS_FLAT
    return f"""<mujoco model="tiltd-pick">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep_s}" integrator="implicitfast" solver="Newton" cone="elliptic"
          tolerance="{physics.solver_tolerance}" noslip_iterations="{physics.noslip_iterations}"
          gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0" solimp="{solimp}"/>
  </default>
  <asset>
    <mesh name="object_mesh" vertex="{vert_txt}"/>
  </asset>
  <worldbody>
    <light pos="0.3 -1 1" dir="0 1 -1"/>
    <geom name="floor" type="plane" size="2 2 0.01" rgba=".8 .8 .8 1" {support_contact}/>
    <geom name="wall" type="plane" size="1 1 0.01" zaxis="{wall_n[0]:.9f} 0 {wall_n[1]:.9f}"
          rgba=".7 .7 .6 1" {support_contact}/>
    <body name="object" pos="{_v(object_x_m, 0.0)}">
      <joint name="obj_x" type="slide" axis="1 0 0"/>
      <joint name="obj_z" type="slide" axis="0 0 1"/>
      <joint name="obj_th" type="hinge" axis="0 -1 0"/>
      <geom name="object" type="mesh" mesh="object_mesh" mass="{mass_kg}" rgba=".9 .5 .2 1"
            {object_contact}/>
    </body>
    <body name="crank" pos="{_v(*o)}" quat="{_quat_y(a1_0)}">
      <joint name="m1" type="hinge" axis="{ax1}" armature="{m1.armature_kg_m2:.6g}"
             damping="{m1.viscous_nm_s_rad}" frictionloss="{m1.coulomb_nm}"/>
      <geom type="capsule" fromto="0 0 0 {l1:.6f} 0 0" size="0.006" mass="{lm}"/>
      <body name="palm" pos="{_v(*palm_pos)}" quat="{_quat_y(rel)}">
        <joint name="pin" type="hinge" axis="0 -1 0" pos="{_v(*pin)}"/>
        {chr(10).join('        ' + g for g in geoms_palm).strip()}
      </body>
    </body>
    <body name="pcrank" pos="{_v(*o)}" quat="{_quat_y(a2_0)}">
      <joint name="m2" type="hinge" axis="{ax2}" armature="{m2.armature_kg_m2:.6g}"
             damping="{m2.viscous_nm_s_rad}" frictionloss="{m2.coulomb_nm}"/>
      <geom type="capsule" fromto="0 0 0 {l2:.6f} 0 0" size="0.006" mass="{lm}"/>
      <geom type="capsule" fromto="0 0 0 0 0 {l2:.6f}" size="0.006" mass="{lm}"/>
      <body name="coupler" pos="{l2:.6f} 0 0" quat="{_quat_y(a1_0 - a2_0)}">
        <joint name="kjoint" type="hinge" axis="0 -1 0"/>
        <geom type="capsule" fromto="0 0 0 {l1:.6f} 0 0" size="0.005" mass="{lm}"/>
      </body>
      <body name="coupler2" pos="0 0 {l2:.6f}" quat="{_quat_y(a1_0 - a2_0)}">
        <joint name="kjoint2" type="hinge" axis="0 -1 0"/>
        <geom type="capsule" fromto="0 0 0 {l1:.6f} 0 0" size="0.005" mass="{lm}"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <connect name="loop" body1="palm" body2="coupler" anchor="{_v(*p_conn)}" solref="0.004 1"/>
    <connect name="loop2" body1="palm" body2="coupler2" anchor="{_v(*p_conn2)}" solref="0.004 1"/>
  </equality>
  <contact>
    {chr(10).join('    ' + p for p in pairs).strip()}
  </contact>
  <actuator>
    <motor name="tau1" joint="m1" gear="1"/>
    <motor name="tau2" joint="m2" gear="1"/>
  </actuator>
  <sensor>
    <contact name="found_a" geom1="object" geom2="floor" data="found" num="1"/>
    <contact name="found_b" geom1="object" geom2="wall" data="found" num="1"/>
    <contact name="found_c" geom1="object" body2="palm" data="found" num="1"/>
    <contact name="force_a" geom1="object" geom2="floor" data="force" num="{n_slots}"/>
    <contact name="force_b" geom1="object" geom2="wall" data="force" num="{n_slots}"/>
    <contact name="force_c" geom1="object" body2="palm" data="force" num="{n_slots}"/>
  </sensor>
</mujoco>
"""
