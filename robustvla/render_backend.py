"""The headless render backend: ``MUJOCO_GL=egl`` (and the matching ``PYOPENGL_PLATFORM``) unless
the user chose one.

MuJoCo picks its GL context (``mujoco.GLContext``, used by ``mujoco.Renderer``) when ``mujoco`` is
first imported, and robosuite does the same at its import. So the choice must be made before
either is imported: ``robustvla/__init__.py`` calls :func:`set_render_backend` first, so that
every entry point (the CLI, a notebook kernel, ``import robustvla.envs``) renders headless
without any variable set. On a machine with a display, set ``MUJOCO_GL=glfw`` to override.
"""

from __future__ import annotations

import os


def set_render_backend() -> str:
    """``MUJOCO_GL=egl`` (and ``PYOPENGL_PLATFORM``) unless already chosen; returns the backend."""
    backend = os.environ.setdefault("MUJOCO_GL", "egl")
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend
