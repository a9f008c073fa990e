"""The Table 1 report in markdown, from a :class:`robustvla.eval.table1.Table1Run` and the
numbers :func:`robustvla.eval.table1_stats.table1_statistics` computed from its episode rows:
the verdict, the protocol, what was trained with its budget check, the table, the paired
differences against pi0, RobustVLA against every other column, and the seed spread."""

from __future__ import annotations

import math

import pandas as pd

from robustvla.eval.stats import points as _pts, points_text
from robustvla.eval.table1_stats import Table1Statistics

ALPHA = 0.05


def _rate(rate: float, lo: float, hi: float) -> str:
    return "-" if math.isnan(rate) else f"{100 * rate:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def _p(p: float) -> str:
    return "-" if math.isnan(p) else f"{p:.2g}"


def _diff(r) -> str:
    """``+5.0 pts [-3.1, +12.2]`` of a paired_comparisons row."""
    return "-" if not r.pairs else points_text(r["diff"], r.low, r.high)


def _pooled(stats: Table1Statistics, b: str, kind: str = "all"):
    sel = stats.versus_control[(stats.versus_control.b == b) & (stats.versus_control.kind == kind)]
    return sel.iloc[0] if len(sel) else None


def _row_of(stats: Table1Statistics, b: str, row: str):
    sel = stats.versus_control[(stats.versus_control.b == b) & (stats.versus_control.row == row)]
    return sel.iloc[0] if len(sel) else None


def columns_verdict(stats: Table1Statistics, missing: list[str]) -> str:
    """The reading in words: each column against pi0 over all perturbations, the seed spread
    (a method difference smaller than it is not a finding), the paper's order, the unseen rows,
    the clean cost, and the per-row tests after Holm's correction."""
    c, rv = stats.control, stats.robust
    out = []
    lines = []
    for b in [x for x in stats.columns if x != c and "(seed " not in x]:
        r = _pooled(stats, b)
        if r is not None and r.pairs:
            lines.append(f"{b} {_diff(r)} ({r.pairs} pairs, McNemar p = {_p(r.p)})")
    if lines:
        all_row = stats.rates[stats.rates.kind == "all"].row.iloc[0]
        out.append(f"Over {all_row}, each column minus {c} "
                   f"(paired, Newcombe 95% interval): " + "; ".join(lines) + ".")
    spread = stats.seed_spread()
    pooled_seeds = stats.seeds[stats.seeds.kind == "all"]
    if len(pooled_seeds):
        seeds = "; ".join(f"{r.a}: {r.b} minus {r.a} {_diff(r)} ({r.pairs} pairs, p = {_p(r.p)})" for _, r in pooled_seeds.iterrows())
        small = [b for b in stats.columns if b != c and "(seed " not in b and _pooled(stats, b) is not None and _pooled(stats, b).pairs
                 and abs(_pooled(stats, b)["diff"]) <= spread]
        out.append(f"Seed-to-seed, over all perturbations: {seeds}. A method difference smaller than the seed spread ({100 * spread:.1f} pts) is not a finding"
                   + (f"; no larger than it: {', '.join(small)}." if small else "; every column's difference from pi0 exceeds it."))
    else:
        out.append("No second training seed was evaluated, so the seed spread is unknown: no method difference here can be called a finding against it.")
    rates = stats.rates[stats.rates.kind == "all"].set_index("policy")
    order = [x for x in ("RobustVLA", "w/o UCB", "DR") if x in rates.index and not math.isnan(rates.loc[x, "rate"])]
    if len(order) >= 2:
        vals = [rates.loc[x, "rate"] for x in order]
        holds = all(x > y for x, y in zip(vals, vals[1:]))
        out.append(f"The paper's order {' > '.join(order)} {'holds' if holds else 'does not hold'} in the point estimates ("
                   + ", ".join(f"{x} {100 * v:.1f}%" for x, v in zip(order, vals)) + "); read it against the intervals and the seed spread.")
    if rv:
        unseen, clean = _pooled(stats, rv, "unseen"), _row_of(stats, rv, "clean")
        if unseen is not None and unseen.pairs:
            out.append(f"On the unseen perturbations ({unseen.row}): {rv} minus {c} {_diff(unseen)} ({unseen.pairs} pairs, p = {_p(unseen.p)}).")
        if clean is not None and clean.pairs:
            out.append(f"Clean cost: {rv} minus {c} on clean {_diff(clean)} ({clean.pairs} pairs).")
    rows = stats.versus_control[stats.versus_control.kind == "row"]
    holm_sig = rows[rows.p_holm < ALPHA]
    raw_sig = rows[rows.p < ALPHA]
    out.append(f"Per-row tests against {c}: {len(rows)} in all; after Holm's correction {len(holm_sig)} differ at {ALPHA:g}"
               + (": " + ", ".join(f"{r.b} on {r.row} ({_pts(r['diff'])} pts, Holm p = {_p(r.p_holm)})" for _, r in holm_sig.iterrows()) if len(holm_sig) else "")
               + f". Uncorrected, {len(raw_sig)} have p < {ALPHA:g} (exploratory: about {len(rows) * ALPHA:.1f} are expected by chance alone).")
    if missing:
        out.append("Not yet evaluated: " + ", ".join(missing) + ".")
    return " ".join(out)


def columns_markdown(columns) -> str:
    lines = ["| column | method | training seed | paired episodes per (task, row) | policy | status |", "|---|---|---|---|---|---|"]
    lines += [f"| {c.label} | {c.method} | {c.train_seed} | {c.episodes} | `{c.spec or '-'}` | {c.status} |" for c in columns]
    return "\n".join(lines)


def budget_markdown(budget: pd.DataFrame) -> str:
    """The budget check of every trained column (robustvla.robust.history.budget_check)."""
    if budget.empty:
        return "No trained column to check."
    lines = ["| column | steps | block | L_in change | L_out change | arm-share TV change | clean loss change | enough |", "|---|---|---|---|---|---|---|---|"]
    for r in budget.itertuples():
        pct = lambda x: "-" if math.isnan(x) else f"{100 * x:.1f}%"  # noqa: E731
        enough = {True: "yes", False: "no"}.get(r.enough if isinstance(r.enough, bool) else {"True": True, "False": False}.get(str(r.enough)), f"n/a ({r.note})")
        lines.append(f"| {r.policy} | {r.steps:,} | {r.block:,} | {pct(r.in_change)} | {pct(r.out_change)} | {'-' if math.isnan(r.arm_tv) else f'{r.arm_tv:.3f}'} | {pct(r.clean_change)} | {enough} |")
    return "\n".join(lines)


def rates_markdown(stats: Table1Statistics) -> str:
    """Rows x columns: success rate with its Wilson 95% interval (errors left out, counted)."""
    r = stats.rates
    head = "| perturbation | " + " | ".join(stats.columns) + " |"
    lines = [head, "|---" * (len(stats.columns) + 1) + "|"]
    for row in dict.fromkeys(r.row):
        sel = r[r.row == row].set_index("policy")
        bold = sel.kind.iloc[0] != "row"
        cells = []
        for col in stats.columns:
            x = sel.loc[col]
            cells.append(_rate(x.rate, x.low, x.high) + (f" ({x.errors} err)" if x.errors else ""))
        lines.append(f"| {'**' + row + '**' if bold else row} | " + " | ".join(cells) + " |")
    n = r[r.kind == "row"].groupby("policy").episodes.max()
    lines.append("\nFinished episodes per row (all tasks): " + ", ".join(f"{col} {int(n.get(col, 0))}" for col in stats.columns) + ".")
    errors = r[r.kind == "row"].groupby("policy").errors.sum()
    lines.append("Errored episodes (never in a rate): " + (", ".join(f"{col} {int(errors[col])}" for col in stats.columns if errors.get(col, 0)) or "none") + ".")
    return "\n".join(lines)


def versus_control_markdown(stats: Table1Statistics) -> str:
    """Rows x columns: the paired difference from pi0 with its interval, the McNemar p, and on
    single rows the Holm-adjusted p."""
    v = stats.versus_control
    others = list(dict.fromkeys(v.b))
    lines = ["| perturbation | " + " | ".join(f"{b} - {stats.control}" for b in others) + " |", "|---" * (len(others) + 1) + "|"]
    for row in dict.fromkeys(v.row):
        sel = v[v.row == row].set_index("b")
        cells = []
        for b in others:
            x = sel.loc[b]
            holm = f", Holm {_p(x.p_holm)}" if x.kind == "row" else ""
            cells.append("-" if not x.pairs else f"{_diff(x)}, p {_p(x.p)}{holm}")
        lines.append(f"| {'**' + row + '**' if sel.kind.iloc[0] != 'row' else row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pooled_markdown(frame: pd.DataFrame, title: str) -> str:
    """One line per comparison, its pooled rows as columns (difference, interval, pairs, p)."""
    if frame.empty:
        return f"No {title}."
    rows = list(dict.fromkeys(frame.row))
    lines = ["| comparison | " + " | ".join(rows) + " |", "|---" * (len(rows) + 1) + "|"]
    for (a, b), sel in frame.groupby(["a", "b"], sort=False):
        sel = sel.set_index("row")
        lines.append(f"| {b} - {a} | " + " | ".join("-" if not sel.loc[r].pairs else f"{_diff(sel.loc[r])} (n {sel.loc[r].pairs}, p {_p(sel.loc[r].p)})" for r in rows) + " |")
    return "\n".join(lines)


def machines_line(assembled_on: str, episode_rows: pd.DataFrame) -> str:
    """Where the report was assembled, and how many of its episodes each machine computed
    (an archive gathers episodes from several; records before 2026-12-22 do not name theirs)."""
    machines = episode_rows["machine"].fillna("") if "machine" in episode_rows else pd.Series([""] * len(episode_rows), dtype=str)
    counts = machines.value_counts()
    named = [f"{n:,} on {m}" for m, n in counts.items() if m]
    if counts.get("", 0):
        named.append(f"{counts['']:,} not recorded (their records predate the machine field)")
    return f"Report assembled on {assembled_on}. Episodes by the machine that computed them: {'; '.join(named) or 'none'}."


def table1_report(run, stats: Table1Statistics, training_md: str) -> str:
    """The markdown report of a Table 1 run (``training_md``: its training table)."""
    missing = [f"{c.label} ({c.status.removeprefix('not yet evaluated').strip(' ()') or 'no results'})" for c in run.columns if not c.evaluated]
    params = "".join(f" -p {k}={v}" for k, v in run.parameters.items() if v is not None)
    n_rows = int((stats.versus_control.kind == "row").sum())
    perturbed = sorted(set(run.episode_rows.perturbation) - {"clean"})
    rows = "the 17 perturbations" if len(perturbed) in (0, 17) else f"{len(perturbed)} of the 17 perturbations ({', '.join(perturbed)})"
    return f"""# Table 1 (profile `{run.profile}`)

{columns_verdict(stats, missing)}

## Protocol

Every trained column starts from the same baseline `{run.baseline}` and trains {run.finetune_steps:,} steps (lr {run.finetune_lr:g}) on the same
demonstrations with the same optimiser settings; the control {stats.control} is those same steps of the clean objective. This control is
stricter than the paper's pi0 column, which is most likely the public checkpoint. BYOVLA is a run-time wrapper of the control policy, not a
trained model. Tasks: {run.suite} {list(run.tasks)}; clean plus {rows} at their paper defaults (level 1.0). Episode i of a row
has the same init state and seed in every column, and a column with fewer episodes pairs on the common episode indices.
Rates pool the tasks, with Wilson 95% intervals. Clean is left out of every average. "Unseen" means the input perturbations that are not
training arms: external force, irrelevant objects and lighting. Differences are paired (column minus {stats.control}) with Newcombe's 95% interval
for paired proportions, tested with the exact McNemar test. Holm's correction covers the {n_rows} per-row tests against {stats.control}; uncorrected
per-row p-values are exploratory, and pooled rows are not corrected. Errored episodes are excluded from every rate and counted apart.
{machines_line(run.machine, run.episode_rows)}

{columns_markdown(run.columns)}

Reproduce: `.venv/bin/robustvla reproduce --profile {run.profile} --notebooks 04_table1{params}` (written by `notebooks/04_table1.ipynb`).
Every episode is in `{run.stem}_episodes.csv` (policy, method, MLflow run, checkpoint, suite, task, perturbation, index, init state, seed,
outcome, length, failure reason). The training runs are in `{run.stem}_training.csv` and the budget check in `{run.stem}_budget.csv`:
`.venv/bin/robustvla reproduce --profile {run.profile} --from-committed` rebuilds this report and its figure from them without simulation
(`robustvla.eval.table1.write_table1_report(Table1Run.load(...))`; the numbers come from `robustvla.eval.table1_stats.table1_statistics`).

## What was trained

{training_md}

Budget check (enough when, between the last two blocks, L_in and L_out change by under 5% and the arms' shares by a total variation under 0.1):

{budget_markdown(run.budget)}

## The table

{rates_markdown(stats)}

## Paired differences against {stats.control}

{versus_control_markdown(stats)}

## {stats.robust or 'RobustVLA'} against every other method (pooled)

{pooled_markdown(stats.versus_robust, 'RobustVLA comparison (RobustVLA not evaluated)' if stats.robust is None else 'other method evaluated: only the control and ' + stats.robust)}

## Seed to seed (second training seed minus the first)

{pooled_markdown(stats.seeds, 'second training seed evaluated')}

![Table 1]({run.stem}.png)
"""
