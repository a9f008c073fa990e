"""Fig. 12 (appendix "Training loss"): the loss curves of Table 1's fine-tunes, every seed.

The paper draws the training losses of pi0 "under our hyperparameter configuration": the clean
loss, the input-consistency loss L_in (eq. 7) and the adversarial output loss L_out (eq. 4) of
the RobustVLA fine-tune. Here they are Table 1's own runs: the shared baseline fine-tuned for
``Profile.finetune_steps`` with each column's method and training seed
(:func:`robustvla.eval.table1.table1_policies`, looked up by params and trained only when
missing). So the figure costs no training of its own, and where Table 1 has two seeds (pi0 and
RobustVLA, ``Profile.table1_seeds``) the figure has both.

A history's key is ``<method>_seed<seed>`` (``training_dynamics_<key>.csv`` under the reports, where the run has no bundle there);
:func:`robustvla.plots.training.method_of` reads the method back, so the plot can draw one mean and range per method.
"""

from __future__ import annotations

import pandas as pd

from robustvla.plots.training import method_of
from robustvla.profiles import get_profile
from robustvla.robust.history import budget_check, metric_history

DEFAULT_COLUMNS = ("RobustVLA", "w/o UCB")  # the method and the ablation whose arms differ (UCB against uniform)


def history_key(method: str, seed: int) -> str:
    """The key :func:`robustvla.plots.training.method_of` reads the method back from."""
    return f"{method}_seed{seed}"


def dynamics_columns(profile, labels=DEFAULT_COLUMNS, seeds: list[int] | None = None):
    """Table 1's columns named by ``labels`` (any trained column: pi0, DR, w/o in, w/o out,
    w/o UCB, RobustVLA), with one column per further training seed of the seeded methods
    (:func:`robustvla.eval.table1.table1_columns`, ``seeds`` default the profile's), in the order of
    ``labels`` (a method's seeds together): Fig. 12 draws the arms of the first one."""
    from robustvla.eval.table1 import table1_columns  # heavy-ish: the eval stack

    prof = get_profile(profile)
    everything = table1_columns(prof, labels=[label for label, _, _ in prof.table1_columns()], seeds=seeds)
    trained = {c.label for c in everything if c.method != "byovla"}
    unknown = [lab for lab in labels if lab not in trained]
    if unknown or not labels:
        raise ValueError(f"unknown trained Table 1 columns {unknown or list(labels)}; valid: {', '.join(sorted(trained))}")
    first = everything[0].train_seed  # the control at the first seed
    rank = {c.method: list(labels).index(c.label) for c in everything if c.label in labels}
    chosen = [c for c in everything if c.label in labels or (c.method in rank and c.train_seed != first)]
    return sorted(chosen, key=lambda c: rank[c.method])  # stable: seeds stay in order


def dynamics_histories(profile, labels=DEFAULT_COLUMNS, seeds: list[int] | None = None, progress: bool = True) -> dict[str, pd.DataFrame]:
    """{``<method>_seed<seed>``: :func:`~robustvla.robust.history.metric_history`} of the
    fine-tunes of :func:`dynamics_columns` (trained when missing, shared with Table 1)."""
    from robustvla.eval.table1 import table1_policies

    cols = table1_policies(profile, dynamics_columns(profile, labels, seeds), progress=progress)
    out = {}
    for c in cols:
        out[history_key(c.method, c.train_seed)] = h = metric_history(c.run)
        h.attrs["run"] = c.run  # the MLflow run id it was trained under (a bundle's origin id)
    return out


def dynamics_summary(histories: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """One row per run: its steps, the mean clean / in / out losses over its last 1,000-step block
    and their change from the block before (Table 1's budget check), and the arms' pull shares
    at the end (``share_<arm>``)."""
    rows = {}
    for key, h in histories.items():
        check = budget_check(h)
        row = {"method": method_of(key), "steps": check["steps"]}
        for k in ("clean", "in", "out"):
            row[f"{k}_last"], row[f"{k}_change"] = check[f"{k}_last"], check[f"{k}_change"]
        row["arm_tv"] = check["arm_tv"]
        pulls = h[[c for c in h.columns if c.startswith("pulls_")]].ffill()
        if not pulls.empty:
            last = pulls.iloc[-1].fillna(0)
            row.update({f"share_{c.removeprefix('pulls_')}": float(v / last.sum()) if last.sum() else float("nan") for c, v in last.items()})
        rows[key] = row
    return pd.DataFrame.from_dict(rows, orient="index")


def dynamics_markdown(summary: pd.DataFrame, profile: str, command: str, machine: str, runs: dict[str, str] | None = None) -> str:
    """``training_dynamics.md``: what each drawn run ended at (``runs``: its MLflow run id), and
    where the figure is."""
    lines = ["# Training dynamics of Table 1's fine-tunes (paper Fig. 12)", "",
             f"Profile `{profile}`; made by `{command}` on {machine}. The runs are Table 1's own fine-tunes "
             "(the shared baseline, each column's method and training seed), so this page needs no training of its own.", "",
             "![losses, arm shares and every arm's loss gap](fig12_training_dynamics.png)", "",
             "Last 1,000-step block of each run (the change is against the block before it; Table 1's budget check asks for under 5%):", "",
             "| run | MLflow run | steps | L_clean | change | L_in | change | L_out | change | arm-share TV |", "|---|---|---|---|---|---|---|---|---|---|"]
    runs = runs or {}
    fmt = lambda v, pct=False: "-" if pd.isna(v) else (f"{100 * v:.1f}%" if pct else f"{v:.4f}")  # noqa: E731
    for key, r in summary.iterrows():
        lines.append(f"| {key} | {runs.get(key, '?')} | {int(r['steps']):,} | {fmt(r['clean_last'])} | {fmt(r['clean_change'], True)} | {fmt(r['in_last'])} | {fmt(r['in_change'], True)} "
                     f"| {fmt(r['out_last'])} | {fmt(r['out_change'], True)} | {fmt(r['arm_tv'])} |")
    shares = summary[[c for c in summary.columns if c.startswith("share_")]]
    if not shares.empty and shares.notna().any().any():
        lines += ["", "Arm pull shares at the end of each run:", "", "| run | " + " | ".join(c.removeprefix("share_") for c in shares.columns) + " |",
                  "|---|" + "---|" * len(shares.columns)]
        for key, r in shares.iterrows():
            lines.append(f"| {key} | " + " | ".join(fmt(v, True) for v in r.values) + " |")
    return "\n".join(lines) + "\n"
