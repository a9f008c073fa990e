"""Trained runs as committed folders ("bundles"), so that a fresh machine starts from them.

A training run lives in an MLflow store under ``~/.cache``, which a fresh machine does not have;
a report's policies would then be trained again (the cpu baseline alone is about 45 min on 2
cores). A bundle is a finished training run as plain files, small enough to commit beside the
report it feeds (``reports/<profile>/runs/<name>/``):

- ``run.json``: the experiment, run name, params, tags and final metrics, and the run id it came from;
- ``metrics.csv.gz``: every logged metric value (key, step, value, timestamp), for the training-dynamics
  plots, gzipped (a 5,000-step RobustVLA run logs 8 MB of it; bundles written before hold ``metrics.csv``);
- ``pretrained_model/``: the final checkpoint (EMA weights, config, processors), byte for byte.

:func:`import_bundles` makes each one a FINISHED run of the local store with the same params and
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

from robustvla.track.mlflow_runs import IMPORTED_TAG, PARAMS_HASH_TAG, experiment_name, find_run_by_hash, get_local_run, origin_run_id, setup_mlflow

BUNDLE_VERSION = 1
CHECKPOINT_ARTIFACT = "checkpoints/last/pretrained_model"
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


def export_run(run_id: str, dest: str | Path) -> Path:
    """Write the FINISHED training run ``run_id`` as a bundle under ``dest``; returns its folder.
    An existing bundle of the same run is left as it is (its files are verified). The bundle
    records the id the run was trained under (:func:`origin_run_id`), also when the run was
    itself imported, so that every machine names it alike."""
    setup_mlflow()
    client = mlflow.MlflowClient()
    run = get_local_run(run_id)
    run_id = run.info.run_id
    if run.info.status != "FINISHED":
        raise BundleError(f"run {run_id} is {run.info.status}: only finished runs are exported")
    if PARAMS_HASH_TAG not in run.data.tags:
        raise BundleError(f"run {run_id} has no {PARAMS_HASH_TAG} tag: not a robustvla run")
    folder = Path(dest) / bundle_name(run)
    if (folder / "run.json").exists():
        read_bundle(folder)  # verified, never rewritten
        return folder
    experiment = client.get_experiment(run.info.experiment_id).name
    Path(dest).mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".bundle-", dir=dest))  # beside its final place: one rename publishes it
    try:
        ckpt = Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=CHECKPOINT_ARTIFACT, dst_path=str(tmp / "dl")))
        shutil.move(str(ckpt), tmp / "pretrained_model")
        shutil.rmtree(tmp / "dl", ignore_errors=True)
        with _gzip_text(tmp / METRICS_FILE) as f:
            out = csv.writer(f)
            out.writerow(["key", "step", "value", "timestamp"])
            for key in sorted(run.data.metrics):
                for m in client.get_metric_history(run_id, key):
                    out.writerow([key, m.step, repr(m.value), m.timestamp])
        meta = {
            "bundle_version": BUNDLE_VERSION, "experiment": experiment, "run_name": run.info.run_name, "run_id": origin_run_id(run),
            "start_time": run.info.start_time, "end_time": run.info.end_time,
            "params": dict(sorted(run.data.params.items())),
            "tags": {k: v for k, v in sorted(run.data.tags.items()) if not k.startswith(SKIP_TAGS) and k != IMPORTED_TAG},
            "files": _digest(tmp / "pretrained_model"),
        }
        (tmp / "run.json").write_text(json.dumps(meta, indent=1) + "\n")
        tmp.rename(folder)  # whole or not at all
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder


def export_runs(profile: str, dest: str | Path, run_ids: list[str] | None = None) -> list[Path]:
    """Bundles of ``run_ids``, or of every FINISHED run of the profile's training experiment."""
    setup_mlflow()
    if run_ids is None:
        exp = mlflow.get_experiment_by_name(experiment_name("train", profile))
        runs = [] if exp is None else mlflow.search_runs([exp.experiment_id], filter_string="attributes.status = 'FINISHED'", output_format="list")
        run_ids = [r.info.run_id for r in runs]
    return [export_run(r, dest) for r in run_ids]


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
    if meta["bundle_version"] > BUNDLE_VERSION:
        raise BundleError(f"{folder} is bundle version {meta['bundle_version']}; this robustvla reads up to {BUNDLE_VERSION}")
    have = _digest(folder / "pretrained_model") if (folder / "pretrained_model").is_dir() else {}
    bad = sorted(k for k, v in meta["files"].items() if have.get(k) != v)
    if bad:
        raise BundleError(f"{folder}: checkpoint files missing or changed since export: {bad}")
    return meta


def import_bundle(folder: str | Path) -> tuple[str, bool]:
    """(run id, imported): the local FINISHED run of the bundle, created when none with its params
    hash exists (then ``imported`` is True)."""
    folder = Path(folder)
    meta = read_bundle(folder)
    setup_mlflow()
    key = meta["tags"][PARAMS_HASH_TAG]
    found = find_run_by_hash(meta["experiment"], key)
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
        metrics = []
        found = [folder / n for n in (METRICS_FILE, LEGACY_METRICS_FILE) if (folder / n).exists()]
        if found:
            with (gzip.open(found[0], "rt", newline="") if found[0].name.endswith(".gz") else open(found[0], newline="")) as f:
                metrics = [Metric(r["key"], float(r["value"]), int(r["timestamp"]), int(r["step"])) for r in csv.DictReader(f)]
        for i in range(0, len(metrics), 900):
            client.log_batch(rid, metrics=metrics[i : i + 900])
        client.log_artifacts(rid, str(folder / "pretrained_model"), CHECKPOINT_ARTIFACT)
        client.set_terminated(rid, "FINISHED", end_time=meta.get("end_time"))
    except BaseException:
        client.set_terminated(rid, "FAILED")  # never found by a lookup
        raise
    return rid, True


def import_bundles(root: str | Path) -> list[tuple[Path, str, bool]]:
    """Import every bundle folder under ``root`` (none if it does not exist): (folder, run id, imported)."""
    root = Path(root)
    if not root.is_dir():
        return []
    return [(f, *import_bundle(f)) for f in sorted(root.iterdir()) if (f / "run.json").exists()]


__all__ = ["BundleError", "bundle_name", "export_run", "export_runs", "import_bundle", "import_bundles", "read_bundle"]
