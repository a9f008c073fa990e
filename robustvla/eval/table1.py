"""The paper's Table 1 as a paired comparison: two policies under clean + the 17 perturbations.

``table1_config(profile, policies)`` is the sweep (every policy on the same paired episodes:
episode ``i`` of a (task, perturbation) cell has the same init state and perturbation draws for
both). ``paired_table(root, cells, a, b)`` gives one row per perturbation with each policy's
success rate over tasks and its Wilson 95% interval, the difference ``b - a`` and the exact
McNemar test on the paired episodes, then per-modality rows and the row over all 17 (clean is
left out of the averages, as in the paper). ``table1_markdown`` writes it as a report.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from robustvla.eval.stats import mcnemar_exact, wilson_interval
from robustvla.eval.sweep import SweepConfig, episode_table
from robustvla.perturbations import MODALITIES


def table1_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """Clean + the 17 perturbations at their paper defaults, on the profile's tasks."""
    from robustvla.profiles import get_profile

    prof = get_profile(profile)
    return SweepConfig.from_dict(
        {
            "policies": list(policies), "suite": prof.suite, "tasks": list(prof.tasks), "perturbations": ["all"],
            "episodes": episodes or prof.table1_episodes,
            "env": {"resolution": prof.resolution, "lite": prof.lite_render, "fast_visuals": prof.fast_visuals, "n_action_steps": prof.n_action_steps, "max_steps": prof.eval_max_steps},
            "workers": workers or prof.workers, "record_episodes": 0, "profile": prof.name,
        }
    )


def _pair(eps: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """Episodes both policies finished (success or failure, never an error), side by side
    (keyed by task and episode index)."""
    key = ["task", "perturbation", "index"]
    eps = eps[eps.outcome != "error"]
    left = eps[eps.policy == a][key + ["success"]].rename(columns={"success": "a"})
    right = eps[eps.policy == b][key + ["success"]].rename(columns={"success": "b"})
    return left.merge(right, on=key, how="inner")


def _row(label: str, modality: str, pairs: pd.DataFrame, errors: pd.DataFrame, a: str, b: str) -> dict:
    """One table row; ``errors``: the errored episodes of its perturbations (not in the rates)."""
    n = len(pairs)
    a_err, b_err = int((errors.policy == a).sum()), int((errors.policy == b).sum())
    ka, kb = int(pairs.a.sum()), int(pairs.b.sum())
    test = mcnemar_exact(pairs.a.to_numpy(bool), pairs.b.to_numpy(bool)) if n else {"a_only": 0, "b_only": 0, "p_value": float("nan")}
    (alo, ahi), (blo, bhi) = wilson_interval(ka, n), wilson_interval(kb, n)
    return {
        "perturbation": label, "modality": modality, "episodes": n,
        "a_rate": ka / n if n else float("nan"), "a_low": alo, "a_high": ahi,
        "b_rate": kb / n if n else float("nan"), "b_low": blo, "b_high": bhi,
        "difference": (kb - ka) / n if n else float("nan"),
        "a_only": test["a_only"], "b_only": test["b_only"], "mcnemar_p": test["p_value"],
        "a_errors": a_err, "b_errors": b_err, "complete": a_err + b_err == 0,
    }


def paired_table(root: Path, cells, a: str, b: str) -> pd.DataFrame:
    """Rows: clean, each perturbation, ``average <modality>``, ``all 17 perturbations``.

    Rates pool the paired episodes over tasks (equal episodes per task, so this is the task
    average); an average row pools every episode of its perturbations, and its McNemar test is
    over all of them. Errored episodes are left out of every rate and counted in ``a_errors`` /
    ``b_errors``; a row with one is not ``complete``."""
    from robustvla import perturbations as P

    eps = episode_table(root, cells)
    if eps.empty:
        raise ValueError("no finished episodes in these cells")
    pairs = _pair(eps, a, b)
    if pairs.empty:
        raise ValueError(f"no episode was finished by both {a} and {b}")
    errors = eps[(eps.outcome == "error") & eps.policy.isin([a, b])]
    order = ["clean"] + [n for n in P.names() if n in set(pairs.perturbation)]
    rows = [_row(p, "clean" if p == "clean" else p.split("/")[0], pairs[pairs.perturbation == p], errors[errors.perturbation == p], a, b) for p in order]
    perturbed = pairs[pairs.perturbation != "clean"]
    modality = perturbed.perturbation.str.split("/").str[0]
    err_perturbed = errors[errors.perturbation.isin(set(perturbed.perturbation))]
    err_modality = err_perturbed.perturbation.str.split("/").str[0]
    for m in MODALITIES:
        if (modality == m).any():
            rows.append(_row(f"average {m}", m, perturbed[modality == m], err_perturbed[err_modality == m], a, b))
    if len(perturbed):
        rows.append(_row(f"all {perturbed.perturbation.nunique()} perturbations", "all", perturbed, err_perturbed, a, b))
    return pd.DataFrame(rows)


def _fmt_rate(rate: float, lo: float, hi: float) -> str:
    return "-" if np.isnan(rate) else f"{100 * rate:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def table1_markdown(table: pd.DataFrame, a_label: str, b_label: str) -> str:
    """The table as markdown: rates with Wilson 95% intervals, difference, McNemar, and the
    errored episodes left out of the rates (a row with any is marked incomplete)."""
    head = f"| perturbation | episodes | {a_label} | {b_label} | {b_label} - {a_label} | discordant ({a_label} only / {b_label} only) | McNemar p | errors ({a_label} / {b_label}) |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in table.itertuples():
        bold = r.perturbation.startswith(("average", "all "))
        name = f"**{r.perturbation}**" if bold else r.perturbation
        a_err, b_err = getattr(r, "a_errors", 0), getattr(r, "b_errors", 0)
        if a_err or b_err:
            name += " (incomplete)"
        lines.append(
            f"| {name} | {r.episodes} | {_fmt_rate(r.a_rate, r.a_low, r.a_high)} | {_fmt_rate(r.b_rate, r.b_low, r.b_high)} | "
            f"{100 * r.difference:+.0f} pts | {r.a_only} / {r.b_only} | {r.mcnemar_p:.3g} | {a_err} / {b_err} |"
        )
    return "\n".join(lines)




def training_summary(policies: dict[str, str]) -> pd.DataFrame:
    """What each compared policy is, read from its MLflow training run: start point, objective,
    steps, learning rate, wall time, speed, final component losses and (robust methods) the UCB
    balancer's pulls per arm. ``policies`` maps a label to ``mlflow:<run id>``."""
    import mlflow

    from robustvla.policies.loading import strip_mlflow_scheme

    rows = []
    for label, spec in policies.items():
        run = mlflow.get_run(strip_mlflow_scheme(spec))
        p, m = run.data.params, run.data.metrics
        pulls = {k.removeprefix("train/pulls_"): int(v) for k, v in m.items() if k.startswith("train/pulls_")}
        total = sum(pulls.values())
        losses = {k: m[f"train/{k}"] for k in ("clean", "out", "in") if f"train/{k}" in m} or {"clean": m.get("train/flow_matching", float("nan"))}
        rows.append({
            "policy": label, "run": run.info.run_id, "start": p.get("init.source", "scratch"), "method": p.get("train.method"),
            "steps": int(p["train.steps"]), "lr": float(p["train.lr"]), "warmup": int(p.get("train.warmup_steps", 0)), "min_lr": float(p.get("train.min_lr", "nan")),
            "minutes": (run.info.end_time - run.info.start_time) / 60000 if run.info.end_time else float("nan"),
            "steps_per_s": m.get("train/steps_per_s", float("nan")),
            "losses": ", ".join(f"{k} {v:.3f}" for k, v in losses.items()),
            "pulls": ", ".join(f"{k} {n} ({100 * n / total:.0f}%)" for k, n in sorted(pulls.items(), key=lambda kv: -kv[1])) if total else "",
        })
    return pd.DataFrame(rows)


def training_markdown(summary: pd.DataFrame) -> str:
    lines = ["| policy | MLflow run | from | objective | steps | lr (warmup, cosine to min) | wall time | steps/s | final losses |", "|---|---|---|---|---|---|---|---|---|"]
    for r in summary.itertuples():
        lines.append(f"| {r.policy} | `{r.run}` | {r.start} | {r.method} | {r.steps:,} | {r.lr:g} ({r.warmup}, {r.min_lr:g}) | {r.minutes:.1f} min | {r.steps_per_s:.2f} | {r.losses} |")
    for r in summary.itertuples():
        if r.pulls:
            lines.append(f"\nInput-perturbation arms drawn by {r.policy} over its {r.steps:,} steps ({'uniformly at random' if r.method in ('dr', 'no_ucb') else 'by the UCB balancer'}): {r.pulls}.")
    return "\n".join(lines)


def table1_verdict(table: pd.DataFrame, a_label: str, b_label: str, alpha: float = 0.05) -> str:
    """The reading of a paired table in words: the pooled result over all perturbations, each
    modality's difference, and which single rows differ at ``alpha`` (exact McNemar,
    uncorrected: over 17 rows about ``17 * alpha`` are expected by chance alone)."""
    rows = table.set_index("perturbation")
    overall = table.iloc[-1]
    text = [
        f"Over {overall.perturbation}: {a_label} {100 * overall.a_rate:.1f}%, {b_label} {100 * overall.b_rate:.1f}% "
        f"({100 * overall.difference:+.1f} pts, {overall.episodes} paired episodes, {overall.a_only} / {overall.b_only} discordant, "
        f"McNemar p = {overall.mcnemar_p:.3g}): "
        + ("the difference is significant" if overall.mcnemar_p < alpha else "no significant difference") + f" at {alpha:g}."
    ]
    averages = [f"{m} {100 * rows.loc[f'average {m}'].difference:+.0f} pts (p = {rows.loc[f'average {m}'].mcnemar_p:.2g})" for m in MODALITIES if f"average {m}" in rows.index]
    if averages:
        text.append("By modality (" + b_label + " - " + a_label + "): " + "; ".join(averages) + ".")
    single = table[~table.perturbation.str.startswith(("average", "all "))]
    for who, sign in ((b_label, 1), (a_label, -1)):
        better = single[(single.mcnemar_p < alpha) & (sign * single.difference > 0)]
        text.append(f"Rows where {who} is better at p < {alpha:g} (uncorrected): " + (", ".join(f"{r.perturbation} ({100 * r.difference:+.0f} pts, p = {r.mcnemar_p:.2g})" for r in better.itertuples()) or "none") + ".")
    n_rows = int((single.perturbation != "clean").sum())
    text.append(f"With {n_rows} perturbation rows about {n_rows * alpha:.1f} would reach p < {alpha:g} by chance alone if the two policies were equal.")
    return " ".join(text)


__all__ = ["paired_table", "table1_config", "table1_markdown", "table1_verdict", "training_markdown", "training_summary"]
