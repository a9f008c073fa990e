"""The FR5 twin's results (paper section 5.3, Fig. 5): pi0, RobustVLA and BYOVLA on the four tasks
under the real-world noise analogues, by modality.

The policies: a multi-task pi0 trained from scratch on the twin's demos
(:func:`robustvla.pipeline.fr5_baseline_policy`), fine-tuned under Table 1's protocol with the
clean objective (the control, "pi0") and with RobustVLA; BYOVLA wraps the control at run time.

Each noise modality has ``fr5_trials`` paired trials per task, split evenly over its rows
(:data:`FR5_MODALITY_ROWS`): the action and environment analogues of
:mod:`robustvla.perturbations.real_world`, the speech-recognition instruction errors, and two of
the simulation's image corruptions (Gaussian noise and colour jitter: camera noise and a lighting
change, the ones a real camera meets). No external force, as in the paper. Clean trials are the
reference. Trial ``i`` of a row has the same seed for every policy (paired).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robustvla.eval.stats import COMPARABLE_CLEAN, mcnemar_exact, paired_proportion_difference, wilson_interval
from robustvla.eval.sweep import SweepConfig, labelled_episode_rows, profile_sweep_defaults
from robustvla.profiles import get_profile

FR5_MODALITY_ROWS = {
    "action": ("action/motor_calibration", "action/serial_interference"),
    "observation": ("observation/gaussian", "observation/color_jitter"),
    "environment": ("environment/neon_light", "environment/clutter"),
    "instruction": ("instruction/speech_recognition",),
}
FR5_COLUMNS = ("pi0", "RobustVLA", "BYOVLA")  # the first is the control


def fr5_policies(profile, progress: bool = True) -> dict[str, str]:
    """{label: spec} of :data:`FR5_COLUMNS` (trained when missing)."""
    from robustvla import pipeline
    from robustvla.eval.harness import BYOVLA_PREFIX

    prof = get_profile(profile)
    seed = prof.table1_seeds[0]
    control = pipeline.fr5_finetuned_policy(prof, "baseline", progress=progress, seed=seed)
    robust = pipeline.fr5_finetuned_policy(prof, "robustvla", progress=progress, seed=seed)
    return dict(zip(FR5_COLUMNS, (control, robust, BYOVLA_PREFIX + control)))


def fr5_row_trials(trials: int) -> dict[str, int]:
    """Trials per task of each row: clean ``trials``, each modality's ``trials`` split evenly
    over its rows (at least one each).

    >>> fr5_row_trials(10)["action/motor_calibration"], fr5_row_trials(10)["instruction/speech_recognition"], fr5_row_trials(10)["clean"]
    (5, 10, 10)
    """
    out = {"clean": trials}
    for rows in FR5_MODALITY_ROWS.values():
        out.update({r: max(1, trials // len(rows)) for r in rows})
    return out


def fr5_configs(profile, policies: list[str], trials: int | None = None, workers: int | None = None, tasks: list[int] | None = None) -> list[SweepConfig]:
    """The sweeps of the FR5 evaluation, one per distinct trial count (a sweep has one count), on
    ``tasks`` (default the profile's ``fr5_tasks``)."""
    prof = get_profile(profile)
    by_count: dict[int, list[str]] = {}
    for row, n in fr5_row_trials(trials or prof.fr5_trials).items():
        by_count.setdefault(n, []).append(row)
    base = {**profile_sweep_defaults(prof), "suite": "fr5", "tasks": list(tasks if tasks is not None else prof.fr5_tasks), "policies": list(policies), "workers": workers or prof.workers, "record_episodes": 0}
    return [SweepConfig.from_dict({**base, "perturbations": rows, "episodes": n}) for n, rows in by_count.items()]


def fr5_rows(root, configs: list[SweepConfig], labels: dict[str, str]) -> pd.DataFrame:
    """One row per stored episode of every sweep, with its ``modality`` (``clean`` for clean)."""
    eps = pd.concat([labelled_episode_rows(root, cfg, labels) for cfg in configs], ignore_index=True)
    return eps.assign(modality=eps.perturbation.where(eps.perturbation == "clean", eps.perturbation.str.split("/").str[0]))


def fr5_statistics(eps: pd.DataFrame, control: str = FR5_COLUMNS[0]) -> pd.DataFrame:
    """Per (task or ``all``, modality) and policy: successes, finished trials, the rate with its
    Wilson 95% interval, and against ``control`` on the trials both finished the paired difference
    (Newcombe) and the exact McNemar p. Errors count for no one."""
    eps = eps[eps.outcome != "error"]
    key = ["task", "perturbation", "index"]
    rows = []
    for task in [*sorted(set(eps.task)), "all"]:
        part = eps if task == "all" else eps[eps.task == task]
        for modality in ["clean", *FR5_MODALITY_ROWS]:
            grp = part[part.modality == modality]
            base = grp[grp.policy == control][key + ["success"]]
            for policy in dict.fromkeys(eps.policy):
                mine = grp[grp.policy == policy]
                rows.append({"task": task, "modality": modality, "policy": policy, **rate_against(mine, base, key, policy == control)})
    return pd.DataFrame(rows)


def rate_against(mine: pd.DataFrame, base: pd.DataFrame, key: list[str], is_control: bool) -> dict:
    """Successes, trials and the rate with its Wilson 95% interval of the trials ``mine``; unless
    ``is_control``, also the paired difference from the control's trials ``base`` on ``key``
    (Newcombe) and the exact McNemar p."""
    k, n = int(mine.success.sum()), len(mine)
    lo, hi = wilson_interval(k, n)
    row = {"successes": k, "trials": n, "rate": k / n if n else np.nan, "ci_low": lo, "ci_high": hi}
    if not is_control and n:
        pairs = base.merge(mine[key + ["success"]], on=key, suffixes=("_a", "_b"))
        a, b = pairs.success_a.to_numpy(bool), pairs.success_b.to_numpy(bool)
        d = paired_proportion_difference(a, b)
        row.update(pairs=len(pairs), diff=d["diff"], diff_low=d["ci_low"], diff_high=d["ci_high"], mcnemar_p=mcnemar_exact(a, b)["p_value"])
    return row


def fr5_markdown(stats: pd.DataFrame, made: dict, control: str = FR5_COLUMNS[0]) -> str:
    """The per-task table (successes / trials) and the pooled comparison against ``control``."""
    from robustvla import envs

    policies = list(dict.fromkeys(stats.policy))
    lines = ["# The FR5 twin: pi0, RobustVLA and BYOVLA under real-world noise analogues (paper section 5.3, Fig. 5)", "",
             f"Profile `{made.get('profile', '?')}`. A multi-task pi0 trained from scratch on {made.get('demos_per_task', '?')} demos per task, fine-tuned under Table 1's "
             "protocol (clean: the control, pi0; and RobustVLA); BYOVLA wraps the control. Rows per modality: "
             + "; ".join(f"{m}: {', '.join(r)}" for m, r in FR5_MODALITY_ROWS.items()) + ". Paired trials; errors left out. "
             f"Made by `{made.get('command', '?')}` on {made.get('machine', '?')}.", "",
             "## Per task (successes / trials)", "", "| task | modality | " + " | ".join(policies) + " |", "|---|---|" + "---|" * len(policies)]
    for task in [t for t in dict.fromkeys(stats.task) if t != "all"]:
        for modality in dict.fromkeys(stats.modality):
            cells = [stats[(stats.task == task) & (stats.modality == modality) & (stats.policy == p)] for p in policies]
            lines.append(f"| {task}: {envs.task_instruction('fr5', int(task))} | {modality} | " + " | ".join(f"{int(c.successes.iloc[0])}/{int(c.trials.iloc[0])}" for c in cells) + " |")
    pooled_all = stats[stats.task == "all"]
    clean = pooled_all[pooled_all.modality == "clean"].set_index("policy").rate.to_dict()
    lines += ["", f"## All tasks pooled, against {control}", "",
              f"| modality | policy | success [95% CI] | change from its own clean, points | minus {control}, points [95% CI] | McNemar p |", "|---|---|---|---|---|---|"]
    for r in pooled_all.itertuples():
        vs = "(control)" if r.policy == control else (f"{100 * r.diff:+.1f} [{100 * r.diff_low:+.0f}, {100 * r.diff_high:+.0f}]" if r.trials else "-")
        p = "" if r.policy == control or not r.trials else f"{r.mcnemar_p:.3g}"
        change = "" if r.modality == "clean" or not r.trials else f"{100 * (r.rate - clean.get(r.policy, np.nan)):+.0f}"
        lines.append(f"| {r.modality} | {r.policy} | {100 * r.rate:.0f}% [{100 * r.ci_low:.0f}, {100 * r.ci_high:.0f}] | {change} | {vs} | {p} |")
    pooled = pooled_all[(pooled_all.policy != control) & (pooled_all.trials > 0)]
    if len(pooled):
        half = 100 * float(((pooled.diff_high - pooled.diff_low) / 2).max())
        lo, hi = int(pooled.pairs.min()), int(pooled.pairs.max())
        lines += ["", f"The pooled rows stand on {f'{lo} pairs each' if lo == hi else f'{lo} to {hi} pairs'}; the widest interval of a difference is "
                  f"+-{half:.0f} points, so smaller differences cannot be told apart here."]
    return "\n".join(lines + floor_note(control, clean.get(control, np.nan))) + "\n"


def floor_note(control: str, clean_rate: float, where: str = "") -> list[str]:
    """The report's warning when ``control``'s clean success is below :data:`COMPARABLE_CLEAN`: a
    floor, where a perturbation has little success to take away; [] otherwise."""
    if not np.isfinite(clean_rate) or clean_rate >= COMPARABLE_CLEAN:
        return []
    return ["", f"**A floor{where}**: {control} succeeds in {100 * clean_rate:.0f}% of its clean trials, below {100 * COMPARABLE_CLEAN:.0f}%. A perturbation has "
            "little success to take away from it, so the rows above say little about robustness: read each policy's change from its own clean rate, "
            "and the differences between policies as differences in clean skill as much as in robustness."]


__all__ = ["FR5_COLUMNS", "FR5_MODALITY_ROWS", "floor_note", "fr5_configs", "fr5_markdown", "fr5_policies", "fr5_row_trials", "fr5_rows", "fr5_statistics"]
