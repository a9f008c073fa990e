"""Inference time per query and per episode: policies and BYOVLA around one of them, side by side (Fig. 4b).

    .venv/bin/python benchmarks/inference_speed.py --policy pi0=<ckpt> --policy robustvla=<ckpt>
    .venv/bin/python benchmarks/inference_speed.py                  # a random-weight small pi0 (plumbing only)
    .venv/bin/python benchmarks/inference_speed.py --policy pi0=<ckpt> --episodes 3 --episode-steps 100 --out reports/cpu

What is measured and how: :mod:`robustvla.eval.inference_speed` (the notebook ``11_inference_speed``
measures Table 1's pi0 and RobustVLA the same way). ``--vlm-seconds``, ``--segmenter-seconds`` and
``--inpaint-seconds`` add an *estimate* of BYOVLA's dropped parts from costs you give; nothing is
estimated without them. Timings on a shared machine are noisy: compare ratios measured in one run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch

from robustvla.eval.inference_speed import measure_inference_speed, to_markdown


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
    specs = dict(p.split("=", 1) for p in args.policy)
    if not specs:
        specs = {"pi0 (random weights)": _random_small_pi0(Path(tempfile.mkdtemp()), args.resolution)}
    report = measure_inference_speed(specs, args.byovla_of, args.suite, args.task, args.resolution, args.n_action_steps, args.queries, args.noise_floor_pairs,
                                     args.episodes, args.episode_steps, {k: getattr(args, k) for k in ("vlm_seconds", "segmenter_seconds", "inpaint_seconds")})
    text = to_markdown(report)
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "inference_speed.json").write_text(json.dumps(report, indent=1, default=str))
        (args.out / "inference_speed.md").write_text(text)
    return report


if __name__ == "__main__":
    main()
