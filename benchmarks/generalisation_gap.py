"""Does a policy act on new placements as it acts on its demonstrations? Action error on training
frames against action error along the expert's path from unseen resets, per suite.

Asked by the FR5 twin's result: its pi0 (Table 1's protocol, 25 demos per task) succeeds in 10% of
its clean trials where the LIBERO pi0 (50 demos per task) succeeds in 65-80%. A train/eval mismatch
(images, state, instruction) and overfitting to the demonstrations both give that; they differ here:

- **training frames**: ``--frames`` random frames of the policy's own demonstrations; the policy's
  first action of the chunk against the recorded (expert) action;
- **new placements**: ``env.reset(seed)`` for ``--seeds`` seeds per task from 1000 on (none of them a
  demonstration's: those are ``task * 100000 + attempt``, ``DemoConfig.episode_seed``), made as the cpu evaluation makes the env; the noise-free expert acts, and
  every ``n_action_steps``-th step the policy is queried on the env's own observation and its
  first action compared with the expert's.

Per action dimension, the mean absolute error (env units), and how often the policy's gripper
command has the other sign than the expert's (open against close). Each query draws its flow
noise from seed 0. The policies are each suite's control of Table 1's protocol, looked up (trained
only when missing) through :mod:`robustvla.pipeline`.

Run from the repository root::

    .venv/bin/python benchmarks/generalisation_gap.py [--frames 60] [--seeds 5] [--out reports/cpu/generalisation_gap.md]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import shlex
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def _frame_obs(item: dict) -> dict:
    """A dataset frame as the env's observation (HWC uint8 images, state, instruction)."""
    import numpy as np

    pixels = {cam: (item[f"observation.images.{cam}"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for cam in ("image", "image2")}
    return {"pixels": pixels, "agent_pos": item["observation.state"].numpy(), "task": item["task"]}


def training_frame_errors(policy, dataset, frames: int, seed: int = 0):
    """(|predicted - recorded| per query and dim, predicted, recorded) on random training frames."""
    import numpy as np

    rng = np.random.default_rng(seed)
    pred, true = [], []
    for i in rng.choice(len(dataset), size=min(frames, len(dataset)), replace=False):
        item = dataset[int(i)]
        policy.reset(0)
        pred.append(policy.select_chunk(_frame_obs(item))[0])
        true.append(item["action"].numpy())
    return np.asarray(pred), np.asarray(true)


def new_placement_errors(policy, suite: str, tasks, seeds: int, env_kwargs: dict, every: int, max_steps: int = 100):
    """(predicted, expert) actions on the expert's noise-free path from ``reset(1000 + k)``."""
    import numpy as np

    import robustvla.envs as envs
    from robustvla.data.demos import suite_experts

    pred, true = [], []
    for task in tasks:
        env = envs.make(suite, task=task, render_every=1, **env_kwargs)
        for k in range(seeds):
            obs, _ = env.reset(seed=1000 + k)
            expert = suite_experts(suite).make_expert(env)
            for step in range(max_steps):
                action = expert.act()
                if step % every == 0:
                    policy.reset(0)
                    pred.append(policy.select_chunk(obs)[0])
                    true.append(np.asarray(action, dtype=np.float32))
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated or info["success"]:
                    break
        env.close()
    return np.asarray(pred), np.asarray(true)


def main(argv=None) -> int:
    import numpy as np
    import torch

    from robustvla import pipeline
    from robustvla.data import open_dataset
    from robustvla.policies.loading import load_policy
    from robustvla.profiles import get_profile
    from robustvla.track.versions import machine_description

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="cpu")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)

    prof = get_profile(args.profile)
    seed = prof.table1_seeds[0]
    suites = {
        f"{prof.suite} (pi0, {prof.demos_per_task} demos per task)": (pipeline.finetuned_policy(prof, "baseline", seed=seed), pipeline.demos(prof), prof.suite, prof.tasks),
        f"fr5 (pi0, {prof.fr5_demos_per_task} demos per task)": (pipeline.fr5_finetuned_policy(prof, "baseline", seed=seed), pipeline.fr5_demos(prof), "fr5", prof.fr5_tasks),
    }
    rows = []
    for label, (spec, data, suite, tasks) in suites.items():
        policy = load_policy(spec)
        dataset = open_dataset(data)
        for where, (pred, true) in (("training frames", training_frame_errors(policy, dataset, args.frames)),
                                    ("new placements", new_placement_errors(policy, suite, tasks, args.seeds, prof.env_kwargs(), prof.n_action_steps))):
            err = np.abs(pred - true)
            flips = float(np.mean(np.sign(pred[:, -1]) != np.sign(true[:, -1])))
            rows.append({"suite": label, "policy": spec, "where": where, "n": len(err), "err": err.mean(axis=0), "arm": float(err[:, :6].mean()), "flips": flips})
        print(f"{label}: done", flush=True)

    cmd = "python benchmarks/generalisation_gap.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    lines = ["# Action error on training frames against new placements (the FR5 twin's floor)", "",
             f"Command (from the repository root): `.venv/bin/{cmd.strip()}`", "",
             f"Machine: {machine_description()}, {dt.datetime.now(dt.timezone.utc):%Y-%m-%dT%H:%M} UTC. Profile `{prof.name}`; each suite's control "
             f"(Table 1's protocol, training seed {seed}). Training frames: {args.frames} random frames of its demos. New placements: `reset(seed)` for "
             f"seeds 1000-{999 + args.seeds} per task, the noise-free expert acting, the policy queried every {prof.n_action_steps} steps (up to 100 steps).", "",
             "| suite | frames | queries | mean abs error per dim: x, y, z, roll, pitch, yaw, gripper | arm dims, mean | gripper of the other sign |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['suite']} | {r['where']} | {r['n']} | {', '.join(f'{v:.3f}' for v in r['err'])} | {r['arm']:.3f} | {100 * r['flips']:.0f}% |")
    lines += ["", "| suite | arm error, new / training | gripper sign errors, training -> new |", "|---|---|---|"]
    for label in suites:
        train, new = [r for r in rows if r["suite"] == label]
        lines.append(f"| {label} | {new['arm'] / train['arm']:.1f}x | {100 * train['flips']:.0f}% -> {100 * new['flips']:.0f}% |")
    lines += ["", "Policies: " + "; ".join(f"{label}: `{spec}`" for label, (spec, *_rest) in suites.items()) + ". "
              "Errors are in each suite's own action units, so compare the two kinds of frames within a suite, not the suites' levels."]
    text = "\n".join(lines) + "\n"
    if args.out:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
