"""What ``robustvla reproduce`` would compute at a profile, found without computing anything.

Per notebook: the demonstration dataset (its folder), the training runs (MLflow runs matched on
their training arguments), the evaluation cells (episodes already stored), and an estimate of
what is missing in episodes, training steps and hours, from the rates measured on this
project's machine below. Nothing is simulated or trained: the plan reads folders and the MLflow
store (and copies a trained checkpoint's files to hash them, as evaluation keys do).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import mlflow

from robustvla import perturbations as P
from robustvla import pipeline
from robustvla.data.demos import MANIFEST
from robustvla.eval.archive import archive_dir, archived_episodes
from robustvla.eval.harness import BYOVLA_PREFIX, episode_outcome, results_dir, scan_episodes
from robustvla.eval.sweep import SweepConfig, build_cells, expand_perturbations, noise_sweep_config
from robustvla.eval.action_eps import EPS_LOSSES, committed_losses, eps_config, eps_model_kwargs, loss_settings
from robustvla.eval.ucb_ablation import ucb_config, ucb_model_kwargs
from robustvla.eval.backbones import BACKBONES, OPENVLA_COLUMNS, backbones_config, byovla_rows, fast_sweep_config
from robustvla.eval.byovla_probe import PROBE_CSV, committed_probe, probe_episodes_per_task, probe_settings
from robustvla.eval.mixed import mixed_config
from robustvla.eval.render_check import FULL_LABEL, render_check_configs
from robustvla.eval.robust_sweep import robust_sweep_config
from robustvla.eval.table1 import table1_columns, table1_config
from robustvla.profiles import PROJECT_ROOT, Profile, get_profile
from robustvla.robust.run_lookup import matching_runs, training_runs
from robustvla.track.mlflow_runs import RESUMABLE_STATUSES as UNFINISHED, origin_run_id

# Rates measured at profile cpu on a 2-core Xeon without GPU (this project's machine):
EVAL_EPISODES_PER_MIN = 16.0  # Table 1's cpu sweep, 2 workers, 4 envs each in lockstep: 1,440 episodes written 04:14-05:44 UTC (2026-12-20)
TRAIN_STEPS_PER_S = 6.0  # pi0 small at batch 64: 20,000 steps in 55.1 min (reports/cpu/baseline.md)
# A robust fine-tune step (every non-baseline method), in operation on the 2-core AMD EPYC: 0.76
# steps/s, the median of the 417 logging windows of 09's RobustVLA eps=0.015 fine-tune (interquartile
# 0.67-0.84; some windows shared the cores with test runs), 2026-12-24. Table 1's fine-tunes on a
# 2-core Xeon ran at 1.09 against 4.6 baseline steps/s, 4.2x (reports/cpu/table1.md); the baseline
# rate here is the Xeon's (2026-12-13), not re-measured on the EPYC.
ROBUST_TRAIN_STEPS_PER_S = 0.76
# BYOVLA episodes, measured on Table 1's cpu BYOVLA column (2026-12-20): 45 s of worker time per
# episode (192 steps on average; Fig. 4b's probe cost, 0.13 s per step, predicted 32 s), so
# 2 workers give about 2.6 episodes/min.
BYOVLA_EPISODES_PER_MIN = 2.6
# Full visuals and full rendering (the render check's full-scene cells): 33 s of worker time per
# episode on Table 1's cpu render check (120 episodes, 2026-12-20), about 3.6 episodes/min.
FULL_SCENE_EPISODES_PER_MIN = 3.6
UNTRAINED_BYOVLA = BYOVLA_PREFIX + "<untrained>"  # the plan's placeholder for BYOVLA around a policy not trained yet
# Scripted demos generated, rendered and written over the profile's 2 processes: 200 episodes
# (18,564 frames) in 21.4 min of wall time on a 2-core AMD EPYC (2026-12-23, 04_table1's build: the
# expert 5.6 min, rendering 10.5 min, writing the dataset the rest; a few tests ran beside it),
# about 9.3 episodes/min. One process on a 2-core Xeon @ 2.60 GHz took 39 min (2026-12-22).
DEMO_EPISODES_PER_MIN = 9.0
# The FR5 twin's demos are shorter and lighter: 100 episodes (7,254 frames) in about 3.5 min of
# wall time, generated, rendered and written, on the same EPYC (2026-12-24, 13_fr5's build: the
# expert 21 s, rendering 69 s), about 28 episodes/min.
FR5_DEMO_EPISODES_PER_MIN = 28.0
NOTEBOOK_OVERHEAD_MIN = 1.0  # building one env and rendering (00_quickstart, 01_perturbations)
# The token heads' costs as multiples of pi0's, measured side by side (benchmarks/backbone_costs.py,
# small, 128 px, the cpu visuals, one thread, random-init weights, on a 2-core AMD EPYC):
# - a baseline training step, on the cpu LIBERO demos (reports/cpu/backbone_costs.md, 2026-12-24).
#   pi0-FAST's step grows with the longest FAST sequence in a batch: 53 tokens on these demos, 22 on
#   the synthetic data of the first run (2026-12-23), which priced it at 1.30x. In operation (batch
#   64, two threads) its 20,000-step baseline ran at a median 3.35 steps/s against OpenVLA-style's
#   7.16: 2.14x OpenVLA-style's step, as in this run (4.37 / 2.01 steps/s = 2.17x);
# - a fixed-length evaluation episode, from the synthetic-data run (OpenVLA-style queries and renders
#   at every step; 2.61x again on the demos' run). On the demos' tokenizer a random-init pi0-FAST
#   may decode up to a 107-token limit (45 on the synthetic one) and cost 3.01x; trained weights end
#   at EOS, so the first run's 1.61x is kept.
# A robust fine-tune of OpenVLA-style (its exact bin search, pixel PGD through the same trunk), in
# operation: 5,000 steps in 108 min (0.77 steps/s, 06's RobustVLA(OpenVLA-style), 2026-12-24), as
# fast as pi0's robust step on the same machine; the other backbones' robust steps are priced at pi0's. BYOVLA around
# OpenVLA-style, in operation: 200 episodes in 71 min of wall time on 2 workers (06's column, clean
# and the 9 visual rows, 2026-12-24; 39.5 s of worker time per episode, 0.21 s per step against
# BYOVLA(pi0)'s 0.22), about 2.8 episodes/min; BYOVLA around another backbone is priced at
# BYOVLA(pi0)'s episode times that backbone's episode ratio.
# LIBERO-long (15_libero_long), estimated, not yet measured in operation: the scripted expert's
# libero_10 episodes are 201 steps on average on the cpu profile's four tasks (20 episodes, no
# rendering, 2026-12-24) against 93 on libero_spatial (18,564 frames in 200 demos), so its demos
# and episodes are priced at 2.2x a libero_spatial one's (a failed long episode runs to 520 steps, a spatial one to 280: 1.9x).
LONG_EPISODE_COST = 2.2
BACKBONE_TRAIN_STEP_COST = {"pi0": 1.0, "pi0_fast": 2.15, "openvla": 0.99}
ROBUST_TRAIN_STEPS_PER_S_BY_BACKBONE = {"openvla": 0.77}  # measured in operation (above); others: ROBUST_TRAIN_STEPS_PER_S
BYOVLA_EPISODES_PER_MIN_BY_BACKBONE = {"openvla": 2.8}  # measured in operation (above); others: byovla_rate()
BACKBONE_EPISODE_COST = {"pi0": 1.0, "pi0_fast": 1.61, "openvla": 2.57}


@dataclass
class Item:
    """One thing a notebook needs: what it is, what exists, and what is missing."""

    what: str
    found: str
    demos: int = 0  # demonstration episodes still to generate
    demos_per_min: float = DEMO_EPISODES_PER_MIN  # their rate (the FR5 twin's: FR5_DEMO_EPISODES_PER_MIN)
    steps: int = 0  # training steps still to run
    steps_per_s: float = TRAIN_STEPS_PER_S
    episodes: int = 0  # evaluation episodes still to run (BYOVLA's among them)
    minutes: float = 0.0  # fixed cost (env building, rendering)
    byovla_episodes: int = 0  # of ``episodes``, those of a BYOVLA policy (its probe makes them about 6x dearer)
    episodes_per_min: float = EVAL_EPISODES_PER_MIN  # the rate of the other episodes (the full scene's is lower)
    episode_cost: float = 1.0  # the other episodes' cost as a multiple of a pi0 episode's (BACKBONE_EPISODE_COST)
    byovla_per_min: float = BYOVLA_EPISODES_PER_MIN  # the rate of its BYOVLA episodes (byovla_rate)

    @property
    def hours(self) -> float:
        plain = self.episodes - self.byovla_episodes
        return (self.demos / self.demos_per_min + self.steps / self.steps_per_s / 60
                + self.episode_cost * plain / self.episodes_per_min + self.byovla_episodes / self.byovla_per_min + self.minutes) / 60


def byovla_rate(backbone: str = "pi0") -> float:
    """BYOVLA episodes/min around ``backbone``: measured in operation where
    :data:`BYOVLA_EPISODES_PER_MIN_BY_BACKBONE` has it, else BYOVLA(pi0)'s rate over the backbone's
    episode cost (:data:`BACKBONE_EPISODE_COST`)."""
    return BYOVLA_EPISODES_PER_MIN_BY_BACKBONE.get(backbone, BYOVLA_EPISODES_PER_MIN / BACKBONE_EPISODE_COST[backbone])


@dataclass
class NotebookPlan:
    notebook: str
    items: list[Item] = field(default_factory=list)


def _demos_item(prof: Profile) -> tuple[Item, Path]:
    path = pipeline.demos_path(prof)
    cfg = pipeline.demo_config(prof)
    wanted = cfg.episodes * len(cfg.tasks)
    if (path / MANIFEST).exists():
        return Item(f"demos {path.name}", "complete"), path
    staged = len(list((path.parent / f"{path.name}.staging" / "trajectories").glob("*.npz")))
    return Item(f"demos {path.name}", f"{staged}/{wanted} episodes staged" if staged else "missing", demos=wanted - min(staged, wanted)), path


def _train_runs(prof: Profile) -> list:
    return training_runs(prof.name)


def _steps_done(run) -> int:
    hist = mlflow.MlflowClient().get_metric_history(run.info.run_id, "train/loss")
    return max((m.step for m in hist), default=0)


def _train_rate(method: str, policy: str) -> float:
    """Training steps/s of ``method`` on ``policy``: a baseline step at its backbone's measured
    cost (:data:`BACKBONE_TRAIN_STEP_COST`), every robust method at its backbone's measured robust
    rate (:data:`ROBUST_TRAIN_STEPS_PER_S_BY_BACKBONE`), else at pi0's."""
    if method == "baseline":
        return TRAIN_STEPS_PER_S / BACKBONE_TRAIN_STEP_COST.get(policy, 1.0)
    return ROBUST_TRAIN_STEPS_PER_S_BY_BACKBONE.get(policy, ROBUST_TRAIN_STEPS_PER_S)


def _train_item(label: str, args, runs: list, method_kwargs: dict | None = None) -> tuple[Item, str | None]:
    """The run whose training arguments are ``args`` and whose method has the hyperparameters
    ``method_kwargs`` resolves to (finished, else the newest unfinished), matched without the
    demonstrations (:func:`robustvla.robust.run_lookup.matching_runs`): the FR5 baseline is not
    the LIBERO one, and a committed run on another machine's demonstrations of the same config
    counts, as the pipeline reuses it (``pipeline.REUSE_IMPORTED``)."""
    matching = matching_runs(args, runs, method_kwargs)
    rate = _train_rate(args.method, args.policy)
    what = f"train {label} ({args.method}, {args.steps:,} steps)"
    done = [r for r in matching if r.info.status == "FINISHED"]
    if done:
        return Item(what, f"finished: MLflow run {done[0].info.run_id}"), f"mlflow:{origin_run_id(done[0])}"
    partial = [r for r in matching if r.info.status in UNFINISHED]
    if partial:
        step = _steps_done(partial[0])
        return Item(what, f"{partial[0].info.status.lower()} at step {step:,}: MLflow run {partial[0].info.run_id}", steps=args.steps - step, steps_per_s=rate), None
    return Item(what, "missing", steps=args.steps, steps_per_s=rate), None


def _untrained(spec: str | None) -> bool:
    return spec is None or spec == UNTRAINED_BYOVLA


def _byovla_around(spec: str | None) -> str:
    """BYOVLA around ``spec``, or the placeholder while ``spec`` is not trained."""
    return BYOVLA_PREFIX + spec if spec else UNTRAINED_BYOVLA


def _episodes_done(cell, root: Path, archive: Path) -> int:
    """Finished episodes (successes and failures) of ``cell``: those in its results folder and
    those its episode archive holds, which the harness restores before it runs the cell (on a
    fresh machine the results folder is empty, but the committed archive is not)."""
    found, _ = scan_episodes(cell, root)
    done = {i for i, e in found.items() if episode_outcome(e) != "error"}  # scan_episodes reads the first cell.episodes only
    return len(done | set(archived_episodes(cell, archive)))


def _cells_item(what: str, cfg: SweepConfig, backbone: str = "pi0") -> Item:
    """Stored episodes of a sweep's cells (in the results folder or the committed episode
    archive); a policy not trained yet (``None``, or :data:`UNTRAINED_BYOVLA`) has none.
    BYOVLA's missing episodes are counted apart, at their rate; every policy's episodes cost
    :data:`BACKBONE_EPISODE_COST` of ``backbone``'s times pi0's."""
    per_policy = len(expand_perturbations(cfg.perturbations, cfg.levels)) * len(cfg.tasks) * cfg.episodes
    total = per_policy * len(cfg.policies)
    known = [p for p in cfg.policies if not _untrained(p)]
    cells = build_cells(dataclasses.replace(cfg, policies=known)) if known else []
    root, archive = results_dir(cfg.profile), archive_dir(cfg.profile)
    done = [_episodes_done(c, root, archive) for c in cells]
    complete = sum(d >= c.episodes for d, c in zip(done, cells))
    n_untrained = len(cfg.policies) - len(known)
    untrained = f" ({n_untrained} {'policy' if n_untrained == 1 else 'policies'} not trained yet)" if n_untrained else ""
    n_cells = len(cells) + n_untrained * per_policy // cfg.episodes
    byovla_done = sum(d for d, c in zip(done, cells) if c.policy.startswith(BYOVLA_PREFIX))
    byovla_total = per_policy * sum(1 for p in cfg.policies if p is not None and p.startswith(BYOVLA_PREFIX))
    full_scene = not (cfg.env.fast_visuals and cfg.env.lite)
    return Item(what, f"{complete}/{n_cells} cells complete, {sum(done):,}/{total:,} episodes{untrained}", episodes=total - sum(done),
                byovla_episodes=byovla_total - byovla_done, episode_cost=BACKBONE_EPISODE_COST[backbone], byovla_per_min=byovla_rate(backbone),
                episodes_per_min=FULL_SCENE_EPISODES_PER_MIN if full_scene else EVAL_EPISODES_PER_MIN)


def _sweep(build, policies: list[str | None]) -> SweepConfig:
    """The sweep ``build(policies)`` with its untrained policies (``None``, :data:`UNTRAINED_BYOVLA`) kept as they are."""
    cfg = build(["untrained" if _untrained(p) else p for p in policies])
    cfg.policies = list(policies)  # set after validation: a placeholder is not a policy spec
    return cfg


def _finetune_item(prof: Profile, dataset, base: str | None, runs: list, label: str, method: str, seed: int, method_kwargs: dict | None = None,
                   backbone: str | None = None) -> tuple[Item, str | None]:
    """A fine-tune of the baseline ``base`` (``label fine-tune``; of ``backbone``'s baseline when
    given): its run when found, or all its steps to do, "missing (after the baseline)" while
    there is no baseline to start from."""
    if base:
        args = pipeline.finetune_args(prof, dataset, method, base, seed=seed, policy=backbone or prof.policy)
        return _train_item(f"{label} fine-tune", args, runs, method_kwargs)
    rate = _train_rate(method, backbone or prof.policy)
    return Item(f"train {label} fine-tune ({method}, {prof.finetune_steps:,} steps)", "missing (after the baseline)", steps=prof.finetune_steps, steps_per_s=rate), None


def _table1_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """Table 1's fine-tunes (one per trained column and training seed, from the shared baseline)
    and its cells, one sweep per episode count (``table1_columns``: the profile's columns)."""
    columns = table1_columns(prof)
    items, specs = [], {}
    for c in columns:
        if c.method == "byovla":
            continue
        item, spec = _finetune_item(prof, dataset, base, runs, c.label, c.method, c.train_seed)
        items.append(item)
        specs[(c.method, c.train_seed)] = spec
    control = specs.get(("baseline", prof.table1_seeds[0]))
    by_episodes: dict[int, list[str | None]] = {}
    for c in columns:
        spec = _byovla_around(control) if c.method == "byovla" else specs[(c.method, c.train_seed)]
        by_episodes.setdefault(c.episodes, []).append(spec)
    for n, policies in by_episodes.items():
        items.append(_cells_item(f"Table 1 cells at {n} paired episodes per (task, row)", _sweep(lambda p, n=n: table1_config(prof, p, episodes=n), policies)))
    # the render check's full-scene cells of the control (its Table 1 scene cells are counted above)
    items.append(_cells_item("render check: the control's environment rows under the full scene", _sweep(lambda p: render_check_configs(prof, p[0])[FULL_LABEL], [control])))
    return items


def _dynamics_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """Fig. 12's runs: Table 1's fine-tunes of its default columns, every seed (shared with Table 1)."""
    from robustvla.robust.dynamics import DEFAULT_COLUMNS, dynamics_columns

    return [_finetune_item(prof, dataset, base, runs, c.label, c.method, c.train_seed)[0] for c in dynamics_columns(prof, DEFAULT_COLUMNS)]


def _control_and_robust(prof: Profile, dataset, base: str | None, runs: list) -> tuple[list[Item], list[str | None]]:
    """Table 1's control and RobustVLA at the first seed (the same fine-tunes as Table 1's, so
    shared with it): their items and policy specs (None while untrained)."""
    items, specs = [], []
    for label, method in (("pi0", "baseline"), ("RobustVLA", "robustvla")):
        item, spec = _finetune_item(prof, dataset, base, runs, label, method, prof.table1_seeds[0])
        items.append(item)
        specs.append(spec)
    return items, specs


def _mixed_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """Fig. 4c's policies (:func:`_control_and_robust`, and BYOVLA around the control) and its mixed cells."""
    items, specs = _control_and_robust(prof, dataset, base, runs)
    policies = [*specs, _byovla_around(specs[0])]
    return [*items, _cells_item("mixed-perturbation cells", _sweep(lambda p: mixed_config(prof, p), policies))]


def _robust_sweep_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """The noise-level sweep's two policies (:func:`_control_and_robust`) and its cells."""
    items, specs = _control_and_robust(prof, dataset, base, runs)
    return [*items, _cells_item("noise-level cells of pi0 and RobustVLA", _sweep(lambda p: robust_sweep_config(prof, p), specs))]


def _variant_items(prof: Profile, dataset, base: str | None, runs: list, model_kwargs: dict[str, dict | None]) -> tuple[list[Item], list[str | None]]:
    """An ablation's fine-tunes (:func:`robustvla.pipeline.finetuned_variants`: None the control,
    a dict RobustVLA with those kwargs) and their specs; Table 1's own two runs are named as such."""
    items, specs = [], []
    for label, kwargs in model_kwargs.items():
        method = "baseline" if kwargs is None else "robustvla"
        shared = {None: "pi0", "{}": "RobustVLA"}.get(None if kwargs is None else str(kwargs))  # Table 1's own runs: listed (and counted) once
        item, spec = _finetune_item(prof, dataset, base, runs, shared or label, method, prof.table1_seeds[0], kwargs)
        items.append(item)
        specs.append(spec)
    return items, specs


def _action_eps_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """The eps ablation's models (pi0 and RobustVLA at each eps, the eps 0.03 ones Table 1's),
    the held-out demonstrations, and the cells of clean and the action rows."""
    items, specs = _variant_items(prof, dataset, base, runs, eps_model_kwargs(prof))
    items.append(_cells_item("clean and action-row cells of the eps models", _sweep(lambda p: eps_config(prof, p), specs)))
    return items + _heldout_loss_items(prof, dict(zip(eps_model_kwargs(prof), specs)))


def _heldout_loss_items(prof: Profile, specs: dict[str, str | None], reports: Path = PROJECT_ROOT / "reports") -> list[Item]:
    """09's held-out demonstrations and losses: none when the losses committed under
    ``reports/<profile>/`` were measured on these models with these settings
    (:func:`robustvla.eval.action_eps.committed_losses`)."""
    if None not in specs.values() and committed_losses(Path(reports) / prof.name, loss_settings(prof, specs)) is not None:
        return [Item("held-out adversarial loss of each model", f"committed losses of these models and settings ({EPS_LOSSES})")]
    held = pipeline.heldout_demo_config(prof)
    done = (pipeline.demos_path(prof).parent / held.name / MANIFEST).exists()
    return [Item(f"held-out demos {held.name}", "complete" if done else "missing", demos=0 if done else held.episodes * len(held.tasks)),
            Item("held-out adversarial loss of each model", "missing", minutes=2 * len(specs))]


def _ucb_ablation_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """The UCB ablation's models (pi0, Table 1's RobustVLA and the three variants) and the cells
    of clean and the observation rows."""
    items, specs = _variant_items(prof, dataset, base, runs, ucb_model_kwargs())
    return [*items, _cells_item("clean and observation-row cells of the UCB models", _sweep(lambda p: ucb_config(prof, p), specs))]


def _backbone_controls(prof: Profile, dataset, base: str | None, runs: list, labels) -> tuple[list[Item], dict[str, str | None]]:
    """Each backbone's baseline (pi0's is the shared one) and its clean control: items and specs."""
    items, specs = [], {}
    for label in labels:
        kind = BACKBONES[label]
        if kind == prof.policy:
            own = base
        else:
            item, own = _train_item(f"{label} baseline", pipeline.train_args(prof, dataset, policy=kind), runs)
            items.append(item)
        item, specs[label] = _finetune_item(prof, dataset, own, runs, "pi0" if kind == prof.policy else label, "baseline", prof.table1_seeds[0],
                                           backbone=None if kind == prof.policy else kind)
        items.append(item)
    return items, specs


def _noise_sweep_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """Fig. 3a: Table 1's control and the expert on every level, and OpenVLA-style's curve (its baseline and control)."""
    control_item, control = _finetune_item(prof, dataset, base, runs, "pi0", "baseline", prof.table1_seeds[0])
    items, specs = _backbone_controls(prof, dataset, base, runs, ("OpenVLA-style",))
    openvla = specs["OpenVLA-style"]
    return [control_item, *items, _cells_item("Fig. 3a cells of pi0 and the expert", _sweep(lambda p: noise_sweep_config(prof, p[0]), [control, "expert"])),
            _cells_item("Fig. 3a cells of OpenVLA-style", _sweep(lambda p: noise_sweep_config(prof, p[0], include_expert=False, episodes=prof.backbone_episodes), [openvla]), backbone="openvla")]


def _rows_label(perturbations) -> str:
    """A sweep's rows in words: ``clean + 17`` for Table 1's, else each row.

    >>> _rows_label(["all"]), _rows_label(["clean", "action/gaussian"])
    ('clean + 17', 'clean, action/gaussian')
    """
    rows = expand_perturbations(list(perturbations), None)
    return "clean + 17" if rows == ["clean", *P.names()] else ", ".join(rows)


def _backbones_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """Fig. 3c: the backbones' baselines and controls, their cells on the profile's backbone rows, the pi0 / pi0-FAST level cells and the timing."""
    items, specs = _backbone_controls(prof, dataset, base, runs, tuple(BACKBONES))
    rows = _rows_label(prof.backbone_perturbations)
    for label, spec in specs.items():
        items.append(_cells_item(f"{label}'s cells ({rows})", _sweep(lambda p: backbones_config(prof, p), [spec]), backbone=BACKBONES[label]))
    items.append(_cells_item("pi0 noise-level cells", _sweep(lambda p: fast_sweep_config(prof, p), [specs["pi0"]])))
    items.append(_cells_item("pi0-FAST noise-level cells", _sweep(lambda p: fast_sweep_config(prof, p), [specs["pi0-FAST"]]), backbone="pi0_fast"))
    items.append(Item("timing the backbones", "always run", minutes=5))
    return items


def _openvla_items(prof: Profile, dataset, base: str | None, runs: list) -> list[Item]:
    """Table 7: the OpenVLA-style baseline, its control and RobustVLA fine-tunes, and their cells
    (BYOVLA on the visual rows); the probe statistics' episodes around Table 1's pi0 and that control."""
    items, specs = _backbone_controls(prof, dataset, None, runs, ("OpenVLA-style",))
    own = _train_item("OpenVLA-style baseline", pipeline.train_args(prof, dataset, policy="openvla"), runs)[1]
    item, robust = _finetune_item(prof, dataset, own, runs, "RobustVLA(OpenVLA-style)", "robustvla", prof.table1_seeds[0], backbone="openvla")
    items.append(item)
    control = specs["OpenVLA-style"]
    items.append(_cells_item("OpenVLA-style and RobustVLA(OpenVLA-style) cells", _sweep(lambda p: backbones_config(prof, p), [control, robust]), backbone="openvla"))
    items.append(_cells_item("BYOVLA(OpenVLA-style) cells (clean and the visual rows)",
                             _sweep(lambda p: backbones_config(prof, p, perturbations=byovla_rows(prof)), [_byovla_around(control)]), backbone="openvla"))
    pi0_item, pi0 = _finetune_item(prof, dataset, base, runs, "pi0", "baseline", prof.table1_seeds[0])
    return items + [pi0_item, *_probe_items(prof, {"pi0": pi0, OPENVLA_COLUMNS[0]: control})]


def _probe_items(prof: Profile, specs: dict[str, str | None], reports: Path = PROJECT_ROOT / "reports") -> list[Item]:
    """06's probe episodes around each policy of ``specs``: none when the rows committed under
    ``reports/<profile>/`` were made with these policies and settings
    (:func:`robustvla.eval.byovla_probe.committed_probe`)."""
    n = probe_episodes_per_task(prof)
    if None not in specs.values():
        settings = probe_settings(specs, prof.suite, prof.tasks, n, prof.resolution, prof.n_action_steps, prof.env_kwargs(), prof.eval_max_steps)
        if committed_probe(Path(reports) / prof.name, settings) is not None:
            return [Item("BYOVLA probe episodes (clean)", f"committed rows of these policies and settings ({PROBE_CSV})")]
    episodes = len(prof.tasks) * n  # per policy, in one process: half the rate of the sweeps' two workers
    return [Item(f"BYOVLA probe episodes around {label} (clean)", "missing", episodes=episodes, byovla_episodes=episodes, byovla_per_min=byovla_rate(BACKBONES[label]) / 2,
                 episode_cost=BACKBONE_EPISODE_COST[BACKBONES[label]]) for label in specs]


def _from_scratch_items(prof: Profile, runs: list, cfg, path: Path, demos_per_min: float, base_label: str, columns: dict[str, str]) -> tuple[list[Item], list[str | None]]:
    """The demos ``cfg`` (at ``path``, generated at ``demos_per_min``), a pi0 trained from scratch on
    them (``base_label``), and its fine-tunes under Table 1's protocol, {label: method} of
    ``columns``: the items and the fine-tunes' specs (None while not trained)."""
    done = (path / MANIFEST).exists()
    items = [Item(f"demos {cfg.name}", "complete" if done else "missing", demos=0 if done else cfg.episodes * len(cfg.tasks), demos_per_min=demos_per_min)]
    base_item, base = _train_item(base_label, pipeline.train_args(prof, path), runs)
    items.append(base_item)
    specs = []
    for label, method in columns.items():
        item, spec = _finetune_item(prof, path, base, runs, label, method, prof.table1_seeds[0])
        items.append(item)
        specs.append(spec)
    return items, specs


def _fr5_items(prof: Profile, runs: list) -> list[Item]:
    """Fig. 5: the FR5 demos, the from-scratch pi0, its control and RobustVLA fine-tunes, and the trials."""
    from robustvla.eval.fr5_eval import fr5_configs

    items, specs = _from_scratch_items(prof, runs, pipeline.fr5_demo_config(prof), pipeline.fr5_demos_path(prof), FR5_DEMO_EPISODES_PER_MIN,
                                       "FR5 pi0 from scratch", {"FR5 pi0": "baseline", "FR5 RobustVLA": "robustvla"})
    policies = [*specs, _byovla_around(specs[0])]
    shapes = fr5_configs(prof, ["expert"])  # one sweep per trial count
    items += [_cells_item(f"FR5 trials ({c.episodes} per task and row)", _sweep(lambda p, i=i: fr5_configs(prof, p)[i], policies)) for i, c in enumerate(shapes)]
    return items


def _fr5_scaling_items(prof: Profile, runs: list) -> list[Item]:
    """Fig. 6: per demo count, the scaling task's demos, a pi0 from scratch on them, its control and
    RobustVLA fine-tunes; then their trials on that task."""
    from robustvla.eval.fr5_scaling import SCALING_METHODS, scaling_configs, scaling_label

    items, specs = [], []
    for n in prof.fr5_scaling_demos:
        columns = {f"FR5 {scaling_label(col, n)}": method for col, method in SCALING_METHODS.items()}
        more, made = _from_scratch_items(prof, runs, pipeline.fr5_scaling_demo_config(prof, n), pipeline.fr5_scaling_demos_path(prof, n), FR5_DEMO_EPISODES_PER_MIN,
                                         f"FR5 pi0 from scratch on {n} demos", columns)
        items += more
        specs += made
    shapes = scaling_configs(prof, ["expert"])  # one sweep per trial count
    items += [_cells_item(f"FR5 scaling trials ({c.episodes} per row)", _sweep(lambda p, i=i: scaling_configs(prof, p)[i], specs)) for i, c in enumerate(shapes)]
    return items


def _long_items(prof: Profile, runs: list) -> list[Item]:
    """The paper's fig:long: the LIBERO-long demos, a pi0 from scratch on them, its control and
    RobustVLA fine-tunes, and both on its rows (cpu: Table 1's), priced at :data:`LONG_EPISODE_COST`."""
    from robustvla.eval.libero_long import LONG_COLUMNS, long_config

    items, specs = _from_scratch_items(prof, runs, pipeline.long_demo_config(prof), pipeline.long_demos_path(prof), DEMO_EPISODES_PER_MIN / LONG_EPISODE_COST,
                                       "LIBERO-long pi0 from scratch", {f"LIBERO-long {label}": method for label, method in zip(LONG_COLUMNS, ("baseline", "robustvla"))})
    cells = _cells_item("LIBERO-long episodes", _sweep(lambda p: long_config(prof, p), specs))
    return items + [dataclasses.replace(cells, episode_cost=LONG_EPISODE_COST)]


def plan(profile: str | Profile, notebooks: list[str] | None = None) -> list[NotebookPlan]:
    """What each notebook (default: all) needs at ``profile``, and what of it exists."""
    prof = get_profile(profile)
    pipeline.import_committed_runs(prof)  # the committed bundles, as the pipeline would before training
    demos, dataset = _demos_item(prof)
    runs = _train_runs(prof)
    base_item, base = _train_item("baseline", pipeline.train_args(prof, dataset), runs)
    plans = {
        "00_quickstart": [Item("one recorded random-action episode", "always run", minutes=NOTEBOOK_OVERHEAD_MIN)],
        "01_perturbations": [Item("the 17 perturbations on one scene", "always run", minutes=NOTEBOOK_OVERHEAD_MIN)],
        "02_noise_sweep": [demos, base_item, *_noise_sweep_items(prof, dataset, base, runs)],
        "03_training_dynamics": [demos, base_item, *_dynamics_items(prof, dataset, base, runs)],
    }
    plans["04_table1"] = [demos, base_item, *_table1_items(prof, dataset, base, runs)]
    plans["05_backbones"] = [demos, base_item, *_backbones_items(prof, dataset, base, runs)]
    plans["06_openvla_table"] = [demos, base_item, *_openvla_items(prof, dataset, base, runs)]
    plans["07_robust_sweep"] = [demos, base_item, *_robust_sweep_items(prof, dataset, base, runs)]
    plans["08_mixed"] = [demos, base_item, *_mixed_items(prof, dataset, base, runs)]
    plans["09_action_eps"] = [demos, base_item, *_action_eps_items(prof, dataset, base, runs)]
    plans["10_ucb_ablation"] = [demos, base_item, *_ucb_ablation_items(prof, dataset, base, runs)]
    mixed = plans["08_mixed"]
    plans["11_inference_speed"] = [demos, base_item, mixed[2], mixed[3], Item("timing pi0, RobustVLA and BYOVLA(pi0)", "always run", minutes=10)]
    plans["12_pi0_vs_byovla"] = [demos, base_item, mixed[2], Item("pi0 and BYOVLA cells", "Table 1's own (04_table1 lists them)")]
    plans["13_fr5"] = _fr5_items(prof, runs)
    plans["14_fr5_scaling"] = _fr5_scaling_items(prof, runs)
    plans["15_libero_long"] = _long_items(prof, runs)
    chosen = notebooks or list(plans)
    return [NotebookPlan(nb, plans[nb]) for nb in chosen if nb in plans]


def _duration(hours: float) -> str:
    return f"about {hours:.1f} h" if hours >= 1 else f"about {max(1, round(60 * hours))} min"


def _episodes_text(it: Item) -> str:
    byovla = f" ({it.byovla_episodes:,} of them BYOVLA's)" if it.byovla_episodes else ""
    return f"{it.episodes:,} evaluation episodes{byovla}"


def _todo(it: Item) -> str:
    parts = [f"{it.demos:,} demo episodes" if it.demos else "", f"{it.steps:,} training steps" if it.steps else "", _episodes_text(it) if it.episodes else ""]
    todo = ", ".join(p for p in parts if p)
    if todo:
        return f"to do: {todo}, {_duration(it.hours)}"
    return f"to do: {_duration(it.hours)}" if it.minutes else "nothing to do"


def format_plan(plans: list[NotebookPlan], profile: str) -> str:
    """The plan as text: per notebook what exists and what is missing, then the total (items
    shared by notebooks, such as the demos and the baseline, counted once)."""
    lines = [f"robustvla reproduce --profile {profile}: what exists, what is missing (nothing was computed)"]
    seen: dict[str, Item] = {}
    for nb in plans:
        new = [it for it in nb.items if it.what not in seen]
        shared = f"; {len(nb.items) - len(new)} shared with the notebooks above" if len(new) < len(nb.items) else ""
        lines.append(f"\n{nb.notebook}: {_duration(sum(it.hours for it in new))}{shared}")
        for it in nb.items:
            lines.append(f"  {it.what}: {it.found}; {_todo(it)}")
            seen.setdefault(it.what, it)
    items = seen.values()
    lines.append(
        f"\ntotal: {sum(i.demos for i in items):,} demo episodes, {sum(i.steps for i in items):,} training steps and "
        f"{sum(i.episodes for i in items):,} evaluation episodes to compute, {_duration(sum(i.hours for i in items))} on this machine"
        f"\n(rates measured at profile cpu on 2 cores: {EVAL_EPISODES_PER_MIN:g} evaluation episodes/min with 2 workers, {TRAIN_STEPS_PER_S:g} baseline "
        f"and {ROBUST_TRAIN_STEPS_PER_S:g} robust training steps/s, {DEMO_EPISODES_PER_MIN:g} demo episodes/min (the FR5 twin's {FR5_DEMO_EPISODES_PER_MIN:g}), "
        f"{BYOVLA_EPISODES_PER_MIN:g} BYOVLA episodes/min (its probe), {FULL_SCENE_EPISODES_PER_MIN:g} full-scene episodes/min; "
        f"pi0-FAST and OpenVLA-style at {BACKBONE_TRAIN_STEP_COST['pi0_fast']:g}x and {BACKBONE_TRAIN_STEP_COST['openvla']:g}x a pi0 baseline step, "
        f"{BACKBONE_EPISODE_COST['pi0_fast']:g}x and {BACKBONE_EPISODE_COST['openvla']:g}x a pi0 episode; "
        "a cell two notebooks share, such as Table 1's clean cell of pi0, is counted in each: the episode total is an upper bound)"
    )
    return "\n".join(lines)
