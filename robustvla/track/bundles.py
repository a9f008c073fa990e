"""Trained runs as committed folders ("bundles"), so that a fresh machine starts from them.

A training run lives in an MLflow store under ``~/.cache``, which a fresh machine does not have;
a report's policies would then be trained again (the cpu baseline alone is about 45 min on 2
cores). A bundle is a finished training run as plain files, small enough to commit beside the
report it feeds (``reports/<profile>/runs/<name>/``):

- ``run.json``: the experiment, run name, params, tags and final metrics, and the run id it came from;
- ``metrics.csv.gz``: every logged metric value (key, step, value, timestamp), for the training-dynamics
  plots, gzipped (a 5,000-step RobustVLA run logs 8 MB of it; bundles written before hold ``metrics.csv``);
- ``pretrained_model/``: the final checkpoint (EMA weights, config, processors), byte for byte.

An *unfinished* bundle (``export_run(..., unfinished=True)``, ``robustvla runs export --unfinished``)
is a run that has not finished yet, for another machine to go on with: its last checkpoint
(``pretrained_model/`` and ``training_state.pt``, the optimizer, schedule, generators and sampler),
its metrics up to that checkpoint's step, and ``"status": "UNFINISHED"`` with that ``"step"`` in
``run.json`` (bundle version 2, which an older robustvla refuses rather than reads as finished).
It is imported as a KILLED run, which the trainer resumes from that step when it is asked for the
same run on the same data (the params hash: demonstrations made on another CPU can differ by a
frame, and then the run trains anew). Exporting the finished run later replaces it.

:func:`import_bundles` makes each finished one a FINISHED run of the local store with the same params and
params-hash tag. Training runs are keyed by what they compute from (the data's content, the
start weights' content hash: :func:`robustvla.robust.trainer.train`), so the trainer then finds
the imported run instead of training, and a fine-tune of the imported baseline has the key it had
where it was trained. A bundle is never imported twice, and a damaged one is named, not half-imported.

Example (export the finished training runs of a profile, then import them elsewhere)::

    export_runs("cpu", "reports/cpu/runs")
    import_bundles("reports/cpu/runs")
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import json
import re
import shutil
import tempfile
from pathlib import Path

import mlflow
from mlflow.entities import Metric, Param

from robustvla.track.mlflow_runs import IMPORTED_TAG, PARAMS_HASH_TAG, RESUMABLE_STATUSES, experiment_name, find_run_by_hash, get_local_run, origin_run_id, setup_mlflow

BUNDLE_VERSION = 1  # a finished run's bundle
UNFINISHED_BUNDLE_VERSION = 2  # an unfinished run's: unreadable to a robustvla that knows only finished bundles
LAST_CHECKPOINT_ARTIFACT = "checkpoints/last"
CHECKPOINT_ARTIFACT = f"{LAST_CHECKPOINT_ARTIFACT}/pretrained_model"
TRAINING_STATE = "training_state.pt"  # an unfinished bundle's: everything the trainer resumes from
SKIP_TAGS = ("mlflow.source.", "mlflow.user", "mlflow.log-model", "mlflow.runName")  # machine-local tags a bundle does not carry


METRICS_FILE, LEGACY_METRICS_FILE = "metrics.csv.gz", "metrics.csv"


def _gzip_text(path: Path):
    """A text file written gzipped with no timestamp in its header (the same metrics, the same bytes)."""
    return io.TextIOWrapper(gzip.GzipFile(path, "wb", mtime=0), encoding="utf-8", newline="")


class BundleError(ValueError):
    """A bundle folder that cannot be imported (missing or damaged files), named."""


def bundle_name(run) -> str:
    """The bundle's folder name: the run name as a slug plus its params hash, e.g.
    ``pi0-small-baseline-libero_spatial-t0-3-seed0-c3c3a0ec126d6325``."""
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "-", run.info.run_name or "run").strip("-")
    return f"{slug}-{run.data.tags.get(PARAMS_HASH_TAG, run.info.run_id[:16])}"


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


def _checkpoint_step(ckpt: Path) -> int:
    """The step of a downloaded ``checkpoints/last`` (model and training state), checked to agree."""
    import torch  # heavy

    model_step = json.loads((ckpt / "pretrained_model" / "train_config.json").read_text())["step"]
    # memory-mapped: the optimizer's tensors stay on disk, only the step is read
    state_step = torch.load(ckpt / TRAINING_STATE, weights_only=False, map_location="cpu", mmap=True)["step"]
    if model_step != state_step:
        raise BundleError(f"the last checkpoint is being written (model at step {model_step}, training state at step {state_step}): "
                          f"pause the training (SIGSTOP) and export again")
    return int(state_step)


def _publish(tmp: Path, folder: Path) -> None:
    """Rename ``tmp`` to ``folder``, replacing an unfinished bundle there: the old one is moved
    aside first (a dot-name, which :func:`import_bundles` skips) and removed after."""
    old = folder.with_name(f".{folder.name}.replaced")
    shutil.rmtree(old, ignore_errors=True)
    if folder.exists():
        folder.rename(old)
    tmp.rename(folder)
    shutil.rmtree(old, ignore_errors=True)


def export_run(run_id: str, dest: str | Path, unfinished: bool = False) -> Path:
    """Write the FINISHED training run ``run_id`` as a bundle under ``dest``; returns its folder.
    An existing bundle of the same run is left as it is (its files are verified), unless it is
    an unfinished bundle, which the finished run or a later checkpoint replaces. The bundle
    records the id the run was trained under (:func:`origin_run_id`), also when the run was
    itself imported, so that every machine names it alike. ``unfinished``: a run that has not
    finished is exported from its last checkpoint (see the module docstring)."""
    setup_mlflow()
    client = mlflow.MlflowClient()
    run = get_local_run(run_id)
    run_id = run.info.run_id
    finished = run.info.status == "FINISHED"
    if not finished and not unfinished:
        raise BundleError(f"run {run_id} is {run.info.status}: only finished runs are exported, unless asked for an unfinished one "
                          f"(unfinished=True, robustvla runs export --unfinished), which another machine resumes")
    if not finished and run.info.status not in RESUMABLE_STATUSES:
        raise BundleError(f"run {run_id} is {run.info.status}; an unfinished bundle is made of a run in {', '.join(RESUMABLE_STATUSES)}")
    if PARAMS_HASH_TAG not in run.data.tags:
        raise BundleError(f"run {run_id} has no {PARAMS_HASH_TAG} tag: not a robustvla run")
    folder = Path(dest) / bundle_name(run)
    old = read_bundle(folder) if (folder / "run.json").exists() else None  # verified
    if old is not None and old.get("status", "FINISHED") == "FINISHED":
        return folder  # never rewritten
    experiment = client.get_experiment(run.info.experiment_id).name
    Path(dest).mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".bundle-", dir=dest))  # beside its final place: one rename publishes it
    try:
        step = None
        if finished:
            ckpt = Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=CHECKPOINT_ARTIFACT, dst_path=str(tmp / "dl")))
            shutil.move(str(ckpt), tmp / "pretrained_model")
        else:
            try:
                ckpt = Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=LAST_CHECKPOINT_ARTIFACT, dst_path=str(tmp / "dl")))
            except Exception as err:  # noqa: BLE001  mlflow raises store-specific errors
                raise BundleError(f"run {run_id} has no checkpoint yet ({type(err).__name__}): nothing to resume from") from None
            if not (ckpt / TRAINING_STATE).exists():
                raise BundleError(f"run {run_id}'s last checkpoint has no {TRAINING_STATE}: nothing to resume from")
            step = _checkpoint_step(ckpt)
            if old is not None and old.get("step", -1) >= step:
                return folder  # the bundle already holds this checkpoint (or a later one)
            shutil.move(str(ckpt / "pretrained_model"), tmp / "pretrained_model")
            shutil.move(str(ckpt / TRAINING_STATE), tmp / TRAINING_STATE)
        shutil.rmtree(tmp / "dl", ignore_errors=True)
        with _gzip_text(tmp / METRICS_FILE) as f:
            out = csv.writer(f)
            out.writerow(["key", "step", "value", "timestamp"])
            for key in sorted(run.data.metrics):
                for m in client.get_metric_history(run_id, key):
                    if step is None or m.step <= step:  # an unfinished run's: up to its checkpoint, where it resumes
                        out.writerow([key, m.step, repr(m.value), m.timestamp])
        meta = {
            "bundle_version": BUNDLE_VERSION if finished else UNFINISHED_BUNDLE_VERSION, "experiment": experiment, "run_name": run.info.run_name,
            "run_id": origin_run_id(run), "start_time": run.info.start_time, "end_time": run.info.end_time,
            "params": dict(sorted(run.data.params.items())),
            "tags": {k: v for k, v in sorted(run.data.tags.items()) if not k.startswith(SKIP_TAGS) and k != IMPORTED_TAG},
            "files": _digest(tmp / "pretrained_model"),
        }
        if not finished:
            meta.update({"status": "UNFINISHED", "step": step, "training_state": hashlib.sha256((tmp / TRAINING_STATE).read_bytes()).hexdigest()})
        (tmp / "run.json").write_text(json.dumps(meta, indent=1) + "\n")
        _publish(tmp, folder)  # whole or not at all
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder


def export_runs(profile: str, dest: str | Path, run_ids: list[str] | None = None, unfinished: bool = False) -> list[Path]:
    """Bundles of ``run_ids``, or of every FINISHED run of the profile's training experiment;
    ``unfinished``: the given runs also when they have not finished (:func:`export_run`)."""
    setup_mlflow()
    if run_ids is None:
        exp = mlflow.get_experiment_by_name(experiment_name("train", profile))
        runs = [] if exp is None else mlflow.search_runs([exp.experiment_id], filter_string="attributes.status = 'FINISHED'", output_format="list")
        run_ids = [r.info.run_id for r in runs]
    return [export_run(r, dest, unfinished=unfinished) for r in run_ids]


def read_bundle(folder: str | Path) -> dict:
    """A bundle's ``run.json``, after checking that its checkpoint files are the ones exported."""
    folder = Path(folder)
    try:
        meta = json.loads((folder / "run.json").read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise BundleError(f"{folder} is not a run bundle: run.json cannot be read ({type(err).__name__}: {err})") from None
    missing = [k for k in ("bundle_version", "experiment", "params", "tags", "files") if k not in meta]
    if missing:
        raise BundleError(f"{folder}/run.json lacks {missing}")
    if meta["bundle_version"] > UNFINISHED_BUNDLE_VERSION:
        raise BundleError(f"{folder} is bundle version {meta['bundle_version']}; this robustvla reads up to {UNFINISHED_BUNDLE_VERSION}")
    if meta.get("status", "FINISHED") not in ("FINISHED", "UNFINISHED"):
        raise BundleError(f"{folder}/run.json has status {meta['status']!r}; valid: FINISHED, UNFINISHED")
    have = _digest(folder / "pretrained_model") if (folder / "pretrained_model").is_dir() else {}
    bad = sorted(k for k, v in meta["files"].items() if have.get(k) != v)
    if bad:
        raise BundleError(f"{folder}: checkpoint files missing or changed since export: {bad}")
    if meta.get("status") == "UNFINISHED":
        state = folder / TRAINING_STATE
        if not state.exists() or hashlib.sha256(state.read_bytes()).hexdigest() != meta.get("training_state"):
            raise BundleError(f"{folder}: {TRAINING_STATE} missing or changed since export")
    return meta


def bundle_metric_rows(folder: str | Path) -> list[dict[str, str]]:
    """Every metric value a bundle logged, as its ``metrics.csv.gz`` rows (key, step, value,
    timestamp, as text); none where the bundle holds no metrics file."""
    found = [Path(folder) / n for n in (METRICS_FILE, LEGACY_METRICS_FILE) if (Path(folder) / n).exists()]
    if not found:
        return []
    with (gzip.open(found[0], "rt", newline="") if found[0].name.endswith(".gz") else open(found[0], newline="")) as f:
        return list(csv.DictReader(f))


def bundle_folders(root: str | Path) -> list[Path]:
    """The bundle folders directly under ``root`` (those holding a ``run.json``), sorted by name;
    none if ``root`` does not exist. Dot-folders (an export's temporary or replaced bundle) are skipped."""
    root = Path(root)
    return sorted(f for f in root.iterdir() if not f.name.startswith(".") and (f / "run.json").exists()) if root.is_dir() else []


def find_bundle(root: str | Path, run_id: str) -> Path | None:
    """The bundle under ``root`` exported from MLflow run ``run_id`` (its origin id), or None."""
    for folder in bundle_folders(root):
        try:
            if json.loads((folder / "run.json").read_text()).get("run_id") == run_id:
                return folder
        except (OSError, json.JSONDecodeError):
            continue
    return None


def import_bundle(folder: str | Path) -> tuple[str, bool]:
    """(run id, imported): the local FINISHED run of the bundle, created when none with its params
    hash exists (then ``imported`` is True). An unfinished bundle becomes a KILLED run holding its
    checkpoint as ``checkpoints/last``, unless the store has the run finished or unfinished."""
    folder = Path(folder)
    meta = read_bundle(folder)
    unfinished = meta.get("status") == "UNFINISHED"
    setup_mlflow()
    key = meta["tags"][PARAMS_HASH_TAG]
    for status in ("FINISHED", *(RESUMABLE_STATUSES if unfinished else ())):
        found = find_run_by_hash(meta["experiment"], key, status)
        if found is not None:
            return found.info.run_id, False
    exp_id = setup_mlflow(meta["experiment"])
    client = mlflow.MlflowClient()
    tags = {**meta["tags"], IMPORTED_TAG: meta.get("run_id", "")}
    run = client.create_run(exp_id, start_time=meta.get("start_time"), tags=tags, run_name=meta.get("run_name"))
    rid = run.info.run_id
    try:
        params = [Param(k, v) for k, v in meta["params"].items()]
        for i in range(0, len(params), 100):
            client.log_batch(rid, params=params[i : i + 100])
        metrics = [Metric(r["key"], float(r["value"]), int(r["timestamp"]), int(r["step"])) for r in bundle_metric_rows(folder)]
        for i in range(0, len(metrics), 900):
            client.log_batch(rid, metrics=metrics[i : i + 900])
        client.log_artifacts(rid, str(folder / "pretrained_model"), CHECKPOINT_ARTIFACT)
        if unfinished:
            client.log_artifact(rid, str(folder / TRAINING_STATE), LAST_CHECKPOINT_ARTIFACT)  # last: as the trainer writes it
        client.set_terminated(rid, "KILLED" if unfinished else "FINISHED", end_time=None if unfinished else meta.get("end_time"))
    except BaseException:
        client.set_terminated(rid, "FAILED")  # never found by a lookup
        raise
    return rid, True


def import_bundles(root: str | Path) -> list[tuple[Path, str, bool]]:
    """Import every bundle folder under ``root`` (:func:`bundle_folders`): (folder, run id, imported)."""
    return [(f, *import_bundle(f)) for f in bundle_folders(root)]


__all__ = ["BUNDLE_VERSION", "UNFINISHED_BUNDLE_VERSION", "BundleError", "bundle_folders", "bundle_name", "export_run", "export_runs", "import_bundle", "import_bundles", "read_bundle"]
