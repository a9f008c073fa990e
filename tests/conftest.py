"""Shared fixtures and helpers: one small real LIBERO env per test session (building one takes
~15 s), the real ``small`` pi0 at random weights, a private MLflow store."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RERUN_ANALYTICS", "0")

# Scratch locations the test command sets (scripts/run_tests); under pytest-xdist each worker
# gets its own below them, so that two workers never write one sqlite store or one dataset.
SCRATCH_VARS = ("MLFLOW_TRACKING_URI", "ROBUSTVLA_TEST_OUT", "ROBUSTVLA_DATA", "ROBUSTVLA_RESULTS")
WORKER_THREADS = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # per xdist worker and its children


def worker_scratch(environ: dict, worker: str) -> dict:
    """The scratch variables of ``environ`` moved into a sub-folder named ``worker``."""
    moved = {}
    for var in SCRATCH_VARS:
        value = environ.get(var)
        if not value:
            continue
        if var == "MLFLOW_TRACKING_URI":
            if not value.startswith("sqlite:///"):
                continue  # a server store takes concurrent writers
            db = Path(value.removeprefix("sqlite:///"))
            moved[var] = f"sqlite:///{db.parent / worker / db.name}"
            (db.parent / worker).mkdir(parents=True, exist_ok=True)
        else:
            moved[var] = str(Path(value) / worker)
    return moved


def pytest_configure(config):
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker:
        os.environ.update(worker_scratch(os.environ, worker))
        # One core per worker, for this process and every process it starts (notebook kernels,
        # training subprocesses): a kernel that trains with torch's default of one thread per core
        # while the other worker runs oversubscribes the cores, and its steps ran 6x slower
        # (reports/cpu/benchmarks.md, "CI time").
        os.environ.update(WORKER_THREADS)
        import torch

        torch.set_num_threads(1)


def train_killed_at(args, step: int, out_dir, **kw) -> None:
    """Train ``args`` (``force``: a new run) until a simulated kill at ``step``: the run it leaves
    unfinished is the one a resume finds."""
    from robustvla.robust.trainer import train

    def kill(at, metrics):
        if at == step:
            raise KeyboardInterrupt("simulated kill")

    with pytest.raises(KeyboardInterrupt):
        train(args, progress=False, force=True, callback=kill, out_dir=out_dir, **kw)


@pytest.fixture(scope="session")
def spatial_env():
    """libero_spatial task 0 at 64 px, both cameras, default visuals."""
    import robustvla.envs as envs

    env = envs.make("libero_spatial", task=0, resolution=64)
    yield env
    env.close()


@pytest.fixture(scope="module")
def small_pi0(tmp_path_factory):
    """The real ``small`` pi0 (random weights, seed 0, 64 px) with its processors, saved as a
    checkpoint: (its PolicyRunner, the checkpoint folder). One per test module."""
    import torch

    from robustvla.policies import PolicyRunner
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.robust.data import InMemoryDemos
    from robustvla.robust.trainer import TrainArgs, build_policy

    folder = tmp_path_factory.mktemp("ckpt")
    demos = InMemoryDemos(make_fake_dataset(folder / "fake", episodes=2, length=12, resolution=64), chunk_size=10, resolution=64)
    torch.manual_seed(0)
    policy, pre, post = build_policy(TrainArgs(dataset="-", size="small"), demos)
    for part in (policy, pre, post):
        part.save_pretrained(folder / "pretrained_model")
    return PolicyRunner(policy, pre, post), folder / "pretrained_model"


def edit_distance(a, b) -> int:
    """Levenshtein distance between two sequences (of words, for the instruction perturbations)."""
    prev = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        cur = [i]
        for j, y in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (x != y)))
        prev = cur
    return prev[-1]


@pytest.fixture()
def mlflow_store(tmp_path, monkeypatch):
    """A private sqlite MLflow store for one test."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    import mlflow

    mlflow.set_tracking_uri(uri)
    mlflow.set_experiment(experiment_id="0")  # the new store's Default: never an active experiment id left by another test's store
    return uri


@pytest.fixture(scope="session")
def test_out() -> Path:
    """Scratch output folder (CI sets ROBUSTVLA_TEST_OUT; never the committed reports/)."""
    base = Path(os.environ.get("ROBUSTVLA_TEST_OUT", "/tmp/robustvla-test-out"))
    base.mkdir(parents=True, exist_ok=True)
    return base
