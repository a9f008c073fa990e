"""Building a LIBERO env: LIBERO's own construction against robustvla's, side by side.

- (a) LIBERO's way, as robustvla built envs before 2026-12-25: ``OffScreenRenderEnv`` (its
  simulator and render context), then, for fast visuals, the scene rebuilt with simplified
  meshes (a second simulator and a second render context);
- (b) ``robustvla.envs.make``: the render context made once, on the simulator that stays.

Each round builds, resets and renders one env of each way, alternated, and closes it; the rows
are the medians over ``--rounds``. It also checks that the two ways draw the same frames after
the reset and after a few steps (both cameras, every render setting asked for).

Run from the repository root::

    .venv/bin/python benchmarks/env_build.py [--suite libero_spatial] [--task 0] [--rounds 5]

Timings on a shared CPU are noisy; compare rows of one run, not across runs.
"""

from __future__ import annotations

import argparse
import platform
import shlex
import statistics
import sys
import time

import numpy as np


def libero_way(env):
    """``env``'s robosuite env built as LIBERO's OffScreenRenderEnv builds it (a render context
    on every simulator), with the same fast-visuals rebuild robustvla made before."""
    from libero.libero.envs import OffScreenRenderEnv

    from robustvla.envs.fast_visuals import simplify_visual_meshes
    from robustvla.envs.libero_env import CAMERAS

    rs = OffScreenRenderEnv(bddl_file_name=env.bddl_file, camera_heights=env.resolution, camera_widths=env.resolution,
                            camera_names=[CAMERAS[c] for c in env.cameras], use_camera_obs=False, hard_reset=False, ignore_done=True, horizon=10**6)
    if env.fast_visuals:
        rs.env.set_xml_processor(simplify_visual_meshes)
        rs.env.reset_from_xml_string(rs.env.model.get_xml())
    rs.reset()
    return rs


def frames(env, steps: int) -> list[np.ndarray]:
    """Both cameras after the reset to init state 0 and after ``steps`` steps."""
    obs, _ = env.reset(seed=0, options={"init_state": 0})
    out = list(obs["pixels"].values())
    for _ in range(steps):
        obs, *_ = env.step(np.array([0.3, 0.0, -0.2, 0.0, 0.0, 0.0, -1.0], np.float32))
    return out + list(obs["pixels"].values())


def same_frames(env, steps: int) -> bool:
    """Whether ``env`` draws the same frames through LIBERO's construction as through its own."""
    base = env.unwrapped
    ours = frames(env, steps)
    own, own_lean = base._rs, base._lean
    theirs = libero_way(base)
    try:
        base._rs = theirs  # step and render through LIBERO's construction
        base._lean = base._lean_stepper(theirs.env) if base.physics == "lean" else None
        base._apply_msaa(theirs.env.sim)
        return all(np.array_equal(x, y) for x, y in zip(ours, frames(env, steps), strict=True))
    finally:
        base._rs, base._lean = own, own_lean
        theirs.close()


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=5, help="steps before the second frames compared")
    args = ap.parse_args(argv)

    import robustvla.envs as envs

    print(f"# {shlex.join(['benchmarks/env_build.py', *sys.argv[1:]])}\n# {platform.processor() or platform.machine()}, python {platform.python_version()}")
    settings = {"fast visuals, lite": dict(fast_visuals=True, lite=True), "full visuals": dict(fast_visuals=False, lite=False)}
    times = {(name, way): [] for name in settings for way in ("a", "b")}
    same = {}
    for name, kw in settings.items():  # also warms the imports and the disk caches, out of the timings
        env = envs.make(args.suite, task=args.task, resolution=args.resolution, **kw)
        same[name] = same_frames(env, args.steps)
        env.close()
    for _ in range(args.rounds):
        for name, kw in settings.items():
            t = time.perf_counter()
            env = envs.make(args.suite, task=args.task, resolution=args.resolution, **kw)  # built and reset once, as (a)
            times[name, "b"].append(time.perf_counter() - t)
            t = time.perf_counter()
            theirs = libero_way(env.unwrapped)
            times[name, "a"].append(time.perf_counter() - t)
            theirs.close()
            env.close()
    print(f"\nbuild (and the reset inside it), median of {args.rounds} rounds alternated:")
    print(f"{'settings':<20} {'(a) LIBERO s':>12} {'(b) robustvla s':>15} {'(a)/(b)':>8}  same frames")
    r = {}
    for name in settings:
        a, b = statistics.median(times[name, "a"]), statistics.median(times[name, "b"])
        r[name] = {"a": a, "b": b, "same_frames": same[name]}
        print(f"{name:<20} {a:12.2f} {b:15.2f} {a / b:8.2f}x  {same[name]}")
    return r


if __name__ == "__main__":
    main()
