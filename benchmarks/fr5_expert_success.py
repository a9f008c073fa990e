"""Success rate of the FR5 twin's scripted expert over seeded resets, per task (the FR5 issue asks
for >= 90% per task).

Each episode: ``env.reset(seed=s)`` (the task's seeded placement; random colours on the
randomised-colour task), then the expert (``robustvla.experts.fr5.make_expert``) acts until the
task's success predicate holds or the step limit: once as ``robustvla demos --suite fr5`` runs it
(perturbed start, DART noise on the executed actions) and once noise-free. No rendering. Writes a markdown
table (rewritten after every task, so a long run shows its progress).

Run from the repository root, e.g.::

    .venv/bin/python benchmarks/fr5_expert_success.py --tasks 0 1 2 3 --episodes 20 --out reports/cpu/fr5_experts.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import shlex
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless: the env builds its renderer even when it never renders


def run_episode(env, seed: int, as_demos: bool) -> dict:
    """One episode from ``reset(seed)``; ``as_demos``: as ``robustvla demos --suite fr5`` runs it
    (the perturbed start and the DART noise on the executed actions of the default DemoConfig,
    ``data.demos.run_expert_episode``), else noise-free."""
    import numpy as np

    from robustvla.data.demos import DemoConfig, run_expert_episode
    from robustvla.experts.fr5 import make_expert, perturb_start

    t0 = time.perf_counter()
    env.reset(seed=seed)  # the seeded placement (and colours): the same seed gives the same scene
    expert = make_expert(env)
    if as_demos:
        cfg, rng = DemoConfig(suite="fr5"), np.random.default_rng(seed)
        perturb_start(env, rng, joint_noise=cfg.joint_noise, object_shift=cfg.object_shift)
        traj = run_expert_episode(env, expert, rng, cfg)
        return {"seed": seed, "success": traj is not None, "length": env.step_count, "phase": expert.phase, "seconds": time.perf_counter() - t0}
    success, steps = False, 0
    for steps in range(1, env.max_episode_steps + 1):
        _, _, success, truncated, _ = env.step(expert.act())
        if success or truncated:
            break
    return {"seed": seed, "success": bool(success), "length": steps, "phase": expert.phase, "seconds": time.perf_counter() - t0}


def task_episodes(task: int, episodes: int, as_demos: bool) -> list[dict]:
    import robustvla.envs as envs

    env = envs.make("fr5", task=task, resolution=32, render_every=10**6, cameras=("image",))
    try:
        return [run_episode(env, s, as_demos) for s in range(episodes)]
    finally:
        env.close()


def markdown(results: dict[tuple[int, bool], list[dict]], command: str, machine: str) -> str:
    from robustvla.data.demos import DemoConfig
    from robustvla.envs.fr5 import TASKS

    cfg = DemoConfig(suite="fr5")
    lines = ["# FR5 twin: the scripted expert's success over seeded resets", "", f"Command (from the repository root): `{command}`", "", f"Machine: {machine}.", "",
             f"Seeds 0..N-1 per task. *As the demos run it*: `reset(seed)`, then the perturbed start (joint noise {cfg.joint_noise} rad, object shift "
             f"{cfg.object_shift} m) and DART noise (sigma {cfg.dart_sigma}) on the six arm dims of the executed actions, as `robustvla demos --suite fr5` does. "
             "*Noise-free*: `reset(seed)` and the expert's own actions. No rendering.", "",
             "| task | instruction | run | success | rate | >= 90% | mean length | s/episode | failed seeds: expert phase at the end |", "|---|---|---|---|---|---|---|---|---|"]
    for (task, as_demos), eps in results.items():
        k, n = sum(e["success"] for e in eps), len(eps)
        failed = ", ".join(f"{e['seed']}: {e['phase']}" for e in eps if not e["success"]) or "-"
        lines.append(f"| {task} | {TASKS[task].instruction} | {'as the demos run it' if as_demos else 'noise-free'} | {k}/{n} | {100 * k / n:.0f}% | {'yes' if k >= 0.9 * n else '**no**'} | "
                     f"{sum(e['length'] for e in eps) / n:.0f} | {sum(e['seconds'] for e in eps) / n:.1f} | {failed} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--episodes", type=int, default=20, help="seeds 0..N-1 per task")
    ap.add_argument("--out", type=Path, default=None, help="markdown report (default: print only)")
    args = ap.parse_args(argv)
    from robustvla.envs.fr5 import TASKS
    from robustvla.track.versions import machine_description

    unknown = [t for t in args.tasks if t not in range(len(TASKS))]
    if unknown or args.episodes < 1:
        ap.error(f"tasks must be among {list(range(len(TASKS)))} (got {unknown}) and --episodes >= 1 (got {args.episodes})")
    command = " ".join([".venv/bin/python", "benchmarks/fr5_expert_success.py", *map(shlex.quote, sys.argv[1:] if argv is None else argv)])
    machine = f"{machine_description()}, load {os.getloadavg()[0]:.1f} at the start, Python {platform.python_version()}, {dt.datetime.now(dt.UTC):%Y-%m-%dT%H:%M} UTC"
    results: dict[tuple[int, bool], list[dict]] = {}
    for task in args.tasks:
        for as_demos in (True, False):
            results[task, as_demos] = task_episodes(task, args.episodes, as_demos)
            k = sum(e["success"] for e in results[task, as_demos])
            print(f"task {task} ({'as the demos' if as_demos else 'noise-free'}): {k}/{args.episodes}", flush=True)
            if args.out:
                args.out.write_text(markdown(results, command, machine))
    print(markdown(results, command, machine))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
