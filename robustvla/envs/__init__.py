"""LIBERO and the FR5 twin as gymnasium environments.

``make(suite, task=..., **kwargs)`` builds :class:`LiberoEnv`, or for ``suite="fr5"`` /
``"fr5_<task>"`` an :class:`~robustvla.envs.fr5.FR5Env` (:mod:`robustvla.envs.fr5`); see their
modules for conventions. ``check_task``, ``num_tasks`` and ``task_instruction`` take either.
"""

from __future__ import annotations

from robustvla.envs import fr5
from robustvla.envs import libero_env as _libero
from robustvla.envs.fr5 import FR5Env
from robustvla.envs.libero_env import (
    CAMERAS,
    PHYSICS,
    SUITE_MAX_STEPS,
    LiberoEnv,
    init_states,
    suites,
)
from robustvla.envs.perturbed import PerturbedEnv

#: Version of the simulation for given settings (physics, rendering, visuals, the simulator
#: side of the perturbations): part of every cell key. Bump it with any change that alters
#: episodes, so that cached episodes of the old version are not mixed with new ones.
ENV_VERSION = 1


def make(suite: str = "libero_spatial", task: int = 0, **kwargs) -> LiberoEnv | FR5Env:
    """Build a LIBERO task env, or an FR5 one (``suite="fr5"`` with ``task`` 0..3, or
    ``"fr5_<task name>"``). ``kwargs``: resolution, cameras, render_every, lite, fast_visuals,
    msaa, physics, max_episode_steps, settle_steps (see :class:`LiberoEnv`, :class:`FR5Env`)."""
    if fr5.is_fr5(suite):
        return fr5.make(suite, task=task, **kwargs)
    return LiberoEnv(suite=suite, task=task, **kwargs)


def check_task(suite: str, task: int) -> None:
    """Raise ``ValueError`` naming the valid task ids when ``task`` is not one of ``suite``'s."""
    if fr5.is_fr5(suite):
        fr5.check_task(task)
        return
    _libero.check_task(suite, task)


def num_tasks(suite: str) -> int:
    return fr5.num_tasks() if fr5.is_fr5(suite) else _libero.num_tasks(suite)


def task_instruction(suite: str, task: int) -> str:
    return fr5.task_instruction(task) if fr5.is_fr5(suite) else _libero.task_instruction(suite, task)


__all__ = ["CAMERAS", "ENV_VERSION", "FR5Env", "PHYSICS", "SUITE_MAX_STEPS", "LiberoEnv", "PerturbedEnv", "check_task", "init_states", "make", "num_tasks", "suites", "task_instruction"]
