"""Inference time per query and per episode: policies and BYOVLA around one of them, side by side (Fig. 4b).

    .venv/bin/python benchmarks/inference_speed.py --policy pi0=<ckpt> --policy robustvla=<ckpt>
    .venv/bin/python benchmarks/inference_speed.py                  # a random-weight small pi0 (plumbing only)
    .venv/bin/python benchmarks/inference_speed.py --policy pi0=<ckpt> --episodes 3 --episode-steps 100 --out reports/cpu

Queries: one clean episode of the first policy gives ``--queries`` observations and the
simulator state at each (BYOVLA's segmentation stand-in reads the simulator, so the state is
restored before every timed call). At each observation every policy is timed in turn
(``select_chunk``, interleaved, so a slow spell of the machine hits all of them), and BYOVLA
around ``--byovla-of`` (default: the first policy): its forward passes per query, its time split
into segmentation, probe (the batched sampling forwards and the perturbations), inpainting and
the final call, and the probe's noise floor (Delta between two clean probes with different
noise, env action units). Reported: medians and quartiles of the per-query seconds and of the
per-query ratio BYOVLA / policy.

Episodes (``--episodes`` > 0): fixed-length episodes of ``--episode-steps`` steps (success is
hidden from the rollout, so that a faster success flatters no one), each policy on the same
seeds and init states, policy seconds per episode and their ratio.

Our BYOVLA drops its VLM (GPT-4o-mini, once per episode), its segmenter (Grounded-SAM2, per
query) and LaMa (per edited query): the measured ratio is a lower bound of the published one.
``--vlm-seconds``, ``--segmenter-seconds`` and ``--inpaint-seconds`` add an *estimate* of those
parts from costs you give (e.g. published ones); nothing is estimated without them.
Timings on a shared machine are noisy: compare ratios measured in one run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from robustvla.baselines.byovla import noise_floor
from robustvla.eval import harness
from robustvla.eval.rollout import _reset_policy, rollout


class HideSuccess(gym.Wrapper):
    """Episodes run to their step limit: success is never reported to the rollout."""

    def step(self, action):
        obs, reward, _, truncated, info = self.env.step(action)
        return obs, reward, False, truncated, {**info, "success": False, "is_success": False}


def _random_small_pi0(folder: Path, resolution: int) -> str:
    """A random-weight small pi0 checkpoint (plumbing and relative costs only)."""
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.robust.data import InMemoryDemos
    from robustvla.robust.trainer import TrainArgs, build_policy

    demos = InMemoryDemos(make_fake_dataset(folder / "fake", episodes=2, length=12, resolution=resolution), chunk_size=10, resolution=resolution)
    torch.manual_seed(0)
    policy, pre, post = build_policy(TrainArgs(dataset="-", size="small"), demos)
    for part in (policy, pre, post):
        part.save_pretrained(folder / "pretrained_model")
    return str(folder / "pretrained_model")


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


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", action="append", default=[], help="label=spec (a checkpoint folder, mlflow:<run id>, ...); repeat")
    ap.add_argument("--byovla-of", default=None, help="label of the policy BYOVLA wraps (default: the first)")
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--n-action-steps", type=int, default=5)
    ap.add_argument("--queries", type=int, default=10)
    ap.add_argument("--noise-floor-pairs", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=0)
    ap.add_argument("--episode-steps", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--vlm-seconds", type=float, default=None, help="estimate: seconds of one VLM call (once per episode)")
    ap.add_argument("--segmenter-seconds", type=float, default=None, help="estimate: seconds of one segmenter call (per query)")
    ap.add_argument("--inpaint-seconds", type=float, default=None, help="estimate: seconds of one LaMa call (per edited query)")
    ap.add_argument("--out", type=Path, default=None, help="folder for inference_speed.json and .md")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    from robustvla import envs

    specs = dict(p.split("=", 1) for p in args.policy)
    if not specs:
        specs = {"pi0 (random weights)": _random_small_pi0(Path(tempfile.mkdtemp()), args.resolution)}
    wrapped = args.byovla_of or next(iter(specs))
    if wrapped not in specs:
        raise ValueError(f"--byovla-of {wrapped!r} is not a policy label; valid: {', '.join(specs)}")
    env = envs.make(args.suite, task=args.task, resolution=args.resolution)
    env.render_every = args.n_action_steps
    policies = {label: harness.make_policy(spec, env) for label, spec in specs.items()}
    byovla_label = f"BYOVLA({wrapped})"
    policies[byovla_label] = harness.make_policy(harness.BYOVLA_PREFIX + specs[wrapped], env)  # the same loaded policy inside
    observations = collect_observations(env, policies[wrapped], args.queries, args.n_action_steps)
    res = time_queries(env, policies, byovla_label, observations)
    b = policies[byovla_label]
    env.unwrapped.set_sim_state(observations[0][1])
    floor = noise_floor(b, observations[0][0], pairs=args.noise_floor_pairs)
    report = {
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "policies": specs,
        "query_seconds": {label: _quartiles(xs) for label, xs in res["seconds"].items()},
        "ratio_per_query": {label: _quartiles([bq / q for bq, q in zip(res["seconds"][byovla_label], xs, strict=True)])
                            for label, xs in res["seconds"].items() if label != byovla_label},
        "byovla_forward_passes_per_query": _quartiles([float(f) for f in res["forwards"]]),
        "byovla_split_seconds": {k: _quartiles([s[k] for s in res["splits"]]) for k in ("segmentation", "probe", "inpainting", "final")},
        "byovla_edited_queries": None,
        "noise_floor_delta": {"values": floor, "threshold": b.config.threshold, "units": "env action units (7-d OSC delta in [-1, 1], after the postprocessor's unnormalisation)"},
        "config": {k: getattr(b.config, k) for k in b.config.__dataclass_fields__},
    }
    report["byovla_edited_queries"] = b.counters["byovla_edits"]
    if args.episodes:
        report["episodes"] = time_episodes(env, specs, policies, byovla_label, args)
    est = {k: getattr(args, k) for k in ("vlm_seconds", "segmenter_seconds", "inpaint_seconds")}
    if any(v is not None for v in est.values()):
        q = len(observations)
        edits = b.counters["byovla_edits"]
        added = (est["vlm_seconds"] or 0.0) / max(q, 1) + (est["segmenter_seconds"] or 0.0) + (est["inpaint_seconds"] or 0.0) * edits / max(q, 1)
        report["estimate_with_dropped_parts"] = {
            "ESTIMATE": "not measured: the given costs of the dropped VLM, segmenter and LaMa, added per query",
            "given": est, "added_seconds_per_query": added,
            "ratio_per_query": {label: (report["query_seconds"][byovla_label]["median"] + added) / v["median"]
                                for label, v in report["query_seconds"].items() if label != byovla_label},
        }
    text = to_markdown(report, byovla_label)
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "inference_speed.json").write_text(json.dumps(report, indent=1, default=str))
        (args.out / "inference_speed.md").write_text(text)
    env.close()
    return report


def time_episodes(env, specs: dict, policies: dict, byovla_label: str, args) -> dict:
    """Policy seconds of fixed-length episodes (success hidden), every policy on the same seeds."""
    hidden = HideSuccess(env)
    out = {label: [] for label in policies}
    for ep in range(args.episodes):
        for label, pol in policies.items():
            res = rollout(hidden, pol, seed=ep, init_state=ep, max_steps=args.episode_steps, n_action_steps=args.n_action_steps)
            out[label].append(res.policy_seconds)
    return {"episode_steps": args.episode_steps, "policy_seconds": {k: _quartiles(v) for k, v in out.items()},
            "ratio": {label: _quartiles([bq / q for bq, q in zip(out[byovla_label], xs, strict=True)]) for label, xs in out.items() if label != byovla_label}}


def to_markdown(r: dict, byovla_label: str) -> str:
    lines = ["# Inference time per query (Fig. 4b)", "",
             "Our BYOVLA drops the VLM, the segmenter and LaMa (simulator segmentation, the task's objects of interest, "
             "cv2.inpaint): the measured ratio is a lower bound of the published 50.6x.", "",
             "| policy | s/query median [q25, q75] | BYOVLA / policy per query, median [q25, q75] |", "|---|---|---|"]
    for label, q in r["query_seconds"].items():
        ratio = r["ratio_per_query"].get(label)
        rtxt = f"{ratio['median']:.1f}x [{ratio['q25']:.1f}, {ratio['q75']:.1f}]" if ratio else "-"
        lines.append(f"| {label} | {q['median']:.4f} [{q['q25']:.4f}, {q['q75']:.4f}] | {rtxt} |")
    f = r["byovla_forward_passes_per_query"]
    lines += ["", f"{byovla_label}: forward passes per query median {f['median']:.0f} [{f['q25']:.0f}, {f['q75']:.0f}] "
              f"(probes of batch {r['config']['n_samples']}, plus one final call); edited queries: {r['byovla_edited_queries']} of {f['n']}.", "",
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


if __name__ == "__main__":
    main()
