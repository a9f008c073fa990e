"""What a training run logged, read back from MLflow as tables (the plots draw from these).

``metric_history(run_id)`` is one wide table by step: ``train/<name>`` metrics as ``<name>``
(``loss``, ``clean``, ``out``, ``pulls_shift``, ...) and every arm's loss gap as
``arm_gap/<arm>`` (logged every ``TrainArgs.arm_gap_every`` steps by methods over input arms).
``budget_check(history)`` says whether a fine-tune was long enough for its robust terms to settle
(Table 1's protocol: L_in and L_out change by under 5% and the arms' shares by a total variation
under 0.1 between the last two 1,000-step blocks).
"""

from __future__ import annotations

import mlflow
import numpy as np
import pandas as pd

from robustvla.track.mlflow_runs import get_local_run

TRAIN_PREFIX = "train/"
ARM_GAP_PREFIX = "arm_gap/"


def metric_history(run_id: str, prefixes: tuple[str, ...] = (TRAIN_PREFIX, ARM_GAP_PREFIX)) -> pd.DataFrame:
    """Every metric of an MLflow run under ``prefixes`` as a wide table indexed by step
    (``train/`` is dropped from the column names, other prefixes are kept)."""
    client = mlflow.MlflowClient()
    run = get_local_run(run_id)  # a bundle's origin id names its imported run
    run_id = run.info.run_id
    keys = [k for k in run.data.metrics if k.startswith(prefixes)]
    return _wide({k: {m.step: m.value for m in client.get_metric_history(run_id, k)} for k in keys})


def bundle_history(folder, prefixes: tuple[str, ...] = (TRAIN_PREFIX, ARM_GAP_PREFIX)) -> pd.DataFrame:
    """:func:`metric_history` of a committed run bundle (``reports/<profile>/runs/<name>``), read
    from its ``metrics.csv.gz`` instead of MLflow: the same table, so a report can be rebuilt from
    the bundle it rests on."""
    from robustvla.track.bundles import bundle_metric_rows

    by_key: dict[str, dict[int, float]] = {}
    for r in bundle_metric_rows(folder):
        if r["key"].startswith(prefixes):
            by_key.setdefault(r["key"], {})[int(r["step"])] = float(r["value"])
    return _wide(by_key)


def _wide(by_key: dict[str, dict[int, float]]) -> pd.DataFrame:
    frames = [pd.Series(values, name=k.removeprefix(TRAIN_PREFIX)) for k, values in by_key.items()]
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


BUDGET_BLOCK = 1000  # steps per block of the budget check
BUDGET_LOSS_TOLERANCE = 0.05  # relative change of L_in and L_out between the last two blocks
BUDGET_SHARE_TOLERANCE = 0.1  # total-variation change of the arm shares between the last two blocks


def budget_check(history: pd.DataFrame, block: int = BUDGET_BLOCK, loss_tolerance: float = BUDGET_LOSS_TOLERANCE,
                 share_tolerance: float = BUDGET_SHARE_TOLERANCE) -> dict:
    """Is a fine-tune long enough for its robust terms to settle? From its :func:`metric_history`:

    - ``in_change`` / ``out_change``: ``|mean_last - mean_previous| / mean_previous`` of L_in
      (``in``) and L_out (``out``) over the last two ``block``-step blocks (steps
      ``(S - 2 block, S - block]`` and ``(S - block, S]``, S the last logged step);
    - ``arm_tv``: the total-variation distance ``0.5 sum |p - q|`` between the arms' shares of the
      pulls made in each block (from the cumulative ``pulls_<arm>`` counts at the block edges);
    - ``clean_change``: the same change of the clean loss (``clean``, or ``flow_matching`` for the
      clean and DR objectives), for information;
    - ``enough``: every measured criterion under its tolerance (None when the method has none of
      the three, or when the run has fewer than two blocks: ``note`` says which).

    A term the method does not have is NaN."""
    if block < 1:
        raise ValueError(f"block must be >= 1 step, got {block}")
    out = {"steps": int(history.index.max()) if len(history) else 0, "block": block,
           **{f"{k}_{s}": float("nan") for k in ("clean", "in", "out") for s in ("previous", "last", "change")}, "arm_tv": float("nan"),
           "enough": None, "note": ""}
    last = out["steps"]
    if last < 2 * block:
        out["note"] = f"{last} steps: fewer than two blocks of {block}"
        return out
    edges = (last - 2 * block, last - block, last)
    in_block = [(history.index > lo) & (history.index <= hi) for lo, hi in zip(edges, edges[1:])]
    clean_key = "clean" if "clean" in history else "flow_matching"
    for name, key in (("clean", clean_key), ("in", "in"), ("out", "out")):
        if key in history:
            prev, cur = (float(history.loc[m, key].mean()) for m in in_block)
            out.update({f"{name}_previous": prev, f"{name}_last": cur, f"{name}_change": abs(cur - prev) / abs(prev) if prev else float("nan")})
    pulls = history[[c for c in history.columns if c.startswith("pulls_")]]
    if pulls.shape[1]:
        at = [pulls[pulls.index <= e].ffill().iloc[-1].fillna(0).to_numpy(float) if (pulls.index <= e).any() else np.zeros(pulls.shape[1]) for e in edges]
        made = [at[1] - at[0], at[2] - at[1]]
        if min(m.sum() for m in made) > 0:
            p, q = (m / m.sum() for m in made)
            out["arm_tv"] = float(0.5 * np.abs(p - q).sum())
    measured = [out["in_change"] < loss_tolerance if not np.isnan(out["in_change"]) else None,
                out["out_change"] < loss_tolerance if not np.isnan(out["out_change"]) else None,
                out["arm_tv"] < share_tolerance if not np.isnan(out["arm_tv"]) else None]
    measured = [m for m in measured if m is not None]
    if measured:
        out["enough"] = bool(all(measured))
    else:
        out["note"] = "no robust term (L_in, L_out or arm pulls) logged"
    return out


def run_budget_check(run_id: str, block: int = BUDGET_BLOCK) -> dict:
    """:func:`budget_check` of an MLflow training run."""
    return budget_check(metric_history(run_id, (TRAIN_PREFIX,)), block)
