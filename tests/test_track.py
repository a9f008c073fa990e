"""MLflow get-or-compute lookups and Rerun recordings."""

from __future__ import annotations

import mlflow
import numpy as np
import pytest

from robustvla.track import Recording, find_run, flatten_params, get_or_compute, params_hash, start_run
from robustvla.track.rerun_rec import verify_rrd


def test_flatten_and_hash_are_stable():
    p = {"a": 1, "b": {"c": [1, 2], "d": "x"}}
    assert flatten_params(p) == {"a": "1", "b.c": "1,2", "b.d": "x"}
    assert params_hash(p) == params_hash({"b": {"d": "x", "c": (1, 2)}, "a": 1})
    assert params_hash(p) != params_hash({**p, "a": 2})


def test_get_or_compute_computes_once(mlflow_store):
    calls = []

    def compute(run):
        calls.append(run.info.run_id)
        mlflow.log_metric("value", 3.0)

    params = {"suite": "libero_spatial", "task": 0, "seed": 1}
    r1 = get_or_compute("robustvla/test/unit", params, compute)
    r2 = get_or_compute("robustvla/test/unit", params, compute)
    assert len(calls) == 1 and r1.info.run_id == r2.info.run_id
    assert r2.data.metrics["value"] == 3.0 and r2.data.params["task"] == "0"
    r3 = get_or_compute("robustvla/test/unit", {**params, "seed": 2}, compute)
    assert len(calls) == 2 and r3.info.run_id != r1.info.run_id


def test_failed_run_is_never_a_result(mlflow_store):
    params = {"x": 1}

    def boom(run):
        raise RuntimeError("crash mid-run")

    with pytest.raises(RuntimeError):
        get_or_compute("robustvla/test/unit", params, boom)
    assert find_run("robustvla/test/unit", params) is None
    failed = find_run("robustvla/test/unit", params, status="FAILED")
    assert failed is not None
    ok = get_or_compute("robustvla/test/unit", params, lambda run: mlflow.log_metric("v", 1))
    assert ok.info.status == "FINISHED" and ok.info.run_id != failed.info.run_id


def test_artifacts_live_beside_the_store(mlflow_store, tmp_path):
    with start_run("robustvla/test/art", {"k": 1}) as run:
        f = tmp_path / "note.txt"
        f.write_text("hello")
        mlflow.log_artifact(str(f))
    uri = mlflow.get_run(run.info.run_id).info.artifact_uri
    assert str(tmp_path / "mlartifacts") in uri


def test_recording_verifies_and_is_atomic(tmp_path):
    path = tmp_path / "ep.rrd"
    with Recording(path) as rec:
        rec.log_instruction("put the bowl on the plate")
        for t in range(3):
            rec.set_step(t, sim_time=0.05 * t)
            rec.log_cameras({"image": np.full((8, 8, 3), t, np.uint8)})
            rec.log_action("executed", np.full(7, 0.1 * t))
            rec.log_eef(np.array([0.1 * t, 0, 1]))
        rec.log_event("success")
    verify_rrd(path)
    crashed = tmp_path / "crash.rrd"
    with pytest.raises(KeyError):
        with Recording(crashed) as rec:
            rec.log_event("start")
            raise KeyError("boom")
    assert not crashed.exists() and not list(tmp_path.glob(".crash.rrd*"))
    (tmp_path / "bad.rrd").write_bytes(b"not a recording")
    with pytest.raises(RuntimeError, match="verify failed"):
        verify_rrd(tmp_path / "bad.rrd")
