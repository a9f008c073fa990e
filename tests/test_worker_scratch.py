"""The test command's scratch locations, split per pytest-xdist worker (tests/conftest.py)."""

from __future__ import annotations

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
