"""lerobot plugin: robustvla's perturbed LIBERO env as an ``EnvConfig`` choice.

``lerobot-eval`` imports every installed distribution named ``lerobot_env_*``
(``lerobot.utils.import_utils.register_third_party_plugins``); importing this one registers
``--env.type=robustvla_libero``::

    lerobot-eval --policy.path=<checkpoint> --env.type=robustvla_libero --env.task=libero_spatial \\
        --env.task_ids='[0]' --env.perturbation=observation/shift --eval.n_episodes=10 --eval.batch_size=1

The observations are lerobot's LIBERO dataset features (``pixels/image``, ``pixels/image2``
upright, ``agent_pos`` the 8-d state), so no env processor is needed; ``perturbation`` is any
robustvla perturbation spec (``clean``, ``observation/shift``, ``action/gaussian@0.5``, ``a+b``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from robustvla.eval.specs import PerturbationSpec

ENV_TYPE = "robustvla_libero"


class LerobotObservations(gym.Wrapper):
    """A robustvla env (perturbed) with lerobot's LIBERO observation layout: numeric arrays only
    (the instruction is ``task_description``), ``info["is_success"]``, ``render()`` the agent view."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        cams = {k: gym.spaces.Box(0, 255, (base.resolution, base.resolution, 3), np.uint8) for k in ("image", "image2")}
        self.observation_space = gym.spaces.Dict({"pixels": gym.spaces.Dict(cams), "agent_pos": gym.spaces.Box(-np.inf, np.inf, (8,), np.float32)})
        self._max_episode_steps = base.max_episode_steps
        self.task_description = base.instruction
        self._episode = 0

    def _convert(self, obs: dict) -> dict:
        self.task_description = obs.get("task", self.task_description)  # the perturbed instruction
        return {"pixels": {k: obs["pixels"][k] for k in ("image", "image2")}, "agent_pos": np.asarray(obs["agent_pos"], np.float32)}

    def reset(self, *, seed=None, options=None):
        # lerobot's own options (lerobot_new_rollout, ...) are not the env's; each episode starts from
        # the next of LIBERO's stored init states, as lerobot's LIBERO env does
        from robustvla.envs.libero_env import init_states

        base = self.env.unwrapped
        obs, info = self.env.reset(seed=seed, options={"init_state": self._episode % len(init_states(base.suite, base.task_id))})
        self._episode += 1
        return self._convert(obs), {**info, "is_success": False}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action))
        success = bool(info.get("success", False))
        return self._convert(obs), reward, terminated or success, truncated, {**info, "is_success": success}

    def render(self):
        return self.env.unwrapped.render()


def make_env(suite: str, task: int, perturbation: str, resolution: int, lite: bool, fast_visuals: bool, episode_length: int | None) -> gym.Env:
    """One perturbed robustvla LIBERO env with lerobot's observation layout, rendering every step."""
    from robustvla import envs
    from robustvla.envs import PerturbedEnv

    base = envs.make(suite, task=task, resolution=resolution, lite=lite, fast_visuals=fast_visuals, max_episode_steps=episode_length)
    return LerobotObservations(PerturbedEnv(base, PerturbationSpec(perturbation).build(0)))


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class RobustVLALiberoEnv(EnvConfig):
    """robustvla's LIBERO env under one perturbation (the 17 of the RobustVLA paper, or clean)."""

    task: str = "libero_spatial"  # LIBERO suite
    task_ids: list[int] | None = None  # default: task 0
    perturbation: str = "clean"  # a robustvla perturbation spec, e.g. observation/shift or action/gaussian@0.5
    fps: int = 20  # LIBERO's control rate
    episode_length: int | None = None  # default: the suite's LIBERO limit
    observation_height: int = 256  # lerobot's LIBERO datasets (HuggingFaceVLA/libero): 256 px
    observation_width: int = 256
    lite: bool = False  # full rendering, as the datasets were made
    fast_visuals: bool = False  # full visual meshes, as the datasets were made
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: {
        ACTION: ACTION, "agent_pos": OBS_STATE, "pixels/image": f"{OBS_IMAGES}.image", "pixels/image2": f"{OBS_IMAGES}.image2",
    })

    def __post_init__(self):
        from robustvla import envs

        if self.observation_height != self.observation_width:
            raise ValueError(f"the env renders square images; got {self.observation_height}x{self.observation_width}")
        for t in self.task_ids or [0]:
            envs.check_task(self.task, t)
        PerturbationSpec(self.perturbation)  # a bad spec fails here, naming the valid ones
        image = PolicyFeature(type=FeatureType.VISUAL, shape=(self.observation_height, self.observation_width, 3))
        self.features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,)), "pixels/image": image, "pixels/image2": image,
                         "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(8,))}

    @property
    def gym_kwargs(self) -> dict:
        return {"perturbation": self.perturbation, "resolution": self.observation_height, "lite": self.lite, "fast_visuals": self.fast_visuals,
                "episode_length": self.episode_length}

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{suite: {task id: VectorEnv}}`` of ``n_envs`` perturbed envs per task."""
        env_cls = gym.vector.AsyncVectorEnv if (use_async_envs and n_envs > 1) else gym.vector.SyncVectorEnv
        out = {}
        for t in self.task_ids or [0]:
            fns = [lambda t=t: make_env(self.task, t, **self.gym_kwargs) for _ in range(n_envs)]
            out[t] = env_cls(fns, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        return {self.task: out}


__all__ = ["ENV_TYPE", "LerobotObservations", "RobustVLALiberoEnv", "make_env"]
