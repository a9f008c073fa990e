"""Headless rendering without any variable set: every entry point imports ``robustvla`` first."""

from __future__ import annotations

import os
import subprocess
import sys

SCRIPT = """
import robustvla.envs as envs
env = envs.make("fr5", task=0, render_every=1, cameras=("image",), resolution=32)
obs, _ = env.reset(seed=0)
import os
print(os.environ["MUJOCO_GL"], obs["pixels"]["image"].shape)
"""


def test_the_fr5_twin_renders_headless_without_mujoco_gl_set():
    """The FR5 twin renders through ``mujoco.Renderer``, whose GL context MuJoCo picks at import:
    without ``MUJOCO_GL`` it was GLFW, which fails without a display (``make reproduce`` at 13_fr5)."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[0] == "egl"
