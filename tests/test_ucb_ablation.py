"""The UCB ablation's models and its reading against the paper (robustvla.eval.ucb_ablation)."""

from __future__ import annotations

import dataclasses

import pandas as pd

from robustvla.eval.ucb_ablation import OBSERVATION_ROWS, PAPER_UCB_ABLATION, UCB_ROWS, paper_value, ucb_markdown, ucb_model_kwargs, ucb_success_table, ucb_versus_robust
from robustvla.robust.robust_methods import RobustObjective


def test_each_variant_changes_one_field_of_table_1s_balancer_and_the_paper_table_is_transcribed():
    defaults = {f.name: f.default for f in dataclasses.fields(RobustObjective)}
    kwargs = ucb_model_kwargs()
    assert kwargs["pi0"] is None and kwargs["RobustVLA"] == {}
    for label, kw in list(kwargs.items())[2:]:
        (field, value), = kw.items()
        assert field in defaults and value != defaults[field], label
    assert {k for kw in list(kwargs.values())[2:] for k in kw} == {"ucb_coef", "ucb_ema_decay", "ucb_window"}
    assert defaults["ucb_coef"] == 1.0 and defaults["ucb_window"] == 100 and defaults["ucb_ema_decay"] == 0.9 and defaults["ucb_min_pulls"] == 10  # tab:ucb_params
    # tab:ucb_ablation's printed averages over the 6 observation rows: 90.0, 90.7, 89.3, 90.2
    assert set(PAPER_UCB_ABLATION) == set(UCB_ROWS)
    means = [paper_value(m, "observation average") for m in ("RobustVLA", "exp_coef=1.5", "ema=0.6", "win=200")]
    assert all(abs(m - printed) <= 0.051 for m, printed in zip(means, [90.0, 90.7, 89.3, 90.2], strict=True)), means  # win=200: 90.15, printed 90.2
    assert paper_value("pi0", "clean") is None and paper_value("RobustVLA", "clean") == 95.5


def _episodes(successes: dict[str, int], n: int = 10) -> pd.DataFrame:
    return pd.DataFrame([{"policy": p, "suite": "libero_spatial", "task": 0, "perturbation": row, "index": i, "outcome": "success" if i < k else "failure", "success": i < k}
                         for p, k in successes.items() for row in UCB_ROWS for i in range(n)])


def test_each_variant_is_paired_with_robustvla_on_the_observation_rows_and_clean():
    eps = _episodes({"pi0": 3, "RobustVLA": 6, "exp_coef=1.5": 6, "ema=0.6": 2, "win=200": 7})
    versus = ucb_versus_robust(eps)
    pooled = versus[versus.kind == "all"].set_index("b")
    assert list(pooled.index) == ["exp_coef=1.5", "ema=0.6", "win=200"] and (pooled.pairs == 10 * len(OBSERVATION_ROWS)).all()
    assert [round(100 * d) for d in pooled["diff"]] == [0, -40, 10]
    text = ucb_markdown(ucb_success_table(eps), versus, "smoke", {})
    assert "| **observation average** | 30 [" in text and "60 [" in text and " / 90.0 |" in text
    assert "| ema=0.6 | the 6 observation rows | 60 | -40.0 pts [" in text and "-0.6 pts |" in text  # the paper's means: 89.33 - 89.95
    assert "| ema=0.6 | clean | 10 | -40.0 pts [" in text
    assert "Here ema=0.6, win=200 differ from RobustVLA (the interval excludes 0)" in text and "exp_coef=1.5, " not in text.split("Here ")[1]
