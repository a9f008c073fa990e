"""The simulated Fairino FR5 twin of the paper's real-robot tasks (Sec. 5.3) as a gymnasium env.

The same contract as :class:`robustvla.envs.LiberoEnv`:

- observation ``pixels/image`` (the external ZED2-like camera) and ``pixels/image2`` (the wrist
  camera), uint8 HxWx3, upright as a camera sees them; ``agent_pos``, the 8-d state
  ``[eef_pos(3), eef_axis_angle(3), finger_qpos(2)]`` as LIBERO's (grip site, world frame;
  axis-angle by robosuite's ``quat2axisangle`` convention; finger positions ``(+s, -s)`` in m,
  ``s`` in 0..0.025), read from the joint readings (a calibration bias shows in it); ``task``,
  the instruction;
- action: 7-d ``[dx, dy, dz, droll, dpitch, dyaw, gripper]`` in [-1, 1]: the grip site's delta
  (1.0 = 5 cm, 0.5 rad; world frame) through differential IK
  (:mod:`~robustvla.envs.fr5.controller`), gripper -1 open / +1 close; 20 Hz control, 25
  physics steps of 2 ms each;
- ``info["success"]`` from the task's geometric predicate (:mod:`~robustvla.envs.fr5.tasks`);
  ``terminated`` on success, ``truncated`` at ``max_episode_steps`` (300);
- ``reset(seed=s)`` draws the placement (and task 1's colours) from the env's generator seeded
  by ``s``; ``options={"init_state": k}`` (k in 0..49) takes evaluation placement k instead, a
  fixed draw per (task, k), like LIBERO's 50 stored init states; after every reset 5 no-op
  settle steps;
- images are rendered (EGL: set ``MUJOCO_GL=egl``) only on steps where
  ``step_count % render_every == 0``; in between ``pixels`` repeats copies of the last frames and
  ``info["rendered"]`` is False. ``lite=True`` turns shadows and reflections off, ``msaa=False``
  multisampling; ``fast_visuals`` and ``physics`` are accepted for the LIBERO signature (the
  scene is primitives already; there is one control loop).

Placement (seeded): the moved object and the plate stand on the table at x in [0.33, 0.58] m,
y in [-0.20, 0.20] m (robot base at the origin), yaw uniform, footprints at least 4 cm apart;
the cup of task 3 starts at least 6 cm beyond the "next to" band.

Example:
    >>> env = FR5Env(task=0, resolution=64)
    >>> obs, info = env.reset(seed=0)
    >>> obs["pixels"]["image"].shape, obs["agent_pos"].shape, obs["task"]
    ((64, 64, 3), (8,), 'pick up the blue bowl on the blue plate')
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> info["success"], obs in env.observation_space
    (False, True)
"""

from __future__ import annotations

import atexit
import math
import time
import weakref
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from robustvla.envs.camera_env import NOOP_ACTION, SimCameraEnv
from robustvla.envs.fr5 import model as M
from robustvla.envs.fr5.controller import CONTROL_DT, HOME, DiffIKController
from robustvla.envs.fr5.objects import CLUTTER, OBJECTS, footprint_radius
from robustvla.envs.fr5.tasks import MAX_STEPS, PALETTE, TASKS, next_to_plate, on_plate, task_index
from robustvla.envs.libero_env import PHYSICS, instruction_space

CAMERAS = {"image": "zed2", "image2": "wrist"}  # lerobot key -> MuJoCo camera
SETTLE_STEPS = 5
POS_SCALE, ROT_SCALE = 0.05, 0.5  # m and rad per unit action
N_INIT_STATES = 50
PLACE_X, PLACE_Y = (0.33, 0.58), (-0.20, 0.20)
PLACE_GAP = 0.04  # m between footprints
EVAL_PLACEMENT_KEY = 0x46523500  # generator key of the evaluation placements ("FR5")


#: envs with a renderer, closed at exit before EGL is torn down (the hook is registered after the
#: first GL context, so it runs before the EGL display's own exit hook)
_LIVE: weakref.WeakSet = weakref.WeakSet()


def _close_renderers() -> None:
    for env in list(_LIVE):
        env.close()


def quat_to_axis_angle(quat_xyzw: np.ndarray) -> np.ndarray:
    """robosuite's ``quat2axisangle`` (the LIBERO state's convention), in numpy: the same
    formula as :func:`robustvla.envs.libero_env.quat_to_axis_angle` without importing robosuite
    (slow to import, and the FR5 twin needs nothing else of it)."""
    q = np.array(quat_xyzw, dtype=np.float64)
    w = min(1.0, max(-1.0, q[3]))
    den = math.sqrt(1.0 - w * w)
    if math.isclose(den, 0.0):
        return np.zeros(3)
    return q[:3] * 2.0 * math.acos(w) / den


class FR5Env(SimCameraEnv, gym.Env):
    """One FR5 task (0..3) as a gymnasium env; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: int | str = 0,
        resolution: int = 128,
        cameras: tuple[str, ...] = ("image", "image2"),
        render_every: int = 1,
        lite: bool = False,
        fast_visuals: bool = False,
        max_episode_steps: int | None = None,
        settle_steps: int = SETTLE_STEPS,
        physics: str = "lean",
        msaa: bool = True,
    ):
        super().__init__()
        self.task_id = task_index(task)
        if not 16 <= int(resolution) <= 1024:
            raise ValueError(f"resolution must be between 16 and 1024 pixels, got {resolution}")
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"unknown cameras {unknown}; valid cameras: {list(CAMERAS)}")
        if int(render_every) < 1:
            raise ValueError(f"render_every must be >= 1, got {render_every}")
        if physics not in PHYSICS:
            raise ValueError(f"unknown physics {physics!r}; valid: {list(PHYSICS)}")
        self.suite = "fr5"
        self.spec_task = TASKS[self.task_id]
        self.task_name = self.spec_task.name
        self.instruction = self.spec_task.instruction
        self.resolution, self.cameras = int(resolution), tuple(cameras)
        self.render_every, self.lite, self.fast_visuals, self.msaa = int(render_every), bool(lite), bool(fast_visuals), bool(msaa)
        self.physics = physics
        self.settle_steps = int(settle_steps)
        self.max_episode_steps = int(max_episode_steps or MAX_STEPS)
        self.render_mode = "rgb_array"

        self.model = mujoco.MjModel.from_xml_string(M.scene_xml(self.spec_task))
        self.data = mujoco.MjData(self.model)
        self._offsamples = int(self.model.vis.quality.offsamples)
        self.model.vis.quality.offsamples = self._offsamples if self.msaa else 0
        self.controller = DiffIKController(self.model)
        self.n_substeps = int(round(CONTROL_DT / self.model.opt.timestep))
        m = self.model
        self._tcp = m.site("tcp").id
        self._gripper_act = m.actuator("gripper").id
        self._arm_act = np.array([m.actuator(f"a{i + 1}").id for i in range(6)])
        self._finger_qpos = np.array([m.joint("finger_left").qposadr[0], m.joint("finger_right").qposadr[0]])
        self._finger_geoms = np.array([m.geom("finger_left_pad").id, m.geom("finger_right_pad").id])
        self.object_names = tuple(name for name, _, _ in self.spec_task.objects)
        self.clutter_names = tuple(f"clutter_{n}" for n in CLUTTER)
        self._body = {n: m.body(n).id for n in self.object_names + self.clutter_names}
        self._clean_rgba = np.array(m.geom_rgba)
        self.colors: dict[str, str] = {}
        #: called as ``hook(env)`` at every reset once the objects are placed, before the settle
        #: steps (the clutter perturbation places its objects there)
        self.reset_hooks: list = []

        image_space = spaces.Box(0, 255, (self.resolution, self.resolution, 3), np.uint8)
        self.observation_space = spaces.Dict({
            "pixels": spaces.Dict({c: image_space for c in self.cameras}),
            "agent_pos": spaces.Box(-np.inf, np.inf, (8,), np.float32),
            "task": instruction_space(),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)
        self._renderer: mujoco.Renderer | None = None
        self._frames: dict[str, np.ndarray] | None = None
        self._gripper_target = M.FINGER_TRAVEL
        self._arm_ctrl = np.array(HOME)
        self.timers = {"physics_seconds": 0.0, "render_seconds": 0.0}
        self.step_count = 0
        self.init_state_index: int | None = None

    # ------------------------------------------------------------------ scene
    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation (3, 3) of object ``name``'s frame (its base centre)."""
        b = self._body[name]
        return np.array(self.data.xpos[b]), np.array(self.data.xmat[b]).reshape(3, 3)

    def object_positions(self) -> dict[str, np.ndarray]:
        """World positions of the task's objects (for recordings and experts)."""
        return {n: self.body_pose(n)[0] for n in self.object_names}

    def _joint_adr(self, name: str) -> tuple[int, int]:
        j = self.model.joint(f"{name}_joint")
        return int(j.qposadr[0]), int(j.dofadr[0])

    def place_object(self, name: str, position, yaw: float | None = None) -> None:
        """Put object ``name``'s base centre at ``position`` (world, m), upright with ``yaw`` (rad;
        None keeps its orientation), at rest."""
        if name not in self._body:
            raise ValueError(f"unknown object {name!r}; objects: {sorted(self._body)}")
        qa, da = self._joint_adr(name)
        self.data.qpos[qa:qa + 3] = np.asarray(position, dtype=np.float64)
        if yaw is not None:
            self.data.qpos[qa + 3:qa + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        self.data.qvel[da:da + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    teleport_object = place_object

    def _sample_placement(self, rng: np.random.Generator) -> dict[str, tuple[float, float, float]]:
        """(x, y, yaw) of each task object, footprints apart; the moved object not yet at its goal."""
        spec = self.spec_task
        radii = {n: footprint_radius(OBJECTS[s]) for n, s, _ in spec.objects}
        for _ in range(1000):
            out: dict[str, tuple[float, float, float]] = {}
            for n in self.object_names:
                out[n] = (float(rng.uniform(*PLACE_X)), float(rng.uniform(*PLACE_Y)), float(rng.uniform(-math.pi, math.pi)))
            ok = all(math.dist(out[a][:2], out[b][:2]) >= radii[a] + radii[b] + PLACE_GAP
                     for i, a in enumerate(self.object_names) for b in self.object_names[i + 1:])
            if ok and spec.relation == "next_to":
                reach = OBJECTS["plate"].radius + OBJECTS["cup"].radius
                ok = math.dist(out[spec.moved][:2], out[spec.target][:2]) >= reach + 0.08 + 0.06
            if ok:
                return out
        raise RuntimeError("no placement found in 1000 draws")  # cannot happen with these bounds

    def _sample_colors(self, rng: np.random.Generator) -> None:
        mask = np.isin(self.model.geom_bodyid, [self._body[n] for n in self.object_names])
        self.model.geom_rgba[mask] = self._clean_rgba[mask]
        self.colors = {}
        if not self.spec_task.random_colors:
            return
        names = list(PALETTE)
        picks = rng.choice(len(names), size=len(self.object_names), replace=False)
        for obj, k in zip(self.object_names, picks, strict=True):
            self.colors[obj] = names[int(k)]
            self.set_object_rgba(obj, PALETTE[names[int(k)]])

    def set_object_rgba(self, name: str, rgba) -> None:
        """Colour every geom of object ``name``."""
        b = self._body[name]
        self.model.geom_rgba[self.model.geom_bodyid == b] = np.asarray(rgba, dtype=np.float32)

    def park_clutter(self) -> None:
        """Put every clutter object back on its floor spot, out of sight, in its clean colour."""
        for k, name in enumerate(self.clutter_names):
            self.place_object(name, (M.CLUTTER_PARK_X + 0.3 * k, 0.0, M.FLOOR_Z), yaw=0.0)
            b = self._body[name]
            self.model.geom_rgba[self.model.geom_bodyid == b] = self._clean_rgba[self.model.geom_bodyid == b]

    def held(self, name: str) -> bool:
        """Whether a finger touches object ``name``."""
        d = self.data
        if d.ncon == 0:
            return False
        g1, g2 = d.contact.geom1[:d.ncon], d.contact.geom2[:d.ncon]
        b = self._body[name]
        gb = self.model.geom_bodyid
        fingers = np.isin(g1, self._finger_geoms) & (gb[g2] == b) | np.isin(g2, self._finger_geoms) & (gb[g1] == b)
        return bool(fingers.any())

    def check_success(self) -> bool:
        spec = self.spec_task
        pos, R = self.body_pose(spec.moved)
        target, _ = self.body_pose(spec.target)
        held = self.held(spec.moved)
        if spec.relation == "on":
            return on_plate(pos, R, target, held)
        return next_to_plate(pos, R, target, M.TABLE_TOP, held)

    # ------------------------------------------------------------------ state
    def get_sim_state(self) -> np.ndarray:
        """Flattened MuJoCo state (time, qpos, qvel), as LIBERO stores init states."""
        return np.concatenate([[self.data.time], self.data.qpos, self.data.qvel])

    def set_sim_state(self, state: np.ndarray) -> None:
        """Restore a flattened state (forward kinematics included); the controller re-bases on it."""
        state = np.asarray(state, dtype=np.float64)
        nq, nv = self.model.nq, self.model.nv
        if state.shape != (1 + nq + nv,):
            raise ValueError(f"expected a state of {1 + nq + nv} values, got shape {state.shape}")
        self.data.time = state[0]
        self.data.qpos[:] = state[1:1 + nq]
        self.data.qvel[:] = state[1 + nq:]
        mujoco.mj_forward(self.model, self.data)
        self.controller.reset(self.data)
        self._arm_ctrl = np.array(self.data.qpos[self.controller.qpos_adr])
        self.data.ctrl[self._arm_act] = self._arm_ctrl

    def get_scene_layout(self) -> dict[str, np.ndarray]:
        """What the flattened state does not carry: the objects' colours (``geom_rgba``)."""
        return {"body_pos": np.array(self.model.body_pos), "body_quat": np.array(self.model.body_quat),
                "geom_rgba": np.array(self.model.geom_rgba)}

    def set_scene_layout(self, layout: dict[str, np.ndarray]) -> None:
        for key, field in (("body_pos", self.model.body_pos), ("body_quat", self.model.body_quat), ("geom_rgba", self.model.geom_rgba)):
            if key in layout:
                value = np.asarray(layout[key])
                if value.shape != field.shape:
                    raise ValueError(f"layout {key} has shape {value.shape}, this scene {field.shape}")
                field[:] = value
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ observing
    def eef_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The grip site's true world position and rotation (what the expert reads)."""
        return np.array(self.data.site_xpos[self._tcp]), np.array(self.data.site_xmat[self._tcp]).reshape(3, 3)

    def finger_opening(self) -> float:
        """One finger's travel from closed (m, 0..0.025): half the gap between the pads."""
        return float(self.data.qpos[self._finger_qpos[0]])

    def agent_pos(self) -> np.ndarray:
        """8-d state from the joint readings: grip-site position, axis-angle, finger positions."""
        pos, R = self.controller.site_pose(self.controller.readings(self.data))
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, R.reshape(-1))  # w, x, y, z
        s = self.data.qpos[self._finger_qpos]
        return np.concatenate([pos, quat_to_axis_angle(np.r_[quat[1:], quat[0]]), [s[0], -s[1]]]).astype(np.float32)

    def render_cameras(self) -> dict[str, np.ndarray]:
        """Render every camera at the current state: upright uint8 HxWx3."""
        t0 = time.perf_counter()
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.resolution, self.resolution)
            if not _LIVE:
                atexit.unregister(_close_renderers)
                atexit.register(_close_renderers)
            _LIVE.add(self)
        mujoco.mj_forward(self.model, self.data)
        r = self._renderer
        out = {}
        for key in self.cameras:
            r.update_scene(self.data, camera=CAMERAS[key])
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0 if self.lite else 1
            r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0 if self.lite else 1
            out[key] = np.array(r.render())
        self.timers["render_seconds"] += time.perf_counter() - t0
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new placement: from the env's generator (seeded by ``seed``), or evaluation
        placement ``options["init_state"]`` (0..49)."""
        super().reset(seed=seed)
        init_state = self._init_state_option(options)
        if init_state is not None:
            if not isinstance(init_state, (int, np.integer)) or not 0 <= int(init_state) < N_INIT_STATES:
                raise ValueError(f"init_state must be in 0..{N_INIT_STATES - 1}, got {init_state}")
            rng = np.random.default_rng([EVAL_PLACEMENT_KEY, self.task_id, int(init_state)])
        else:
            rng = self.np_random
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.controller.qpos_adr] = HOME
        self.data.qpos[self._finger_qpos] = M.FINGER_TRAVEL
        self._sample_colors(rng)
        self.park_clutter()
        for name, (x, y, yaw) in self._sample_placement(rng).items():
            self.place_object(name, (x, y, M.TABLE_TOP), yaw)
        for hook in self.reset_hooks:
            hook(self)
        self.restart_controller()
        return self._settled_reset(init_state)

    def restart_controller(self) -> None:
        """Re-base the controller on the current joints (after placing things by state)."""
        mujoco.mj_forward(self.model, self.data)
        self.controller.reset(self.data)
        self._arm_ctrl = np.clip(self.controller.q_ref - self.controller.bias, self.controller.lo, self.controller.hi)
        self._gripper_target = float(self.data.qpos[self._finger_qpos[0]])
        self.data.ctrl[self._arm_act] = self._arm_ctrl
        self.data.ctrl[self._gripper_act] = self._gripper_target
        self.data.qacc_warmstart[:] = 0

    def _control_step(self, action: np.ndarray) -> None:
        """One 20 Hz control step: IK to joint targets, ramped over the physics substeps."""
        delta = np.concatenate([action[:3] * POS_SCALE, action[3:6] * ROT_SCALE])
        start, goal = self._arm_ctrl, self.controller.step(self.data, delta)
        finger_goal = M.FINGER_TRAVEL * (1.0 - float(action[6])) / 2.0
        finger_step = M.GRIPPER_SPEED * self.model.opt.timestep
        for k in range(1, self.n_substeps + 1):
            self.data.ctrl[self._arm_act] = start + (goal - start) * (k / self.n_substeps)
            self._gripper_target += float(np.clip(finger_goal - self._gripper_target, -finger_step, finger_step))
            self.data.ctrl[self._gripper_act] = self._gripper_target
            mujoco.mj_step(self.model, self.data)
        self._arm_ctrl = goal

    def render_segmentation(self, key: str = "image") -> np.ndarray:
        """Geom id per pixel (-1: no geom) of camera ``key`` at the current state, upright like
        :meth:`render_cameras` (the segmentation stand-in of BYOVLA reads it)."""
        if key not in CAMERAS:
            raise ValueError(f"unknown camera {key!r}; valid cameras: {list(CAMERAS)}")
        if getattr(self, "_seg_renderer", None) is None:
            if self._renderer is None:
                self.render_cameras()  # makes the first renderer, which registers the exit hook that closes both
            self._seg_renderer = mujoco.Renderer(self.model, self.resolution, self.resolution)
            self._seg_renderer.enable_segmentation_rendering()
        mujoco.mj_forward(self.model, self.data)
        self._seg_renderer.update_scene(self.data, camera=CAMERAS[key])
        seg = np.array(self._seg_renderer.render())  # (H, W, 2): object id, object type
        return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int64)

    def close(self):
        for attr in ("_renderer", "_seg_renderer"):
            r = getattr(self, attr, None)
            if r is not None:
                r.close()
                setattr(self, attr, None)


__all__ = ["CAMERAS", "FR5Env", "N_INIT_STATES", "NOOP_ACTION", "POS_SCALE", "ROT_SCALE"]
