"""Evaluation throughput: episodes per hour for a 300-step episode with a small policy, with
1 and 2 worker processes, and the share of time spent rendering, in physics and in the policy.

The policy is an untrained ``small`` pi0 (same compute as a trained one; it never succeeds, so
every episode runs its full length), saved to a temporary checkpoint and loaded by the
workers through the same path as a trained one. A second part runs a sweep of small cells
(``--cells`` cells of ``--cell-episodes`` episodes, 2 workers) twice, side by side: a fresh worker
pool per cell against one pool for the whole sweep (what ``run_sweep`` does), whose workers
build each env and load the policy once. Run from the repo root:

    .venv/bin/python benchmarks/eval_throughput.py [--episodes 4] [--steps 300]

``--paths`` instead measures evaluation episodes per core-hour on Table 1's cell mix (clean and
the 17 perturbations at their paper defaults, one task, ``--cell-episodes`` each), side by side
through one pool of 2 workers: the path before the throughput work (robosuite's control loop, one
env per worker) against the cpu profile's (the lean loop, ``envs_per_worker`` episodes in
lockstep, one batched query). Both keep MSAA on, the default. Episodes have the same seeds and
init states on both paths; they run to ``--steps`` (the policy is untrained)::

    .venv/bin/python benchmarks/eval_throughput.py --paths [--cell-episodes 4] [--steps 150] [--envs-per-worker 4 5 10]

``--envs-per-worker`` measures the new path at each block size given, in the same run.

``--before <checkout>`` runs the previous path with the code of an older commit instead (a
``git worktree`` of the commit before the throughput work), in a child process whose
``PYTHONPATH`` is that checkout, so that everything that path ran then (its control loop, one env
per worker, its policy query) is measured, not today's code in yesterday's settings::

    git worktree add --detach /tmp/rvla-before 36b300b
    .venv/bin/python benchmarks/eval_throughput.py --paths --before /tmp/rvla-before [--cell-episodes 10 --steps 150]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def make_checkpoint(folder: Path, size: str, resolution: int) -> Path:
    from robustvla.data import libero_features
    from robustvla.policies import make_pi0_pre_post_processors, make_policy
    from lerobot.configs.types import FeatureType, PolicyFeature

    feats = libero_features(resolution)
    inputs = {k: PolicyFeature(type=FeatureType.VISUAL, shape=(3, resolution, resolution)) for k in ("observation.images.image", "observation.images.image2")}
    inputs["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(8,))
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))}
    policy = make_policy(size, input_features=inputs, output_features=outputs)
    stats = {"observation.state": {"mean": np.zeros(8), "std": np.ones(8)}, "action": {"mean": np.zeros(7), "std": np.ones(7) * 0.3}}
    for k in ("observation.images.image", "observation.images.image2"):
        stats[k] = {"mean": np.zeros((3, 1, 1)), "std": np.ones((3, 1, 1))}
    pre, post = make_pi0_pre_post_processors(policy.config, stats)
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    del feats
    return folder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=4, help="episodes per worker setting")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--size", default="small")
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--cells", type=int, default=4, help="cells in the pool comparison (0: skip it)")
    ap.add_argument("--cell-episodes", type=int, default=2)
    ap.add_argument("--paths", action="store_true", help="compare the previous and the new evaluation path on Table 1's cell mix (only)")
    ap.add_argument("--envs-per-worker", type=int, nargs="+", default=None, metavar="N",
                    help="with --paths: the new path at each of these lockstep block sizes (default: the cpu profile's)")
    ap.add_argument("--before", type=Path, default=None, metavar="CHECKOUT",
                    help="with --paths: run the previous path with this older checkout's code (a child process)")
    args = ap.parse_args()
    if args.paths:
        compare_paths(args)
        return

    from robustvla.eval.harness import run_cell, run_cells
    from robustvla.eval.specs import Cell, EnvSettings
    from robustvla.eval.harness import load_episodes
    from robustvla.policies import policy_version

    tmp = Path(tempfile.mkdtemp(prefix="rvla-evalbench-"))
    ckpt = make_checkpoint(tmp / "ckpt", args.size, args.resolution)
    env = EnvSettings(resolution=args.resolution, lite=True, fast_visuals=True, n_action_steps=5, max_steps=args.steps)
    rows = []
    for workers in (1, 2):
        cell = Cell(str(ckpt), policy_version(ckpt), args.suite, args.task, "clean", episodes=args.episodes, base_seed=workers, env=env)
        t0 = time.perf_counter()
        run_cell(cell, tmp / f"results_w{workers}", workers=workers, log_mlflow=False, progress=False)
        wall = time.perf_counter() - t0
        eps = load_episodes(cell, tmp / f"results_w{workers}")
        tot = {k: sum(e[k] for e in eps) for k in ("policy_seconds", "env_seconds", "physics_seconds", "render_seconds", "length")}
        rows.append((workers, wall, eps, tot))
    print(f"{args.suite} task {args.task}: {args.steps}-step episodes, {args.size} pi0 (untrained), {args.resolution} px, "
          f"render at queries every 5 steps, lite + fast visuals; {platform.machine()}, {__import__('os').cpu_count()} CPUs")
    print("episodes/h (wall) includes building the envs and loading the policy in each worker; (steady) is")
    print("workers * 3600 / mean seconds per episode once running")
    print(f"{'workers':>7} {'episodes':>8} {'wall s':>8} {'eps/h wall':>11} {'eps/h steady':>13} {'render':>7} {'physics':>8} {'policy':>7} {'other':>6}")
    for workers, wall, eps, tot in rows:
        busy = tot["policy_seconds"] + tot["env_seconds"]
        other = max(tot["env_seconds"] - tot["physics_seconds"] - tot["render_seconds"], 0.0)
        share = lambda x: f"{100 * x / busy:5.1f}%"  # noqa: E731
        steady = workers * 3600 * len(eps) / busy
        print(f"{workers:>7} {len(eps):>8} {wall:>8.1f} {3600 * len(eps) / wall:>11.1f} {steady:>13.1f} {share(tot['render_seconds']):>7} {share(tot['physics_seconds']):>8} {share(tot['policy_seconds']):>7} {share(other):>6}")
    (w1, t1, e1, _), (w2, t2, e2, _) = rows
    print(f"speed-up 2 workers / 1 worker (wall episodes per hour): {(len(e2) / t2) / (len(e1) / t1):.2f}x")
    if args.cells:
        perts = ["clean", "action/gaussian", "observation/gaussian", "instruction/lexical", "action/bias", "observation/shift"]
        cells = [Cell(str(ckpt), policy_version(ckpt), args.suite, args.task, perts[i % len(perts)], episodes=args.cell_episodes, base_seed=10 + i, env=env) for i in range(args.cells)]
        t0 = time.perf_counter()
        for cell in cells:
            run_cell(cell, tmp / "per_cell", workers=2, log_mlflow=False, progress=False)
        per_cell = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_cells(cells, tmp / "one_pool", workers=2, log_mlflow=False, progress=False)
        one_pool = time.perf_counter() - t0
        n = args.cells * args.cell_episodes
        print(f"sweep of {args.cells} cells x {args.cell_episodes} episodes, 2 workers: a pool per cell {per_cell:.1f} s, "
              f"one pool {one_pool:.1f} s ({n} episodes each); one pool is {per_cell / one_pool:.2f}x faster")


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished (joined) children: the core time
    a path used, which, unlike wall time, does not count what a busy hypervisor steals."""
    import resource

    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def cpu_ticks() -> tuple[int, int]:
    """(steal, total) ticks of all CPUs so far, from /proc/stat ((0, 0) where there is none)."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except OSError:
        return 0, 0
    return fields[7], sum(fields)


BEFORE_CHILD = r"""
import importlib.util, json, sys, time
from pathlib import Path
suite, task, n, steps, size, res, root = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5], int(sys.argv[6]), Path(sys.argv[7])
spec = importlib.util.spec_from_file_location("before_bench", "benchmarks/eval_throughput.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)
import robustvla
from robustvla.eval.harness import load_episodes, run_cells
from robustvla.eval.specs import Cell, EnvSettings
from robustvla.perturbations import names
from robustvla.policies import policy_version
ckpt = bench.make_checkpoint(root / "ckpt", size, res)
env = EnvSettings(resolution=res, lite=True, fast_visuals=True, n_action_steps=5, max_steps=steps)
rows = ["clean", *names()]
cells = [Cell(str(ckpt), policy_version(ckpt), suite, task, p, episodes=n, base_seed=0, env=env) for p in rows]
t0 = time.perf_counter()
run_cells(cells, root / "results", workers=2, log_mlflow=False, progress=False)
wall = time.perf_counter() - t0
outcome = lambda e: e.get("outcome") or ("error" if e.get("error") else "success" if e.get("success") else "failure")  # older records lack "outcome"
eps = [{"seed": e["seed"], "init_state": e["init_state"], "length": e["length"], "outcome": outcome(e)} for c in cells for e in load_episodes(c, root / "results")]
print(json.dumps({"wall": wall, "rows": rows, "episodes": eps, "code": str(Path(robustvla.__file__).parent.parent)}))
"""


def run_before(args, rows: list[str], root: Path) -> tuple[float, float, list[dict]]:
    """The previous path with the code of ``args.before``, in a child process: (wall s, CPU s of
    the child and its workers, episodes)."""
    code = args.before.resolve()
    env = {**os.environ, "PYTHONPATH": str(code)}
    c0 = cpu_seconds()
    out = subprocess.run([sys.executable, "-c", BEFORE_CHILD, args.suite, str(args.task), str(args.cell_episodes), str(args.steps), args.size,
                          str(args.resolution), str(root)], env=env, cwd=code, capture_output=True, text=True, check=False)  # cwd: python -c puts it first on sys.path
    if out.returncode:
        raise SystemExit(f"the previous path with {code} failed:\n{out.stderr[-3000:]}")
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if Path(got["code"]) != code or got["rows"] != rows:
        raise SystemExit(f"the child ran {got['code']} on rows {got['rows']}; expected {code} on {rows}")
    return got["wall"], cpu_seconds() - c0, got["episodes"]


def compare_paths(args) -> None:
    """Table 1's cell mix through the previous and the new path, episodes per core-hour."""
    import dataclasses

    from robustvla.eval.harness import load_episodes, run_cells
    from robustvla.eval.specs import Cell, EnvSettings
    from robustvla.eval.sweep import profile_env
    from robustvla.perturbations import names
    from robustvla.policies import policy_version

    tmp = Path(tempfile.mkdtemp(prefix="rvla-evalpaths-"))
    ckpt = make_checkpoint(tmp / "ckpt", args.size, args.resolution)
    new = EnvSettings(**{**profile_env("cpu"), "resolution": args.resolution, "max_steps": args.steps})
    previous = f"previous ({args.before.name} code: robosuite loop, 1 env/worker)" if args.before else "previous (robosuite loop, 1 env/worker)"
    paths = {previous: None if args.before else dataclasses.replace(new, physics="robosuite", envs_per_worker=1)}
    for n in args.envs_per_worker or [new.envs_per_worker]:
        paths[f"new (lean loop, {n} envs/worker in lockstep)"] = dataclasses.replace(new, envs_per_worker=n)
    rows = ["clean", *names()]
    workers = 2
    print(f"{args.suite} task {args.task}: Table 1's {len(rows)} rows x {args.cell_episodes} episodes, {args.steps}-step episodes, {args.size} pi0 (untrained), "
          f"{args.resolution} px, lite + fast visuals, MSAA on, {workers} workers (one pool per path); {platform.machine()}, {__import__('os').cpu_count()} CPUs")
    results = {}
    for i, (label, env) in enumerate(paths.items()):
        st0, tot0 = cpu_ticks()
        if env is None:  # the older checkout's code
            wall, cpu, eps = run_before(args, rows, tmp / f"path{i}")
        else:
            cells = [Cell(str(ckpt), policy_version(ckpt), args.suite, args.task, p, episodes=args.cell_episodes, base_seed=0, env=env) for p in rows]
            t0, c0 = time.perf_counter(), cpu_seconds()
            run_cells(cells, tmp / f"path{i}", workers=workers, log_mlflow=False, progress=False)
            wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
            eps = [e for c in cells for e in load_episodes(c, tmp / f"path{i}")]
        st1, tot1 = cpu_ticks()
        errors = [e for e in eps if e["outcome"] == "error"]
        steps = sum(e["length"] for e in eps)
        results[label] = (wall, cpu, eps)
        steal = (st1 - st0) / max(tot1 - tot0, 1)
        print(f"{label:>45}: {len(eps)} episodes ({len(errors)} errors), {steps} env steps in {wall:.1f} s wall -> "
              f"{3600 * len(eps) / (wall * workers):.1f} episodes per core-hour of wall time; {cpu:.1f} CPU s -> "
              f"{3600 * len(eps) / cpu:.1f} per CPU-hour; {steps / wall:.1f} env steps/s; hypervisor steal {100 * steal:.0f}% of CPU time")
    (w_old, c_old, e_old), *news = results.values()
    for label, (w_new, c_new, e_new) in zip(list(results)[1:], news, strict=True):
        same = sum((a["seed"], a["init_state"], a["length"]) == (b["seed"], b["init_state"], b["length"]) for a, b in zip(e_old, e_new, strict=True))
        print(f"episodes per core-hour, {label} / previous: {(len(e_new) / w_new) / (len(e_old) / w_old):.2f}x by wall time, "
              f"{(len(e_new) / c_new) / (len(e_old) / c_old):.2f}x by CPU time; "
              f"{same}/{len(e_old)} episodes with the same seed, init state and length on both paths")


if __name__ == "__main__":
    main()
