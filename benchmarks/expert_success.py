"""Success rate and speed of the scripted expert over seeded random LIBERO resets.

Each episode: ``reset_random(env, seed)`` (LIBERO's random placement, no stored init state),
then ``perturb_start(env, rng(seed), joint_noise, object_shift)``, then the expert runs until
LIBERO reports success or the suite's step limit. Optional DART-style action noise
(``--sigma``: executed = clip(clean + N(0, sigma)) on the position dims, or on all six pose
dims with ``--noise-dims 6``). No rendering. Writes a markdown table per suite (rewritten
after every task, so a long run shows its progress) and prints the episode-generation speed.

Run from the repository root, e.g.::

    .venv/bin/python benchmarks/expert_success.py --suite libero_spatial libero_object \\
        --tasks 0-9 --episodes 50 --out reports/cpu/experts.md

Timings on a shared CPU are noisy; the machine and the load are written into the report.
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

import numpy as np


def parse_tasks(spec: str, n: int) -> list[int]:
    """``"0-3,7"`` -> [0, 1, 2, 3, 7]; ``"all"`` -> every task."""
    if spec == "all":
        return list(range(n))
    out: list[int] = []
    for part in spec.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def run_episode(env, seed: int, args) -> dict:
    from robustvla.experts import make_expert, perturb_start, reset_random

    t0 = time.perf_counter()
    reset_random(env, seed)
    perturb_start(env, np.random.default_rng(seed), joint_noise=args.joint_noise, object_shift=args.object_shift)
    expert = make_expert(env)
    expert.reset()
    noise = np.random.default_rng(10**6 + seed)
    limit = args.max_steps or env.max_episode_steps
    success, steps = False, 0
    for steps in range(1, limit + 1):
        action = expert.act()
        if args.sigma > 0:
            action = action.copy()
            action[: args.noise_dims] += noise.normal(0.0, args.sigma, args.noise_dims)
        _, _, success, _, _ = env.step(np.clip(action, -1.0, 1.0))
        if success:
            break
    return {"seed": seed, "success": bool(success), "length": steps, "seconds": time.perf_counter() - t0, "phase": expert.phase, "attempts": expert.attempts}


def measure_task(suite: str, task: int, args) -> dict:
    import robustvla.envs as envs
    from robustvla.experts import UnsupportedTask, make_expert

    env = envs.make(suite, task=task, render_every=10**6, cameras=("image",), resolution=64)
    row = {"suite": suite, "task": task, "instruction": env.instruction}
    try:
        make_expert(env)
    except UnsupportedTask as err:
        env.close()
        return {**row, "status": f"unsupported: {err.reason}", "episodes": []}
    eps = []
    for i in range(args.episodes):
        eps.append(run_episode(env, args.seed + i, args))
    env.close()
    return {**row, "status": "supported", "episodes": eps}


def fmt_row(r: dict) -> str:
    eps = r["episodes"]
    if not eps:
        return f"| {r['task']} | {r['instruction']} | {r['status']} | - | - | - | - | - |"
    n = len(eps)
    k = sum(e["success"] for e in eps)
    mean_len = np.mean([e["length"] for e in eps])
    mean_len_ok = np.mean([e["length"] for e in eps if e["success"]]) if k else float("nan")
    sec = np.mean([e["seconds"] for e in eps])
    fails = [f"{e['seed']}: {e['phase']}" for e in eps if not e["success"]]
    failed = ", ".join(fails[:5]) + (f" (+{len(fails) - 5})" if len(fails) > 5 else "") or "-"
    return f"| {r['task']} | {r['instruction']} | {r['status']} | {k}/{n} | {100 * k / n:.0f}% | {mean_len:.0f} ({mean_len_ok:.0f}) | {sec:.1f} | {failed} |"


def write_report(path: Path, rows: list[dict], args, started: float, done: bool, prefix: str = "") -> str:
    cmd = " ".join(shlex.quote(a) for a in [".venv/bin/python", "benchmarks/expert_success.py", *sys.argv[1:]])
    eps = [e for r in rows for e in r["episodes"]]
    wall = time.time() - started
    lines = [
        f"# {args.title}" if not prefix else f"## {args.title}",
        "",
        f"Command (from the repository root): `{cmd}`",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} CPU cores (shared with other jobs while it ran), "
        f"{platform.system()} {platform.release()}, Python {platform.python_version()}. "
        f"Written {dt.datetime.now().isoformat(timespec='seconds')}{'' if done else ' (run in progress)'}.",
        "",
        f"Episodes: `reset_random(env, seed)` for seed = {args.seed}..{args.seed + args.episodes - 1} "
        f"(LIBERO's random placement, no stored init state), then `perturb_start(env, "
        f"np.random.default_rng(seed), joint_noise={args.joint_noise}, object_shift={args.object_shift})`; "
        f"DART action noise sigma = {args.sigma} on the first {args.noise_dims} action dims; "
        "no rendering; an episode ends at LIBERO's success or the suite's step limit.",
        "",
    ]
    for suite in dict.fromkeys(r["suite"] for r in rows):
        srows = [r for r in rows if r["suite"] == suite]
        sup = [r for r in srows if r["episodes"]]
        good = [r for r in sup if sum(e["success"] for e in r["episodes"]) >= 0.9 * len(r["episodes"])]
        lines += [
            f"{'###' if prefix else '##'} {suite}",
            "",
            f"{len(good)} of {len(srows)} tasks at >= 90% success ({len(sup)} supported).",
            "",
            "| task | instruction | status | success | rate | mean length, all (successful) | s/episode | failed seeds: expert phase at the end |",
            "|---|---|---|---|---|---|---|---|",
            *[fmt_row(r) for r in srows],
            "",
        ]
    if eps:
        lines += [
            f"Generation speed: {len(eps)} episodes in {wall / 60:.1f} min = {len(eps) / (wall / 60):.1f} episodes/min "
            f"({np.mean([e['seconds'] for e in eps]):.1f} s/episode, {sum(e['length'] for e in eps) / sum(e['seconds'] for e in eps):.0f} env steps/s, "
            "one process, no rendering, including env resets and start perturbations; env construction excluded from s/episode).",
            "",
        ]
    text = "\n".join(lines)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(prefix + text)
    return text


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--suite", nargs="+", default=["libero_spatial"])
    p.add_argument("--tasks", default="0-3", help="e.g. 0-9, 0,2,5 or all (applies to every suite)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="first reset seed")
    p.add_argument("--joint-noise", type=float, default=None, help="rad (default: perturb_start's)")
    p.add_argument("--object-shift", type=float, default=None, help="m (default: perturb_start's)")
    p.add_argument("--sigma", type=float, default=0.0, help="DART action noise std (action units)")
    p.add_argument("--noise-dims", type=int, default=3, choices=[3, 6], help="noise on position (3) or pose (6) dims")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--append", action="store_true", help="add this run's section to --out instead of replacing it")
    p.add_argument("--title", default="Scripted expert: success over seeded random LIBERO resets")
    args = p.parse_args(argv)

    os.environ.setdefault("MUJOCO_GL", "egl")
    from robustvla.envs import num_tasks
    from robustvla.experts import DEFAULT_JOINT_NOISE, DEFAULT_OBJECT_SHIFT

    args.joint_noise = DEFAULT_JOINT_NOISE if args.joint_noise is None else args.joint_noise
    args.object_shift = DEFAULT_OBJECT_SHIFT if args.object_shift is None else args.object_shift
    started = time.time()
    prefix = args.out.read_text().rstrip() + "\n\n" if args.append and args.out is not None and args.out.exists() else ""
    rows: list[dict] = []
    for suite in args.suite:
        for task in parse_tasks(args.tasks, num_tasks(suite)):
            t0 = time.time()
            r = measure_task(suite, task, args)
            rows.append(r)
            print(fmt_row(r), f"[{time.time() - t0:.0f} s]", flush=True)
            write_report(args.out, rows, args, started, done=False, prefix=prefix)
    text = write_report(args.out, rows, args, started, done=True, prefix=prefix)
    print(text.split("Generation speed:")[-1].strip() if "Generation speed:" in text else "")


if __name__ == "__main__":
    main()
