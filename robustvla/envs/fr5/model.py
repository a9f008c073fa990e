r"""MJCF of the Fairino FR5 and its table scene, generated from the published DH table.

The arm is a chain of bodies whose frames are the standard-DH frames of
:mod:`~robustvla.envs.fr5.kinematics`: body ``link{i+1}`` sits in ``link{i}`` at
``pos = (a_i, 0, d_i)``, ``quat = Rx(alpha_i)`` and turns about its own z axis (hinge
``j{i+1}``), so MuJoCo's ``flange`` site equals the DH flange pose
``T_1 ... T_6``. Geometry is primitives only: a capsule along each link's DH segment and a
cylinder housing on each joint axis (no vendor mesh or URDF is used).

Numbers and choices (published values in :mod:`~robustvla.envs.fr5.kinematics`; the rest are
this package's, marked *assumed*):

============================= =====================================================================
masses                        the published link masses; each link's inertia is a solid cylinder
                              along its DH segment (radius 6/5/4/4/4/4 cm), centre of mass at the
                              segment's middle (*assumed*)
joint limits                  the published ranges, as ``range`` of each hinge (``limited``) and as
                              the ``ctrlrange`` of its position servo
joint speeds                  3.15 rad/s (J1-J3), 3.2 rad/s (J4-J6): the controller bounds each
                              control step's joint move to speed x 0.05 s
gear                          a 101:1 harmonic drive per joint (*assumed*); the servo acts at the
                              joint (actuator ``gear`` 1), the drive enters as armature
armature                      rotor inertia x 101^2: 0.5 kg m^2 (J1-J3, rotor 4.9e-5 kg m^2), 0.1
                              kg m^2 (J4-J6, rotor 9.8e-6 kg m^2) (*assumed*)
damping                       viscous drive friction 2.0 N m s/rad (J1-J3), 0.5 (J4-J6) (*assumed*)
servos                        joint position servos, kp 3000 / 600 N m/rad, kv 120 / 20 N m s/rad,
                              torque limits 150 / 28 N m (J1-J3 / J4-J6) (*assumed*); the arm's
                              gravity is compensated (``gravcomp``), as the FR5's controller does
gripper                       a parallel two-finger gripper standing in for the Hitbot Z-EFG-C50:
                              **50 mm stroke (assumed from the model name; not published)**, two
                              coupled fingers (25 mm each), one position servo (kp 2000 N/m, 20 N
                              grip force limit, 0.05 m/s per finger: *assumed*), 0.6 kg body 7.5 cm
                              long, 4.5 cm fingers (*assumed*)
physics                       timestep 2 ms, ``implicitfast``, elliptic friction cones
============================= =====================================================================

Collision: the arm's links touch the objects only, the hand (gripper body and fingers) the
objects and the table (classes in :mod:`~robustvla.envs.fr5.objects`).

Cameras (the paper's sensors):

- ``zed2`` (``pixels/image``): a ZED2 on a tripod across the table, at (1.0, 0.28, 0.52) m
  looking at (0.42, 0, 0.04) m (the robot base is the origin, the table top z = 0), vertical
  field of view 70 deg (the ZED2's 110 x 70 deg, cropped square);
- ``wrist`` (``pixels/image2``): a RealSense D435i on the gripper, 5.5 cm off the tool axis
  (across the fingers' travel), 2 cm past the flange, tilted 25 deg towards the tool axis,
  vertical field of view 42 deg (the D435i colour sensor's 69 x 42 deg, cropped square).

Example:
    >>> import mujoco
    >>> m = mujoco.MjModel.from_xml_string(scene_xml(task=0))
    >>> m.nu, round(float(m.body("link2").mass[0]), 2)
    (7, 10.08)
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from robustvla.envs.fr5.kinematics import DH_A, DH_ALPHA, DH_D, JOINT_LIMITS, LINK_MASS, N_JOINTS
from robustvla.envs.fr5.objects import ARM_COLLISION, CLUTTER, HAND_COLLISION, TABLE_COLLISION, object_xml
from robustvla.envs.fr5.tasks import TASKS, FR5Task

TIMESTEP = 0.002
LINK_RADIUS = (0.06, 0.05, 0.04, 0.04, 0.04, 0.04)  # m, capsule per link (inertia and geometry)
GEAR_RATIO = 101  # assumed harmonic-drive reduction
ROTOR_INERTIA = (4.9e-5,) * 3 + (9.8e-6,) * 3  # kg m^2, assumed
ARMATURE = tuple(round(r * GEAR_RATIO ** 2, 2) for r in ROTOR_INERTIA)  # 0.5 and 0.1 kg m^2
DAMPING = (2.0, 2.0, 2.0, 0.5, 0.5, 0.5)  # N m s/rad, assumed
KP = (3000.0,) * 3 + (600.0,) * 3
KV = (120.0,) * 3 + (20.0,) * 3
TORQUE_LIMIT = (150.0,) * 3 + (28.0,) * 3

GRIPPER_STROKE = 0.05  # m, assumed (Z-EFG-C50: "50")
FINGER_TRAVEL = GRIPPER_STROKE / 2
GRIPPER_MASS = 0.6  # kg, assumed
HAND_LENGTH = 0.075  # m, flange to finger base
FINGER_LENGTH = 0.045  # m
FINGER_HALF = (0.008, 0.005, FINGER_LENGTH / 2)  # finger box half sizes (x: width, y: thickness, z: length)
TCP_OFFSET = HAND_LENGTH + FINGER_LENGTH - 0.015  # grip site: 1.5 cm above the fingertips
GRIPPER_KP = 2000.0
GRIP_FORCE = 20.0  # N
GRIPPER_SPEED = 0.05  # m/s per finger

TABLE_TOP = 0.0
TABLE_CENTRE = (0.40, 0.0)
TABLE_HALF = (0.70, 0.65)
FLOOR_Z = -0.75
BASE_YAW = math.pi  # the DH base's -x axis (where the arm points at q = 0) faces the table (+x)

ZED2_POS, ZED2_TARGET, ZED2_FOVY = (1.0, 0.28, 0.52), (0.42, 0.0, 0.04), 70.0
WRIST_POS, WRIST_TILT_DEG, WRIST_FOVY = (0.055, 0.0, 0.02), 25.0, 42.0
NEON_PARK = (0.0, 0.0, -5.0)  # where the neon bubble waits (under the floor) while off
CLUTTER_PARK_X = 4.0  # m: unused clutter waits on the floor here (behind the external camera)


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(v))


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _cylinder_inertia(mass: float, radius: float, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and full inertia (Ixx Iyy Izz Ixy Ixz Iyz) of a solid cylinder along ``seg``."""
    length = float(np.linalg.norm(seg))
    u = seg / length
    perp = mass * (3 * radius ** 2 + length ** 2) / 12.0
    axial = mass * radius ** 2 / 2.0
    inertia = perp * (np.eye(3) - np.outer(u, u)) + axial * np.outer(u, u)
    return seg / 2.0, np.array([inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]])


def _arm_class(group) -> str:
    return f'contype="{group[0]}" conaffinity="{group[1]}"'


def _gripper_xml() -> str:
    """The hand at the flange (flange frame: z along the tool), two coupled fingers, the wrist camera."""
    hand = _arm_class(HAND_COLLISION)
    fx, fy, fz = FINGER_HALF
    tilt = math.radians(WRIST_TILT_DEG)
    look = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])  # towards the tool axis
    x_cam = np.array([0.0, 1.0, 0.0])
    y_cam = np.cross(-look, x_cam)
    fingers = []
    for side, sign in (("left", 1), ("right", -1)):
        fingers.append(
            f'<body name="finger_{side}" pos="0 0 {HAND_LENGTH}">'
            f'<joint name="finger_{side}" type="slide" axis="0 {sign} 0" range="0 {FINGER_TRAVEL}" limited="true" '
            f'damping="5" armature="0.01"/>'
            f'<inertial pos="0 {sign * fy} {fz}" mass="0.02" diaginertia="1e-5 1e-5 1e-5"/>'
            f'<geom name="finger_{side}_pad" type="box" size="{_f((fx, fy, fz))}" pos="0 {sign * fy} {fz}" {hand} '
            f'friction="1.5 0.02 0.0001" condim="4" rgba="0.15 0.15 0.17 1"/></body>')
    return (
        f'<body name="hand" pos="0 0 0" gravcomp="1">'
        f'<inertial pos="0 0 {HAND_LENGTH / 2}" mass="{GRIPPER_MASS}" diaginertia="4e-4 4e-4 3e-4"/>'
        f'<geom name="hand_body" type="box" size="0.023 0.043 {HAND_LENGTH / 2}" pos="0 0 {HAND_LENGTH / 2}" {hand} rgba="0.2 0.2 0.22 1"/>'
        f'<site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.004" rgba="1 0 0 0"/>'
        f'<camera name="wrist" pos="{_f(WRIST_POS)}" xyaxes="{_f(x_cam)} {_f(y_cam)}" fovy="{WRIST_FOVY}"/>'
        f'<geom name="wrist_camera_box" type="box" size="0.0125 0.045 0.0125" pos="{_f(WRIST_POS)}" contype="0" conaffinity="0" rgba="0.25 0.25 0.28 1"/>'
        + "".join(fingers) + "</body>"
    )


def robot_xml() -> str:
    """The FR5 (base, six links from the DH table, the gripper) as one MJCF body tree."""
    arm = _arm_class(ARM_COLLISION)
    base_quat = _quat_wxyz(Rotation.from_euler("z", BASE_YAW).as_matrix())
    parts = [f'<body name="base" pos="0 0 {TABLE_TOP}" quat="{_f(base_quat)}">'
             f'<geom name="base_geom" type="cylinder" size="0.075 0.045" pos="0 0 0.045" contype="0" conaffinity="0" rgba="0.85 0.85 0.85 1"/>']
    for i in range(N_JOINTS):
        if i == 0:
            pos, quat = np.zeros(3), np.array([1.0, 0, 0, 0])
        else:
            pos = np.array([DH_A[i - 1], 0.0, DH_D[i - 1]])
            quat = _quat_wxyz(Rotation.from_euler("x", DH_ALPHA[i - 1]).as_matrix())
        seg = np.array([DH_A[i], 0.0, DH_D[i]])
        com, inertia = _cylinder_inertia(LINK_MASS[i], LINK_RADIUS[i], seg)
        lo, hi = JOINT_LIMITS[i]
        r = LINK_RADIUS[i]
        colour = "0.92 0.92 0.92 1" if i % 2 == 0 else "0.80 0.82 0.85 1"
        parts.append(
            f'<body name="link{i + 1}" pos="{_f(pos)}" quat="{_f(quat)}" gravcomp="1">'
            f'<joint name="j{i + 1}" type="hinge" axis="0 0 1" range="{lo:.12g} {hi:.12g}" limited="true" '
            f'damping="{DAMPING[i]}" armature="{ARMATURE[i]}"/>'
            f'<inertial pos="{_f(com)}" mass="{LINK_MASS[i]}" fullinertia="{_f(inertia)}"/>'
            f'<geom name="link{i + 1}_housing" type="cylinder" size="{r + 0.004} {0.9 * r}" {arm} rgba="0.3 0.3 0.32 1"/>'
            f'<geom name="link{i + 1}_segment" type="capsule" fromto="0 0 0 {_f(seg)}" size="{0.85 * r}" {arm} rgba="{colour}"/>')
    parts.append('<site name="flange" pos="' + _f((DH_A[5], 0.0, DH_D[5])) + '" quat="'
                 + _f(_quat_wxyz(Rotation.from_euler("x", DH_ALPHA[5]).as_matrix())) + '" size="0.005"/>')
    # the gripper hangs at the flange (the flange's own frame)
    parts.append(f'<body name="tool" pos="{_f((DH_A[5], 0.0, DH_D[5]))}">' + _gripper_xml() + "</body>")
    parts.append("</body>" * (N_JOINTS + 1))
    return "".join(parts)


def actuators_xml() -> str:
    acts = []
    for i in range(N_JOINTS):
        lo, hi = JOINT_LIMITS[i]
        acts.append(f'<position name="a{i + 1}" joint="j{i + 1}" kp="{KP[i]}" kv="{KV[i]}" gear="1" '
                    f'ctrlrange="{lo:.12g} {hi:.12g}" forcerange="{-TORQUE_LIMIT[i]} {TORQUE_LIMIT[i]}"/>')
    acts.append(f'<position name="gripper" joint="finger_left" kp="{GRIPPER_KP}" kv="20" ctrlrange="0 {FINGER_TRAVEL}" '
                f'forcerange="{-GRIP_FORCE} {GRIP_FORCE}"/>')
    return "<actuator>" + "".join(acts) + "</actuator>"


def _look_at(pos, target) -> str:
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(-f, x)
    return f"{_f(x)} {_f(y)}"


def scene_xml(task: int | FR5Task = 0) -> str:
    """The whole scene of one task: table, FR5, the task's objects, the clutter pool, lights,
    the external camera and the (dark) neon light."""
    spec = TASKS[task] if isinstance(task, int) else task
    tx, ty = TABLE_CENTRE
    hx, hy = TABLE_HALF
    objects = "".join(object_xml(inst, shape, rgba, pos=(0.3 + 0.2 * k, 0.3, TABLE_TOP))
                      for k, (inst, shape, rgba) in enumerate(spec.objects))
    clutter = "".join(object_xml(f"clutter_{name}", name, (0.6, 0.6, 0.6, 1.0), pos=(CLUTTER_PARK_X + 0.3 * k, 0.0, FLOOR_Z))
                      for k, name in enumerate(CLUTTER))
    table = _arm_class(TABLE_COLLISION)
    legs = "".join(f'<geom type="box" size="0.03 0.03 {(TABLE_TOP - 0.04 - FLOOR_Z) / 2}" '
                   f'pos="{tx + sx * (hx - 0.05)} {ty + sy * (hy - 0.05)} {(TABLE_TOP - 0.04 + FLOOR_Z) / 2}" '
                   f'contype="0" conaffinity="0" rgba="0.35 0.25 0.18 1"/>' for sx in (-1, 1) for sy in (-1, 1))
    return f"""<mujoco model="fr5_{spec.name}">
  <compiler angle="radian" autolimits="true" inertiafromgeom="auto"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="5"><flag multiccd="enable"/></option>
  <size memory="8M"/>
  <visual><headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <quality shadowsize="1024"/><global offwidth="1024" offheight="1024"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.55 0.57" rgb2="0.48 0.48 0.5" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="neon_glow" emission="1"/>
    <material name="table" rgba="0.62 0.50 0.38 1" specular="0.1" reflectance="0.02"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.6 0.3 2.0" dir="-0.1 -0.1 -1" diffuse="0.65 0.65 0.65" specular="0.2 0.2 0.2" castshadow="true" cutoff="60"/>
    <light name="neon" pos="{_f(NEON_PARK)}" dir="0 0 -1" diffuse="0 0 0" specular="0 0 0" ambient="0 0 0" castshadow="false" cutoff="90" attenuation="1 0 0"/>
    <geom name="floor" type="plane" size="6 6 0.1" pos="0 0 {FLOOR_Z}" material="floor" {table}/>
    <geom name="table_top" type="box" size="{hx} {hy} 0.02" pos="{tx} {ty} {TABLE_TOP - 0.02}" material="table" {table}/>
    {legs}
    <geom name="neon_bubble" type="sphere" size="0.03" pos="{_f(NEON_PARK)}" contype="0" conaffinity="0" rgba="1 0 1 0" material="neon_glow"/>
    <camera name="zed2" pos="{_f(ZED2_POS)}" xyaxes="{_look_at(ZED2_POS, ZED2_TARGET)}" fovy="{ZED2_FOVY}"/>
    {robot_xml()}
    {objects}
    {clutter}
  </worldbody>
  <equality><joint joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0" solref="0.005 1"/></equality>
  <contact><exclude body1="hand" body2="finger_left"/><exclude body1="hand" body2="finger_right"/></contact>
  {actuators_xml()}
</mujoco>"""


__all__ = ["ARMATURE", "DAMPING", "FINGER_TRAVEL", "GEAR_RATIO", "GRIPPER_STROKE", "GRIPPER_SPEED", "KP", "KV",
           "TABLE_TOP", "TCP_OFFSET", "TIMESTEP", "TORQUE_LIMIT", "robot_xml", "scene_xml"]
