"""Training step split: data time (batch gather + random shift, flow noise draw, lerobot
preprocessing) against compute time (objective forward, backward, clip, AdamW, schedule, EMA).

    .venv/bin/python benchmarks/train_data_time.py                     # pi0 small, batch 64, 128 px
    .venv/bin/python benchmarks/train_data_time.py --size tiny --batch 32 --steps 10

The pieces are those of :func:`robustvla.robust.trainer.train` (``InMemoryDemos.batch``,
``sample_flow_noise_time``, the preprocessor of ``build_policy``, ``Objective``, the optimiser,
scheduler and EMA of ``TrainState``), on a synthetic dataset of ``--episodes`` x ``--length``
frames (:mod:`robustvla.policies.fake_data`) held in RAM, without MLflow or accelerate. Each part
is timed per step; the table gives medians over ``--steps`` steps after 3 warm-up steps.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch


def measure(size: str, batch_size: int, steps: int, episodes: int, length: int, resolution: int, threads: int | None) -> dict[str, list[float]]:
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.policies.pi0.flow_matching import sample_flow_noise_time
    from robustvla.robust.data import InMemoryDemos
    from robustvla.robust.methods import get_method
    from robustvla.robust.trainer import Objective, TrainArgs, TrainState, build_policy

    if threads:
        torch.set_num_threads(threads)
    root = Path(tempfile.gettempdir()) / f"robustvla-datatime-{episodes}x{length}-{resolution}px"
    demos = InMemoryDemos(make_fake_dataset(root, episodes=episodes, length=length, resolution=resolution), chunk_size=10, resolution=resolution)
    demos.images  # decode now, as the trainer's first step does  # noqa: B018
    args = TrainArgs(dataset="-", size=size, batch_size=batch_size, steps=10_000)
    torch.manual_seed(0)
    policy, pre, _ = build_policy(args, demos)
    policy.train()
    state = TrainState.create(args, policy, len(demos))
    objective = Objective(policy, get_method("baseline"))
    shift = max(1, resolution // 16)
    times: dict[str, list[float]] = {k: [] for k in ("gather + shift", "flow noise", "preprocess", "forward", "backward", "optimizer + EMA")}
    for step in range(1, steps + 4):
        t = [time.perf_counter()]
        raw = demos.batch(state.sampler.next(), shift_px=shift, generator=state.data_gen)
        t.append(time.perf_counter())
        noise, flow_t = sample_flow_noise_time(policy, batch_size, generator=state.noise_gen)
        t.append(time.perf_counter())
        batch = pre(raw)
        t.append(time.perf_counter())
        loss = objective(batch, noise, flow_t)["loss"]
        t.append(time.perf_counter())
        state.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t.append(time.perf_counter())
        torch.nn.utils.clip_grad_norm_(policy.parameters(), args.grad_clip)
        state.optimizer.step()
        state.scheduler.step()
        state.ema.update(policy, step)
        t.append(time.perf_counter())
        if step > 3:
            for k, a, b in zip(times, t, t[1:]):
                times[k].append(b - a)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="small")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--length", type=int, default=40)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = ap.parse_args()
    times = measure(args.size, args.batch, args.steps, args.episodes, args.length, args.resolution, args.threads)
    med = {k: 1000 * statistics.median(v) for k, v in times.items()}
    total = sum(med.values())
    data = med["gather + shift"] + med["flow noise"] + med["preprocess"]
    print(f"\npi0 {args.size}, batch {args.batch}, {args.resolution} px, {torch.get_num_threads()} torch threads; median of {args.steps} steps\n")
    print("| part | ms per step | share |")
    print("|---|---:|---:|")
    for k, ms in med.items():
        print(f"| {k} | {ms:.1f} | {ms / total:.1%} |")
    print(f"\ndata {data:.1f} ms ({data / total:.1%}), compute {total - data:.1f} ms ({(total - data) / total:.1%})")


if __name__ == "__main__":
    main()
