"""Sweeps: a grid of cells from a YAML/TOML config or flags, validated before any episode runs.

Config keys (all optional but ``policies``)::

    policies: [expert, mlflow:<run_id>, path/to/checkpoint, models:/<name>/<version>, lerobot:<folder or hub id>]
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
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import yaml

from robustvla import perturbations as P
from robustvla.eval.harness import EXECUTORS, cell_dir, cell_from_params, episode_outcome, load_episodes, policy_version, results_dir, run_cells, steps_per_query, summarize
from robustvla.eval.specs import Cell, EnvSettings, PerturbationSpec
from robustvla.profiles import get_profile


@dataclass
class SweepConfig:
    """A grid of evaluation cells: every policy on every (task, perturbation) for the same paired episodes."""

    policies: list[str]  # expert, random, a checkpoint folder, mlflow:<run id>, models:/<name>/<version>, lerobot:<folder or hub id>
    suite: str = "libero_spatial"  # LIBERO suite (robustvla envs lists them)
    tasks: list[int] = field(default_factory=lambda: [0])  # task ids of the suite, e.g. 0 1 2 3 or 0-3
    perturbations: list[str] = field(default_factory=lambda: ["clean"])  # clean, a registry name (name@level, name:k=v), a+b, mixed, all
    levels: list[float] | None = None  # every named perturbation at each of these unified levels
    episodes: int = 50  # paired episodes per cell
    base_seed: int = 0  # seed of the paired episodes (init states and perturbation draws)
    env: EnvSettings = field(default_factory=EnvSettings)  # how the env is built and run (part of every cell)
    workers: int = 1  # evaluation worker processes
    executor: str = "process"  # process or ray
    record_episodes: int = 2  # Rerun recordings per cell
    profile: str = "cpu"  # names the results folder and the MLflow experiment
    # lerobot: policies: "dataset" (full visuals and rendering at the resolution their config
    # expects, as lerobot's LIBERO datasets were made) or "sweep" (the env above; warned)
    lerobot_env: str = "dataset"

    def __post_init__(self):
        for name, example in (("policies", "[expert, mlflow:<run id>]"), ("perturbations", "[clean, action/gaussian]")):
            value = getattr(self, name)  # a YAML scalar where a list belongs: one string is a list of one
            if isinstance(value, str):
                setattr(self, name, [value])
            elif not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise ValueError(f"'{name}' must be a list of strings (e.g. {example}), got {value!r}")
        if not self.policies:
            raise ValueError("a sweep config needs at least one entry in 'policies'")
        if self.executor not in EXECUTORS:
            raise ValueError(f"unknown executor {self.executor!r}; valid: {', '.join(EXECUTORS)}")
        if self.lerobot_env not in ("dataset", "sweep"):
            raise ValueError(f"unknown lerobot_env {self.lerobot_env!r}; valid: dataset, sweep")
        if isinstance(self.env, dict):
            env_valid = {f.name for f in dataclasses.fields(EnvSettings)}
            bad = sorted(set(self.env) - env_valid)
            if bad:
                raise ValueError(f"unknown env settings {bad}; valid: {sorted(env_valid)}")
            self.env = EnvSettings(**self.env)

    @classmethod
    def from_dict(cls, d: dict) -> "SweepConfig":
        valid = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - valid)
        if unknown:
            raise ValueError(f"unknown sweep config keys {unknown}; valid keys: {sorted(valid)}")
        if "policies" not in d:
            raise ValueError("a sweep config needs at least one entry in 'policies'")
        return cls(**d)


def profile_env(profile) -> dict:
    """The env settings a profile evaluates with (resolution, visuals, action steps, episode limit,
    episodes stepped in lockstep per worker)."""
    prof = get_profile(profile)
    return {**prof.env_kwargs(), "n_action_steps": prof.n_action_steps, "max_steps": prof.eval_max_steps, "envs_per_worker": prof.envs_per_worker}


def profile_sweep_defaults(profile) -> dict:
    """The sweep keys a profile sets: suite, tasks, episodes per cell, env settings, workers.

    >>> profile_sweep_defaults("smoke")["env"]["resolution"], profile_sweep_defaults("smoke")["episodes"]
    (64, 1)
    """
    prof = get_profile(profile)
    return {"suite": prof.suite, "tasks": list(prof.tasks), "episodes": prof.episodes_per_cell, "env": profile_env(prof), "workers": prof.workers, "profile": prof.name}


def noise_sweep_config(profile, policy: str, include_expert: bool = True, perturbations=None, levels=None, episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """Fig. 3a's sweep: ``policy`` (and the scripted expert as a reference) on clean and each
    perturbation at each noise level, on the profile's tasks; ``None`` takes the profile's
    ``sweep_perturbations``, ``levels``, ``sweep_episodes`` and ``workers``."""
    prof = get_profile(profile)
    return SweepConfig.from_dict({
        **profile_sweep_defaults(prof),
        "policies": [policy] + (["expert"] if include_expert else []),
        "perturbations": ["clean", *(perturbations or prof.sweep_perturbations)],
        "levels": list(levels or prof.levels),
        "episodes": episodes or prof.sweep_episodes,
        "workers": workers or prof.workers,
        "record_episodes": 1,
    })


def load_sweep_config(path: str | Path, profile: str | None = None) -> SweepConfig:
    """Read a sweep config from ``.yaml``/``.yml`` or ``.toml``. With ``profile``, the profile
    names the sweep and fills the keys the file does not set (:func:`profile_sweep_defaults`)."""
    data = read_sweep_file(path)
    if profile is not None:
        base = profile_sweep_defaults(profile)
        data = {**base, **data, "env": {**base["env"], **(data.get("env") or {})}, "profile": base["profile"]}
    return SweepConfig.from_dict(data)


def read_sweep_file(path: str | Path) -> dict:
    """The mapping in a ``.yaml``/``.yml`` or ``.toml`` sweep file."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"sweep config {path} does not exist")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        data = yaml.safe_load(text) or {}
    elif path.suffix == ".toml":
        data = tomllib.loads(text)
    else:
        raise ValueError(f"sweep config must be .yaml, .yml or .toml, got {path.name}")
    if not isinstance(data, dict):
        raise ValueError(f"sweep config {path} must be a mapping of keys to values")
    return data


def expand_perturbations(perturbations: list[str], levels: list[float] | None) -> list[str]:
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
    env = cfg.env
    perts = expand_perturbations(cfg.perturbations, cfg.levels)
    for p in perts:
        PerturbationSpec(p)
    versions = {p: policy_version(p) for p in cfg.policies}
    envs = {p: policy_env(p, env, cfg.lerobot_env) for p in cfg.policies}
    # policies innermost: a sweep stopped part-way leaves every policy on the same cells (paired)
    return [
        Cell(policy=pol, policy_version=versions[pol], suite=cfg.suite, task=int(t), perturbation=p, episodes=cfg.episodes, base_seed=cfg.base_seed, env=envs[pol])
        for p in perts
        for t in cfg.tasks
        for pol in cfg.policies
    ]


def policy_env(policy: str, env: EnvSettings, lerobot_env: str = "dataset") -> EnvSettings:
    """The env settings ``policy`` is evaluated with: ``env``, or for a ``lerobot:`` policy those
    of its dataset (:func:`robustvla.policies.lerobot_policy.lerobot_env_settings`). A checkpoint
    that returns fewer actions per query than ``env.n_action_steps`` (the OpenVLA-style head: one)
    gets that many, so every query sees a freshly rendered frame and its cells say what ran
    (BYOVLA around it likewise)."""
    if policy.startswith("lerobot:"):
        from robustvla.policies.lerobot_policy import lerobot_env_settings  # lerobot's config classes: a heavy import

        return lerobot_env_settings(policy, env, lerobot_env)
    steps = steps_per_query(policy, env.n_action_steps)
    return dataclasses.replace(env, n_action_steps=steps) if steps < env.n_action_steps else env


def run_sweep(cfg: SweepConfig, root: Path | None = None, progress: bool = True) -> pd.DataFrame:
    """Run (or resume) every cell; returns the tidy results table."""
    root = Path(root) if root is not None else results_dir(cfg.profile)
    cells = build_cells(cfg)
    run_cells(cells, root, workers=cfg.workers, executor=cfg.executor, record_episodes=cfg.record_episodes, profile=cfg.profile, progress=progress)
    return results_table(root, cells)


def results_table(root: Path, cells: list[Cell] | None = None) -> pd.DataFrame:
    """One row per cell (policy, task, perturbation, modality, level, success rate, interval, ...).

    Without ``cells``, every cell folder under ``root`` (all its finished episodes)."""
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


LABELLED_EPISODE_COLUMNS = ("policy", "spec", "checkpoint", "suite", "task", "perturbation", "index", "init_state", "seed", "perturbations", "outcome", "success", "length", "failure_reason",
                            "queries", "decode_failed", "decode_relaxed", "seconds", "machine", "finished_at")


def labelled_episode_rows(root: Path, cfg: SweepConfig, labels: dict[str, str]) -> pd.DataFrame:
    """One row per stored episode of the sweep's cells (:data:`LABELLED_EPISODE_COLUMNS`):
    ``policy`` is the label of its spec in ``labels`` ({label: spec}), ``checkpoint`` the policy
    version its results are keyed by, ``perturbation`` the cell's spec as written,
    ``perturbations`` what the episode drew (a mixed cell's pair), ``outcome`` success / failure / error,
    ``queries`` the policy queries it made, ``decode_failed`` / ``decode_relaxed`` how many of them a
    token head could not decode / decoded with a wrong coefficient count (empty for other heads),
    ``seconds`` its policy and env time, ``machine`` and ``finished_at`` (UNIX s) where and when it
    was computed (empty in records older than the field: :mod:`robustvla.eval.costs`)."""
    by_spec = {spec: label for label, spec in labels.items()}
    rows = []
    for cell in build_cells(cfg):
        for ep in load_episodes(cell, root):
            outcome = episode_outcome(ep)
            rows.append({"policy": by_spec.get(cell.policy, cell.policy), "spec": cell.policy, "checkpoint": cell.policy_version, "suite": cell.suite, "task": cell.task,
                         "perturbation": cell.perturbation, **{k: ep.get(k) for k in ("index", "init_state", "seed", "perturbations")}, "outcome": outcome,
                         "success": outcome == "success", "length": ep.get("length"), "failure_reason": ep.get("failure_reason"),
                         "queries": ep.get("n_queries"), "decode_failed": ep.get("decode_failed"), "decode_relaxed": ep.get("decode_relaxed"),
                         "seconds": (ep.get("policy_seconds") or 0.0) + (ep.get("env_seconds") or 0.0), "machine": ep.get("machine"), "finished_at": ep.get("finished_at")})
    return pd.DataFrame(rows, columns=list(LABELLED_EPISODE_COLUMNS))


__all__ = ["SweepConfig", "build_cells", "cell_dir", "episode_table", "expand_perturbations", "labelled_episode_rows", "load_sweep_config", "modality_summary", "noise_sweep_config", "profile_env", "profile_sweep_defaults", "results_table", "run_sweep"]


def modality_summary(df: pd.DataFrame) -> pd.DataFrame:
    """The paper's Table 1 shape: success rate per perturbation (rows) and policy (columns),
    averaged over tasks, plus per-modality averages and the average over all perturbations
    (clean excluded from the averages, as in the paper)."""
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
