"""A privileged, closed-loop scripted pick-and-place expert for LIBERO.

The expert reads poses and shapes from the simulator (collision geoms of the objects, sites
of the goal regions, the gripper's site and finger contacts; never images) and drives the
7-d OSC_POSE delta action of :class:`robustvla.envs.LiberoEnv` (position: 1.0 -> 5 cm,
rotation: 1.0 -> 0.5 rad, world frame; gripper -1 open / +1 close).

A task's BDDL goal is a list of predicates; every ``(on|in, object, target)`` predicate is one
pick-and-place *subgoal*, done in order (a subgoal already true is skipped). A subgoal runs
through the phases

``approach -> descend -> close -> lift -> carry -> lower -> release -> retreat``

(:data:`PHASES`; one method of :class:`Expert` each, its tolerances, gains and step limits named
in :class:`~robustvla.experts.config.ExpertConfig`), and every :meth:`Expert.act` re-reads the state and re-derives its waypoint from it: the grasp
point follows the object while it is not held, the carry/lower waypoint moves the *held
object* (not the gripper) over the target, a lost grasp (no contact on both fingers for a few
steps) sends the expert back to ``approach``, and a release that does not satisfy the goal is
retried. That is what makes it usable with DART-style action noise (executed = clean +
noise, label = clean).

Grasps: an object whose narrowest horizontal width fits the open gripper (7.6 cm) is grasped
across that width at its centre, the gripper yawed to match (boxes lying at any angle); a
wider, round, open object (bowls, ramekins) is grasped at its rim, one finger inside and one
outside, on the side with the most free space around it; where no side leaves the outer finger
room (a bowl packed into a drawer), the closed fingers go into the bowl and open against its
wall (an *inside* grasp: gripper commands inverted). Candidate grasps are scored by the
distance of the posed fingers and hand to every other collision geom (oriented boxes), and a
grasp direction that failed is avoided on the next attempt. Travel (approach and carry) keeps
the fingers / the held object above everything near the straight path; lowering into a
container keeps the hand above its rim.

Example:
    >>> import robustvla.envs as envs
    >>> from robustvla.experts import make_expert
    >>> env = envs.make("libero_spatial", task=0, render_every=10**6, cameras=("image",))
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
import os
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from robustvla.experts import geometry as G
from robustvla.experts.config import ExpertConfig

# ---------------------------------------------------------------------------- constants
POS_SCALE = 0.05  # m per unit action (robosuite OSC_POSE default output_max)
ROT_SCALE = 0.5  # rad per unit action
GRIP_OPEN, GRIP_CLOSE = -1.0, 1.0
GRIPPER_GAP = 0.076  # inner distance between the open finger pads (m), measured
FINGER_BELOW_SITE = 0.0092  # fingertips reach this far beyond the grip site (m), measured
FINGER_HALF_WIDTH = 0.011  # half width of a finger across its closing direction (m)
FINGER_THICK = 0.027  # finger depth along the closing direction, pad face to outside (m)
HAND_HALF_LENGTH, HAND_HALF_WIDTH = 0.10, 0.032  # the hand above the fingers (m), measured
HAND_ABOVE_SITE = 0.031  # the hand's lowest point is this far above the grip site (m), measured
RIM_PREFERENCE = 0.005  # weight of the rim side preference against finger clearance (m)
INSIDE_DEPTH = 0.025  # an inside grasp's grip site this far below the rim (m)
INSIDE_PENALTY = 0.01  # inside grasps are chosen only when they leave this much more room (m)
MAX_CENTER_GRASP_WIDTH = 0.068  # widest object grasped across its centre (m)
REACH_XY = 0.74  # grasp points farther than this from the robot base (horizontally) are penalised (m):
# at grasp height the hand stalled 0.77-0.82 m out (libero_spatial task 6, seeds 19 and 23)
WRIST_LIMIT = 2.6  # rad: plan wrist yaws that keep joint 7 inside +-2.6 (its range is +-2.897)

# The phases of one subgoal, in order; ``Expert.act`` runs the current one's step.
PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat")

# Predicates the expert handles: a movable object placed on / in a target.
PICK_PLACE_PREDICATES = ("on", "in")

# Object categories that cannot be grasped top-down by the parallel gripper (by BDDL category).
UNGRASPABLE = {
    "plate": "a plate is flat and wider than the open gripper: it has to be pushed, not picked (not scripted)",
}


class UnsupportedTask(Exception):
    """The task's goal is not one the scripted expert handles; ``reason`` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Subgoal:
    """One pick-and-place predicate: put movable ``obj`` ``relation`` (on/in) ``target``."""

    relation: str
    obj: str
    target: str


# ---------------------------------------------------------------------------- goals
def _category(name: str) -> str:
    """BDDL instance name -> category (``akita_black_bowl_1`` -> ``akita_black_bowl``)."""
    head, _, tail = name.rpartition("_")
    return head if tail.isdigit() else name


def plan_subgoals(goal: list, objects: set[str], regions: dict[str, str], fixtures: set[str], init: list | None = None) -> list[Subgoal]:
    """Turn a parsed BDDL goal into pick-and-place subgoals, or raise :class:`UnsupportedTask`.

    ``objects``: movable object instances; ``regions``: region/site name -> the instance it
    belongs to; ``fixtures``: fixture instances; ``init``: the initial predicates."""
    init = [[str(a).lower() for a in p] for p in (init or [])]
    subgoals = []
    for pred in goal:
        rel, *args = [str(a) for a in pred]
        rel = rel.lower()
        if rel not in PICK_PLACE_PREDICATES:
            raise UnsupportedTask(
                f"goal predicate ({rel} {' '.join(args)}) needs articulated-fixture manipulation "
                "(opening/closing a drawer or door, turning a knob): not scripted"
            )
        obj, target = args
        if obj not in objects:
            raise UnsupportedTask(f"({rel} {obj} {target}): {obj} is not a movable object")
        cat = _category(obj)
        if cat in UNGRASPABLE:
            raise UnsupportedTask(f"({rel} {obj} {target}): {UNGRASPABLE[cat]}")
        owner = regions.get(target, target)
        if owner not in objects and owner not in fixtures and target not in regions:
            raise UnsupportedTask(f"({rel} {obj} {target}): unknown target {target!r}")
        if rel == "in" and target in regions and _is_drawer_region(target):
            opened = any(p[0] == "open" and p[1] == target for p in init)
            if not opened:
                raise UnsupportedTask(
                    f"({rel} {obj} {target}): the drawer starts closed and has to be opened first "
                    "(articulated-fixture manipulation: not scripted)"
                )
        subgoals.append(Subgoal(rel, obj, target))
    return subgoals


def _is_drawer_region(region: str) -> bool:
    return "cabinet" in region and region.endswith(("_top_region", "_middle_region", "_bottom_region"))


def _instances(problem: dict, key: str) -> set[str]:
    out = set()
    for _cat, names in problem.get(key, {}).items():
        out.update(names)
    return out


def supported_tasks(suite: str) -> dict[int, str | None]:
    """Per task of ``suite``: None when the expert handles its BDDL goal, else the reason why not.

    Computed from the BDDL files alone (nothing is simulated)."""
    from robustvla.envs.libero_env import get_suite
    from robustvla.envs.libero_setup import ensure_libero

    ensure_libero()
    from libero.libero import get_libero_path
    from libero.libero.envs.bddl_utils import robosuite_parse_problem

    bench = get_suite(suite)
    out: dict[int, str | None] = {}
    for i in range(bench.n_tasks):
        task = bench.get_task(i)
        problem = robosuite_parse_problem(os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file))
        objects, fixtures = _instances(problem, "objects"), _instances(problem, "fixtures")
        regions = {name: reg.get("target") or name for name, reg in problem.get("regions", {}).items()}
        try:
            plan_subgoals(problem["goal_state"], objects, regions, fixtures, problem.get("initial_state"))
            out[i] = None
        except UnsupportedTask as err:
            out[i] = err.reason
    return out


# ---------------------------------------------------------------------------- rotations
_R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # fingers close along world y


def _rz(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap_half(phi: float) -> float:
    """Wrap to [-pi/2, pi/2): a parallel gripper is symmetric under a half turn."""
    return (phi + math.pi / 2) % math.pi - math.pi / 2


# ---------------------------------------------------------------------------- the expert
@dataclass
class _Grasp:
    kind: str  # "center" (across the object), "rim" (pinching a wall) or "inside" (opened in a bowl)
    direction: float  # world-xy angle (rad) of the closing direction
    offset: np.ndarray  # grasp point minus object reference point (xy, m), kept in the world frame


@dataclass
class Expert:
    """Closed-loop scripted pick-and-place expert for one LIBERO env; see the module docstring."""

    env: object
    subgoals: list[Subgoal]
    config: ExpertConfig = field(default_factory=ExpertConfig)
    phase: str = field(default="approach", init=False)
    done: bool = field(default=False, init=False)

    # ------------------------------------------------------------------ setup
    def __post_init__(self):
        self.env = getattr(self.env, "unwrapped", self.env)
        rs = self.env.robosuite_env
        self.robot = rs.robots[0]
        m = self.env.sim.model._model
        self._left = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in self.robot.gripper.important_geoms["left_finger"]])
        self._right = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in self.robot.gripper.important_geoms["right_finger"]])
        self._geoms = {n: G.collision_geoms(self.env, n) for n in list(rs.objects_dict) + list(rs.fixtures_dict)}
        self._base = np.array(self.env.sim.data.body_xpos[self.env.sim.model.body_name2id(self.robot.robot_model.root_body)])
        self._phase_steps = {phase: getattr(self, f"_{phase}") for phase in PHASES}  # phase -> its act() step
        self.reset()

    def reset(self) -> None:
        """Plan from the current sim state (call right after ``env.reset``)."""
        self.index = 0
        self.attempts = 0
        self.failed: list[float] = []
        self.done = False
        self.t = 0
        self._skip_satisfied()
        self._start_subgoal()

    def _start_subgoal(self) -> None:
        self.phase = "approach"
        self.phase_t = 0
        self.lost = 0
        self.grasp: _Grasp | None = None
        self.hold: dict | None = None
        self.release_z = None
        self._zhist: list[float] = []
        self._best_xy, self._best_t = np.inf, 0
        self.place_tolerance = 0.0  # > 0: a stalled carry places the object this far off the target (m)

    def _skip_satisfied(self) -> None:
        while self.index < len(self.subgoals) and self._satisfied(self.subgoals[self.index]):
            self.index += 1
        if self.index >= len(self.subgoals):
            self.done = True

    def _satisfied(self, sg: Subgoal) -> bool:
        """Whether one BDDL predicate holds now (LIBERO's own predicate evaluation)."""
        rs = self.env.robosuite_env
        return bool(rs._eval_predicate([sg.relation, sg.obj, sg.target]))

    # ------------------------------------------------------------------ state reads
    def _eef(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.env.sim.data._data
        sid = self.robot.eef_site_id
        return np.array(d.site_xpos[sid]), np.array(d.site_xmat[sid]).reshape(3, 3)

    def _gap(self) -> float:
        q = self.env.sim.data.qpos[self.robot._ref_gripper_joint_pos_indexes]
        return float(q[0] - q[1])

    def _held(self, obj: str) -> bool:
        g = self._geoms[obj]
        return G.contacts_between(self.env, self._left, g) > 0 and G.contacts_between(self.env, self._right, g) > 0

    def _points(self, name: str) -> np.ndarray:
        return G.object_points(self.env, name)

    # ------------------------------------------------------------------ planning
    def _plan_grasp(self, obj: str) -> _Grasp:
        """Choose how to grasp ``obj`` now: across its centre when some horizontal width fits the
        gripper, else at its rim; among the candidate closing directions the one whose fingers
        stay farthest from everything else (then the smallest width, then the least turn)."""
        pts = self._points(obj)
        lo, hi = pts.min(0), pts.max(0)
        ref = self.env.sim.data.body_xpos[G.body_id(self.env, obj)][:2]
        _yaw, width, _length = G.footprint(pts)
        obstacles = self._obstacles(obj)
        _pos, R = self._eef()
        cur_dir = self._phi(R) + math.pi / 2
        xy = pts[:, :2]
        best, best_score = None, -np.inf
        if width <= MAX_CENTER_GRASP_WIDTH:
            z_tip = self._grasp_z(lo[2], hi[2], "center") - FINGER_BELOW_SITE
            for a in np.deg2rad(np.arange(0.0, 180.0, 7.5)).tolist() + [_yaw]:
                u = np.array([math.cos(a), math.sin(a)])
                v = np.array([-u[1], u[0]])
                w = float(np.ptp(xy @ u))
                if w > min(MAX_CENTER_GRASP_WIDTH, width + 0.02):
                    continue
                mid = u * (np.max(xy @ u) + np.min(xy @ u)) / 2 + v * (np.max(xy @ v) + np.min(xy @ v)) / 2
                # boxes (elongated footprints) may also be pinched off their centre along their
                # length, to keep the hand off a neighbour; round things only at the centre
                along = float(np.ptp(xy @ v))
                reach = max(0.0, along / 2 - FINGER_HALF_WIDTH - 0.008) if along > 1.3 * w else 0.0
                turn = abs(_wrap_half(a - cur_dir))
                for off in (0.0, -0.01, 0.01, -0.02, 0.02):
                    if abs(off) > reach:
                        continue
                    center = mid + off * v
                    clear = self._finger_clearance(center, u, z_tip, obstacles, sides=(-1, 1))
                    score = min(clear, 0.03) - 0.05 * (w - width) - 0.002 * turn - 0.1 * abs(off) - 0.01 * self._failed_near(a, math.pi) - self._reach_penalty(center)
                    if score > best_score:
                        best, best_score = _Grasp("center", float(a), center - ref), score
            return best
        # rim grasp of a wide, round, open object: one finger inside, one outside the wall
        c = (lo[:2] + hi[:2]) / 2
        z_tip = self._grasp_z(lo[2], hi[2], "rim") - FINGER_BELOW_SITE
        for th in np.deg2rad(np.arange(0, 360, 15)):
            d = np.array([math.cos(th), math.sin(th)])
            wall = c + d * self._wall_radius(pts, c, d, hi[2])
            clear = self._finger_clearance(wall, d, z_tip, obstacles)
            score = min(clear, 0.05) + RIM_PREFERENCE * self._rim_preference(d, c) - 0.01 * self._failed_near(th, 2 * math.pi) - self._reach_penalty(wall)
            if score > best_score:
                best, best_score = _Grasp("rim", float(th), wall - ref), score
        # inside grasp: closed fingers into the bowl, opened against its wall (where no rim side
        # leaves room for the outer finger: a bowl packed into a drawer); the hand must clear
        z_tip = self._grasp_z(lo[2], hi[2], "inside") - FINGER_BELOW_SITE
        for th in np.deg2rad(np.arange(0, 180, 15)):
            d = np.array([math.cos(th), math.sin(th)])
            clear = self._finger_clearance(c, d, z_tip, obstacles, sides=())
            score = min(clear, 0.05) - INSIDE_PENALTY - 0.01 * self._failed_near(th, math.pi) - self._reach_penalty(c)
            if score > best_score:
                best, best_score = _Grasp("inside", float(th), c - ref), score
        return best

    def _rim_preference(self, d: np.ndarray, c: np.ndarray) -> float:
        """Preference in [-1, 1] for grasping a rim on side ``d`` of an object centred at ``c``:
        the side facing the robot base (measured better than the side nearest the neutral
        wrist yaw: 8/10 against 3/10 on libero_spatial task 6)."""
        b = c - self._base[:2]
        return float(-(d @ b) / (np.linalg.norm(b) + 1e-9))

    def _reach_penalty(self, xy: np.ndarray) -> float:
        """Score penalty (m) of a grip point beyond :data:`REACH_XY` from the robot base."""
        return max(0.0, float(np.linalg.norm(np.asarray(xy)[:2] - self._base[:2])) - REACH_XY)

    def _failed_near(self, direction: float, period: float) -> int:
        """How many failed grasps of this subgoal closed within 20 degrees of ``direction``."""
        return sum(1 for d in self.failed if abs((direction - d + period / 2) % period - period / 2) < math.radians(20))

    @staticmethod
    def _grasp_z(bottom: float, top: float, kind: str) -> float:
        """Grip-site height of a grasp: 2-3 cm below the top (rims: 2 cm), fingertips kept 4 mm
        above the object's bottom (its support)."""
        height = top - bottom
        depth = {"center": min(0.03, max(0.5 * height, height - 0.02)), "rim": 0.02, "inside": INSIDE_DEPTH}[kind]
        return max(top - depth, bottom + FINGER_BELOW_SITE + 0.004)

    def _obstacles(self, obj: str):
        """Oriented boxes of the collision geoms of every object/fixture but ``obj``."""
        parts = [G.object_obbs(self.env, n) for n in self._geoms if n != obj]
        parts = [p for p in parts if len(p[0])]
        if not parts:
            return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3))
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))

    @staticmethod
    def _gripper_points(center: np.ndarray, u: np.ndarray, z_tip: float, sides=(-1, 1)) -> np.ndarray:
        """Sample points (n, 3) of the open fingers (at ``center`` +- along the closing direction
        ``u``, from the fingertips at ``z_tip`` up 5 cm) and of the hand above them."""
        v = np.array([-u[1], u[0]])
        pts = []
        for s in sides:
            for du in (GRIPPER_GAP / 2, GRIPPER_GAP / 2 + FINGER_THICK):
                for dv in (-FINGER_HALF_WIDTH, 0.0, FINGER_HALF_WIDTH):
                    for dz in (0.0, 0.025, 0.05):
                        pts.append([*(center + s * du * u + dv * v), z_tip + dz])
        for du in (-HAND_HALF_LENGTH, -0.05, 0.0, 0.05, HAND_HALF_LENGTH):
            for dv in (-HAND_HALF_WIDTH, HAND_HALF_WIDTH):
                for dz in (0.06, 0.1):
                    pts.append([*(center + du * u + dv * v), z_tip + dz])
        return np.array(pts)

    def _finger_clearance(self, center: np.ndarray, u: np.ndarray, z_tip: float, obstacles, sides=(-1, 1)) -> float:
        """Smallest distance from the open gripper posed for a grasp to the obstacle boxes."""
        if not len(obstacles[0]):
            return 1.0
        return float(G.obb_distance(self._gripper_points(center, u, z_tip, sides), obstacles).min())

    @staticmethod
    def _wall_radius(pts: np.ndarray, c: np.ndarray, d: np.ndarray, top: float) -> float:
        """Radius (from ``c`` along ``d``) of the middle of an open object's wall near its rim,
        from the collision points in the slice a finger would pinch."""
        rel = pts[:, :2] - c
        along = rel @ d
        across = np.abs(rel @ np.array([-d[1], d[0]]))
        r_max = float(along.max())
        band = (pts[:, 2] > top - 0.03) & (across < 0.015) & (along > 0.5 * r_max)
        if not band.any():
            return r_max - 0.006
        return float((along[band].min() + along[band].max()) / 2)

    def _grasp_target(self, obj: str, g: _Grasp) -> tuple[np.ndarray, float]:
        """Grasp point (world, of the grip site) and closing direction for the object now."""
        pts = self._points(obj)
        lo, hi = pts.min(0), pts.max(0)
        ref = self.env.sim.data.body_xpos[G.body_id(self.env, obj)][:2]
        z = self._grasp_z(lo[2], hi[2], g.kind)
        return np.array([*(ref + g.offset), z]), g.direction

    def _place_target(self, sg: Subgoal) -> tuple[np.ndarray, float]:
        """Where the held object's reference point goes (xy) and its bottom's release height."""
        rs = self.env.robosuite_env
        d = self.env.sim.data
        if sg.target in rs.object_sites_dict:
            site = rs.object_sites_dict[sg.target]
            pos = np.array(d.get_site_xpos(sg.target))
            size = np.abs(np.array(d.get_site_xmat(sg.target)).reshape(3, 3) @ np.asarray(site.size, dtype=float))
            owner = getattr(site, "parent_name", None)
            if sg.relation == "in":
                bottom = pos[2] - size[2] + 0.03
            else:
                bottom = self._support_top(owner, pos[:2], size[:2], default=pos[2]) + 0.012
            return pos[:2], bottom
        # an object target
        pts = self._points(sg.target)
        ref = np.array(d.body_xpos[G.body_id(self.env, sg.target)])
        return ref[:2], float(pts[:, 2].max()) + 0.01

    def _support_top(self, owner: str | None, xy: np.ndarray, half: np.ndarray, default: float) -> float:
        """Top of ``owner``'s collision geoms that overlap the rectangle ``xy +- half``."""
        if owner is None or owner not in self._geoms:
            return float(default)
        lo, hi = G.geom_boxes(self.env, owner)
        half = np.maximum(half, 0.02)
        over = np.all((lo[:, :2] <= xy + half) & (hi[:, :2] >= xy - half), axis=1)
        return float(hi[over, 2].max()) if over.any() else float(default)

    def _path_top(self, start_xy: np.ndarray, goal_xy: np.ndarray, radius: float, exclude: tuple[str, ...]) -> float:
        """Highest top of the collision geoms (of objects/fixtures not in ``exclude``) that come
        within ``radius`` of the straight xy path from ``start_xy`` to ``goal_xy``."""
        top = -np.inf
        n = max(2, int(np.linalg.norm(goal_xy - start_xy) / 0.01) + 1)
        path = start_xy + np.linspace(0, 1, n)[:, None] * (goal_xy - start_xy)
        for name in self._geoms:
            if name in exclude:
                continue
            obbs = G.object_obbs(self.env, name)
            if not len(obbs[0]):
                continue
            near = (G.obb_xy_distance(path, obbs) < radius).any(axis=0)
            if near.any():
                _lo, hi = G.geom_boxes(self.env, name)
                top = max(top, float(hi[near, 2].max()))
        return top

    def _carry_bottom(self, sg: Subgoal, start_xy: np.ndarray, goal_xy: np.ndarray, radius: float, place_bottom: float) -> float:
        """Height the held object's bottom keeps while carried: above every collision geom that
        comes within its radius (+3 cm) of the straight path from ``start_xy`` to ``goal_xy``."""
        return max(place_bottom, self._path_top(start_xy, goal_xy, radius + 0.03, (sg.obj,))) + self.config.carry_clearance

    # ------------------------------------------------------------------ control
    def _servo(self, target: np.ndarray, phi: float | None, grip: float, vmax: float = 1.0) -> np.ndarray:
        pos, R = self._eef()
        a = np.zeros(7)
        a[:3] = np.clip(self.config.kp_pos * (target - pos) / POS_SCALE, -vmax, vmax)
        if phi is None:
            phi = self._phi(R)
        err = Rotation.from_matrix(_rz(phi) @ _R_DOWN @ R.T).as_rotvec()  # rotation error, axis-angle (rad)
        a[3:6] = np.clip(self.config.kp_rot * err / ROT_SCALE, -1.0, 1.0)
        a[6] = grip
        return a

    @staticmethod
    def _phi(R: np.ndarray) -> float:
        x = R[:, 0]
        return math.atan2(x[1], x[0]) - math.pi / 2

    def _base_yaw(self, xy: np.ndarray) -> float:
        b = self._base
        return math.atan2(xy[1] - b[1], xy[0] - b[0])

    def _choose_phi(self, direction: float, at: list[np.ndarray]) -> float:
        """Gripper yaw that closes along ``direction``, of the two half turns the one nearest the
        current yaw whose wrist angle stays inside joint 7's range at every xy of ``at``.

        With the gripper pointing down, its yaw is about (joints 1+3+5) - joint 7: reaching to a
        spot at azimuth ``b`` (seen from the robot base) turns joints 1..5 by about ``b``, so
        joint 7 ends near ``q7 - dphi + (b - b_now)``."""
        pos, R = self._eef()
        cur = self._phi(R)
        q7 = float(self.env.sim.data.qpos[self.robot._ref_joint_pos_indexes[-1]])
        b_now = self._base_yaw(pos[:2])
        phi = _wrap_half(direction - math.pi / 2)

        def worst(c):
            return max(abs(q7 - (c - cur) + _wrap(self._base_yaw(xy) - b_now)) for xy in at)

        cands = [phi - math.pi, phi, phi + math.pi]
        ok = [c for c in cands if worst(c) <= WRIST_LIMIT]
        # the least turn; between half turns of about equal turn, the one with more wrist margin
        return min(ok, key=lambda c: abs(c - cur) + 0.3 * worst(c)) if ok else min(cands, key=worst)

    def _hold(self) -> float:
        """Gripper command that holds the object: close, or open for an inside grasp."""
        return GRIP_OPEN if self.grasp is not None and self.grasp.kind == "inside" else GRIP_CLOSE

    def _free(self) -> float:
        """Gripper command that lets go: open, or close for an inside grasp."""
        return -self._hold()

    def _released(self) -> bool:
        c = self.config
        return self._gap() < c.released_gap if self._free() == GRIP_CLOSE else self._gap() > GRIPPER_GAP * c.released_open_fraction

    def _go(self, phase: str) -> None:
        self.phase, self.phase_t = phase, 0
        self._zhist = []
        self._best_xy, self._best_t = np.inf, 0

    def _steps_without_progress(self, err: float, progress: float) -> int:
        """Phase steps since ``err`` last fell by ``progress`` below its best in this phase."""
        if err < self._best_xy - progress:
            self._best_xy, self._best_t = err, self.phase_t
        return self.phase_t - self._best_t

    def _back_off(self, pos: np.ndarray) -> np.ndarray:
        """After a failed grasp or a lost hold: up by ``fail_backoff``, gripper open."""
        return self._servo(pos + [0, 0, self.config.fail_backoff], self.phi, GRIP_OPEN)

    def act(self) -> np.ndarray:
        """The clean action for the current sim state (re-reads the state every call): the
        current phase's step (:data:`PHASES`)."""
        self.t += 1
        self.phase_t += 1
        if self.done or self.index >= len(self.subgoals):
            self.done = True
            pos, _R = self._eef()
            return self._servo(pos, None, GRIP_OPEN)
        return self._phase_steps[self.phase](self.subgoals[self.index])

    # ------------------------------------------------------------------ phases (one act() step each)
    def _grasp_point(self, sg: Subgoal) -> tuple[np.ndarray, np.ndarray]:
        """Grasp point and hover point of the object now (planning the grasp on first use)."""
        if self.grasp is None:
            self.grasp = self._plan_grasp(sg.obj)
            gp0, _ = self._grasp_target(sg.obj, self.grasp)
            self.phi = self._choose_phi(self.grasp.direction, [gp0[:2], self._place_target(sg)[0]])
        gp, _ = self._grasp_target(sg.obj, self.grasp)
        hover = gp.copy()
        hover[2] = self._points(sg.obj)[:, 2].max() + self.config.hover
        return gp, hover

    def _approach(self, sg: Subgoal) -> np.ndarray:
        """Travel with the fingertips above everything near the way over, then hover over the
        grasp point, aligned; re-plan the grasp when the hover point cannot be reached."""
        c = self.config
        pos, R = self._eef()
        gp, hover = self._grasp_point(sg)
        xy_err = np.linalg.norm(gp[:2] - pos[:2])
        if xy_err > c.travel_xy:
            top = self._path_top(pos[:2], gp[:2], c.approach_radius, (sg.obj,))
            hover[2] = max(hover[2], top + c.carry_clearance + FINGER_BELOW_SITE)
        if xy_err > c.travel_xy and pos[2] < hover[2] - c.rise_first:
            target = np.array([pos[0], pos[1], hover[2]])  # rise before moving over
        else:
            target = hover
        over = xy_err < c.hover_xy_tolerance and abs(pos[2] - hover[2]) < c.hover_z_tolerance
        stalled = self._steps_without_progress(float(np.linalg.norm(hover - pos)), c.approach_progress) > c.approach_stall_steps
        if stalled and (xy_err > c.hover_xy_tolerance or abs(pos[2] - hover[2]) > c.hover_z_tolerance):
            # the hand cannot get over the grasp point (beyond the arm's reach, or blocked):
            # another closing direction
            self._fail(sg)
            return self._servo(pos, self.phi, self._free())
        yaw_err = abs(_wrap(self._phi(R) - self.phi))
        ready = self._gap() < c.closed_gap if self._free() == GRIP_CLOSE else True
        if over and yaw_err < c.hover_yaw_tolerance and ready:
            self._go("descend")
        return self._servo(target, self.phi, self._free())

    def _descend(self, sg: Subgoal) -> np.ndarray:
        """Go down to the grasp point, only as fast as the xy error allows; back to approach on
        drift, re-plan when blocked."""
        c = self.config
        pos, _R = self._eef()
        gp, hover = self._grasp_point(sg)
        xy_err = np.linalg.norm(gp[:2] - pos[:2])
        if self.phase_t > c.descend_max_steps:  # blocked on the way down: re-plan the grasp
            self._fail(sg)
            return self._back_off(pos)
        if xy_err > c.descend_drift_xy:  # drifted (object pushed or noise): back up and re-approach
            self._go("approach")
            return self._servo(hover, self.phi, self._free())
        target = gp.copy()
        target[2] = max(gp[2], min(pos[2], hover[2]) - c.descend_step) if xy_err > c.descend_slow_xy else gp[2]
        if abs(pos[2] - gp[2]) < c.grasp_z_tolerance and xy_err < c.grasp_xy_tolerance:
            self._go("close")
        return self._servo(target, self.phi, self._free(), vmax=c.descend_speed)

    def _close(self, sg: Subgoal) -> np.ndarray:
        """Hold the grasp point and close; lift once both fingers touch, re-plan when they do not."""
        c = self.config
        pos, _R = self._eef()
        gp, _hover = self._grasp_point(sg)
        if (self.phase_t >= c.close_min_steps and self._held(sg.obj)) or self.phase_t >= c.close_max_steps:
            if self._held(sg.obj):
                self._begin_hold(sg)
                self._go("lift")
            else:
                self._fail(sg)
                return self._back_off(pos)
        return self._servo(gp, self.phi, self._hold(), vmax=c.close_speed)

    def _grasp_lost(self, sg: Subgoal) -> bool:
        """Count steps without contact on both fingers; after ``lost_steps`` of them the grasp
        is lost and the subgoal re-planned (True)."""
        if self._held(sg.obj):
            self.lost = 0
            return False
        self.lost += 1
        if self.lost >= self.config.lost_steps:
            self._fail(sg)
            return True
        return False

    def _held_object(self, sg: Subgoal, pos: np.ndarray) -> tuple[float, np.ndarray, float, float]:
        """The held object now: its bottom, its xy error to the place target, the place
        target's release height, and the grip-site height that puts its bottom at the carry height."""
        bottom = float(self._points(sg.obj)[:, 2].min())
        ref = np.array(self.env.sim.data.body_xpos[G.body_id(self.env, sg.obj)])
        place_xy, place_bottom = self._place_target(sg)
        carry_z = pos[2] + (self.hold["carry_bottom"] - bottom)
        return bottom, place_xy - ref[:2], place_bottom, carry_z

    def _lift(self, sg: Subgoal) -> np.ndarray:
        """Straight up until the held object's bottom is at the carry height."""
        c = self.config
        pos, _R = self._eef()
        if self._grasp_lost(sg):
            return self._back_off(pos)
        bottom, _obj_err, _place_bottom, carry_z = self._held_object(sg, pos)
        target = np.array([self.hold["xy"][0], self.hold["xy"][1], carry_z])
        if bottom > self.hold["carry_bottom"] - c.lift_margin:
            self._go("carry")
        return self._servo(target, self.phi, self._hold(), vmax=c.lift_speed)

    def _carry(self, sg: Subgoal) -> np.ndarray:
        """Move the held object (not the gripper) over the target at the carry height."""
        c = self.config
        pos, _R = self._eef()
        if self._grasp_lost(sg):
            return self._back_off(pos)
        _bottom, obj_err, _place_bottom, carry_z = self._held_object(sg, pos)
        target = np.array([pos[0] + obj_err[0], pos[1] + obj_err[1], carry_z])
        err = float(np.linalg.norm(obj_err))
        if self._steps_without_progress(err, c.carry_progress) > c.carry_stall_steps and err < c.carry_stall_tolerance:
            # the arm cannot carry it the last centimetres (edge of its reach): place it where
            # it is, off the target's centre but still over it
            self.place_tolerance = c.carry_stall_tolerance
        if err < max(c.carry_xy_tolerance, self.place_tolerance):
            self._go("lower")
        return self._servo(target, self.phi, self._hold())

    def _lower(self, sg: Subgoal) -> np.ndarray:
        """Keep the object over the target while going down (the hand stays above the rim of a
        container: it is wider than most); release on arrival, on contact with the target, or
        when the way down is blocked."""
        c = self.config
        pos, _R = self._eef()
        if self._grasp_lost(sg):
            return self._back_off(pos)
        bottom, obj_err, place_bottom, _carry_z = self._held_object(sg, pos)
        if np.linalg.norm(obj_err) > max(c.lower_drift_xy, self.place_tolerance):
            self._go("carry")
        z_goal = pos[2] + (place_bottom - bottom)
        rim = self._container_rim(sg)
        if rim is not None:
            z_goal = max(z_goal, rim + c.hand_clearance - HAND_ABOVE_SITE)
        target = np.array([pos[0] + obj_err[0], pos[1] + obj_err[1], z_goal])
        owner = self._owner(sg)
        touching = owner is not None and G.contacts_between(self.env, self._geoms[sg.obj], self._geoms[owner]) > 0
        stalled = self._stall_ref(pos[2]) and self.phase_t > c.lower_stall_min_steps
        arrived = bottom - place_bottom < c.lower_arrive_z or pos[2] - z_goal < c.lower_arrive_z
        if (arrived or touching or stalled) and np.linalg.norm(obj_err) < max(c.release_xy_tolerance, self.place_tolerance):
            self.release_z = pos[2]
            self._go("release")
        return self._servo(target, self.phi, self._hold(), vmax=c.lower_speed)

    def _release(self, sg: Subgoal) -> np.ndarray:
        """Let go at the release height."""
        c = self.config
        pos, _R = self._eef()
        target = np.array([pos[0], pos[1], self.release_z])
        if self.phase_t >= c.release_min_steps and self._released():
            self._go("retreat")
        return self._servo(target, self.phi, self._free(), vmax=c.release_speed)

    def _retreat(self, sg: Subgoal) -> np.ndarray:
        """Straight up, open; then check the subgoal: the next one when it holds, a failed
        placement when it still does not after ``retreat_fail_steps``."""
        c = self.config
        pos, _R = self._eef()
        target = np.array([pos[0], pos[1], self.release_z + c.retreat_height])
        if pos[2] > self.release_z + c.retreat_check_height or self.phase_t >= c.retreat_check_steps:
            if self._satisfied(sg):
                self.index += 1
                self.attempts = 0
                self.failed = []
                self._skip_satisfied()
                if not self.done:
                    self._start_subgoal()
            elif self.phase_t >= c.retreat_fail_steps:
                self._fail(sg)
        return self._servo(target, self.phi, self._free())

    def _stall_ref(self, z: float) -> bool:
        """True when the gripper has not gone down ``lower_stall_drop`` over the last
        ``lower_stall_window`` calls (lower phase)."""
        c = self.config
        hist = self._zhist
        hist.append(z)
        del hist[: -c.lower_stall_window]
        return len(hist) == c.lower_stall_window and hist[0] - hist[-1] < c.lower_stall_drop

    def _owner(self, sg: Subgoal) -> str | None:
        """The object/fixture the target belongs to (the target itself when it is one)."""
        if sg.target in self._geoms:
            return sg.target
        site = self.env.robosuite_env.object_sites_dict.get(sg.target)
        owner = getattr(site, "parent_name", None)
        return owner if owner in self._geoms else None

    def _container_rim(self, sg: Subgoal) -> float | None:
        """Top of the container an ``in`` subgoal puts the object into (None for ``on``)."""
        owner = self._owner(sg)
        if sg.relation != "in" or owner is None:
            return None
        return float(self._points(owner)[:, 2].max())

    def _begin_hold(self, sg: Subgoal) -> None:
        pos, _R = self._eef()
        pts = self._points(sg.obj)
        place_xy, place_bottom = self._place_target(sg)
        ref = np.array(self.env.sim.data.body_xpos[G.body_id(self.env, sg.obj)])
        radius = float(np.max(np.linalg.norm(pts[:, :2] - ref[:2], axis=1)))
        self.hold = {
            "xy": pos[:2].copy(),
            "carry_bottom": self._carry_bottom(sg, ref[:2], place_xy, radius, place_bottom),
        }

    def _fail(self, sg: Subgoal) -> None:
        """A grasp or a placement failed: re-plan this subgoal from the current state (a grasp
        direction that failed is avoided next time)."""
        if self.grasp is not None and self.phase in ("approach", "descend", "close", "lift"):
            self.failed.append(self.grasp.direction)
        self.attempts += 1
        if self.attempts >= self.config.max_attempts:
            self.done = True
            return
        self._start_subgoal()


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def make_expert(env, config: ExpertConfig | None = None) -> Expert:
    """The scripted expert for ``env``'s task (``config``: its thresholds, default
    :class:`ExpertConfig`); raises :class:`UnsupportedTask` naming why not."""
    base = getattr(env, "unwrapped", env)
    rs = base.robosuite_env
    objects = set(rs.objects_dict)
    fixtures = set(rs.fixtures_dict)
    regions = {name: getattr(site, "parent_name", None) or name for name, site in rs.object_sites_dict.items()}
    init = rs.parsed_problem.get("initial_state", [])
    subgoals = plan_subgoals(base.goal_predicates(), objects, regions, fixtures, init)
    return Expert(base, subgoals, config or ExpertConfig())
