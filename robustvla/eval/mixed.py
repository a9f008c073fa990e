"""Fig. 4c: mixed input + output perturbations (paper section 5.2).

Each episode draws one input-side perturbation and one output-side one (the paper's split, section
3.1: the 5 action perturbations and external force are output-side; observation, instruction,
irrelevant objects and lighting input-side) from a generator seeded by the episode's seed
(:func:`robustvla.perturbations.sample_mixed`), so episode ``i`` of a task meets the same pair
under every policy: the comparison is paired. The policies are Table 1's: its control ("pi0",
seed 0), RobustVLA (seed 0) and BYOVLA around the control, built by
:func:`robustvla.eval.table1.table1_policies` (trained when missing). The paper reports RobustVLA
+14.5 points over pi0 under mixed perturbations, with a paired t-test p < 0.001; it is tested here
the same way, with the exact McNemar test beside it.

:func:`mixed_statistics` computes every number from one row per episode (``mixed_episodes.csv``),
:func:`mixed_markdown` writes the report.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robustvla.eval.costs import COST_EPISODE_COLUMNS
from robustvla.eval.stats import mcnemar_exact, paired_difference, paired_proportion_difference, wilson_interval
from robustvla.eval.sweep import SweepConfig, labelled_episode_rows, profile_sweep_defaults
from robustvla.profiles import get_profile

MIXED_COLUMNS = ("pi0", "RobustVLA", "BYOVLA")  # Table 1's labels; the first is the control
PAPER_GAIN = 14.5  # RobustVLA - pi0 under mixed perturbations, points (paper, Fig. 4c)


def mixed_policies(profile, labels=MIXED_COLUMNS, progress: bool = True) -> dict[str, str]:
    """{label: policy spec} of Table 1's columns ``labels`` at their first training seed."""
    from robustvla.eval.table1 import first_seed_policies  # table1 imports the sweep machinery and the plots

    return first_seed_policies(profile, labels, progress=progress)


def mixed_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """The sweep: every policy on ``mixed`` for ``episodes`` (default the profile's
    ``mixed_episodes``) paired episodes per task of the profile."""
    prof = get_profile(profile)
    return SweepConfig.from_dict({
        **profile_sweep_defaults(prof), "policies": list(policies), "perturbations": ["mixed"],
        "episodes": episodes or prof.mixed_episodes, "workers": workers or prof.workers, "record_episodes": 0,
    })


MIXED_EPISODE_COLUMNS = ("policy", "spec", "checkpoint", "suite", "task", "index", "init_state", "seed", "perturbations", "outcome", "success", "length", "failure_reason", *COST_EPISODE_COLUMNS)  # the last: when and where each was computed (robustvla.eval.costs)


def mixed_episode_rows(root, cfg: SweepConfig, labels: dict[str, str]) -> pd.DataFrame:
    """One row per stored episode of the sweep (:data:`MIXED_EPISODE_COLUMNS`): ``policy`` is
    the label, ``perturbations`` the pair the episode drew, ``checkpoint`` the policy version."""
    return labelled_episode_rows(root, cfg, labels)[list(MIXED_EPISODE_COLUMNS)]


def mixed_statistics(eps: pd.DataFrame, control: str = MIXED_COLUMNS[0]) -> pd.DataFrame:
    """One row per policy (column ``policy``: its label): episodes, success rate with its Wilson
    95% interval, and against ``control`` on the episodes both finished (errors never count): the
    paired difference in points with Newcombe's interval, the paired t-test p (the paper's test)
    and the exact McNemar p."""
    eps = eps[eps.outcome != "error"]
    key = ["task", "index"]
    base = eps[eps.policy == control][key + ["success"]]
    rows = []
    for policy in dict.fromkeys(eps.policy):
        mine = eps[eps.policy == policy]
        k, n = int(mine.success.sum()), len(mine)
        lo, hi = wilson_interval(k, n)
        row = {"policy": policy, "episodes": n, "success": k / n if n else np.nan, "ci_low": lo, "ci_high": hi}
        if policy != control:
            pairs = base.merge(mine[key + ["success"]], on=key, suffixes=("_a", "_b"))
            a, b = pairs.success_a.to_numpy(bool), pairs.success_b.to_numpy(bool)
            diff = paired_proportion_difference(a, b)
            row.update(pairs=len(pairs), gain=diff["diff"], gain_low=diff["ci_low"], gain_high=diff["ci_high"],
                       t_test_p=paired_difference(b, a)["p_value"] if len(pairs) else np.nan, mcnemar_p=mcnemar_exact(a, b)["p_value"] if len(pairs) else np.nan)
        rows.append(row)
    return pd.DataFrame(rows)


def mixed_markdown(stats: pd.DataFrame, profile, command: str, machine: str, control: str = MIXED_COLUMNS[0]) -> str:
    """The report: the table, how it was made, and what it says against the paper."""
    prof = get_profile(profile)
    lines = [
        "# Mixed input + output perturbations (paper Fig. 4c)", "",
        f"Profile `{prof.name}`: {prof.suite} tasks {list(prof.tasks)}; each episode draws one input-side and one output-side perturbation (actions, external force) "
        "from a generator seeded by the episode, the same pair for every policy (paired).", "",
        f"Made by `{command}` on {machine}.", "",
        f"| policy | episodes | success [95% CI] | minus {control}, points [95% CI] | paired t-test p | McNemar p |",
        "|---|---|---|---|---|---|",
    ]
    for r in stats.itertuples():
        rate = f"{100 * r.success:.1f}% [{100 * r.ci_low:.0f}, {100 * r.ci_high:.0f}]"
        if r.policy == control:
            lines.append(f"| {r.policy} | {r.episodes} | {rate} | (control) | | |")
        else:
            lines.append(f"| {r.policy} | {r.episodes} | {rate} | {100 * r.gain:+.1f} [{100 * r.gain_low:+.0f}, {100 * r.gain_high:+.0f}] | {r.t_test_p:.3g} | {r.mcnemar_p:.3g} |")
    robust = stats[stats.policy == "RobustVLA"]
    lines += ["", "## Against the paper", ""]
    if robust.empty:
        lines.append("RobustVLA was not evaluated here, so the paper's comparison cannot be made.")
    else:
        r = robust.iloc[0]
        holds = r.gain_low > 0 and r.t_test_p < 0.05
        lines.append(f"The paper reports RobustVLA {PAPER_GAIN:+.1f} points over pi0 (paired t-test p < 0.001). Here it is "
                     f"{100 * r.gain:+.1f} points [{100 * r.gain_low:+.0f}, {100 * r.gain_high:+.0f}] over {int(r.pairs)} paired episodes, "
                     f"t-test p = {r.t_test_p:.3g}: " + ("a gain, as in the paper." if holds else "no gain that these episodes can tell from zero."))
        if r.pairs < 200:
            lines.append(f"Only {int(r.pairs)} pairs (the paper's protocol asks for at least 200): a thin result.")
    return "\n".join(lines) + "\n"


__all__ = ["MIXED_COLUMNS", "MIXED_EPISODE_COLUMNS", "PAPER_GAIN", "mixed_config", "mixed_episode_rows", "mixed_markdown", "mixed_policies", "mixed_statistics"]
