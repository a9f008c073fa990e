"""Sweeps: a grid of cells from a YAML/TOML config or flags, validated before any episode runs.

Config keys (all optional but ``policies``)::

    policies: [expert, mlflow:<run_id>, path/to/checkpoint]
    suite: libero_spatial
    tasks: [0, 1, 2, 3]
    perturbations: [clean, action/gaussian, observation/shift@0.5, mixed]   # or "all": clean + the 17
    levels: [0.1, 0.3]          # optional: every named perturbation at each level
    episodes: 50
    base_seed: 0
    env: {resolution: 128, lite: true, fast_visuals: true, n_action_steps: 5, max_steps: null}
    workers: 2
    executor: process           # or ray
    record_episodes: 2          # Rerun recordings per cell
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from robustvla.eval.harness import EXECUTORS, cell_dir, episode_outcome, load_episodes, policy_version, results_dir, run_cells, summarize
from robustvla.eval.specs import Cell, EnvSettings, PerturbationSpec


@dataclass
class SweepConfig:
    policies: list[str]
    suite: str = "libero_spatial"
    tasks: list[int] = field(default_factory=lambda: [0])
    perturbations: list[str] = field(default_factory=lambda: ["clean"])
    levels: list[float] | None = None
    episodes: int = 50
    base_seed: int = 0
    env: dict = field(default_factory=dict)
    workers: int = 1
    executor: str = "process"
    record_episodes: int = 2
    profile: str = "cpu"

    @classmethod
    def from_dict(cls, d: dict) -> "SweepConfig":
        valid = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - valid)
        if unknown:
            raise ValueError(f"unknown sweep config keys {unknown}; valid keys: {sorted(valid)}")
        if "policies" not in d or not d["policies"]:
            raise ValueError("a sweep config needs at least one entry in 'policies'")
        cfg = cls(**d)
        if cfg.executor not in EXECUTORS:
            raise ValueError(f"unknown executor {cfg.executor!r}; valid: {', '.join(EXECUTORS)}")
        env_valid = {f.name for f in dataclasses.fields(EnvSettings)}
        bad = sorted(set(cfg.env) - env_valid)
        if bad:
            raise ValueError(f"unknown env settings {bad}; valid: {sorted(env_valid)}")
        return cfg


def load_sweep_config(path: str | Path) -> SweepConfig:
    """Read a sweep config from ``.yaml``/``.yml`` or ``.toml``."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"sweep config {path} does not exist")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        data = yaml.safe_load(text) or {}
    elif path.suffix == ".toml":
        import tomllib

        data = tomllib.loads(text)
    else:
        raise ValueError(f"sweep config must be .yaml, .yml or .toml, got {path.name}")
    if not isinstance(data, dict):
        raise ValueError(f"sweep config {path} must be a mapping of keys to values")
    return SweepConfig.from_dict(data)


def expand_perturbations(perturbations: list[str], levels: list[float] | None) -> list[str]:
    from robustvla import perturbations as P

    items: list[str] = []
    for p in perturbations:
        items.extend(["clean", *P.names()] if p == "all" else [p])
    if levels:
        out = []
        for p in items:
            if p in ("clean", "mixed") or "@" in p or "+" in p:
                out.append(p)
            else:
                out.extend(f"{p}@{lvl}" for lvl in levels)
        items = out
    return list(dict.fromkeys(items))


def build_cells(cfg: SweepConfig) -> list[Cell]:
    """Every cell of the grid; raises ``ValueError`` for any bad entry before anything runs."""
    env = EnvSettings(**cfg.env)
    perts = expand_perturbations(cfg.perturbations, cfg.levels)
    for p in perts:
        PerturbationSpec(p)
    versions = {p: policy_version(p) for p in cfg.policies}
    # policies innermost: a sweep stopped part-way leaves every policy on the same cells (paired)
    return [
        Cell(policy=pol, policy_version=versions[pol], suite=cfg.suite, task=int(t), perturbation=p, episodes=cfg.episodes, base_seed=cfg.base_seed, env=env)
        for p in perts
        for t in cfg.tasks
        for pol in cfg.policies
    ]


def run_sweep(cfg: SweepConfig, root: Path | None = None, progress: bool = True) -> pd.DataFrame:
    """Run (or resume) every cell; returns the tidy results table."""
    root = Path(root) if root is not None else results_dir(cfg.profile)
    cells = build_cells(cfg)
    run_cells(cells, root, workers=cfg.workers, executor=cfg.executor, record_episodes=cfg.record_episodes, profile=cfg.profile, progress=progress)
    return results_table(root, cells)


def results_table(root: Path, cells: list[Cell] | None = None) -> pd.DataFrame:
    """One row per cell (policy, task, perturbation, modality, level, success rate, interval, ...).

    Without ``cells``, every cell folder under ``root`` (all its finished episodes)."""
    from robustvla.eval.harness import cell_from_params

    if cells is None:
        cells = []
        for f in sorted(Path(root).glob("*/cell.json")):
            params = json.loads(f.read_text())
            params["episodes"] = len(list((f.parent / "episodes").glob("*.json")))
            if params["episodes"]:
                cells.append(cell_from_params(params))
    rows = []
    for cell in cells:
        spec = PerturbationSpec(cell.perturbation)
        rows.append(
            {
                "policy": cell.policy,
                "policy_version": cell.policy_version,
                "suite": cell.suite,
                "task": cell.task,
                "perturbation": cell.perturbation,
                "name": spec.name,
                "modality": spec.modality,
                "level": spec.level,
                "episodes": cell.episodes,
                "cell_key": cell.key,
                **summarize(load_episodes(cell, root), cell.episodes),
            }
        )
    return pd.DataFrame(rows)


def episode_table(root: Path, cells: list[Cell]) -> pd.DataFrame:
    """One row per episode of the given cells (for paired comparisons)."""
    rows = []
    for cell in cells:
        for ep in load_episodes(cell, root):
            rows.append({"policy": cell.policy, "suite": cell.suite, "task": cell.task, "perturbation": cell.perturbation, **{k: ep.get(k) for k in ("index", "seed", "init_state", "success", "length", "failure_reason", "error")}, "outcome": episode_outcome(ep)})
    return pd.DataFrame(rows)


__all__ = ["SweepConfig", "build_cells", "cell_dir", "episode_table", "expand_perturbations", "load_sweep_config", "modality_summary", "results_table", "run_sweep"]


def modality_summary(df: pd.DataFrame) -> pd.DataFrame:
    """The paper's Table 1 shape: success rate per perturbation (rows) and policy (columns),
    averaged over tasks, plus per-modality averages and the average over all perturbations
    (clean excluded from the averages, as in the paper)."""
    from robustvla import perturbations as P

    if df.empty:
        raise ValueError("no results to summarise")
    per = df.groupby(["policy", "perturbation"], as_index=False)["success_rate"].mean()
    table = per.pivot(index="perturbation", columns="policy", values="success_rate")
    order = ["clean"] + [n for n in P.names() if n in table.index] + [n for n in table.index if n != "clean" and n not in P.names()]
    table = table.reindex([o for o in order if o in table.index])
    rows = [table]
    perts = table.drop(index="clean", errors="ignore")
    modality = perts.index.to_series().str.split("/").str[0]
    for m in P.MODALITIES:
        if (modality == m).any():
            rows.append(perts[modality == m].mean().to_frame(f"average {m}").T)
    if len(perts):
        rows.append(perts.mean().to_frame("average (all perturbations)").T)
    return pd.concat(rows)
