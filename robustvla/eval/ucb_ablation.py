"""The UCB ablation (appendix ``tab:ucb_ablation``): RobustVLA with one UCB parameter changed.

The paper's balancer (``tab:ucb_params``: exploration coefficient 1.0, window 100, EMA decay 0.9,
min samples 10) against three variants, ``exp_coef=1.5``, ``ema=0.6`` and ``win=200``, on clean and
the 6 observation rows; its finding is that they differ by at most 0.7 points on the average
(90.0 / 90.7 / 89.3 / 90.2%, :data:`PAPER_UCB_ABLATION`): "not highly sensitive".

Here every model is a fine-tune of the cpu baseline under Table 1's protocol
(:func:`robustvla.pipeline.finetuned_variants`): RobustVLA is Table 1's own run, each variant
changes one field of :class:`~robustvla.robust.robust_methods.RobustObjective`, and pi0 (Table 1's
control) is there for reference. Episode ``i`` of a row has the same init state and seed for every
model, so the clean and observation cells of pi0 and RobustVLA are Table 1's, and each variant is
compared with RobustVLA on paired episodes (Newcombe's interval, the exact McNemar test).

Example:
    >>> list(ucb_model_kwargs())
    ['pi0', 'RobustVLA', 'exp_coef=1.5', 'ema=0.6', 'win=200']
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robustvla import perturbations as P
from robustvla.eval.action_eps import eps_config, eps_episode_rows, eps_success_table
from robustvla.eval.sweep import SweepConfig
from robustvla.eval.stats import points_text
from robustvla.eval.table1_stats import paired_comparisons
from robustvla.profiles import get_profile

OBSERVATION_ROWS = tuple(P.names("observation"))
UCB_ROWS = ("clean", *OBSERVATION_ROWS)
POOLED = ("observation average", OBSERVATION_ROWS)
CONTROL, ROBUST = "pi0", "RobustVLA"
#: each variant's change to RobustVLA's balancer (RobustObjective fields; the paper's names in the labels)
UCB_VARIANTS = {"exp_coef=1.5": {"ucb_coef": 1.5}, "ema=0.6": {"ucb_ema_decay": 0.6}, "win=200": {"ucb_window": 200}}
#: the paper's tab:ucb_ablation, success (%): row -> (Ours, exp_coef=1.5, ema=0.6, win=200)
PAPER_UCB_ABLATION = {
    "clean": (95.5, 93.8, 95.5, 96.2),
    "observation/gaussian": (93.8, 93.9, 93.6, 93.7), "observation/dead_pixel": (93.8, 94.0, 93.4, 93.6),
    "observation/motion_blur": (95.5, 95.6, 95.2, 95.3), "observation/color_jitter": (69.5, 72.2, 68.0, 70.7),
    "observation/rotation": (94.4, 95.0, 93.8, 94.6), "observation/shift": (92.7, 93.5, 92.0, 93.0),
}
PAPER_LABELS = (ROBUST, *UCB_VARIANTS)  # the paper's columns, in PAPER_UCB_ABLATION's order ("Ours" is RobustVLA)


def paper_value(label: str, row: str) -> float | None:
    """The paper's success (%) of model ``label`` on ``row`` (``observation average``: the mean of
    the 6 observation rows, 90.0 for RobustVLA); None for a model or row it does not have."""
    if label not in PAPER_LABELS:
        return None
    i = PAPER_LABELS.index(label)
    if row == POOLED[0]:
        return float(np.mean([PAPER_UCB_ABLATION[r][i] for r in OBSERVATION_ROWS]))
    return PAPER_UCB_ABLATION[row][i] if row in PAPER_UCB_ABLATION else None


def ucb_model_kwargs() -> dict[str, dict | None]:
    """{label: RobustVLA's method kwargs}: pi0 (None, the control), RobustVLA ({}: Table 1's own
    run), then each variant of :data:`UCB_VARIANTS`."""
    return {CONTROL: None, ROBUST: {}, **UCB_VARIANTS}


def ucb_models(profile, progress: bool = True) -> dict[str, str]:
    """{label: policy spec} of :func:`ucb_model_kwargs`, each trained when missing."""
    from robustvla import pipeline

    return pipeline.finetuned_variants(profile, ucb_model_kwargs(), progress=progress)


def ucb_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """Clean and the 6 observation rows at their paper defaults (Table 1's cells), paired, at
    ``episodes`` (default the profile's ``ucb_ablation_episodes``) per (task, row)."""
    return eps_config(profile, policies, episodes=episodes or get_profile(profile).ucb_ablation_episodes, workers=workers, rows=UCB_ROWS)


ucb_episode_rows = eps_episode_rows  # one row per stored episode, the eps ablation's columns


def ucb_success_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per model and row (clean, the 6 observation rows, ``observation average``): episodes,
    success and its Wilson 95% interval."""
    return eps_success_table(episodes, UCB_ROWS, POOLED)


def ucb_versus_robust(episodes: pd.DataFrame) -> pd.DataFrame:
    """Each variant minus RobustVLA over the 6 observation rows pooled, and on clean, on the
    episodes both finished (:func:`robustvla.eval.table1_stats.paired_comparisons`)."""
    variants = [v for v in UCB_VARIANTS if v in set(episodes.policy)]
    if ROBUST not in set(episodes.policy) or not variants:
        return pd.DataFrame()
    sel = episodes[episodes.perturbation.isin(UCB_ROWS)]
    out = paired_comparisons(sel, [(ROBUST, v) for v in variants], kinds=("row", "all"))
    return out[(out.kind == "all") | (out.row == "clean")].reset_index(drop=True)


def ucb_markdown(success: pd.DataFrame, versus: pd.DataFrame, profile, made: dict) -> str:
    """The report: the ablation table beside the paper's, and each variant against RobustVLA."""
    prof = get_profile(profile)
    policies = list(dict.fromkeys(success.policy))
    lines = [
        "# UCB ablation (paper tab:ucb_ablation)", "",
        f"Profile `{prof.name}`: {prof.suite} tasks {list(prof.tasks)}. Every model is a fine-tune of the same baseline under Table 1's protocol; "
        "RobustVLA is Table 1's own (UCB coefficient 1.0, window 100, EMA decay 0.9, min samples 10: `tab:ucb_params`) and each variant changes one of them "
        f"({', '.join(f'{k}: ' + ', '.join(f'`{f} = {v}`' for f, v in kw.items()) for k, kw in UCB_VARIANTS.items())}); pi0 is Table 1's control, for reference. "
        "Episode i of a row has the same init state and seed for every model (paired); errors are left out.", "",
        f"Made by `{made.get('command', '?')}` on {made.get('machine', '?')}.", "",
        "## Success (%), clean and the 6 observation rows (the paper's value after the slash)", "",
        "| row | " + " | ".join(policies) + " |", "|---|" + "---|" * len(policies),
    ]
    for row in [*UCB_ROWS, POOLED[0]]:
        cells = []
        for p in policies:
            r = success[(success.policy == p) & (success.row == row)]
            ours = "" if r.empty or not r.episodes.iloc[0] else f"{100 * r.success.iloc[0]:.0f} [{100 * r.ci_low.iloc[0]:.0f}, {100 * r.ci_high.iloc[0]:.0f}]"
            paper = paper_value(p, row)
            cells.append(ours + ("" if paper is None else f" / {paper:.1f}"))
        lines.append(f"| {f'**{row}**' if row == POOLED[0] else row} | " + " | ".join(cells) + " |")
    lines += ["", f"## Each variant against {ROBUST} (paired)", ""]
    if versus.empty:
        lines.append(f"Not computed: {ROBUST} or every variant is missing.")
    else:
        lines += ["| variant | rows | pairs | variant - RobustVLA [95% interval] | McNemar p | the paper |", "|---|---|---|---|---|---|"]
        for r in versus.itertuples():
            rows = "clean" if r.kind == "row" else f"the {len(OBSERVATION_ROWS)} observation rows"
            row = "clean" if r.kind == "row" else POOLED[0]
            paper = paper_value(r.b, row) - paper_value(ROBUST, row)
            lines.append(f"| {r.b} | {rows} | {int(r.pairs)} | {points_text(r.diff, r.low, r.high)} | {r.p:.2g} | {paper:+.1f} pts |")
        pooled = versus[versus.kind == "all"]
        width = float(100 * (pooled.high - pooled.low).max() / 2) if len(pooled) else float("nan")
        resolved = pooled[(pooled.low > 0) | (pooled.high < 0)]
        lines += ["", "The paper: the variants' printed observation averages (90.7, 89.3, 90.2%) are within 0.7 points of its RobustVLA's (90.0%): \"not highly sensitive\". Here "
                  + (f"{', '.join(resolved.b)} differ{'s' if len(resolved) == 1 else ''} from RobustVLA (the interval excludes 0)" if len(resolved) else "no variant differs from RobustVLA (every interval holds 0)")
                  + f"; the pooled intervals are about +-{width:.0f} points wide, so differences of the paper's size cannot be seen at this count: the intervals bound how large one can be."]
    return "\n".join(lines) + "\n"


__all__ = ["CONTROL", "OBSERVATION_ROWS", "PAPER_UCB_ABLATION", "POOLED", "ROBUST", "UCB_ROWS", "UCB_VARIANTS", "paper_value", "ucb_config", "ucb_episode_rows",
           "ucb_markdown", "ucb_model_kwargs", "ucb_models", "ucb_success_table", "ucb_versus_robust"]
