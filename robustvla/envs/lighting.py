"""The lighting perturbation (paper appendix A.3): the scene lights of a LIBERO env in MuJoCo.

Choices where the paper is silent: every scene light takes the drawn direction and keeps its
distance to the workspace centre (a spot light is moved to ``centre + distance * u`` and
points back along ``-u``, so the lit table stays in its cone); its diffuse, specular and
ambient colours are the clean ones times the intensity. The camera headlight is left alone.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from robustvla import perturbations as P
from robustvla.envs.libero_env import LiberoEnv
from robustvla.envs.wrappers import start_episode

LIGHTING = "environment/lighting"
_LIGHT_FIELDS = ("light_pos", "light_dir", "light_diffuse", "light_specular", "light_ambient")
_SNAPSHOT_ATTR = "_robustvla_clean_lights"


class SceneLighting:
    """Set every scene light from (intensity, unit direction towards the light); restore them.

    The clean values are captured once per MuJoCo model and kept with it, so several
    wrappers over one env agree on what "clean" is.

    Example:
        >>> import numpy as np, robustvla.envs as envs
        >>> env = envs.make("libero_spatial", task=0, resolution=64)  # doctest: +SKIP
        >>> _ = env.reset(seed=0, options={"init_state": 0})  # doctest: +SKIP
        >>> lights = SceneLighting(env)  # doctest: +SKIP
        >>> lights.set(2.0, np.array([0.5, 0.5, 0.7071]))  # doctest: +SKIP
        >>> [round(float(v), 2) for v in env.sim.model.light_diffuse[0]]  # doctest: +SKIP
        [1.6, 1.6, 1.6]
        >>> lights.restore(); [round(float(v), 2) for v in env.sim.model.light_diffuse[0]]  # doctest: +SKIP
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

    def lit_as(self, direction: np.ndarray) -> bool:
        """Whether the lights point along ``-direction`` (or there are none)."""
        d = self.model.light_dir
        return self.model.nlight == 0 or bool(np.allclose(d[0], -direction / np.linalg.norm(direction)))


class RelightScene(gym.Wrapper):
    """Light the scene for each frame with an ``environment/lighting`` perturbation, or keep
    the clean lights (``perturbation=None``: a reset restores them, whoever changed them).

    The frame returned after step ``t`` is lit with ``light_at(t + 1)``, the reset frame
    with ``light_at(0)``.

    Example (needs the LIBERO simulator):
        >>> import robustvla.envs as envs
        >>> from robustvla import perturbations as P
        >>> env = RelightScene(envs.make("libero_spatial", task=0, resolution=64), P.make(LIGHTING))  # doctest: +SKIP
        >>> _ = env.reset(seed=0, options={"init_state": 0})  # doctest: +SKIP
        >>> SceneLighting(env.unwrapped).is_clean()  # doctest: +SKIP
        False
    """

    def __init__(self, env: gym.Env, perturbation: P.Perturbation | None = None):
        if perturbation is not None and getattr(perturbation, "name", None) != LIGHTING:
            raise ValueError(f"RelightScene takes an {LIGHTING} perturbation or None, got {perturbation!r}")
        if not isinstance(env.unwrapped, LiberoEnv):
            raise TypeError(f"environment perturbations need a LIBERO env, got {type(env.unwrapped).__name__}")
        super().__init__(env)
        self.perturbation = perturbation
        self.lights = SceneLighting(env.unwrapped)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        p = self.perturbation
        if p is not None:
            start_episode([p], seed)
        self._t = 0
        self.lights.restore()
        if p is not None:
            self.lights.set(*p.light_at(0))
        obs, info = self.env.reset(seed=seed, options=options)
        if p is not None and not self.lights.lit_as(p.light_at(0)[1]):
            # the reset rebuilt the model (hard reset): light the new one and render again
            self.lights.set(*p.light_at(0))
            if isinstance(obs, dict) and "pixels" in obs and info.get("rendered", True):
                obs = {**obs, "pixels": self.env.unwrapped._observation(render=True)["pixels"]}
        return obs, info

    def step(self, action):
        if self.perturbation is not None:
            self.lights.set(*self.perturbation.light_at(self._t + 1))
        out = self.env.step(action)
        self._t += 1
        return out

    def restore(self) -> None:
        """The clean lights back."""
        self.lights.restore()


__all__ = ["LIGHTING", "RelightScene", "SceneLighting"]
