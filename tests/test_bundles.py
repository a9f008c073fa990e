"""Run bundles: a finished training run exported as files and imported on a machine without it
is found by the trainer (no retraining), and so is a fine-tune of it."""

from __future__ import annotations

import gzip
import json
import shutil

import mlflow
import pytest
import torch

from robustvla.policies.fake_data import make_fake_dataset
from robustvla.policies.loading import policy_version, resolve_checkpoint
from robustvla.robust.trainer import TrainArgs, train
from robustvla.track.bundles import BundleError, export_run, import_bundle, import_bundles, read_bundle
from robustvla.track.mlflow_runs import get_local_run
from conftest import train_killed_at

torch.set_num_threads(1)


def _use_store(db, monkeypatch) -> None:
    uri = f"sqlite:///{db}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    mlflow.set_tracking_uri(uri)


def _args(data, **kw) -> TrainArgs:
    return TrainArgs(**{**dict(dataset=str(data), size="tiny", steps=4, batch_size=8, checkpoint_every=2, log_every=1, warmup_steps=1, profile="smoke"), **kw})


def _exported_run(tmp_path, monkeypatch, db: str = "there.db"):
    """A 2-step run on 2 fake episodes, trained into store ``db`` and exported: (run, bundle folder)."""
    data = tmp_path / "fake"
    make_fake_dataset(data, episodes=2, length=16, resolution=64)
    _use_store(tmp_path / db, monkeypatch)
    run = train(_args(data, steps=2), progress=False, out_dir=tmp_path / "run")
    return run, export_run(run.run_id, tmp_path / "bundles")


def _exported_pair(tmp_path, monkeypatch):
    """A baseline and its RobustVLA fine-tune, trained in store here.db and exported, with an empty
    store elsewhere.db standing for a fresh machine: (data, base, tune, bundles, (base folder, tune folder))."""
    data = tmp_path / "fake"
    make_fake_dataset(data, episodes=3, length=20, resolution=64)
    _use_store(tmp_path / "here.db", monkeypatch)
    mlflow.search_experiments()  # creates the store's tables
    shutil.copy(tmp_path / "here.db", tmp_path / "elsewhere.db")  # an empty store: the fresh machine
    base = train(_args(data), progress=False, out_dir=tmp_path / "base")
    tune = train(_args(data, steps=2, method="robustvla", init_from=f"mlflow:{base.run_id}"), progress=False, out_dir=tmp_path / "tune")
    bundles = tmp_path / "bundles"
    return data, base, tune, bundles, (export_run(base.run_id, bundles), export_run(tune.run_id, bundles))


def test_an_imported_bundle_is_the_run_the_trainer_finds_and_fine_tunes_keep_their_key(tmp_path, monkeypatch):
    data, base, tune, bundles, (b_base, b_tune) = _exported_pair(tmp_path, monkeypatch)
    assert export_run(base.run_id, bundles) == b_base  # exporting again leaves it as it is
    meta = read_bundle(b_base)
    assert meta["run_id"] == base.run_id and "model.safetensors" in meta["files"] and gzip.open(b_base / "metrics.csv.gz", "rt").read().count("train/loss") == 4

    # the fresh machine: the data regenerated elsewhere, the store empty, the bundles imported
    _use_store(tmp_path / "elsewhere.db", monkeypatch)
    moved = tmp_path / "elsewhere" / "fake"  # the same folder name (the demo config's) at another place
    shutil.copytree(data, moved)
    ids = {folder.name: (run_id, imported) for folder, run_id, imported in import_bundles(bundles)}
    (here_base, imported), (here_tune, _) = ids[b_base.name], ids[b_tune.name]
    assert imported and here_base != base.run_id
    assert [i for _, _, i in import_bundles(bundles)] == [False, False]  # never twice
    found = train(_args(moved), progress=False, out_dir=tmp_path / "b2")
    assert found.reused and found.run_id == here_base
    # a fine-tune of the imported baseline has the key it had where it was trained
    found_tune = train(_args(moved, steps=2, method="robustvla", init_from=f"mlflow:{here_base}"), progress=False, out_dir=tmp_path / "t2")
    assert found_tune.reused and found_tune.run_id == here_tune
    # and `reproduce --plan` counts both as finished (places ignored, the start matched by content,
    # also when it is named by the id it was trained under)
    from robustvla.profiles import get_profile
    from robustvla.reproduce_plan import _train_item, _train_runs

    runs = _train_runs(get_profile("smoke"))
    assert _train_item("base", _args(moved), runs)[1] == f"mlflow:{base.run_id}"  # named as where it was trained
    assert _train_item("tune", _args(moved, steps=2, method="robustvla", init_from=f"mlflow:{base.run_id}"), runs)[1] == f"mlflow:{tune.run_id}"
    assert _train_item("base", _args(tmp_path / "fr5_demos"), runs)[1] is None  # another demo config (folder name): not this run
    got = mlflow.MlflowClient().get_metric_history(here_base, "train/loss")
    assert [m.value for m in sorted(got, key=lambda m: m.step)] == pytest.approx(base.losses)


def test_a_damaged_or_foreign_bundle_is_named_and_not_imported(tmp_path, monkeypatch):
    _, folder = _exported_run(tmp_path, monkeypatch)
    weights = folder / "pretrained_model" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(BundleError, match=r"changed since export: \['model.safetensors'\]"):
        import_bundle(folder)
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "run.json").write_text(json.dumps({"name": "x"}))
    with pytest.raises(BundleError, match="run.json lacks"):
        import_bundle(tmp_path / "foreign")
    assert import_bundles(tmp_path / "no_such_folder") == []


def test_a_replaced_bundle_left_by_a_crashed_export_is_neither_imported_found_nor_listed(tmp_path, monkeypatch, capsys):
    from robustvla.cli.runs import RunsCommand, run_runs
    from robustvla.track.bundles import bundle_folders, find_bundle

    run, folder = _exported_run(tmp_path, monkeypatch)
    aside = folder.with_name(f".{folder.name}.replaced")  # what _publish leaves if killed between its renames
    shutil.copytree(folder, aside)
    assert bundle_folders(folder.parent) == [folder] and bundle_folders(tmp_path / "no_such_folder") == []
    assert find_bundle(folder.parent, run.run_id) == folder
    assert [f for f, _, _ in import_bundles(folder.parent)] == [folder]
    capsys.readouterr()
    assert run_runs(RunsCommand(action="list", profile="smoke", folder=folder.parent)) == 0
    assert capsys.readouterr().out.splitlines() == [f"{folder.name}: robustvla/smoke/train, from run {run.run_id}, 2 steps"]


def test_a_committed_run_on_another_machines_demonstrations_is_reused_only_when_asked(tmp_path, monkeypatch, capsys):
    """The same demo config made on two machines can differ by a frame. With ``reuse_imported``
    (the pipeline's default) the imported bundle is reused and both datasets are named; its
    fine-tune then keeps its key. Without it, or for a run that was not imported, or for
    demonstrations of another config (other episode count), the run trains anew."""
    _, base, _, bundles, _ = _exported_pair(tmp_path, monkeypatch)
    other = tmp_path / "fake_other_machine"
    make_fake_dataset(other, episodes=3, length=19, resolution=64)  # one frame shorter per episode
    # on the machine that trained it, a local run on other demonstrations is never reused
    assert not train(_args(other, steps=1), progress=False, out_dir=tmp_path / "local", reuse_imported=True).reused

    _use_store(tmp_path / "elsewhere.db", monkeypatch)
    (_, here_base, _), (_, here_tune, _) = sorted(import_bundles(bundles), key=lambda t: "robustvla" in t[0].name)
    capsys.readouterr()
    found = train(_args(other), progress=False, out_dir=tmp_path / "b2", reuse_imported=True)
    said = capsys.readouterr().out
    assert found.reused and found.run_id == here_base
    assert f"reusing imported run {here_base}" in said and f"bundle of run {base.run_id}" in said and "frames 60 there, 57 here" in said
    found_tune = train(_args(other, steps=2, method="robustvla", init_from=f"mlflow:{here_base}"), progress=False, out_dir=tmp_path / "t2", reuse_imported=True)
    assert found_tune.reused and found_tune.run_id == here_tune
    fewer = tmp_path / "fake_two_episodes"
    make_fake_dataset(fewer, episodes=2, length=20, resolution=64)
    assert not train(_args(fewer, steps=1), progress=False, out_dir=tmp_path / "b3", reuse_imported=True).reused  # another config
    anew = train(_args(other), progress=False, out_dir=tmp_path / "b4")  # not asked
    assert not anew.reused and anew.run_id != here_base
    # asked again (the process remembers the imported run it reused): a run on these very
    # demonstrations exists now, and the lookup returns it, as the full one does
    assert train(_args(other), progress=False, reuse_imported=True).run_id == anew.run_id


def test_a_fresh_machine_reuses_the_committed_runs_without_building_demonstrations(tmp_path, monkeypatch, capsys):
    """The pipeline on a machine without the demonstrations finds the committed baseline and its
    fine-tune by their training arguments and demo config, and builds nothing; with
    ``REUSE_IMPORTED`` off it would build them (here: the patched builder says so)."""
    from robustvla import pipeline

    named = tmp_path / "made_elsewhere" / pipeline.demo_config("smoke").name  # the smoke demos, as another machine made them
    make_fake_dataset(named, episodes=2, length=16, resolution=64)
    _use_store(tmp_path / "there.db", monkeypatch)
    base = train(pipeline.train_args("smoke", named), progress=False, out_dir=tmp_path / "base")
    tune = train(pipeline.finetune_args("smoke", named, "baseline", f"mlflow:{base.run_id}"), progress=False, out_dir=tmp_path / "tune")
    bundles = tmp_path / "bundles"
    base_bundle, tune_bundle = export_run(base.run_id, bundles), export_run(tune.run_id, bundles)

    _use_store(tmp_path / "here.db", monkeypatch)
    monkeypatch.setenv("ROBUSTVLA_DATA", str(tmp_path / "empty_data"))
    monkeypatch.setattr(pipeline, "committed_runs", lambda profile: bundles)
    monkeypatch.setattr(pipeline, "_IMPORTED", set())

    def no_demos(*a, **k):
        raise AssertionError("built the demonstrations")

    monkeypatch.setattr(pipeline, "demos", no_demos)
    here_base = pipeline.baseline_policy("smoke", progress=False)
    here_tune = pipeline.finetuned_policy("smoke", "baseline", progress=False)
    said = capsys.readouterr().out
    # named as on the machine that trained them, so cells keyed by the name (and their archived episodes) are found again
    assert (here_base, here_tune) == (f"mlflow:{base.run_id}", f"mlflow:{tune.run_id}")
    local = get_local_run(base.run_id)
    assert local.info.run_id != base.run_id and local.data.tags["robustvla.imported_from"] == base.run_id
    assert [policy_version(p) for p in (here_base, here_tune)] == [policy_version(b / "pretrained_model") for b in (base_bundle, tune_bundle)]
    assert said.count("without building its demonstrations") == 3  # the baseline, then the fine-tune's baseline and the fine-tune
    with pytest.raises(AssertionError, match="built the demonstrations"):
        pipeline.finetuned_policy("smoke", "robustvla", progress=False)  # not committed: it needs the demonstrations
    monkeypatch.setattr(pipeline, "REUSE_IMPORTED", False)
    with pytest.raises(AssertionError, match="built the demonstrations"):
        pipeline.baseline_policy("smoke", progress=False)


def test_a_bundle_written_before_gzip_imports_its_metric_history(tmp_path, monkeypatch):
    run, folder = _exported_run(tmp_path, monkeypatch)
    (folder / "metrics.csv").write_text(gzip.open(folder / "metrics.csv.gz", "rt").read())  # the older layout
    (folder / "metrics.csv.gz").unlink()
    _use_store(tmp_path / "here.db", monkeypatch)
    rid, imported = import_bundle(folder)
    assert imported and [m.value for m in sorted(mlflow.MlflowClient().get_metric_history(rid, "train/loss"), key=lambda m: m.step)] == pytest.approx(run.losses)


def test_an_imported_run_answers_to_the_id_it_was_trained_under_and_keeps_it_when_exported_again(tmp_path, monkeypatch):
    """On a fresh machine MLflow gives an imported run a new id; the run still answers to the id it
    had where it was trained, and a bundle written from it again records that id, not the local one."""
    run, folder = _exported_run(tmp_path, monkeypatch)
    _use_store(tmp_path / "here.db", monkeypatch)
    rid, _ = import_bundle(folder)
    assert rid != run.run_id and get_local_run(run.run_id).info.run_id == rid and get_local_run(rid).info.run_id == rid
    assert policy_version(f"mlflow:{run.run_id}") == policy_version(rid) == policy_version(folder / "pretrained_model")
    meta = json.loads((export_run(run.run_id, tmp_path / "again") / "run.json").read_text())
    assert meta["run_id"] == run.run_id and "robustvla.imported_from" not in meta["tags"]
    with pytest.raises(LookupError, match="none imported from it"):
        get_local_run("0" * 32)
    with pytest.raises(FileNotFoundError, match="neither a checkpoint folder nor an MLflow run id"):
        resolve_checkpoint("mlflow:" + "0" * 32)


def test_an_unfinished_run_exported_from_its_checkpoint_is_resumed_elsewhere_and_ends_as_the_uninterrupted_run(tmp_path, monkeypatch):
    """A run killed after its step-2 checkpoint (a session's end) is exported unfinished and
    imported into an empty store (a fresh machine): the trainer resumes it from step 2, its loss
    curve is the uninterrupted run's, and exporting it finished replaces the unfinished bundle."""
    data = tmp_path / "fake"
    make_fake_dataset(data, episodes=2, length=16, resolution=64)
    _use_store(tmp_path / "here.db", monkeypatch)
    mlflow.search_experiments()
    shutil.copy(tmp_path / "here.db", tmp_path / "elsewhere.db")
    args = _args(data, steps=4, checkpoint_every=2)
    full = train(args, progress=False, out_dir=tmp_path / "full")
    train_killed_at(args, 3, tmp_path / "killed")  # the session ends
    (killed,) = [r for r in mlflow.search_runs(experiment_names=["robustvla/smoke/train"], output_format="list") if r.info.status != "FINISHED"]
    with pytest.raises(BundleError, match="--unfinished"):
        export_run(killed.info.run_id, tmp_path / "bundles")
    folder = export_run(killed.info.run_id, tmp_path / "bundles", unfinished=True)
    meta = read_bundle(folder)
    assert meta["status"] == "UNFINISHED" and meta["step"] == 2 and meta["bundle_version"] == 2 and (folder / "training_state.pt").exists()
    logged = gzip.open(folder / "metrics.csv.gz", "rt").read()
    assert logged.count("train/loss,2,") == 1 and "train/loss,3," not in logged  # metrics up to the checkpoint it resumes from

    _use_store(tmp_path / "elsewhere.db", monkeypatch)
    (( _, here, imported),) = import_bundles(tmp_path / "bundles")
    assert imported and get_local_run(here).info.status == "KILLED" and import_bundles(tmp_path / "bundles")[0][2] is False
    resumed = train(args, progress=False, out_dir=tmp_path / "resumed")
    assert resumed.run_id == here and resumed.resumed_from == 2 and not resumed.reused
    assert resumed.losses == full.losses  # the uninterrupted run's curve, exactly
    assert export_run(here, tmp_path / "bundles") == folder and "status" not in read_bundle(folder)  # the finished run replaces it
    assert [p.name for p in (tmp_path / "bundles").iterdir()] == [folder.name]
    state = folder / "pretrained_model" / "config.json"
    assert state.exists() and not (folder / "training_state.pt").exists()
