"""Demo writing (phase 2b of ``robustvla demos``): episodes written per minute, the former
writer against the current one, side by side on the same staged episodes.

    .venv/bin/python benchmarks/demo_writing.py                        # stages 4 episodes of task 0 first
    .venv/bin/python benchmarks/demo_writing.py --staging DIR --episodes 6 --repeats 2

``--staging`` is a ``<name>.staging`` folder of ``robustvla demos`` with rendered frames (its
``trajectories/`` and ``frames/``), read only; without it the expert generates and renders
``--episodes`` episodes of ``--task`` into a temporary folder (minutes). The former writer
indexed the lazily loaded ``.npz`` files once per frame (each index decompresses the whole
array again) and encoded the PNGs synchronously; the current one is
:func:`robustvla.data.demos.write_lerobot_dataset` (each array decompressed once, lerobot's
async image writer; also shown with synchronous PNG writing). The runs alternate (former, current, former, ...); each writes a fresh
dataset. Both datasets are checked to be the same: every file byte for byte, except that a
parquet file is compared as its table (the schema metadata of ``datasets`` holds a random
fingerprint that differs between any two builds, so the manifest's content hash does too), and
every loaded frame's tensors.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from robustvla.data import demos as D
from robustvla.data.features import ACTION_KEY, IMAGE_KEYS, LIBERO_FPS, STATE_KEY, libero_features


def write_as_before(cfg: D.DemoConfig, staging: Path, building: Path) -> int:
    """The writer as it was before the async image writer (kept here as the baseline)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if building.exists():
        shutil.rmtree(building)
    ds = LeRobotDataset.create(repo_id=f"robustvla/{cfg.name}", fps=LIBERO_FPS, features=libero_features(cfg.resolution), root=building, robot_type="panda", use_videos=False)
    n = 0
    for p in D._staged_episodes(cfg, staging):
        traj, frames = np.load(p), np.load(staging / "frames" / p.name)
        task_text = str(traj["instruction"])
        for t in range(len(traj["actions"])):
            ds.add_frame({IMAGE_KEYS[0]: frames["image"][t], IMAGE_KEYS[1]: frames["image2"][t], STATE_KEY: traj["states"][t], ACTION_KEY: traj["actions"][t], "task": task_text})
            n += 1
        ds.save_episode()
    ds.finalize()
    return n


def stage_episodes(cfg: D.DemoConfig, staging: Path) -> None:
    """Phase 1 and 2a of ``robustvla demos`` into ``staging``."""
    D.generate_trajectories(cfg, staging)
    D.render_frames(cfg, staging)


def config_of(staging: Path, episodes: int) -> D.DemoConfig:
    """The config a staging folder was made with, keeping its first ``episodes`` episodes per task."""
    import json

    d = json.loads((staging / "config.json").read_text())
    d["tasks"] = tuple(d["tasks"])
    d["episodes"] = episodes
    return D.DemoConfig(**d)


def same_files(a: Path, b: Path) -> bool:
    """The same files with the same bytes; parquet files with equal tables (metadata aside)."""
    import pyarrow.parquet as pq

    fa = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    if fa != sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file()):
        return False
    for rel in fa:
        if rel.suffix == ".parquet":
            if not pq.read_table(a / rel).equals(pq.read_table(b / rel)):
                return False
        elif (a / rel).read_bytes() != (b / rel).read_bytes():
            return False
    return True


def same_loaded_frames(a: Path, b: Path) -> bool:
    """Every frame of the two datasets loads to equal tensors (and equal task strings)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    da, db = LeRobotDataset("bench/a", root=a), LeRobotDataset("bench/b", root=b)
    if da.num_frames != db.num_frames or da.num_episodes != db.num_episodes:
        return False
    for i in range(da.num_frames):
        x, y = da[i], db[i]
        if x.keys() != y.keys():
            return False
        for k in x:
            if isinstance(x[k], torch.Tensor):
                if not torch.equal(x[k], y[k]):
                    return False
            elif x[k] != y[k]:
                return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--staging", type=Path, help="a robustvla demos .staging folder with frames/ (read only)")
    ap.add_argument("--episodes", type=int, default=4, help="episodes per task to write")
    ap.add_argument("--task", type=int, default=0, help="task to stage when no --staging is given")
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=1, help="runs of each writer")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.staging is None:
            cfg = D.DemoConfig(tasks=(args.task,), episodes=args.episodes, resolution=args.resolution)
            staging = tmp / "stage"
            t0 = time.perf_counter()
            stage_episodes(cfg, staging)
            print(f"staged {args.episodes} episodes in {time.perf_counter() - t0:.0f} s")
        else:
            staging, cfg = args.staging, config_of(args.staging, args.episodes)
        writers = {"before": write_as_before, "current": D.write_lerobot_dataset,
                   "current, synchronous PNGs": lambda c, s, b: D.write_lerobot_dataset(c, s, b, image_writer_threads=0)}
        times: dict[str, list[float]] = {k: [] for k in writers}
        frames = 0
        for r in range(args.repeats):
            for name, write in writers.items():
                out = tmp / f"{name}{r}"
                t0 = time.perf_counter()
                frames = write(cfg, staging, out)
                times[name].append(time.perf_counter() - t0)
        n_eps = len(D._staged_episodes(cfg, staging))
        files = same_files(tmp / "before0", tmp / "current0")
        same = same_loaded_frames(tmp / "before0", tmp / "current0")
    print(f"\n{n_eps} episodes, {frames} frames, {cfg.resolution} px, 2 cameras; median of {args.repeats} run(s) each\n")
    print("| writer | s per episode | episodes per minute |")
    print("|---|---:|---:|")
    med = {k: statistics.median(v) for k, v in times.items()}
    for k, s in med.items():
        print(f"| {k} | {s / n_eps:.2f} | {60 * n_eps / s:.1f} |")
    print(f"\ncurrent / before episodes per minute: {med['before'] / med['current']:.2f}x")
    print(f"same files (parquet as tables): {files}; same loaded frames: {same}")


if __name__ == "__main__":
    main()
