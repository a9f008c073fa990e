"""LIBERO tasks as gymnasium environments, with a fast path for CPU rendering.

Conventions follow lerobot's own LIBERO env (``lerobot/envs/libero.py`` and its
``LiberoProcessorStep``), so a policy trained on lerobot's LIBERO datasets sees what it was
trained on:

- images ``pixels/image`` (agent view) and ``pixels/image2`` (wrist), uint8 HxWx3, rotated
  180 degrees from MuJoCo's OpenGL frame buffer (the HuggingFaceVLA/libero orientation);
- ``agent_pos``: the 8-d state ``[eef_pos(3), eef_axis_angle(3), gripper_qpos(2)]``;
- 7-d OSC_POSE delta action in [-1, 1] (last entry: gripper, -1 open / +1 close);
- after every reset 10 no-op settle steps; episode limits 280/280/300/520 steps for
  libero_spatial / object / goal / 10.

Every observation matches ``observation_space``. Fast path (on this CPU rendering
dominates): images are rendered only on steps where ``step_count % render_every == 0``; on
the other steps ``pixels`` repeats the last rendered frames (copies) and ``info["rendered"]``
is False, so a policy that needs fresh images queries on rendered steps (``render_every``
equal to the actions it executes per query, as the evaluation does). ``lite=True`` turns
shadows and reflections off; ``fast_visuals=True`` swaps the heaviest visual meshes for decimated copies
(:mod:`robustvla.envs.fast_visuals`); ``msaa=False`` renders without the offscreen buffer's
multisampling (MuJoCo's ``vis.quality.offsamples``, 4 by default); resets never reload the
model (``hard_reset=False``).

Physics: ``physics="lean"`` steps with :class:`robustvla.envs.lean_physics.LeanStepper`
(robosuite's control step with one forward per substep instead of three; the same states,
bit for bit), ``physics="robosuite"`` with robosuite's own ``env.step``.

Example:
    >>> import robustvla.envs as envs
    >>> env = envs.make("libero_spatial", task=0, resolution=64)
    >>> obs, info = env.reset(seed=0, options={"init_state": 0})
    >>> obs["pixels"]["image"].shape, obs["agent_pos"].shape
    ((64, 64, 3), (8,))
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> info["success"]
    False
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import time
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from robustvla.envs.camera_env import SimCameraEnv
from robustvla.envs.fast_visuals import simplify_visual_meshes
from robustvla.envs.libero_setup import ensure_libero

SUITE_MAX_STEPS = {"libero_spatial": 280, "libero_object": 280, "libero_goal": 300, "libero_10": 520, "libero_90": 400}
CAMERAS = {"image": "agentview", "image2": "robot0_eye_in_hand"}  # lerobot key -> MuJoCo camera
SETTLE_STEPS = 10
MAX_INSTRUCTION_LEN = 512
PHYSICS = ("lean", "robosuite")  # control loops: robustvla's lean one, robosuite's own


def check_physics(physics: str) -> str:
    """Raise ``ValueError`` naming the valid loops when ``physics`` is not one of them."""
    if physics not in PHYSICS:
        raise ValueError(f"unknown physics {physics!r}; valid: {list(PHYSICS)}")
    return physics


@functools.cache
def _benchmarks() -> dict:
    ensure_libero()
    from libero.libero import benchmark  # imported after ensure_libero(): libero reads its config when imported

    return benchmark.get_benchmark_dict()


def suites() -> list[str]:
    """The LIBERO suites that can be built (``libero_spatial``, ``libero_object``, ...)."""
    return sorted(_benchmarks())


@functools.cache
def get_suite(name: str):
    """The LIBERO benchmark object of suite ``name``; unknown names list the valid ones."""
    bench = _benchmarks()
    if name not in bench:
        raise ValueError(f"unknown LIBERO suite {name!r}; valid suites: {', '.join(sorted(bench))}")
    with contextlib.redirect_stdout(io.StringIO()):  # LIBERO prints its task order
        return bench[name]()


def num_tasks(suite: str) -> int:
    return get_suite(suite).n_tasks


def check_task(suite: str, task: int) -> None:
    """Raise ``ValueError`` naming the valid task ids when ``task`` is not one of ``suite``'s."""
    n = num_tasks(suite)
    if not isinstance(task, (int, np.integer)) or not 0 <= int(task) < n:
        raise ValueError(f"unknown task {task!r} of {suite}; valid task ids: 0..{n - 1}")


def task_instruction(suite: str, task: int) -> str:
    check_task(suite, task)
    return get_suite(suite).get_task(int(task)).language


def init_states(suite: str, task: int) -> np.ndarray:
    """LIBERO's 50 stored evaluation init states of a task (flattened MuJoCo states)."""
    check_task(suite, task)
    return np.asarray(get_suite(suite).get_task_init_states(int(task)))


def quat_to_axis_angle(quat_xyzw: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) to axis-angle (3,) by robosuite's ``quat2axisangle``: the
    LIBERO state's convention (angle ``2 acos(w)`` in [0, 2 pi], the quaternion's sign kept)."""
    from robosuite.utils.transform_utils import quat2axisangle  # robosuite is slow to import

    return quat2axisangle(np.array(quat_xyzw, dtype=np.float64))  # a copy: it clips w in place


def instruction_space() -> spaces.Text:
    """The space of a task instruction (``obs["task"]``): LIBERO's characters, at most
    :data:`MAX_INSTRUCTION_LEN` of them."""
    return spaces.Text(MAX_INSTRUCTION_LEN, charset=_CHARSET)


class LiberoEnv(SimCameraEnv, gym.Env):
    """One LIBERO task (suite, task id) as a gymnasium env; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        suite: str = "libero_spatial",
        task: int = 0,
        resolution: int = 128,
        cameras: tuple[str, ...] = ("image", "image2"),
        render_every: int = 1,
        lite: bool = False,
        fast_visuals: bool = False,
        max_episode_steps: int | None = None,
        settle_steps: int = SETTLE_STEPS,
        bddl_file: str | None = None,
        physics: str = "lean",
        msaa: bool = True,
    ):
        super().__init__()
        check_task(suite, task)
        if not 16 <= int(resolution) <= 1024:
            raise ValueError(f"resolution must be between 16 and 1024 pixels, got {resolution}")
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"unknown cameras {unknown}; valid cameras: {list(CAMERAS)}")
        if int(render_every) < 1:
            raise ValueError(f"render_every must be >= 1, got {render_every}")
        self.physics = check_physics(physics)
        self.msaa = bool(msaa)
        self.suite, self.task_id = suite, int(task)
        self.resolution, self.cameras = int(resolution), tuple(cameras)
        self.render_every, self.lite, self.fast_visuals = int(render_every), bool(lite), bool(fast_visuals)
        self.settle_steps = int(settle_steps)
        self.max_episode_steps = int(max_episode_steps or SUITE_MAX_STEPS.get(suite, 500))
        self.render_mode = "rgb_array"

        task_obj = get_suite(suite).get_task(self.task_id)
        self.task_name = task_obj.name
        self.instruction = task_obj.language
        from libero.libero import get_libero_path  # libero reads its config when imported: after get_suite ran ensure_libero()

        # bddl_file: an alternative scene description for the task (e.g. with distractors added)
        self.bddl_file = str(bddl_file) if bddl_file is not None else os.path.join(get_libero_path("bddl_files"), task_obj.problem_folder, task_obj.bddl_file)
        self._init_states = None

        image_space = spaces.Box(0, 255, (self.resolution, self.resolution, 3), np.uint8)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({c: image_space for c in self.cameras}),
                "agent_pos": spaces.Box(-np.inf, np.inf, (8,), np.float32),
                "task": instruction_space(),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)
        self._rs = self._build()
        self.timers = {"physics_seconds": 0.0, "render_seconds": 0.0}  # this episode's, reset by reset()
        self.step_count = 0
        self.init_state_index: int | None = None

    # ------------------------------------------------------------------ building
    def _build(self):
        from libero.libero.envs.env_wrapper import ControlEnv  # heavy: robosuite

        # LIBERO's OffScreenRenderEnv, but its render context made once, on the final simulator:
        # robosuite makes one at each (re)build of the sim that renders offscreen, and making one
        # uploads every texture to the (software) GL, 1.3 s of a 3.7 s build at fast visuals,
        # whose first sim is thrown away at once for the one with simplified meshes
        env = ControlEnv(
            bddl_file_name=self.bddl_file,
            has_renderer=False,
            has_offscreen_renderer=False,  # turned on below, before the sim that stays is reset
            camera_heights=self.resolution,
            camera_widths=self.resolution,
            camera_names=[CAMERAS[c] for c in self.cameras],
            use_camera_obs=False,  # we render ourselves, only when needed
            hard_reset=False,
            ignore_done=True,  # episode limits are ours
            horizon=10**6,
        )
        env.env.has_offscreen_renderer = True
        if self.fast_visuals:
            env.env.set_xml_processor(simplify_visual_meshes)
            env.env.reset_from_xml_string(env.env.model.get_xml())
        env.reset()
        self._offsamples = int(env.env.sim.model._model.vis.quality.offsamples)  # the model's own MSAA
        self._lean = None
        if self.physics == "lean":
            self._lean = self._lean_stepper(env.env)  # fails here on a set-up it cannot step
        self._apply_msaa(env.env.sim)
        return env

    @staticmethod
    def _lean_stepper(rs_env):
        from robustvla.envs.lean_physics import LeanStepper  # imports robosuite's controllers

        return LeanStepper(rs_env)

    @property
    def robosuite_env(self):
        """The underlying robosuite/LIBERO environment (``BDDLBaseDomain`` subclass)."""
        return self._rs.env

    @property
    def sim(self):
        return self._rs.env.sim

    def _apply_render_flags(self) -> None:
        ctx = self.sim._render_context_offscreen
        # robosuite makes an env's EGL context current only when creating it: with several envs
        # in one process, rendering would otherwise draw through another env's context.
        ctx.gl_ctx.make_current()
        on = 0 if self.lite else 1
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = on
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = on
        self._apply_msaa(self.sim)

    def _apply_msaa(self, sim) -> None:
        """Give the offscreen buffer the samples ``msaa`` asks for (rebuilt only on a change).

        Applied at build time too, so every frame of the env (segmentation renders included)
        is drawn with the same buffer, whatever rendered first."""
        samples = self._offsamples if self.msaa else 0
        sim.model._model.vis.quality.offsamples = samples
        ctx = sim._render_context_offscreen
        if ctx is not None and getattr(ctx, "_robustvla_offsamples", self._offsamples) != samples:
            ctx.gl_ctx.make_current()
            ctx.con.free()
            ctx._set_mujoco_context_and_buffers()
        if ctx is not None:
            ctx._robustvla_offsamples = samples

    # ------------------------------------------------------------------ observing
    def render_cameras(self) -> dict[str, np.ndarray]:
        """Render every camera at the current state: upright uint8 HxWx3 (lerobot orientation).

        Kinematics are brought up to date first (after ``mj_step`` they lag the integrated
        ``qpos``), so a frame re-rendered from a saved state equals the live frame."""
        t0 = time.perf_counter()
        self.sim.forward()
        self._apply_render_flags()
        out = {}
        for key in self.cameras:
            img = self.sim.render(width=self.resolution, height=self.resolution, camera_name=CAMERAS[key])
            out[key] = np.ascontiguousarray(img[::-1, ::-1])
        self.timers["render_seconds"] += time.perf_counter() - t0
        return out

    def agent_pos(self) -> np.ndarray:
        """8-d proprio state: eef position, eef axis-angle, gripper finger positions.

        Read as robosuite's ``robot0_eef_pos`` / ``robot0_eef_quat`` / ``robot0_gripper_qpos``
        observables are, so it matches the state of lerobot's LIBERO datasets."""
        from robosuite.utils.transform_utils import convert_quat  # heavy: robosuite

        robot = self.robosuite_env.robots[0]
        data = self.sim.data
        eef_pos = np.array(data.site_xpos[robot.eef_site_id])
        quat_xyzw = convert_quat(np.array(data.get_body_xquat(robot.robot_model.eef_name)), to="xyzw")
        gripper = data.qpos[robot._ref_gripper_joint_pos_indexes]
        return np.concatenate([eef_pos, quat_to_axis_angle(quat_xyzw), gripper]).astype(np.float32)

    # ------------------------------------------------------------------ state
    def get_sim_state(self) -> np.ndarray:
        """Flattened MuJoCo state (time, qpos, qvel), as LIBERO stores init states."""
        return np.array(self._rs.get_sim_state())

    def set_sim_state(self, state: np.ndarray) -> None:
        """Restore a flattened MuJoCo state (forward kinematics included)."""
        self._rs.regenerate_obs_from_state(np.asarray(state))

    def get_scene_layout(self) -> dict[str, np.ndarray]:
        """Model-side placement the flattened state does not carry: every body's
        ``body_pos``/``body_quat``. LIBERO re-places joint-less fixtures (stove, cabinet...)
        at each reset, so re-rendering a saved state in another env needs this too."""
        return {"body_pos": np.array(self.sim.model.body_pos), "body_quat": np.array(self.sim.model.body_quat)}

    def set_scene_layout(self, layout: dict[str, np.ndarray]) -> None:
        body_pos, body_quat = np.asarray(layout["body_pos"]), np.asarray(layout["body_quat"])
        if body_pos.shape != self.sim.model.body_pos.shape:
            raise ValueError(f"layout has {body_pos.shape[0]} bodies, this scene {self.sim.model.body_pos.shape[0]}")
        self.sim.model.body_pos[:] = body_pos
        self.sim.model.body_quat[:] = body_quat
        self.sim.forward()

    def object_positions(self) -> dict[str, np.ndarray]:
        """World positions of the task's movable objects (for recordings and experts)."""
        rs = self.robosuite_env
        return {name: np.array(self.sim.data.body_xpos[rs.obj_body_id[name]]) for name in rs.objects_dict}

    def goal_predicates(self) -> list[list[str]]:
        """The task's BDDL goal, e.g. ``[['on', 'akita_black_bowl_1', 'plate_1']]``."""
        return [list(p) for p in self.robosuite_env.parsed_problem["goal_state"]]

    def teleport_object(self, name: str, position: np.ndarray) -> None:
        """Move a free-jointed object to ``position`` (world, m) at rest, keeping its orientation."""
        rs = self.robosuite_env
        if name not in rs.objects_dict:
            raise ValueError(f"unknown object {name!r}; movable objects: {sorted(rs.objects_dict)}")
        joint = rs.objects_dict[name].joints[-1]
        qpos = np.array(self.sim.data.get_joint_qpos(joint))
        qpos[:3] = position
        self.sim.data.set_joint_qpos(joint, qpos)
        self.sim.data.set_joint_qvel(joint, np.zeros(6))
        self.sim.forward()

    def check_success(self) -> bool:
        return bool(self._rs.check_success())

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset to LIBERO's stored init state ``options["init_state"]`` (0..49), or, without one,
        to a placement drawn by LIBERO's samplers from ``seed``.

        LIBERO/robosuite samplers draw from numpy's global generator: ``seed`` seeds it."""
        super().reset(seed=seed)
        init_state = self._init_state_option(options)
        if seed is not None:
            np.random.seed(seed)
        self._rs.reset()
        if init_state is not None:
            if self._init_states is None:
                self._init_states = init_states(self.suite, self.task_id)
            n = len(self._init_states)
            if not 0 <= int(init_state) < n:
                raise ValueError(f"init_state must be in 0..{n - 1}, got {init_state}")
            self._rs.set_init_state(self._init_states[int(init_state)])
        self._reset_controllers()
        return self._settled_reset(init_state)

    def _reset_controllers(self) -> None:
        """Clear what a soft reset leaves behind (gripper command ramp, OSC goal, solver
        warm start), so an episode is the same whatever ran before it on this env."""
        for robot in self.robosuite_env.robots:
            robot.gripper.current_action = np.zeros(robot.gripper.dof)
            robot.controller.update(force=True)
            robot.controller.reset_goal()
        self.sim.data.qacc_warmstart[:] = 0
        self.sim.forward()

    def _control_step(self, action: np.ndarray) -> None:
        """One control step of the simulator with the loop ``physics`` names (read every step)."""
        check_physics(self.physics)
        if self.physics == "lean":
            if self._lean is None:
                self._lean = self._lean_stepper(self.robosuite_env)
            self._lean.step(action)
        else:
            self._rs.step(action)

    def close(self):
        if getattr(self, "_rs", None) is not None:
            ctx = getattr(self.sim, "_render_context_offscreen", None)
            if ctx is not None:
                # free the render context's GL objects in its own GL context now: robosuite leaves
                # them to the garbage collector, whose MjrContext.free() then deletes those ids in
                # whatever context is current, another live env's (whose frames then come out wrong)
                ctx.gl_ctx.make_current()
                ctx.con.free()
                ctx.gl_ctx.free()
            self._rs.close()
            self._rs = None


_CHARSET = frozenset(
    "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 .,;:!?'\"-()/&_+*#%@$[]{}<>=\n"
)
