"""What a training step and an evaluation episode cost for each backbone (pi0, pi0-FAST,
OpenVLA-style), side by side, as ratios to pi0: the prices ``robustvla reproduce --plan`` needs
for the backbone notebooks (02, 05, 06), which it otherwise takes at pi0's rates.

    .venv/bin/python benchmarks/backbone_costs.py                      # small, 128 px, the cpu profile's visuals
    .venv/bin/python benchmarks/backbone_costs.py --steps 30 --episode-steps 100 --rounds 2 --out reports/cpu/backbone_costs.md

One process, one torch thread (as an evaluation worker runs), random-init weights: costs do not
depend on what the weights learned, except that a token head decodes until EOS or its limit (the
episode rows say how many actions each query returned). For each backbone, in alternated rounds:

- **training**: ``--steps`` steps of ``robustvla.robust.trainer.train`` (``baseline``, batch
  ``--batch``) on ``--dataset`` (a demonstrations folder; default a synthetic dataset at the
  resolution); steps/s after the first ``--warmup``. pi0-FAST's step grows with the longest FAST
  sequence in a batch, which the data set: the synthetic chunks encode to at most 22 tokens, the
  cpu profile's LIBERO demos to 53, so price it on the real demos;
- **episode**: a fixed-length episode (``--episode-steps``, success hidden) of the trained
  checkpoint through ``harness.make_policy`` on ``libero_spatial`` task 0 with the cpu profile's
  visuals, rendering each query's frame as the sweeps do (every ``n_action_steps`` steps, every
  step for a head that returns one action per query): the loop's wall seconds, and the policy's.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import shlex
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from robustvla.eval.backbones import BACKBONES  # noqa: E402  label -> policy type, as the backbone notebooks name them


def train_backbone(policy: str, data: Path, out: Path, steps: int, batch: int, warmup: int) -> tuple[str, float]:
    """(checkpoint folder, steps/s after ``warmup``) of a ``steps``-step baseline of ``policy``."""
    from robustvla.robust.trainer import TrainArgs, train

    stamps = {}
    args = TrainArgs(dataset=str(data), policy=policy, size="small", steps=steps, batch_size=batch, checkpoint_every=steps, warmup_steps=2, profile="smoke")
    res = train(args, progress=False, force=True, callback=lambda step, _m: stamps.__setitem__(step, time.perf_counter()), out_dir=out, num_threads=1)
    return str(res.checkpoint_dir), (steps - warmup) / (stamps[steps] - stamps[warmup])


def time_episode(env, policy, steps: int, n_action_steps: int, seed: int) -> dict:
    """Wall and policy seconds of one fixed-length episode (success hidden)."""
    from robustvla.eval.inference_speed import HideSuccess
    from robustvla.eval.rollout import rollout

    t0 = time.perf_counter()
    res = rollout(HideSuccess(env), policy, seed=seed, init_state=seed, max_steps=steps, n_action_steps=n_action_steps)
    return {"wall": time.perf_counter() - t0, "policy": res.policy_seconds, "length": res.length}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backbones", nargs="+", default=list(BACKBONES), choices=list(BACKBONES))
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--steps", type=int, default=20, help="training steps per backbone and round")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--episode-steps", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="write backbone_costs.md into this folder")
    ap.add_argument("--dataset", type=Path, default=None, help="train on this demonstrations folder (default: a synthetic dataset)")
    args = ap.parse_args(argv)

    import mlflow
    import torch

    torch.set_num_threads(1)
    work = Path(tempfile.mkdtemp(prefix="rvla-backbone-costs-"))
    os.environ["MLFLOW_TRACKING_URI"] = f"sqlite:///{work / 'mlflow.db'}"  # never the user's store
    mlflow.set_tracking_uri(os.environ["MLFLOW_TRACKING_URI"])

    from robustvla import envs
    from robustvla.eval import harness
    from robustvla.policies import actions_per_query
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.profiles import get_profile
    from robustvla.track.versions import machine_description

    prof = get_profile("cpu")
    data = args.dataset
    if data is None:
        data = work / "fake"
        make_fake_dataset(data, episodes=8, length=60, resolution=args.resolution)
    elif not (data / "meta" / "info.json").exists():
        raise SystemExit(f"--dataset {data}: not a LeRobotDataset folder (no meta/info.json); make one with `robustvla demos`")
    env = envs.make(prof.suite, task=prof.tasks[0], **{**prof.env_kwargs(), "resolution": args.resolution})
    train_sps = {b: [] for b in args.backbones}
    episodes = {b: [] for b in args.backbones}
    per_query = {}
    try:
        for r in range(args.rounds):
            for label in args.backbones:
                ckpt, sps = train_backbone(BACKBONES[label], data, work / f"{label}-{r}", args.steps, args.batch, args.warmup)
                train_sps[label].append(sps)
                per_query[label] = actions_per_query(ckpt)
                env.render_every = harness.steps_per_query(str(ckpt), prof.n_action_steps)  # each query's frame, as the sweeps render
                policy = harness.make_policy(ckpt, env)
                episodes[label].append(time_episode(env, policy, args.episode_steps, prof.n_action_steps, seed=r))
                print(f"round {r + 1}/{args.rounds} {label}: {sps:.2f} train steps/s, episode {episodes[label][-1]['wall']:.1f} s", flush=True)
    finally:
        env.close()

    med = statistics.median
    rows = {label: {"train_steps_per_s": med(train_sps[label]), "episode_wall_s": med(e["wall"] for e in episodes[label]),
                    "episode_policy_s": med(e["policy"] for e in episodes[label]), "actions_per_query": per_query[label]} for label in args.backbones}
    ref = rows.get("pi0")
    lines = ["# Backbone costs: a training step and an evaluation episode, side by side", "",
             f"`{' '.join(shlex.quote(a) for a in ['.venv/bin/python', 'benchmarks/backbone_costs.py', *(argv if argv is not None else sys.argv[1:])])}`, "
             f"{dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC, {machine_description()}, one torch thread, "
             f"size small, {args.resolution} px, random-init weights, {args.rounds} alternated rounds (medians); "
             f"trained on {'`' + data.name + '`' if args.dataset else 'a synthetic dataset'}.", "",
             f"| backbone | actions returned per query | train steps/s (batch {args.batch}) | train step / pi0's | episode wall s ({args.episode_steps} steps) | episode / pi0's | of it, policy s |",
             "|---|---|---|---|---|---|---|"]
    for label, r in rows.items():
        tr = f"{ref['train_steps_per_s'] / r['train_steps_per_s']:.2f}x" if ref else "-"
        ep = f"{r['episode_wall_s'] / ref['episode_wall_s']:.2f}x" if ref else "-"
        lines.append(f"| {label} | {r['actions_per_query']} | {r['train_steps_per_s']:.2f} | {tr} | {r['episode_wall_s']:.1f} | {ep} | {r['episode_policy_s']:.1f} |")
    lines += ["", "A token head's decode stops at EOS: random-init weights may decode more (or fewer) tokens than trained ones, "
              "so the episode ratios of pi0-FAST are a price, not its trained cost; OpenVLA-style decodes a fixed 7 tokens per query."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "backbone_costs.md").write_text(text)
    return rows


if __name__ == "__main__":
    main()
