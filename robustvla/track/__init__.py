"""Tracking: MLflow runs (params, metrics, checkpoints, get-or-compute) and Rerun recordings (3D MuJoCo scenes included)."""

from robustvla.track.mlflow_runs import (
    experiment_name,
    find_run,
    flatten_params,
    get_or_compute,
    log_dataframe,
    params_hash,
    setup_mlflow,
    start_run,
    tracking_uri,
)
from robustvla.track.mujoco_rerun import MujocoScene
from robustvla.track.rerun_rec import Recording

__all__ = [
    "MujocoScene",
    "Recording",
    "experiment_name",
    "find_run",
    "flatten_params",
    "get_or_compute",
    "log_dataframe",
    "params_hash",
    "setup_mlflow",
    "start_run",
    "tracking_uri",
]
