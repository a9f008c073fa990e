"""Policy query time under ``torch.no_grad`` (the query entry points before 2026-12-20) against
``torch.inference_mode`` (after), side by side in one process, alternated rounds, one torch
thread: seconds per query of the ``small`` pi0 (random weights, the same compute as a trained
one) alone and in lockstep batches, and whether the chunks are bit-identical. Run from the repo
root with nothing else heavy running::

    .venv/bin/python benchmarks/query_grad_mode.py [--queries 30] [--rounds 4] [--batches 1 4 8]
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


def _obs(rng: np.random.Generator, res: int) -> dict:
    return {"pixels": {k: rng.integers(0, 256, (res, res, 3), dtype=np.uint8) for k in ("image", "image2")},
            "agent_pos": rng.normal(size=8).astype(np.float32), "task": "put the cream cheese in the bowl"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=30, help="queries per round and mode")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 4, 8])
    ap.add_argument("--resolution", type=int, default=64)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from robustvla.eval.lockstep import BatchedRunner
    from robustvla.policies import PolicyRunner
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.robust.data import InMemoryDemos
    from robustvla.robust.trainer import TrainArgs, build_policy

    with tempfile.TemporaryDirectory() as tmp:
        demos = InMemoryDemos(make_fake_dataset(Path(tmp) / "fake", episodes=2, length=12, resolution=args.resolution), chunk_size=10, resolution=args.resolution)
        torch.manual_seed(0)
        runner = PolicyRunner(*build_policy(TrainArgs(dataset="-", size="small"), demos))
    rng = np.random.default_rng(0)
    observations = [_obs(rng, args.resolution) for _ in range(8)]
    modes = {"no_grad": torch.no_grad, "inference_mode": torch.inference_mode}
    print(f"{platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread; {args.queries} queries x {args.rounds} rounds per mode")
    print("| batch | no_grad s/query (median of rounds) | inference_mode s/query | ratio | chunks bit-identical |")
    print("|---|---|---|---|---|")
    for b in args.batches:
        br = BatchedRunner(runner, b)
        query = BatchedRunner.select_chunks.__wrapped__  # the body, run under each mode
        times, outs = {m: [] for m in modes}, {m: [] for m in modes}
        for _ in range(args.rounds + 1):  # the first round warms up and is dropped
            for name, mode in modes.items():
                for slot in range(b):
                    br.reset_episode(slot, slot)
                got, t0 = [], time.perf_counter()
                with mode():
                    for q in range(args.queries):
                        got.append(query(br, {s: observations[(q + s) % 8] for s in range(b)}))
                times[name].append((time.perf_counter() - t0) / args.queries)
                outs[name] = got
        same = all(np.array_equal(x[s], y[s]) for x, y in zip(outs["no_grad"], outs["inference_mode"]) for s in x)
        ng, im = statistics.median(times["no_grad"][1:]), statistics.median(times["inference_mode"][1:])
        print(f"| {b} | {ng:.4f} | {im:.4f} | {ng / im:.2f}x | {same} |")


if __name__ == "__main__":
    main()
