"""Training runs found by their arguments, without their demonstrations.

The trainer keys a run by what it computes from, the data's content among it
(:func:`robustvla.robust.trainer.train`), so it needs the demonstrations to find a run. The
plan (:mod:`robustvla.reproduce_plan`) and the pipeline on a machine without the demonstrations
(:func:`robustvla.pipeline.baseline_policy`) find runs by their arguments instead:

- every training argument but the places (``PLACES``: where the data and the start live, which
  differ across machines and in imported bundles);
- the method's hyperparameters (robust methods), as the trainer keys them;
- a fine-tune's start by its content hash (``init.version``), not its run id;
- the data by the dataset folder's name, which is its demo config's (suite, tasks, episodes,
  resolution, visuals, seed). Demonstrations of one config made on two machines can differ by a
  few frames; both count here.
"""

from __future__ import annotations

from pathlib import Path

import mlflow

from robustvla.track import experiment_name, setup_mlflow
from robustvla.track.mlflow_runs import flatten_params

PLACES = ("train.dataset", "train.init_from")  # where the data and the start live: logged, not keyed


def training_runs(profile: str) -> list:
    """Every run of the profile's training experiment, newest first."""
    setup_mlflow()
    exp = mlflow.get_experiment_by_name(experiment_name("train", profile))
    return mlflow.search_runs(experiment_ids=[exp.experiment_id], order_by=["attributes.start_time DESC"], output_format="list") if exp else []


def matching_runs(args, runs: list, method_kwargs: dict | None = None) -> list:
    """The ``runs`` (any status, in their order) whose training arguments are ``args`` and whose
    method has the hyperparameters ``method_kwargs`` resolves to (see the module docstring)."""
    from robustvla.eval.harness import policy_version  # resolves mlflow: specs (hashes the checkpoint's files)
    from robustvla.robust.methods import get_method  # heavy: torch

    wanted = {k: v for k, v in flatten_params({"train": args.identity()}).items() if k not in PLACES}
    method = get_method(args.method, **(method_kwargs or {}))
    if hasattr(method, "params"):  # robust methods: their hyperparameters key the run too
        wanted.update(flatten_params({"method": method.params()}))
    if args.init_from:
        wanted["init.version"] = policy_version(args.init_from)
    data = Path(args.dataset).name
    return [r for r in runs if Path(r.data.params.get("train.dataset", "")).name == data and all(r.data.params.get(k) == v for k, v in wanted.items())]


__all__ = ["PLACES", "matching_runs", "training_runs"]
