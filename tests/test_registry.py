"""MLflow model registry: finished training runs become model versions with lineage; ``models:/``
resolves wherever a policy is accepted; runs have readable names, experiments descriptions."""

from __future__ import annotations

import mlflow
import numpy as np
import pytest
import torch

from robustvla.policies.fake_data import make_fake_dataset
from robustvla.robust.trainer import TrainArgs, train
from robustvla.track.mlflow_runs import DESCRIPTION_TAG, experiment_name, setup_mlflow, training_run_name
from robustvla.track.registry import model_name, resolve_model_uri

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def demos_path(tmp_path_factory):
    # named as `robustvla demos` names its datasets, so the run name can say suite and tasks
    path = tmp_path_factory.mktemp("data") / "libero_spatial_t0-1-2-3_4ep_64px_fast_s0"
    make_fake_dataset(path, episodes=4, length=24, resolution=64)
    return path


@pytest.fixture(scope="module")
def trained(demos_path, tmp_path_factory):
    """Two finished tiny runs in one store: from scratch, then a fine-tune of it."""
    db = tmp_path_factory.mktemp("store") / "mlflow.db"
    mp = pytest.MonkeyPatch()
    mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{db}")
    mlflow.set_tracking_uri(f"sqlite:///{db}")
    args = dict(dataset=str(demos_path), size="tiny", steps=2, batch_size=4, checkpoint_every=2, log_every=1, warmup_steps=1, profile="smoke")
    out = tmp_path_factory.mktemp("out")
    base = train(TrainArgs(**args), progress=False, out_dir=out / "base")
    tuned = train(TrainArgs(**args, method="robustvla", init_from=f"mlflow:{base.run_id}", seed=1), progress=False, out_dir=out / "tuned")
    yield base, tuned
    mp.undo()


def test_training_run_names_say_what_the_run_is():
    assert training_run_name("pi0", "small", "baseline", "data/libero_spatial_t0-1-2-3_50ep_128px_fast_s0", 0) == "pi0-small baseline libero_spatial t0-3 seed0"
    assert training_run_name("pi0", "tiny", "robustvla", "data/libero_goal_t1_50ep_64px_full_s2/", 3) == "pi0-tiny robustvla libero_goal t1 seed3"
    assert training_run_name("pi0_fast", "small", "dr", "user/my_dataset", 0) == "pi0_fast-small dr my_dataset seed0"


def test_a_finished_run_is_a_model_version_with_method_params_and_lineage(trained, demos_path):
    base, tuned = trained
    client = mlflow.MlflowClient()
    name = model_name("pi0-tiny", "smoke")
    versions = {mv.run_id: mv for mv in client.search_model_versions(f"name = '{name}'")}
    assert set(versions) == {base.run_id, tuned.run_id}
    mv = versions[tuned.run_id]
    assert mv.tags["method"] == "robustvla" and mv.tags["param.seed"] == "1" and mv.tags["param.steps"] == "2"
    assert mv.tags["base_checkpoint"] == f"mlflow:{base.run_id}" and mv.tags["dataset"] == str(demos_path)
    assert "base_checkpoint" not in versions[base.run_id].tags
    run = client.get_run(tuned.run_id)
    assert run.info.run_name == "pi0-tiny robustvla libero_spatial t0-3 seed1"
    inputs = {d.tags[0].value if d.tags else None: d.dataset.name for d in run.inputs.dataset_inputs}
    assert inputs == {"training": demos_path.name, "base_checkpoint": f"base: mlflow:{base.run_id}"}
    assert client.get_run(base.run_id).info.run_name == "pi0-tiny baseline libero_spatial t0-3 seed0"


def test_models_uri_resolves_to_the_runs_checkpoint_wherever_a_policy_is_accepted(trained):
    from robustvla.eval.harness import PolicyLoadError
    from robustvla.eval.harness import policy_version as harness_version
    from robustvla.policies import load_policy, policy_version

    base, tuned = trained
    name = model_name("pi0-tiny", "smoke")
    versions = sorted(mlflow.MlflowClient().search_model_versions(f"name = '{name}'"), key=lambda v: int(v.version))
    first, last = versions[0], versions[-1]
    assert first.run_id == base.run_id
    assert (resolve_model_uri(f"models:/{name}/{first.version}") / "config.json").exists()
    assert policy_version(f"models:/{name}/{first.version}") == policy_version(f"mlflow:{base.run_id}")
    assert policy_version(f"models:/{name}/latest") == policy_version(f"mlflow:{last.run_id}")
    obs = {"pixels": {"image": np.zeros((64, 64, 3), np.uint8), "image2": np.zeros((64, 64, 3), np.uint8)}, "agent_pos": np.zeros(8, np.float32), "task": "x"}
    a = load_policy(f"models:/{name}/{first.version}").select_chunk(obs)
    np.testing.assert_array_equal(a, load_policy(f"mlflow:{base.run_id}").select_chunk(obs))
    with pytest.raises(PolicyLoadError, match=r"has no version 99; versions: 1, 2"):
        harness_version(f"models:/{name}/99")
    with pytest.raises(PolicyLoadError, match=f"no registered model 'nope'; registered: {name}"):
        harness_version("models:/nope/1")


def test_every_experiment_gets_a_description(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'm.db'}")
    for kind in ("train", "eval", "demos"):
        exp = mlflow.get_experiment(setup_mlflow(experiment_name(kind, "smoke")))
        assert exp.tags[DESCRIPTION_TAG].endswith("Profile: smoke.") and len(exp.tags[DESCRIPTION_TAG]) > 60
    assert "registers its checkpoint" in mlflow.get_experiment_by_name("robustvla/smoke/train").tags[DESCRIPTION_TAG]
    client = mlflow.MlflowClient()
    old = client.create_experiment("robustvla/old/eval")  # made before descriptions existed
    setup_mlflow("robustvla/old/eval")
    assert "Evaluation cells" in client.get_experiment(old).tags[DESCRIPTION_TAG]
