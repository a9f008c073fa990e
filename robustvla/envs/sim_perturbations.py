"""The simulator side of the environment perturbations (paper appendix A.3) on LIBERO / MuJoCo.

The registry (:mod:`robustvla.perturbations.environment`) says *what* to do at each step
(``force_at``, ``choose`` / ``placements``, ``light_at``); this module does it on the
simulator. :class:`robustvla.envs.PerturbedEnv` drives these pieces; they can also be used
on their own:

- :class:`EndEffectorForce`: an external force on the end-effector body through MuJoCo's
  ``data.xfrc_applied``. robosuite runs ``control_timestep / model_timestep`` (here 25)
  physics substeps per control step and never clears ``xfrc_applied``, so a force set
  before ``env.step`` acts on every substep of that control step; it is cleared after.
- :class:`SceneLighting`: the scene lights (``model.light_pos/dir/diffuse/specular/
  ambient``) set from an intensity and a direction towards the light; the clean values
  are kept with the model and restored on request.
- :func:`sim_instability`: a NaN/inf state, a MuJoCo instability warning (``mjWARN_BADQACC``
  and friends, counted in ``data.warning``) or MuJoCo's automatic reset after one.
- :class:`DistractorLiberoEnv`: a LIBERO task rebuilt with extra objects from other LIBERO
  tasks (a generated BDDL file with more ``:objects``), LIBERO's 50 stored init states
  mapped onto the larger state, and the distractors placed at every reset, before the
  settle steps: seeded positions within ``radius`` of the target or the goal, on the
  table, clear of other objects and visible in the agent view (segmentation render).

Lighting choices where the paper is silent: every scene light takes the drawn direction
and keeps its distance to the workspace centre (a spot light is moved to
``centre + distance * u`` and points back along ``-u``, so the lit table stays in its
cone); its diffuse, specular and ambient colours are the clean ones times the intensity.
The camera headlight is left alone.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import logging
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robustvla.envs.libero_env import LiberoEnv, init_states
from robustvla.envs.libero_setup import CACHE_DIR, ensure_libero

log = logging.getLogger(__name__)

#: where generated BDDL files (tasks with distractors) are written
BDDL_CACHE = CACHE_DIR / "bddl_distractors"
#: categories too large to sit with two others within 15 cm of an object (measured collision
#: footprints: basket 17 x 16 cm, frying pan 36 x 20 cm, wooden tray 30 x 17 cm, plate ~20 cm)
LARGE_CATEGORIES = frozenset({"basket", "chefmate_8_frypan", "wooden_tray", "plate"})
#: arena bodies distractors may stand on (a table when the scene has one, else the floor)
SUPPORT_BODIES = ("table", "main_table", "kitchen_table", "coffee_table", "study_table", "living_room_table", "floor")
#: x (m) of the floor spot where unused distractors wait: behind every LIBERO agent-view camera
PARK_X = 2.0


# ---------------------------------------------------------------------------------------
# external force
class EndEffectorForce:
    """Push the robot's end-effector body with a world-frame force (N) for one control step.

    Example:
        >>> import numpy as np, robustvla.envs as envs
        >>> env = envs.make("libero_spatial", task=0, resolution=64, render_every=10**6)
        >>> _ = env.reset(seed=0, options={"init_state": 0})
        >>> push = EndEffectorForce(env)
        >>> push.set([200.0, 0.0, 0.0]); _ = env.step(np.zeros(7)); push.clear()
        >>> env.sim.data.xfrc_applied[push.body_id].tolist()
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """

    def __init__(self, env: LiberoEnv):
        self.env = env

    @property
    def body_id(self) -> int:
        robot = self.env.robosuite_env.robots[0]
        return int(self.env.sim.model.body_name2id(robot.robot_model.eef_name))

    def set(self, force: Sequence[float]) -> None:
        """Apply ``force`` (3,) at the end-effector body's centre of mass until :meth:`clear`."""
        xfrc = self.env.sim.data.xfrc_applied
        xfrc[self.body_id, :3] = np.asarray(force, dtype=np.float64)
        xfrc[self.body_id, 3:] = 0.0

    def clear(self) -> None:
        self.env.sim.data.xfrc_applied[self.body_id, :] = 0.0


# ---------------------------------------------------------------------------------------
# lighting
_LIGHT_FIELDS = ("light_pos", "light_dir", "light_diffuse", "light_specular", "light_ambient")
_SNAPSHOT_ATTR = "_robustvla_clean_lights"


class SceneLighting:
    """Set every scene light from (intensity, unit direction towards the light); restore them.

    The clean values are captured once per MuJoCo model and kept with it, so several
    wrappers over one env agree on what "clean" is.

    Example:
        >>> import numpy as np, robustvla.envs as envs
        >>> env = envs.make("libero_spatial", task=0, resolution=64)
        >>> _ = env.reset(seed=0, options={"init_state": 0})
        >>> lights = SceneLighting(env)
        >>> lights.set(2.0, np.array([0.5, 0.5, 0.7071]))
        >>> [round(float(v), 2) for v in env.sim.model.light_diffuse[0]]
        [1.6, 1.6, 1.6]
        >>> lights.restore(); [round(float(v), 2) for v in env.sim.model.light_diffuse[0]]
        [0.8, 0.8, 0.8]
    """

    def __init__(self, env: LiberoEnv):
        self.env = env

    @property
    def model(self):
        return self.env.sim.model

    def clean(self) -> dict[str, np.ndarray]:
        """The model's clean light values (captured the first time they are asked for)."""
        snap = getattr(self.model, _SNAPSHOT_ATTR, None)
        if snap is None:
            snap = {f: np.array(getattr(self.model, f), copy=True) for f in _LIGHT_FIELDS}
            setattr(self.model, _SNAPSHOT_ATTR, snap)
        return snap

    def centre(self) -> np.ndarray:
        return np.asarray(getattr(self.env.robosuite_env, "workspace_offset", (0.0, 0.0, 0.0)), dtype=np.float64)

    def set(self, intensity: float, direction: np.ndarray) -> None:
        clean, m = self.clean(), self.model
        u = np.asarray(direction, dtype=np.float64)
        u = u / np.linalg.norm(u)
        centre = self.centre()
        for i in range(m.nlight):
            dist = float(np.linalg.norm(clean["light_pos"][i] - centre))
            m.light_pos[i] = centre + dist * u
            m.light_dir[i] = -u
            m.light_diffuse[i] = clean["light_diffuse"][i] * intensity
            m.light_specular[i] = clean["light_specular"][i] * intensity
            m.light_ambient[i] = clean["light_ambient"][i] * intensity

    def is_clean(self) -> bool:
        snap = getattr(self.model, _SNAPSHOT_ATTR, None)
        return snap is None or all(np.array_equal(getattr(self.model, f), v) for f, v in snap.items())

    def current(self) -> dict[str, np.ndarray]:
        return {f: np.array(getattr(self.model, f), copy=True) for f in _LIGHT_FIELDS}

    def restore(self) -> None:
        """Put the clean values back (a no-op when the model was never changed)."""
        snap = getattr(self.model, _SNAPSHOT_ATTR, None)
        if snap is not None:
            for f, v in snap.items():
                getattr(self.model, f)[:] = v


# ---------------------------------------------------------------------------------------
# simulator instability
def _mj():
    import mujoco

    return mujoco


def warning_counts(sim) -> tuple[int, ...]:
    """How often MuJoCo flagged a bad qacc / qpos / qvel (``data.warning[...].number``)."""
    mj, d = _mj(), sim.data._data
    return tuple(int(d.warning[w].number) for w in (mj.mjtWarning.mjWARN_BADQACC, mj.mjtWarning.mjWARN_BADQPOS,
                                                    mj.mjtWarning.mjWARN_BADQVEL))


def sim_instability(sim, counts_before: tuple[int, ...] | None = None, time_before: float | None = None) -> str | None:
    """Why the simulation is unstable, or None.

    Unstable: non-finite qpos/qvel/qacc, a MuJoCo instability warning counted since
    ``counts_before``, or simulated time going backwards (MuJoCo resets the data itself
    after a bad acceleration, so the state then is finite but meaningless)."""
    d = sim.data._data
    if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(d.qacc).all()):
        return "non-finite state"
    now = warning_counts(sim)
    before = counts_before or (0, 0, 0)
    for name, a, b in zip(("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL"), now, before):
        if a > b:
            return name
    if time_before is not None and d.time < time_before:
        return "mujoco auto-reset"
    return None


@contextlib.contextmanager
def mujoco_warnings_to_log(sink: list[str] | None = None) -> Iterator[None]:
    """Route MuJoCo's warnings to ``logging`` (and ``sink``) instead of stdout and a
    ``MUJOCO_LOG.TXT`` in the working directory, for the duration of the block."""
    mj = _mj()
    previous = mj.get_mju_user_warning()

    def handler(msg: str) -> None:
        log.warning("MuJoCo: %s", msg)
        if sink is not None:
            sink.append(str(msg))

    mj.set_mju_user_warning(handler)
    try:
        yield
    finally:
        mj.set_mju_user_warning(previous)


# ---------------------------------------------------------------------------------------
# segmentation
def segmentation(sim, camera: str = "agentview", width: int = 128, height: int = 128) -> np.ndarray:
    """Geom id per pixel (-1: no geom) of ``camera``, in MuJoCo's (bottom-up) row order.

    robosuite's own ``render(segmentation=True)`` overflows under numpy 2; this decodes the
    id-colour frame with int32."""
    mj = _mj()
    ctx = sim._render_context_offscreen
    if ctx is None:
        raise RuntimeError("segmentation needs the env's offscreen render context")
    from robosuite.utils import binding_utils

    lock = getattr(binding_utils, "_MjSim_render_lock", contextlib.nullcontext())
    with lock:
        ctx.gl_ctx.make_current()  # another env may have rendered since (robosuite does not switch)
        ctx.render(width=width, height=height, camera_id=sim.model.camera_name2id(camera), segmentation=True)
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        mj.mjr_readPixels(rgb=rgb, depth=None, viewport=mj.MjrRect(0, 0, width, height), con=ctx.con)
    seg = rgb[..., 0].astype(np.int64) + (rgb[..., 1].astype(np.int64) << 8) + (rgb[..., 2].astype(np.int64) << 16)
    lut = np.full(ctx.scn.ngeom + 1, -1, dtype=np.int64)
    for i in range(ctx.scn.ngeom):
        g = ctx.scn.geoms[i]
        if g.segid != -1 and g.objtype == mj.mjtObj.mjOBJ_GEOM:
            lut[g.segid + 1] = g.objid
    seg[(seg < 0) | (seg > ctx.scn.ngeom)] = 0
    return lut[seg]


def project(sim, points: np.ndarray, camera: str = "agentview", resolution: int = 128) -> np.ndarray:
    """(row, col) of world points in ``camera``'s upright square image (pinhole model)."""
    m, d = sim.model, sim.data
    cid = m.camera_name2id(camera)
    f = 0.5 * resolution / np.tan(np.radians(float(m.cam_fovy[cid])) / 2)
    p = (np.atleast_2d(points) - d.cam_xpos[cid]) @ d.cam_xmat[cid].reshape(3, 3)
    depth = -p[:, 2]  # MuJoCo cameras look along -z, y up
    return np.stack([resolution / 2 - f * p[:, 1] / depth, resolution / 2 + f * p[:, 0] / depth], axis=1)


def visible_pixels(sim, body_ids: dict[str, int], camera: str = "agentview", resolution: int = 128) -> dict[str, int]:
    """Pixels of each named body's subtree (its root body id) seen by ``camera``."""
    m = sim.model._model
    geom_root = m.body_rootid[m.geom_bodyid]
    seg = segmentation(sim, camera, resolution, resolution).ravel()
    seg = seg[seg >= 0]
    roots = geom_root[seg]
    return {name: int((roots == m.body_rootid[b]).sum()) for name, b in body_ids.items()}


# ---------------------------------------------------------------------------------------
# distractor candidates and BDDL
def _objects_block(text: str) -> tuple[int, int]:
    """(start, end) of the ``(:objects ...)`` block of a BDDL text (end: its closing paren)."""
    start = text.find("(:objects")
    if start < 0:
        raise ValueError("no (:objects ...) block")
    depth = 0
    for i in range(start, len(text)):
        if text[i] == "(":
            depth += 1
        elif text[i] == ")":
            depth -= 1
            if depth == 0:
                return start, i
    raise ValueError("unbalanced (:objects ...) block")


def _object_categories(text: str) -> tuple[str, ...]:
    """The categories of a BDDL ``:objects`` block (``name1 name2 - category`` lines)."""
    start, end = _objects_block(text)
    tokens = text[start + len("(:objects"):end].split()
    return tuple(dict.fromkeys(tokens[i + 1].lower() for i, t in enumerate(tokens[:-1]) if t == "-"))


@functools.cache
def _task_categories() -> dict[str, tuple[str, ...]]:
    """bddl path -> the object categories of its ``:objects`` (every LIBERO task file)."""
    ensure_libero()
    from libero.libero import get_libero_path

    root = Path(get_libero_path("bddl_files"))
    return {str(p): _object_categories(p.read_text()) for p in sorted(root.glob("*/*.bddl"))}


def scene_categories(bddl_file: str | os.PathLike) -> set[str]:
    """Object and fixture categories of one task."""
    ensure_libero()
    from libero.libero.envs import bddl_utils

    p = bddl_utils.robosuite_parse_problem(str(bddl_file))
    return set(p["objects"]) | set(p["fixtures"])


def distractor_candidates(bddl_file: str | os.PathLike) -> list[str]:
    """Categories of movable objects of *other* LIBERO tasks that this task's scene lacks,
    registered in LIBERO's object registry, not too large (:data:`LARGE_CATEGORIES`)."""
    from libero.libero.envs.objects import get_object_dict

    registry = get_object_dict()
    here = scene_categories(bddl_file)
    others = {c for path, cats in _task_categories().items() if os.path.realpath(path) != os.path.realpath(bddl_file)
              for c in cats}
    return sorted(c for c in others if c in registry and c not in here and c not in LARGE_CATEGORIES)


def distractor_name(category: str) -> str:
    return f"{category}_distractor"


def write_distractor_bddl(bddl_file: str | os.PathLike, categories: Sequence[str],
                          cache_dir: str | os.PathLike | None = None) -> Path:
    """A copy of ``bddl_file`` whose ``:objects`` also lists one ``<category>_distractor``
    per category (no ``:init`` entry: they are placed by :class:`DistractorLiberoEnv`).
    Written once into ``cache_dir`` under a name derived from its content."""
    text = Path(bddl_file).read_text()
    _, end = _objects_block(text)
    lines = "".join(f"    {distractor_name(c)} - {c}\n" for c in categories)
    body = text[:end].rstrip() + "\n" + lines + "  " + text[end:]
    digest = hashlib.sha1(body.encode()).hexdigest()[:12]
    out_dir = Path(cache_dir) if cache_dir is not None else BDDL_CACHE
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{Path(bddl_file).stem[:80]}__{digest}.bddl"
    if not out.exists():
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(body)
        os.replace(tmp, out)
    return out


# ---------------------------------------------------------------------------------------
# the scene with distractors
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

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("environment/irrelevant_objects")
        >>> env = DistractorLiberoEnv("libero_spatial", 0, ["ketchup", "milk", "butter"], p,
        ...                           resolution=64)
        >>> _ = env.reset(seed=0, options={"init_state": 0})
        >>> sorted(d["category"] for d in env.last_placement["placed"])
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
        task_bddl = _task_bddl(suite, task)
        clash = sorted(set(categories) & scene_categories(task_bddl))
        if clash:
            raise ValueError(f"categories {clash} are already in the scene of {suite} task {task}")
        self.perturbation = perturbation
        self.categories = tuple(categories)
        self.distractors = {distractor_name(c): c for c in categories}
        self.gap, self.clearance, self.frame_margin = float(gap), float(clearance), float(frame_margin)
        self.min_pixels, self.check_resolution, self.max_attempts = int(min_pixels), int(check_resolution), int(max_attempts)
        self.last_placement: dict[str, Any] = {}
        super().__init__(suite=suite, task=task, bddl_file=str(write_distractor_bddl(task_bddl, categories)), **kwargs)
        self.source_bddl_file = task_bddl
        self._prepare()

    # ---------------------------------------------------------------- set-up
    def _prepare(self) -> None:
        rs, m = self.robosuite_env, self.sim.model._model
        mj = _mj()
        self._root = {n: int(m.body_rootid[rs.obj_body_id[n]]) for n in self.distractors}
        self._coll_geoms = {n: self._collision_geoms(r) for n, r in self._root.items()}
        names = {m.body(b).name for b in range(m.nbody)}
        tables = [s for s in SUPPORT_BODIES if s in names and s != "floor"]
        support = tables or (["floor"] if "floor" in names else [])
        # support: the bodies (with their sub-bodies) distractors may stand on; the world if none
        roots = {int(m.body_rootid[mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, s)]) for s in support} or {0}
        self._support = {b for b in range(m.nbody) if int(m.body_rootid[b]) in roots} | ({0} if roots == {0} else set())
        # extents of each distractor (axis-aligned box relative to its root body position) at
        # its default orientation, and the floor height where unused ones are parked
        data = mj.MjData(m)
        mj.mj_forward(m, data)
        self._extent = {}
        for n, r in self._root.items():
            pts = _geom_box_corners(m, data, self._coll_geoms[n])
            self._extent[n] = (pts.min(0) - data.xpos[r], pts.max(0) - data.xpos[r])
        geomid = np.zeros(1, dtype=np.int32)
        dist = mj.mj_ray(m, data, np.array([PARK_X, 0.0, 3.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        self._park_z = 3.0 - dist if dist >= 0 else 0.0
        adr = {n: int(m.jnt_qposadr[m.joint(self._joint(n)).id]) for n in self.distractors}
        self._quat0 = {n: np.array(m.qpos0[a + 3:a + 7]) for n, a in adr.items()}
        # LIBERO's stored init states, mapped onto this model (distractor joints parked)
        self._init_states = self._map_states(np.asarray(init_states(self.suite, self.task_id)))

    def _collision_geoms(self, root: int) -> np.ndarray:
        m = self.sim.model._model
        geoms = np.flatnonzero(m.body_rootid[m.geom_bodyid] == root)
        coll = geoms[(m.geom_contype[geoms] != 0) | (m.geom_conaffinity[geoms] != 0)]
        return coll if len(coll) else geoms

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
            pts = _geom_box_corners(m, d, self._collision_geoms(int(m.body_rootid[rs.obj_body_id[name]])))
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
        mj = _mj()
        m, d = self.sim.model._model, self.sim.data._data
        lo, hi = self._extent[name]
        # 1. footprint on the support: rays down at the centre and the 4 corners hit only it
        top = float(np.max(d.xpos[:, 2])) + 0.5
        surface = []
        geomid = np.zeros(1, dtype=np.int32)
        for dx, dy in ((0, 0), (lo[0], lo[1]), (lo[0], hi[1]), (hi[0], lo[1]), (hi[0], hi[1])):
            dist = mj.mj_ray(m, d, np.array([xy[0] + dx, xy[1] + dy, top]), np.array([0.0, 0.0, -1.0]),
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
            mj.mj_forward(m, d)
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
            mj.mj_forward(m, d)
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


def distance_to_box(xy: np.ndarray, box: np.ndarray) -> float:
    """Distance (m) from an xy point to an axis-aligned xy box (0 inside)."""
    gap = np.maximum(np.maximum(box[0] - xy[:2], xy[:2] - box[1]), 0.0)
    return float(np.linalg.norm(gap))


def _task_bddl(suite: str, task: int) -> str:
    from robustvla.envs.libero_env import get_suite

    ensure_libero()
    from libero.libero import get_libero_path

    t = get_suite(suite).get_task(int(task))
    return os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)


def _geom_box_corners(m, d, geoms: np.ndarray) -> np.ndarray:
    """World corners of the geoms' local bounding boxes (``geom_aabb``), (8 * len, 3)."""
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3)
    pts = []
    for g in geoms:
        c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        R = d.geom_xmat[g].reshape(3, 3)
        pts.append(d.geom_xpos[g] + (c + signs * h) @ R.T)
    return np.concatenate(pts) if pts else np.zeros((1, 3))


__all__ = [
    "BDDL_CACHE", "DistractorLiberoEnv", "EndEffectorForce", "LARGE_CATEGORIES", "SceneLighting",
    "distance_to_box", "distractor_candidates", "distractor_name", "project", "mujoco_warnings_to_log", "scene_categories", "segmentation",
    "sim_instability", "visible_pixels", "warning_counts", "write_distractor_bddl",
]
