"""LIBERO-long (the paper's appendix ``app:long``, ``fig:long``): pi0 against RobustVLA on
long-horizon tasks, under Table 1's 18 rows, read by modality.

The policies: a multi-task pi0 trained from scratch on the scripted expert's demos of the
profile's ``long_tasks`` of ``long_suite`` (libero_10, LIBERO-long; :func:`robustvla.pipeline.long_policy`,
the LIBERO baseline's budget and settings), fine-tuned under Table 1's protocol with the clean
objective (the control, "pi0") and with RobustVLA, at the profile's first training seed. Both meet
clean and the 17 perturbations at their paper defaults (the profile's ``long_perturbations``),
``long_episodes`` paired episodes per (task, row): episode ``i`` of a (task, row) has the same
init state and seed for both.

The paper reports RobustVLA's gain on LIBERO-long per modality (:data:`PAPER_LONG_GAIN`: action +8.0,
observation +39.93, environment +12.0, instruction +4.33 points) and +19.61 on average, over
libero_10's ten tasks. The scripted expert plans six of them (the other four need a drawer, a
stove knob or a microwave door: :func:`robustvla.experts.pick_place.supported_tasks`), so the
cpu profile runs four; the paper's numbers stand beside ours, not for the same tasks.

Example:
    >>> round(sum(PAPER_LONG_GAIN.values()) / len(PAPER_LONG_GAIN), 2)  # the plain mean of the four modalities
    16.07
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robustvla.eval.fr5_eval import floor_note
from robustvla.eval.stats import points_text
from robustvla.eval.sweep import SweepConfig, labelled_episode_rows, profile_sweep_defaults
from robustvla.eval.table1 import paired_table_from_episodes, table1_markdown, table1_verdict, training_markdown
from robustvla.eval.table1_stats import paired_comparisons
from robustvla.perturbations import MODALITIES
from robustvla.profiles import get_profile

LONG_COLUMNS = ("pi0", "RobustVLA")  # the first is the control
#: the paper's appendix app:long: RobustVLA minus pi0 on LIBERO-long, points, per modality
PAPER_LONG_GAIN = {"action": 8.0, "observation": 39.93, "environment": 12.0, "instruction": 4.33}
PAPER_LONG_AVERAGE = 19.61  # the paper's "average improvement across all four modalities"


def long_policies(profile, progress: bool = True) -> dict[str, str]:
    """{label: spec} of :data:`LONG_COLUMNS` (trained when missing)."""
    from robustvla import pipeline

    prof = get_profile(profile)
    seed = prof.table1_seeds[0]
    return {label: pipeline.long_policy(prof, method, progress=progress, seed=seed) for label, method in zip(LONG_COLUMNS, ("baseline", "robustvla"))}


def long_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """The profile's ``long_perturbations`` (cpu: clean + the 17 at their paper defaults) on its
    LIBERO-long tasks, ``episodes`` (default ``long_episodes``) per (task, row); episodes run to
    the suite's own step limit."""
    prof = get_profile(profile)
    return SweepConfig.from_dict({**profile_sweep_defaults(prof), "suite": prof.long_suite, "tasks": list(prof.long_tasks), "policies": list(policies),
                                  "perturbations": list(prof.long_perturbations), "episodes": episodes or prof.long_episodes, "workers": workers or prof.workers,
                                  "record_episodes": 0})


def long_rows(root, cfg: SweepConfig, labels: dict[str, str]) -> pd.DataFrame:
    """One row per stored episode (:func:`robustvla.eval.sweep.labelled_episode_rows`)."""
    return labelled_episode_rows(root, cfg, labels)


def long_gains(eps: pd.DataFrame, control: str = LONG_COLUMNS[0], robust: str = LONG_COLUMNS[1]) -> pd.DataFrame:
    """Per modality average and over all perturbations: ``robust`` minus ``control`` on the paired
    episodes (Newcombe's 95% interval, exact McNemar), beside the paper's gain (``paper``, points)."""
    out = paired_comparisons(eps, [(control, robust)], kinds=("average", "all"))
    modality = out.row.str.removeprefix("average ").where(out.kind == "average", "all")
    return out.assign(modality=modality, paper=[PAPER_LONG_GAIN.get(m, PAPER_LONG_AVERAGE) for m in modality])


def _clean(eps: pd.DataFrame, policy: str) -> tuple[int, int]:
    done = eps[(eps.policy == policy) & (eps.perturbation == "clean") & (eps.outcome != "error")]
    return int(done.success.sum()), len(done)


def long_markdown(eps: pd.DataFrame, made: dict, control: str = LONG_COLUMNS[0], robust: str = LONG_COLUMNS[1]) -> str:
    """The report: against the paper (the gain per modality), the paired table of its rows (cpu:
    Table 1's 18), its reading, the two fine-tunes, and a floor warning when the control's clean
    rate is low."""
    from robustvla import envs

    prof = get_profile(made.get("profile", "cpu"))
    tasks = made.get("tasks", list(prof.long_tasks))
    suite = made.get("suite", prof.long_suite)
    lines = [f"# LIBERO-long: {control} against {robust} on long-horizon tasks (the paper's appendix fig:long)", "",
             f"Profile `{prof.name}`, suite `{suite}`, tasks " + "; ".join(f"{t}: {envs.task_instruction(suite, int(t))}" for t in tasks) + ". "
             f"A multi-task pi0 trained from scratch on {made.get('demos_per_task', '?')} scripted demos per task, fine-tuned under Table 1's protocol "
             f"(the clean objective: {control}; and {robust}). {made.get('episodes_per_task', '?')} paired episodes per (task, row); errors are left out of every rate. "
             f"Made by `{made.get('command', '?')}` on {made.get('machine', '?')}.", ""]
    k, n = _clean(eps, control)
    lines += ["## Against the paper", "", f"{control} succeeds in {k}/{n} clean episodes" + (f" ({100 * k / n:.0f}%)." if n else "."), ""]
    gains = long_gains(eps, control, robust)
    lines += [f"| modality | pairs | {robust} - {control} here (paired, 95% interval) | McNemar p | the paper (libero_10, 10 tasks) |", "|---|---|---|---|---|"]
    for r in gains.itertuples():
        here = "not evaluated yet" if not r.pairs else points_text(r.diff, r.low, r.high)
        p = "-" if not r.pairs else f"{r.p:.2g}"
        lines.append(f"| {r.modality} | {int(r.pairs)} | {here} | {p} | {r.paper:+.2f} pts |")
    lines += ["", f"The paper's average gain, {PAPER_LONG_AVERAGE:+.2f} pts, is as printed; the plain mean of its four modality gains is "
              f"{np.mean(list(PAPER_LONG_GAIN.values())):+.2f}. A difference whose interval holds 0 is not resolved at this count."]
    lines += floor_note(control, k / n if n else np.nan, " on LIBERO-long")
    table = paired_table_from_episodes(eps, control, robust)
    lines += ["", "## The table (success, Wilson 95% interval)", "", table1_markdown(table, control, robust), "",
              "## Reading", "", table1_verdict(table, control, robust)]
    if made.get("training"):
        lines += ["", "## The two fine-tunes", "", training_markdown(pd.DataFrame(made["training"]))]
    return "\n".join(lines) + "\n"


def long_rates(eps: pd.DataFrame) -> pd.DataFrame:
    """Per group (clean, then each modality's pooled rows) and policy: successes, finished
    episodes and the Wilson 95% interval, for the figure."""
    from robustvla.eval.table1_stats import column_rates

    policies = list(dict.fromkeys(eps.policy))
    rates = column_rates(eps, policies)
    keep = rates[(rates.row == "clean") | (rates.kind == "average")]
    group = keep.row.str.removeprefix("average ")
    order = {g: i for i, g in enumerate(["clean", *MODALITIES])}
    return keep.assign(group=group).sort_values(["group"], key=lambda s: s.map(order), kind="stable").reset_index(drop=True)


__all__ = ["LONG_COLUMNS", "PAPER_LONG_AVERAGE", "PAPER_LONG_GAIN", "long_config", "long_gains", "long_markdown", "long_policies", "long_rates", "long_rows"]
