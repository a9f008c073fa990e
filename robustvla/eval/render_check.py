"""Table 1's environment rows with the scene Table 1 is not rendered with: is a low rate the scene or the perturbation?

Table 1 renders the profile's scene: at cpu, decimated visual meshes (``fast_visuals``) and lite
rendering (``lite``: no shadows, no reflections). The control got 32% on the lighting row at cpu
against the paper's 94%. This check evaluates one policy on clean, lighting and irrelevant
objects a second time with the full visuals and full rendering (the meshes LIBERO ships, shadows
and reflections on), on Table 1's own paired episodes (episode ``i`` has the same init state and
seed under both scenes; the env settings are part of the cell key, so the two never mix), and
compares every row paired with the exact McNemar test:

- a row that changes while clean does not points at the rendering settings for that perturbation;
- no change on any row leaves the perturbation's magnitude (or the policy) as the cause.

The policy was trained on demonstrations rendered with the profile's scene, so the full scene is
out of its training distribution too: clean under the full scene is the reference for that.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from robustvla import perturbations as P
from robustvla.eval.harness import results_dir
from robustvla.eval.stats import mcnemar_exact, paired_proportion_difference
from robustvla.eval.sweep import SweepConfig, build_cells, episode_table, run_sweep
from robustvla.eval.table1 import paired_episodes, table1_config

ROWS = ("clean", "environment/lighting", "environment/irrelevant_objects")
FULL_SCENE = {"fast_visuals": False, "lite": False}  # the meshes LIBERO ships, shadows and reflections on
TABLE1_LABEL, FULL_LABEL = "Table 1's scene", "full visuals and rendering"


def render_check_configs(profile, policy: str, rows=ROWS, episodes: int | None = None, workers: int | None = None) -> dict[str, SweepConfig]:
    """{label: sweep}: ``policy`` on ``rows`` with Table 1's env settings (Table 1's own cells)
    and with the full scene (:data:`FULL_SCENE`), ``episodes`` (default Table 1's) per (task, row)."""
    base = table1_config(profile, [policy], episodes=episodes, workers=workers)
    unknown = sorted(set(rows) - {"clean", *P.names()})
    if unknown:
        raise ValueError(f"unknown rows {unknown}; valid: clean, {', '.join(P.names())}")
    base = dataclasses.replace(base, perturbations=list(rows))
    return {TABLE1_LABEL: base, FULL_LABEL: dataclasses.replace(base, env=dataclasses.replace(base.env, **FULL_SCENE))}


def render_check_episodes(configs: dict[str, SweepConfig], root: Path) -> pd.DataFrame:
    """One row per stored episode of the configs' cells, ``scene`` naming the config; the
    columns of :func:`robustvla.eval.sweep.episode_table` plus ``scene`` and the env settings."""
    frames = []
    for label, cfg in configs.items():
        eps = episode_table(root, build_cells(cfg))
        if eps.empty:
            continue
        frames.append(eps.assign(scene=label, fast_visuals=cfg.env.fast_visuals, lite=cfg.env.lite))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def run_render_check(profile, policy: str, root: Path | None = None, rows=ROWS, episodes: int | None = None, workers: int | None = None, progress: bool = True) -> pd.DataFrame:
    """Run (or resume) both scenes' cells of ``policy``; their episodes (:func:`render_check_episodes`)."""
    configs = render_check_configs(profile, policy, rows, episodes, workers)
    for cfg in configs.values():
        run_sweep(cfg, root=root, progress=progress)
    return render_check_episodes(configs, root if root is not None else results_dir(configs[TABLE1_LABEL].profile))


def render_check_table(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per row: paired episodes (both scenes finished: errors are left out and counted), each
    scene's success rate, the difference (full minus Table 1's scene) with its 95% interval, and
    the exact McNemar p."""
    if episodes.empty:
        raise ValueError("no stored episodes for the render check")
    pairs = paired_episodes(episodes.assign(policy=episodes.scene), TABLE1_LABEL, FULL_LABEL)  # Table 1's pairing, the scene in the policy's place
    errors = episodes[episodes.outcome == "error"]
    rows = []
    for row in [r for r in ROWS if r in set(pairs.perturbation)] + sorted(set(pairs.perturbation) - set(ROWS)):
        p = pairs[pairs.perturbation == row]
        a_ok, b_ok = p.a.to_numpy(bool), p.b.to_numpy(bool)
        d, test = paired_proportion_difference(a_ok, b_ok), mcnemar_exact(a_ok, b_ok)
        rows.append({"perturbation": row, "episodes": len(p), "table1_rate": a_ok.mean(), "full_rate": b_ok.mean(), "difference": d["diff"],
                     "low": d["ci_low"], "high": d["ci_high"], "table1_only": test["a_only"], "full_only": test["b_only"], "mcnemar_p": test["p_value"],
                     "errors": int((errors.perturbation == row).sum())})
    return pd.DataFrame(rows)


def render_check_markdown(table: pd.DataFrame, policy_label: str, profile: str, command: str, machine: str) -> str:
    """The report: what was run, the paired table, and a reading computed from it."""
    lines = [
        f"# Table 1's environment rows under the full scene (profile `{profile}`)", "",
        f"{policy_label} on each row twice: with Table 1's scene (the profile's fast visuals and lite rendering) and with the full visuals "
        "and full rendering (LIBERO's meshes, shadows and reflections), on the same paired episodes (same init states and seeds). "
        f"Differences are full minus Table 1's scene, with Newcombe's 95% interval; McNemar is exact. Made by `{command}` on {machine}.", "",
        "| row | pairs | Table 1's scene | full scene | difference [95% CI] | discordant (Table 1's only / full only) | McNemar p | errors |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in table.itertuples():
        lines.append(f"| {r.perturbation} | {r.episodes} | {r.table1_rate:.0%} | {r.full_rate:.0%} | {r.difference * 100:+.0f} pts [{r.low * 100:+.0f}, {r.high * 100:+.0f}] "
                     f"| {r.table1_only} / {r.full_only} | {r.mcnemar_p:.3g} | {r.errors} |")
    changed = table[table.mcnemar_p < 0.05]
    lines += ["", "Reading (computed): " + (
        "no row differs between the two scenes at p < 0.05, so the rendering settings do not explain these rates at this episode count."
        if changed.empty else f"{', '.join(changed.perturbation)} differ between the scenes at p < 0.05 (uncorrected).")]
    return "\n".join(lines) + "\n"


__all__ = ["FULL_LABEL", "FULL_SCENE", "ROWS", "TABLE1_LABEL", "render_check_configs", "render_check_episodes", "render_check_markdown", "render_check_table", "run_render_check"]
