"""The scripted expert as a chunk policy, for :func:`robustvla.eval.rollout`.

Example:
    >>> import robustvla.envs as envs
    >>> from robustvla.eval.rollout import rollout
    >>> from robustvla.experts import ExpertPolicy, make_expert
    >>> env = envs.make("libero_spatial", task=0, render_every=10**6, cameras=("image",))
    >>> _ = env.reset(seed=0)
    >>> policy = ExpertPolicy(env, make_expert(env))
    >>> rollout(env, policy, seed=0, n_action_steps=1).success
    True
"""

from __future__ import annotations

import numpy as np


class ExpertPolicy:
    """Wrap an :class:`~robustvla.experts.Expert` as ``reset()`` / ``select_chunk(obs) -> (1, 7)``.

    The expert is privileged: it ignores ``obs`` and reads the simulator of ``env``. Run it with
    ``n_action_steps=1`` (each chunk is one action). ``reset()`` re-plans from the current sim
    state, so call it after the env's reset (as :func:`robustvla.eval.rollout` does)."""

    needs_images = False  # privileged: it reads the simulator, never the frames (the harness renders nothing for it)

    def __init__(self, env, expert):
        self.env = getattr(env, "unwrapped", env)
        self.expert = expert

    def reset(self) -> None:
        self.expert.reset()

    def select_chunk(self, obs: dict) -> np.ndarray:
        return np.asarray(self.expert.act(), dtype=np.float32)[None]
