"""Action uncertainties (paper appendix A.1, Table "Summarization of action uncertainties").

They act on the executed action ``A_t`` (LIBERO: the 7-d OSC delta with the gripper last,
range [-1, 1]) on every dimension, gripper included, and do not clip: the environment
clips. Call ``p(action, step=t)`` with an array of shape (d,), or a chunk (k, d) whose row
i is the action of step t + i (each row gets that step's draw, so a chunk equals the
same actions sent one by one).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .base import Perturbation, _require, register

#: width of LIBERO's action range [-1, 1]: the unified level is a share of it
ACTION_RANGE = 2.0


class ActionPerturbation(Perturbation):
    """Base of the action perturbations: ``p(action, step=t) -> new array``."""

    per: ClassVar[str] = "step"

    def sample_params(self, step: int, dim: int = 7) -> dict[str, np.ndarray]:
        """The draws for one step's action of ``dim`` components."""
        raise NotImplementedError

    def apply(self, action: np.ndarray, params: dict[str, np.ndarray]) -> np.ndarray:
        """Apply drawn ``params`` to one action of shape (d,) (returns a new array)."""
        raise NotImplementedError

    def __call__(self, action: Any, step: int = 0) -> np.ndarray:
        a = np.asarray(action)
        if not np.issubdtype(a.dtype, np.floating):
            a = a.astype(np.float64)
        if a.ndim == 1:
            return self.apply(a.copy(), self.sample_params(step, a.shape[0]))
        if a.ndim == 2:
            return np.stack([self.apply(row.copy(), self.sample_params(step + i, a.shape[1]))
                             for i, row in enumerate(a)])
        raise ValueError(f"{self.name}: action must have shape (d,) or (k, d), got {a.shape}")


class _SigmaScaled(ActionPerturbation):
    """Shared by the perturbations whose main parameter is a magnitude ``sigma >= 0`` on
    the action scale (the unified level sets it as a share of the action range)."""

    level_param: ClassVar[str] = "sigma"
    level_scale: ClassVar[float] = ACTION_RANGE

    def _check(self):
        _require(self.sigma >= 0, f"{self.name}: sigma must be >= 0, got {self.sigma}")


class _AdditiveNoise(_SigmaScaled):
    """``A_t + eps`` with ``eps`` drawn afresh every step (``sample_params`` gives it)."""

    def apply(self, action, params):
        return action + params["eps"].astype(action.dtype)


@register("action/uniform")
class UniformActionNoise(_AdditiveNoise):
    r"""Uniform noise: ``\hat A_t = A_t + eps,  eps ~ U(-sigma, sigma)^d``, sigma = 0.04.

    Drawn afresh every step, independently per component.

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("action/uniform").reset(seed=0)
        >>> out = p([0.0] * 7, step=3)
        >>> bool((abs(out) <= 0.04).all()), out.shape
        (True, (7,))
    """

    sigma: float = 0.04  # appendix A.1: "the value of sigma was set to 0.04"

    def sample_params(self, step, dim=7):
        return {"eps": self.rng("step", step).uniform(-self.sigma, self.sigma, size=dim)}


@register("action/gaussian")
class GaussianActionNoise(_AdditiveNoise):
    r"""Gaussian noise: ``\hat A_t = A_t + eps,  eps ~ N(0, sigma^2 I)``, sigma = 0.3.

    Drawn afresh every step, independently per component.
    """

    sigma: float = 0.3  # appendix A.1: "the value of sigma was set to 0.3"

    def sample_params(self, step, dim=7):
        return {"eps": self.rng("step", step).normal(0.0, self.sigma, size=dim)}


@register("action/bias")
class ActionBias(_SigmaScaled):
    r"""Action bias: ``\hat A_t = A_t + sigma * 1``, sigma = 0.03.

    A fixed offset on every dimension. As the paper writes it, the offset is +sigma on
    all components and nothing is drawn (``random_sign=False``, the default). With
    ``random_sign=True`` each component's sign is drawn once per episode (+/- with equal
    chance) and kept for every step: an option, not the paper's setting.
    """

    sigma: float = 0.03  # appendix A.1: "the value of sigma was set to 0.03"
    random_sign: bool = False  # the paper: the same +sigma on every dimension
    per: ClassVar[str] = "episode"

    def sample_params(self, step, dim=7):
        if not self.random_sign:
            return {"offset": np.full(dim, self.sigma)}
        signs = np.where(self.rng("episode").random(dim) < 0.5, 1.0, -1.0)
        return {"offset": self.sigma * signs}

    def apply(self, action, params):
        return action + params["offset"].astype(action.dtype)


@register("action/flip")
class RandomFlips(ActionPerturbation):
    r"""Random flips: component i becomes +1 if ``xi_i < p and zeta_i < 0.5``, -1 if
    ``xi_i < p and zeta_i >= 0.5``, else stays; ``xi_i, zeta_i ~ U(0, 1)``, p = 0.05.

    Drawn afresh every step, independently per component.
    """

    p: float = 0.05  # appendix A.1: "the probability p was set to 0.05"
    level_param: ClassVar[str] = "p"

    def _check(self):
        _require(0 <= self.p <= 1, f"{self.name}: p must be in [0, 1], got {self.p}")

    def sample_params(self, step, dim=7):
        rng = self.rng("step", step)
        xi, zeta = rng.random(dim), rng.random(dim)
        return {"mask": xi < self.p, "value": np.where(zeta < 0.5, 1.0, -1.0)}

    def apply(self, action, params):
        return np.where(params["mask"], params["value"], action).astype(action.dtype)


@register("action/spike")
class SuddenSpikes(ActionPerturbation):
    r"""Sudden spikes: ``\hat A_{t,i} = A_{t,i} + sigma * sign(xi_i)`` if ``|xi_i| < p``,
    else unchanged; p = 0.05, sigma = 1.

    The paper writes ``xi_i ~ U(0, 1)``, under which sign(xi) is always +1; we draw
    ``xi_i ~ U(-1, 1)``, which keeps P(|xi| < p) = p and makes a spike's sign +/- with
    equal chance. Drawn afresh every step, independently per component.
    """

    p: float = 0.05  # appendix A.1: "the probability p was set to 0.05"
    sigma: float = 1.0  # appendix A.1: "the spike magnitude sigma was set to 1"
    level_param: ClassVar[str] = "p"

    def _check(self):
        _require(0 <= self.p <= 1, f"{self.name}: p must be in [0, 1], got {self.p}")
        _require(self.sigma >= 0, f"{self.name}: sigma must be >= 0, got {self.sigma}")

    def sample_params(self, step, dim=7):
        xi = self.rng("step", step).uniform(-1.0, 1.0, size=dim)
        return {"mask": np.abs(xi) < self.p, "sign": np.where(xi < 0, -1.0, 1.0)}

    def apply(self, action, params):
        return (action + np.where(params["mask"], self.sigma * params["sign"], 0.0)
                ).astype(action.dtype)
