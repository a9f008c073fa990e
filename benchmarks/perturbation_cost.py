"""Per-step cost of each of the 17 perturbations against a bare env step, on the fast path.

One LIBERO task, 128 px, both cameras, ``render_every=5``, ``lite=True`` (shadows and
reflections off) and, unless ``--no-fast-visuals``, decimated visual meshes: the loop an
evaluation runs. For each perturbation, ``robustvla.envs.PerturbedEnv(env, [name])`` runs
the same fixed action sequence from LIBERO's init state 0 as the bare env; printed:

- ms per env step and its ratio to a bare step (bare and perturbed runs alternate,
  ``--repeats`` of each, the fastest of each is used). On a shared CPU that ratio is still
  noisy, so the perturbation's own work per step (the wrapper's step time minus the time
  spent in the env's step, both timed in the same steps) is printed too, as ms and as
  ``1 + own / bare``: for the perturbations that leave the simulator's work unchanged
  that is their cost ratio without the noise; external force and irrelevant objects also
  change what the simulator computes, for them read the measured ratio;
- observation perturbations: ms to corrupt one rendered frame (both cameras) and its ratio
  to the cost of rendering that frame (``env.render_cameras()``);
- ms per reset over the bare reset (instruction perturbations act once, at reset;
  irrelevant objects place their distractors at reset and need a scene rebuild, whose time
  is printed once).

Run from the repository root::

    .venv/bin/python benchmarks/perturbation_cost.py [--suite libero_spatial] [--task 0] [--steps 60] [--repeats 3]

Timings on a shared CPU are noisy; compare rows of one run, not across runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def _actions(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.3, 0.3, size=(n, 7))
    a[:, 6] = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    return a


def time_episode(env, actions: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """(ms per reset, ms per step) over ``actions`` from init state 0."""
    t = time.perf_counter()
    env.reset(seed=seed, options={"init_state": 0})
    reset_ms = 1000 * (time.perf_counter() - t)
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    return reset_ms, 1000 * (time.perf_counter() - t) / len(actions)


class InnerClock:
    """Time spent inside ``base.step`` (an instance attribute shadows the method while active)."""

    def __init__(self, base):
        self.base, self.seconds, self.calls = base, 0.0, 0

    def __enter__(self):
        real = self.base.step

        def step(action):
            t = time.perf_counter()
            try:
                return real(action)
            finally:
                self.seconds += time.perf_counter() - t
                self.calls += 1

        self.base.step = step
        return self

    def __exit__(self, *exc):
        del self.base.step

    def reset(self):
        self.seconds, self.calls = 0.0, 0


def time_render(env, frames: int) -> float:
    """ms per rendered frame (all of the env's cameras) at a fixed state."""
    env.render_cameras()
    t = time.perf_counter()
    for _ in range(frames):
        env.render_cameras()
    return 1000 * (time.perf_counter() - t) / frames


def time_corruption(p, frame: dict[str, np.ndarray], frames: int) -> float:
    """ms to corrupt one frame (every camera) with observation perturbation ``p``."""
    from robustvla.envs import CAMERAS

    p.reset(0)
    t = time.perf_counter()
    for k in range(frames):
        for key, img in frame.items():
            p(img, step=k, camera=CAMERAS[key])
    return 1000 * (time.perf_counter() - t) / frames


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--steps", type=int, default=60, help="env steps per run")
    ap.add_argument("--repeats", type=int, default=3, help="alternating bare / perturbed runs per perturbation")
    ap.add_argument("--frames", type=int, default=20, help="frames per render / corruption measurement")
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--render-every", type=int, default=5)
    ap.add_argument("--no-fast-visuals", action="store_true", help="original visual meshes")
    args = ap.parse_args(argv)

    import robustvla.envs as envs
    from robustvla import perturbations as P

    actions = _actions(args.steps)
    env = envs.make(args.suite, args.task, resolution=args.resolution, render_every=args.render_every,
                    lite=True, fast_visuals=not args.no_fast_visuals)
    time_episode(env, actions[:5])  # warm-up
    env.reset(seed=0, options={"init_state": 0})
    render_ms = time_render(env, args.frames)
    frame = env.render_cameras()

    rows, build_s, bare_all = {}, None, []
    for name in P.names():
        t = time.perf_counter()
        penv = envs.PerturbedEnv(env, [name], cache_scene=False)
        if name == "environment/irrelevant_objects":
            build_s = time.perf_counter() - t
        runs = {"bare_reset": [], "bare_step": [], "reset": [], "step": [], "own": []}
        try:
            time_episode(penv, actions[:2])  # warm-up (the first reset of a new scene starts its GL context)
            for _ in range(args.repeats):  # bare and perturbed runs alternate; the fastest of each counts
                r0, s0 = time_episode(env, actions)
                runs["bare_reset"].append(r0)
                runs["bare_step"].append(s0)
                with InnerClock(penv.unwrapped) as clock:
                    t = time.perf_counter()
                    penv.reset(seed=0, options={"init_state": 0})
                    runs["reset"].append(1000 * (time.perf_counter() - t))
                    clock.reset()
                    t = time.perf_counter()
                    for a in actions:
                        penv.step(a)
                    step_ms = 1000 * (time.perf_counter() - t) / len(actions)
                runs["step"].append(step_ms)
                runs["own"].append(step_ms - 1000 * clock.seconds / max(clock.calls, 1))
        finally:
            penv.detach()
        bare_all += runs["bare_step"]
        rows[name] = {k: min(v) for k, v in runs.items()}
        if name.startswith("observation/"):
            rows[name]["frame_ms"] = time_corruption(P.make(name), frame, args.frames)
    env.close()
    bare_step = float(np.median(bare_all))

    print(f"\n{args.suite} task {args.task}: {args.resolution} px, cameras {list(envs.CAMERAS)}, render_every="
          f"{args.render_every}, lite, fast visuals {'off' if args.no_fast_visuals else 'on'}; {args.steps} steps x "
          f"{args.repeats} alternating runs, {args.frames} frames per row; {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}, {platform.machine()}")
    print(f"bare env step: median {bare_step:.1f} ms (fastest runs per row: {min(bare_all):.1f}.."
          f"{max(r['bare_step'] for r in rows.values()):.1f} ms); one rendered frame (2 cameras): {render_ms:.1f} ms")
    if build_s is not None:
        print(f"irrelevant objects: building the scene with distractors took {build_s:.1f} s (once per env)")
    w = max(len(n) for n in rows)
    print(f"\n{'perturbation':<{w}}  {'ms/step':>8}  {'/ bare':>7}  {'own ms':>7}  {'1+own/bare':>10}  "
          f"{'ms/frame':>9}  {'/ render':>9}  {'reset +ms':>9}")
    for name, r in rows.items():
        frame_cols = (f"{r['frame_ms']:9.2f}  {r['frame_ms'] / render_ms:9.3f}" if "frame_ms" in r
                      else f"{'':>9}  {'':>9}")
        print(f"{name:<{w}}  {r['step']:8.1f}  {r['step'] / r['bare_step']:7.2f}  {r['own']:7.2f}  "
              f"{1 + r['own'] / r['bare_step']:10.3f}  {frame_cols}  {r['reset'] - r['bare_reset']:+9.0f}")
    return {"bare_step_ms": bare_step, "render_ms": render_ms, "rows": rows, "build_s": build_s}


if __name__ == "__main__":
    main()
