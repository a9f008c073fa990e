"""Privileged scripted experts for LIBERO: closed-loop pick-and-place, start perturbations, and
a policy adapter for :func:`robustvla.eval.rollout`.

- :func:`make_expert` (env, config) -> :class:`Expert` (``reset()``, ``act()``, ``done``), or
  :class:`UnsupportedTask` naming why the task's goal is not handled; :class:`ExpertConfig`
  names every threshold of the expert's phases;
- :func:`supported_tasks` (suite) -> {task id: None or reason}, from the BDDL goals alone;
- :func:`perturb_start` (env, rng, joint_noise, object_shift): seeded start variation;
- :func:`reset_random` (env, seed): ``env.reset(seed=seed)`` with LIBERO's fixture-relative
  placement fixed for soft resets (objects that start on a fixture);
- :class:`ExpertPolicy` (env, expert): ``reset()`` / ``select_chunk(obs)`` for rollouts.
"""

from __future__ import annotations

from robustvla.experts.config import ExpertConfig
from robustvla.experts.perturb import DEFAULT_JOINT_NOISE, DEFAULT_OBJECT_SHIFT, perturb_start, reset_random
from robustvla.experts.pick_place import Expert, Subgoal, UnsupportedTask, make_expert, supported_tasks
from robustvla.experts.policy import ExpertPolicy

EXPERT_VERSION = "2"  # bump when the expert's behaviour changes (evaluation results are keyed by it)

__all__ = [
    "EXPERT_VERSION",
    "DEFAULT_JOINT_NOISE",
    "DEFAULT_OBJECT_SHIFT",
    "Expert",
    "ExpertConfig",
    "ExpertPolicy",
    "Subgoal",
    "UnsupportedTask",
    "make_expert",
    "perturb_start",
    "reset_random",
    "supported_tasks",
]
