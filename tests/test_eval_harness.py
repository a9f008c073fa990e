"""The evaluation harness: paired, resumable sweeps with MLflow runs and Rerun recordings."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mlflow
import numpy as np
import pytest

from robustvla.eval import harness
from robustvla.eval.specs import Cell, EnvSettings, PerturbationSpec, episode_seed
from robustvla.eval.stats import mcnemar_exact, paired_difference, wilson_interval
from robustvla.eval.sweep import SweepConfig, build_cells, load_sweep_config, results_table, run_sweep

SMALL_ENV = {"resolution": 64, "n_action_steps": 5, "max_steps": 12}


# ------------------------------------------------------------------ statistics (fast)
def test_wilson_interval_known_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(50, 50)
    assert hi == 1.0 and lo > 0.9


def test_paired_tests():
    a = np.array([1, 1, 1, 1, 1, 1, 1, 1, 0, 1], bool)
    b = np.array([0, 0, 0, 0, 0, 0, 1, 1, 0, 1], bool)
    m = mcnemar_exact(a, b)
    assert (m["a_only"], m["b_only"]) == (6, 0) and m["p_value"] == pytest.approx(2 * 0.5**6)
    d = paired_difference(a, b)
    assert d["diff"] == pytest.approx(0.6) and d["ci_low"] < 0.6 < d["ci_high"] and d["p_value"] < 0.01
    with pytest.raises(ValueError):
        mcnemar_exact(a, b[:3])


def test_episode_seeds_are_paired_and_distinct():
    s = {episode_seed(0, "libero_spatial", t, i) for t in range(3) for i in range(50)}
    assert len(s) == 150
    c1 = Cell("expert", "v1", "libero_spatial", 0, "action/gaussian", episodes=3)
    c2 = Cell("random", "v2", "libero_spatial", 0, "observation/shift", episodes=3)
    assert [c1.episode(i) for i in range(3)] == [c2.episode(i) for i in range(3)]
    assert c1.key != Cell("expert", "v2", "libero_spatial", 0, "action/gaussian", episodes=3).key
    assert c1.key == Cell("expert", "v1", "libero_spatial", 0, "action/gaussian", episodes=9).key


@pytest.mark.parametrize(
    "config, message",
    [
        ({"policies": ["random"], "perturbations": ["action/nope"]}, "unknown perturbation"),
        ({"policies": ["random"], "perturbations": ["action/gaussian:sigmaa=1"]}, "sigma"),
        ({"policies": ["random"], "tasks": [42]}, "valid task ids"),
        ({"policies": ["random"], "executor": "slurm"}, "valid: process, ray"),
        ({"policies": ["random"], "epsiodes": 3}, "unknown sweep config keys"),
        ({"policies": ["random"], "env": {"res": 3}}, "unknown env settings"),
        ({"perturbations": ["clean"]}, "at least one entry in 'policies'"),
    ],
)
def test_bad_config_fails_before_any_episode(config, message, tmp_path, monkeypatch):
    monkeypatch.setattr(harness, "run_episode", lambda *a, **k: pytest.fail("an episode ran"))
    with pytest.raises(ValueError, match=message):
        run_sweep(SweepConfig.from_dict(config), root=tmp_path)


def test_config_files(tmp_path):
    y = tmp_path / "s.yaml"
    y.write_text("policies: [random]\ntasks: [0, 1]\nperturbations: [clean, action/uniform]\nlevels: [0.1, 0.2]\nepisodes: 2\n")
    cells = build_cells(load_sweep_config(y))
    assert len(cells) == 2 * (1 + 2)
    assert {c.perturbation for c in cells} == {"clean", "action/uniform@0.1", "action/uniform@0.2"}
    t = tmp_path / "s.toml"
    t.write_text('policies = ["random"]\nperturbations = ["all"]\n')
    assert len(build_cells(load_sweep_config(t))) == 18
    with pytest.raises(ValueError, match=".yaml, .yml or .toml"):
        (tmp_path / "s.json").write_text("{}")
        load_sweep_config(tmp_path / "s.json")


def test_mixed_spec_draws_one_input_and_one_output_side():
    from robustvla import perturbations as P

    spec = PerturbationSpec("mixed")
    pairs = {tuple(p.name for p in spec.build(s)) for s in range(40)}
    assert len(pairs) > 5
    for inp, out in pairs:
        assert inp in P.INPUT_SIDE and out in P.OUTPUT_SIDE


# ------------------------------------------------------------------ real simulator
@pytest.mark.slow
def test_expert_sweep_writes_runs_and_resumes_without_duplicates(tmp_path, mlflow_store, monkeypatch):
    cfg = SweepConfig.from_dict({"policies": ["expert"], "tasks": [0], "perturbations": ["action/uniform"], "episodes": 2, "env": {"resolution": 64, "n_action_steps": 1}, "record_episodes": 1, "profile": "smoke"})
    real = harness.run_episode
    calls = []

    def crash_on_second(*args, **kwargs):
        calls.append(args[1])
        if len(calls) == 2:
            raise KeyboardInterrupt("killed")
        return real(*args, **kwargs)

    monkeypatch.setattr(harness, "run_episode", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(cfg, root=tmp_path, progress=False)
    (cell,) = build_cells(cfg)
    folder = harness.cell_dir(cell, tmp_path)
    first = folder / "episodes" / "00000.json"
    assert first.exists() and not (folder / "episodes" / "00001.json").exists()
    stamp = first.stat().st_mtime_ns
    calls.clear()
    monkeypatch.setattr(harness, "run_episode", lambda *a, **k: (calls.append(a[1]), real(*a, **k))[1])
    df = run_sweep(cfg, root=tmp_path, progress=False)
    assert calls == [1] and first.stat().st_mtime_ns == stamp
    assert sorted(p.name for p in (folder / "episodes").glob("*.json")) == ["00000.json", "00001.json"]
    row = df.iloc[0]
    assert row.episodes_done == 2 and row.success_rate == 1.0 and row.ci_low < 1.0
    runs = mlflow.search_runs(experiment_names=["robustvla/smoke/eval"], output_format="list")
    assert len(runs) == 1 and runs[0].data.metrics["success_rate"] == 1.0
    assert runs[0].data.params["perturbation"] == "action/uniform" and "version.mujoco" in runs[0].data.params
    arts = {a.path for a in mlflow.MlflowClient().list_artifacts(runs[0].info.run_id)}
    assert "episodes.csv" in arts and "rerun" in arts
    # the recording holds the logged entities
    rrd = next((folder / "recordings").glob("*.rrd"))
    exe = Path(sys.executable).with_name("rerun")
    subprocess.run([str(exe), "rrd", "verify", str(rrd)], check=True, capture_output=True)
    printed = subprocess.run([str(exe), "rrd", "print", "--verbose", str(rrd)], capture_output=True, text=True).stdout
    for entity in ("cameras/image/observed", "cameras/image/rendered", "cameras/image2/observed", "action/policy", "action/executed", "world/eef", "world/eef_path", "world/objects", "instruction", "events"):
        assert entity in printed, entity
    # running it again logs nothing new
    run_sweep(cfg, root=tmp_path, progress=False)
    assert len(mlflow.search_runs(experiment_names=["robustvla/smoke/eval"], output_format="list")) == 1


@pytest.mark.slow
def test_two_policies_meet_identical_perturbation_draws(spatial_env):
    from robustvla import perturbations as P
    from robustvla.envs import PerturbedEnv
    from robustvla.eval.rollout import RandomPolicy, rollout

    deltas = []
    for policy_seed in (1, 2):
        env = PerturbedEnv(spatial_env, [P.make("action/uniform")])
        policy = RandomPolicy(env.action_space, chunk_size=5, scale=0.5, seed=policy_seed, reseed_per_episode=False)
        res = rollout(env, policy, seed=7, init_state=0, max_steps=10, n_action_steps=5)
        deltas.append(np.asarray(res.actions) - np.asarray(res.policy_actions))
    assert not np.allclose(np.asarray(res.policy_actions)[:, 0], 0)
    assert not np.allclose(deltas[0], 0)
    np.testing.assert_allclose(deltas[0], deltas[1], atol=1e-6)


@pytest.mark.slow
def test_ray_executor_matches_process_executor(tmp_path):
    """Ray's remote worker and the in-process executor write the same episodes (the spawned
    process pool against in-process: test_one_pool_for_many_cells_matches_cell_by_cell)."""
    cfg = {"policies": ["random"], "tasks": [0], "perturbations": ["action/gaussian"], "episodes": 2, "env": SMALL_ENV, "workers": 1, "record_episodes": 0}
    by = {}
    for executor in ("process", "ray"):
        df = run_sweep(SweepConfig.from_dict({**cfg, "executor": executor}), root=tmp_path / executor, progress=False)
        (cell,) = build_cells(SweepConfig.from_dict(cfg))
        eps = harness.load_episodes(cell, tmp_path / executor)
        by[executor] = [(e["index"], e["seed"], e["length"], e["success"], e["actions_digest"]) for e in eps]
        assert df.iloc[0].episodes_done == 2
    assert by["process"] == by["ray"]
    import ray

    ray.shutdown()


def test_modality_summary_has_table1_shape():
    import pandas as pd

    from robustvla.eval.sweep import modality_summary

    rows = []
    for pol, base in (("pi0", 0.5), ("robustvla", 0.7)):
        for t in (0, 1):
            for pert, sr in (("clean", 0.9), ("action/gaussian", base), ("action/bias", base - 0.2), ("observation/shift", base + 0.1)):
                rows.append({"policy": pol, "task": t, "perturbation": pert, "success_rate": sr})
    table = modality_summary(pd.DataFrame(rows))
    assert list(table.index) == ["clean", "action/gaussian", "action/bias", "observation/shift", "average action", "average observation", "average (all perturbations)"]
    assert table.loc["average action", "pi0"] == pytest.approx(0.4)
    assert table.loc["average (all perturbations)", "robustvla"] == pytest.approx((0.7 + 0.5 + 0.8) / 3)
    assert table.loc["clean", "pi0"] == pytest.approx(0.9)


@pytest.mark.slow
def test_one_pool_for_many_cells_matches_cell_by_cell(tmp_path):
    """run_sweep queues every cell's episodes on one pool of 2 workers; each cell's episodes
    equal those of the same cell run alone in-process, and a cell given twice runs once."""
    cfg = SweepConfig.from_dict({"policies": ["random"], "tasks": [0], "perturbations": ["action/gaussian", "observation/gaussian"], "episodes": 2, "env": SMALL_ENV, "workers": 2, "record_episodes": 0})
    cells = build_cells(cfg)
    pooled = harness.run_cells(cells + cells[:1], tmp_path / "pool", workers=2, log_mlflow=False, progress=False)
    assert [s["episodes_done"] for s in pooled] == [2, 2, 2]
    for cell in cells:
        harness.run_cell(cell, tmp_path / "alone", workers=1, log_mlflow=False, progress=False)
        digests = {root: [(e["index"], e["seed"], e["length"], e["actions_digest"]) for e in harness.load_episodes(cell, tmp_path / root)] for root in ("pool", "alone")}
        assert digests["pool"] == digests["alone"] and len(digests["pool"]) == 2
    from robustvla.track.versions import machine_description

    assert {e["machine"] for e in harness.load_episodes(cells[0], tmp_path / "pool")} == {machine_description()}  # each record names its machine
    # the two perturbations act differently on the same episodes
    a, b = (harness.load_episodes(c, tmp_path / "pool")[0]["actions_digest"] for c in cells)
    assert a != b


def test_a_worker_keeps_one_env_group_built_and_the_jobs_come_grouped(monkeypatch):
    """A LIBERO env holds about 0.7 GB: a worker keeps the envs of MAX_ENV_GROUPS (suite, task,
    settings) groups, the least recently used closed first, and a sweep's cells come grouped by
    env so that it switches once per group."""
    import robustvla.envs as envs_module

    built, closed = [], []

    class FakeEnv:
        def __init__(self, suite, task, **kw):
            self.name = (suite, task, len(built))
            built.append(self.name)

        def close(self):
            closed.append(self.name)

    monkeypatch.setattr(envs_module, "make", FakeEnv)
    monkeypatch.setattr(harness, "MAX_ENV_GROUPS", 1)
    harness._close_cached_envs()
    es = EnvSettings(**SMALL_ENV)
    try:
        t0 = [harness._group_env("libero_spatial", 0, es, slot) for slot in range(3)]
        assert harness._group_env("libero_spatial", 0, es, 1) is t0[1] and not closed  # the same group: reused
        harness._group_env("libero_spatial", 1, es, 0)
        assert sorted(closed) == sorted(e.name for e in t0)  # another group: the first one's three envs closed
        monkeypatch.setattr(harness, "MAX_ENV_GROUPS", 2)
        harness._group_env("libero_spatial", 2, es, 0)
        assert len(closed) == 3  # two groups fit
        harness._group_env("libero_spatial", 1, es, 0)  # task 1 used again: task 2 is now the least recent
        harness._group_env("libero_spatial", 3, es, 0)
        assert closed[-1][:2] == ("libero_spatial", 2) and len(closed) == 4
    finally:
        harness._close_cached_envs()
    # a perturbation-major sweep comes task-major (each group's cells in their order)
    cfg = SweepConfig.from_dict({"policies": ["random"], "tasks": [0, 1], "perturbations": ["action/gaussian", "observation/gaussian"], "episodes": 1, "env": SMALL_ENV, "workers": 1})
    cells = build_cells(cfg)
    order = [(c.task, c.perturbation) for c in harness.grouped_by_env(cells)]
    assert order == [(0, "action/gaussian"), (0, "observation/gaussian"), (1, "action/gaussian"), (1, "observation/gaussian")], order
    assert [c.task for c in cells] != [t for t, _ in order]  # build_cells gives them perturbation-major: the grouping did this


@pytest.mark.slow
def test_closing_a_workers_env_closes_the_distractor_scenes_built_on_it():
    """An irrelevant-objects cell builds a distractor scene (a LIBERO env of its own) on each
    slot env; evicting the slot env closes its scene too, so a worker's memory stays bounded."""
    from robustvla import perturbations as P
    from robustvla.envs.distractors import OBJECTS, AddDistractors

    harness._close_cached_envs()
    try:
        base = harness._group_env("libero_spatial", 0, EnvSettings(**SMALL_ENV), 0)
        scene = AddDistractors(base, P.make(OBJECTS)).unwrapped
        assert scene._rs is not None and scene is not base
    finally:
        harness._close_cached_envs()
    assert scene._rs is None


class _OneActionPolicy:
    """Looks at images and returns one action per query (the OpenVLA-style head's shape)."""

    needs_images = True

    def reset(self, seed=None):
        pass

    def select_chunk(self, obs):
        return np.zeros((1, 7), np.float32)


def test_a_query_on_a_repeated_frame_is_an_error_not_an_episode():
    """A policy returning fewer actions than the env's render period would see stale frames on
    most queries: the rollout refuses (the harness records it as an error, never as a failure)."""
    from robustvla.envs.toy import ToyCameraEnv
    from robustvla.eval.rollout import rollout

    with pytest.raises(ValueError, match="repeated frame: the env renders every 5 steps, the policy's last chunk executed 1 actions"):
        rollout(ToyCameraEnv(render_every=5), _OneActionPolicy(), seed=0, max_steps=10, n_action_steps=5)
    res = rollout(ToyCameraEnv(render_every=1), _OneActionPolicy(), seed=0, max_steps=10, n_action_steps=5)
    assert res.length == 10 and res.n_queries == 10


@pytest.mark.parametrize("chunk_size, expected", [(1, 1), (10, 10), (50, 10)])
def test_a_checkpoint_returning_fewer_actions_is_queried_and_rendered_at_each_of_them(tmp_path, chunk_size, expected):
    """One rule for the sweeps' env settings, the inference timing and the backbone benchmark:
    steps between queries are the checkpoint's actions per query, capped at n_action_steps; the
    expert, random, lerobot and BYOVLA-wrapped policies query as the rule says for what they wrap."""
    from robustvla.eval.sweep import policy_env

    ckpt = tmp_path / "pretrained_model"
    ckpt.mkdir()
    (ckpt / "config.json").write_text(json.dumps({"chunk_size": chunk_size}))
    (ckpt / "model.safetensors").write_bytes(b"")  # read by nobody: only the config is opened
    assert harness.steps_per_query(str(ckpt), 10) == expected
    assert harness.steps_per_query(harness.BYOVLA_PREFIX + str(ckpt), 10) == expected
    for spec in ("expert", "random", "lerobot:some/hub-id"):
        assert harness.steps_per_query(spec, 10) == 10
    env = EnvSettings(n_action_steps=10)
    assert policy_env(str(ckpt), env).n_action_steps == expected
    assert policy_env("expert", env) == env
