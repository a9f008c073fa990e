"""MLflow helpers: one embedded sqlite store by default, runs looked up by their params.

Every run (demos, train, eval) is an MLflow run whose params fully describe it. A notebook
that needs a result looks it up by those params and computes it only when no *finished* run
has them (``get_or_compute``), which makes batch reproduction resumable: a crashed run is
marked FAILED by MLflow and is never mistaken for a result.

Store location: ``$MLFLOW_TRACKING_URI`` when set, else ``sqlite:///<project>/mlflow.db``,
with artifacts next to it in ``<project>/mlartifacts`` (view with
``mlflow ui --backend-store-uri sqlite:///mlflow.db``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import mlflow
from mlflow.entities import Run
from mlflow.exceptions import MlflowException

from robustvla.profiles import PROJECT_ROOT

# A checkpoint lookup copies its 7 files out of the local store in milliseconds, and MLflow draws a
# progress bar for each copy: `reproduce --plan` printed one per policy it checked. Off unless the
# caller asked for it (set the variable to "true").
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

PARAMS_HASH_TAG = "robustvla.params_hash"
IMPORTED_TAG = "robustvla.imported_from"  # the run id a bundle came from (robustvla.track.bundles)
RESUMABLE_STATUSES = ("RUNNING", "FAILED", "KILLED")  # a training run that has not finished: the trainer resumes it
KIND_TAG = "robustvla.kind"
MAX_PARAM_LEN = 6000  # MLflow 3 param value limit
DESCRIPTION_TAG = "mlflow.note.content"  # what mlflow ui shows as an experiment's description
EXPERIMENT_DESCRIPTIONS = {
    "demos": "Scripted-expert LIBERO demonstrations, one run per LeRobotDataset written (its params are the DemoConfig).",
    "train": "Policy training runs (baseline and RobustVLA objectives), one per TrainArgs; a finished run registers its "
             "checkpoint as a version of the model robustvla-<backbone>-<profile>, its dataset and base checkpoint as inputs.",
    "eval": "Evaluation cells: one run per (policy version, suite, task, perturbation, env settings) with its paired "
            "episodes' success rate, Wilson interval and per-episode table.",
    "quickstart": "One random-action LIBERO episode, recorded to Rerun: checks the set-up end to end.",
}


def tracking_uri() -> str:
    """The MLflow store in force: ``$MLFLOW_TRACKING_URI`` or the project's sqlite file."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{PROJECT_ROOT / 'mlflow.db'}"


def _artifact_root(uri: str) -> str:
    """Artifacts live beside a sqlite store (``<db folder>/mlartifacts``), never in the cwd."""
    if uri.startswith("sqlite:///"):
        db = Path(uri[len("sqlite:///") :])
        return (db.parent / "mlartifacts").resolve().as_uri()
    return os.environ.get("ROBUSTVLA_ARTIFACT_ROOT", "")


def experiment_description(experiment: str) -> str:
    """The description of ``robustvla/<profile>/<kind>`` (its kind's entry), or a generic one."""
    parts = experiment.split("/")
    kind, profile = (parts[2], parts[1]) if len(parts) == 3 and parts[0] == "robustvla" else (None, None)
    base = EXPERIMENT_DESCRIPTIONS.get(kind, "robustvla runs.")
    return f"{base} Profile: {profile}." if profile else base


def training_run_name(policy: str, size: str, method: str, dataset: str, seed: int) -> str:
    """A training run's readable name, e.g. ``pi0-small baseline libero_spatial t0-3 seed0``: the
    suite and tasks read from a ``robustvla demos`` dataset's folder name, else the dataset's name.

    >>> training_run_name("pi0", "small", "robustvla", "data/libero_spatial_t0-1-2-3_50ep_128px_fast_s0", 1)
    'pi0-small robustvla libero_spatial t0-3 seed1'
    """
    name = Path(str(dataset).rstrip("/")).name
    m = re.match(r"(?P<suite>.+?)_t(?P<tasks>\d+(?:-\d+)*)_\d+ep_", name)
    if m:
        tasks = [int(t) for t in m["tasks"].split("-")]
        consecutive = len(tasks) > 2 and tasks == list(range(tasks[0], tasks[-1] + 1))
        name = f"{m['suite']} t{tasks[0]}-{tasks[-1]}" if consecutive else f"{m['suite']} t{m['tasks']}"
    return f"{policy}-{size} {method} {name} seed{seed}"


def experiment_name(kind: str, profile: str) -> str:
    """``robustvla/<profile>/<kind>``, e.g. ``robustvla/cpu/eval``."""
    return f"robustvla/{profile}/{kind}"


def setup_mlflow(experiment: str | None = None, uri: str | None = None) -> str | None:
    """Point MLflow at the store and (optionally) select/create ``experiment``; returns its id."""
    uri = uri or tracking_uri()
    mlflow.set_tracking_uri(uri)
    if experiment is None:
        return None
    exp = mlflow.get_experiment_by_name(experiment)
    if exp is None:
        root = _artifact_root(uri)
        exp_id = mlflow.create_experiment(
            experiment, artifact_location=f"{root}/{experiment.replace('/', '_')}" if root else None,
            tags={DESCRIPTION_TAG: experiment_description(experiment)},
        )
    else:
        exp_id = exp.experiment_id
        if DESCRIPTION_TAG not in exp.tags:  # experiments made before descriptions existed
            mlflow.MlflowClient().set_experiment_tag(exp_id, DESCRIPTION_TAG, experiment_description(experiment))
    mlflow.set_experiment(experiment_id=exp_id)
    return exp_id


def flatten_params(params: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested dicts to ``a.b`` keys with string values (lists/tuples comma-joined)."""
    flat: dict[str, str] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_params(value, prefix=f"{name}."))
        elif isinstance(value, (list, tuple)):
            flat[name] = ",".join(map(str, value))
        else:
            flat[name] = str(value)
    for key, value in flat.items():
        if len(value) > MAX_PARAM_LEN:
            raise ValueError(f"param {key!r} is {len(value)} characters; MLflow keeps at most {MAX_PARAM_LEN}")
    return flat


def params_hash(params: Mapping[str, Any]) -> str:
    """Stable 16-hex-digit key of a run's flattened params (the get-or-compute lookup key)."""
    blob = json.dumps(flatten_params(params), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def find_run(experiment: str, params: Mapping[str, Any], status: str = "FINISHED") -> Run | None:
    """The newest run of ``experiment`` whose params hash to ``params_hash(params)``, or None."""
    return find_run_by_hash(experiment, params_hash(params), status)


def experiment_runs(experiment: str, filter_string: str, max_results: int | None = None) -> list[Run]:
    """The runs of ``experiment`` matching ``filter_string`` (MLflow's search syntax), newest
    first, at most ``max_results``; none without the experiment."""
    setup_mlflow()
    exp = mlflow.get_experiment_by_name(experiment)
    if exp is None:
        return []
    limit = {} if max_results is None else {"max_results": max_results}
    return mlflow.search_runs(experiment_ids=[exp.experiment_id], filter_string=filter_string, order_by=["attributes.start_time DESC"], output_format="list", **limit)


def find_run_by_hash(experiment: str, key: str, status: str = "FINISHED") -> Run | None:
    """The newest run of ``experiment`` tagged with params hash ``key`` and ``status``, or None."""
    runs = experiment_runs(experiment, f"tags.`{PARAMS_HASH_TAG}` = '{key}' and attributes.status = '{status}'", max_results=1)
    return runs[0] if runs else None


def runs_with_hash(experiment: str, key: str, statuses: tuple[str, ...]) -> list[Run]:
    """The runs of ``experiment`` tagged with params hash ``key`` whose status is among
    ``statuses``, newest first (one search; none without the experiment)."""
    return [r for r in experiment_runs(experiment, f"tags.`{PARAMS_HASH_TAG}` = '{key}'") if r.info.status in statuses]


def origin_run_id(run: Run) -> str:
    """The id a run was trained under: its own, or for a run imported from a bundle the id it had
    on the machine that trained it. Policies are named by it (``mlflow:<origin id>``), so a cell
    keyed by its policy's name is the same cell on every machine, and the committed episode
    archive matches it after a fresh machine imports the bundles."""
    return run.data.tags.get(IMPORTED_TAG) or run.info.run_id


def get_local_run(run_id: str) -> Run:
    """The run of this store named ``run_id``: the run with that id, else the finished run imported
    from a bundle of it (:func:`origin_run_id`). ``LookupError`` when neither exists."""
    setup_mlflow()
    try:
        return mlflow.get_run(run_id)
    except MlflowException:
        pass
    found = mlflow.search_runs(
        search_all_experiments=True,
        filter_string=f"tags.`{IMPORTED_TAG}` = '{run_id}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
        output_format="list",
    )
    if not found:
        raise LookupError(f"no MLflow run {run_id} in {tracking_uri()}, and none imported from it (robustvla runs import puts the committed bundles into the store)")
    return found[0]


@contextlib.contextmanager
def start_run(
    experiment: str,
    params: Mapping[str, Any],
    kind: str | None = None,
    run_name: str | None = None,
    nested: bool = False,
    tags: Mapping[str, str] | None = None,
    context: Mapping[str, Any] | None = None,
) -> Iterator[mlflow.ActiveRun]:
    """Start a run in ``experiment`` with ``params`` logged and the params-hash tag set;
    ``context`` params are logged too but are not part of the hash (what a run was made under,
    e.g. the profile's evaluation settings, that does not change what it computes).

    A run left by an exception is marked FAILED (so lookups never return it)."""
    setup_mlflow(experiment)
    all_tags = {PARAMS_HASH_TAG: params_hash(params), **(tags or {})}
    if kind:
        all_tags[KIND_TAG] = kind
    with mlflow.start_run(run_name=run_name, nested=nested, tags=all_tags) as run:
        flat = {**flatten_params(context or {}), **flatten_params(params)}
        items = list(flat.items())
        for i in range(0, len(items), 100):  # log_params takes at most 100 at once
            mlflow.log_params(dict(items[i : i + 100]))
        yield run


@contextlib.contextmanager
def start_or_resume_run(experiment: str, params: Mapping[str, Any], kind: str | None = None, run_name: str | None = None,
                        context: Mapping[str, Any] | None = None, resume: bool = True) -> Iterator[tuple[mlflow.ActiveRun, bool]]:
    """(active run, resumed): :func:`start_run`, unless ``resume`` and a run with these params was
    left unfinished (RUNNING after its process was killed, FAILED, KILLED): the newest of those is
    reopened, so the re-run that resumes the work (a training, a dataset's generation) finishes the
    run that began it instead of leaving it beside a new one."""
    left = runs_with_hash(experiment, params_hash(params), RESUMABLE_STATUSES) if resume else []
    if not left:
        with start_run(experiment, params, kind=kind, run_name=run_name, context=context) as run:
            yield run, False
        return
    setup_mlflow(experiment)
    with mlflow.start_run(run_id=left[0].info.run_id) as run:
        yield run, True


def get_or_compute(
    experiment: str,
    params: Mapping[str, Any],
    compute: Callable[[mlflow.ActiveRun], Any],
    kind: str | None = None,
    run_name: str | None = None,
) -> Run:
    """Return the finished run with these params, or run ``compute(active_run)`` inside a new one.

    ``compute`` logs whatever it produces (metrics, artifacts) into the active run."""
    found = find_run(experiment, params)
    if found is not None:
        return found
    with start_run(experiment, params, kind=kind, run_name=run_name) as active:
        compute(active)
        run_id = active.info.run_id
    return mlflow.get_run(run_id)


def log_dataframe(df, artifact_file: str) -> None:
    """Log a pandas DataFrame as a CSV artifact of the active run."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(artifact_file).name
        df.to_csv(path, index=False)
        parent = str(Path(artifact_file).parent)
        mlflow.log_artifact(str(path), artifact_path=None if parent == "." else parent)
