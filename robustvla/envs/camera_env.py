"""The step and observation contract robustvla's envs share (LIBERO's tasks and the FR5 twin).

Every observation holds ``agent_pos``, ``task`` and ``pixels`` (one frame per camera), on every
step: a step that does not render (``render_every``) returns a copy of the last rendered frames,
so observations always match ``observation_space``; ``info["rendered"]`` tells a fresh frame
from a kept one.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

NOOP_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)  # hold still, gripper open: the settling steps' action


class SimCameraEnv:
    """Mixin for an env with ``cameras``, ``instruction``, ``agent_pos()``, ``render_cameras()``,
    ``_control_step(action)``, ``check_success()``, ``settle_steps`` and the counters
    ``step_count``, ``render_every``, ``max_episode_steps``, ``init_state_index``, ``timers``:
    gymnasium's ``step`` (a 7-d action clipped to [-1, 1], success terminates), the end of a reset
    (settling, the counters, the first observation), the observation dict with the last-frame
    rule, and ``render`` (the main camera)."""

    _frames: dict[str, np.ndarray] | None = None

    @staticmethod
    def _init_state_option(options: dict | None):
        """``options["init_state"]`` (None when absent); any other reset option is an error."""
        options = dict(options or {})
        init_state = options.pop("init_state", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; valid: ['init_state']")
        return init_state

    def _settled_reset(self, init_state) -> tuple[dict[str, Any], dict[str, Any]]:
        """The end of every reset, once the scene is placed and the controllers restarted:
        ``settle_steps`` no-op control steps, the counters zeroed, and gymnasium's (observation,
        info) with a fresh frame."""
        self.init_state_index = None if init_state is None else int(init_state)
        for _ in range(self.settle_steps):
            self._control_step(NOOP_ACTION)
        self.step_count = 0
        self.timers = {"physics_seconds": 0.0, "render_seconds": 0.0}
        info = {"success": False, "is_success": False, "rendered": True, "step": 0, "init_state": self.init_state_index}
        return self._observation(render=True), info

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (7,):
            raise ValueError(f"expected a 7-d action, got shape {action.shape}")
        t0 = time.perf_counter()
        self._control_step(np.clip(action, -1.0, 1.0))
        self.timers["physics_seconds"] += time.perf_counter() - t0
        self.step_count += 1
        success = self.check_success()
        render = self.step_count % self.render_every == 0
        truncated = self.step_count >= self.max_episode_steps and not success
        info = {"success": success, "is_success": success, "rendered": render, "step": self.step_count, "init_state": self.init_state_index}
        return self._observation(render=render), float(success), success, truncated, info

    def _observation(self, render: bool) -> dict[str, Any]:
        """The observation; ``pixels`` are new frames when ``render`` (or none was rendered yet),
        else copies of the last ones. The state is read before rendering: a render runs the
        forward kinematics first, and the state is the one the physics step left."""
        obs: dict[str, Any] = {"agent_pos": self.agent_pos(), "task": self.instruction}
        if render or self._frames is None:
            self._frames = self.render_cameras()
            obs["pixels"] = self._frames
        else:
            obs["pixels"] = {k: v.copy() for k, v in self._frames.items()}
        return obs

    def render(self) -> np.ndarray:
        """The main camera's frame (``pixels/image``) at the current state (gymnasium ``rgb_array``)."""
        cams = self.cameras
        try:
            self.cameras = ("image",)
            return self.render_cameras()["image"]
        finally:
            self.cameras = cams
