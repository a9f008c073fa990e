"""Run a policy in an env with action chunks: execute ``k`` of the ``H`` predicted actions,
then query again. Images are needed only at queries, so an env built with
``render_every=k`` renders only then (a recording renders every step).

A policy is anything with ``reset()`` (or ``reset(seed=...)``: it then gets the episode seed,
so a sampling policy draws the same noise in every re-run of an episode) and
``select_chunk(obs) -> (H, action_dim) array``.

Example:
    >>> import numpy as np, gymnasium as gym
    >>> env = gym.make("Pendulum-v1")
    >>> pol = RandomPolicy(env.action_space, chunk_size=4, seed=0)
    >>> res = rollout(env, pol, seed=0, max_steps=10, n_action_steps=2)
    >>> res.length, res.n_queries
    (10, 5)
"""

from __future__ import annotations

import inspect
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np


class ChunkPolicy(Protocol):
    def reset(self) -> None: ...

    def select_chunk(self, obs: dict) -> np.ndarray: ...


class RandomPolicy:
    """Uniform random actions from the action space, seeded (a plumbing and reference policy)."""

    def __init__(self, action_space, chunk_size: int = 10, seed: int = 0, scale: float = 1.0, reseed_per_episode: bool = True):
        self.low, self.high = np.asarray(action_space.low), np.asarray(action_space.high)
        self.chunk_size, self.seed, self.scale = chunk_size, seed, scale
        self.reseed_per_episode = reseed_per_episode  # False: the policy's own seed every episode
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed if (seed is not None and self.reseed_per_episode) else self.seed)

    def select_chunk(self, obs: dict) -> np.ndarray:
        u = self.rng.uniform(self.low, self.high, size=(self.chunk_size, self.low.size))
        return (u * self.scale).astype(np.float32)


@dataclass
class EpisodeResult:
    success: bool
    length: int
    failure_reason: str | None
    policy_seconds: float
    env_seconds: float
    n_queries: int
    frames: list = field(default_factory=list, repr=False)  # observed agent-view frames at queries
    actions: list = field(default_factory=list, repr=False)  # executed actions
    policy_actions: list = field(default_factory=list, repr=False)  # what the policy asked for

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("frames", "actions", "policy_actions"):
            d.pop(k)
        return d


def rollout(
    env,
    policy: ChunkPolicy,
    seed: int | None = None,
    init_state: int | None = None,
    max_steps: int | None = None,
    n_action_steps: int = 5,
    recording=None,
    keep_frames: bool = False,
) -> EpisodeResult:
    """One episode; returns success, length, failure reason and timing.

    ``recording`` (a :class:`robustvla.track.Recording`) gets cameras, policy and executed
    actions, the end-effector path and success/failure events."""
    options = {"init_state": init_state} if init_state is not None else None
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed, options=options)
    env_s, pol_s = time.perf_counter() - t0, 0.0
    base = getattr(env, "unwrapped", env)
    limit = max_steps or getattr(base, "max_episode_steps", None) or 10**9
    action_dim = int(np.prod(env.action_space.shape))
    _reset_policy(policy, seed)
    if recording is not None and "task" in obs:
        recording.log_instruction(obs["task"])
    frames, executed, planned, queue = [], [], [], []
    success, failure, n_queries, step, queried, per_query = False, None, 0, 0, False, 0
    while step < limit:
        if not queue:
            if not info.get("rendered", True) and getattr(policy, "needs_images", True):
                raise ValueError(f"policy queried at step {step} on a repeated frame: the env renders every {getattr(base, 'render_every', '?')} steps, "
                                 f"the policy's last chunk executed {per_query} actions; render every {per_query} steps (the actions executed per query)")
            t0 = time.perf_counter()
            chunk = check_chunk(policy.select_chunk(obs), action_dim)
            pol_s += time.perf_counter() - t0
            n_queries += 1
            queue = list(chunk[:n_action_steps])
            per_query = len(queue)
            queried = True
            if keep_frames and "pixels" in obs and info.get("rendered", True):  # a new frame, not a repeat
                frames.append(next(iter(obs["pixels"].values())))
        action = queue.pop(0)
        planned.append(np.asarray(action))
        if recording is not None:
            _record_step(recording, base, step, obs, info, action)
            if queried and hasattr(policy, "record_query"):  # what the policy adds per query (BYOVLA: its edits)
                policy.record_query(recording)
        queried = False
        t0 = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        env_s += time.perf_counter() - t0
        executed.append(np.asarray(info.get("executed_action", np.clip(action, -1, 1))))
        if recording is not None:
            recording.log_action("executed", executed[-1])
        step += 1
        if info.get("success", False):
            success = True
            break
        if terminated or truncated:
            failure = info.get("failure_reason", "terminated" if terminated else "truncated")
            break
    else:
        failure = "max_steps"
    if success:
        failure = None
    if recording is not None:
        recording.set_step(step)
        recording.log_scene(base)  # the final state
        recording.log_event("success" if success else f"failure: {failure}", level="INFO" if success else "WARN")
    return EpisodeResult(success, step, failure, pol_s, env_s, n_queries, frames, executed, planned)


def check_chunk(chunk, action_dim: int) -> np.ndarray:
    """``chunk`` as an ``(H, action_dim)`` float array; ``ValueError`` for any other shape or a
    non-finite action (a policy bug, reported as such rather than deep inside the simulator)."""
    arr = np.asarray(chunk)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != action_dim or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"the policy returned an action chunk of shape {arr.shape} and dtype {arr.dtype}; expected (H, {action_dim}) numbers, H >= 1")
    if not np.all(np.isfinite(arr)):
        raise ValueError("the policy returned a non-finite action (NaN or inf)")
    return arr


def _reset_policy(policy, seed: int | None) -> None:
    try:
        accepts_seed = "seed" in inspect.signature(policy.reset).parameters
    except (TypeError, ValueError):
        accepts_seed = False
    policy.reset(seed=seed) if accepts_seed else policy.reset()


def _record_step(rec, base, step: int, obs: dict, info: dict, action) -> None:
    rec.set_step(step, sim_time=step * 0.05)
    if "pixels" in obs and info.get("rendered", True):  # a new frame, not a repeat
        rec.log_cameras(obs["pixels"], kind="observed")  # as the policy saw it (perturbed)
        rec.log_cameras(info.get("pixels_clean", obs["pixels"]), kind="rendered")  # the clean render
    rec.log_action("policy", action)
    rec.log_scene(base)  # the MuJoCo scene in 3D (body poses)
    if "agent_pos" in obs:
        rec.log_eef(np.asarray(obs["agent_pos"])[:3])
    if hasattr(base, "object_positions"):
        rec.log_objects(base.object_positions())
