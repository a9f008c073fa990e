"""Shared fixtures: one small real LIBERO env per test session (building one takes ~15 s)."""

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
