"""Apply the paper's 17 perturbations to an env, each at its site.

:class:`PerturbedEnv` is one gymnasium wrapper; the policy never knows it is wrapped.
Each perturbation acts where the paper puts it:

============== ===========================================================================
modality       site
============== ===========================================================================
instruction    at reset: ``obs["task"]`` is the perturbed instruction (every step), the
               original is ``info["instruction_original"]``
observation    every camera image the policy receives (``obs["pixels"][key]``, camera
               ``CAMERAS[key]``); the rendered frames before this image-space corruption
               (the scene as rendered, lighting and distractors included) are
               ``info["pixels_clean"]`` on every rendered step (for recordings)
action         before the env step; the executed action (after the perturbation and the
               env's clipping to its action space, LIBERO: [-1, 1]) is
               ``info["executed_action"]``
environment    inside the simulator (:mod:`robustvla.envs.sim_perturbations`): an external
               force on the end effector for the control step (``info["external_force"]``),
               the scene lights before each frame is rendered, distractor objects placed
               at reset (``info["distractors"]``)
============== ===========================================================================

``perturbations``: perturbation objects or registry names (built by
:func:`robustvla.perturbations.make` with ``level``); several of one modality compose in
the order given, except the environment ones (one of each kind).

Seeds and steps: ``reset(seed=s)`` calls every perturbation's ``reset(s)``; a reset without
a seed draws the episode seed from a generator seeded by the last seed given (as gymnasium
envs do). The step index t is the env step count: the action of step t and the force
during step t are drawn at t; the frame returned after step t (step count t + 1) gets the
observation draw and the light of t + 1 (the reset frame: 0). So the same seed gives the
same perturbed episode, and a different seed a different one.

Simulator instability (NaN/inf state, a MuJoCo ``mjWARN_BADQACC``-type warning, MuJoCo's
automatic reset, or an exception from the controller on such a state) ends the episode:
``terminated=True``, ``info["failure_reason"] = "sim_instability"``; no exception escapes.

``irrelevant_objects`` needs a different scene: the wrapper builds a
:class:`~robustvla.envs.sim_perturbations.DistractorLiberoEnv` of the same task and
settings with ``distractor_pool`` categories (default: n) chosen from ``scene_seed``, and
wraps that instead (``unwrapped`` is the scene with distractors); each episode picks n of
them and their positions from the episode seed. The env given is not changed; it stays
``source_env``. The scene is cached per env given (``cache_scene=True``), so wrappers
made per episode over one env share it; it follows the env given's ``render_every`` and
``lite`` at each reset. :meth:`PerturbedEnv.detach` undoes what the wrapper changed in
the given env (lights, applied forces) and returns it; :meth:`close` also closes the env
given and its cached scenes (:func:`close_scenes` closes the scenes alone).
"""

from __future__ import annotations

import math
import secrets
import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from robustvla import perturbations as P
from robustvla.envs import sim_perturbations as S
from robustvla.envs.libero_env import CAMERAS, LiberoEnv

FORCE = "environment/external_force"
OBJECTS = "environment/irrelevant_objects"
LIGHTING = "environment/lighting"


def _as_perturbation(p: P.Perturbation | str, level: float | None) -> P.Perturbation:
    if isinstance(p, str):
        return P.make(p, level=level)
    if isinstance(p, P.Perturbation):
        return p
    raise TypeError(f"expected a perturbation or a perturbation name, got {type(p).__name__}: {p!r}")


class PerturbedEnv(gym.Wrapper):
    """Apply perturbations (objects or registry names) to an env at their sites.

    Example:
        >>> import numpy as np, robustvla.envs as envs
        >>> env = envs.PerturbedEnv(envs.make("libero_spatial", task=0, resolution=64),
        ...                         ["action/bias", "observation/gaussian", "instruction/syntactic"])
        >>> obs, info = env.reset(seed=0, options={"init_state": 0})
        >>> obs["task"] != info["instruction_original"]
        True
        >>> bool((obs["pixels"]["image"] != info["pixels_clean"]["image"]).any())
        True
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(7))
        >>> info["executed_action"].round(2).tolist()   # bias 0.03 on every dimension
        [0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.03]
        >>> env.close()
    """

    def __init__(
        self,
        env: gym.Env,
        perturbations: Iterable[P.Perturbation | str] | P.Perturbation | str,
        *,
        level: float | None = None,
        scene_seed: int = 0,
        distractor_pool: int | None = None,
        distractor_categories: Sequence[str] | None = None,
        cache_scene: bool = True,
        **distractor_kwargs: Any,
    ):
        if isinstance(perturbations, (str, P.Perturbation)):
            perturbations = [perturbations]
        perts = [_as_perturbation(p, level) for p in perturbations]
        for name in (FORCE, OBJECTS, LIGHTING):
            if sum(p.name == name for p in perts) > 1:
                raise ValueError(f"{name} given more than once; it sets the simulator, it cannot be composed")
        self.perturbations: list[P.Perturbation] = perts
        self.source_env = env
        self._by = {m: [p for p in perts if p.modality == m] for m in P.MODALITIES}
        env_kinds = {p.name: p for p in self._by["environment"]}
        self._force_p = env_kinds.get(FORCE)
        self._light_p = env_kinds.get(LIGHTING)
        self._objects_p = env_kinds.get(OBJECTS)
        self.scene_seed = int(scene_seed)
        self._owned = None  # a scene built for this wrapper alone (cache_scene=False)
        if self._objects_p is not None and self._objects_p.n > 0:
            env = self._scene(env, distractor_pool, distractor_categories, distractor_kwargs, cache_scene)
            if not cache_scene:
                self._owned = env
        elif distractor_kwargs:
            raise TypeError(f"unexpected arguments {sorted(distractor_kwargs)} (only with {OBJECTS})")
        super().__init__(env)
        base = self.env.unwrapped
        if self._by["environment"] and not isinstance(base, LiberoEnv):
            raise TypeError(f"environment perturbations need a LIBERO env, got {type(base).__name__}")
        self._push = S.EndEffectorForce(base) if self._force_p is not None else None
        self._lights = S.SceneLighting(base) if isinstance(base, LiberoEnv) else None
        space = self.env.action_space
        self._bounds = ((space.low, space.high) if isinstance(space, gym.spaces.Box) else (-1.0, 1.0))
        self._t = 0
        self._seed_rng: np.random.Generator | None = None
        self.episode_seed: int | None = None
        self._instruction: str | None = None
        self._instruction_original: str | None = None
        self.mixed_seed: int | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def mixed(cls, env: gym.Env, seed: int, level: float | None = None, **kwargs) -> PerturbedEnv:
        """The paper's mixed perturbation (Sec. 5.2): one input-side and one output-side
        perturbation drawn by :func:`robustvla.perturbations.sample_mixed` from ``seed``."""
        wrapped = cls(env, list(P.sample_mixed(seed)), level=level, **kwargs)
        wrapped.mixed_seed = int(seed)
        return wrapped

    def _scene(self, env, pool, categories, kwargs, cache: bool) -> S.DistractorLiberoEnv:
        if not isinstance(env, LiberoEnv):
            raise TypeError(f"{OBJECTS} rebuilds the scene: it needs a bare LiberoEnv, got {type(env).__name__}")
        p = self._objects_p
        if categories is None:
            candidates = S.distractor_candidates(env.bddl_file)
            k = max(int(pool or p.n), p.n)
            categories = P.make(OBJECTS, n=k).choose(candidates, seed=self.scene_seed)
        settings = dict(resolution=env.resolution, cameras=env.cameras, fast_visuals=env.fast_visuals,
                        max_episode_steps=env.max_episode_steps, settle_steps=env.settle_steps, **kwargs)
        key = (tuple(categories), tuple(sorted((k, repr(v)) for k, v in settings.items())))
        scenes = _SCENES.setdefault(env, {}) if cache else {}
        scene = scenes.get(key)
        if scene is None or scene._rs is None:
            scene = S.DistractorLiberoEnv(env.suite, env.task_id, categories, p, render_every=env.render_every,
                                          lite=env.lite, **settings)
            scenes[key] = scene
        scene.perturbation = p
        return scene

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.episode_seed = self._next_seed(seed)
        for p in self.perturbations:
            p.reset(self.episode_seed)
        self._t = 0
        base = self.env.unwrapped
        if isinstance(base, S.DistractorLiberoEnv) and base is not self.source_env:
            # the scene stands in for the env given: follow its render settings and use our draws
            base.render_every, base.lite = self.source_env.render_every, self.source_env.lite
            base.perturbation = self._objects_p
        if self._push is not None:
            self._push.clear()
        if self._lights is not None:
            self._lights.restore()
            if self._light_p is not None:
                self._lights.set(*self._light_p.light_at(0))
        obs, info = self.env.reset(seed=seed, options=options)
        if self._light_p is not None and not self._lit(0):
            # the reset rebuilt the model (hard reset): light the new one and render again
            self._lights.set(*self._light_p.light_at(0))
            if "pixels" in obs:
                obs = {**obs, "pixels": base.render_cameras()}
        info = dict(info)
        self._instruction_original = obs.get("task") if isinstance(obs, dict) else None
        self._instruction = self._instruction_original
        if self._instruction is not None:
            for p in self._by["instruction"]:
                self._instruction = p(self._instruction)
        info["instruction_original"] = self._instruction_original
        info["perturbation_seed"] = self.episode_seed
        info["perturbations"] = self.describe()
        if isinstance(base, S.DistractorLiberoEnv):
            info["distractors"] = base.last_placement.get("placed", [])
        return self._observe(obs, info, 0), info

    def step(self, action):
        t = self._t
        a = np.asarray(action, dtype=np.float64)
        for p in self._by["action"]:
            a = p(a, step=t)
        executed = np.clip(a, *self._bounds)
        base = self.env.unwrapped
        force = np.zeros(3)
        if self._push is not None:
            force = np.asarray(self._force_p.force_at(t), dtype=np.float64)
            self._push.set(force)
        if self._light_p is not None:
            self._lights.set(*self._light_p.light_at(t + 1))
        sim = getattr(base, "sim", None)
        counts = S.warning_counts(sim) if sim is not None else None
        time_before = float(sim.data.time) if sim is not None else None
        messages: list[str] = []
        failure = None
        try:
            with S.mujoco_warnings_to_log(messages):
                obs, reward, terminated, truncated, info = self.env.step(executed)
        except Exception as err:
            if sim is None or S.sim_instability(sim, counts, time_before) is None:
                raise  # not the simulator's doing
            failure = f"{type(err).__name__}: {err}"
            obs, reward, terminated, truncated, info = self._failed_step(base)
        finally:
            if self._push is not None:
                self._push.clear()
        info = dict(info)
        if sim is not None:
            why = S.sim_instability(sim, counts, time_before) or failure
            if why is not None:
                terminated, reward = True, 0.0
                info.update(success=False, is_success=False, failure_reason="sim_instability", instability=why)
        if messages:
            info["sim_warnings"] = messages
        self._t += 1
        info["executed_action"] = executed
        info["policy_action"] = np.array(action, copy=True)
        if self._force_p is not None:
            info["external_force"] = force
        return self._observe(obs, info, self._t), reward, terminated, truncated, info

    # ------------------------------------------------------------------ helpers
    def _next_seed(self, seed: int | None) -> int:
        if seed is not None:
            self._seed_rng = np.random.default_rng(int(seed))
            return int(seed)
        if self._seed_rng is None:
            return secrets.randbits(63)
        return int(self._seed_rng.integers(2**63 - 1))

    def _lit(self, step: int) -> bool:
        _, direction = self._light_p.light_at(step)
        d = self._lights.model.light_dir
        return self._lights.model.nlight == 0 or bool(np.allclose(d[0], -direction / np.linalg.norm(direction)))

    def _observe(self, obs, info: dict, step: int):
        if not isinstance(obs, dict):
            return obs
        out = dict(obs)
        if "pixels" in obs:
            clean = obs["pixels"]
            info["pixels_clean"] = clean
            if self._by["observation"]:
                pixels = {}
                for key, img in clean.items():
                    for p in self._by["observation"]:
                        img = p(img, step=step, camera=CAMERAS.get(key, key))
                    pixels[key] = img
                out["pixels"] = pixels
        if self._by["instruction"] and self._instruction is not None:
            out["task"] = self._instruction
        return out

    def _failed_step(self, base):
        try:
            pos = np.nan_to_num(base.agent_pos())
        except Exception:
            pos = np.zeros(8, dtype=np.float32)
        obs = {"agent_pos": pos.astype(np.float32), "task": getattr(base, "instruction", "")}
        info = {"success": False, "is_success": False, "rendered": False,
                "step": getattr(base, "step_count", self._t + 1), "init_state": getattr(base, "init_state_index", None)}
        return obs, 0.0, True, False, info

    def describe(self) -> list[dict[str, Any]]:
        """What to log: each perturbation's ``describe()`` (name, level, seed, parameters)."""
        out = [p.describe() for p in self.perturbations]
        base = self.env.unwrapped
        if isinstance(base, S.DistractorLiberoEnv):
            for d in out:
                if d["name"] == OBJECTS:
                    d["scene"] = {"scene_seed": self.scene_seed, "categories": list(base.categories)}
        return out

    def restore(self) -> None:
        """Undo the simulator changes: clean lights, no applied force."""
        if self._push is not None:
            self._push.clear()
        if self._lights is not None:
            self._lights.restore()

    def detach(self) -> gym.Env:
        """Restore the env given (clean lights, no force), close a scene built for this
        wrapper alone and return the env given, ready for other use."""
        self.restore()
        if self._owned is not None:
            self._owned.close()
            self._owned = None
        return self.source_env

    def close(self):
        """Close the env given and the distractor scenes built on it."""
        self.detach()
        close_scenes(self.source_env)
        self.source_env.close()


#: distractor scenes built on an env, by (categories, settings): wrappers made per episode
#: over one env (an evaluation sweep) share the scene instead of rebuilding it (seconds)
_SCENES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def close_scenes(env: gym.Env) -> int:
    """Close the distractor scenes cached for ``env``; returns how many."""
    scenes = _SCENES.pop(env, {}) if isinstance(env, LiberoEnv) else {}
    for scene in scenes.values():
        scene.close()
    return len(scenes)




# ---------------------------------------------------------------------------------------
# examples (the paper's Fig. 2 overview: notebooks/01_perturbations.ipynb)
@dataclass
class ExampleFrames:
    """What :func:`example_frames` gives: frames and notes by perturbation name, and where
    the external force acts in the force frame (``force_arrow``: (row, col) of the
    end effector before the push and of a point 30 cm further along the force)."""

    frames: dict[str, np.ndarray]
    notes: dict[str, str]
    force_arrow: tuple[tuple[float, float], tuple[float, float]] | None = None


def project_to_pixels(env: LiberoEnv, points: np.ndarray, key: str = "image") -> np.ndarray:
    """(row, col) of world points in the env's frames of camera ``key`` (pinhole model of
    the MuJoCo camera; the env's frames are MuJoCo's rotated by 180 degrees)."""
    m, d = env.sim.model, env.sim.data
    cid = m.camera_name2id(CAMERAS[key])
    h = w = env.resolution
    f = 0.5 * h / math.tan(math.radians(float(m.cam_fovy[cid])) / 2)
    p = (np.atleast_2d(points) - d.cam_xpos[cid]) @ d.cam_xmat[cid].reshape(3, 3)
    depth = -p[:, 2]  # MuJoCo cameras look along -z, y up
    row = h / 2 - f * p[:, 1] / depth
    col = w - (w / 2 + f * p[:, 0] / depth)  # the 180-degree rotation mirrors the upright image
    return np.stack([row, col], axis=1)


def example_frames(env: LiberoEnv, seed: int = 0, init_state: int | None = 0, key: str = "image") -> ExampleFrames:
    """One camera frame per image and environment perturbation on a real LIBERO frame.

    ``frames["clean"]`` is the frame at reset (``init_state``), ``frames[name]`` the same
    frame under each of the 6 observation perturbations (drawn for step 0) and the scene
    under each of the 3 environment perturbations: lighting and distractors at reset, the
    external force at the end of the first push (no-op actions until then). ``notes[name]``
    says what was drawn. ``env`` is left as it was.
    """
    opts = {"init_state": init_state} if init_state is not None else None
    cam = CAMERAS[key]
    obs, _ = env.reset(seed=seed, options=opts)
    frames: dict[str, np.ndarray] = {"clean": obs["pixels"][key]}
    notes: dict[str, str] = {"clean": f"{env.suite} task {env.task_id}"}
    for name in P.names("observation"):
        p = P.make(name).reset(seed)
        drawn = {k: v for k, v in p.sample_params(0, frames["clean"].shape, cam).items() if np.isscalar(v)}
        notes[name] = _short(drawn or p.params)
        frames[name] = p(frames["clean"], step=0, camera=cam)
    noop = np.array([0, 0, 0, 0, 0, 0, -1.0])
    # external force: run to the end of the first push without rendering, then render
    force = P.make(FORCE).reset(seed)
    start, length = force.windows(10**6)[0]
    every = env.render_every
    pushed = PerturbedEnv(env, [force])
    try:
        env.render_every = 10**9
        pushed.reset(seed=seed, options=opts)
        eef0 = env.agent_pos()[:3].astype(np.float64)
        direction = force.force_vector / max(np.linalg.norm(force.force_vector), 1e-12)
        arrow = project_to_pixels(env, np.stack([eef0, eef0 + 0.3 * direction]), key)
        for _ in range(start + length):
            pushed.step(noop)
        frames[FORCE] = env.render_cameras()[key]
        moved = env.agent_pos()[:3] - eef0
        notes[FORCE] = (f"{force.magnitude:.0f} N along +x, steps {start}-{start + length - 1}: "
                        f"end effector moved {100 * moved[0]:+.1f} cm in x")
    finally:
        env.render_every = every
        pushed.detach()
    for name in (OBJECTS, LIGHTING):
        penv = PerturbedEnv(env, [name], cache_scene=False)
        try:
            obs, info = penv.reset(seed=seed, options=opts)
            frames[name] = obs["pixels"][key]
            if name == OBJECTS:
                notes[name] = ", ".join(d["category"].replace("_", " ") for d in info["distractors"])
            else:
                lp = penv.perturbations[0].sample_params(0)
                notes[name] = f"intensity {lp['intensity']:.2f}, azimuth {math.degrees(lp['azimuth']):.0f} deg"
        finally:
            penv.detach()
    env.reset(seed=seed, options=opts)
    return ExampleFrames(frames, notes, (tuple(arrow[0]), tuple(arrow[1])))


def _short(params: dict[str, Any]) -> str:
    return ", ".join(f"{k}={float(v):.3g}" for k, v in params.items()
                     if np.isscalar(v) and not isinstance(v, (str, bool)))


def smooth_actions(n: int = 120, seed: int = 0, amplitude: float = 0.5) -> np.ndarray:
    """A smooth synthetic clean action sequence (n, 7): one sinusoid of amplitude
    ``amplitude`` per arm dimension (periods 40..90 steps, phases from ``seed``), the gripper
    open (-1) for the first half and closed (+1) after."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None]
    period = np.array([60.0, 90.0, 45.0, 80.0, 70.0, 50.0])
    arm = amplitude * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi, size=6))
    grip = np.where(np.arange(n) < n // 2, -1.0, 1.0)[:, None]
    return np.concatenate([arm, grip], axis=1)


def example_actions(clean: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """Each action perturbation applied to the clean sequence (row t is step t), clipped to
    [-1, 1] as the env executes it."""
    return {name: np.clip(P.make(name).reset(seed)(clean, step=0), -1.0, 1.0) for name in P.names("action")}


def example_instructions(instructions: Iterable[str], seed: int = 0) -> list[dict[str, str]]:
    """For each instruction: the original and its 3 instruction perturbations (seed ``seed``)."""
    rows = []
    for text in instructions:
        row = {"original": text}
        for name in P.names("instruction"):
            row[name] = P.make(name).reset(seed)(text)
        rows.append(row)
    return rows


__all__ = ["ExampleFrames", "PerturbedEnv", "close_scenes", "example_actions", "example_frames", "example_instructions", "project_to_pixels", "smooth_actions"]
