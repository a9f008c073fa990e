"""The data of the paper's Fig. 2 (the 17 perturbations across the four modalities, on LIBERO).

:func:`example_frames` gives one camera frame per image and environment perturbation,
:func:`example_actions` the action perturbations of a clean sequence
(:func:`smooth_actions`), :func:`example_instructions` the instruction perturbations of
some instructions; :mod:`robustvla.plots.perturbations` draws them.

Example:
    >>> clean = smooth_actions(60, seed=0)
    >>> perturbed = example_actions(clean, seed=0)
    >>> clean.shape, sorted(perturbed)[0], perturbed["action/bias"].shape
    ((60, 7), 'action/bias', (60, 7))
    >>> example_instructions(["pick up the bowl"])[0]["original"]
    'pick up the bowl'
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from robustvla import perturbations as P
from robustvla.envs.camera import project
from robustvla.envs.libero_env import CAMERAS, LiberoEnv
from robustvla.envs.perturbed import FORCE, LIGHTING, OBJECTS, PerturbedEnv


@dataclass
class ExampleFrames:
    """What :func:`example_frames` gives: frames and notes by perturbation name, and where
    the external force acts in the force frame (``force_arrow``: (row, col) of the
    end effector before the push and of a point 30 cm further along the force)."""

    frames: dict[str, np.ndarray]
    notes: dict[str, str]
    force_arrow: tuple[tuple[float, float], tuple[float, float]] | None = None


def project_to_pixels(env: LiberoEnv, points: np.ndarray, key: str = "image") -> np.ndarray:
    """(row, col) of world points in the env's frames of camera ``key`` (pinhole model of
    the MuJoCo camera; the env's frames are MuJoCo's rotated by 180 degrees)."""
    return project(env.sim, points, CAMERAS[key], env.resolution, mirrored=True)


def example_frames(env: LiberoEnv, seed: int = 0, init_state: int | None = 0, key: str = "image") -> ExampleFrames:
    """One camera frame per image and environment perturbation on a real LIBERO frame.

    ``frames["clean"]`` is the frame at reset (``init_state``), ``frames[name]`` the same
    frame under each of the 6 observation perturbations (drawn for step 0) and the scene
    under each of the 3 environment perturbations: lighting and distractors at reset, the
    external force at the end of the first push (no-op actions until then). ``notes[name]``
    says what was drawn. ``env`` is left as it was.
    """
    opts = {"init_state": init_state} if init_state is not None else None
    cam = CAMERAS[key]
    obs, _ = env.reset(seed=seed, options=opts)
    frames: dict[str, np.ndarray] = {"clean": obs["pixels"][key]}
    notes: dict[str, str] = {"clean": f"{env.suite} task {env.task_id}"}
    for name in P.names("observation"):
        p = P.make(name).reset(seed)
        drawn = {k: v for k, v in p.sample_params(0, frames["clean"].shape, cam).items() if np.isscalar(v)}
        notes[name] = _short(drawn or p.params)
        frames[name] = p(frames["clean"], step=0, camera=cam)
    noop = np.array([0, 0, 0, 0, 0, 0, -1.0])
    # external force: run to the end of the first push without rendering, then render
    force = P.make(FORCE).reset(seed)
    start, length = force.windows(10**6)[0]
    every = env.render_every
    pushed = PerturbedEnv(env, [force])
    try:
        env.render_every = 10**9
        pushed.reset(seed=seed, options=opts)
        eef0 = env.agent_pos()[:3].astype(np.float64)
        direction = force.force_vector / max(np.linalg.norm(force.force_vector), 1e-12)
        arrow = project_to_pixels(env, np.stack([eef0, eef0 + 0.3 * direction]), key)
        for _ in range(start + length):
            pushed.step(noop)
        frames[FORCE] = env.render_cameras()[key]
        moved = env.agent_pos()[:3] - eef0
        notes[FORCE] = (f"{force.magnitude:.0f} N along +x, steps {start}-{start + length - 1}: "
                        f"end effector moved {100 * moved[0]:+.1f} cm in x")
    finally:
        env.render_every = every
        pushed.detach()
    for name in (OBJECTS, LIGHTING):
        penv = PerturbedEnv(env, [name], cache_scene=False)
        try:
            obs, info = penv.reset(seed=seed, options=opts)
            frames[name] = obs["pixels"][key]
            if name == OBJECTS:
                notes[name] = ", ".join(d["category"].replace("_", " ") for d in info["distractors"])
            else:
                lp = penv.perturbations[0].sample_params(0)
                notes[name] = f"intensity {lp['intensity']:.2f}, azimuth {math.degrees(lp['azimuth']):.0f} deg"
        finally:
            penv.detach()
    env.reset(seed=seed, options=opts)
    return ExampleFrames(frames, notes, (tuple(arrow[0]), tuple(arrow[1])))


def _short(params: dict[str, Any]) -> str:
    return ", ".join(f"{k}={float(v):.3g}" for k, v in params.items()
                     if np.isscalar(v) and not isinstance(v, (str, bool)))


def smooth_actions(n: int = 120, seed: int = 0, amplitude: float = 0.5) -> np.ndarray:
    """A smooth synthetic clean action sequence (n, 7): one sinusoid of amplitude
    ``amplitude`` per arm dimension (periods 40..90 steps, phases from ``seed``), the gripper
    open (-1) for the first half and closed (+1) after."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None]
    period = np.array([60.0, 90.0, 45.0, 80.0, 70.0, 50.0])
    arm = amplitude * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi, size=6))
    grip = np.where(np.arange(n) < n // 2, -1.0, 1.0)[:, None]
    return np.concatenate([arm, grip], axis=1)


def example_actions(clean: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """Each action perturbation applied to the clean sequence (row t is step t), clipped to
    [-1, 1] as the env executes it."""
    return {name: np.clip(P.make(name).reset(seed)(clean, step=0), -1.0, 1.0) for name in P.names("action")}


def example_instructions(instructions: Iterable[str], seed: int = 0) -> list[dict[str, str]]:
    """For each instruction: the original and its 3 instruction perturbations (seed ``seed``)."""
    rows = []
    for text in instructions:
        row = {"original": text}
        for name in P.names("instruction"):
            row[name] = P.make(name).reset(seed)(text)
        rows.append(row)
    return rows


__all__ = ["ExampleFrames", "example_actions", "example_frames", "example_instructions", "project_to_pixels", "smooth_actions"]
