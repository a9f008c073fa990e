"""``robustvla demos``: generate scripted-expert demonstrations as a LeRobotDataset, tracked in MLflow."""

from __future__ import annotations

from pathlib import Path

import mlflow

from robustvla.data.demos import DemoConfig, generate_demos, verify_dataset
from robustvla.track import experiment_name
from robustvla.track.mlflow_runs import start_or_resume_run
from robustvla.track.versions import package_versions


def run_demos(cfg: DemoConfig, root: Path | None, profile: str = "cpu", progress: bool = True, workers: int = 1) -> Path:
    """Generate (or resume / reuse) the dataset inside an MLflow run of ``robustvla/<profile>/demos``
    (``workers`` processes, one task each at a time; not a param: the dataset is the same); a
    generation that was killed left its run unfinished, and the re-run that resumes it finishes it."""
    params = {**cfg.to_dict(), "profile": profile, **package_versions()}
    with start_or_resume_run(experiment_name("demos", profile), params, kind="demos", run_name=cfg.name):
        path = generate_demos(cfg, root=root, progress=progress, workers=workers)
        manifest = verify_dataset(path)
        for task, st in manifest["expert_stats"].items():
            mlflow.log_metric(f"expert_success_rate.task{task}", st["successes"] / max(st["attempts"], 1))
            mlflow.log_metric(f"expert_attempts.task{task}", st["attempts"])
        mlflow.log_metrics({"frames": manifest["frames"], "episodes": len(manifest["episodes"]), **{f"seconds_{k}": v for k, v in manifest["seconds"].items()}})
        mlflow.set_tags({"dataset.path": str(path), "dataset.content_hash": manifest["content_hash"]})
    return path
