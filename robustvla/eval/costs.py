"""What a report's run cost: its new evaluation episodes against the reused ones, the training
runs it trained against those it found, and the time they took, on the machine that ran it.

Many reports share cells (Table 1's pi0 and RobustVLA cells appear in the sweeps, the mixed
perturbations and the eps ablation) and policies, so "what did this report need" is what its run
computed, not what it rests on. Episode records name when they were written (``finished_at``,
UNIX seconds, from 2026-12-22 on) and where (``machine``); a record written before the run
started was reused, from an earlier run, another notebook or the committed archive. Training runs
are looked up in MLflow: one that ended after the run's start was trained (or finished) by it.

Usage, in a notebook::

    started = time.time()
    ...  # train / look up policies, run the sweeps
    made["cost"] = run_costs(episodes, started, policies)

and the report appends :func:`cost_markdown` of ``made["cost"]``.
"""

from __future__ import annotations

import time

import pandas as pd

COST_EPISODE_COLUMNS = ("seconds", "machine", "finished_at")  # what run_costs reads from the episode rows


def training_costs(policies: dict[str, str], since: float) -> list[dict]:
    """Per learned policy (``{label: "mlflow:<run id>"}``; other specs, such as BYOVLA's run-time
    wrapper, are skipped), and then per training run a fine-tune started from (its baseline,
    labelled "the start of <labels>"): its run id, whether this run trained it (its MLflow run
    ended at or after ``since``: trained, or resumed and finished, by it) and its minutes from
    start to end."""
    from robustvla.track.mlflow_runs import get_local_run  # heavy: mlflow

    def cost(label: str, run_id: str, run) -> dict:
        start, end = run.info.start_time / 1000, (run.info.end_time or run.info.start_time) / 1000
        # finished after the run started: trained (or resumed and finished) by it; minutes from start to end
        return {"label": label, "run": run_id, "trained_now": bool(end >= since), "minutes": round((end - start) / 60, 1)}

    out, starts = [], {}
    for label, spec in policies.items():
        if not str(spec).startswith("mlflow:"):  # the expert, BYOVLA around a policy (trained nothing), a folder
            continue
        run_id = str(spec).removeprefix("mlflow:")
        run = get_local_run(run_id)
        out.append(cost(label, run_id, run))
        init = run.data.params.get("train.init_from", "")
        if init.startswith("mlflow:"):
            starts.setdefault(init.removeprefix("mlflow:"), []).append(label)
    for run_id, labels in starts.items():
        if run_id not in {t["run"] for t in out}:
            out.append(cost(f"the start of {' and '.join(labels)}", run_id, get_local_run(run_id)))
    return out


def run_costs(episodes: pd.DataFrame, since: float, policies: dict[str, str] | None = None, now: float | None = None) -> dict:
    """The cost record of a run that started at ``since`` (UNIX s) and rests on ``episodes`` (rows
    with :data:`COST_EPISODE_COLUMNS`): episodes in all and new (written at or after ``since``),
    the new ones' compute minutes (policy + env, summed over workers) by machine and those of all of
    them (a report computed over several runs, or on several machines, has its whole cost there),
    the run's wall minutes, and :func:`training_costs` of ``policies``. JSON-ready."""
    now = time.time() if now is None else now
    finished = pd.to_numeric(episodes["finished_at"], errors="coerce") if "finished_at" in episodes else pd.Series(float("nan"), index=episodes.index)
    new = episodes[finished >= since]
    return {"episodes": int(len(episodes)), "new_episodes": int(len(new)), "new_by_machine": _compute_by_machine(new),
            "all_by_machine": _compute_by_machine(episodes), "wall_minutes": round((now - since) / 60, 1),
            "training": training_costs(policies, since) if policies else []}


def _compute_by_machine(episodes: pd.DataFrame) -> dict:
    """``{machine: {"episodes", "compute_minutes"}}`` over ``episodes`` (policy + env seconds summed)."""
    seconds = pd.to_numeric(episodes["seconds"], errors="coerce").fillna(0.0) if "seconds" in episodes else pd.Series(0.0, index=episodes.index)
    machines = episodes["machine"].fillna(NOT_RECORDED) if "machine" in episodes else pd.Series(NOT_RECORDED, index=episodes.index)
    return {m: {"episodes": int((machines == m).sum()), "compute_minutes": round(float(seconds[machines == m].sum()) / 60, 1)} for m in dict.fromkeys(machines)}


NOT_RECORDED = "not recorded"  # the machine of an episode record written before records named it


def _machines_text(by_machine: dict) -> str:
    """The machines by name, those not recorded last: the same text whatever order the record
    keeps them in (a run record is saved with sorted keys, so a rebuild reads them sorted)."""
    def text(m: str, v: dict) -> str:
        minutes = f"{v['compute_minutes']:,} min of policy and env time"
        return f"{v['episodes']:,} on machines not recorded (written before 2026-12-22; {minutes})" if m == NOT_RECORDED else f"{v['episodes']:,} on {m} ({minutes})"

    return "; ".join(text(m, by_machine[m]) for m in sorted(by_machine, key=lambda m: (m == NOT_RECORDED, m)))


def cost_markdown(cost: dict | None) -> list[str]:
    """The report's "Cost of this run" section ([] without a cost record)."""
    if not cost:
        return []
    lines = ["", "## Cost of this run", ""]
    reused = cost["episodes"] - cost["new_episodes"]
    machines = _machines_text(cost["new_by_machine"])
    if cost["episodes"]:
        lines.append(f"- Evaluation: {cost['new_episodes']:,} new episodes{f' ({machines})' if machines else ''}; {reused:,} of the report's {cost['episodes']:,} "
                     "were reused (earlier runs, notebooks that share the cells, or the committed archive).")
        if reused and cost.get("all_by_machine"):  # records from before this field: the line is left out
            lines.append(f"- All {cost['episodes']:,} episodes the report rests on, whenever and wherever computed: {_machines_text(cost['all_by_machine'])}.")
    trained = [t for t in cost["training"] if t["trained_now"]]
    found = [t for t in cost["training"] if not t["trained_now"]]
    if trained:
        lines.append("- Training: " + ", ".join(f"{t['label']} ({t['minutes']:,} min, run `{t['run']}`)" for t in trained)
                     + " trained by this run (minutes from the run's start to its end: a run resumed after a stop counts the time between).")
    if found:
        lines.append(f"- Training reused: {', '.join(t['label'] for t in found)} (already trained).")
    elif not trained:
        lines.append("- Training: none (no learned policy).")
    lines.append(f"- Wall time of the run: {cost['wall_minutes']:,} min.")
    return lines
