"""Env step and render throughput: LIBERO's default loop against robustvla's fast path.

Side by side in one run, 128 px, both cameras (agent view + wrist):

- (a) LIBERO's default loop: render every step, default render flags, original meshes;
- (b) the fast path: render every 5th step, shadows/reflections off (``lite``), decimated
  visual meshes (``fast_visuals``);
- physics only (``render_every=10**9``);
- rendered frames/s (``env.render_cameras()``, both cameras) with original / decimated meshes,
  render flags default / lite; and, for information, fast visuals + lite without the offscreen
  buffer's 4x multisampling (MuJoCo's ``offsamples``; not an env option).

Run from the repository root::

    .venv/bin/python benchmarks/env_step.py [--suite libero_spatial] [--task 0] [--steps 100]

Timings on a shared CPU are noisy; compare rows of one run, not across runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def _faces(env) -> int:
    """Faces of the mesh geoms robosuite renders (visual geoms: contype = conaffinity = 0)."""
    import mujoco

    m = env.sim.model._model
    mesh = (m.geom_type == mujoco.mjtGeom.mjGEOM_MESH) & (m.geom_contype == 0) & (m.geom_conaffinity == 0)
    return int(m.mesh_facenum[m.geom_dataid[mesh]].sum())


def _actions(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.3, 0.3, size=(n, 7))
    a[:, 6] = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    return a


def _make_current(env) -> None:
    """robosuite makes an env's GL context current only when it creates it; with two envs in
    one process, rendering one would otherwise draw through the other's context."""
    env.sim._render_context_offscreen.gl_ctx.make_current()


def time_steps(env, actions: np.ndarray) -> float:
    """Env steps per second over ``actions`` (from LIBERO's stored init state 0)."""
    _make_current(env)
    env.reset(seed=0, options={"init_state": 0})
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    return len(actions) / (time.perf_counter() - t)


def time_renders(env, frames: int) -> float:
    """Rendered frames per second (all of the env's cameras per frame) at a fixed state."""
    _make_current(env)
    env.reset(seed=0, options={"init_state": 0})
    env.render_cameras()  # warm-up (GL context, texture upload)
    t = time.perf_counter()
    for _ in range(frames):
        env.render_cameras()
    return frames / (time.perf_counter() - t)


def _time_renders_without_msaa(env, frames: int) -> float:
    """:func:`time_renders` with the offscreen buffer rebuilt with ``offsamples=0``, then restored."""
    ctx, vis = env.sim._render_context_offscreen, env.sim.model._model.vis
    samples = vis.quality.offsamples
    _make_current(env)
    try:
        vis.quality.offsamples = 0
        ctx.con.free()
        ctx._set_mujoco_context_and_buffers()
        return time_renders(env, frames)
    finally:
        vis.quality.offsamples = samples
        ctx.con.free()
        ctx._set_mujoco_context_and_buffers()


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--task", type=int, default=0)
    p.add_argument("--steps", type=int, default=100, help="env steps per step measurement")
    p.add_argument("--frames", type=int, default=None, help="rendered frames per render measurement (default: steps/2)")
    p.add_argument("--resolution", type=int, default=128)
    args = p.parse_args(argv)
    frames = args.frames or max(1, args.steps // 2)

    import robustvla.envs as envs
    from robustvla.envs import fast_visuals

    actions = _actions(args.steps)
    t0 = time.perf_counter()
    default = envs.make(args.suite, args.task, resolution=args.resolution, render_every=1, lite=False, fast_visuals=False)
    t_build_default = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast = envs.make(args.suite, args.task, resolution=args.resolution, render_every=5, lite=True, fast_visuals=True)
    t_build_fast = time.perf_counter() - t0
    faces_orig, faces_fast = _faces(default), _faces(fast)

    r = {}
    r["a"] = time_steps(default, actions)
    r["b"] = time_steps(fast, actions)
    # physics only: same env, rendering pushed past the episode (render_every is read every step)
    default.render_every = 10**9
    r["phys"] = time_steps(default, actions)
    default.render_every = 1
    for env, name in ((default, "orig"), (fast, "fv")):
        for lite in (False, True):
            env.lite = lite
            r[f"render_{name}_{'lite' if lite else 'full'}"] = time_renders(env, frames)
    fast.lite = True
    # not an env option (yet): no multisampling in the offscreen buffer (MuJoCo's default is 4x)
    r["render_fv_lite_nomsaa"] = _time_renders_without_msaa(fast, frames)
    default.close()
    fast.close()

    phys_ms = 1000.0 / r["phys"]
    print(
        f"\n{args.suite} task {args.task}: {args.resolution} px, cameras {list(envs.CAMERAS)}, "
        f"{args.steps} steps / {frames} frames per row; MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, {platform.machine()}"
    )
    print(
        f"fast visuals {fast_visuals.FAST_VISUALS_VERSION} (ratio {fast_visuals.TARGET_RATIO}, "
        f"min faces {fast_visuals.MIN_FACES}): rendered mesh faces {faces_orig} -> {faces_fast} "
        f"({faces_orig / faces_fast:.1f}x fewer); env build {t_build_default:.1f} s / {t_build_fast:.1f} s"
    )
    rows = [
        ("(a) default loop: render every step, full flags, original meshes", "steps/s", r["a"]),
        ("(b) fast path: render every 5, lite, fast visuals", "steps/s", r["b"]),
        ("physics only (render_every=10**9)", "steps/s", r["phys"]),
        ("render 2 cams: original meshes, full flags", "frames/s", r["render_orig_full"]),
        ("render 2 cams: original meshes, lite", "frames/s", r["render_orig_lite"]),
        ("render 2 cams: fast visuals, full flags", "frames/s", r["render_fv_full"]),
        ("render 2 cams: fast visuals, lite", "frames/s", r["render_fv_lite"]),
        ("render 2 cams: fast visuals, lite, no MSAA (not an env option)", "frames/s", r["render_fv_lite_nomsaa"]),
    ]
    w = max(len(n) for n, _, _ in rows)
    print(f"\n{'measurement':<{w}}  {'rate':>8}  {'unit':<8}  {'ms each':>8}  {'/ physics step':>14}")
    for name, unit, rate in rows:
        ms = 1000.0 / rate
        print(f"{name:<{w}}  {rate:8.1f}  {unit:<8}  {ms:8.1f}  {ms / phys_ms:14.2f}")
    print("\nratios (fast / default):")
    print(f"  env steps/s, (b) / (a):                              {r['b'] / r['a']:6.2f}x")
    print(f"  frames/s, fast visuals + lite / original + full:     {r['render_fv_lite'] / r['render_orig_full']:6.2f}x")
    print(f"  frames/s, fast visuals / original (full flags):      {r['render_fv_full'] / r['render_orig_full']:6.2f}x")
    print(f"  frames/s, fast visuals / original (lite):            {r['render_fv_lite'] / r['render_orig_lite']:6.2f}x")
    print(f"  frames/s, lite / full (original meshes):             {r['render_orig_lite'] / r['render_orig_full']:6.2f}x")
    print("rendered frame cost / physics step cost:")
    print(f"  original meshes, full flags:                         {r['phys'] / r['render_orig_full']:6.2f}")
    print(f"  fast visuals, lite:                                  {r['phys'] / r['render_fv_lite']:6.2f}")
    print(f"  fast visuals, lite, no MSAA:                         {r['phys'] / r['render_fv_lite_nomsaa']:6.2f}")
    return r


if __name__ == "__main__":
    main()
