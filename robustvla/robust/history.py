"""What a training run logged, read back from MLflow as tables (the plots draw from these).

``metric_history(run_id)`` is one wide table by step: ``train/<name>`` metrics as ``<name>``
(``loss``, ``clean``, ``out``, ``pulls_shift``, ...) and every arm's loss gap as
``arm_gap/<arm>`` (logged every ``TrainArgs.arm_gap_every`` steps by methods over input arms).
"""

from __future__ import annotations

import mlflow
import pandas as pd

TRAIN_PREFIX = "train/"
ARM_GAP_PREFIX = "arm_gap/"


def metric_history(run_id: str, prefixes: tuple[str, ...] = (TRAIN_PREFIX, ARM_GAP_PREFIX)) -> pd.DataFrame:
    """Every metric of an MLflow run under ``prefixes`` as a wide table indexed by step
    (``train/`` is dropped from the column names, other prefixes are kept)."""
    client = mlflow.MlflowClient()
    keys = [k for k in client.get_run(run_id).data.metrics if k.startswith(prefixes)]
    frames = []
    for k in keys:
        name = k.removeprefix(TRAIN_PREFIX)
        frames.append(pd.Series({m.step: m.value for m in client.get_metric_history(run_id, k)}, name=name))
    return pd.concat(frames, axis=1).sort_index() if frames else pd.DataFrame()


def action_ball_summary(histories: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """One row per run (e.g. one per ``action_eps_space``) from its :func:`metric_history`: the
    mean clean and output losses over its steps, their gap ``L_out - L_clean`` (``out_rise``)
    and the mean achieved |delta| of each action dim in the env's units (``abs_delta_raw_<d>``)."""
    rows = {}
    for name, h in histories.items():
        row = {k: float(h[k].mean()) for k in ("clean", "out", "out_rise") if k in h}
        row.update({c.removeprefix("out_"): float(h[c].mean()) for c in h.columns if c.startswith("out_abs_delta_raw_")})
        rows[name] = row
    return pd.DataFrame.from_dict(rows, orient="index")
