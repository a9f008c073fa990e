"""Inference time per query and per episode (the paper's Fig. 4b): policies and BYOVLA around one
of them, side by side on the same observations.

Queries: one clean episode of the wrapped policy gives the observations and the simulator state at
each (BYOVLA's segmentation stand-in reads the simulator, so the state is restored before every
timed call). At each observation every policy is timed in turn (``select_chunk``, interleaved, so
a slow spell of the machine hits all of them); BYOVLA's forward passes per query, its time split
into segmentation, probe, inpainting and the final call, and the probe's noise floor are recorded.
Episodes: fixed-length episodes with success hidden (a faster success flatters no one), every
policy on the same seeds and init states.

BYOVLA is timed as the evaluation runs it (its probe images in one batched forward pass) and,
with ``sequential_probe``, also with one forward pass per probe image, as published
(``BYOVLAConfig.batched_probe=False``): the same decisions, the published cost structure.

Our BYOVLA drops its VLM, its segmenter and LaMa: the measured ratio is a lower bound of the
published 50.6x. :func:`measure_inference_speed` adds an *estimate* of those parts only from costs
it is given, marked as an estimate.
"""

from __future__ import annotations

import math
import time

import gymnasium as gym
import numpy as np

from robustvla.baselines.byovla import noise_floor
from robustvla.eval import harness
from robustvla.eval.rollout import _reset_policy, rollout
from robustvla.profiles import render_settings

PUBLISHED_RATIO = 50.6  # BYOVLA / RobustVLA time per episode (paper, Fig. 4b)


class HideSuccess(gym.Wrapper):
    """Episodes run to their step limit: success is never reported to the rollout."""

    def step(self, action):
        obs, reward, _, truncated, info = self.env.step(action)
        return obs, reward, False, truncated, {**info, "success": False, "is_success": False}


def _quartiles(xs: list[float]) -> dict:
    q = np.percentile(xs, [25, 50, 75]) if xs else [float("nan")] * 3
    return {"q25": float(q[0]), "median": float(q[1]), "q75": float(q[2]), "n": len(xs)}


def collect_observations(env, policy, n: int, n_action_steps: int, seed: int = 0) -> list[tuple[dict, np.ndarray]]:
    """``n`` query observations of one clean episode of ``policy`` and the simulator state at each."""
    obs, _ = env.reset(seed=seed, options={"init_state": 0})
    _reset_policy(policy, seed)
    out = []
    while len(out) < n:
        out.append((obs, env.unwrapped.get_sim_state()))
        for action in policy.select_chunk(obs)[:n_action_steps]:
            obs, *_ = env.step(action)
    return out


def time_queries(env, policies: dict, byovla_label: str, observations) -> dict:
    """Per-query seconds of every policy at the same observations, BYOVLA's split and forwards."""
    seconds = {label: [] for label in policies}
    splits, forwards = [], []
    for obs, state in observations:
        for label, pol in policies.items():
            env.unwrapped.set_sim_state(state)
            t0 = time.perf_counter()
            pol.select_chunk(obs)
            seconds[label].append(time.perf_counter() - t0)
            if label == byovla_label:
                splits.append(pol.last_query.seconds)
                forwards.append(pol.last_query.forward_passes)
    return {"seconds": seconds, "splits": splits, "forwards": forwards}


def time_episodes(env, policies: dict, byovla_label: str, episodes: int, episode_steps: int, n_action_steps: int) -> dict:
    """Policy seconds of fixed-length episodes (success hidden), every policy on the same seeds."""
    hidden = HideSuccess(env)
    out = {label: [] for label in policies}
    for ep in range(episodes):
        for label, pol in policies.items():
            res = rollout(hidden, pol, seed=ep, init_state=ep, max_steps=episode_steps, n_action_steps=n_action_steps)
            out[label].append(res.policy_seconds)
    return {"episode_steps": episode_steps, "policy_seconds": {k: _quartiles(v) for k, v in out.items()}, "raw_seconds": out,
            "ratio": {label: _quartiles([bq / q for bq, q in zip(out[byovla_label], xs, strict=True)]) for label, xs in out.items() if label != byovla_label}}


def measure_inference_speed(specs: dict[str, str], byovla_of: str | None = None, suite: str = "libero_spatial", task: int = 0, resolution: int = 128,
                            n_action_steps: int = 5, queries: int = 10, noise_floor_pairs: int = 5, episodes: int = 0, episode_steps: int = 100,
                            estimates: dict[str, float | None] | None = None, sequential_probe: bool = True, visuals: dict | None = None) -> dict:
    """The report (a dict, JSON-ready) for policies ``specs`` ({label: spec}) and BYOVLA around
    ``byovla_of`` (default the first). ``estimates``: seconds of the dropped parts (``vlm_seconds``
    once per episode, ``segmenter_seconds`` per query, ``inpaint_seconds`` per edited query).
    ``sequential_probe``: also time BYOVLA with one forward pass per probe image. ``visuals``: the
    env's ``lite`` and ``fast_visuals`` (default full visuals). Pass the profile's: rendering is
    outside every timed call, and BYOVLA's probe then sees the scene the sweeps evaluate it in."""
    import dataclasses

    from robustvla.baselines.byovla import BYOVLA

    from robustvla import envs  # heavy: mujoco

    wrapped = byovla_of or next(iter(specs))
    if wrapped not in specs:
        raise ValueError(f"byovla_of {wrapped!r} is not a policy label; valid: {', '.join(specs)}")
    visuals = render_settings(visuals)
    env = envs.make(suite, task=task, resolution=resolution, **visuals)
    try:
        # render at every query of every policy (harness.steps_per_query); policy seconds exclude rendering
        env.render_every = math.gcd(*(harness.steps_per_query(spec, n_action_steps) for spec in specs.values()))
        policies = {label: harness.make_policy(spec, env) for label, spec in specs.items()}
        byovla_label = f"BYOVLA({wrapped})"
        policies[byovla_label] = harness.make_policy(harness.BYOVLA_PREFIX + specs[wrapped], env)  # the same loaded policy inside
        sequential_label = None
        if sequential_probe:
            sequential_label = f"{byovla_label}, one pass per image"
            inner = policies[byovla_label]
            policies[sequential_label] = BYOVLA(inner.policy, env, config=dataclasses.replace(inner.config, batched_probe=False), seed=inner.seed)
        observations = collect_observations(env, policies[wrapped], queries, n_action_steps)
        res = time_queries(env, policies, byovla_label, observations)
        b = policies[byovla_label]
        env.unwrapped.set_sim_state(observations[0][1])
        floor = noise_floor(b, observations[0][0], pairs=noise_floor_pairs)
        report = {
            "settings": {"suite": suite, "task": task, "resolution": resolution, "n_action_steps": n_action_steps, "queries": queries,
                         "noise_floor_pairs": noise_floor_pairs, "episodes": episodes, "episode_steps": episode_steps, **visuals},
            "policies": dict(specs), "byovla_label": byovla_label, "byovla_sequential_label": sequential_label,
            "raw_query_seconds": res["seconds"],
            "query_seconds": {label: _quartiles(xs) for label, xs in res["seconds"].items()},
            "ratio_per_query": {label: _quartiles([bq / q for bq, q in zip(res["seconds"][byovla_label], xs, strict=True)])
                                for label, xs in res["seconds"].items() if label != byovla_label},
            "byovla_forward_passes_per_query": _quartiles([float(f) for f in res["forwards"]]),
            "byovla_batched_probe": b.batched,
            "byovla_split_seconds": {k: _quartiles([s[k] for s in res["splits"]]) for k in ("segmentation", "probe", "inpainting", "final")},
            "byovla_edited_queries": b.counters["byovla_edits"],
            "noise_floor_delta": {"values": floor, "threshold": b.config.threshold, "units": "env action units (7-d OSC delta in [-1, 1], after the postprocessor's unnormalisation)"},
            "config": {k: getattr(b.config, k) for k in b.config.__dataclass_fields__},
        }
        if episodes:
            report["episodes"] = time_episodes(env, policies, byovla_label, episodes, episode_steps, n_action_steps)
    finally:
        env.close()
    est = {k: (estimates or {}).get(k) for k in ("vlm_seconds", "segmenter_seconds", "inpaint_seconds")}
    if any(v is not None for v in est.values()):
        q, edits = len(observations), report["byovla_edited_queries"]
        added = (est["vlm_seconds"] or 0.0) / max(q, 1) + (est["segmenter_seconds"] or 0.0) + (est["inpaint_seconds"] or 0.0) * edits / max(q, 1)
        report["estimate_with_dropped_parts"] = {
            "ESTIMATE": "not measured: the given costs of the dropped VLM, segmenter and LaMa, added per query",
            "given": est, "added_seconds_per_query": added,
            "ratio_per_query": {label: (report["query_seconds"][byovla_label]["median"] + added) / v["median"]
                                for label, v in report["query_seconds"].items() if label != byovla_label},
        }
    return report


def to_markdown(r: dict) -> str:
    """The report as markdown."""
    byovla_label = r["byovla_label"]
    lines = ["# Inference time per query (Fig. 4b)", "",
             "Our BYOVLA drops the VLM, the segmenter and LaMa (simulator segmentation, the task's objects of interest, "
             "cv2.inpaint): the measured ratio is a lower bound of the published 50.6x.", "",
             "| policy | s/query median [q25, q75] | BYOVLA / policy per query, median [q25, q75] |", "|---|---|---|"]
    for label, q in r["query_seconds"].items():
        ratio = r["ratio_per_query"].get(label)
        d = 1 if ratio and ratio["median"] >= 1 else 2  # a ratio under 1 (batched over one pass per image) needs two decimals
        rtxt = f"{ratio['median']:.{d}f}x [{ratio['q25']:.{d}f}, {ratio['q75']:.{d}f}]" if ratio else "-"
        lines.append(f"| {label} | {q['median']:.4f} [{q['q25']:.4f}, {q['q75']:.4f}] | {rtxt} |")
    f = r["byovla_forward_passes_per_query"]
    probe = (f"the probe's images batched, {r['config']['n_samples']} rows each" if r.get("byovla_batched_probe")
             else f"one pass of batch {r['config']['n_samples']} per probe image")
    lines += ["", f"{byovla_label}: forward passes per query median {f['median']:.0f} [{f['q25']:.0f}, {f['q75']:.0f}] "
              f"({probe}, plus one final call); edited queries: {r['byovla_edited_queries']} of {f['n']}."]
    if r.get("byovla_sequential_label"):
        lines += ["", f"{r['byovla_sequential_label']}: the same BYOVLA with one forward pass per probe image, as published "
                  f"(`batched_probe=False`); its ratio above is {byovla_label} over it."]
    lines += ["",
              "| BYOVLA part | s/query median [q25, q75] |", "|---|---|"]
    for k, q in r["byovla_split_seconds"].items():
        lines.append(f"| {k} | {q['median']:.4f} [{q['q25']:.4f}, {q['q75']:.4f}] |")
    nf = r["noise_floor_delta"]
    lines += ["", f"Probe noise floor (Delta between two clean probes with different noise, {nf['units']}): "
              + ", ".join(f"{v:.4g}" for v in nf["values"]) + f"; threshold {nf['threshold']}."]
    if "episodes" in r:
        e = r["episodes"]
        lines += ["", f"Fixed-length episodes ({e['episode_steps']} steps, success hidden): policy seconds per episode"]
        lines += [f"- {k}: median {v['median']:.2f} [{v['q25']:.2f}, {v['q75']:.2f}]" for k, v in e["policy_seconds"].items()]
        lines += [f"- BYOVLA / {k}: median {v['median']:.1f}x [{v['q25']:.1f}, {v['q75']:.1f}]" for k, v in e["ratio"].items()]
    if "estimate_with_dropped_parts" in r:
        e = r["estimate_with_dropped_parts"]
        lines += ["", f"**ESTIMATE** (not measured; given costs {e['given']}): +{e['added_seconds_per_query']:.3f} s/query -> "
                  + ", ".join(f"{k}: {v:.1f}x" for k, v in e["ratio_per_query"].items())]
    return "\n".join(lines) + "\n"



__all__ = ["PUBLISHED_RATIO", "HideSuccess", "collect_observations", "measure_inference_speed", "time_episodes", "time_queries", "to_markdown"]
