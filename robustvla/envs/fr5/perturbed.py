"""Perturbations of an FR5 env, each at its site: the real-world noise analogues (Sec. 5.3) and
the 17's observation, action and instruction ones.

============================== ========================= =======================================
perturbation                   wrapper                   site
============================== ========================= =======================================
action/motor_calibration       :class:`MiscalibrateJoints` the controller's joint readings, from
                                                         the reset on (``info["joint_bias"]``)
action/serial_interference,    :class:`~robustvla.envs.wrappers.PerturbAction`
the 17's action ones                                     the command before the env step
observation (the 17's)         :class:`~robustvla.envs.wrappers.PerturbImages`
instruction/speech_recognition :class:`~robustvla.envs.wrappers.PerturbInstruction`
and the 17's instruction ones
environment/neon_light         :class:`NeonLight`        the scene's neon light and bulb, set
                                                         before the reset's first frame
environment/clutter            :class:`ClutterScene`     clutter objects placed at each reset,
                                                         after the task's objects, before the
                                                         settle steps (``info["clutter"]``)
============================== ========================= =======================================

The 17's environment perturbations are the LIBERO ones: on the FR5 the paper omits the
external force, and the real-world analogues of the other two are the neon light and the
clutter (asking for them is a ``ValueError``). :class:`FR5PerturbedEnv` puts
:class:`~robustvla.envs.PerturbedEnv`'s episode seeds on top of this stack.

Example:
    >>> import numpy as np
    >>> from robustvla.envs.fr5 import FR5Env
    >>> env = FR5PerturbedEnv(FR5Env(0, resolution=32), ["action/motor_calibration", "environment/neon_light"])
    >>> obs, info = env.reset(seed=0)
    >>> info["joint_bias"].shape, float(env.unwrapped.model.light("neon").diffuse.max()) > 0
    ((6,), True)
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np

from robustvla import perturbations as P
from robustvla.envs.fr5 import model as M
from robustvla.envs.fr5.env import FR5Env
from robustvla.envs.fr5.objects import CLUTTER, OBJECTS, footprint_radius
from robustvla.envs.perturbed import PerturbedEnv
from robustvla.envs.wrappers import PerturbAction, PerturbImages, PerturbInstruction, start_episode

CALIBRATION, SERIAL = "action/motor_calibration", "action/serial_interference"
NEON, CLUTTER_NAME = "environment/neon_light", "environment/clutter"
CLUTTER_AREA = ((0.22, 0.70), (-0.40, 0.40))  # m: where clutter may stand (x, y)
CLUTTER_GAP = 0.03  # m between a clutter object's footprint and any other
CLUTTER_ATTEMPTS = 50


def _fr5(env: gym.Env) -> FR5Env:
    base = env.unwrapped
    if not isinstance(base, FR5Env):
        raise TypeError(f"expected an FR5 env, got {type(base).__name__}")
    return base


class MiscalibrateJoints(gym.Wrapper):
    """Bias the FR5 controller's joint readings by the episode's ``action/motor_calibration`` draw."""

    def __init__(self, env: gym.Env, perturbation: P.Perturbation):
        super().__init__(env)
        self.perturbation = perturbation
        self.fr5 = _fr5(env)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        start_episode([self.perturbation], seed)
        bias = self.perturbation.bias()
        self.fr5.controller.set_bias(bias)
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, {**info, "joint_bias": bias}

    def restore(self) -> None:
        self.fr5.controller.set_bias(np.zeros(6))


class NeonLight(gym.Wrapper):
    """Switch the scene's neon light (and show its bulb) as the episode's ``environment/neon_light`` draw says."""

    def __init__(self, env: gym.Env, perturbation: P.Perturbation):
        super().__init__(env)
        self.perturbation = perturbation
        self.fr5 = _fr5(env)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        start_episode([self.perturbation], seed)
        drawn = self.perturbation.sample_params()
        self.set(drawn["rgb"], drawn["position"])
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, {**info, "neon": {"color": drawn["color"], "position": drawn["position"]}}

    def set(self, rgb: np.ndarray, position: np.ndarray) -> None:
        m = self.fr5.model
        light, bulb = m.light("neon"), m.geom("neon_bubble")
        light.pos[:] = position
        light.diffuse[:] = rgb
        light.specular[:] = 0.3 * np.asarray(rgb)
        light.ambient[:] = 0.1 * np.asarray(rgb)
        bulb.pos[:] = position
        peak = max(float(np.max(rgb)), 1e-9)
        bulb.rgba[:] = (*np.clip(np.asarray(rgb) / peak, 0, 1), 1.0)

    def restore(self) -> None:
        m = self.fr5.model
        m.light("neon").diffuse[:] = 0.0
        m.light("neon").specular[:] = 0.0
        m.light("neon").ambient[:] = 0.0
        m.light("neon").pos[:] = M.NEON_PARK
        m.geom("neon_bubble").pos[:] = M.NEON_PARK
        m.geom("neon_bubble").rgba[3] = 0.0


class ClutterScene(gym.Wrapper):
    """Place the episode's ``environment/clutter`` objects on the table at every reset."""

    def __init__(self, env: gym.Env, perturbation: P.Perturbation):
        super().__init__(env)
        self.perturbation = perturbation
        self.fr5 = _fr5(env)
        self.placed: list[dict[str, Any]] = []
        self.fr5.reset_hooks.append(self._place)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        start_episode([self.perturbation], seed)
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, {**info, "clutter": [dict(c) for c in self.placed]}

    def _place(self, env: FR5Env) -> None:
        """For each chosen object, the first placement (attempt 0, 1, ...) clear of everything else."""
        self.placed = []
        names = self.perturbation.choose(CLUTTER)
        taken = [(env.body_pose(n)[0][:2], footprint_radius(OBJECTS[s])) for n, s, _ in env.spec_task.objects]
        taken.append((np.zeros(2), 0.12))  # the robot's base
        for i, name in enumerate(names):
            radius = footprint_radius(CLUTTER[name])
            for attempt in range(CLUTTER_ATTEMPTS):
                spot = self.perturbation.placements(attempt)[i]
                xy = np.array([lo + u * (hi - lo) for u, (lo, hi) in zip(spot["uv"], CLUTTER_AREA, strict=True)])
                if all(np.linalg.norm(xy - c) >= r + radius + CLUTTER_GAP for c, r in taken):
                    body = f"clutter_{name}"
                    env.place_object(body, (xy[0], xy[1], M.TABLE_TOP), spot["yaw"])
                    env.set_object_rgba(body, (*spot["rgb"], 1.0))
                    taken.append((xy, radius))
                    self.placed.append({"object": name, "xy": xy.tolist(), "yaw": spot["yaw"], "attempt": attempt})
                    break

    def restore(self) -> None:
        """Take the clutter off the table (the next reset places none unless this wrapper is used)."""
        if self._place in self.fr5.reset_hooks:
            self.fr5.reset_hooks.remove(self._place)
        self.fr5.park_clutter()


def as_fr5_perturbations(perturbations: Iterable[P.Perturbation | str] | P.Perturbation | str,
                         level: float | None = None) -> list[P.Perturbation]:
    """Perturbation objects from objects or names; ``ValueError`` for the LIBERO-scene ones or a
    simulator-side kind given twice."""
    if isinstance(perturbations, (str, P.Perturbation)):
        perturbations = [perturbations]
    perts = [P.make(p, level=level) if isinstance(p, str) else p for p in perturbations]
    for p in perts:
        if not isinstance(p, P.Perturbation):
            raise TypeError(f"expected a perturbation or a perturbation name, got {type(p).__name__}: {p!r}")
        if p.modality == "environment" and p.name not in (NEON, CLUTTER_NAME):
            raise ValueError(f"{p.name} is a LIBERO-scene perturbation; on the FR5 use {NEON} or {CLUTTER_NAME} "
                             "(the external force is omitted, as in the paper)")
    for name in (CALIBRATION, NEON, CLUTTER_NAME):
        if sum(p.name == name for p in perts) > 1:
            raise ValueError(f"{name} given more than once; it sets the simulator, it cannot be composed")
    return perts


def wrap_fr5_perturbations(env: gym.Env, perturbations, *, level: float | None = None) -> gym.Env:
    """The wrapper stack (see the module) that applies ``perturbations`` to an FR5 env, outermost
    first: instruction, images, action, calibration, neon light, clutter, the env given."""
    _fr5(env)
    perts = as_fr5_perturbations(perturbations, level)
    kinds = {p.name: p for p in perts}
    if CLUTTER_NAME in kinds:
        env = ClutterScene(env, kinds[CLUTTER_NAME])
    if NEON in kinds:
        env = NeonLight(env, kinds[NEON])
    if CALIBRATION in kinds:
        env = MiscalibrateJoints(env, kinds[CALIBRATION])
    env = PerturbAction(env, [p for p in perts if p.modality == "action" and p.name != CALIBRATION])
    env = PerturbImages(env, [p for p in perts if p.modality == "observation"])
    return PerturbInstruction(env, [p for p in perts if p.modality == "instruction"])


class FR5PerturbedEnv(PerturbedEnv):
    """:class:`~robustvla.envs.PerturbedEnv` (episode seeds, ``describe``, ``restore``/``detach``)
    over the FR5 stack of :func:`wrap_fr5_perturbations`."""

    def __init__(self, env: gym.Env, perturbations, *, level: float | None = None):
        perts = as_fr5_perturbations(perturbations, level)
        gym.Wrapper.__init__(self, wrap_fr5_perturbations(env, perts))
        self.perturbations = perts
        self.source_env = env
        self.scene_seed = 0
        self._seed_rng = None
        self.episode_seed = None
        self.mixed_seed = None


__all__ = ["CALIBRATION", "CLUTTER_NAME", "NEON", "SERIAL", "ClutterScene", "FR5PerturbedEnv", "MiscalibrateJoints",
           "NeonLight", "as_fr5_perturbations", "wrap_fr5_perturbations"]
