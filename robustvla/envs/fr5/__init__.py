"""The Fairino FR5 twin of the paper's real-robot experiments (Sec. 5.3), in MuJoCo.

- :mod:`~robustvla.envs.fr5.kinematics`: the published DH table, limits and speeds; a numpy DH chain;
- :mod:`~robustvla.envs.fr5.model`: the MJCF built from it (primitives), gripper, cameras, scene;
- :mod:`~robustvla.envs.fr5.controller`: differential IK (damped least squares);
- :mod:`~robustvla.envs.fr5.tasks`: the four tasks and their success predicates;
- :mod:`~robustvla.envs.fr5.env`: :class:`FR5Env`, LiberoEnv's gymnasium contract;
- :mod:`~robustvla.envs.fr5.perturbed`: the real-world noise analogues applied to an FR5 env.

``robustvla.envs.make("fr5_bowl_on_plate")`` or ``make("fr5", task=0)`` builds one.
"""

from __future__ import annotations

from robustvla.envs.fr5.env import CAMERAS, FR5Env, N_INIT_STATES
from robustvla.envs.fr5.kinematics import dh_forward
from robustvla.envs.fr5.tasks import MAX_STEPS, SUITE, TASK_NAMES, TASKS, task_index


def is_fr5(suite: str) -> bool:
    """Whether ``suite`` names the FR5 suite (``fr5``) or one of its tasks (``fr5_<task>``)."""
    return isinstance(suite, str) and (suite == SUITE or suite.startswith(SUITE + "_"))


def num_tasks() -> int:
    return len(TASKS)


def check_task(task) -> None:
    """Raise ``ValueError`` naming the valid tasks when ``task`` is not an FR5 task."""
    task_index(task)


def task_instruction(task) -> str:
    return TASKS[task_index(task)].instruction


def make(suite: str = SUITE, task: int | str = 0, **kwargs) -> FR5Env:
    """``make("fr5", task=i)`` or ``make("fr5_<task name>")`` (the name wins over ``task``)."""
    if not is_fr5(suite):
        raise ValueError(f"not an FR5 suite: {suite!r}; valid: {SUITE!r} or "
                         f"{', '.join(SUITE + '_' + n for n in TASK_NAMES)}")
    return FR5Env(task=task if suite == SUITE else suite, **kwargs)


__all__ = ["CAMERAS", "FR5Env", "MAX_STEPS", "N_INIT_STATES", "SUITE", "TASKS", "TASK_NAMES", "check_task",
           "dh_forward", "is_fr5", "make", "num_tasks", "task_index", "task_instruction"]
