"""The action-eps ablation (``tab:epsilon_ablation``) and the loss-success correlation (``fig:loss_success``).

Models, every one a fine-tune of the cpu baseline under Table 1's protocol (:func:`eps_models`):
pi0 (Table 1's control, seed 0), RobustVLA at each eps of the profile's ``eps_ablation`` in Table
1's action-eps space (eps 0.03 there is Table 1's own RobustVLA, the same run), and RobustVLA at
eps 0.03 in the other space. They are evaluated on clean and the 5 action rows at the profile's
``eps_ablation_episodes`` per (task, row), paired (episode ``i`` of a row has one init state and
seed for all), so that pi0's and RobustVLA's cells are Table 1's own.

For each model the adversarial flow-matching loss of eq. 4 is measured on held-out demonstration
frames with one ball for all (:mod:`robustvla.robust.heldout_loss`). :func:`loss_success_correlation`
relates it to the action-row success: Pearson r with its p and a bootstrap interval over the
models. The paper's r stands on about four points; so does this one, and the report says so.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robustvla import perturbations as P
from robustvla.eval.costs import COST_EPISODE_COLUMNS
from robustvla.eval.stats import holm, points_text, wilson_interval
from robustvla.eval.sweep import SweepConfig, labelled_episode_rows, profile_sweep_defaults
from robustvla.profiles import get_profile

ACTION_ROWS = tuple(P.names("action"))
EPS_ROWS = ("clean", *ACTION_ROWS)
CONTROL = "pi0"
# the paper's tab:epsilon_ablation, action average (%), and its fig:loss_success: r = -0.953 (p < 0.05)
PAPER_ACTION_AVERAGE = {"pi0": 44.5, "eps=0.015": 51.8, "eps=0.03": 53.3, "eps=0.06": 53.2}
PAPER_R = -0.953
LOSS_EPS = 0.03  # the fixed ball of the held-out loss, for every model
LOSS_STEPS = 3
EPS_CSV, EPS_RUN, EPS_LOSSES = "action_eps_episodes.csv", "action_eps_run.json", "action_eps_losses.csv"  # the report's data, committed beside it
EPS_EPISODE_COLUMNS = ("policy", "spec", "checkpoint", "suite", "task", "perturbation", "index", "init_state", "seed", "outcome", "success", "length", "failure_reason", *COST_EPISODE_COLUMNS)  # the last: when and where each was computed (robustvla.eval.costs)


def table1_eps_space() -> str:
    """The action-eps space Table 1's RobustVLA trains in (RobustObjective's default)."""
    import dataclasses

    from robustvla.robust.robust_methods import RobustObjective

    return {f.name: f.default for f in dataclasses.fields(RobustObjective)}["action_eps_space"]


def other_eps_space() -> str:
    from robustvla.robust.robust_methods import ACTION_EPS_SPACES

    return next(s for s in ACTION_EPS_SPACES if s != table1_eps_space())


def eps_label(eps: float, space: str | None = None) -> str:
    """A model's label: ``eps=0.03`` in Table 1's space, ``eps=0.03 (raw)`` in the other.

    >>> eps_label(0.015), eps_label(0.03, "raw") == "eps=0.03 (raw)" or eps_label(0.03, "raw") == "eps=0.03"
    ('eps=0.015', True)
    """
    return f"eps={eps:g}" + (f" ({space})" if space and space != table1_eps_space() else "")


def eps_model_kwargs(profile) -> dict[str, dict | None]:
    """{label: RobustVLA's method kwargs} of the ablation, pi0 (None: the control) first.

    >>> kw = eps_model_kwargs("cpu"); list(kw)[:4], kw["eps=0.03"]
    (['pi0', 'eps=0.015', 'eps=0.03', 'eps=0.06'], {})
    """
    import dataclasses

    from robustvla.robust.robust_methods import RobustObjective

    prof = get_profile(profile)
    default_eps = {f.name: f.default for f in dataclasses.fields(RobustObjective)}["eps_out"]
    models: dict[str, dict | None] = {CONTROL: None}
    for eps in prof.eps_ablation:
        models[eps_label(eps)] = {} if eps == default_eps else {"eps_out": eps}  # the default: Table 1's own RobustVLA
    models[eps_label(LOSS_EPS, other_eps_space())] = {"eps_out": LOSS_EPS, "action_eps_space": other_eps_space()}
    return models


def eps_models(profile, progress: bool = True) -> dict[str, str]:
    """{label: policy spec} of :func:`eps_model_kwargs`, each trained when missing."""
    from robustvla import pipeline

    return pipeline.finetuned_variants(profile, eps_model_kwargs(profile), progress=progress)


def eps_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None, rows=EPS_ROWS) -> SweepConfig:
    """Clean and the 5 action rows (or ``rows``) at their paper defaults (Table 1's cells), paired,
    at ``episodes`` (default the profile's ``eps_ablation_episodes``) per (task, row)."""
    prof = get_profile(profile)
    return SweepConfig.from_dict({
        **profile_sweep_defaults(prof), "policies": list(policies), "perturbations": list(rows),
        "episodes": episodes or prof.eps_ablation_episodes, "workers": workers or prof.workers, "record_episodes": 0,
    })


def eps_episode_rows(root, cfg: SweepConfig, labels: dict[str, str]) -> pd.DataFrame:
    """One row per stored episode (:data:`EPS_EPISODE_COLUMNS`), ``policy`` the model's label."""
    return labelled_episode_rows(root, cfg, labels)[list(EPS_EPISODE_COLUMNS)]


def eps_losses(profile, labels: dict[str, str], space: str | None = None, eps: float = LOSS_EPS, steps: int = LOSS_STEPS, frames: int | None = None, seed: int = 0) -> pd.DataFrame:
    """Per model: the held-out adversarial loss (:func:`robustvla.robust.heldout_loss.heldout_adversarial_loss`)
    on ``frames`` (default the profile's ``heldout_loss_frames``) of the profile's held-out
    demonstrations, the ball ``eps`` in ``space`` (default Table 1's) for every model."""
    from robustvla import pipeline
    from robustvla.data.demos import open_dataset
    from robustvla.policies.loading import load_policy
    from robustvla.robust.data import InMemoryDemos, normalized_per_raw
    from robustvla.robust.heldout_loss import heldout_adversarial_loss, heldout_frames

    prof = get_profile(profile)
    space = space or table1_eps_space()
    heldout = open_dataset(pipeline.heldout_demos(prof))
    train_stats = open_dataset(pipeline.demos(prof)).meta.stats["action"]
    rows, data = [], {}
    for label, spec in labels.items():
        runner = load_policy(spec)
        cfg = runner.policy.config
        key = (cfg.chunk_size, cfg.image_resolution[0])
        if key not in data:  # decoded once per chunk size and resolution
            data[key] = InMemoryDemos(heldout, chunk_size=cfg.chunk_size, resolution=cfg.image_resolution[0])
        demos = data[key]
        units = normalized_per_raw(train_stats, "MEAN_STD")
        got = heldout_adversarial_loss(runner, demos, heldout_frames(frames or prof.heldout_loss_frames, len(demos)), eps=eps, space=space, steps=steps,
                                       action_units=units, seed=seed)
        rows.append({"policy": label, "spec": spec, **got})
    return pd.DataFrame(rows)


def loss_settings(profile, labels: dict[str, str], space: str | None = None, eps: float = LOSS_EPS, steps: int = LOSS_STEPS, frames: int | None = None, seed: int = 0) -> dict:
    """What :func:`eps_losses` of ``labels`` depends on, JSON-ready: each model's checkpoint
    version (content-hashed, the same on every machine), the training and held-out demonstrations
    (by name: tasks, episodes, resolution, seed), the frames, the ball and the draws' seed."""
    from robustvla import pipeline
    from robustvla.eval.harness import policy_version

    prof = get_profile(profile)
    return {"versions": {label: policy_version(spec) for label, spec in labels.items()}, "train_demos": pipeline.demo_config(prof).name,
            "heldout_demos": pipeline.heldout_demo_config(prof).name, "frames": int(frames or prof.heldout_loss_frames), "eps": eps,
            "space": space or table1_eps_space(), "steps": steps, "seed": seed}


def committed_losses(out_dir, settings: dict) -> pd.DataFrame | None:
    """The held-out losses committed in ``out_dir`` when they were measured with ``settings``
    (:func:`loss_settings`, kept in the run record as ``loss_settings``); else None."""
    import json
    from pathlib import Path

    from robustvla.reports import read_committed_csv

    csv, run = Path(out_dir) / EPS_LOSSES, Path(out_dir) / EPS_RUN
    if not (csv.exists() and run.exists()):
        return None
    return read_committed_csv(csv) if json.loads(run.read_text()).get("loss_settings") == settings else None


def eps_losses_or_committed(profile, labels: dict[str, str], out_dir, frames: int | None = None) -> tuple[pd.DataFrame, dict]:
    """(losses, their settings): those committed in ``out_dir`` when measured with these settings
    (a fresh clone makes neither the held-out demonstrations nor the 10 minutes of PGD), else
    :func:`eps_losses` now."""
    settings = loss_settings(profile, labels, frames=frames)
    found = committed_losses(out_dir, settings)
    return (found if found is not None else eps_losses(profile, labels, frames=frames)), settings


def eps_success_table(eps: pd.DataFrame, rows=EPS_ROWS, pooled: tuple[str, tuple[str, ...]] = ("action average", ACTION_ROWS)) -> pd.DataFrame:
    """Per model (in order of appearance) and row of ``rows``: finished episodes, success rate and
    Wilson 95% interval; plus the pooled row ``pooled`` = (label, its rows), by default ``action
    average`` (the 5 action rows pooled), the number the paper tabulates."""
    eps = eps[eps.outcome != "error"]
    table, rows = [], list(rows)
    for policy in dict.fromkeys(eps.policy):
        mine = eps[eps.policy == policy]
        groups = [(r, mine[mine.perturbation == r]) for r in rows] + [(pooled[0], mine[mine.perturbation.isin(pooled[1])])]
        for row, grp in groups:
            k, n = int(grp.success.sum()), len(grp)
            lo, hi = wilson_interval(k, n)
            table.append({"policy": policy, "row": row, "episodes": n, "success": k / n if n else np.nan, "ci_low": lo, "ci_high": hi})
    return pd.DataFrame(table)


def loss_success_correlation(points: pd.DataFrame, boot: int = 2000, seed: int = 0) -> dict:
    """Pearson r between ``loss`` and ``success`` over the rows of ``points`` (one per model), its
    two-sided p, the least-squares line, and a percentile bootstrap 95% interval of r over the
    models (resamples with fewer than 3 distinct points are dropped and counted).

    >>> pts = pd.DataFrame({"loss": [1.0, 2.0, 3.0, 4.0], "success": [0.8, 0.7, 0.5, 0.4]})
    >>> r = loss_success_correlation(pts, boot=200); round(r["r"], 3), r["points"]
    (-0.99, 4)
    """
    from scipy import stats

    x, y = points.loss.to_numpy(float), points.success.to_numpy(float)
    n = len(x)
    if n < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        why = f"{n} models have both a loss and a success rate (3 are needed)" if n < 3 else \
            f"the {'loss' if np.ptp(x) == 0 else 'action-average success'} is the same for all {n} models, so r is undefined"
        return {"points": n, "r": np.nan, "p_value": np.nan, "slope": np.nan, "intercept": np.nan, "r_low": np.nan, "r_high": np.nan, "boot": 0, "boot_dropped": 0, "why": why}
    fit = stats.pearsonr(x, y)
    slope, intercept = np.polyfit(x, y, 1)
    rng = np.random.default_rng(seed)
    rs, dropped = [], 0
    for _ in range(boot):
        i = rng.integers(0, n, n)
        if len(set(i)) < 3 or np.ptp(x[i]) == 0 or np.ptp(y[i]) == 0:
            dropped += 1
            continue
        rs.append(np.corrcoef(x[i], y[i])[0, 1])
    lo, hi = (np.percentile(rs, [2.5, 97.5]) if rs else (np.nan, np.nan))
    return {"points": n, "r": float(fit.statistic), "p_value": float(fit.pvalue), "slope": float(slope), "intercept": float(intercept),
            "r_low": float(lo), "r_high": float(hi), "boot": boot, "boot_dropped": dropped, "why": ""}


def eps_versus_control(eps: pd.DataFrame, control: str = CONTROL, rows=ACTION_ROWS) -> pd.DataFrame:
    """Per model other than ``control``: its action average against the control's on the same
    episodes (``rows`` pooled; :func:`robustvla.eval.table1_stats.paired_comparisons`: pairs both
    finished, ``model - control`` with Newcombe's 95% interval, the exact McNemar p), Holm's
    adjustment over the models, and the paper's difference of action averages
    (``tab:epsilon_ablation``) where it has the model.

    >>> e = pd.DataFrame({"policy": ["pi0"] * 4 + ["eps=0.03"] * 4, "perturbation": ["action/flip"] * 8, "suite": "libero_spatial", "task": 0,
    ...                   "index": [0, 1, 2, 3] * 2, "outcome": ["success", "failure", "failure", "failure", "success", "success", "success", "failure"]})
    >>> r = eps_versus_control(e).iloc[0]; r.policy, int(r.pairs), float(r["diff"]), round(float(r.paper_diff), 1)
    ('eps=0.03', 4, 0.5, 8.8)
    """
    from robustvla.eval.table1_stats import paired_comparisons

    eps = eps[eps.perturbation.isin(rows)]
    models = [p for p in dict.fromkeys(eps.policy) if p != control]
    pooled = paired_comparisons(eps, [(control, m) for m in models], kinds=("all",))
    table = pooled.rename(columns={"b": "policy", "low": "ci_low", "high": "ci_high", "p": "mcnemar_p"})[["policy", "pairs", "diff", "ci_low", "ci_high", "mcnemar_p"]]
    table["paper_diff"] = [PAPER_ACTION_AVERAGE.get(m, np.nan) - PAPER_ACTION_AVERAGE.get(control, np.nan) for m in table.policy]
    table["holm_p"] = holm(table.mcnemar_p.to_numpy(float))
    return table


def versus_markdown(versus: pd.DataFrame, episodes_per_cell: int, control: str = CONTROL, alpha: float = 0.05) -> list[str]:
    """The paired section of the report: one row per model and the verdict in words."""
    lines = ["", f"## Each model against {control} on the 5 action rows (paired)", "",
             f"Difference of action averages on the same episodes, model - {control}, with Newcombe's 95% interval; exact McNemar p, Holm-adjusted over the "
             f"{len(versus)} models.", "", "| model | pairs | difference [95% CI] | McNemar p | Holm p | paper's difference |", "|---|---|---|---|---|---|"]
    for r in versus.itertuples():
        paper = f"{r.paper_diff:+.1f} pts" if np.isfinite(r.paper_diff) else ""
        lines.append(f"| {r.policy} | {r.pairs} | {points_text(r.diff, r.ci_low, r.ci_high)} | {r.mcnemar_p:.3g} | {r.holm_p:.3g} | {paper} |")
    if versus.empty:
        return lines
    resolved = versus[versus.holm_p < alpha]
    said = [f"No model's action average is resolved from {control}'s (every Holm p >= {alpha})" if resolved.empty else
            f"Resolved from {control}'s (Holm p < {alpha}): " + ", ".join(f"{r.policy} ({100 * r.diff:+.1f} pts)" for r in resolved.itertuples())]
    papered = versus[np.isfinite(versus.paper_diff)]
    inside = (papered.paper_diff / 100 >= papered.ci_low) & (papered.paper_diff / 100 <= papered.ci_high)
    if len(papered):
        said.append("the paper's difference lies " + "; ".join(
            f"{'inside' if ok else 'outside'} the interval of {', '.join(papered.policy[inside == ok])}" for ok in (False, True) if (inside == ok).any()))
    width = 100 * float((versus.ci_high - versus.ci_low).mean()) / 2
    lines += ["", "; ".join(said) + f". One training seed per model and {episodes_per_cell} episodes per (task, row): a thin result (intervals of about +-{width:.0f} pts)."]
    return lines


def eps_points(success: pd.DataFrame, losses: pd.DataFrame) -> pd.DataFrame:
    """One row per final model: its action-average success (with interval) beside its held-out loss."""
    avg = success[success.row == "action average"][["policy", "success", "ci_low", "ci_high", "episodes"]]
    return avg.merge(losses, on="policy", how="inner")


def eps_markdown(success: pd.DataFrame, points: pd.DataFrame, corr: dict, profile, made: dict, versus: pd.DataFrame | None = None) -> str:
    """The report: the ablation table, each model against pi0 (``versus``, :func:`eps_versus_control`),
    the losses, the correlation and what it rests on."""
    prof = get_profile(profile)
    policies = list(dict.fromkeys(success.policy))
    lines = [
        "# Action-eps ablation and the loss-success correlation (paper tab:epsilon_ablation, fig:loss_success)", "",
        f"Profile `{prof.name}`: {prof.suite} tasks {list(prof.tasks)}. Every model is a fine-tune of the same baseline under Table 1's protocol; "
        f"RobustVLA's action ball is in Table 1's space (`{made.get('table1_space', '?')}`) unless its label names the other. "
        "Episode i of a row has the same init state and seed for every model (paired); errors are left out.", "",
        f"Made by `{made.get('command', '?')}` on {made.get('machine', '?')}.", "",
        "## Success (%), clean and the 5 action rows", "",
        "| row | " + " | ".join(policies) + " |", "|---|" + "---|" * len(policies),
    ]
    for row in [*EPS_ROWS, "action average"]:
        cells = []
        for p in policies:
            r = success[(success.policy == p) & (success.row == row)]
            cells.append("" if r.empty or not r.episodes.iloc[0] else f"{100 * r.success.iloc[0]:.0f} [{100 * r.ci_low.iloc[0]:.0f}, {100 * r.ci_high.iloc[0]:.0f}]")
        lines.append(f"| {'**action average**' if row == 'action average' else row} | " + " | ".join(cells) + " |")
    lines.append("| paper, action average | " + " | ".join(f"{PAPER_ACTION_AVERAGE[p]:.1f}" if p in PAPER_ACTION_AVERAGE else "" for p in policies) + " |")
    if versus is not None:
        lines += versus_markdown(versus, made.get("episodes_per_task_row", "?"))
    lines += ["", f"## Adversarial flow-matching loss on held-out frames (eq. 4, eps {made.get('loss_eps', LOSS_EPS)} in `{made.get('loss_space', '?')}` units, "
              f"{made.get('loss_steps', LOSS_STEPS)} PGD steps, the same frames and draws for every model)", "",
              "| model | held-out frames | adversarial loss [SE] | clean loss [SE] | action-average success |", "|---|---|---|---|---|"]
    for r in points.itertuples():
        lines.append(f"| {r.policy} | {r.frames} | {r.loss:.4f} [{r.loss_se:.4f}] | {r.clean:.4f} [{r.clean_se:.4f}] | {100 * r.success:.1f}% |")
    lines += ["", "## Correlation", ""]
    if not np.isfinite(corr["r"]):
        lines.append(f"Not computed: {corr['why']}.")
    else:
        lines.append(f"Pearson r = {corr['r']:+.2f} (p = {corr['p_value']:.3g}), bootstrap 95% interval over the models [{corr['r_low']:+.2f}, {corr['r_high']:+.2f}] "
                     f"({corr['boot_dropped']:,} of {corr['boot']:,} resamples dropped: fewer than 3 distinct models), fitted line success = {corr['slope']:+.3f} x loss {corr['intercept']:+.3f}. "
                     f"r stands on {corr['points']} points, one per model; the paper's r = {PAPER_R} on about four. With so few points the interval, not r, is the result.")
    return "\n".join(lines) + "\n"


__all__ = ["ACTION_ROWS", "CONTROL", "EPS_CSV", "EPS_EPISODE_COLUMNS", "EPS_LOSSES", "EPS_ROWS", "EPS_RUN", "committed_losses", "eps_losses_or_committed", "loss_settings", "LOSS_EPS", "PAPER_ACTION_AVERAGE", "PAPER_R", "LOSS_STEPS", "eps_config", "eps_episode_rows", "eps_label", "eps_losses", "eps_markdown",
           "eps_model_kwargs", "eps_models", "eps_points", "eps_success_table", "eps_versus_control", "loss_success_correlation", "other_eps_space", "table1_eps_space"]
