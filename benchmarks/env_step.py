"""Env step and render throughput: LIBERO's default loop against robustvla's fast path.

Side by side in one run, 128 px, both cameras (agent view + wrist):

- (a) LIBERO's default loop: robosuite's control loop, render every step, default render
  flags, original meshes;
- (b) the fast path: the lean control loop (``physics="lean"``), render every 5th step,
  shadows/reflections off (``lite``), decimated visual meshes (``fast_visuals``); (c) the same
  without the offscreen buffer's 4x multisampling (``msaa=False``);
- physics only (``render_every=10**9``), robosuite's loop against the lean loop on one env,
  alternated over ``--rounds`` rounds (median rate of each);
- rendered frames/s (``env.render_cameras()``, both cameras) with original / decimated meshes,
  render flags default / lite, MSAA on / off;
- how much MSAA off changes the policy's input against how much the fast visuals did: mean
  absolute pixel difference (0..255) over ``--frame-states`` states along the run, and the
  share of pixels off by more than 64 in some channel.

Run from the repository root::

    .venv/bin/python benchmarks/env_step.py [--suite libero_spatial] [--task 0] [--steps 100]

Timings on a shared CPU are noisy; compare rows of one run, not across runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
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


def time_physics(env, actions: np.ndarray, rounds: int) -> dict[str, float]:
    """Physics-only steps/s of robosuite's loop and the lean loop on one env, alternated
    ``rounds`` times (median of each), and whether both ended in the same state each round."""
    every, physics = env.render_every, env.physics
    env.render_every = 10**9  # rendering pushed past the run (render_every is read every step)
    rates: dict[str, list[float]] = {"robosuite": [], "lean": []}
    same = True
    try:
        for _ in range(rounds):
            end = {}
            for loop in ("robosuite", "lean"):
                env.physics = loop
                rates[loop].append(time_steps(env, actions))
                end[loop] = env.get_sim_state()
            same &= bool(np.array_equal(end["robosuite"], end["lean"]))
    finally:
        env.render_every, env.physics = every, physics
    return {"robosuite": float(np.median(rates["robosuite"])), "lean": float(np.median(rates["lean"])), "same_states": same}


def time_renders(env, frames: int) -> float:
    """Rendered frames per second (all of the env's cameras per frame) at a fixed state."""
    _make_current(env)
    env.reset(seed=0, options={"init_state": 0})
    env.render_cameras()  # warm-up (GL context, texture upload, a changed MSAA buffer)
    t = time.perf_counter()
    for _ in range(frames):
        env.render_cameras()
    return frames / (time.perf_counter() - t)


def _frames(env, states: list, layout: dict, msaa: bool) -> list[dict[str, np.ndarray]]:
    """Both cameras at each saved state, MSAA as asked (the env's setting is put back)."""
    _make_current(env)
    before = env.msaa
    env.msaa = msaa
    try:
        env.set_scene_layout(layout)
        out = []
        for s in states:
            env.set_sim_state(s)
            out.append(env.render_cameras())
        return out
    finally:
        env.msaa = before


def frame_changes(default, fast, actions: np.ndarray, n_states: int) -> dict[str, tuple[float, float]]:
    """(mean |pixel difference|, share of pixels off by > 64) of each rendering change, over
    ``n_states`` states along ``actions`` (both envs lite, as evaluations render)."""
    _make_current(default)
    default.reset(seed=0, options={"init_state": 0})
    layout = default.get_scene_layout()
    marks = set(np.linspace(0, len(actions) - 1, n_states).astype(int).tolist())
    states, every = [], default.render_every
    default.render_every = 10**9
    try:
        for t, a in enumerate(actions):
            default.step(a)
            if t in marks:
                states.append(default.get_sim_state())
    finally:
        default.render_every = every
    lite = default.lite, fast.lite
    default.lite = fast.lite = True
    try:
        full_on = _frames(default, states, layout, msaa=True)
        full_off = _frames(default, states, layout, msaa=False)
        fast_on = _frames(fast, states, layout, msaa=True)
        fast_off = _frames(fast, states, layout, msaa=False)
    finally:
        default.lite, fast.lite = lite

    def change(a: list, b: list) -> tuple[float, float]:
        d = np.stack([np.abs(x[k].astype(np.int16) - y[k].astype(np.int16)) for x, y in zip(a, b) for k in x])
        return float(d.mean()), float((d.max(axis=-1) > 64).mean())

    return {
        "fast visuals vs original meshes (MSAA on)": change(fast_on, full_on),
        "MSAA off vs on (fast visuals)": change(fast_off, fast_on),
        "MSAA off vs on (original meshes)": change(full_off, full_on),
        "fast visuals + MSAA off vs original + MSAA on": change(fast_off, full_on),
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--task", type=int, default=0)
    p.add_argument("--steps", type=int, default=100, help="env steps per step measurement")
    p.add_argument("--frames", type=int, default=None, help="rendered frames per render measurement (default: steps/2)")
    p.add_argument("--resolution", type=int, default=128)
    p.add_argument("--rounds", type=int, default=3, help="alternated rounds of the physics-only comparison")
    p.add_argument("--frame-states", type=int, default=5, help="states whose frames are compared")
    args = p.parse_args(argv)
    frames = args.frames or max(1, args.steps // 2)

    import robustvla.envs as envs
    from robustvla.envs import fast_visuals

    actions = _actions(args.steps)
    t0 = time.perf_counter()
    default = envs.make(args.suite, args.task, resolution=args.resolution, render_every=1, lite=False, fast_visuals=False,
                        physics="robosuite")
    t_build_default = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast = envs.make(args.suite, args.task, resolution=args.resolution, render_every=5, lite=True, fast_visuals=True,
                     physics="lean")
    t_build_fast = time.perf_counter() - t0
    faces_orig, faces_fast = _faces(default), _faces(fast)

    r = {}
    r["a"] = time_steps(default, actions)
    r["b"] = time_steps(fast, actions)
    fast.msaa = False
    r["c"] = time_steps(fast, actions)
    fast.msaa = True
    phys = time_physics(default, actions, args.rounds)
    r["phys_robosuite"], r["phys_lean"] = phys["robosuite"], phys["lean"]
    for env, name in ((default, "orig"), (fast, "fv")):
        for lite in (False, True):
            env.lite = lite
            r[f"render_{name}_{'lite' if lite else 'full'}"] = time_renders(env, frames)
    fast.lite = True
    fast.msaa = False
    r["render_fv_lite_nomsaa"] = time_renders(fast, frames)
    fast.msaa = True
    changes = frame_changes(default, fast, actions, args.frame_states)
    default.close()
    fast.close()

    phys_ms = 1000.0 / r["phys_robosuite"]
    print(f"\ncommand: {' '.join(shlex.quote(a) for a in [sys.executable, *sys.argv])}")
    print(
        f"{args.suite} task {args.task}: {args.resolution} px, cameras {list(envs.CAMERAS)}, "
        f"{args.steps} steps / {frames} frames per row; MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, {platform.machine()}"
    )
    print(
        f"fast visuals {fast_visuals.FAST_VISUALS_VERSION} (ratio {fast_visuals.TARGET_RATIO}, "
        f"min faces {fast_visuals.MIN_FACES}): rendered mesh faces {faces_orig} -> {faces_fast} "
        f"({faces_orig / faces_fast:.1f}x fewer); env build {t_build_default:.1f} s / {t_build_fast:.1f} s"
    )
    rows = [
        ("(a) default loop: robosuite physics, render every step, full flags, original meshes", "steps/s", r["a"]),
        ("(b) fast path: lean physics, render every 5, lite, fast visuals", "steps/s", r["b"]),
        ("(c) fast path without MSAA", "steps/s", r["c"]),
        (f"physics only, robosuite loop (median of {args.rounds})", "steps/s", r["phys_robosuite"]),
        (f"physics only, lean loop (median of {args.rounds})", "steps/s", r["phys_lean"]),
        ("render 2 cams: original meshes, full flags", "frames/s", r["render_orig_full"]),
        ("render 2 cams: original meshes, lite", "frames/s", r["render_orig_lite"]),
        ("render 2 cams: fast visuals, full flags", "frames/s", r["render_fv_full"]),
        ("render 2 cams: fast visuals, lite", "frames/s", r["render_fv_lite"]),
        ("render 2 cams: fast visuals, lite, no MSAA", "frames/s", r["render_fv_lite_nomsaa"]),
    ]
    w = max(len(n) for n, _, _ in rows)
    print(f"\n{'measurement':<{w}}  {'rate':>8}  {'unit':<8}  {'ms each':>8}  {'/ physics step':>14}")
    for name, unit, rate in rows:
        ms = 1000.0 / rate
        print(f"{name:<{w}}  {rate:8.1f}  {unit:<8}  {ms:8.1f}  {ms / phys_ms:14.2f}")
    print("\nratios:")
    print(f"  physics steps/s, lean / robosuite loop:              {r['phys_lean'] / r['phys_robosuite']:6.2f}x"
          f"  (same end states: {phys['same_states']})")
    print(f"  env steps/s, (b) / (a):                              {r['b'] / r['a']:6.2f}x")
    print(f"  env steps/s, (c) / (b):                              {r['c'] / r['b']:6.2f}x")
    print(f"  frames/s, fast visuals + lite / original + full:     {r['render_fv_lite'] / r['render_orig_full']:6.2f}x")
    print(f"  frames/s, fast visuals / original (full flags):      {r['render_fv_full'] / r['render_orig_full']:6.2f}x")
    print(f"  frames/s, fast visuals / original (lite):            {r['render_fv_lite'] / r['render_orig_lite']:6.2f}x")
    print(f"  frames/s, lite / full (original meshes):             {r['render_orig_lite'] / r['render_orig_full']:6.2f}x")
    print(f"  frames/s, no MSAA / MSAA (fast visuals, lite):       {r['render_fv_lite_nomsaa'] / r['render_fv_lite']:6.2f}x")
    print("rendered frame cost / physics step cost (robosuite loop):")
    print(f"  original meshes, full flags:                         {r['phys_robosuite'] / r['render_orig_full']:6.2f}")
    print(f"  fast visuals, lite:                                  {r['phys_robosuite'] / r['render_fv_lite']:6.2f}")
    print(f"  fast visuals, lite, no MSAA:                         {r['phys_robosuite'] / r['render_fv_lite_nomsaa']:6.2f}")
    print(f"\nframe changes over {args.frame_states} states, both cameras, lite flags "
          f"(mean |pixel difference| 0..255; share of pixels off by > 64):")
    for name, (mean, share) in changes.items():
        print(f"  {name:<50} {mean:6.2f}  {share:7.2%}")
    r["frame_changes"] = changes
    r["same_states"] = phys["same_states"]
    return r


if __name__ == "__main__":
    main()
