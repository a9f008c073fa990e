"""Environment uncertainties (paper appendix A.3): the parameters and seeded schedules.

These classes say *what* to do at each step of an episode (the force to push with, the
distractors to add and where, the light to set); the simulator side (``robustvla.envs``)
does it. Everything is a deterministic function of the episode seed given to ``reset``
and of the step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, ClassVar

import numpy as np

from .base import Perturbation, _require, keyed_rng, register

#: the largest push the unified level maps to (level 0.5 is the paper's 200 N)
MAX_FORCE_N = 400.0
#: the most distractors LIBERO scenes take (appendix A.3: three "approaches the upper bound")
MAX_DISTRACTORS = 3


class EnvironmentPerturbation(Perturbation):
    """Base of the environment perturbations (simulator-side application)."""


@register("environment/external_force")
class ExternalForce(EnvironmentPerturbation):
    r"""External force: ``F_total = F_control + F_external``,
    ``F_external(t) = F_0 d`` for ``t in [t_i, t_i + Delta t_i]``, else 0;
    F_0 = 200 N along d = (1, 0, 0), each push lasting 5 +/- 2 steps, pushes recurring at
    random intervals of 40-50 steps.

    Schedule (the paper gives only the ranges): push k starts ``gap_k`` steps after push
    k-1 started (push 0: ``gap_0`` steps after the episode start), ``gap_k`` uniform on
    the integers 40..50; it lasts ``duration_k`` steps, uniform on 3..7, so it covers steps
    ``start_k .. start_k + duration_k - 1``. Push k's draws come from a generator keyed
    by (seed, k): ``force_at(step)`` depends only on the seed and the step.

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("environment/external_force").reset(seed=0)
        >>> start, length = p.windows(100)[0]
        >>> 40 <= start <= 50, 3 <= length <= 7, p.force_at(start).tolist()
        (True, True, [200.0, 0.0, 0.0])
    """

    magnitude: float = 200.0  # appendix A.3: "F_0 = 200 N"
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)  # "along (1,0,0) (x-axis)"
    duration: int = 5  # "each application lasting 5 +/- 2 timesteps"
    duration_jitter: int = 2
    interval_min: int = 40  # "occurring at random intervals of 40-50 steps"
    interval_max: int = 50
    level_param: ClassVar[str] = "magnitude"
    level_scale: ClassVar[float] = MAX_FORCE_N
    per: ClassVar[str] = "episode"

    def _check(self):
        _require(self.magnitude >= 0, f"{self.name}: magnitude must be >= 0")
        _require(len(self.direction) == 3 and np.linalg.norm(self.direction) > 0,
                 f"{self.name}: direction must be a non-zero 3-vector, got {self.direction}")
        _require(self.duration - self.duration_jitter >= 1 and self.duration_jitter >= 0,
                 f"{self.name}: need duration - duration_jitter >= 1")
        _require(1 <= self.interval_min <= self.interval_max,
                 f"{self.name}: need 1 <= interval_min <= interval_max")

    def _on_reset(self):
        self._windows: list[tuple[int, int]] = []

    def _window(self, k: int) -> tuple[int, int]:
        while len(self._windows) <= k:
            i = len(self._windows)
            rng = self.rng("push", i)
            gap = int(rng.integers(self.interval_min, self.interval_max + 1))
            length = int(rng.integers(self.duration - self.duration_jitter,
                                      self.duration + self.duration_jitter + 1))
            start = gap + (self._windows[-1][0] if self._windows else 0)
            self._windows.append((start, length))
        return self._windows[k]

    def windows(self, horizon: int) -> list[tuple[int, int]]:
        """The pushes (start step, length in steps) that start before ``horizon``."""
        out, k = [], 0
        while (w := self._window(k))[0] < horizon:
            out.append(w)
            k += 1
        return out

    @property
    def force_vector(self) -> np.ndarray:
        d = np.asarray(self.direction, dtype=np.float64)
        return self.magnitude * d / np.linalg.norm(d)

    def sample_params(self, step: int) -> dict[str, Any]:
        """The push active at ``step`` (or None) and the force vector (N) to apply."""
        k = 0
        while (w := self._window(k))[0] <= step:
            start, length = w
            if step < start + length:
                return {"window": w, "force": self.force_vector}
            k += 1
        return {"window": None, "force": np.zeros(3)}

    def force_at(self, step: int) -> np.ndarray:
        """The external force (N, world frame) to apply at control step ``step``."""
        return self.sample_params(step)["force"]


@register("environment/irrelevant_objects")
class IrrelevantObjects(EnvironmentPerturbation):
    """Irrelevant objects: ``n`` distractor assets from unrelated tasks placed close to the
    target object or the goal location; n = 3, within ``radius`` = 0.15 m.

    The paper gives the count and "in close proximity"; the radius, the anchor rule (each
    distractor picks target or goal with equal chance) and the offsets (uniform over the
    disc) are this package's choices. ``choose`` and ``placements`` are seeded; the
    simulator retries a placement that collides with ``attempt = 1, 2, ...``.

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("environment/irrelevant_objects").reset(seed=1)
        >>> names = ["ketchup", "milk", "butter", "book", "mug"]
        >>> objs = p.choose(names)
        >>> len(objs), len(set(objs)), objs == p.choose(reversed(names))
        (3, 3, True)
    """

    n: int = 3  # appendix A.3: "The number of distractors was fixed to three"
    radius: float = 0.15  # metres; "in close proximity" (our choice)
    anchors: tuple[str, ...] = ("target", "goal")
    level_param: ClassVar[str] = "n"
    per: ClassVar[str] = "episode"

    @classmethod
    def level_to_params(cls, level):
        return {"n": int(round(MAX_DISTRACTORS * level))}

    def _check(self):
        _require(int(self.n) == self.n and self.n >= 0, f"{self.name}: n must be an int >= 0")
        _require(self.radius >= 0, f"{self.name}: radius must be >= 0")
        _require(len(self.anchors) >= 1, f"{self.name}: need at least one anchor")

    def _seed(self, seed: int | None) -> int:
        if seed is None:
            if self.seed is None:
                raise RuntimeError(f"{self.name}: call reset(seed) or pass seed=")
            return self.seed
        return int(seed)

    def choose(self, candidates: Iterable[str], seed: int | None = None) -> list[str]:
        """``n`` distinct names from ``candidates`` (order-independent), seeded."""
        pool = sorted(set(candidates))
        if len(pool) < self.n:
            raise ValueError(f"{self.name}: need at least {self.n} candidates, got {len(pool)}")
        rng = keyed_rng(self._seed(seed), self.name, "choose")
        idx = rng.choice(len(pool), size=self.n, replace=False)
        return [pool[i] for i in idx]

    def placements(self, seed: int | None = None, attempt: int = 0) -> list[dict[str, Any]]:
        """For each distractor: its anchor and an (dx, dy) offset (m) from the anchor."""
        rng = keyed_rng(self._seed(seed), self.name, "place", attempt)
        out = []
        for _ in range(self.n):
            anchor = self.anchors[int(rng.integers(len(self.anchors)))]
            r = self.radius * math.sqrt(rng.random())
            phi = 2.0 * math.pi * rng.random()
            out.append({"anchor": anchor, "offset": (r * math.cos(phi), r * math.sin(phi))})
        return out

    def sample_params(self, candidates: Sequence[str], attempt: int = 0) -> dict[str, Any]:
        """Objects and placements for this episode."""
        return {"objects": self.choose(candidates), "placements": self.placements(None, attempt)}


@register("environment/lighting")
class LightingVariation(EnvironmentPerturbation):
    r"""Lighting variation (Phong model, ``I_d = k_d I_light max(0, n . l)``):
    ``I_light ~ Gamma(k, theta)``, k = 1, theta = 1; light direction with azimuth
    ``~ U(0, 2 pi)`` redrawn every 3 steps, elevation fixed at 45 degrees.

    Choices where the paper is silent: the intensity is drawn once per episode
    (``redraw_intensity=True`` redraws it with the direction); the nominal, unperturbed
    light is intensity 1 from azimuth 0 (level 0). ``gamma_theta = 0`` means "no intensity
    perturbation": the intensity stays 1. ``light_at`` returns the intensity and the unit
    vector towards the light, ``(cos el cos az, cos el sin az, sin el)``.

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("environment/lighting").reset(seed=0)
        >>> (i0, d0), (i2, d2) = p.light_at(0), p.light_at(2)
        >>> i0 == i2, bool((d0 == d2).all()), round(float(d0[2]), 4)
        (True, True, 0.7071)
    """

    gamma_k: float = 1.0  # appendix A.3: "Gamma(k, theta) with k = 1.0"
    gamma_theta: float = 1.0  # "and sigma^2 = 1.0" (variance k theta^2 = 1: theta = 1)
    azimuth_span: float = 2.0 * math.pi  # "azimuth angle theta ~ U(0, 2 pi)"
    elevation_deg: float = 45.0  # "fixing the elevation at 45 degrees"
    every: int = 3  # "the light direction was updated every 3 simulation steps"
    redraw_intensity: bool = False
    level_param: ClassVar[str] = "gamma_theta"
    per: ClassVar[str] = "episode"

    @classmethod
    def level_to_params(cls, level):
        v = 2.0 * level  # variance of a mean-1 Gamma; level 0.5 is the paper's Gamma(1, 1)
        return {"gamma_k": 1.0 / v if v > 0 else 1.0, "gamma_theta": v,
                "azimuth_span": 2.0 * math.pi * min(1.0, 2.0 * level)}

    def _check(self):
        _require(self.gamma_k > 0 and self.gamma_theta >= 0,
                 f"{self.name}: need gamma_k > 0 and gamma_theta >= 0")
        _require(0 <= self.azimuth_span <= 2 * math.pi + 1e-12,
                 f"{self.name}: azimuth_span must be in [0, 2 pi]")
        _require(int(self.every) == self.every and self.every >= 1,
                 f"{self.name}: every must be an int >= 1")

    def sample_params(self, step: int) -> dict[str, Any]:
        """Intensity, azimuth and elevation (radians) and the direction at ``step``."""
        block = int(step) // int(self.every)
        if self.gamma_theta == 0:
            intensity = 1.0
        else:
            rng = self.rng("intensity", block) if self.redraw_intensity else self.rng("intensity")
            intensity = float(rng.gamma(self.gamma_k, self.gamma_theta))
        az = float(self.rng("azimuth", block).uniform(0.0, self.azimuth_span))
        el = math.radians(self.elevation_deg)
        direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                              math.sin(el)])
        return {"intensity": intensity, "azimuth": az, "elevation": el, "direction": direction}

    def light_at(self, step: int) -> tuple[float, np.ndarray]:
        """(intensity, unit direction towards the light) at ``step``."""
        p = self.sample_params(step)
        return p["intensity"], p["direction"]
