"""Several episodes of one cell stepped in lockstep, the policy queried once for all of them.

Each episode keeps everything it has when run alone by :func:`robustvla.eval.rollout.rollout`:
its env, its reset (seed and init state), its perturbations, and its own noise generator
seeded with its episode seed, from which it draws, query by query, the noise it would draw
alone. Only the model call is shared: a learned policy (:class:`BatchedRunner`) preprocesses
each observation and postprocesses each chunk on its own, as ``select_chunk`` does, and runs
the model once on a batch of exactly ``batch_size`` rows at every query, whatever the number of
episodes still running (the rows of finished episodes are filled with a copy of a running
one). An episode's actions then depend on its own inputs and on ``batch_size``, not on which
episodes share its batch or on its row. They are not the bits a batch of one gives (batched
matrix products and convolutions round differently), so the batch size is part of the cell
key (``EnvSettings.envs_per_worker``). Policies that are not batched (the expert, the random
policy) are one policy per episode, queried in turn (:class:`PerEpisodePolicies`).

Example:
    >>> import gymnasium as gym
    >>> from robustvla.eval.rollout import RandomPolicy
    >>> envs = [gym.make("Pendulum-v1") for _ in range(2)]
    >>> pols = PerEpisodePolicies([RandomPolicy(e.action_space, chunk_size=4) for e in envs])
    >>> res = rollout_lockstep(envs, pols, seeds=[0, 1], max_steps=10, n_action_steps=2)
    >>> [(r.length, r.n_queries) for r in res]
    [(10, 5), (10, 5)]
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np
import torch

from robustvla.eval.rollout import EpisodeResult, _record_step, _reset_policy, check_chunk


class BatchedRunner:
    """A :class:`~robustvla.policies.PolicyRunner` queried for several episodes at once (one
    noise generator per episode, the model run once on ``batch_size`` rows)."""

    def __init__(self, runner, batch_size: int):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.runner, self.batch_size = runner, int(batch_size)
        self.needs_images = getattr(runner, "needs_images", True)
        self.generators: dict[int, torch.Generator] = {}

    def reset_episode(self, slot: int, seed: int) -> None:
        """Episode ``slot``'s generator, seeded as ``PolicyRunner.reset(seed)`` seeds its own."""
        if not 0 <= slot < self.batch_size:
            raise ValueError(f"episode slot {slot} is outside a batch of {self.batch_size}")
        self.generators[slot] = torch.Generator().manual_seed(int(seed))

    @torch.inference_mode()  # bit-identical to no_grad, with less per-op bookkeeping (benchmarks/query_grad_mode.py)
    def select_chunks(self, observations: dict[int, dict]) -> dict[int, np.ndarray]:
        """``{episode: observation}`` of the episodes that query now -> ``{episode: (H, A) chunk}``."""
        r, cfg = self.runner, self.runner.policy.config
        slots = sorted(observations)
        rows = [r.preprocessor(r.observation_to_batch(observations[s])) for s in slots]
        noise = [torch.randn((1, cfg.chunk_size, cfg.max_action_dim), generator=self.generators[s]) for s in slots]
        fill = self.batch_size - len(rows)
        batch = _stack_rows(rows + [rows[0]] * fill)
        noise = torch.cat(noise + [torch.zeros_like(noise[0])] * fill).to(next(r.policy.parameters()).device)
        kwargs = {"num_steps": r.num_inference_steps} if r.num_inference_steps else {}
        actions = r.policy.predict_action_chunk(batch, noise=noise, **kwargs)
        return {s: r.postprocessor(actions[i : i + 1])[0].cpu().numpy().astype(np.float32) for i, s in enumerate(slots)}


def _stack_rows(rows: list[dict]) -> dict:
    """Preprocessed single-row batches as one batch: tensors concatenated along the batch,
    lists joined, anything else (scalars the pipeline carries along) from the first row."""
    out = {}
    for k, v in rows[0].items():
        if isinstance(v, torch.Tensor):
            out[k] = torch.cat([row[k] for row in rows])
        elif isinstance(v, list):
            out[k] = [x for row in rows for x in row[k]]
        else:
            out[k] = v
    return out


class PerEpisodePolicies:
    """One chunk policy per episode (the expert reads its own env's simulator), queried in turn."""

    def __init__(self, policies: Sequence):
        self.policies = list(policies)
        self.needs_images = any(getattr(p, "needs_images", True) for p in self.policies)

    def reset_episode(self, slot: int, seed: int) -> None:
        _reset_policy(self.policies[slot], seed)

    def select_chunks(self, observations: dict[int, dict]) -> dict[int, np.ndarray]:
        return {s: self.policies[s].select_chunk(obs) for s, obs in sorted(observations.items())}

    def episode_counters(self, slot: int) -> dict[str, int]:
        """The counts of the episode in ``slot`` that its policy keeps (BYOVLA's queries, edits,
        sensitive regions: ``episode_counters``), as a one-episode rollout records them."""
        return dict(getattr(self.policies[slot], "episode_counters", {}))


class _Episode:
    """One episode's state in a lockstep run: the steps of :func:`robustvla.eval.rollout.rollout`."""

    def __init__(self, env, seed, init_state, max_steps, recording):
        self.env, self.recording = env, recording
        options = {"init_state": init_state} if init_state is not None else None
        t0 = time.perf_counter()
        self.obs, self.info = env.reset(seed=seed, options=options)
        self.env_s, self.pol_s = time.perf_counter() - t0, 0.0
        self.base = getattr(env, "unwrapped", env)
        self.limit = max_steps or getattr(self.base, "max_episode_steps", None) or 10**9
        self.action_dim = int(np.prod(env.action_space.shape))
        if recording is not None and "task" in self.obs:
            recording.log_instruction(self.obs["task"])
        self.executed, self.planned, self.queue = [], [], []
        self.success, self.failure, self.n_queries, self.step_count = False, None, 0, 0
        self.done = self.limit <= 0
        if self.done:
            self.failure = "max_steps"

    def take_chunk(self, chunk, n_action_steps: int, seconds: float) -> None:
        self.queue = list(check_chunk(chunk, self.action_dim)[:n_action_steps])
        self.n_queries += 1
        self.pol_s += seconds

    def step(self) -> None:
        action = self.queue.pop(0)
        self.planned.append(np.asarray(action))
        if self.recording is not None:
            _record_step(self.recording, self.base, self.step_count, self.obs, self.info, action)
        t0 = time.perf_counter()
        self.obs, _, terminated, truncated, self.info = self.env.step(action)
        self.env_s += time.perf_counter() - t0
        self.executed.append(np.asarray(self.info.get("executed_action", np.clip(action, -1, 1))))
        if self.recording is not None:
            self.recording.log_action("executed", self.executed[-1])
        self.step_count += 1
        if self.info.get("success", False):
            self.success, self.done = True, True
        elif terminated or truncated:
            self.failure, self.done = self.info.get("failure_reason", "terminated" if terminated else "truncated"), True
        elif self.step_count >= self.limit:
            self.failure, self.done = "max_steps", True

    def result(self) -> EpisodeResult:
        if self.recording is not None:
            self.recording.set_step(self.step_count)
            self.recording.log_scene(self.base)  # the final state
            self.recording.log_event("success" if self.success else f"failure: {self.failure}", level="INFO" if self.success else "WARN")
        return EpisodeResult(self.success, self.step_count, None if self.success else self.failure, self.pol_s, self.env_s, self.n_queries, [], self.executed, self.planned)


def rollout_lockstep(
    envs: Sequence,
    policy,
    seeds: Sequence[int],
    init_states: Sequence[int | None] | None = None,
    max_steps: int | None = None,
    n_action_steps: int = 5,
    recordings: Sequence | None = None,
) -> list[EpisodeResult | Exception]:
    """One episode per env, stepped together; the episodes whose action queue is empty query
    ``policy.select_chunks`` together (``policy.reset_episode(i, seed)`` after env ``i``'s
    reset, as ``rollout`` resets its policy). Returns, per episode, its result or the exception
    that ended it (an env that raised, or a bad chunk, ends its episode only; a failed query
    ends every episode in it). An episode's ``policy_seconds`` is its share of each query."""
    n = len(envs)
    init_states = list(init_states) if init_states is not None else [None] * n
    recordings = list(recordings) if recordings is not None else [None] * n
    if not len(seeds) == len(init_states) == len(recordings) == n:
        raise ValueError(f"{n} envs need {n} seeds, init states and recordings; got {len(seeds)}, {len(init_states)}, {len(recordings)}")
    results: list[EpisodeResult | Exception | None] = [None] * n
    episodes: dict[int, _Episode] = {}
    for i in range(n):
        try:
            episodes[i] = _Episode(envs[i], seeds[i], init_states[i], max_steps, recordings[i])
            policy.reset_episode(i, seeds[i])
        except Exception as err:  # noqa: BLE001  this episode's error; the others go on
            results[i] = err
            episodes.pop(i, None)
    while episodes:
        asking = {i: ep.obs for i, ep in episodes.items() if not ep.done and not ep.queue}
        if asking:
            t0 = time.perf_counter()
            try:
                chunks = policy.select_chunks(asking)
            except Exception as err:  # noqa: BLE001  every episode of the query fails with it
                chunks = {i: err for i in asking}
            share = (time.perf_counter() - t0) / len(asking)
            for i in asking:
                try:
                    if isinstance(chunks[i], Exception):
                        raise chunks[i]
                    episodes[i].take_chunk(chunks[i], n_action_steps, share)
                except Exception as err:  # noqa: BLE001
                    results[i] = err
                    episodes.pop(i)
        for i in list(episodes):
            ep = episodes[i]
            if not ep.done:
                try:
                    ep.step()
                except Exception as err:  # noqa: BLE001
                    results[i] = err
                    episodes.pop(i)
                    continue
            if ep.done:
                results[i] = ep.result()
                episodes.pop(i)
    return results
