"""Outcomes of the evaluation harness: success, failure, error — errors never pass as failures.

Cheap versions of the fault campaign's key checks (``benchmarks/faults.py`` runs them at scale
on the real simulator): a small gymnasium env stands in for LIBERO, so these run in seconds.
"""

from __future__ import annotations

import json
import os
import sys

import gymnasium as gym
import numpy as np
import pytest

from robustvla.eval import harness
from robustvla.eval.specs import Cell, EnvSettings
from robustvla.eval.sweep import results_table

ENV = EnvSettings(max_steps=12, n_action_steps=2)


class ScriptedPolicy:
    """Zero actions; raises ``KeyError`` on the second query of the episodes whose seed is odd
    while ``broken`` is set (the preflight's single query always passes)."""

    needs_images = False
    broken = True

    def __init__(self, shape=(4, 1)):
        self.shape = shape

    def reset(self, seed=None):
        self.queries, self.seed = 0, seed

    def select_chunk(self, obs):
        self.queries += 1
        if ScriptedPolicy.broken and self.queries == 2 and self.seed % 2:
            raise KeyError("observation.missing")
        return np.zeros(self.shape, np.float32)


@pytest.fixture()
def small_env(monkeypatch):
    """Pendulum instead of LIBERO; every policy spec builds a :class:`ScriptedPolicy`."""
    monkeypatch.setattr(harness, "_group_env", lambda suite, task, env, slot=0: gym.make("Pendulum-v1").unwrapped)
    monkeypatch.setattr(harness, "make_policy", lambda spec, env, chunk_size=10: ScriptedPolicy())
    monkeypatch.setattr(ScriptedPolicy, "broken", True)


def _cell(episodes=4, policy="random"):
    return Cell(policy, "v1", "libero_spatial", 0, "clean", episodes=episodes, env=ENV)


def _odd(cell):
    return [i for i in range(cell.episodes) if cell.episode(i)[1] % 2]


def test_an_erroring_policy_is_an_error_not_a_failure_and_not_in_the_rate(small_env, tmp_path):
    cell = _cell()
    odd = _odd(cell)
    assert 0 < len(odd) < cell.episodes  # the seeds give both kinds
    summary = harness.run_cell(cell, tmp_path, log_mlflow=False, progress=False)
    eps = {e["index"]: e for e in harness.load_episodes(cell, tmp_path)}
    for i, e in eps.items():
        if i in odd:
            assert e["outcome"] == "error" and e["failure_reason"] is None and e["error"] == "KeyError: 'observation.missing'"
            assert "Traceback" in e["traceback"] and "select_chunk" in e["traceback"]
        else:
            assert e["outcome"] == "failure" and e["failure_reason"] == "max_steps" and e["length"] == 12
    assert summary["errors"] == len(odd) and summary["episodes_done"] == cell.episodes - len(odd)
    assert summary["success_rate"] == 0.0 and not summary["complete"]
    table = results_table(tmp_path, [cell])
    with pytest.raises(harness.IncompleteCellsError, match="KeyError") as err:
        harness.check_complete(table)
    assert len(err.value.cells) == 1 and f"{len(odd)} errored" in err.value.cells[0]


def test_a_rerun_retries_errored_episodes_and_keeps_finished_ones(small_env, tmp_path, monkeypatch):
    cell = _cell()
    harness.run_cell(cell, tmp_path, log_mlflow=False, progress=False)
    folder = harness.cell_dir(cell, tmp_path) / "episodes"
    stamps = {p.name: p.stat().st_mtime_ns for p in folder.glob("*.json")}
    ran = []
    real = harness.run_episode
    monkeypatch.setattr(harness, "run_episode", lambda *a: (ran.append(a[1]), real(*a))[1])
    monkeypatch.setattr(ScriptedPolicy, "broken", False)
    summary = harness.run_cell(cell, tmp_path, log_mlflow=False, progress=False)
    assert ran == _odd(cell)
    for i in range(cell.episodes):
        name = f"{i:05d}.json"
        assert (folder / name).stat().st_mtime_ns != stamps[name] if i in ran else (folder / name).stat().st_mtime_ns == stamps[name]
    assert summary["errors"] == 0 and summary["episodes_done"] == cell.episodes and summary["complete"]
    harness.check_complete(results_table(tmp_path, [cell]))  # nothing to list


def test_preflight_stops_a_wrongly_shaped_policy_before_any_episode(small_env, tmp_path, monkeypatch):
    monkeypatch.setattr(harness, "make_policy", lambda spec, env, chunk_size=10: ScriptedPolicy(shape=(4, 3)))
    monkeypatch.setattr(harness, "run_episode", lambda *a: pytest.fail("an episode ran"))
    with pytest.raises(harness.PolicyLoadError, match=r"policy 'random' failed its check.*shape \(4, 3\).*expected \(H, 1\)"):
        harness.run_cell(_cell(), tmp_path, log_mlflow=False, progress=False)
    assert not list(tmp_path.rglob("episodes/*.json"))


def test_a_folder_that_is_not_a_checkpoint_fails_the_eval_command(tmp_path, capsys, monkeypatch):
    from robustvla.cli import main

    monkeypatch.setattr(harness, "run_episode", lambda *a: pytest.fail("an episode ran"))
    (tmp_path / "not_a_checkpoint").mkdir()
    code = main(["eval", "--policy", str(tmp_path / "not_a_checkpoint"), "--tasks", "0", "--episodes", "1", "--results-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "not_a_checkpoint" in err and "cannot be loaded" in err and "holds no checkpoint" in err


def test_a_foreign_checkpoint_is_named_by_the_preflight(small_env, tmp_path, monkeypatch):
    """A lerobot checkpoint of another policy type (config.json + weights) fails before any episode."""
    from robustvla.policies import loading

    ckpt = tmp_path / "act"
    ckpt.mkdir()
    (ckpt / "config.json").write_text(json.dumps({"type": "act"}))
    (ckpt / "model.safetensors").write_bytes(b"\0" * 16)
    monkeypatch.setattr(harness, "make_policy", lambda spec, env, chunk_size=10: loading.load_policy(spec))
    monkeypatch.setattr(harness, "run_episode", lambda *a: pytest.fail("an episode ran"))
    cell = Cell(str(ckpt), harness.policy_version(str(ckpt)), "libero_spatial", 0, "clean", episodes=1, env=ENV)
    with pytest.raises(harness.PolicyLoadError, match=rf"policy '{ckpt}' failed its check.*'act' policy; valid: robustvla_pi0"):
        harness.run_cell(cell, tmp_path / "r", log_mlflow=False, progress=False)


def test_a_damaged_episode_record_is_named_never_reported_and_rerun(small_env, tmp_path):
    cell = _cell(episodes=2)
    harness.run_cell(cell, tmp_path, log_mlflow=False, progress=False)
    bad = harness.cell_dir(cell, tmp_path) / "episodes" / "00001.json"
    bad.write_text(bad.read_text()[:40])
    with pytest.raises(harness.CorruptEpisodeError, match="00001.json"):
        results_table(tmp_path, [cell])
    harness.run_cell(cell, tmp_path, log_mlflow=False, progress=False)
    assert harness.read_episode(bad, 1)["index"] == 1


def test_records_from_before_outcomes_read_their_errors_as_errors():
    old = [{"success": True, "length": 3, "policy_seconds": 0, "env_seconds": 0}, {"success": False, "length": 0, "failure_reason": "error: KeyError: 'x'", "policy_seconds": 0, "env_seconds": 0},
           {"success": False, "length": 9, "failure_reason": "max_steps", "policy_seconds": 0, "env_seconds": 0}]
    assert [harness.episode_outcome(e) for e in old] == ["success", "error", "failure"]
    s = harness.summarize(old, expected=3)
    assert (s["episodes_done"], s["successes"], s["errors"], s["success_rate"], s["complete"]) == (2, 1, 1, 0.5, False)


def test_paired_table_leaves_errors_out_and_marks_the_row(tmp_path):
    from robustvla.eval.table1 import paired_table, table1_markdown

    cells = []
    for policy, outcomes in (("A", ["success", "error", "failure", "success"]), ("B", ["success", "success", "success", "failure"])):
        cell = Cell(policy, "v" + policy, "libero_spatial", 0, "action/gaussian", episodes=4)
        folder = harness.cell_dir(cell, tmp_path) / "episodes"
        folder.mkdir(parents=True)
        for i, o in enumerate(outcomes):
            (folder / f"{i:05d}.json").write_text(json.dumps({"index": i, "success": o == "success", "length": 5, "outcome": o, "failure_reason": None}))
        cells.append(cell)
    row = paired_table(tmp_path, cells, "A", "B").set_index("perturbation").loc["action/gaussian"]
    assert row.episodes == 3 and row.a_rate == 2 / 3 and row.b_rate == 2 / 3  # episode 1 (A errored) is not a pair
    assert (row.a_errors, row.b_errors, row.complete) == (1, 0, False)
    md = table1_markdown(paired_table(tmp_path, cells, "A", "B"), "A", "B")
    assert "| action/gaussian (incomplete) | 3 |" in md and "| 1 / 0 |" in md


def test_a_damaged_init_checkpoint_is_named_not_a_traceback(tmp_path):
    import shutil
    from pathlib import Path

    from robustvla.data.demos import DatasetError
    from robustvla.robust.trainer import _load_init_weights

    ckpt = tmp_path / "pretrained_model"
    shutil.copytree(Path(__file__).parent / "data" / "legacy_checkpoint_tiny" / "pretrained_model", ckpt)
    weights = ckpt / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    with pytest.raises(ValueError, match="model.safetensors cannot be read"):
        _load_init_weights(None, str(ckpt))  # fails before the policy is touched
    assert issubclass(DatasetError, ValueError)  # the CLI reports damaged datasets as errors (exit 2)


ORPHAN_PARENT = """
import multiprocessing as mp, os, pathlib, signal, sys
from concurrent.futures import ProcessPoolExecutor
from robustvla.eval import harness
with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"), initializer=harness._init_pool_worker, initargs=(1, os.getpid())) as pool:
    pathlib.Path(sys.argv[1]).write_text(str(pool.submit(os.getpid).result()))
    os.kill(os.getpid(), signal.SIGKILL)  # no cleanup of any kind: as the OOM killer does it
"""


def _alive(pid: int) -> bool:
    try:
        state = next(line for line in open(f"/proc/{pid}/status") if line.startswith("State:"))
    except (FileNotFoundError, ProcessLookupError):
        return False
    return "Z" not in state.split()[1]  # a zombie has exited


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_an_eval_worker_whose_parent_is_killed_exits_instead_of_holding_its_memory(tmp_path):
    """Seen on a fresh machine: after the sweep's parent was killed, its two idle workers lived on
    with 4.3 GB each, and the next sweep's worker was killed by the OOM killer."""
    import signal
    import subprocess
    import time

    from robustvla.procs import PARENT_POLL_S

    pid_file, log = tmp_path / "worker.pid", tmp_path / "parent.log"
    with open(log, "w") as out:  # not a pipe: a surviving worker would hold it open
        code = subprocess.run([sys.executable, "-c", ORPHAN_PARENT, str(pid_file)], stdout=out, stderr=out, timeout=120).returncode
    assert code == -signal.SIGKILL, log.read_text()
    worker = int(pid_file.read_text())
    deadline = time.monotonic() + 10 * PARENT_POLL_S
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.2)
    try:
        assert not _alive(worker), f"worker {worker} outlived its killed parent"
    finally:
        if _alive(worker):
            os.kill(worker, signal.SIGKILL)
