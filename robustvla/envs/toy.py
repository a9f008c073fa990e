"""A tiny env with LIBERO's observation layout, for examples and fast tests of the wrappers.

:class:`ToyCameraEnv` has :class:`~robustvla.envs.LiberoEnv`'s interface without a
simulator: a Dict observation ``pixels`` (one camera ``image``, 8 x 8 uint8), ``agent_pos``
(8-d float32) and ``task`` (the instruction); a 7-d action in [-1, 1]; a frame rendered every
``render_every`` steps and repeated in between (``info["rendered"]`` says which).

Example:
    >>> import numpy as np
    >>> env = ToyCameraEnv(render_every=2)
    >>> obs, info = env.reset(seed=0)
    >>> obs["pixels"]["image"].shape, info["rendered"]
    ((8, 8, 3), True)
    >>> obs, reward, terminated, truncated, info = env.step(np.full(7, 0.5))
    >>> info["rendered"], obs in env.observation_space, obs["agent_pos"][:2].tolist()
    (False, True, [0.5, 0.5])
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from robustvla.envs.libero_env import instruction_space


class ToyCameraEnv(gym.Env):
    """A point moved by the action's first 7 entries, seen by one tiny camera (see the module)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, render_every: int = 1, size: int = 8, instruction: str = "put the bowl on the plate",
                 max_episode_steps: int = 50):
        if int(render_every) < 1:
            raise ValueError(f"render_every must be >= 1, got {render_every}")
        self.render_every, self.size, self.instruction = int(render_every), int(size), instruction
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = "rgb_array"
        self.observation_space = spaces.Dict({
            "pixels": spaces.Dict({"image": spaces.Box(0, 255, (self.size, self.size, 3), np.uint8)}),
            "agent_pos": spaces.Box(-np.inf, np.inf, (8,), np.float32),
            "task": instruction_space(),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)
        self.step_count = 0
        self._pos = np.zeros(8)
        self._frame = self._draw()

    def _draw(self) -> np.ndarray:
        """A gradient whose brightness follows the point's position."""
        base = np.add.outer(np.arange(self.size), np.arange(self.size)) * 8 + 40
        shift = int(20 * np.tanh(self._pos[:3].sum()))
        return np.repeat(np.clip(base + shift, 0, 255)[..., None], 3, axis=2).astype(np.uint8)

    def _observation(self, render: bool) -> dict:
        if render:
            self._frame = self._draw()
        return {"pixels": {"image": self._frame.copy()}, "agent_pos": self._pos.astype(np.float32), "task": self.instruction}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._pos = np.zeros(8)
        self.step_count = 0
        return self._observation(True), {"success": False, "rendered": True, "step": 0}

    def step(self, action):
        self._pos[:7] += np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.step_count += 1
        render = self.step_count % self.render_every == 0
        truncated = self.step_count >= self.max_episode_steps
        info = {"success": False, "rendered": render, "step": self.step_count}
        return self._observation(render), 0.0, False, truncated, info

    def render(self) -> np.ndarray:
        return self._draw()


__all__ = ["ToyCameraEnv"]
