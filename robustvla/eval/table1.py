"""The paper's Table 1: its seven columns under one protocol, and the two-policy paired table.

Seven columns (:func:`table1_columns`, the profile's :meth:`Profile.table1_columns`): every
trained column is the shared baseline fine-tuned with its method and seed
(:func:`table1_policies`), BYOVLA wraps the control at run time; each column's sweep is clean +
the 17 perturbations at their paper defaults (:func:`column_sweep`, :func:`run_table1_sweeps`),
episode ``i`` of a row being the same episode in every column. :func:`table1_episode_rows` is one
row per episode (``table1_episodes.csv``); :class:`Table1Run` saves and loads what the report is
made from, and :func:`write_table1_report` computes every number from the episode rows
(:mod:`robustvla.eval.table1_stats`), writes the markdown (:mod:`robustvla.eval.table1_report`)
and the figure (:func:`robustvla.plots.table1_figure`).

Two policies: ``paired_table(root, cells, a, b)`` gives one row per perturbation with each
policy's success rate over tasks and its Wilson 95% interval, the difference ``b - a`` and the
exact McNemar test on the paired episodes, then per-modality rows and the row over all 17;
``table1_markdown`` writes it.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import pandas as pd

from robustvla import perturbations as P
from robustvla import pipeline
from robustvla.eval.harness import PolicyLoadError, episode_outcome, load_episodes, policy_version
from robustvla.eval.stats import mcnemar_exact, wilson_interval
from robustvla.eval.sweep import SweepConfig, build_cells, episode_table, profile_sweep_defaults, run_sweep
from robustvla.perturbations import MODALITIES
from robustvla.eval.table1_report import table1_report
from robustvla.eval.table1_stats import table1_statistics
from robustvla.plots import table1_figure
from robustvla.profiles import get_profile


def table1_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """The profile's Table 1 rows (``table1_perturbations``: clean + the 17 at their paper
    defaults; smoke: a subset), on the profile's tasks."""
    prof = get_profile(profile)
    return SweepConfig.from_dict(
        {
            **profile_sweep_defaults(prof), "policies": list(policies), "perturbations": list(prof.table1_perturbations),
            "episodes": episodes or prof.table1_episodes, "workers": workers or prof.workers, "record_episodes": 0,
        }
    )


def paired_episodes(eps: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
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
    if eps.empty:
        raise ValueError("no finished episodes in these cells")
    pairs = paired_episodes(eps, a, b)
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
    from robustvla.policies.loading import strip_mlflow_scheme  # heavy: torch and lerobot (robustvla.policies)
    from robustvla.track.mlflow_runs import get_local_run, origin_run_id  # heavy: mlflow

    rows = []
    for label, spec in policies.items():
        run = get_local_run(strip_mlflow_scheme(spec))
        p, m = run.data.params, run.data.metrics
        pulls = {k.removeprefix("train/pulls_"): int(v) for k, v in m.items() if k.startswith("train/pulls_")}
        total = sum(pulls.values())
        losses = {k: m[f"train/{k}"] for k in ("clean", "out", "in") if f"train/{k}" in m} or {"clean": m.get("train/flow_matching", float("nan"))}
        rows.append({
            "policy": label, "run": origin_run_id(run), "start": p.get("init.source", "scratch"), "method": p.get("train.method"),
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
CONTROL_LABEL = "pi0"  # the reference column: the baseline fine-tuned with the clean objective
ROBUST_LABEL = "RobustVLA"
SEEDED_METHODS = ("baseline", "robustvla")  # the methods trained with every seed of Profile.table1_seeds
BYOVLA_PREFIX = "byovla:"  # BYOVLA is a run-time wrapper of the control policy, not a trained model
EPISODE_COLUMNS = ("policy", "method", "train_seed", "run", "checkpoint", "suite", "task", "perturbation", "index", "init_state", "seed", "outcome",
                   "length", "failure_reason", "error", "machine")  # table1_episodes.csv, one row per episode; machine: "" before records named it
NOT_EVALUATED = "not yet evaluated"


@dataclass
class Table1Column:
    """One column of Table 1: a method, its training seed and its paired episodes per (task, row)."""

    label: str  # as in the paper (pi0, DR, BYOVLA, w/o in, w/o out, w/o UCB, RobustVLA), "<label> (seed <s>)" for a second seed
    method: str  # the training method (robustvla.robust.methods), or "byovla"
    episodes: int  # paired episodes per (task, row)
    train_seed: int = 0
    spec: str = ""  # the policy spec the harness evaluates (mlflow:<run id>, byovla:<spec>); "" until trained
    run: str = ""  # the MLflow training run (BYOVLA: the control's)
    status: str = NOT_EVALUATED  # "evaluated", or "not yet evaluated (why)"

    @property
    def evaluated(self) -> bool:
        return self.status == "evaluated"


def seed_label(label: str, seed: int) -> str:
    return f"{label} (seed {seed})"


def table1_columns(profile, labels: list[str] | None = None, seeds: list[int] | None = None) -> list[Table1Column]:
    """The profile's Table 1 columns (:meth:`Profile.table1_columns`, the paper's order), only
    ``labels`` when given (default: the profile's ``table1_column_labels``, None for all), then
    one extra column per further training seed (``seeds``, default the profile's
    ``table1_seeds``) of pi0 and RobustVLA at ``table1_seed_episodes``."""
    prof = get_profile(profile)
    labels = labels if labels is not None else (list(prof.table1_column_labels) if prof.table1_column_labels else None)
    base = [Table1Column(label, method, episodes, seeds[0] if seeds else prof.table1_seeds[0]) for label, method, episodes in prof.table1_columns()]
    valid = [c.label for c in base]
    if labels is not None:
        unknown = [lab for lab in labels if lab not in valid]
        if unknown or not labels:
            raise ValueError(f"unknown Table 1 columns {unknown or labels}; valid: {', '.join(valid)}")
        base = [c for c in base if c.label in labels]
    if CONTROL_LABEL not in [c.label for c in base]:
        raise ValueError(f"Table 1 needs its control column {CONTROL_LABEL!r}; got {[c.label for c in base]}")
    extra_seeds = list(seeds if seeds is not None else prof.table1_seeds)[1:]
    extra = [Table1Column(seed_label(c.label, s), c.method, prof.table1_seed_episodes, s) for s in extra_seeds for c in base if c.method in SEEDED_METHODS]
    return base + extra


def first_seed_policies(profile, labels, progress: bool = True) -> dict[str, str]:
    """{label: policy spec} of the columns ``labels`` at the profile's first training seed
    (trained when missing, :func:`table1_policies`): the policies other figures share with Table 1."""
    prof = get_profile(profile)
    first = [c for c in table1_columns(prof) if c.train_seed == prof.table1_seeds[0]]
    unknown = [lab for lab in labels if lab not in {c.label for c in first}]
    if unknown:
        raise ValueError(f"unknown columns {unknown}; valid: {', '.join(c.label for c in first)}")
    return {c.label: c.spec for c in table1_policies(prof, [c for c in first if c.label in labels], progress=progress)}


def seed_pairs(columns: list[Table1Column]) -> dict[str, str]:
    """First-seed column label -> the label of each further seed's column (one per method)."""
    first = {(c.method): c for c in columns if "(seed " not in c.label}
    return {first[c.method].label: c.label for c in columns if "(seed " in c.label and c.method in first}


def table1_policies(profile, columns: list[Table1Column], progress: bool = True) -> list[Table1Column]:
    """The columns with their policy specs: every trained column is the shared baseline
    fine-tuned with its method and seed (:func:`robustvla.pipeline.finetuned_policy`, trained
    when missing); BYOVLA wraps the control (``byovla:<control spec>``) at run time."""
    prof = get_profile(profile)
    out = []
    for c in columns:
        if c.method == "byovla":
            control = pipeline.finetuned_policy(prof, "baseline", progress=progress, seed=prof.table1_seeds[0])
            spec, run = BYOVLA_PREFIX + control, control.removeprefix("mlflow:")
        else:
            spec = pipeline.finetuned_policy(prof, c.method, progress=progress, seed=c.train_seed)
            run = spec.removeprefix("mlflow:")
        out.append(dataclasses.replace(c, spec=spec, run=run))
    return out


def column_sweep(profile, column: Table1Column, workers: int | None = None) -> SweepConfig:
    """The sweep of one column: clean + the 17 perturbations at their paper defaults on the
    profile's tasks, ``column.episodes`` paired episodes per cell (episode ``i`` of a row has the
    same init state and seed in every column: :meth:`robustvla.eval.specs.Cell.episode`)."""
    return table1_config(profile, [column.spec], episodes=column.episodes, workers=workers)


def run_table1_sweeps(profile, columns: list[Table1Column], root: Path | None = None, workers: int | None = None, progress: bool = True) -> list[Table1Column]:
    """Run (or resume) every column's sweep; returns the columns with their ``status``. A column
    whose policy the harness cannot build (e.g. a wrapper it does not know yet) is
    ``not yet evaluated (<why>)`` and the other columns go on. Columns with the same episode
    count run as one sweep (one pool, envs built once, every policy on a cell before the next
    cell); when a policy of such a group fails to load, its columns run one by one."""
    status = {}
    for c in columns:
        if not c.spec:
            status[c.label] = f"{NOT_EVALUATED} (no policy)"
            continue
        try:
            policy_version(c.spec)
        except PolicyLoadError as err:
            status[c.label] = f"{NOT_EVALUATED} ({str(err).splitlines()[0]})"
    ready = [c for c in columns if c.label not in status]
    for episodes in dict.fromkeys(c.episodes for c in ready):
        group = [c for c in ready if c.episodes == episodes]
        specs = list(dict.fromkeys(c.spec for c in group))
        try:
            run_sweep(table1_config(profile, specs, episodes=episodes, workers=workers), root=root, progress=progress)
            status.update({c.label: "evaluated" for c in group})
            continue
        except PolicyLoadError:
            pass
        for c in group:
            try:
                run_sweep(column_sweep(profile, c, workers), root=root, progress=progress)
                status[c.label] = "evaluated"
            except PolicyLoadError as err:
                status[c.label] = f"{NOT_EVALUATED} ({str(err).splitlines()[0]})"
    return [dataclasses.replace(c, status=status[c.label]) for c in columns]


def table1_episode_rows(profile, columns: list[Table1Column], root: Path) -> pd.DataFrame:
    """One row per stored episode of the evaluated columns (:data:`EPISODE_COLUMNS`): ``policy``
    is the column label, ``run`` its MLflow training run, ``checkpoint`` the policy version the
    results are keyed by, ``outcome`` success / failure / error."""
    rows = []
    for c in columns:
        if not c.evaluated:
            continue
        for cell in build_cells(column_sweep(profile, c)):
            for ep in load_episodes(cell, root):
                rows.append({"policy": c.label, "method": c.method, "train_seed": c.train_seed, "run": c.run, "checkpoint": cell.policy_version, "suite": cell.suite,
                             "task": cell.task, "perturbation": cell.perturbation, **{k: ep.get(k) for k in ("index", "init_state", "seed")}, "outcome": episode_outcome(ep),
                             "length": ep.get("length"), "failure_reason": ep.get("failure_reason"), "error": (ep.get("error") or "").splitlines()[0] if ep.get("error") else None,
                             "machine": ep.get("machine") or ""})
    return pd.DataFrame(rows, columns=list(EPISODE_COLUMNS))


def budget_table(columns: list[Table1Column], block: int) -> pd.DataFrame:
    """:func:`robustvla.robust.history.run_budget_check` of every trained column's run."""
    from robustvla.robust.history import run_budget_check  # heavy: torch, lerobot and mlflow

    return pd.DataFrame([{"policy": c.label, "method": c.method, "run": c.run, **run_budget_check(c.run, block)} for c in columns if c.run and c.method != "byovla"])


def budget_block(profile) -> int:
    """The budget check's block: 1,000 steps, or half the fine-tune when that is shorter (smoke)."""
    from robustvla.robust.history import BUDGET_BLOCK  # heavy: torch, lerobot and mlflow

    return max(1, min(BUDGET_BLOCK, get_profile(profile).finetune_steps // 2))


@dataclass
class Table1Run:
    """What the Table 1 report is made from. :meth:`save` writes it beside the report
    (``table1_episodes.csv``, ``table1_training.csv``, ``table1_budget.csv``, ``table1_run.json``),
    so the report and its figure are rebuilt from those files alone, with no simulation
    (:meth:`load`, then :func:`write_table1_report`)."""

    profile: str
    baseline: str  # mlflow:<run id> of the clean pi0 every column starts from
    suite: str
    tasks: list[int]
    finetune_steps: int
    finetune_lr: float
    machine: str  # where the report was assembled (each episode row names the machine that computed it, where recorded)
    parameters: dict  # the notebook parameters given (for the reproduce line)
    columns: list[Table1Column]
    episode_rows: pd.DataFrame = field(repr=False)  # table1_episode_rows
    training: pd.DataFrame = field(repr=False)  # training_summary of the baseline and every trained column
    budget: pd.DataFrame = field(repr=False)  # budget_table

    stem = "table1"

    def save(self, out_dir: Path) -> list[Path]:
        out_dir = Path(out_dir)
        paths = [out_dir / f"{self.stem}_{name}" for name in ("episodes.csv", "training.csv", "budget.csv", "run.json")]
        self.episode_rows.to_csv(paths[0], index=False)
        self.training.to_csv(paths[1], index=False)
        self.budget.to_csv(paths[2], index=False)
        meta = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("episode_rows", "training", "budget", "columns")}
        meta["columns"] = [dataclasses.asdict(c) for c in self.columns]
        paths[3].write_text(json.dumps(meta, indent=1) + "\n")
        return paths

    @classmethod
    def load(cls, out_dir: Path) -> "Table1Run":
        out_dir = Path(out_dir)
        meta = json.loads((out_dir / f"{cls.stem}_run.json").read_text())
        meta["columns"] = [Table1Column(**c) for c in meta["columns"]]
        training = pd.read_csv(out_dir / f"{cls.stem}_training.csv", dtype={c: str for c in TRAINING_TEXT})
        training[list(TRAINING_TEXT)] = training[list(TRAINING_TEXT)].fillna("")  # an empty string (no UCB pulls) is read back as NaN
        budget_csv = out_dir / f"{cls.stem}_budget.csv"
        budget = pd.read_csv(budget_csv, dtype={"note": str}).fillna({"note": ""}) if budget_csv.stat().st_size > 1 else pd.DataFrame()
        return cls(**meta, episode_rows=read_episode_rows(out_dir / f"{cls.stem}_episodes.csv"), training=training, budget=budget)


def read_episode_rows(path: Path) -> pd.DataFrame:
    """``table1_episodes.csv`` as written by :meth:`Table1Run.save` (text columns as text)."""
    rows = pd.read_csv(path, dtype={"policy": str, "method": str, "run": str, "checkpoint": str, "suite": str, "perturbation": str, "outcome": str,
                                    "failure_reason": str, "error": str, "machine": str})
    if "machine" not in rows:  # written before episode records named their machine
        rows["machine"] = ""
    rows["machine"] = rows["machine"].fillna("")
    return rows


def table1_statistics_of(run: Table1Run):
    """The report's numbers, from the run's episode rows alone (:func:`table1_statistics`)."""
    labels = [c.label for c in run.columns if c.evaluated]
    return table1_statistics(run.episode_rows, labels, CONTROL_LABEL, ROBUST_LABEL, seed_pairs([c for c in run.columns if c.evaluated]))


def table1_run(profile, columns: list[Table1Column], baseline: str, trained: pd.DataFrame, root: Path, parameters: dict | None = None) -> Table1Run:
    """The :class:`Table1Run` of finished column sweeps (:func:`run_table1_sweeps`)."""
    from robustvla.track.versions import machine_description  # robustvla.track imports mlflow and rerun

    prof = get_profile(profile)
    rows = table1_episode_rows(prof, columns, root)
    return Table1Run(
        profile=prof.name, baseline=baseline, suite=prof.suite, tasks=list(prof.tasks), finetune_steps=prof.finetune_steps, finetune_lr=prof.finetune_lr,
        machine=machine_description(), parameters=dict(parameters or {}), columns=list(columns), episode_rows=rows, training=trained,
        budget=budget_table(columns, budget_block(prof)),
    )


def write_table1_report(run: Table1Run, out_dir: Path) -> Path:
    """Write ``table1.md`` and ``table1.png`` from a run's episode rows (every number is
    recomputed from them); returns the report's path. A hand-written reading
    (``table1_discussion.md``, if present) is linked from the report."""
    out_dir = Path(out_dir)
    stats = table1_statistics_of(run)
    title = f"Table 1, profile {run.profile}: {run.suite} tasks {list(run.tasks)}"
    table1_figure(stats, title=title).savefig(out_dir / f"{run.stem}.png", dpi=120)
    report = table1_report(run, stats, training_markdown(run.training))
    discussion = out_dir / f"{run.stem}_discussion.md"
    if discussion.exists():  # a reading written by hand (it says which runs it reads)
        report += f"\nA reading of these numbers, written by hand: [{discussion.name}]({discussion.name}).\n"
    path = out_dir / f"{run.stem}.md"
    path.write_text(report)
    return path


__all__ = ["CONTROL_LABEL", "EPISODE_COLUMNS", "ROBUST_LABEL", "Table1Column", "Table1Run", "budget_block", "budget_table", "column_sweep", "paired_table",
           "paired_table_from_episodes", "read_episode_rows", "run_table1_sweeps", "seed_pairs", "table1_columns", "table1_config", "table1_episode_rows",
           "table1_markdown", "table1_policies", "table1_run", "table1_statistics_of", "table1_verdict", "training_markdown", "training_summary", "write_table1_report"]
