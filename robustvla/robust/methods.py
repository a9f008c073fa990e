"""Training methods by name: ``method.objective(policy, batch, noise, time) -> dict of losses``.

``loss`` in the returned dict is what the optimiser minimises; every other entry is a component
logged by name (``train/<name>``). ``baseline`` is the plain flow-matching loss; the robust
objectives of a later issue register here too and build on
:func:`robustvla.robust.flow_matching.per_sample_flow_matching_loss` (the prefix it takes can be
computed once with ``policy.encode_prefix(batch)`` and reused across suffix passes).

Example:
    >>> sorted(METHODS)
    ['baseline', 'dr', 'no_in', 'no_out', 'no_ucb', 'robustvla']
    >>> get_method("robust")
    Traceback (most recent call last):
    ...
    ValueError: unknown training method 'robust'; valid methods: baseline, dr, no_in, no_out, no_ucb, robustvla

The robust methods (paper section 4 and Table 1's ablations) are in
:mod:`robustvla.robust.robust_methods`; their keyword arguments (``lambda_in``, ``lambda_out``,
``eps_out``, ``steps_out``, ...) default to the paper's values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from torch import Tensor

from robustvla.robust.flow_matching import per_sample_flow_matching_loss


class Method(Protocol):
    name: str

    def objective(self, policy, batch: dict, noise: Tensor, time: Tensor) -> dict[str, Tensor]: ...


METHODS: dict[str, type] = {}


def register_method(name: str):
    def deco(cls):
        cls.name = name
        METHODS[name] = cls
        return cls

    return deco


@register_method("baseline")
@dataclass
class Baseline:
    """Plain flow matching (lerobot's pi0 loss, masked to real action dims and non-padded steps)."""

    def objective(self, policy, batch: dict, noise: Tensor, time: Tensor) -> dict[str, Tensor]:
        fm = per_sample_flow_matching_loss(policy, batch, noise, time).mean()
        return {"loss": fm, "flow_matching": fm}


# ---- RobustVLA and its ablations (paper Table 1); see robustvla.robust.robust_methods
from robustvla.robust.robust_methods import DomainRandomisation, RobustObjective  # noqa: E402


@register_method("robustvla")
@dataclass
class RobustVLA(RobustObjective):
    """clean + lambda_out * out (action PGD) + lambda_in * in (UCB arm + pixel PGD)."""


@register_method("no_in")
@dataclass
class NoIn(RobustObjective):
    """clean + lambda_out * out."""

    use_in: bool = False


@register_method("no_out")
@dataclass
class NoOut(RobustObjective):
    """clean + lambda_in * in (UCB arms)."""

    use_out: bool = False


@register_method("no_ucb")
@dataclass
class NoUCB(RobustObjective):
    """clean + out + in with uniformly random arms."""

    arm_selection: str = "uniform"


@register_method("dr")
@dataclass
class DR(DomainRandomisation):
    """the clean loss on a uniformly random input perturbation each step (no PGD)."""


def get_method(name: str, **kwargs) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown training method {name!r}; valid methods: {', '.join(sorted(METHODS))}")
    return METHODS[name](**kwargs)
