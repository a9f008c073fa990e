"""What BYOVLA's probe finds in operation, per backbone.

BYOVLA(pi0) costs pi0 18.8 points over the 17 rows (Table 1) while BYOVLA(OpenVLA-style) does
no harm (Table 7). This module measures the step in between: in clean episodes of BYOVLA around
each policy (its own rollouts, as the sweeps run it), at every query, how many of the
task-irrelevant regions the probe judges sensitive (``Delta >= threshold``) and whether the frame
is edited before the policy's final call.

One row per (policy, task, episode, query, region): the region's kind and size, its Delta (env
action units, translation only, over the executed steps, as :mod:`robustvla.baselines.byovla`
defines it), whether it was sensitive, whether the query's frame was edited, and the episode's
outcome (a query with no task-irrelevant region in view would leave no row; every LIBERO frame
shows at least the table and the walls). :func:`probe_summary` gives per policy: queries, edited queries, regions probed, the
sensitive share, Delta's quartiles and the share of regions whose Delta is exactly 0 (a greedy
token head whose argmax did not move).

The rows are a deterministic measurement (seeded episodes and probe draws), so
:func:`probe_or_committed` reuses the rows committed in a report folder when they were made with
the same settings: BYOVLA's version around each policy (its checkpoint's content hash among it),
the tasks, episodes and env settings (:func:`probe_settings`).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from robustvla.profiles import render_settings

#: clean BYOVLA episodes per task and backbone that 06_openvla_table's probe runs, per profile (default 2)
PROBE_EPISODES = {"smoke": 1}


def probe_episodes_per_task(profile) -> int:
    """The probe's episodes per task and backbone at ``profile`` (:data:`PROBE_EPISODES`, else 2).

    >>> probe_episodes_per_task("smoke"), probe_episodes_per_task("cpu")
    (1, 2)
    """
    from robustvla.profiles import get_profile

    return PROBE_EPISODES.get(get_profile(profile).name, 2)


#: the committed data of the probe in a report folder: one row per probed region, and how it was made
PROBE_CSV, PROBE_RUN = "byovla_probe_queries.csv", "byovla_probe_run.json"
PROBE_COLUMNS = ("policy", "spec", "task", "episode", "query", "region", "kind", "pixels", "delta", "sensitive", "edited", "success")


class _ProbeLog:
    """A BYOVLA policy that keeps what its probe found at every query (``rows``)."""

    def __init__(self, byovla):
        self.byovla, self.rows = byovla, []
        self.needs_images, self.n_action_steps = byovla.needs_images, byovla.n_action_steps

    def reset(self, seed: int | None = None) -> None:
        self.byovla.reset(seed)

    def select_chunk(self, obs: dict):
        chunk = self.byovla.select_chunk(obs)
        done, query = self.byovla.last_query, self.byovla.counters["byovla_queries"] - 1
        edited = done.edited is not None
        self.rows += [{"query": query, "region": p.name, "kind": p.kind, "pixels": int(p.pixels), "delta": float(p.delta), "sensitive": bool(p.sensitive),
                       "edited": edited} for p in done.probes]
        return chunk


def probe_episodes(specs: dict[str, str], suite: str, tasks, episodes: int, resolution: int, n_action_steps: int,
                   visuals: dict | None = None, max_steps: int | None = None, progress: bool = True) -> pd.DataFrame:
    """Clean episodes of BYOVLA around each of ``specs`` ({label: policy spec}): ``episodes`` per
    task of ``tasks`` (episode ``i``: init state ``i``, seed ``i``, the same for every policy),
    ``max_steps`` (None: the suite's limit). One row per probed region (:data:`PROBE_COLUMNS`)."""
    from tqdm.auto import tqdm

    from robustvla import envs  # heavy: mujoco
    from robustvla.eval import harness
    from robustvla.eval.rollout import rollout

    if not specs:
        raise ValueError("probe_episodes needs at least one policy: specs is {label: policy spec}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1 per task, got {episodes}")
    visuals = render_settings(visuals)
    every = math.gcd(*(harness.steps_per_query(spec, n_action_steps) for spec in specs.values()))  # a fresh frame at every query of each
    rows = []
    bar = tqdm(total=len(tasks) * episodes * len(specs), desc="BYOVLA probe episodes", disable=not progress)
    for task in tasks:
        env = envs.make(suite, task=int(task), resolution=resolution, render_every=every, **visuals)
        try:
            for label, spec in specs.items():
                log = _ProbeLog(harness.make_policy(harness.BYOVLA_PREFIX + spec, env))
                for i in range(episodes):
                    log.rows = []
                    res = rollout(env, log, seed=i, init_state=i, max_steps=max_steps, n_action_steps=n_action_steps)
                    rows += [{"policy": label, "spec": spec, "task": int(task), "episode": i, **r, "success": bool(res.success)} for r in log.rows]
                    bar.update(1)
        finally:
            env.close()
    bar.close()
    return pd.DataFrame(rows, columns=list(PROBE_COLUMNS))


def probe_settings(specs: dict[str, str], suite: str, tasks, episodes: int, resolution: int, n_action_steps: int,
                   visuals: dict | None = None, max_steps: int | None = None) -> dict:
    """What the probe's rows depend on, JSON-ready: BYOVLA's version around each policy of
    ``specs`` (the wrapped checkpoint's content hash, BYOVLA's and OpenCV's versions) and the
    episodes' settings, as :func:`probe_episodes` takes them."""
    from robustvla.eval.harness import BYOVLA_PREFIX, policy_version

    return {"versions": {label: policy_version(BYOVLA_PREFIX + spec) for label, spec in specs.items()}, "suite": suite, "tasks": [int(t) for t in tasks],
            "episodes": int(episodes), "resolution": int(resolution), "n_action_steps": int(n_action_steps),
            "visuals": render_settings(visuals), "max_steps": max_steps}


def committed_probe(out_dir: str | Path, settings: dict) -> tuple[pd.DataFrame, dict] | None:
    """The rows committed in ``out_dir`` and how they were made, when made with ``settings``; else None."""
    from robustvla.reports import read_committed_csv

    csv, run = Path(out_dir) / PROBE_CSV, Path(out_dir) / PROBE_RUN
    if not (csv.exists() and run.exists()):
        return None
    made = json.loads(run.read_text())
    return (read_committed_csv(csv), made) if made.get("settings") == settings else None


def probe_or_committed(out_dir: str | Path, specs: dict[str, str], suite: str, tasks, episodes: int, resolution: int, n_action_steps: int,
                       visuals: dict | None = None, max_steps: int | None = None, made: dict | None = None, progress: bool = True) -> tuple[pd.DataFrame, dict]:
    """The probe's rows and how they were made: those committed in ``out_dir`` when their settings
    are these (:func:`committed_probe`), else :func:`probe_episodes` run now, ``made`` (command,
    machine) completed with the settings, the threshold and the minutes it took."""
    from robustvla.baselines.byovla import BYOVLAConfig

    settings = probe_settings(specs, suite, tasks, episodes, resolution, n_action_steps, visuals, max_steps)
    found = committed_probe(out_dir, settings)
    if found is not None:
        return found
    started = time.time()
    rows = probe_episodes(specs, suite, tasks, episodes, resolution, n_action_steps, visuals, max_steps, progress=progress)
    return rows, {**(made or {}), "policies": dict(specs), "threshold": BYOVLAConfig().threshold, "minutes": round((time.time() - started) / 60, 1), "settings": settings}


def edited_queries(rows: pd.DataFrame) -> tuple[pd.Series, pd.Series]:
    """Of one policy's rows: whether each query (task, episode, query) was edited, and each
    episode's (task, episode) share of edited queries."""
    per_query = rows.groupby(["task", "episode", "query"]).edited.first()
    return per_query, per_query.groupby(level=["task", "episode"]).mean()


def probe_summary(rows: pd.DataFrame) -> pd.DataFrame:
    """Per policy (in order of appearance): queries, edited queries, regions probed, sensitive
    regions, Delta's quartiles and the share of regions with Delta exactly 0, overall and per kind.

    >>> r = pd.DataFrame({"policy": ["a"] * 4, "task": 0, "episode": 0, "query": [0, 0, 1, 1], "kind": ["object", "background"] * 2,
    ...                   "delta": [0.0, 0.01, 0.0, 0.0], "sensitive": [False, True, False, False], "edited": [True, True, False, False]})
    >>> s = probe_summary(r).iloc[0]; int(s.episodes), int(s.queries), int(s.edited_queries), int(s.regions), float(s.zero_share)
    (1, 2, 1, 4, 0.75)
    """
    out = []
    for policy in dict.fromkeys(rows.policy):
        mine = rows[rows.policy == policy]
        per_query, share = edited_queries(mine)
        q25, q50, q75 = np.percentile(mine.delta, [25, 50, 75]) if len(mine) else (np.nan,) * 3
        row = {"policy": policy, "episodes": len(share), "queries": len(per_query), "edited_queries": int(per_query.sum()),
               "episode_edited_min": float(share.min()), "episode_edited_max": float(share.max()), "regions": len(mine),
               "sensitive": int(mine.sensitive.sum()), "delta_q25": q25, "delta_median": q50, "delta_q75": q75, "zero_share": float((mine.delta == 0).mean()) if len(mine) else np.nan}
        for kind in ("object", "background"):
            k = mine[mine.kind == kind]
            row[f"{kind}_regions"], row[f"{kind}_sensitive"] = len(k), int(k.sensitive.sum())
            row[f"{kind}_delta_median"] = float(k.delta.median()) if len(k) else np.nan
        out.append(row)
    return pd.DataFrame(out)


def probe_markdown(summary: pd.DataFrame, made: dict) -> str:
    """The report: per policy how often the probe flags a region and edits the frame (``made``:
    how the rows were made, the suite, tasks and episodes among its ``settings``)."""
    settings = made.get("settings", {})
    lines = ["# What BYOVLA's probe finds in operation, per backbone (Table 1's BYOVLA(pi0), Table 7's BYOVLA(OpenVLA-style))", "",
             f"Made by `{made.get('command', '?')}` on {made.get('machine', '?')}. Clean episodes of BYOVLA around each policy, as the sweeps run it "
             f"({settings.get('suite', '?')} tasks {settings.get('tasks', '?')}, {settings.get('episodes', '?')} per task: episode i from init state i with seed i, the same for every policy). "
             f"At every query the probe scores each task-irrelevant region; it is sensitive when its Delta >= {made.get('threshold', '?')} "
             "(env action units, translation, over the policy's executed steps; BYOVLA's published threshold, not tuned), and a query with a sensitive region "
             "has its frame edited (objects inpainted, backgrounds recoloured) before the policy's final call.", "",
             "| BYOVLA around | episodes | queries | edited queries | edited, per episode (min to max) | regions probed | sensitive | objects sensitive | backgrounds sensitive | Delta median [q25, q75] | Delta exactly 0 |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary.itertuples():
        lines.append(f"| {r.policy} | {r.episodes} | {r.queries} | {r.edited_queries} ({100 * r.edited_queries / max(r.queries, 1):.1f}%) | "
                     f"{100 * r.episode_edited_min:.0f}% to {100 * r.episode_edited_max:.0f}% | {r.regions} | {r.sensitive} ({100 * r.sensitive / max(r.regions, 1):.1f}%) | "
                     f"{r.object_sensitive} of {r.object_regions} | {r.background_sensitive} of {r.background_regions} | "
                     f"{r.delta_median:.4f} [{r.delta_q25:.4f}, {r.delta_q75:.4f}] | {100 * r.zero_share:.1f}% |")
    if made.get("minutes") is not None:
        lines += ["", f"The probe episodes took {made['minutes']} min on that machine."]
    lines += ["", "The queries of one episode follow one trajectory and are not independent: the per-episode range, not a pooled interval, "
              "says how much the share varies. One row per probed region is in `byovla_probe_queries.csv`."]
    return "\n".join(lines) + "\n"


__all__ = ["PROBE_COLUMNS", "PROBE_CSV", "PROBE_EPISODES", "PROBE_RUN", "committed_probe", "edited_queries", "probe_episodes", "probe_episodes_per_task", "probe_markdown", "probe_or_committed",
           "probe_settings", "probe_summary"]
