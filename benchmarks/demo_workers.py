"""Demo generation over processes: the expert and rendering phases of ``robustvla demos``
(phases 1 and 2a) with one process and with two, side by side on the same tasks.

    .venv/bin/python benchmarks/demo_workers.py                       # tasks 0 and 1, 3 episodes each, 128 px
    .venv/bin/python benchmarks/demo_workers.py --tasks 0 1 2 3 --episodes 5

Each run stages a fresh dataset (``generate_trajectories`` then ``render_frames``) into a
temporary folder; the runs alternate (1 process, 2 processes, 1, ...). Both stagings are
checked to hold the same episodes with the same arrays (states, labels, simulator states and
rendered frames). The ratio is only as good as the machine is quiet: pause other jobs first.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from robustvla.data import demos as D


def stage(cfg: D.DemoConfig, staging: Path, workers: int) -> dict[str, float]:
    """Seconds of phase 1 (expert) and phase 2a (rendering) of ``cfg`` with ``workers`` processes."""
    t0 = time.perf_counter()
    D.generate_trajectories(cfg, staging, workers=workers)
    t1 = time.perf_counter()
    D.render_frames(cfg, staging, workers=workers)
    return {"expert": t1 - t0, "rendering": time.perf_counter() - t1}


def same_staging(a: Path, b: Path) -> bool:
    """The same staged episodes, every array equal (trajectories and frames)."""
    names = sorted(p.relative_to(a) for p in a.rglob("*.npz"))
    if names != sorted(p.relative_to(b) for p in b.rglob("*.npz")) or not names:
        return False
    for rel in names:
        x, y = np.load(a / rel), np.load(b / rel)
        if sorted(x.files) != sorted(y.files) or not all(np.array_equal(x[k], y[k]) for k in x.files):
            return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--episodes", type=int, default=3, help="kept episodes per task")
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=1, help="runs of each process count")
    args = ap.parse_args()
    cfg = D.DemoConfig(tasks=tuple(args.tasks), episodes=args.episodes, resolution=args.resolution)
    counts = (1, 2)
    times: dict[int, list[dict[str, float]]] = {w: [] for w in counts}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for w in counts:
                times[w].append(stage(cfg, Path(tmp) / f"w{w}_{r}", w))
        same = same_staging(Path(tmp) / "w1_0", Path(tmp) / "w2_0")
    n = args.episodes * len(args.tasks)
    print(f"\n{n} kept episodes ({len(args.tasks)} tasks x {args.episodes}), {args.resolution} px; median of {args.repeats} run(s) each\n")
    print("| processes | expert s | rendering s | total s | episodes per minute |")
    print("|---:|---:|---:|---:|---:|")
    med = {w: {k: statistics.median(t[k] for t in times[w]) for k in ("expert", "rendering")} for w in counts}
    for w in counts:
        total = med[w]["expert"] + med[w]["rendering"]
        print(f"| {w} | {med[w]['expert']:.0f} | {med[w]['rendering']:.0f} | {total:.0f} | {60 * n / total:.1f} |")
    ratio = sum(med[1].values()) / sum(med[2].values())
    print(f"\n2 processes / 1 process episodes per minute: {ratio:.2f}x (expert {med[1]['expert'] / med[2]['expert']:.2f}x, rendering {med[1]['rendering'] / med[2]['rendering']:.2f}x)")
    print(f"same staged episodes and arrays: {same}")


if __name__ == "__main__":
    main()
