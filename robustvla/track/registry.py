"""MLflow's model registry: a finished training run's checkpoint as a model version, and back.

A finished ``robustvla train`` run registers ``checkpoints/last/pretrained_model`` as a new version
of ``robustvla-<backbone>-<profile>`` (e.g. ``robustvla-pi0-small-cpu``), tagged with the method
and the training params; its lineage (the dataset, the base checkpoint of a fine-tune) is logged
as the run's inputs (``mlflow.log_input``), which ``mlflow ui`` shows with the model.
``models:/<name>/<version>`` (or ``models:/<name>/latest``) resolves to that checkpoint wherever
a policy is accepted (:func:`resolve_model_uri`).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Mapping

import mlflow
from mlflow.data.meta_dataset import MetaDataset
from mlflow.entities.model_registry import ModelVersion

from robustvla.track.mlflow_runs import flatten_params, get_local_run, setup_mlflow

CHECKPOINT_ARTIFACT = "checkpoints/last/pretrained_model"
MODEL_URI = re.compile(r"models:/(?P<name>[^/@]+)/(?P<version>\d+|latest)")
MAX_TAG_LEN = 5000  # MLflow's model-version tag value limit


def model_name(backbone: str, profile: str) -> str:
    """``robustvla-<backbone>-<profile>``, e.g. ``robustvla-pi0-small-cpu``."""
    return f"robustvla-{backbone}-{profile}"


def _dataset_input(source: str, name: str) -> MetaDataset:
    """A dataset entry for ``mlflow.log_input``: a local folder, a training run (``mlflow:<run id>``), or a hub repo id."""
    from mlflow.data.dataset_source_registry import resolve_dataset_source
    from mlflow.data.huggingface_dataset_source import HuggingFaceDatasetSource

    path, run_id = Path(source), str(source).removeprefix("mlflow:")
    if path.exists():
        uri = path.resolve().as_uri()
    elif re.fullmatch(r"[0-9a-f]{32}", run_id):  # a training run: its last checkpoint
        uri = f"{get_local_run(run_id).info.artifact_uri}/{CHECKPOINT_ARTIFACT}"  # a bundle's origin id names its imported run
    else:
        return MetaDataset(source=HuggingFaceDatasetSource(path=str(source)), name=name)
    with warnings.catch_warnings():  # a file:// URI matches two equivalent local source types
        warnings.filterwarnings("ignore", message="The specified dataset source can be interpreted in multiple ways")
        src = resolve_dataset_source(uri)
    return MetaDataset(source=src, name=name)


def log_lineage(dataset: str, base_checkpoint: str | None = None) -> None:
    """Log the active run's inputs: the training dataset and, for a fine-tune, its base checkpoint."""
    mlflow.log_input(_dataset_input(dataset, Path(str(dataset)).name), context="training")
    mlflow.set_tag("robustvla.dataset", str(dataset))
    if base_checkpoint:
        mlflow.log_input(_dataset_input(str(base_checkpoint), f"base: {Path(str(base_checkpoint)).name}"), context="base_checkpoint")
        mlflow.set_tag("robustvla.base_checkpoint", str(base_checkpoint))


def register_checkpoint(run_id: str, name: str, method: str, params: Mapping, description: str | None = None) -> ModelVersion:
    """Register run ``run_id``'s last checkpoint as a new version of model ``name`` (created when
    missing), tagged ``method`` and the flattened training ``params``."""
    client = mlflow.MlflowClient()
    try:
        client.get_registered_model(name)
    except mlflow.exceptions.MlflowException:
        client.create_registered_model(name, description=f"robustvla policies ({name.removeprefix('robustvla-')}), one version per finished training run")
    run = client.get_run(run_id)
    tags = {"method": method, **{f"param.{k}": v[:MAX_TAG_LEN] for k, v in flatten_params(params).items()}}
    for key in ("robustvla.dataset", "robustvla.base_checkpoint"):
        if key in run.data.tags:
            tags[key.removeprefix("robustvla.")] = run.data.tags[key]
    return client.create_model_version(name, source=f"{run.info.artifact_uri}/{CHECKPOINT_ARTIFACT}", run_id=run_id, tags=tags, description=description)


def resolve_model_uri(uri: str) -> Path:
    """The local checkpoint folder of ``models:/<name>/<version>`` (``latest``: the newest version);
    ``FileNotFoundError`` naming the registered models or versions for an unknown one."""
    m = MODEL_URI.fullmatch(uri)
    if m is None:
        raise FileNotFoundError(f"{uri!r} is not a model URI; valid: models:/<name>/<version> or models:/<name>/latest")
    setup_mlflow()
    client = mlflow.MlflowClient()
    name, version = m["name"], m["version"]
    versions = client.search_model_versions(f"name = '{name}'")
    if not versions:
        known = sorted(r.name for r in client.search_registered_models())
        raise FileNotFoundError(f"no registered model {name!r}; registered: {', '.join(known) or 'none'}")
    by_version = {str(mv.version): mv for mv in versions}
    if version == "latest":
        version = str(max(int(v) for v in by_version))
    if version not in by_version:
        raise FileNotFoundError(f"model {name!r} has no version {version}; versions: {', '.join(sorted(by_version, key=int))}")
    mv = by_version[version]
    try:
        return Path(mlflow.artifacts.download_artifacts(artifact_uri=mv.source))
    except Exception as err:  # noqa: BLE001  mlflow raises store-specific errors
        raise FileNotFoundError(f"{uri}: its checkpoint {mv.source} (run {mv.run_id}) cannot be read ({err})") from err


def register_training_run(run_id: str, policy: str, size: str, profile: str, method: str, params: Mapping, dataset: str, base_checkpoint: str | None = None) -> ModelVersion:
    """Log a finished training run's lineage (its active run) and register its last checkpoint as
    a version of ``robustvla-<policy>-<size>-<profile>``."""
    log_lineage(dataset, base_checkpoint)
    return register_checkpoint(run_id, model_name(f"{policy}-{size}", profile), method, params,
                               description=f"{method} on {dataset}" + (f", fine-tuned from {base_checkpoint}" if base_checkpoint else ""))
