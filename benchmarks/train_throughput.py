"""Training steps/s of two versions of the trainer, side by side: ``--before`` (a checkout of an
older commit) against this checkout, each through its own ``robustvla.robust.trainer.train`` (MLflow
logging, checkpoints and all), in alternated rounds on the same synthetic dataset.

    git worktree add --detach /tmp/rvla-before 36b300b
    .venv/bin/python benchmarks/train_throughput.py --before /tmp/rvla-before [--steps 60 --rounds 2]

Each run is a fresh process with ``PYTHONPATH`` set to its checkout, so the other version's code
runs on this environment's packages. Steps/s counts the steps after the first ``--warmup`` (the
first steps decode the frames and build the graph), from the trainer's per-step callback.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, tempfile, time
from pathlib import Path
import torch
from robustvla.policies.fake_data import make_fake_dataset
from robustvla.robust.trainer import TrainArgs, train
size, batch, steps, warmup, res, data = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), sys.argv[6]
make_fake_dataset(data, episodes=8, length=60, resolution=res)
stamps = {}
def mark(step, metrics):
    stamps[step] = time.perf_counter()
out = tempfile.mkdtemp(prefix="rvla-trainbench-")
args = TrainArgs(dataset=data, size=size, steps=steps, batch_size=batch, checkpoint_every=max(1, steps // 2), warmup_steps=5, profile="smoke")
train(args, progress=False, callback=mark, out_dir=out, num_threads=int(sys.argv[7]))
import robustvla
print(json.dumps({"steps_per_s": (steps - warmup) / (stamps[steps] - stamps[warmup]), "code": str(Path(robustvla.__file__).parent.parent)}))
"""


def run(code: Path, args, data: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code), "MLFLOW_TRACKING_URI": f"sqlite:///{tempfile.mkdtemp(prefix='rvla-trainbench-db-')}/mlflow.db"}
    out = subprocess.run([sys.executable, "-c", CHILD, args.size, str(args.batch), str(args.steps), str(args.warmup), str(args.resolution), str(data), str(args.threads)],
                         env=env, cwd=code, capture_output=True, text=True, check=False)  # cwd: python -c puts it first on sys.path
    if out.returncode:
        raise SystemExit(f"training with {code} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True, help="checkout of the older version")
    ap.add_argument("--size", default="small")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2, help="torch threads (the trainer uses all cores)")
    args = ap.parse_args()
    after = Path(__file__).resolve().parent.parent
    data = Path(tempfile.mkdtemp(prefix="rvla-trainbench-data-")) / "fake"
    rates: dict[str, list[float]] = {"before": [], "after": []}
    for _ in range(args.rounds):
        for label, code in (("before", args.before.resolve()), ("after", after)):
            got = run(code, args, data)
            assert Path(got["code"]) == code, f"imported robustvla from {got['code']}, not {code}"
            rates[label].append(got["steps_per_s"])
    b, a = statistics.median(rates["before"]), statistics.median(rates["after"])
    print(f"pi0 {args.size}, batch {args.batch}, {args.resolution} px, {args.threads} torch threads, {args.steps} steps ({args.warmup} warm-up) x {args.rounds} alternated rounds")
    print(f"before ({args.before}): {b:.2f} steps/s {[round(r, 2) for r in rates['before']]}")
    print(f"after  ({after}): {a:.2f} steps/s {[round(r, 2) for r in rates['after']]}")
    print(f"after / before: {a / b:.2f}x")


if __name__ == "__main__":
    main()
