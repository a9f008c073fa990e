"""The paper's Table 1 as a paired comparison: two policies under clean + the 17 perturbations.

``table1_config(profile, policies)`` is the sweep (every policy on the same paired episodes:
episode ``i`` of a (task, perturbation) cell has the same init state and perturbation draws for
both). ``paired_table(root, cells, a, b)`` gives one row per perturbation with each policy's
success rate over tasks and its Wilson 95% interval, the difference ``b - a`` and the exact
McNemar test on the paired episodes, then per-modality rows and the row over all 17 (clean is
left out of the averages, as in the paper). ``table1_markdown`` writes it as a report.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import pandas as pd

from robustvla.eval.stats import mcnemar_exact, wilson_interval
from robustvla.eval.sweep import SweepConfig, build_cells, episode_table, profile_sweep_defaults
from robustvla.perturbations import MODALITIES
from robustvla.plots import table1_figure
from robustvla.profiles import get_profile


def table1_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """Clean + the 17 perturbations at their paper defaults, on the profile's tasks."""
    from robustvla.profiles import get_profile

    prof = get_profile(profile)
    return SweepConfig.from_dict(
        {
            **profile_sweep_defaults(prof), "policies": list(policies), "perturbations": ["all"],
            "episodes": episodes or prof.table1_episodes, "workers": workers or prof.workers, "record_episodes": 0,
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
    """:func:`paired_table_from_episodes` of the cells' stored episodes."""
    return paired_table_from_episodes(episode_table(root, cells), a, b)


def paired_table_from_episodes(eps: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """Rows: clean, each perturbation, ``average <modality>``, ``all 17 perturbations``, from
    one row per episode (:func:`robustvla.eval.sweep.episode_table`) of policies ``a`` and ``b``.

    Rates pool the paired episodes over tasks (equal episodes per task, so this is the task
    average); an average row pools every episode of its perturbations, and its McNemar test is
    over all of them. Errored episodes are left out of every rate and counted in ``a_errors`` /
    ``b_errors``; a row with one is not ``complete``."""
    from robustvla import perturbations as P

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


TRAINING_TEXT = ("policy", "run", "start", "method", "losses", "pulls")  # the text columns of training_summary
CONTROL_LABEL = "pi0 (clean fine-tune)"  # policy a of every Table 1 report: the matched clean fine-tune


@dataclass
class Table1Run:
    """What a Table 1 report is made from. :meth:`save` writes it beside the report
    (``<stem>_episodes.csv``, ``<stem>_training.csv``, ``<stem>_run.json``), so the report and its
    figure can be rebuilt from those files alone, with no simulation (:meth:`load`)."""

    profile: str
    method: str  # the robust method compared with the matched clean fine-tune
    baseline: str  # mlflow:<run id> of the clean pi0 that both fine-tunes start from
    control: str  # policy a: the baseline fine-tuned with the clean objective
    robust: str  # policy b: the baseline fine-tuned with `method`
    suite: str
    tasks: list[int]
    episodes: int  # paired episodes per task and row
    episodes_parameter: int | None  # the notebook's `episodes` parameter (None: the profile's), for the reproduce line
    finetune_steps: int
    finetune_lr: float
    machine: str  # where the episodes were computed
    episode_rows: pd.DataFrame = field(repr=False)  # one row per episode of both policies (sweep.episode_table)
    training: pd.DataFrame = field(repr=False)  # training_summary of the baseline and both fine-tunes

    @property
    def stem(self) -> str:
        """``table1``, or ``table1_<method>`` for an ablation (never overwrites the main table)."""
        return "table1" if self.method == "robustvla" else f"table1_{self.method}"

    @property
    def labels(self) -> tuple[str, str]:
        return CONTROL_LABEL, f"{self.method} fine-tune"

    def save(self, out_dir: Path) -> list[Path]:
        out_dir = Path(out_dir)
        paths = [out_dir / f"{self.stem}_episodes.csv", out_dir / f"{self.stem}_training.csv", out_dir / f"{self.stem}_run.json"]
        self.episode_rows.to_csv(paths[0], index=False)
        self.training.to_csv(paths[1], index=False)
        meta = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("episode_rows", "training")}
        paths[2].write_text(json.dumps(meta, indent=1) + "\n")
        return paths

    @classmethod
    def load(cls, out_dir: Path, stem: str = "table1") -> "Table1Run":
        out_dir = Path(out_dir)
        meta = json.loads((out_dir / f"{stem}_run.json").read_text())
        training = pd.read_csv(out_dir / f"{stem}_training.csv", dtype={c: str for c in TRAINING_TEXT})
        training[list(TRAINING_TEXT)] = training[list(TRAINING_TEXT)].fillna("")  # an empty string (no UCB pulls) is read back as NaN
        return cls(**meta, episode_rows=pd.read_csv(out_dir / f"{stem}_episodes.csv"), training=training)


def table1_run(profile, cfg: SweepConfig, method: str, baseline: str, trained: pd.DataFrame, root: Path, episodes_parameter: int | None = None) -> Table1Run:
    """The :class:`Table1Run` of a finished Table 1 sweep (``cfg.policies`` = control, robust)."""
    from robustvla.track.versions import machine_description  # robustvla.track imports mlflow and rerun

    prof = get_profile(profile)
    control, robust = cfg.policies
    return Table1Run(
        profile=prof.name, method=method, baseline=baseline, control=control, robust=robust, suite=cfg.suite, tasks=list(cfg.tasks),
        episodes=cfg.episodes, episodes_parameter=episodes_parameter, finetune_steps=prof.finetune_steps, finetune_lr=prof.finetune_lr,
        machine=machine_description(), episode_rows=episode_table(root, build_cells(cfg)), training=trained,
    )


def table1_report(run: Table1Run, table: pd.DataFrame) -> str:
    """The markdown report of a Table 1 run: the verdict, what was compared and how, the
    reproduce command, what was trained, the table and its figure."""
    a_label, b_label = run.labels
    ablation = "" if run.method == "robustvla" else f", ablation {run.method}"
    params = ("" if run.method == "robustvla" else f" -p method={run.method}") + (f" -p episodes={run.episodes_parameter}" if run.episodes_parameter else "")
    return f"""# Table 1 (profile `{run.profile}`{ablation})

{table1_verdict(table, a_label, b_label)}

{a_label}: `{run.control}`; {b_label}: `{run.robust}`; both fine-tuned from `{run.baseline}` for {run.finetune_steps} steps
(lr {run.finetune_lr}). Tasks: {run.suite} {list(run.tasks)}; {run.episodes} paired episodes per task and row
(LIBERO's stored init states 0..{run.episodes - 1}); every perturbation at its paper default (level 1.0).
Rates pool the tasks; intervals are Wilson 95%; McNemar is exact, on the paired episodes of the row.
Machine: {run.machine}.

Reproduce: `.venv/bin/robustvla reproduce --profile {run.profile} --notebooks 04_table1{params}`
(written by `notebooks/04_table1.ipynb`). Every episode is in `{run.stem}_episodes.csv` and the training
runs in `{run.stem}_training.csv`: `.venv/bin/robustvla reproduce --profile {run.profile} --from-committed`
rebuilds this report and its figure from them without simulation.

## What was trained

{training_markdown(run.training)}

## The table

{table1_markdown(table, a_label, b_label)}

![Table 1]({run.stem}.png)
"""


def write_table1_report(run: Table1Run, out_dir: Path) -> Path:
    """Write ``<stem>.md`` and ``<stem>.png`` from a run's episodes; returns the report's path.
    A hand-written reading (``<stem>_discussion.md``, if present) is linked from the report."""
    out_dir = Path(out_dir)
    a_label, b_label = run.labels
    table = paired_table_from_episodes(run.episode_rows, run.control, run.robust)
    title = f"Table 1, profile {run.profile}: {run.suite} tasks {list(run.tasks)},\n{run.episodes} paired episodes per task and row"
    table1_figure(table, a_label, b_label, title=title).savefig(out_dir / f"{run.stem}.png", dpi=120)
    report = table1_report(run, table)
    discussion = out_dir / f"{run.stem}_discussion.md"
    if discussion.exists():  # a reading written by hand (it says which runs it reads)
        report += f"\nA reading of these numbers, written by hand: [{discussion.name}]({discussion.name}).\n"
    path = out_dir / f"{run.stem}.md"
    path.write_text(report)
    return path


__all__ = ["Table1Run", "paired_table", "paired_table_from_episodes", "table1_config", "table1_markdown", "table1_report", "table1_run", "table1_verdict", "training_markdown", "training_summary", "write_table1_report"]
