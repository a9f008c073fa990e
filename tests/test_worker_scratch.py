"""The test command's scratch locations, split per pytest-xdist worker (tests/conftest.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import worker_scratch


def test_each_worker_gets_its_own_store_and_folders(tmp_path):
    env = {"MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path}/mlflow.db", "ROBUSTVLA_DATA": str(tmp_path / "data"),
           "ROBUSTVLA_RESULTS": str(tmp_path / "results"), "HOME": "/root"}
    gw0, gw1 = worker_scratch(env, "gw0"), worker_scratch(env, "gw1")
    assert gw0["MLFLOW_TRACKING_URI"] == f"sqlite:///{tmp_path}/gw0/mlflow.db"
    assert (tmp_path / "gw0").is_dir()  # sqlite does not make the folder of its file
    assert gw0["ROBUSTVLA_DATA"] == str(tmp_path / "data" / "gw0")
    assert set(gw0) == {"MLFLOW_TRACKING_URI", "ROBUSTVLA_DATA", "ROBUSTVLA_RESULTS"}  # nothing else moves
    assert all(gw0[k] != gw1[k] for k in gw0)


def test_a_server_store_is_left_as_it_is():
    assert worker_scratch({"MLFLOW_TRACKING_URI": "http://localhost:5000"}, "gw0") == {}


def test_processes_a_worker_starts_use_one_torch_thread():
    """A notebook kernel inherits the worker's environment: with torch's default (a thread per
    core) it oversubscribed the two cores while the other worker ran."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        pytest.skip("only xdist workers cap their children's threads; one process keeps torch's default")
    out = subprocess.run([sys.executable, "-c", "import torch; print(torch.get_num_threads())"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
