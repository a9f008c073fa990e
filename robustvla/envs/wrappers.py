"""The input-side perturbations as gymnasium wrappers: actions, camera images, instruction.

Each wrapper applies one modality's perturbations (objects from
:func:`robustvla.perturbations.make`), several in the order given, and works on any env
with the matching interface (LIBERO's: a Dict observation with ``pixels`` and ``task``, a
Box action). The simulator-side ones live with their simulator code
(:mod:`~robustvla.envs.external_force`, :mod:`~robustvla.envs.lighting`,
:mod:`~robustvla.envs.distractors`, :mod:`~robustvla.envs.instability`);
:func:`robustvla.envs.perturbed.wrap_perturbations` stacks them all.

Seeds and steps, shared by every wrapper: ``reset(seed=s)`` starts each perturbation's
episode ``s`` (:func:`start_episode`); a reset without a seed keeps the episode seed the
perturbations have (:class:`~robustvla.envs.perturbed.PerturbedEnv` draws a new one per
episode). The step index ``t`` counts the wrapper's steps since reset: the action of step
``t`` is perturbed with the draw of ``t``, the image returned after step ``t`` with the draw
of ``t + 1`` (the reset image: 0).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np

from robustvla import perturbations as P
from robustvla.envs.libero_env import CAMERAS


def start_episode(perturbations: Iterable[P.Perturbation], seed: int | None) -> None:
    """At a reset: start every perturbation's episode ``seed``; without a seed keep the one it
    has (a perturbation never started gets a random one)."""
    for p in perturbations:
        if seed is not None or p.seed is None:
            p.reset(seed)


def check_modality(perturbations: Iterable[P.Perturbation], modality: str, wrapper: str) -> list[P.Perturbation]:
    """The perturbations as a list; a ``ValueError`` if one is not of ``modality``."""
    perts = list(perturbations)
    wrong = [getattr(p, "name", repr(p)) for p in perts if not isinstance(p, P.Perturbation) or p.modality != modality]
    if wrong:
        raise ValueError(f"{wrapper} takes {modality} perturbations ({', '.join(P.names(modality))}), got {wrong}")
    return perts


class PerturbAction(gym.ActionWrapper):
    """Perturb each action before the env executes it, then clip it to the action space.

    ``info["executed_action"]`` is what the env executed (LIBERO: clipped to [-1, 1]),
    ``info["policy_action"]`` what the policy asked for; both on every step, also without
    perturbations.

    Example:
        >>> import numpy as np
        >>> from robustvla import perturbations as P
        >>> from robustvla.envs.toy import ToyCameraEnv
        >>> env = PerturbAction(ToyCameraEnv(), [P.make("action/bias")])
        >>> _ = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(7))
        >>> info["executed_action"].round(2).tolist()   # bias 0.03 on every dimension
        [0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.03]
    """

    def __init__(self, env: gym.Env, perturbations: Iterable[P.Perturbation] = ()):
        super().__init__(env)
        self.perturbations = check_modality(perturbations, "action", "PerturbAction")
        space = env.action_space
        self._bounds = (space.low, space.high) if isinstance(space, gym.spaces.Box) else (-1.0, 1.0)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        start_episode(self.perturbations, seed)
        self._t = 0
        return self.env.reset(seed=seed, options=options)

    def action(self, action: Any) -> np.ndarray:
        """The action of the current step, perturbed and clipped (float64)."""
        a = np.asarray(action, dtype=np.float64)
        for p in self.perturbations:
            a = p(a, step=self._t)
        return np.clip(a, *self._bounds)

    def step(self, action):
        executed = self.action(action)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        self._t += 1
        info = dict(info)
        info["executed_action"] = executed
        info["policy_action"] = np.array(action, copy=True)
        return obs, reward, terminated, truncated, info


class PerturbImages(gym.ObservationWrapper):
    """Corrupt every camera image the policy receives (``obs["pixels"][key]``, camera ``CAMERAS[key]``).

    The frames before this image-space corruption (the scene as rendered) are
    ``info["pixels_clean"]`` on every rendered step. On a step that does not render
    (``info["rendered"]`` False) the env repeats its last frame, and so does this wrapper:
    the last corrupted frame, not a new draw on the old frame.

    Example:
        >>> import numpy as np
        >>> from robustvla import perturbations as P
        >>> from robustvla.envs.toy import ToyCameraEnv
        >>> env = PerturbImages(ToyCameraEnv(render_every=2), [P.make("observation/gaussian")])
        >>> obs, info = env.reset(seed=0)
        >>> bool((obs["pixels"]["image"] != info["pixels_clean"]["image"]).any())
        True
        >>> again, _, _, _, info = env.step(np.zeros(7))   # no new frame: the same corrupted one
        >>> info["rendered"], "pixels_clean" in info, bool((again["pixels"]["image"] == obs["pixels"]["image"]).all())
        (False, False, True)
    """

    def __init__(self, env: gym.Env, perturbations: Iterable[P.Perturbation] = ()):
        super().__init__(env)
        self.perturbations = check_modality(perturbations, "observation", "PerturbImages")
        self._t = 0
        self._last: dict[str, np.ndarray] | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        start_episode(self.perturbations, seed)
        self._t, self._last = 0, None
        obs, info = self.env.reset(seed=seed, options=options)
        info = dict(info)
        return self._perturb(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        info = dict(info)
        return self._perturb(obs, info), reward, terminated, truncated, info

    def observation(self, observation: Any) -> Any:
        """The observation with each camera image corrupted by the draws of the current step."""
        if not self.perturbations or not isinstance(observation, dict) or "pixels" not in observation:
            return observation
        pixels = {}
        for key, img in observation["pixels"].items():
            for p in self.perturbations:
                img = p(img, step=self._t, camera=CAMERAS.get(key, key))
            pixels[key] = img
        return {**observation, "pixels": pixels}

    def _perturb(self, obs: Any, info: dict) -> Any:
        if not isinstance(obs, dict) or "pixels" not in obs:
            return obs
        if not info.get("rendered", True) and self._last is not None:
            if not self.perturbations:
                return obs  # the env's own copy of its last frame
            return {**obs, "pixels": {k: v.copy() for k, v in self._last.items()}}
        info["pixels_clean"] = obs["pixels"]
        out = self.observation(obs)
        self._last = out["pixels"]
        return out


class PerturbInstruction(gym.ObservationWrapper):
    """Rewrite the task instruction at reset: ``obs["task"]`` is the perturbed instruction on
    every step, the original is ``info["instruction_original"]`` (at reset).

    Example:
        >>> import numpy as np
        >>> from robustvla import perturbations as P
        >>> from robustvla.envs.toy import ToyCameraEnv
        >>> env = PerturbInstruction(ToyCameraEnv(), [P.make("instruction/lexical")])
        >>> obs, info = env.reset(seed=0)
        >>> info["instruction_original"], obs["task"] != info["instruction_original"]
        ('put the bowl on the plate', True)
        >>> env.step(np.zeros(7))[0]["task"] == obs["task"]
        True
    """

    def __init__(self, env: gym.Env, perturbations: Iterable[P.Perturbation] = ()):
        super().__init__(env)
        self.perturbations = check_modality(perturbations, "instruction", "PerturbInstruction")
        self.instruction: str | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        start_episode(self.perturbations, seed)
        obs, info = self.env.reset(seed=seed, options=options)
        info = dict(info)
        original = obs.get("task") if isinstance(obs, dict) else None
        self.instruction = original
        if original is not None:
            for p in self.perturbations:
                self.instruction = p(self.instruction)
        info["instruction_original"] = original
        return self.observation(obs), info

    def observation(self, observation: Any) -> Any:
        if self.perturbations and self.instruction is not None and isinstance(observation, dict):
            return {**observation, "task": self.instruction}
        return observation


__all__ = ["PerturbAction", "PerturbImages", "PerturbInstruction", "check_modality", "start_episode"]
