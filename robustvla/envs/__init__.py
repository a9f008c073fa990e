"""LIBERO (and later the FR5 twin) as gymnasium environments.

``make(suite, task=..., **kwargs)`` builds :class:`LiberoEnv`; see its module for conventions.
"""

from __future__ import annotations

from robustvla.envs.libero_env import (
    CAMERAS,
    PHYSICS,
    SUITE_MAX_STEPS,
    LiberoEnv,
    check_task,
    init_states,
    num_tasks,
    suites,
    task_instruction,
)
from robustvla.envs.perturbed import PerturbedEnv

#: Version of the simulation for given settings (physics, rendering, visuals, the simulator
#: side of the perturbations): part of every cell key. Bump it with any change that alters
#: episodes, so that cached episodes of the old version are not mixed with new ones.
ENV_VERSION = 1


def make(suite: str = "libero_spatial", task: int = 0, **kwargs) -> LiberoEnv:
    """Build a LIBERO task env. ``kwargs``: resolution, cameras, render_every, lite,
    fast_visuals, msaa, physics, max_episode_steps, settle_steps (see :class:`LiberoEnv`)."""
    return LiberoEnv(suite=suite, task=task, **kwargs)


__all__ = ["CAMERAS", "ENV_VERSION", "PHYSICS", "SUITE_MAX_STEPS", "LiberoEnv", "PerturbedEnv", "check_task", "init_states", "make", "num_tasks", "suites", "task_instruction"]
