"""BYOVLA's probe around a greedy policy: one row per probe image (``RunnerSampler.greedy``,
BYOVLA key tag ``-greedy1``) against N rows (the flow policy's sampling, which a greedy policy
answers with N equal rows), side by side in one process, alternated rounds, one torch thread.

The ``small`` OpenVLA-style policy (random weights: the compute of a trained one) in
libero_spatial task 0 at the cpu profile's env settings (128 px, fast visuals, lite render), with
BYOVLA's published config (N = 5). Prints seconds per BYOVLA query for each mode, the ratio, and
whether both modes found the same regions sensitive with the same Deltas. Run from the repo root
with nothing else heavy running::

    .venv/bin/python benchmarks/byovla_greedy_probe.py [--queries 8] [--rounds 3] [--policy openvla]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=8, help="BYOVLA queries per round and mode")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--policy", default="openvla", choices=["openvla", "pi0_fast"])
    args = ap.parse_args()
    torch.set_num_threads(1)
    import robustvla.envs as envs
    from robustvla.baselines.byovla import BYOVLA
    from robustvla.policies import PolicyRunner
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.profiles import get_profile
    from robustvla.robust.data import InMemoryDemos
    from robustvla.robust.trainer import TrainArgs, build_policy

    prof = get_profile("cpu")
    chunk = 1 if args.policy == "openvla" else 10
    with tempfile.TemporaryDirectory() as tmp:
        demos = InMemoryDemos(make_fake_dataset(Path(tmp) / "fake", episodes=2, length=12, resolution=64), chunk_size=chunk, resolution=64)
        torch.manual_seed(0)
        runner = PolicyRunner(*build_policy(TrainArgs(dataset="-", policy=args.policy, size="small"), demos))
    env = envs.make("libero_spatial", task=0, **prof.env_kwargs())
    obs, _ = env.reset(seed=0, options={"init_state": 0})
    byovla = {greedy: BYOVLA(runner, env, seed=0) for greedy in (True, False)}
    byovla[False].sampler.greedy = False  # N rows per image
    assert byovla[True].sampler.greedy, "the policy should decode greedily"
    times, probes = {g: [] for g in byovla}, {}
    for _ in range(args.rounds + 1):  # the first round warms up and is dropped
        for greedy, b in byovla.items():
            b.reset(seed=0)
            t0 = time.perf_counter()
            for _ in range(args.queries):
                b.select_chunk(obs)
            times[greedy].append((time.perf_counter() - t0) / args.queries)
            probes[greedy] = b.last_query
    env.close()
    one, n = statistics.median(times[True][1:]), statistics.median(times[False][1:])
    same = [(p.name, p.sensitive) for p in probes[True].probes] == [(p.name, p.sensitive) for p in probes[False].probes]
    gap = max(abs(a.delta - b.delta) for a, b in zip(probes[True].probes, probes[False].probes, strict=True))
    print(f"{platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread; {args.policy} small, "
          f"{len(probes[True].probes)} regions, {args.queries} queries x {args.rounds} rounds per mode")
    print("| probe rows per image | s per BYOVLA query (median of rounds) |")
    print("|---|---|")
    print(f"| N = {byovla[True].config.n_samples} (as sampled) | {n:.3f} |")
    print(f"| 1 (greedy) | {one:.3f} |")
    print(f"ratio {n / one:.2f}x; same regions sensitive: {same}; largest Delta difference {gap:.2e}")


if __name__ == "__main__":
    main()
