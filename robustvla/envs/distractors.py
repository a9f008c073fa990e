"""The irrelevant-objects perturbation (paper appendix A.3): a LIBERO scene rebuilt with distractors.

:class:`DistractorLiberoEnv` is a LIBERO task whose scene also holds objects of other tasks
(:mod:`~robustvla.envs.distractor_bddl`), placed at every reset; :class:`AddDistractors`
puts such a scene in place of a plain LIBERO env, built once per env and settings and
cached (:func:`distractor_scene`, :func:`close_scenes`).
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from robustvla import perturbations as P
from robustvla.envs import geometry as G
from robustvla.envs.camera import project, visible_pixels
from robustvla.envs.distractor_bddl import (distractor_candidates, distractor_name, scene_categories, task_bddl,
                                            write_distractor_bddl)
from robustvla.envs.libero_env import LiberoEnv, init_states
from robustvla.envs.libero_setup import ensure_libero

log = logging.getLogger(__name__)

OBJECTS = "environment/irrelevant_objects"
#: arena bodies distractors may stand on (a table when the scene has one, else the floor)
SUPPORT_BODIES = ("table", "main_table", "kitchen_table", "coffee_table", "study_table", "living_room_table", "floor")
#: x (m) of the floor spot where unused distractors wait: behind every LIBERO agent-view camera
PARK_X = 2.0


class DistractorLiberoEnv(LiberoEnv):
    """A LIBERO task whose scene also holds ``categories`` (objects of other tasks), placed
    at every reset by an ``environment/irrelevant_objects`` perturbation.

    At each reset, after the init state is set and before LIBERO's settle steps, the
    perturbation picks ``n`` of the distractors (seeded) and, for each in turn, takes its
    placement ``placements(attempt=k)[i]`` for k = 0, 1, ... until one is accepted. A
    placement (anchor, offset r (cos phi, sin phi)) puts the distractor r beyond the edge of
    the anchor's footprint along phi, so it is within ``radius`` of the target or the goal
    however large they are (a cabinet whose drawer is the goal). Accepted: the object's
    footprint lies on the table (downward rays hit only the table, or the floor in floor
    scenes), it does not touch or come within ``clearance`` of anything else, its centre
    is in the agent view at least ``frame_margin`` (share of the width) inside the frame's
    edges and at least ``min_pixels`` of it are visible there at ``check_resolution``
    (segmentation render). Unplaced and unused distractors are parked on the floor behind
    the agent-view camera.
    ``last_placement`` reports what was done. LIBERO's stored init states are mapped onto
    the larger state vector (distractor joints parked); the task's goal is unchanged, so
    LIBERO's success check is the task's own.

    Example (needs the LIBERO simulator):
        >>> from robustvla import perturbations as P
        >>> p = P.make("environment/irrelevant_objects")
        >>> env = DistractorLiberoEnv("libero_spatial", 0, ["ketchup", "milk", "butter"], p,
        ...                           resolution=64)  # doctest: +SKIP
        >>> _ = env.reset(seed=0, options={"init_state": 0})  # doctest: +SKIP
        >>> sorted(d["category"] for d in env.last_placement["placed"])  # doctest: +SKIP
        ['butter', 'ketchup', 'milk']
    """

    def __init__(self, suite: str, task: int, categories: Sequence[str], perturbation, *,
                 gap: float = 0.002, clearance: float = 0.01, min_pixels: int = 40,
                 frame_margin: float = 0.08, check_resolution: int = 128, max_attempts: int = 100, **kwargs):
        if perturbation.name != "environment/irrelevant_objects":
            raise ValueError(f"DistractorLiberoEnv needs an environment/irrelevant_objects perturbation, "
                             f"got {perturbation.name!r}")
        categories = list(dict.fromkeys(categories))
        if len(categories) < perturbation.n:
            raise ValueError(f"{len(categories)} distractor categories for n={perturbation.n}")
        ensure_libero()
        from libero.libero.envs.objects import get_object_dict

        unknown = [c for c in categories if c not in get_object_dict()]
        if unknown:
            raise ValueError(f"unknown LIBERO object categories {unknown}")
        source = task_bddl(suite, task)
        clash = sorted(set(categories) & scene_categories(source))
        if clash:
            raise ValueError(f"categories {clash} are already in the scene of {suite} task {task}")
        self.perturbation = perturbation
        self.categories = tuple(categories)
        self.distractors = {distractor_name(c): c for c in categories}
        self.gap, self.clearance, self.frame_margin = float(gap), float(clearance), float(frame_margin)
        self.min_pixels, self.check_resolution, self.max_attempts = int(min_pixels), int(check_resolution), int(max_attempts)
        self.last_placement: dict[str, Any] = {}
        super().__init__(suite=suite, task=task, bddl_file=str(write_distractor_bddl(source, categories)), **kwargs)
        self.source_bddl_file = source
        self._prepare()

    # ---------------------------------------------------------------- set-up
    def _prepare(self) -> None:
        rs, m = self.robosuite_env, self.sim.model._model
        self._root = {n: int(m.body_rootid[rs.obj_body_id[n]]) for n in self.distractors}
        self._coll_geoms = {n: self._collision_geoms(r) for n, r in self._root.items()}
        names = {m.body(b).name for b in range(m.nbody)}
        tables = [s for s in SUPPORT_BODIES if s in names and s != "floor"]
        support = tables or (["floor"] if "floor" in names else [])
        # support: the bodies (with their sub-bodies) distractors may stand on; the world if none
        roots = {int(m.body_rootid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, s)]) for s in support} or {0}
        self._support = {b for b in range(m.nbody) if int(m.body_rootid[b]) in roots} | ({0} if roots == {0} else set())
        # extents of each distractor (axis-aligned box relative to its root body position) at
        # its default orientation, and the floor height where unused ones are parked
        data = mujoco.MjData(m)
        mujoco.mj_forward(m, data)
        self._extent = {}
        for n, r in self._root.items():
            pts = G.geom_box_corners(m, data, self._coll_geoms[n])
            self._extent[n] = (pts.min(0) - data.xpos[r], pts.max(0) - data.xpos[r])
        geomid = np.zeros(1, dtype=np.int32)
        dist = mujoco.mj_ray(m, data, np.array([PARK_X, 0.0, 3.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        self._park_z = 3.0 - dist if dist >= 0 else 0.0
        adr = {n: int(m.jnt_qposadr[m.joint(self._joint(n)).id]) for n in self.distractors}
        self._quat0 = {n: np.array(m.qpos0[a + 3:a + 7]) for n, a in adr.items()}
        # LIBERO's stored init states, mapped onto this model (distractor joints parked)
        self._init_states = self._map_states(np.asarray(init_states(self.suite, self.task_id)))

    def _collision_geoms(self, root: int) -> np.ndarray:
        """The collision geoms of the object whose root body is ``root`` (all its geoms if none collide)."""
        m = self.sim.model._model
        bodies = np.flatnonzero(m.body_rootid == root)
        coll = G.collision_geoms(m, bodies)
        return coll if len(coll) else np.flatnonzero(np.isin(m.geom_bodyid, bodies))

    def _joint(self, name: str) -> str:
        return self.robosuite_env.objects_dict[name].joints[-1]

    def _map_states(self, states: np.ndarray) -> np.ndarray:
        """Stored states (time, qpos, qvel) of the task's own scene -> this scene's layout.

        The distractors are appended to ``:objects``, so the other joints keep their order;
        the distractor joints get parked poses and zero velocity."""
        m = self.sim.model._model
        dist_q, dist_v = [], []
        for n in self.distractors:
            j = m.joint(self._joint(n)).id
            dist_q += list(range(m.jnt_qposadr[j], m.jnt_qposadr[j] + 7))
            dist_v += list(range(m.jnt_dofadr[j], m.jnt_dofadr[j] + 6))
        keep_q = np.setdiff1d(np.arange(m.nq), dist_q)
        keep_v = np.setdiff1d(np.arange(m.nv), dist_v)
        if states.shape[1] != 1 + len(keep_q) + len(keep_v):
            raise ValueError(f"stored init states have {states.shape[1]} entries; the scene without distractors "
                             f"has 1 + {len(keep_q)} + {len(keep_v)}")
        out = np.zeros((len(states), 1 + m.nq + m.nv))
        out[:, 0] = states[:, 0]
        qpos = np.tile(m.qpos0, (len(states), 1))
        for n in self.distractors:
            a = m.jnt_qposadr[m.joint(self._joint(n)).id]
            qpos[:, a:a + 3] = self._park_position(n)
        qpos[:, keep_q] = states[:, 1:1 + len(keep_q)]
        out[:, 1:1 + m.nq] = qpos
        out[:, 1 + m.nq + keep_v] = states[:, 1 + len(keep_q):]
        return out

    def _park_position(self, name: str) -> np.ndarray:
        """On the floor behind the agent-view camera, 40 cm apart."""
        i = list(self.distractors).index(name)
        return np.array([PARK_X, -2.0 + 0.4 * i, self._park_z + self.gap - self._extent[name][0][2]])

    # ---------------------------------------------------------------- placement
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.perturbation.reset(seed)
        elif self.perturbation.seed is None:
            self.perturbation.reset(None)
        return super().reset(seed=seed, options=options)

    def _reset_controllers(self) -> None:
        # runs after the init state is set and before the settle steps (LiberoEnv.reset)
        self.place_distractors()
        super()._reset_controllers()

    def anchor_names(self) -> dict[str, str]:
        """The task's target object and goal (first goal predicate; a unary goal, e.g. an
        ``open`` drawer, is both)."""
        pred = self.goal_predicates()[0]
        return {"target": pred[1], "goal": pred[2] if len(pred) > 2 else pred[1]}

    def anchors(self) -> dict[str, np.ndarray]:
        """Footprints (axis-aligned xy boxes ``[[x0, y0], [x1, y1]]``, world, m) of the
        target and the goal at the current state; a region is its object's footprint (a
        drawer region: the cabinet), a table region its own rectangle."""
        return {k: self.footprint(v) for k, v in self.anchor_names().items()}

    def footprint(self, name: str) -> np.ndarray:
        rs, m, d = self.robosuite_env, self.sim.model._model, self.sim.data._data
        sites = getattr(rs, "object_sites_dict", {})
        if name not in rs.obj_body_id and name in sites and getattr(sites[name], "parent_name", None) in rs.obj_body_id:
            name = sites[name].parent_name
        if name in rs.obj_body_id:
            pts = G.geom_box_corners(m, d, self._collision_geoms(int(m.body_rootid[rs.obj_body_id[name]])))
            return np.array([pts.min(0)[:2], pts.max(0)[:2]])
        sid = self.sim.model.site_name2id(name)  # a region on the table
        half = np.abs(d.site_xmat[sid].reshape(3, 3)[:2, :2]) @ m.site_size[sid][:2]
        return np.array([d.site_xpos[sid][:2] - half, d.site_xpos[sid][:2] + half])

    def _set_pose(self, name: str, pos: np.ndarray) -> None:
        joint = self._joint(name)
        self.sim.data.set_joint_qpos(joint, np.concatenate([pos, self._quat0[name]]))
        self.sim.data.set_joint_qvel(joint, np.zeros(6))

    def _park(self, name: str) -> None:
        self._set_pose(name, self._park_position(name))
        self.sim.forward()

    def place_distractors(self) -> dict[str, Any]:
        """Choose and place the distractors for this episode (see the class docstring).

        A placement ``(anchor, offset)`` with ``offset = r (cos phi, sin phi)`` puts the
        distractor's centre at distance r beyond the anchor's footprint along phi (from the
        footprint's centre): within ``radius`` of the target or the goal, however large."""
        p = self.perturbation
        names = list(self.distractors)
        for n in names:
            self._set_pose(n, self._park_position(n))
        self.sim.forward()
        chosen = p.choose(names) if p.n else []
        anchors = self.anchors()
        placed, failed, rejected = [], [], {}
        for i, n in enumerate(chosen):
            for attempt in range(self.max_attempts):
                pl = p.placements(attempt=attempt)[i]
                xy = _beyond(anchors[pl["anchor"]], np.asarray(pl["offset"], dtype=np.float64))
                pos, why = self._try_place(n, xy)
                if pos is not None:
                    placed.append({"name": n, "category": self.distractors[n], "anchor": pl["anchor"],
                                   "offset": tuple(float(v) for v in pl["offset"]), "attempt": attempt,
                                   "position": pos.tolist()})
                    break
                rejected[why] = rejected.get(why, 0) + 1
            else:
                self._park(n)
                failed.append(n)
        if failed:
            log.warning("could not place distractors %s within %d attempts (rejections: %s)", failed,
                        self.max_attempts, rejected)
        self.last_placement = {"seed": p.seed, "chosen": list(chosen), "placed": placed, "failed": failed,
                               "rejected": rejected, "anchors": {k: v.tolist() for k, v in anchors.items()}}
        return self.last_placement

    def _try_place(self, name: str, xy: np.ndarray) -> tuple[np.ndarray | None, str]:
        m, d = self.sim.model._model, self.sim.data._data
        lo, hi = self._extent[name]
        # 1. footprint on the support: rays down at the centre and the 4 corners hit only it
        top = float(np.max(d.xpos[:, 2])) + 0.5
        surface = []
        geomid = np.zeros(1, dtype=np.int32)
        for dx, dy in ((0, 0), (lo[0], lo[1]), (lo[0], hi[1]), (hi[0], lo[1]), (hi[0], hi[1])):
            dist = mujoco.mj_ray(m, d, np.array([xy[0] + dx, xy[1] + dy, top]), np.array([0.0, 0.0, -1.0]),
                             None, 1, -1, geomid)
            if dist < 0:
                return None, "off the support"
            if m.geom_bodyid[geomid[0]] not in self._support:
                return None, "something below"
            surface.append(top - dist)
        if max(surface) - min(surface) > 0.01:
            return None, "uneven support"
        pos = np.array([xy[0], xy[1], max(surface) + self.gap - lo[2]])
        # 2. no contact (within `clearance`) with anything but the support
        self._set_pose(name, pos)
        geoms = self._coll_geoms[name]
        margin = m.geom_margin[geoms].copy()
        m.geom_margin[geoms] = self.clearance
        try:
            mujoco.mj_forward(m, d)
            mine = set(geoms.tolist())
            for c in d.contact[:d.ncon]:
                g1, g2 = int(c.geom1), int(c.geom2)
                if (g1 in mine) != (g2 in mine):
                    other = g2 if g1 in mine else g1
                    if m.geom_bodyid[other] not in self._support:
                        self._park(name)
                        return None, "collision"
        finally:
            m.geom_margin[geoms] = margin
            mujoco.mj_forward(m, d)
        # 3. in the agent view: its centre inside the frame less a margin, enough pixels seen
        r = self.check_resolution
        row, col = project(self.sim, d.xpos[self._root[name]], resolution=r)[0]
        lo_px, hi_px = self.frame_margin * r, (1 - self.frame_margin) * r
        if not (lo_px <= row <= hi_px and lo_px <= col <= hi_px):
            self._park(name)
            return None, "out of frame"
        if self.min_pixels > 0:
            seen = visible_pixels(self.sim, {name: self.robosuite_env.obj_body_id[name]},
                                  resolution=self.check_resolution)[name]
            if seen < self.min_pixels:
                self._park(name)
                return None, "not visible"
        return pos, ""

    def distractor_positions(self) -> dict[str, np.ndarray]:
        return {n: np.array(self.sim.data.body_xpos[self.robosuite_env.obj_body_id[n]]) for n in self.distractors}

    def distractor_pixels(self, resolution: int | None = None) -> dict[str, int]:
        """Agent-view pixels of each distractor at the current state (segmentation)."""
        rs = self.robosuite_env
        return visible_pixels(self.sim, {n: rs.obj_body_id[n] for n in self.distractors},
                              resolution=resolution or self.check_resolution)


def _beyond(box: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The point at distance |offset| beyond the edge of the xy box ``[[x0, y0], [x1, y1]]``,
    along the direction of ``offset`` from the box centre."""
    centre, half = box.mean(0), (box[1] - box[0]) / 2
    r = float(np.linalg.norm(offset))
    if r == 0:
        return centre
    u = offset / r
    with np.errstate(divide="ignore"):
        h = float(np.min(np.where(np.abs(u) > 1e-12, half / np.abs(u), np.inf)))
    return centre + (h + r) * u



# ---------------------------------------------------------------------------------------
# the scene in place of the env given
#: distractor scenes built on an env, by (categories, settings): wrappers made per episode
#: over one env (an evaluation sweep) share the scene instead of rebuilding it (seconds)
_SCENES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def distractor_scene(env: LiberoEnv, perturbation: P.Perturbation, *, scene_seed: int = 0, pool: int | None = None,
                     categories: Sequence[str] | None = None, cache: bool = True, **kwargs: Any) -> DistractorLiberoEnv:
    """The scene of ``env``'s task and settings with distractors: ``categories``, or
    ``max(pool, n)`` (default: n) categories chosen from the task's candidates by
    ``scene_seed``; ``kwargs`` go to :class:`DistractorLiberoEnv`. Cached per ``env`` when
    ``cache`` (built again if it was closed)."""
    if not isinstance(env, LiberoEnv):
        raise TypeError(f"{OBJECTS} rebuilds the scene: it needs a bare LiberoEnv, got {type(env).__name__}")
    p = perturbation
    if categories is None:
        k = max(int(pool or p.n), p.n)
        categories = P.make(OBJECTS, n=k).choose(distractor_candidates(env.bddl_file), seed=int(scene_seed))
    settings = dict(resolution=env.resolution, cameras=env.cameras, fast_visuals=env.fast_visuals,
                    max_episode_steps=env.max_episode_steps, settle_steps=env.settle_steps, **kwargs)
    settings.update({k: getattr(env, k) for k in ("physics", "msaa") if hasattr(env, k) and k not in kwargs})
    key = (tuple(categories), tuple(sorted((k, repr(v)) for k, v in settings.items())))
    scenes = _SCENES.setdefault(env, {}) if cache else {}
    scene = scenes.get(key)
    if scene is None or scene._rs is None:
        scene = DistractorLiberoEnv(env.suite, env.task_id, categories, p, render_every=env.render_every,
                                    lite=env.lite, **settings)
        scenes[key] = scene
    scene.perturbation = p
    return scene


def close_scenes(env: gym.Env) -> int:
    """Close the distractor scenes cached for ``env``; returns how many."""
    scenes = _SCENES.pop(env, {}) if isinstance(env, LiberoEnv) else {}
    for scene in scenes.values():
        scene.close()
    return len(scenes)


class AddDistractors(gym.Wrapper):
    """Put the scene with distractors (:func:`distractor_scene`) in place of a bare LIBERO env.

    ``unwrapped`` is the scene; the env given is not changed and stays ``source_env``: at each
    reset the scene follows its ``render_every`` and ``lite``. Each episode places n
    distractors drawn from the episode seed; ``info["distractors"]`` lists them at reset.
    :meth:`detach` closes a scene built for this wrapper alone (``cache=False``).

    Example (needs the LIBERO simulator):
        >>> import robustvla.envs as envs
        >>> from robustvla import perturbations as P
        >>> env = AddDistractors(envs.make("libero_spatial", task=0, resolution=64), P.make(OBJECTS))  # doctest: +SKIP
        >>> len(env.reset(seed=0, options={"init_state": 0})[1]["distractors"])  # doctest: +SKIP
        3
    """

    def __init__(self, env: LiberoEnv, perturbation: P.Perturbation, *, scene_seed: int = 0, pool: int | None = None,
                 categories: Sequence[str] | None = None, cache: bool = True, **kwargs: Any):
        if getattr(perturbation, "name", None) != OBJECTS:
            raise ValueError(f"AddDistractors takes an {OBJECTS} perturbation, got {perturbation!r}")
        scene = distractor_scene(env, perturbation, scene_seed=scene_seed, pool=pool, categories=categories,
                                 cache=cache, **kwargs)
        super().__init__(scene)
        self.source_env, self.perturbation, self.scene_seed = env, perturbation, int(scene_seed)
        self._owned = None if cache else scene

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        scene = self.env
        scene.render_every, scene.lite = self.source_env.render_every, self.source_env.lite
        scene.perturbation = self.perturbation  # the scene's reset starts its episode
        obs, info = scene.reset(seed=seed, options=options)
        info = dict(info)
        info["distractors"] = scene.last_placement.get("placed", [])
        return obs, info

    def describe_scene(self) -> dict[str, Any]:
        """What the scene holds: ``scene_seed`` and the distractor ``categories``."""
        return {"scene_seed": self.scene_seed, "categories": list(self.env.categories)}

    def detach(self) -> LiberoEnv:
        """Close a scene built for this wrapper alone; return the env given."""
        if self._owned is not None:
            self._owned.close()
            self._owned = None
        return self.source_env

    def close(self):
        """Close the env given and the distractor scenes built on it."""
        self.detach()
        close_scenes(self.source_env)
        self.source_env.close()


__all__ = ["OBJECTS", "PARK_X", "SUPPORT_BODIES", "AddDistractors", "DistractorLiberoEnv", "close_scenes",
           "distractor_scene"]
