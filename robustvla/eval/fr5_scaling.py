"""Fig. 6 (paper section 5.3, "Results with more demonstrations"): pi0 and RobustVLA on the FR5
twin's task 1 with 25, 50 and 100 demonstrations.

For each demo count N (``Profile.fr5_scaling_demos``) a pi0 is trained from scratch on N demos of
the scaling task alone (``Profile.fr5_scaling_task``, the paper's task 1: the blue bowl), with the
LIBERO baseline's budget, then fine-tuned under Table 1's protocol with the clean objective (the
control, pi0) and with RobustVLA (:func:`robustvla.pipeline.fr5_scaling_policy`). One model per N
and task is our reading of the paper's "for each task, we fine-tune pi0 with 25 demonstration
trajectories"; so the 25-demo point is not 13_fr5's multi-task model. Each policy then meets the
FR5 rows of :mod:`robustvla.eval.fr5_eval` on that task (``fr5_trials`` per modality), paired
across policies and demo counts. The paper's numbers are success under the perturbations pooled
over the modalities: pi0 37.5 / 60.0 / 65.0%, RobustVLA 92.5 / 92.5 / 95.0%.
"""

from __future__ import annotations

import pandas as pd

from robustvla.eval.fr5_eval import floor_note, fr5_configs, fr5_rows, rate_against
from robustvla.profiles import get_profile

SCALING_COLUMNS = ("pi0", "RobustVLA")  # the first is the control
SCALING_METHODS = {"pi0": "baseline", "RobustVLA": "robustvla"}
PAPER_PERTURBED = {"pi0": {25: 0.375, 50: 0.60, 100: 0.65}, "RobustVLA": {25: 0.925, 50: 0.925, 100: 0.95}}


def scaling_label(policy: str, demos: int) -> str:
    return f"{policy}, {demos} demos"


def scaling_policies(profile, progress: bool = True) -> dict[str, str]:
    """{``<policy>, <N> demos``: spec} for every demo count and column (trained when missing)."""
    from robustvla import pipeline

    prof = get_profile(profile)
    seed = prof.table1_seeds[0]
    return {scaling_label(col, n): pipeline.fr5_scaling_policy(prof, n, SCALING_METHODS[col], progress=progress, seed=seed)
            for n in prof.fr5_scaling_demos for col in SCALING_COLUMNS}


def scaling_configs(profile, policies: list[str], trials: int | None = None, workers: int | None = None):
    """The FR5 sweeps of every policy on the scaling task alone (:func:`fr5_configs`)."""
    prof = get_profile(profile)
    return fr5_configs(prof, policies, trials=trials, workers=workers, tasks=[prof.fr5_scaling_task])


def scaling_rows(root, configs, labels: dict[str, str]) -> pd.DataFrame:
    """One row per trial (:func:`fr5_rows`) with ``column`` (pi0 / RobustVLA) and ``demos`` read
    from its label (:func:`scaling_label`)."""
    eps = fr5_rows(root, configs, labels)
    parts = eps.policy.str.rsplit(", ", n=1)
    return eps.assign(column=parts.str[0], demos=parts.str[1].str.removesuffix(" demos").astype(int))


def scaling_statistics(eps: pd.DataFrame, control: str = SCALING_COLUMNS[0]) -> pd.DataFrame:
    """Per (demos, column, ``clean`` or ``perturbed``: every perturbed row pooled): successes, trials,
    the rate with its Wilson 95% interval; for the other columns, the paired difference from
    ``control`` at the same N (Newcombe) and the exact McNemar p. Errors count for no one."""
    eps = eps[eps.outcome != "error"].assign(kind=lambda d: d.perturbation.where(d.perturbation == "clean", "perturbed"))
    key = ["task", "perturbation", "index"]
    rows = []
    for n in sorted(set(eps.demos)):
        for kind in ("clean", "perturbed"):
            grp = eps[(eps.demos == n) & (eps.kind == kind)]
            base = grp[grp.column == control][key + ["success"]]
            for col in dict.fromkeys(eps.column):
                rows.append({"demos": n, "kind": kind, "column": col, **rate_against(grp[grp.column == col], base, key, col == control)})
    return pd.DataFrame(rows)


def scaling_markdown(stats: pd.DataFrame, made: dict, control: str = SCALING_COLUMNS[0]) -> str:
    """``fr5_scaling.md``: success under the perturbations and on clean per demo count and column,
    the paper's perturbed rates beside them, and each column against the control at each N."""
    from robustvla import envs

    task = made.get("task", "?")
    lines = ["# The FR5 twin with more demonstrations (paper Fig. 6)", "",
             f"Profile `{made.get('profile', '?')}`; task {task}: {envs.task_instruction('fr5', int(task)) if task != '?' else '?'}. For each demo count, a pi0 "
             "trained from scratch on that many demos of this task alone, fine-tuned under Table 1's protocol (clean: the control, pi0; and RobustVLA). "
             f"Perturbed: every FR5 noise row pooled ({made.get('trials_per_modality', '?')} trials per modality); paired trials; errors left out. "
             f"Made by `{made.get('command', '?')}` on {made.get('machine', '?')}.", "",
             "![Fig. 6](fig6_fr5_scaling.png)", "",
             f"| demos | policy | perturbed [95% CI] | the paper (perturbed) | clean [95% CI] | perturbed, minus {control} [95% CI] | McNemar p |", "|---|---|---|---|---|---|---|"]
    for (n, col), grp in stats.groupby(["demos", "column"], sort=False):
        pert, clean = grp[grp.kind == "perturbed"].iloc[0], grp[grp.kind == "clean"].iloc[0]
        paper = PAPER_PERTURBED.get(col, {}).get(int(n))
        vs = "(control)" if col == control or not pert.trials else f"{100 * pert['diff']:+.1f} [{100 * pert.diff_low:+.0f}, {100 * pert.diff_high:+.0f}]"
        p = "" if col == control or not pert.trials else f"{pert.mcnemar_p:.3g}"
        lines.append(f"| {n} | {col} | {100 * pert.rate:.0f}% [{100 * pert.ci_low:.0f}, {100 * pert.ci_high:.0f}] ({int(pert.trials)}) | "
                     f"{f'{100 * paper:.1f}%' if paper is not None else '-'} | {100 * clean.rate:.0f}% [{100 * clean.ci_low:.0f}, {100 * clean.ci_high:.0f}] ({int(clean.trials)}) | {vs} | {p} |")
    for n, grp in stats[(stats.column == control) & (stats.kind == "clean")].groupby("demos"):
        lines += floor_note(control, float(grp.rate.iloc[0]), f" at {n} demos")
    return "\n".join(lines) + "\n"


__all__ = ["PAPER_PERTURBED", "SCALING_COLUMNS", "scaling_configs", "scaling_label", "scaling_markdown", "scaling_policies", "scaling_rows", "scaling_statistics"]
