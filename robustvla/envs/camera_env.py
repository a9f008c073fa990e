"""The observation contract robustvla's envs share (LIBERO's tasks and the FR5 twin).

Every observation holds ``agent_pos``, ``task`` and ``pixels`` (one frame per camera), on every
step: a step that does not render (``render_every``) returns a copy of the last rendered frames,
so observations always match ``observation_space``; ``info["rendered"]`` tells a fresh frame
from a kept one.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class CameraObservations:
    """Mixin for an env with ``cameras``, ``instruction``, ``agent_pos()`` and ``render_cameras()``:
    the observation dict with the last-frame rule, and gymnasium's ``render`` (the main camera)."""

    _frames: dict[str, np.ndarray] | None = None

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
