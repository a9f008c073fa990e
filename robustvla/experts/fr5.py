"""A privileged, closed-loop scripted expert for the FR5 tasks (:mod:`robustvla.envs.fr5`).

The expert reads the true state (object poses, the grip site, finger contacts; never images)
and drives the env's 7-d delta action (1.0 = 5 cm / 0.5 rad, world frame; gripper -1 open,
+1 close) through the phases

``approach -> descend -> close -> lift -> carry -> lower -> release -> retreat``

re-deriving its waypoint from the state on every :meth:`FR5Expert.act`: the grasp point follows
the object until it is held, the carry moves the *held object* (not the hand) over its goal, a
lost grasp sends it back to ``approach``, and a placement that does not satisfy the task is
retried (at most ``max_attempts`` times). That is what makes it usable with DART-style noise.

Grasps: the bread proxy across its short side at its centre (35 mm in the 50 mm stroke); a
bowl or a cup at its rim (both wider than the stroke), one finger inside and one outside the
wall, on the side facing the robot base. Goals: the plate's centre for "on"; for "next to",
the point 3 cm beyond the plate's rim (cup wall to rim) in the direction of the cup's start,
turned towards the table's middle where that point leaves the placement area.

Example:
    >>> import robustvla.envs as envs
    >>> env = envs.make("fr5", task=0, render_every=10**6, cameras=("image",))
    >>> _ = env.reset(seed=0)
    >>> expert = make_expert(env); expert.reset()
    >>> for _ in range(env.max_episode_steps):
    ...     _, _, success, _, _ = env.step(expert.act())
    ...     if success:
    ...         break
    >>> success
    True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from robustvla.envs.fr5 import model as M
from robustvla.envs.fr5.env import POS_SCALE, ROT_SCALE, FR5Env
from robustvla.envs.fr5.objects import OBJECTS

GRIP_OPEN, GRIP_CLOSE = -1.0, 1.0
PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat")
FINGER_BELOW_SITE = M.TCP_OFFSET - M.HAND_LENGTH - M.FINGER_LENGTH  # negative: the tips are below the site
GOAL_AREA_X, GOAL_AREA_Y = (0.30, 0.62), (-0.26, 0.26)  # m: where a "next to" goal may lie


@dataclass(frozen=True)
class FR5ExpertConfig:
    """Gains, tolerances and step limits of the FR5 expert's phases (m, rad, env steps; speeds
    in action units, 1.0 = 5 cm per step)."""

    max_attempts: int = 3
    kp_pos: float = 0.6  # position gain: the share of the position error commanded per step
    kp_rot: float = 1.0  # rotation gain
    hover: float = 0.06  # m: the grip site above the object's top before descending
    travel_speed: float = 0.5
    slow_speed: float = 0.25
    xy_tolerance: float = 0.008  # m: over the grasp point / goal
    z_tolerance: float = 0.006  # m: at a height
    yaw_tolerance: float = 0.08  # rad
    rim_depth: float = 0.015  # m: the grip site below a vessel's rim
    descend_max_steps: int = 40
    close_min_steps: int = 3  # steps of closing before a grip (both fingers touching) counts
    close_max_steps: int = 16  # steps of closing before a missing grip counts as a failed grasp
    lost_steps: int = 3  # steps without both fingers on the object that count as a lost grasp
    carry_clearance: float = 0.06  # m: the held object's base above the goal's support while carrying
    release_height: float = 0.006  # m: the held object's base above its support when let go
    release_steps: int = 10
    retreat_height: float = 0.08  # m above the release height
    retreat_steps: int = 20
    next_to_margin: float = 0.03  # m: cup wall to plate rim at the "next to" goal

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if not value > 0:
                raise ValueError(f"FR5ExpertConfig.{name} must be > 0, got {value}")


def _wrap(phi: float) -> float:
    return (phi + math.pi) % (2 * math.pi) - math.pi


def down_rotation(yaw: float) -> np.ndarray:
    """The grip site's rotation pointing down with the fingers closing along world ``yaw``."""
    y = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(y, z), y, z])


@dataclass
class FR5Expert:
    """Closed-loop scripted expert for one :class:`~robustvla.envs.fr5.FR5Env`; see the module."""

    env: FR5Env
    config: FR5ExpertConfig = field(default_factory=FR5ExpertConfig)
    phase: str = field(default="approach", init=False)
    done: bool = field(default=False, init=False)

    def __post_init__(self):
        self.env = getattr(self.env, "unwrapped", self.env)
        if not isinstance(self.env, FR5Env):
            raise TypeError(f"the FR5 expert needs an FR5Env, got {type(self.env).__name__}")
        spec = self.env.spec_task
        self.moved, self.target, self.relation = spec.moved, spec.target, spec.relation
        self.shape = OBJECTS[dict((n, s) for n, s, _ in spec.objects)[self.moved]]
        self._steps = {p: getattr(self, f"_{p}") for p in PHASES}
        self.reset()

    def reset(self) -> None:
        """Plan from the current state (call right after ``env.reset``)."""
        self.attempts = 0
        self.done = False
        self.goal_xy: np.ndarray | None = None
        self._start()

    def _start(self) -> None:
        self.phase, self.phase_t, self.lost = "approach", 0, 0
        self.yaw: float | None = None
        self.hold_z: float | None = None

    def _enter(self, phase: str) -> None:
        self.phase, self.phase_t = phase, 0

    # ------------------------------------------------------------------ reads
    def _eef(self):
        return self.env.eef_pose()

    def _obj(self):
        return self.env.body_pose(self.moved)

    def _both_fingers(self) -> bool:
        env = self.env
        d, m = env.data, env.model
        b = env._body[self.moved]
        touched = set()
        for i in range(d.ncon):
            g1, g2 = int(d.contact.geom1[i]), int(d.contact.geom2[i])
            for f, o in ((g1, g2), (g2, g1)):
                if f in env._finger_geoms and m.geom_bodyid[o] == b:
                    touched.add(f)
        return len(touched) == 2

    def _grasp(self) -> tuple[np.ndarray, float, float]:
        """Grasp point (xy), closing direction (world yaw) and grip-site height, from the object now."""
        pos, R = self._obj()
        if self.shape.kind == "vessel":
            phi = math.atan2(-pos[1], -pos[0])  # the side facing the robot base
            r = self.shape.radius - self.shape.wall / 2
            xy = pos[:2] + r * np.array([math.cos(phi), math.sin(phi)])
            return xy, phi, pos[2] + self.shape.height - self.config.rim_depth
        short = R[:, 1]  # the bread's short side: body y
        z = pos[2] + max(self.shape.height / 2, -FINGER_BELOW_SITE + 0.006)
        return pos[:2].copy(), math.atan2(short[1], short[0]), z

    def _choose_yaw(self, direction: float) -> float:
        """``direction`` or its half turn (the gripper is symmetric), whichever is nearer the hand's yaw."""
        _, R = self._eef()
        cur = math.atan2(R[1, 1], R[0, 1])
        a, b = _wrap(direction), _wrap(direction + math.pi)
        return a if abs(_wrap(a - cur)) <= abs(_wrap(b - cur)) else b

    def _support_top(self) -> float:
        if self.relation == "on":
            return float(self.env.body_pose(self.target)[0][2] + OBJECTS["plate"].height)
        return M.TABLE_TOP

    def _goal(self) -> np.ndarray:
        """Where the held object's centre goes (xy), fixed for an attempt once chosen."""
        if self.goal_xy is not None:
            return self.goal_xy
        plate = self.env.body_pose(self.target)[0][:2]
        if self.relation == "on":
            return plate
        dist = OBJECTS["plate"].radius + OBJECTS["cup"].radius + self.config.next_to_margin
        start = self._obj()[0][:2]
        base = math.atan2(*(start - plate)[::-1])
        middle = math.atan2(*(np.array([np.mean(GOAL_AREA_X), 0.0]) - plate)[::-1])
        best = None
        for k in range(0, 19):  # turn from the start's direction towards the middle, 10 deg a step
            a = base + _wrap(middle - base) * k / 18
            p = plate + dist * np.array([math.cos(a), math.sin(a)])
            if GOAL_AREA_X[0] <= p[0] <= GOAL_AREA_X[1] and GOAL_AREA_Y[0] <= p[1] <= GOAL_AREA_Y[1]:
                best = p
                break
        self.goal_xy = best if best is not None else plate + dist * np.array([math.cos(middle), math.sin(middle)])
        return self.goal_xy

    # ------------------------------------------------------------------ servo
    def _servo(self, pos_goal: np.ndarray, yaw: float, grip: float, speed: float) -> np.ndarray:
        c = self.config
        pos, R = self._eef()
        dp = c.kp_pos * (np.asarray(pos_goal) - pos) / POS_SCALE
        n = np.linalg.norm(dp)
        if n > speed:
            dp *= speed / n
        dr = c.kp_rot * Rotation.from_matrix(down_rotation(yaw) @ R.T).as_rotvec() / ROT_SCALE
        dr = np.clip(dr, -1.0, 1.0)
        return np.clip(np.concatenate([dp, dr, [grip]]), -1.0, 1.0)

    def _yaw_error(self, yaw: float) -> float:
        _, R = self._eef()
        return float(np.linalg.norm(Rotation.from_matrix(down_rotation(yaw) @ R.T).as_rotvec()))

    # ------------------------------------------------------------------ phases
    def _approach(self) -> np.ndarray:
        c = self.config
        xy, direction, _ = self._grasp()
        self.yaw = self._choose_yaw(direction) if self.yaw is None else self.yaw
        pos, _ = self._eef()
        hover = self._obj()[0][2] + self.shape.height + c.hover
        far = np.linalg.norm(pos[:2] - xy) > 0.03
        if far and pos[2] < hover - 0.02:  # rise before travelling
            return self._servo(np.r_[pos[:2], hover], self.yaw, GRIP_OPEN, c.travel_speed)
        if (np.linalg.norm(pos[:2] - xy) < c.xy_tolerance and abs(pos[2] - hover) < 0.02
                and self._yaw_error(self.yaw) < c.yaw_tolerance and self.env.finger_opening() > 0.8 * M.FINGER_TRAVEL):
            self._enter("descend")
        return self._servo(np.r_[xy, hover], self.yaw, GRIP_OPEN, c.travel_speed)

    def _descend(self) -> np.ndarray:
        c = self.config
        xy, _, z = self._grasp()
        pos, _ = self._eef()
        if np.linalg.norm(pos[:2] - xy) > 0.025 or self.phase_t > c.descend_max_steps:
            self._enter("approach")
            return self._servo(np.r_[xy, pos[2] + 0.02], self.yaw, GRIP_OPEN, c.slow_speed)
        if np.linalg.norm(pos - np.r_[xy, z]) < c.z_tolerance:
            self.hold_z = z
            self._enter("close")
        return self._servo(np.r_[xy, z], self.yaw, GRIP_OPEN, c.slow_speed)

    def _close(self) -> np.ndarray:
        c = self.config
        pos, _ = self._eef()
        action = self._servo(np.r_[pos[:2], self.hold_z], self.yaw, GRIP_CLOSE, c.slow_speed)
        if self.phase_t >= c.close_min_steps and self._both_fingers():
            self.lift_xy = pos[:2].copy()
            self._enter("lift")
        elif self.phase_t >= c.close_max_steps:
            self._fail()
            action[6] = GRIP_OPEN
        return action

    def _check_hold(self) -> bool:
        self.lost = 0 if self._both_fingers() else self.lost + 1
        if self.lost >= self.config.lost_steps:
            self._fail()
            return False
        return True

    def _carry_z(self, pos: np.ndarray) -> float:
        """The grip-site height that puts the held object's base ``carry_clearance`` above the support."""
        obj = self._obj()[0]
        return pos[2] + (self._support_top() + self.config.carry_clearance - obj[2])

    def _lift(self) -> np.ndarray:
        c = self.config
        pos, _ = self._eef()
        yaw = self.yaw
        if not self._check_hold():  # lost: let go, back off upwards, re-plan
            return self._servo(pos + [0, 0, 0.02], yaw, GRIP_OPEN, c.slow_speed)
        z = self._carry_z(pos)
        if abs(pos[2] - z) < 0.015:
            self._enter("carry")
        return self._servo(np.r_[self.lift_xy, z], self.yaw, GRIP_CLOSE, c.slow_speed)

    def _carry(self) -> np.ndarray:
        c = self.config
        pos, _ = self._eef()
        yaw = self.yaw
        if not self._check_hold():  # lost: let go, back off upwards, re-plan
            return self._servo(pos + [0, 0, 0.02], yaw, GRIP_OPEN, c.slow_speed)
        err = self._goal() - self._obj()[0][:2]
        if np.linalg.norm(err) < c.xy_tolerance:
            self._enter("lower")
        return self._servo(np.r_[pos[:2] + err, self._carry_z(pos)], self.yaw, GRIP_CLOSE, c.travel_speed)

    def _lower(self) -> np.ndarray:
        c = self.config
        pos, _ = self._eef()
        yaw = self.yaw
        if not self._check_hold():  # lost: let go, back off upwards, re-plan
            return self._servo(pos + [0, 0, 0.02], yaw, GRIP_OPEN, c.slow_speed)
        obj = self._obj()[0]
        err = self._goal() - obj[:2]
        dz = self._support_top() + c.release_height - obj[2]
        if abs(dz) < 0.004 or (dz > 0 and self.phase_t > 30):
            self.release_z = pos[2]
            self._enter("release")
        if np.linalg.norm(err) > 0.03:
            self._enter("carry")
        return self._servo(np.r_[pos[:2] + err, pos[2] + dz], self.yaw, GRIP_CLOSE, c.slow_speed)

    def _release(self) -> np.ndarray:
        c = self.config
        pos, _ = self._eef()
        if self.phase_t >= c.release_steps or self.env.finger_opening() > 0.9 * M.FINGER_TRAVEL:
            self._enter("retreat")
        return self._servo(np.r_[pos[:2], self.release_z], self.yaw, GRIP_OPEN, c.slow_speed)

    def _retreat(self) -> np.ndarray:
        c = self.config
        pos, _ = self._eef()
        action = self._servo(np.r_[pos[:2], self.release_z + c.retreat_height], self.yaw, GRIP_OPEN, c.slow_speed)
        if self.env.check_success():
            self.done = True
        elif self.phase_t >= c.retreat_steps:
            self._fail()
        return action

    def _fail(self) -> None:
        self.attempts += 1
        self.goal_xy = None
        self._start()
        if self.attempts >= self.config.max_attempts:
            self.done = True

    # ------------------------------------------------------------------ acting
    def act(self) -> np.ndarray:
        """The next action (7,), from the current state."""
        if self.done:  # finished (or given up): hold still, gripper open
            pos, _ = self._eef()
            return self._servo(pos, self.yaw if self.yaw is not None else 0.0, GRIP_OPEN, self.config.slow_speed)
        phase = self.phase
        action = self._steps[phase]()
        self.phase_t = self.phase_t + 1 if self.phase == phase else 0
        return action


def make_expert(env, config: FR5ExpertConfig | None = None) -> FR5Expert:
    """The scripted expert of an FR5 env (its task read from the env)."""
    return FR5Expert(env, config or FR5ExpertConfig())


def perturb_start(env, rng: np.random.Generator, joint_noise: float = 0.05, object_shift: float = 0.02) -> dict:
    """Seeded start variation after a reset: Gaussian noise (std ``joint_noise`` rad) on the arm's
    joints and a uniform xy shift of each task object within a disc of radius ``object_shift`` (m);
    returns what was drawn."""
    base = getattr(env, "unwrapped", env)
    if not isinstance(base, FR5Env):
        raise TypeError(f"perturb_start needs an FR5Env, got {type(base).__name__}")
    adr = base.controller.qpos_adr
    delta = rng.normal(0.0, joint_noise, size=len(adr))
    base.data.qpos[adr] += delta
    shifts = {}
    for name in base.object_names:
        r, a = object_shift * math.sqrt(rng.random()), 2 * math.pi * rng.random()
        pos, _ = base.body_pose(name)
        shifts[name] = (r * math.cos(a), r * math.sin(a))
        base.place_object(name, pos + [shifts[name][0], shifts[name][1], 0.0])
    mujoco.mj_forward(base.model, base.data)
    base.restart_controller()
    return {"joint_delta": delta, "object_shift": shifts}


__all__ = ["FR5Expert", "FR5ExpertConfig", "PHASES", "down_rotation", "make_expert", "perturb_start"]
