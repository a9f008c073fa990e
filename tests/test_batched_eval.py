"""Lockstep evaluation with batched policy queries: each episode keeps its seed, init state,
perturbations and noise; its actions depend on the batch size only, which keys the cell."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustvla.eval import harness
from robustvla.eval.lockstep import BatchedRunner, PerEpisodePolicies, rollout_lockstep
from robustvla.eval.specs import Cell, EnvSettings
from robustvla.policies import PolicyRunner

torch.set_num_threads(1)
RES = 64


def _obs(seed: int, task: str = "put the cream cheese in the bowl") -> dict:
    rng = np.random.default_rng(seed)
    return {"pixels": {"image": rng.integers(0, 256, (RES, RES, 3), dtype=np.uint8), "image2": rng.integers(0, 256, (RES, RES, 3), dtype=np.uint8)},
            "agent_pos": rng.normal(size=8).astype(np.float32), "task": task}


EPISODES = {  # episode seed -> its observation at each of 3 queries (one with another instruction)
    11: [_obs(1), _obs(2), _obs(3)],
    22: [_obs(4), _obs(5, "pick up the black bowl and place it on the plate"), _obs(6)],
    33: [_obs(7), _obs(8), _obs(9)],
}


def _alone(runner: PolicyRunner, seed: int) -> list[np.ndarray]:
    runner.reset(seed=seed)
    return [runner.select_chunk(o) for o in EPISODES[seed]]


def _batched(runner: PolicyRunner, batch_size: int, seeds: list[int]) -> dict[int, list[np.ndarray]]:
    """The seeds' episodes sharing queries in slots 0.. of a batch of ``batch_size`` rows."""
    b = BatchedRunner(runner, batch_size)
    for slot, seed in enumerate(seeds):
        b.reset_episode(slot, seed)
    out = {s: [] for s in seeds}
    for q in range(3):
        chunks = b.select_chunks({slot: EPISODES[seed][q] for slot, seed in enumerate(seeds)})
        for slot, seed in enumerate(seeds):
            out[seed].append(chunks[slot])
    return out


def test_a_batch_of_one_is_the_single_query_bit_for_bit(small_pi0):
    runner, _ = small_pi0
    for seed in EPISODES:
        got = _batched(runner, 1, [seed])[seed]
        want = _alone(runner, seed)
        assert all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))


def test_an_episodes_chunks_depend_on_the_batch_size_only(small_pi0):
    """Not on its partners, its row, or how many rows are real (the rest are filled)."""
    runner, _ = small_pi0
    ref = _batched(runner, 4, [11, 22, 33])
    for seeds in ([33, 11, 22], [22], [11, 33]):
        got = _batched(runner, 4, seeds)
        for seed in seeds:
            assert all(np.array_equal(g, w) for g, w in zip(got[seed], ref[seed], strict=True)), (seeds, seed)
    for seed in EPISODES:  # the same computation as alone, up to rounding (each episode its own noise)
        np.testing.assert_allclose(np.stack(ref[seed]), np.stack(_alone(runner, seed)), atol=1e-4)
    assert not np.allclose(ref[11][0], ref[33][0], atol=1e-3)  # episodes do not share noise or inputs


def test_queries_under_inference_mode_are_the_no_grad_queries_bit_for_bit(small_pi0):
    """The query entry points run under ``torch.inference_mode``; the chunks equal those under
    ``torch.no_grad`` (what they ran under before), alone and batched, so no cell changes."""
    runner, _ = small_pi0
    for seed in EPISODES:
        runner.reset(seed=seed)
        with torch.no_grad():
            want = [PolicyRunner.select_chunk.__wrapped__(runner, o) for o in EPISODES[seed]]
        assert all(np.array_equal(g, w) for g, w in zip(_alone(runner, seed), want, strict=True))
    b = BatchedRunner(runner, 4)
    for slot, seed in enumerate(EPISODES):
        b.reset_episode(slot, seed)
    with torch.no_grad():
        want = BatchedRunner.select_chunks.__wrapped__(b, {slot: EPISODES[seed][0] for slot, seed in enumerate(EPISODES)})
    assert all(np.array_equal(_batched(runner, 4, list(EPISODES))[seed][0], want[slot]) for slot, seed in enumerate(EPISODES))


def test_an_instruction_first_embedded_by_a_query_still_trains(small_pi0):
    """The text encoder's process-wide cache is filled inside an inference-mode query; what it
    gives later, outside that mode, is a normal tensor (``encode`` stacks its cached rows), so a
    training step on that instruction can back-propagate through it."""
    from robustvla.policies.text_encoder import get_text_encoder

    runner, _ = small_pi0
    task = "a sentence no test embedded before the query 7f3c"
    runner.reset(seed=0)
    runner.select_chunk(_obs(0, task))
    cached = get_text_encoder().encode(task)
    assert not cached.is_inference()
    proj = torch.nn.Linear(cached.shape[-1], 2)
    proj(cached).sum().backward()  # raises for an inference tensor ("cannot be saved for backward")
    assert proj.weight.grad is not None and proj.weight.grad.abs().sum() > 0


def test_lockstep_rollout_ends_each_episode_on_its_own():
    import gymnasium as gym

    from robustvla.eval.rollout import RandomPolicy, rollout

    envs = [gym.make("Pendulum-v1") for _ in range(3)]
    pols = [RandomPolicy(e.action_space, chunk_size=4) for e in envs]
    res = rollout_lockstep(envs, PerEpisodePolicies(pols), seeds=[0, 1, 2], max_steps=9, n_action_steps=3)
    for seed, r in enumerate(res):
        alone = rollout(gym.make("Pendulum-v1"), RandomPolicy(envs[0].action_space, chunk_size=4), seed=seed, max_steps=9, n_action_steps=3)
        assert (r.length, r.n_queries, r.failure_reason) == (alone.length, alone.n_queries, alone.failure_reason) == (9, 3, "max_steps")
        np.testing.assert_array_equal(np.stack(r.actions), np.stack(alone.actions))


def test_a_failing_env_ends_only_its_episode():
    import gymnasium as gym

    from robustvla.eval.rollout import RandomPolicy

    class Broken(gym.Wrapper):
        def step(self, action):
            raise RuntimeError("simulator exploded")

    envs = [gym.make("Pendulum-v1"), Broken(gym.make("Pendulum-v1"))]
    res = rollout_lockstep(envs, PerEpisodePolicies([RandomPolicy(e.action_space, chunk_size=4) for e in envs]), seeds=[0, 1], max_steps=6, n_action_steps=2)
    assert res[0].length == 6 and isinstance(res[1], RuntimeError) and "exploded" in str(res[1])


def test_envs_per_worker_keys_the_cell_only_above_one():
    one, four = EnvSettings(), EnvSettings(envs_per_worker=4)
    cells = [Cell("random", "random-1", "libero_spatial", 0, "action/gaussian", env=e) for e in (one, four)]
    assert "envs_per_worker" not in cells[0].to_params()["env"]  # the params and key of cells from before
    assert cells[1].to_params()["env"]["envs_per_worker"] == 4 and cells[0].key != cells[1].key
    assert harness.cell_from_params(cells[1].to_params()) == cells[1]
    with pytest.raises(ValueError, match="envs_per_worker must be >= 1"):
        EnvSettings(envs_per_worker=0)
    assert harness._episode_blocks([0, 1, 2, 5, 6], 2) == [(0, 1), (2, 5), (6,)]


# ------------------------------------------------------------------ real simulator
def _digests(episodes: list[dict]) -> dict[int, tuple]:
    return {e["index"]: (e["seed"], e["init_state"], e["outcome"], e["length"], e["n_queries"], e["actions_digest"]) for e in episodes}


@pytest.mark.slow
def test_cell_episodes_are_the_same_with_any_grouping_in_lockstep(small_pi0):
    """The real small pi0 in LIBERO: a cell's episodes with 3 envs per worker are the same
    whether they run together or in other blocks; with a batch of one, the same as run one by
    one (the path of ``envs_per_worker=1``)."""
    from robustvla.policies import policy_version

    _, ckpt = small_pi0
    settings = dict(resolution=RES, n_action_steps=5, max_steps=15)

    def cell(n):
        return Cell(str(ckpt), policy_version(str(ckpt)), "libero_spatial", 0, "action/gaussian", episodes=3, env=EnvSettings(envs_per_worker=n, **settings))

    try:
        single = _digests([harness.run_episode(cell(1).to_params(), i) for i in range(3)])
        assert len({d[-1] for d in single.values()}) == 3 and all(d[2] == "failure" and d[3] == 15 for d in single.values())
        one_batch = _digests([ep for i in range(3) for ep in harness.run_episode_block(cell(1).to_params(), (i,), (None,))])
        assert one_batch == single
        together = _digests(harness.run_episode_block(cell(3).to_params(), (0, 1, 2), (None,) * 3))
        apart = _digests(harness.run_episode_block(cell(3).to_params(), (2,), (None,)) + harness.run_episode_block(cell(3).to_params(), (1, 0), (None,) * 2))
        assert together == apart
        assert {i: d[:5] for i, d in together.items()} == {i: d[:5] for i, d in single.items()}  # same seeds, starts, lengths, queries
    finally:
        harness._close_cached_envs()


@pytest.mark.slow
def test_run_cells_in_lockstep_blocks_resumes_to_the_same_episodes(small_pi0, tmp_path, capsys):
    """Through the sweep path: 3 episodes in blocks of 2 envs; a lost record is run again
    alone in its block and comes back the same. The progress bar counts episodes, not blocks."""
    from robustvla.policies import policy_version

    _, ckpt = small_pi0
    cell = Cell(str(ckpt), policy_version(str(ckpt)), "libero_spatial", 0, "clean", episodes=3, env=EnvSettings(resolution=RES, n_action_steps=5, max_steps=10, envs_per_worker=2))
    try:
        (summary,) = harness.run_cells([cell], tmp_path, workers=1, log_mlflow=False, progress=True)
        assert summary["episodes_done"] == 3 and summary["complete"]
        bar = capsys.readouterr().err
        assert " 0/3 " in bar and " 3/3 " in bar and "4/3" not in bar, bar  # 2 blocks, 3 episodes
        first = _digests(harness.load_episodes(cell, tmp_path))
        (harness.cell_dir(cell, tmp_path) / "episodes" / "00000.json").unlink()
        harness.run_cells([cell], tmp_path, workers=1, log_mlflow=False, progress=False)
        assert _digests(harness.load_episodes(cell, tmp_path)) == first
    finally:
        harness._close_cached_envs()


def test_only_flow_matching_checkpoints_and_per_episode_policies_step_in_lockstep(small_pi0, tmp_path):
    """Token heads (their per-episode decode counters) and policies that fail to load run a
    block one episode at a time, as with one env per worker."""
    _, ckpt = small_pi0
    try:
        assert harness._steps_in_lockstep("expert") and harness._steps_in_lockstep("random") and harness._steps_in_lockstep(f"byovla:{ckpt}")
        assert harness._steps_in_lockstep(str(ckpt))
        runner = harness.make_policy(str(ckpt), None)
        runner.policy.last_query_counters = {}  # what a token head (pi0-FAST, OpenVLA-style) carries
        assert not harness._steps_in_lockstep(str(ckpt))
        assert not harness._steps_in_lockstep(str(tmp_path / "no_such_checkpoint"))
    finally:
        harness._CACHE.pop(("policy", str(ckpt)), None)
