"""Shared fixtures: one small real LIBERO env per test session (building one takes ~15 s)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RERUN_ANALYTICS", "0")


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
    return uri


@pytest.fixture(scope="session")
def test_out() -> Path:
    """Scratch output folder (CI sets ROBUSTVLA_TEST_OUT; never the committed reports/)."""
    base = Path(os.environ.get("ROBUSTVLA_TEST_OUT", "/tmp/robustvla-test-out"))
    base.mkdir(parents=True, exist_ok=True)
    return base
