"""Figures and reports the notebooks write from data they are given, and their rebuild from the
data committed under ``reports/<profile>/`` (``robustvla reproduce --from-committed``).

Committed data, per notebook:

- ``02_noise_sweep``: ``fig3a_noise_sweep.csv`` (one row per cell), ``fig3a_noise_sweep_episodes.csv``
  (one row per episode) and ``fig3a_noise_sweep_run.json`` -> ``noise_sweep.md`` and
  ``fig3a_noise_sweep.png``;
- ``03_training_dynamics``: the metrics by step of Table 1's fine-tunes, from their bundles under
  ``runs/`` (or ``training_dynamics_<method>_seed<seed>.csv`` for a run with no bundle there) and
  ``training_dynamics_run.json`` -> ``training_dynamics.md`` and ``fig12_training_dynamics.png``;
- ``04_table1``: ``table1_episodes.csv`` (one row per episode of every column),
  ``table1_training.csv``, ``table1_budget.csv`` and ``table1_run.json``
  (:class:`robustvla.eval.table1.Table1Run`) -> ``table1.md`` and ``table1.png``; and the render
  check's ``table1_render_check_episodes.csv`` with ``table1_render_check_run.json`` ->
  ``table1_render_check.md`` (:mod:`robustvla.eval.render_check`);
- ``05_backbones``: ``backbones_episodes.csv`` and ``backbones_sweep_episodes.csv`` (one row per
  episode), ``backbones_speed.json`` and ``backbones_run.json`` -> ``backbones.md``,
  ``fig3c_backbones.png`` and ``fig_pi0_vs_fast.png``;
- ``06_openvla_table``: ``openvla_table_episodes.csv`` and ``openvla_table_run.json`` ->
  ``openvla_table.md``, ``table7_openvla.png`` and ``fig4a_openvla.png``; ``byovla_probe_queries.csv``
  (one row per region BYOVLA's probe scored) and ``byovla_probe_run.json`` -> ``byovla_probe.md`` and
  ``fig_byovla_probe.png``;
- ``07_robust_sweep``: ``robust_sweep_episodes.csv`` (one row per episode) and
  ``robust_sweep_run.json`` -> ``robust_sweep.md`` and ``fig_robust_sweep.png``;
- ``08_mixed``: ``mixed_episodes.csv`` (one row per episode) and ``mixed_run.json`` (how it was
  made) -> ``mixed.md`` and ``fig4c_mixed.png``;
- ``09_action_eps``: ``action_eps_episodes.csv`` (one row per episode), ``action_eps_losses.csv``
  (one held-out loss per model) and ``action_eps_run.json`` -> ``action_eps.md`` and
  ``fig_loss_success.png``;
- ``10_ucb_ablation``: ``ucb_ablation_episodes.csv`` (one row per episode) and
  ``ucb_ablation_run.json`` -> ``ucb_ablation.md`` and ``fig_ucb_ablation.png``;
- ``11_inference_speed``: ``inference_speed.json`` (every timed query and episode) ->
  ``inference_speed.md`` and ``fig4b_inference_speed.png``;
- ``12_pi0_vs_byovla``: ``pi0_vs_byovla_episodes.csv`` (Table 1's rows of the two columns) and
  ``pi0_vs_byovla_run.json`` -> ``pi0_vs_byovla.md`` and ``fig3b_pi0_vs_byovla.png``;
- ``13_fr5``: ``fr5_episodes.csv`` (one row per trial) and ``fr5_run.json`` -> ``fr5.md`` and ``fig5_fr5.png``;
  with the twin's RobustVLA bundle under ``runs/``, ``fig_fr5_training_loss.png``;
- ``14_fr5_scaling``: ``fr5_scaling_episodes.csv`` (one row per trial) and ``fr5_scaling_run.json`` ->
  ``fr5_scaling.md`` and ``fig6_fr5_scaling.png``;
- ``15_libero_long``: ``libero_long_episodes.csv`` (one row per episode) and ``libero_long_run.json``
  -> ``libero_long.md`` and ``fig_long.png``.

``00_quickstart`` and ``01_perturbations`` draw from the simulator itself and have no committed
data: a rebuild skips them and says so.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from robustvla.eval.action_eps import EPS_CSV, EPS_LOSSES, EPS_RUN
from robustvla.eval.byovla_probe import PROBE_CSV, PROBE_RUN
from robustvla.eval.mixed import MIXED_COLUMNS, PAPER_GAIN, mixed_markdown, mixed_statistics
from robustvla.eval.noise_sweep import EXPERT_LABEL, noise_sweep_markdown, noise_sweep_table
from robustvla.eval.table1 import Table1Run, write_table1_report
from robustvla.plots import mixed_figure, noise_sweep_figure
from robustvla.plots.training import training_dynamics_figure
from robustvla.profiles import Profile, get_profile

NOISE_SWEEP_CSV, NOISE_SWEEP_EPISODES_CSV, NOISE_SWEEP_RUN = "fig3a_noise_sweep.csv", "fig3a_noise_sweep_episodes.csv", "fig3a_noise_sweep_run.json"
NEEDS_SIMULATOR = {"00_quickstart": "records a live episode", "01_perturbations": "renders live scenes"}


def write_noise_sweep_figure(df: pd.DataFrame, out_dir: Path, profile: str | Profile) -> Path:
    """Fig. 3a (``fig3a_noise_sweep.png``) from a sweep's results table (one row per cell)."""
    prof = get_profile(profile)
    if "label" in df:  # the notebook names each policy (pi0, the other backbones, the expert)
        labels = dict(zip(df["policy"], df["label"].fillna(df["policy"])))
    else:
        labels = {p: ("pi0 (ours, CPU)" if p != "expert" else EXPERT_LABEL) for p in dict.fromkeys(df["policy"])}
    title = f"Success vs noise level: {prof.suite} tasks {list(prof.tasks)}, {int(df['episodes'].max())} episodes per cell, profile {prof.name}"
    path = Path(out_dir) / "fig3a_noise_sweep.png"
    noise_sweep_figure(df, labels=labels, title=title).savefig(path, dpi=120)
    return path


def write_noise_sweep_report(cells: pd.DataFrame, episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """Fig. 3a and ``noise_sweep.md`` (:func:`robustvla.eval.noise_sweep.noise_sweep_markdown`) from
    the sweep's cells (``fig3a_noise_sweep.csv``) and episodes (``fig3a_noise_sweep_episodes.csv``),
    saved beside them with ``made`` (command, machine, cost) in ``fig3a_noise_sweep_run.json``."""
    prof = get_profile(profile)
    out_dir = Path(out_dir)
    cells.to_csv(out_dir / NOISE_SWEEP_CSV, index=False)
    _save_episodes(out_dir, episodes, made, NOISE_SWEEP_EPISODES_CSV, NOISE_SWEEP_RUN)
    md = out_dir / "noise_sweep.md"
    md.write_text(noise_sweep_markdown(noise_sweep_table(cells), {**made, "profile": prof.name}))
    return [md, write_noise_sweep_figure(cells, out_dir, prof)]


DYNAMICS_RUN = "training_dynamics_run.json"


def write_training_dynamics_report(histories: dict[str, pd.DataFrame], out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """Fig. 12 (``fig12_training_dynamics.png``, smoothed over 1/50 of the longest run) and
    ``training_dynamics.md`` from each run's metrics by step, with ``made`` (command, machine,
    runs) in ``training_dynamics_run.json``.

    The metrics a rebuild reads are saved beside them as ``training_dynamics_<method>_seed<seed>.csv``,
    except where ``out_dir/runs`` holds the run's bundle with the same metrics
    (:func:`~robustvla.robust.history.bundle_history`): then the page rests on the bundle and no
    copy is written (a stale one is removed). Each history's column order is kept in the json."""
    from robustvla.robust.dynamics import dynamics_markdown, dynamics_summary

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    sources = {}
    for key, h in histories.items():
        csv, bundle = out_dir / f"training_dynamics_{key}.csv", _bundle_with(out_dir, h)
        if bundle is None:
            h.to_csv(csv)
        else:
            csv.unlink(missing_ok=True)
        sources[key] = {"columns": list(h.columns), "bundle": None if bundle is None else bundle.relative_to(out_dir).as_posix()}
    made = {**made, "order": list(histories), "histories": sources}  # the figure draws the first method's arms: the rebuild keeps the order
    (out_dir / DYNAMICS_RUN).write_text(json.dumps(made, indent=1, sort_keys=True) + "\n")
    last = max((int(h.index.max()) for h in histories.values() if len(h)), default=1)
    fig = out_dir / "fig12_training_dynamics.png"
    training_dynamics_figure(histories, smooth=max(1, last // 50)).savefig(fig, dpi=120)
    md = out_dir / "training_dynamics.md"
    md.write_text(dynamics_markdown(dynamics_summary(histories), prof.name, made.get("command", "?"), made.get("machine", "?"), made.get("runs")))
    _append_cost(md, made)
    return [md, fig]


def _bundle_with(out_dir: Path, history: pd.DataFrame) -> Path | None:
    """The bundle under ``out_dir/runs`` of the run ``history`` came from (``attrs["run"]``), if
    its metrics are ``history``'s (to the last digits a CSV round trip keeps), or the bundle a
    rebuild read ``history`` from (``attrs["bundle"]``)."""
    from robustvla.robust.history import bundle_history
    from robustvla.track.bundles import find_bundle

    if history.attrs.get("bundle") is not None:  # read from that bundle (a rebuild): its metrics, not reread
        return Path(history.attrs["bundle"])
    run = history.attrs.get("run")
    bundle = find_bundle(out_dir / "runs", run) if run else None
    if bundle is None:
        return None
    b = bundle_history(bundle)
    same = sorted(b.columns) == sorted(history.columns) and b.index.equals(history.index) and np.allclose(
        b[history.columns].to_numpy(float), history.to_numpy(float), rtol=1e-9, atol=0, equal_nan=True)
    return bundle if same else None


def _rebuild_noise_sweep(out_dir: Path, prof: Profile) -> list[Path]:
    csv = out_dir / NOISE_SWEEP_CSV
    if not csv.exists():
        return []
    if not (out_dir / NOISE_SWEEP_RUN).exists():  # a sweep committed before its report existed: the figure only
        return [write_noise_sweep_figure(read_committed_csv(csv), out_dir, prof)]
    return _rebuild_episodes(out_dir, prof, NOISE_SWEEP_EPISODES_CSV, NOISE_SWEEP_RUN,
                             lambda episodes, d, p, made: write_noise_sweep_report(read_committed_csv(csv), episodes, d, p, made))


def _rebuild_training_dynamics(out_dir: Path, prof: Profile) -> list[Path]:
    from robustvla.robust.history import bundle_history

    if not (out_dir / DYNAMICS_RUN).exists():
        return []
    made = json.loads((out_dir / DYNAMICS_RUN).read_text())
    csvs = {f.stem.removeprefix("training_dynamics_"): f for f in sorted(out_dir.glob("training_dynamics_*.csv"))}
    sources = made.get("histories", {})
    order = [k for k in made.get("order", []) if k in csvs or k in sources]  # as made (a report from before the order was kept: sorted)
    histories = {}
    for key in [*order, *(k for k in csvs if k not in order)]:
        src = sources.get(key, {})
        if key in csvs:
            h = read_committed_csv(csvs[key], index_col=0)
        elif src.get("bundle") and (out_dir / src["bundle"]).is_dir():
            h = bundle_history(out_dir / src["bundle"])[src["columns"]]
            h.attrs["bundle"] = out_dir / src["bundle"]
        else:
            raise FileNotFoundError(f"{out_dir}: the metrics of {key} are neither in training_dynamics_{key}.csv nor in its bundle {src.get('bundle')!r}")
        h.attrs["run"] = made.get("runs", {}).get(key)
        histories[key] = h
    if not histories:
        return []
    made = {k: v for k, v in made.items() if k not in ("order", "histories")}
    return write_training_dynamics_report(histories, out_dir, prof, made)


def _rebuild_table1(out_dir: Path, prof: Profile) -> list[Path]:
    if not (out_dir / f"{Table1Run.stem}_run.json").exists():
        return []
    report = write_table1_report(Table1Run.load(out_dir), out_dir)
    return [report, report.with_suffix(".png"), *_rebuild_episodes(out_dir, prof, RENDER_CHECK_CSV, RENDER_CHECK_RUN, write_render_check_report)]


RENDER_CHECK_CSV, RENDER_CHECK_RUN = "table1_render_check_episodes.csv", "table1_render_check_run.json"


def write_render_check_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """``table1_render_check.md`` from one row per episode of both scenes
    (:func:`robustvla.eval.render_check.render_check_episodes`), saved beside it with ``made``
    (policy label, command, machine)."""
    from robustvla.eval.render_check import render_check_markdown, render_check_table

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, RENDER_CHECK_CSV, RENDER_CHECK_RUN)
    md = out_dir / "table1_render_check.md"
    md.write_text(render_check_markdown(render_check_table(episodes), made.get("policy", "?"), prof.name, made.get("command", "?"), made.get("machine", "?")))
    return [md]


MIXED_CSV, MIXED_RUN = "mixed_episodes.csv", "mixed_run.json"


def _append_cost(md: Path, made: dict) -> None:
    """The "Cost of this run" section (:func:`robustvla.eval.costs.cost_markdown`) at the end of a
    report whose ``made`` has a cost record (runs before it have none: nothing is added)."""
    from robustvla.eval.costs import cost_markdown

    lines = cost_markdown(made.get("cost"))
    if lines:
        md.write_text(md.read_text().rstrip("\n") + "\n" + "\n".join(lines) + "\n")


def _write_page(out_dir: Path, made: dict, page: str, text: str, figure_name: str, figure) -> list[Path]:
    """A report's page ``page`` (``text``, then its cost section) and ``figure`` saved as
    ``figure_name``, both in ``out_dir``: [page, figure]."""
    md = out_dir / page
    md.write_text(text)
    _append_cost(md, made)
    fig = out_dir / figure_name
    figure.savefig(fig, dpi=120)
    return [md, fig]


def read_committed_csv(path: Path, **kwargs) -> pd.DataFrame:
    """A report's committed table, its floats read back exactly (pandas' default parser can move
    the last digit, and a rebuild that saved the table again would then rewrite committed data)."""
    return pd.read_csv(path, float_precision="round_trip", **kwargs)


def _save_episodes(out_dir: Path, episodes: pd.DataFrame, made: dict, csv: str, run: str, sort_keys: bool = True) -> None:
    """A report's data: one row per episode (``csv``) and how it was made (``run``, JSON). A token
    head's counters are written as integers, empty where a policy has none, so that a rebuild
    (which reads them back as floats) writes the same bytes."""
    from robustvla.eval.robust_sweep import DECODE_COLUMNS

    episodes.astype({c: "Int64" for c in DECODE_COLUMNS if c in episodes}).to_csv(out_dir / csv, index=False)
    (out_dir / run).write_text(json.dumps(made, indent=1, sort_keys=sort_keys) + "\n")


def _rebuild_episodes(out_dir: Path, prof: Profile, csv: str, run: str, write) -> list[Path]:
    """``write(episodes, out_dir, prof, made)`` from the committed ``csv`` and ``run``; [] without them."""
    if not (out_dir / csv).exists() or not (out_dir / run).exists():
        return []
    return write(read_committed_csv(out_dir / csv), out_dir, prof, json.loads((out_dir / run).read_text()))


def write_mixed_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """Fig. 4c (``fig4c_mixed.png``) and ``mixed.md`` from one row per episode, which is saved
    beside them (``mixed_episodes.csv``) with ``made`` (command, machine) in ``mixed_run.json``."""
    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, MIXED_CSV, MIXED_RUN)
    control = made.get("control", MIXED_COLUMNS[0])
    stats = mixed_statistics(episodes, control)
    return _write_page(out_dir, made, "mixed.md", mixed_markdown(stats, prof, made.get("command", "?"), made.get("machine", "?"), control), "fig4c_mixed.png",
                       mixed_figure(stats, control, paper_gain=PAPER_GAIN, title=f"Mixed perturbations: {prof.suite} tasks {list(prof.tasks)}, profile {prof.name}"))


def _rebuild_mixed(out_dir: Path, prof: Profile) -> list[Path]:
    return _rebuild_episodes(out_dir, prof, MIXED_CSV, MIXED_RUN, write_mixed_report)


ROBUST_SWEEP_CSV, ROBUST_SWEEP_RUN = "robust_sweep_episodes.csv", "robust_sweep_run.json"


def write_robust_sweep_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """The paper's ``fig:noise_level_robustness`` (``fig_robust_sweep.png``) and
    ``robust_sweep.md`` from one row per episode, saved beside them with ``made`` (command,
    machine, control and treated labels)."""
    from robustvla.eval.robust_sweep import ROBUST_SWEEP_COLUMNS, paired_gains, robust_sweep_markdown, robust_sweep_tests
    from robustvla.plots.robust_sweep import robust_sweep_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, ROBUST_SWEEP_CSV, ROBUST_SWEEP_RUN)
    control, treated = made.get("control", ROBUST_SWEEP_COLUMNS[0]), made.get("treated", ROBUST_SWEEP_COLUMNS[1])
    gains = paired_gains(episodes, control, treated)
    tests = robust_sweep_tests(episodes, control, treated)
    return _write_page(out_dir, made, "robust_sweep.md", robust_sweep_markdown(gains, tests, prof, made.get("command", "?"), made.get("machine", "?"), control, treated),
                       "fig_robust_sweep.png", robust_sweep_figure(gains, control, treated, title=f"{control} vs {treated} under varying noise: {prof.suite} tasks {list(prof.tasks)}, profile {prof.name}"))


def _rebuild_robust_sweep(out_dir: Path, prof: Profile) -> list[Path]:
    return _rebuild_episodes(out_dir, prof, ROBUST_SWEEP_CSV, ROBUST_SWEEP_RUN, write_robust_sweep_report)




def write_action_eps_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict, losses: pd.DataFrame | None = None) -> list[Path]:
    """``tab:epsilon_ablation`` and ``fig:loss_success`` (``action_eps.md``,
    ``fig_loss_success.png``) from one row per episode and one held-out loss per model
    (``losses``; read from ``action_eps_losses.csv`` when None), all saved beside them."""
    from robustvla.eval.action_eps import eps_markdown, eps_points, eps_success_table, eps_versus_control, loss_success_correlation
    from robustvla.plots.action_eps import loss_success_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    losses = read_committed_csv(out_dir / EPS_LOSSES) if losses is None else losses
    _save_episodes(out_dir, episodes, made, EPS_CSV, EPS_RUN)
    losses.to_csv(out_dir / EPS_LOSSES, index=False)
    success = eps_success_table(episodes)
    points = eps_points(success, losses)
    corr = loss_success_correlation(points)
    return _write_page(out_dir, made, "action_eps.md", eps_markdown(success, points, corr, prof, made, eps_versus_control(episodes)), "fig_loss_success.png",
                       loss_success_figure(points, corr, title=f"Loss vs action success: {prof.suite} tasks {list(prof.tasks)}, profile {prof.name}"))


def _rebuild_action_eps(out_dir: Path, prof: Profile) -> list[Path]:
    if not (out_dir / EPS_LOSSES).exists():
        return []
    return _rebuild_episodes(out_dir, prof, EPS_CSV, EPS_RUN, write_action_eps_report)


UCB_CSV, UCB_RUN = "ucb_ablation_episodes.csv", "ucb_ablation_run.json"


def write_ucb_ablation_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """``tab:ucb_ablation`` (``ucb_ablation.md``, ``fig_ucb_ablation.png``) from one row per
    episode, saved beside them with ``made``."""
    from robustvla.eval.ucb_ablation import paper_value, ucb_markdown, ucb_success_table, ucb_versus_robust
    from robustvla.plots.ucb_ablation import ucb_ablation_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, UCB_CSV, UCB_RUN)
    success = ucb_success_table(episodes)
    return _write_page(out_dir, made, "ucb_ablation.md", ucb_markdown(success, ucb_versus_robust(episodes), prof, made), "fig_ucb_ablation.png",
                       ucb_ablation_figure(success, paper_value, title=f"UCB ablation: {prof.suite} tasks {list(prof.tasks)}, profile {prof.name}"))


def _rebuild_ucb_ablation(out_dir: Path, prof: Profile) -> list[Path]:
    return _rebuild_episodes(out_dir, prof, UCB_CSV, UCB_RUN, write_ucb_ablation_report)


BACKBONES_CSV, BACKBONES_SWEEP_CSV, BACKBONES_SPEED, BACKBONES_RUN = "backbones_episodes.csv", "backbones_sweep_episodes.csv", "backbones_speed.json", "backbones_run.json"


def write_backbones_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict, sweep: pd.DataFrame | None = None, speed: dict | None = None) -> list[Path]:
    """Fig. 3c (``fig3c_backbones.png``), the pi0 against pi0-FAST noise-level figure
    (``fig_pi0_vs_fast.png``) and ``backbones.md`` from one row per episode of the 17-row cells
    and of the level sweep, and the inference timing; all saved beside them (the sweep and the
    timing read from there when None)."""
    from robustvla.eval.backbones import backbone_summary, backbones_markdown, decode_counts, fast_trend_tests
    from robustvla.eval.robust_sweep import paired_gains
    from robustvla.eval.table1 import paired_table_from_episodes
    from robustvla.plots.backbones import backbones_figure
    from robustvla.plots.robust_sweep import robust_sweep_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    sweep = read_committed_csv(out_dir / BACKBONES_SWEEP_CSV) if sweep is None and (out_dir / BACKBONES_SWEEP_CSV).exists() else sweep
    speed = json.loads((out_dir / BACKBONES_SPEED).read_text()) if speed is None and (out_dir / BACKBONES_SPEED).exists() else speed
    _save_episodes(out_dir, episodes, made, BACKBONES_CSV, BACKBONES_RUN)
    if sweep is not None:
        sweep.to_csv(out_dir / BACKBONES_SWEEP_CSV, index=False)
    if speed is not None:
        (out_dir / BACKBONES_SPEED).write_text(json.dumps(speed, indent=1, default=str) + "\n")
    summary = backbone_summary(episodes)
    labelled = episodes.assign(success=episodes.outcome == "success")
    versus = {b: paired_table_from_episodes(labelled, "pi0", b) for b in summary.policy if b != "pi0" and "pi0" in set(summary.policy)}
    gains = paired_gains(sweep, "pi0-FAST", "pi0", paper=None) if sweep is not None and {"pi0", "pi0-FAST"} <= set(sweep.policy) else None
    md = out_dir / "backbones.md"
    # the sweep's clean cells are the 17-row set's own: counted once
    decodes = pd.concat([decode_counts(episodes), *([decode_counts(sweep)] if sweep is not None else [])], ignore_index=True).drop_duplicates(["policy", "task", "perturbation"])
    trend = fast_trend_tests(sweep) if gains is not None and len(gains) else None
    md.write_text(backbones_markdown(summary, versus, gains, speed, {**made, "profile": prof.name}, decodes, trend))
    _append_cost(md, made)
    paths = [md, out_dir / "fig3c_backbones.png"]
    backbones_figure(summary, title=f"Backbones: {prof.suite} tasks {list(prof.tasks)}, profile {prof.name}").savefig(paths[-1], dpi=120)
    if gains is not None and len(gains):
        paths.append(out_dir / "fig_pi0_vs_fast.png")
        robust_sweep_figure(gains, "pi0-FAST", "pi0", title=f"pi0 vs pi0-FAST under varying noise: profile {prof.name}").savefig(paths[-1], dpi=120)
    return paths


def _rebuild_backbones(out_dir: Path, prof: Profile) -> list[Path]:
    return _rebuild_episodes(out_dir, prof, BACKBONES_CSV, BACKBONES_RUN, write_backbones_report)


OPENVLA_CSV, OPENVLA_RUN = "openvla_table_episodes.csv", "openvla_table_run.json"


def write_openvla_table_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """Table 7 (``openvla_table.md``, ``table7_openvla.png``) and Fig. 4a (``fig4a_openvla.png``):
    OpenVLA-style against RobustVLA(OpenVLA-style) and against BYOVLA(OpenVLA-style) (clean and the
    visual rows only) in Table 1's paired format, read against the paper's Table 7
    (:func:`robustvla.eval.openvla_table.openvla_verdict`), from one row per episode saved beside them."""
    from robustvla.eval.backbones import BYOVLA_ROWS_MODALITIES, OPENVLA_COLUMNS, backbone_summary, byovla_rows
    from robustvla.eval.openvla_table import openvla_verdict
    from robustvla.eval.table1 import paired_table_from_episodes, table1_markdown
    from robustvla.plots.backbones import backbones_figure
    from robustvla.plots.versus import versus_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, OPENVLA_CSV, OPENVLA_RUN)
    labelled = episodes.assign(success=episodes.outcome == "success")
    control, byovla, robust = OPENVLA_COLUMNS
    lines = ["# OpenVLA-style with BYOVLA and RobustVLA (paper Table 7, Fig. 4a)", "",
             f"Profile `{prof.name}`: {prof.suite} tasks {list(prof.tasks)}, paired episodes (the same init state and seed for every column). "
             f"RobustVLA(OpenVLA-style) is a fine-tune of the OpenVLA-style baseline under Table 1's protocol (the output term: the one-bin search); "
             f"the control is the same baseline fine-tuned with the clean objective. BYOVLA edits the images, so on this backbone it is evaluated on clean and "
             f"the {' and '.join(BYOVLA_ROWS_MODALITIES)} rows only. Made by `{made.get('command', '?')}` on {made.get('machine', '?')}.", ""]
    lines += openvla_verdict(labelled, OPENVLA_COLUMNS, byovla_rows(prof))
    tables = {}
    for other in (robust, byovla):
        if other in set(episodes.policy) and control in set(episodes.policy):
            tables[other] = paired_table_from_episodes(labelled, control, other)
            lines += [f"## {control} against {other}", "", table1_markdown(tables[other], control, other), ""]
    md = out_dir / "openvla_table.md"
    md.write_text("\n".join(lines))
    _append_cost(md, made)
    paths = [md]
    if robust in tables:
        paths.append(out_dir / "table7_openvla.png")
        versus_figure(tables[robust], control, robust, title=f"Table 7: {control} vs {robust}, profile {prof.name}").savefig(paths[-1], dpi=120)
    order = [c for c in OPENVLA_COLUMNS if c in set(labelled.policy)]
    summary = backbone_summary(labelled[labelled.policy.isin(order)]).set_index("policy").loc[order].reset_index()
    paths.append(out_dir / "fig4a_openvla.png")
    backbones_figure(summary, title=f"Fig. 4a: the OpenVLA-style backbone, profile {prof.name} (BYOVLA: clean and the visual rows)").savefig(paths[-1], dpi=120)
    return paths


def write_byovla_probe_report(rows: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """``byovla_probe.md`` and ``fig_byovla_probe.png``: what BYOVLA's probe found per backbone in
    clean episodes (:mod:`robustvla.eval.byovla_probe`), from one row per probed region saved beside them."""
    from robustvla.baselines.byovla import BYOVLAConfig
    from robustvla.eval.byovla_probe import probe_markdown, probe_summary
    from robustvla.plots.byovla_probe import probe_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, rows, made, PROBE_CSV, PROBE_RUN)
    md = out_dir / "byovla_probe.md"
    md.write_text(probe_markdown(probe_summary(rows), made) + "\n![BYOVLA's probe per backbone](fig_byovla_probe.png)\n")
    fig = out_dir / "fig_byovla_probe.png"
    probe_figure(rows, made.get("threshold", BYOVLAConfig().threshold),
                 title=f"BYOVLA's probe in clean episodes: {prof.suite} tasks {made.get('tasks', list(prof.tasks))}, profile {prof.name}").savefig(fig, dpi=120)
    return [md, fig]


def _rebuild_openvla_table(out_dir: Path, prof: Profile) -> list[Path]:
    return (_rebuild_episodes(out_dir, prof, OPENVLA_CSV, OPENVLA_RUN, write_openvla_table_report)
            + _rebuild_episodes(out_dir, prof, PROBE_CSV, PROBE_RUN, write_byovla_probe_report))


FR5_CSV, FR5_RUN = "fr5_episodes.csv", "fr5_run.json"


def write_fr5_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """Fig. 5 (``fig5_fr5.png``) and ``fr5.md`` from one row per FR5 trial, saved beside them;
    and the paper's ``fig:realworld_loss`` (``fig_fr5_training_loss.png``), the twin's RobustVLA
    training losses, where its run's metrics can be read (:func:`_run_history`)."""
    from robustvla.eval.fr5_eval import FR5_COLUMNS, fr5_markdown, fr5_statistics
    from robustvla.plots.fr5 import fr5_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, FR5_CSV, FR5_RUN)
    control = made.get("control", FR5_COLUMNS[0])
    stats = fr5_statistics(episodes, control)
    md = out_dir / "fr5.md"
    paths = [md, out_dir / "fig5_fr5.png"]
    fr5_figure(stats, title=f"FR5 twin: tasks {list(prof.fr5_tasks)}, profile {prof.name}").savefig(paths[1], dpi=120)
    spec = made.get("policies", {}).get("RobustVLA", "")
    history = _run_history(out_dir, spec.removeprefix("mlflow:")) if spec.startswith("mlflow:") else None
    loss = _fr5_loss_section(history, spec, out_dir, prof.name, paths)
    md.write_text(fr5_markdown(stats, {**made, "profile": prof.name}, control).rstrip("\n") + "\n\n" + "\n".join(loss) + "\n")
    _append_cost(md, made)
    return paths


def _run_history(out_dir: Path, run_id: str) -> pd.DataFrame | None:
    """A training run's metrics by step: from its committed bundle under ``out_dir/runs``, else
    from the MLflow store; None when neither holds the run."""
    from robustvla.robust.history import bundle_history, metric_history
    from robustvla.track.bundles import find_bundle

    bundle = find_bundle(out_dir / "runs", run_id)
    if bundle is not None:
        return bundle_history(bundle)
    try:
        return metric_history(run_id)
    except LookupError:
        return None


def _fr5_loss_section(history: pd.DataFrame | None, spec: str, out_dir: Path, profile: str, paths: list[Path]) -> list[str]:
    """The twin's RobustVLA training losses (paper ``fig:realworld_loss``): the figure (appended
    to ``paths``) and the last 1,000-step block of each component, or why there is none."""
    from robustvla.plots.training import training_dynamics_figure
    from robustvla.robust.dynamics import dynamics_summary

    lines = ["## Training losses of the twin's RobustVLA (paper fig:realworld_loss)", ""]
    if history is None or history.empty:
        return lines + [f"Not drawn: neither a bundle under `runs/` nor this machine's MLflow store holds the metrics of `{spec or 'RobustVLA'}`."]
    key = "robustvla_seed0"
    paths.append(out_dir / "fig_fr5_training_loss.png")
    fig = training_dynamics_figure({key: history}, smooth=max(1, int(history.index.max()) // 50))
    fig.suptitle(f"FR5 twin, RobustVLA fine-tune ({spec}), profile {profile}", fontsize=9)
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=120)
    r = dynamics_summary({key: history}).iloc[0]
    fmt = lambda v: "-" if pd.isna(v) else f"{v:.3f}"  # noqa: E731
    pct = lambda v: "-" if pd.isna(v) else f"{100 * v:.1f}%"  # noqa: E731
    shares = r[[c for c in r.index if c.startswith("share_")]].dropna().sort_values(ascending=False)
    top = [f"{arm.removeprefix('share_')} {pct(v)}" for arm, v in shares.head(3).items()]
    arms = f" UCB's most-pulled arms: {', '.join(top)} of the pulls." if top else ""
    return lines + [f"![the twin's RobustVLA: component losses, arm shares and arm gaps]({paths[-1].name})", "",
                    f"{int(r['steps']):,} steps; over the last 1,000: L_clean {fmt(r['clean_last'])} ({pct(r['clean_change'])} from the block before), "
                    f"L_in {fmt(r['in_last'])} ({pct(r['in_change'])}), L_out {fmt(r['out_last'])} ({pct(r['out_change'])}).{arms} "
                    "The paper's curves are smooth and stable; a block-to-block change under 5% is Table 1's budget check."]


FR5_SCALING_CSV, FR5_SCALING_RUN = "fr5_scaling_episodes.csv", "fr5_scaling_run.json"


def write_fr5_scaling_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """Fig. 6 (``fig6_fr5_scaling.png``) and ``fr5_scaling.md`` from one row per trial
    (:func:`robustvla.eval.fr5_scaling.scaling_rows`), saved beside them with ``made``."""
    from robustvla.eval.fr5_scaling import scaling_markdown, scaling_statistics
    from robustvla.plots.fr5 import fr5_scaling_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, FR5_SCALING_CSV, FR5_SCALING_RUN)
    stats = scaling_statistics(episodes)
    return _write_page(out_dir, made, "fr5_scaling.md", scaling_markdown(stats, {**made, "profile": prof.name}), "fig6_fr5_scaling.png",
                       fr5_scaling_figure(stats, title=f"FR5 twin, task {made.get('task', '?')}: more demonstrations, profile {prof.name}"))


def _rebuild_fr5_scaling(out_dir: Path, prof: Profile) -> list[Path]:
    return _rebuild_episodes(out_dir, prof, FR5_SCALING_CSV, FR5_SCALING_RUN, write_fr5_scaling_report)


def _rebuild_fr5(out_dir: Path, prof: Profile) -> list[Path]:
    return _rebuild_episodes(out_dir, prof, FR5_CSV, FR5_RUN, write_fr5_report)


LONG_CSV, LONG_RUN = "libero_long_episodes.csv", "libero_long_run.json"


def write_libero_long_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict) -> list[Path]:
    """The paper's ``fig:long`` (``fig_long.png``) and ``libero_long.md`` from one row per episode
    (:func:`robustvla.eval.libero_long.long_rows`), saved beside them with ``made``."""
    from robustvla.eval.libero_long import LONG_COLUMNS, long_gains, long_markdown, long_rates
    from robustvla.plots.libero_long import long_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, LONG_CSV, LONG_RUN)
    control, robust = made.get("control", LONG_COLUMNS[0]), made.get("robust", LONG_COLUMNS[1])
    return _write_page(out_dir, made, "libero_long.md", long_markdown(episodes, {**made, "profile": prof.name}, control, robust), "fig_long.png",
                       long_figure(long_rates(episodes), long_gains(episodes, control, robust),
                                   title=f"LIBERO-long: {made.get('suite', prof.long_suite)} tasks {made.get('tasks', list(prof.long_tasks))}, profile {prof.name}"))


def _rebuild_libero_long(out_dir: Path, prof: Profile) -> list[Path]:
    return _rebuild_episodes(out_dir, prof, LONG_CSV, LONG_RUN, write_libero_long_report)


VERSUS_CSV, VERSUS_RUN = "pi0_vs_byovla_episodes.csv", "pi0_vs_byovla_run.json"


def write_versus_report(episodes: pd.DataFrame, out_dir: Path, profile: str | Profile, made: dict, a: str = "pi0", b: str = "BYOVLA") -> list[Path]:
    """Fig. 3b (``fig3b_pi0_vs_byovla.png``) and ``pi0_vs_byovla.md`` from Table 1's episode rows
    of columns ``a`` and ``b``, saved beside them with ``made`` (command, machine, episodes)."""
    from robustvla.eval.table1 import paired_table_from_episodes
    from robustvla.eval.versus import versus_markdown
    from robustvla.plots.versus import versus_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    _save_episodes(out_dir, episodes, made, VERSUS_CSV, VERSUS_RUN, sort_keys=False)  # key order kept: the report lists the columns in it
    table = paired_table_from_episodes(episodes.assign(success=episodes.outcome == "success"), a, b)
    md = out_dir / "pi0_vs_byovla.md"
    md.write_text(versus_markdown(table, a, b, prof.name, made.get("command", "?"), made.get("machine", "?"), made.get("episodes", {})))
    fig = out_dir / "fig3b_pi0_vs_byovla.png"
    versus_figure(table, a, b, title=f"{a} vs {b}: {prof.suite} tasks {list(prof.tasks)}, profile {prof.name}").savefig(fig, dpi=120)
    return [md, fig]


def _rebuild_versus(out_dir: Path, prof: Profile) -> list[Path]:
    return _rebuild_episodes(out_dir, prof, VERSUS_CSV, VERSUS_RUN, write_versus_report)


def write_inference_speed_report(report: dict, out_dir: Path, profile: str | Profile) -> list[Path]:
    """Fig. 4b (``fig4b_inference_speed.png``) and ``inference_speed.md`` from the timing report
    (:func:`robustvla.eval.inference_speed.measure_inference_speed`), saved beside them as JSON."""
    from robustvla.eval.inference_speed import to_markdown
    from robustvla.plots.inference import inference_speed_figure

    prof = get_profile(profile)
    out_dir = Path(out_dir)
    (out_dir / "inference_speed.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    md = out_dir / "inference_speed.md"
    md.write_text(f"Made by `{report.get('command', '?')}` on {report.get('machine', '?')}, one torch thread.\n\n" + to_markdown(report))
    fig = out_dir / "fig4b_inference_speed.png"
    inference_speed_figure(report, title=f"Inference time: {prof.suite} task {report['settings']['task']}, profile {prof.name}").savefig(fig, dpi=120)
    return [md, fig]


def _rebuild_inference_speed(out_dir: Path, prof: Profile) -> list[Path]:
    path = out_dir / "inference_speed.json"
    return write_inference_speed_report(json.loads(path.read_text()), out_dir, prof) if path.exists() else []


REBUILDERS = {"02_noise_sweep": _rebuild_noise_sweep, "03_training_dynamics": _rebuild_training_dynamics, "04_table1": _rebuild_table1, "05_backbones": _rebuild_backbones, "06_openvla_table": _rebuild_openvla_table, "07_robust_sweep": _rebuild_robust_sweep, "08_mixed": _rebuild_mixed, "09_action_eps": _rebuild_action_eps, "10_ucb_ablation": _rebuild_ucb_ablation,
              "11_inference_speed": _rebuild_inference_speed, "12_pi0_vs_byovla": _rebuild_versus, "13_fr5": _rebuild_fr5,
              "14_fr5_scaling": _rebuild_fr5_scaling, "15_libero_long": _rebuild_libero_long}


def rebuild_from_committed(profile: str | Profile, notebooks: list[str], reports_dir: str | Path | None = None, log=print) -> dict[str, list[Path]]:
    """Rebuild each notebook's reports and figures from its committed data, without simulation;
    ``log`` is told what each notebook rebuilt or why it was skipped. Returns the files written."""
    prof = get_profile(profile)
    out_dir = prof.report_dir(reports_dir)
    written = {}
    for nb in notebooks:
        if nb in NEEDS_SIMULATOR:
            log(f"{nb}: skipped ({NEEDS_SIMULATOR[nb]}: no committed data to rebuild from)")
            continue
        paths = REBUILDERS[nb](out_dir, prof)
        if paths:
            written[nb] = paths
            log(f"{nb}: rebuilt {', '.join(p.name for p in paths)}")
        else:
            log(f"{nb}: skipped (no committed data yet in {out_dir})")
    return written
