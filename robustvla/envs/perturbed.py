"""Apply the paper's 17 perturbations to an env, each at its site, as a stack of wrappers.

:func:`wrap_perturbations` stacks one gymnasium wrapper per concern; :class:`PerturbedEnv`
puts the episode seeds on top. The policy never knows it is wrapped. Each perturbation acts
where the paper puts it:

============== ========================= ================================================
modality       wrapper                   site
============== ========================= ================================================
instruction    :class:`PerturbInstruction` at reset: ``obs["task"]`` is the perturbed
                                         instruction (every step), the original is
                                         ``info["instruction_original"]``
observation    :class:`PerturbImages`    every camera image the policy receives; the
                                         frames as rendered (lighting and distractors
                                         included) are ``info["pixels_clean"]`` on every
                                         rendered step
action         :class:`PerturbAction`    before the env step; the executed action (after
                                         the perturbation and the clipping to the action
                                         space, LIBERO: [-1, 1]) is ``info["executed_action"]``
environment    :class:`RelightScene`     the scene lights before each frame is rendered
environment    :class:`PushEndEffector`  a force on the end effector for the control step
                                         (``info["external_force"]``)
environment    :class:`AddDistractors`   distractor objects placed at reset
                                         (``info["distractors"]``), in a scene built once
                                         per env given and cached
(all)          :class:`GuardInstability` a simulator instability ends the episode:
                                         ``terminated=True``,
                                         ``info["failure_reason"] = "sim_instability"``
============== ========================= ================================================

The stack, outermost first: :class:`PerturbedEnv` (episode seeds), instruction, images,
action, lighting, force, instability guard, distractor scene, the env given. Several
perturbations of one modality compose in the order given, except the environment ones (one
of each kind). The input-side wrappers are always in the stack (their ``info`` keys are
always there); on a LIBERO env the lighting one is too (a reset restores the clean lights).

Seeds and steps: ``PerturbedEnv.reset(seed=s)`` starts every perturbation's episode ``s``;
a reset without a seed draws the episode seed from a generator seeded by the last seed
given (as gymnasium envs do). The step index t is the env step count: the action of step t
and the force during step t are drawn at t; the frame returned after step t gets the
observation draw and the light of t + 1 (the reset frame: 0). So the same seed gives the
same perturbed episode, and a different seed a different one.

Observations keep the env's contract on every step (they match ``observation_space``): on
a step that does not render (``info["rendered"]`` False) ``pixels`` repeats the last frame,
as perturbed when it was rendered.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from robustvla import perturbations as P
from robustvla.envs.distractors import OBJECTS, AddDistractors, DistractorLiberoEnv, close_scenes
from robustvla.envs.external_force import FORCE, PushEndEffector
from robustvla.envs.instability import GuardInstability
from robustvla.envs.libero_env import LiberoEnv
from robustvla.envs.lighting import LIGHTING, RelightScene
from robustvla.envs.wrappers import PerturbAction, PerturbImages, PerturbInstruction


def as_perturbations(perturbations: Iterable[P.Perturbation | str] | P.Perturbation | str,
                     level: float | None = None) -> list[P.Perturbation]:
    """Perturbation objects from objects or registry names (built with ``level``); an
    environment kind given twice is a ``ValueError``."""
    if isinstance(perturbations, (str, P.Perturbation)):
        perturbations = [perturbations]
    perts = []
    for p in perturbations:
        if isinstance(p, str):
            p = P.make(p, level=level)
        elif not isinstance(p, P.Perturbation):
            raise TypeError(f"expected a perturbation or a perturbation name, got {type(p).__name__}: {p!r}")
        perts.append(p)
    for name in (FORCE, OBJECTS, LIGHTING):
        if sum(p.name == name for p in perts) > 1:
            raise ValueError(f"{name} given more than once; it sets the simulator, it cannot be composed")
    return perts


def wrap_perturbations(
    env: gym.Env,
    perturbations: Iterable[P.Perturbation | str] | P.Perturbation | str,
    *,
    level: float | None = None,
    scene_seed: int = 0,
    distractor_pool: int | None = None,
    distractor_categories: Sequence[str] | None = None,
    cache_scene: bool = True,
    **distractor_kwargs: Any,
) -> gym.Env:
    """The wrapper stack (see the module) that applies ``perturbations`` to ``env``.

    ``perturbations``: objects or registry names (built with ``level``). With
    ``environment/irrelevant_objects`` the scene is rebuilt (:class:`AddDistractors`:
    ``scene_seed``, ``distractor_pool``, ``distractor_categories``, ``cache_scene`` and
    ``distractor_kwargs`` for :class:`~robustvla.envs.distractors.DistractorLiberoEnv`).
    Each wrapper starts its perturbations' episode at ``reset(seed=s)``;
    :class:`PerturbedEnv` also draws seeds for resets without one.

    Example:
        >>> import numpy as np
        >>> from robustvla.envs.toy import ToyCameraEnv
        >>> env = wrap_perturbations(ToyCameraEnv(), ["action/bias", "instruction/syntactic"])
        >>> type(env).__name__, type(env.env.env).__name__
        ('PerturbInstruction', 'PerturbAction')
        >>> obs, info = env.reset(seed=0)
        >>> env.step(np.zeros(7))[4]["executed_action"].round(2).tolist()[:2]
        [0.03, 0.03]
    """
    from robustvla.envs.fr5.env import FR5Env  # the FR5 package imports this module

    if isinstance(env.unwrapped, FR5Env):  # the FR5 twin has its own simulator-side wrappers
        from robustvla.envs.fr5.perturbed import wrap_fr5_perturbations

        return wrap_fr5_perturbations(env, perturbations, level=level)
    perts = as_perturbations(perturbations, level)
    by = {m: [p for p in perts if p.modality == m] for m in P.MODALITIES}
    kinds = {p.name: p for p in by["environment"]}
    unknown = sorted(set(kinds) - {OBJECTS, FORCE, LIGHTING})
    if unknown:
        raise ValueError(f"environment perturbations {unknown} have no LIBERO wrapper; valid on LIBERO: {sorted((OBJECTS, FORCE, LIGHTING))}")
    objects = kinds.get(OBJECTS)
    if objects is not None and objects.n > 0:
        env = AddDistractors(env, objects, scene_seed=scene_seed, pool=distractor_pool,
                             categories=distractor_categories, cache=cache_scene, **distractor_kwargs)
    elif distractor_kwargs:
        raise TypeError(f"unexpected arguments {sorted(distractor_kwargs)} (only with {OBJECTS})")
    libero = isinstance(env.unwrapped, LiberoEnv)
    if by["environment"] and not libero:
        raise TypeError(f"environment perturbations need a LIBERO env, got {type(env.unwrapped).__name__}")
    env = GuardInstability(env)
    if FORCE in kinds:
        env = PushEndEffector(env, kinds[FORCE])
    if libero:
        env = RelightScene(env, kinds.get(LIGHTING))
    env = PerturbAction(env, by["action"])
    env = PerturbImages(env, by["observation"])
    return PerturbInstruction(env, by["instruction"])


class PerturbedEnv(gym.Wrapper):
    """Apply perturbations (objects or registry names) to an env at their sites: the stack of
    :func:`wrap_perturbations` with the episode seeds on top (see the module).

    ``info`` at reset also has ``perturbation_seed`` and ``perturbations`` (what to log).

    Example:
        >>> import numpy as np
        >>> from robustvla.envs.toy import ToyCameraEnv
        >>> env = PerturbedEnv(ToyCameraEnv(), ["action/bias", "observation/gaussian", "instruction/syntactic"])
        >>> obs, info = env.reset(seed=0)
        >>> obs["task"] != info["instruction_original"], info["perturbation_seed"]
        (True, 0)
        >>> bool((obs["pixels"]["image"] != info["pixels_clean"]["image"]).any())
        True
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(7))
        >>> info["executed_action"].round(2).tolist()   # bias 0.03 on every dimension
        [0.03, 0.03, 0.03, 0.03, 0.03, 0.03, 0.03]
    """

    def __init__(
        self,
        env: gym.Env,
        perturbations: Iterable[P.Perturbation | str] | P.Perturbation | str,
        *,
        level: float | None = None,
        scene_seed: int = 0,
        distractor_pool: int | None = None,
        distractor_categories: Sequence[str] | None = None,
        cache_scene: bool = True,
        **distractor_kwargs: Any,
    ):
        perts = as_perturbations(perturbations, level)
        super().__init__(wrap_perturbations(env, perts, scene_seed=scene_seed, distractor_pool=distractor_pool,
                                            distractor_categories=distractor_categories, cache_scene=cache_scene,
                                            **distractor_kwargs))
        self.perturbations: list[P.Perturbation] = perts
        self.source_env = env
        self.scene_seed = int(scene_seed)
        self._seed_rng: np.random.Generator | None = None
        self.episode_seed: int | None = None
        self.mixed_seed: int | None = None

    @classmethod
    def mixed(cls, env: gym.Env, seed: int, level: float | None = None, **kwargs) -> PerturbedEnv:
        """The paper's mixed perturbation (Sec. 5.2): one input-side and one output-side
        perturbation drawn by :func:`robustvla.perturbations.sample_mixed` from ``seed``."""
        wrapped = cls(env, list(P.sample_mixed(seed)), level=level, **kwargs)
        wrapped.mixed_seed = int(seed)
        return wrapped

    def wrappers(self) -> list[gym.Wrapper]:
        """The stack below this wrapper, outermost first."""
        out, env = [], self.env
        while isinstance(env, gym.Wrapper):
            out.append(env)
            env = env.env
        return out

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.episode_seed = self._next_seed(seed)
        for p in self.perturbations:
            p.reset(self.episode_seed)
        obs, info = self.env.reset(seed=seed, options=options)
        info = dict(info)
        info["perturbation_seed"] = self.episode_seed
        info["perturbations"] = self.describe()
        return obs, info

    def _next_seed(self, seed: int | None) -> int:
        if seed is not None:
            self._seed_rng = np.random.default_rng(int(seed))
            return int(seed)
        if self._seed_rng is None:
            return secrets.randbits(63)
        return int(self._seed_rng.integers(2**63 - 1))

    # ------------------------------------------------------------------ bookkeeping
    def describe(self) -> list[dict[str, Any]]:
        """What to log: each perturbation's ``describe()`` (name, level, seed, parameters)."""
        out = [p.describe() for p in self.perturbations]
        scene = next((w for w in self.wrappers() if isinstance(w, AddDistractors)), None)
        if scene is not None and isinstance(self.unwrapped, DistractorLiberoEnv):
            for d in out:
                if d["name"] == OBJECTS:
                    d["scene"] = scene.describe_scene()
        return out

    def restore(self) -> None:
        """Undo the simulator changes: clean lights, no applied force."""
        for w in self.wrappers():
            if hasattr(w, "restore"):
                w.restore()

    def detach(self) -> gym.Env:
        """Restore the env given (clean lights, no force), close a scene built for this
        wrapper alone and return the env given, ready for other use."""
        self.restore()
        for w in self.wrappers():
            if isinstance(w, AddDistractors):
                w.detach()
        return self.source_env

    def close(self):
        """Close the env given and the distractor scenes built on it."""
        self.detach()
        close_scenes(self.source_env)
        self.source_env.close()


__all__ = ["FORCE", "LIGHTING", "OBJECTS", "PerturbedEnv", "as_perturbations", "close_scenes", "wrap_perturbations"]
