"""``L_out - L_clean`` of a short run in each action-eps space: the measurement behind the choice
of ``action_eps_space`` (a ball of ``eps`` in normalised units, or in the env's raw units per dim).

Example (a 200-step ``no_in`` fine-tune of a baseline, once per space)::

    compare_action_eps_spaces(TrainArgs(dataset=..., method="no_in", steps=200, init_from="mlflow:<baseline run>", lr=..., warmup_steps=20))
"""

from __future__ import annotations

import pandas as pd

from robustvla.robust.history import action_ball_summary, metric_history
from robustvla.robust.methods import get_method
from robustvla.robust.robust_methods import ACTION_EPS_SPACES
from robustvla.robust.trainer import TrainArgs, train


def compare_action_eps_spaces(args: TrainArgs, spaces=ACTION_EPS_SPACES, method_kwargs: dict | None = None, **train_kwargs) -> pd.DataFrame:
    """Train ``args`` once per space (each its own MLflow run, reused when it exists) and return
    their :func:`robustvla.robust.history.action_ball_summary`: one row per space with the mean
    ``clean``, ``out``, ``out_rise`` (``L_out - L_clean``) and ``abs_delta_raw_<d>``."""
    if not getattr(get_method(args.method, **(method_kwargs or {})), "use_out", False):
        raise ValueError(f"method {args.method!r} has no action ball; use one with the output term: robustvla, no_in, no_ucb")
    runs = {s: train(args, method_kwargs={**(method_kwargs or {}), "action_eps_space": s}, **train_kwargs).run_id for s in spaces}
    return action_ball_summary({s: metric_history(r) for s, r in runs.items()})
