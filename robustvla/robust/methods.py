"""Training methods by name: ``method.objective(policy, batch, noise, time) -> dict of losses``.

``loss`` in the returned dict is what the optimiser minimises; every other entry is a component
logged by name (``train/<name>``). ``baseline`` is the plain flow-matching loss (pi0's own, from
:mod:`robustvla.policies.pi0.flow_matching`).

Optional hooks the trainer calls when a method has them: ``params()`` (hyperparameters, part of
the run's identity), ``reseed(seed)`` (every step, from the checkpointed noise generator),
``state_dict()``/``load_state_dict()`` (checkpointed with the model), ``set_action_units(per_raw)``
(the dataset's normalised units per raw action unit) and ``arm_gaps(...)`` (per-arm loss gaps,
logged every ``TrainArgs.arm_gap_every`` steps).

Example:
    >>> {'baseline', 'dr', 'no_in', 'no_out', 'no_ucb', 'robustvla'} <= set(METHODS)  # the paper's (tests may register more)
    True
    >>> get_method("robust")
    Traceback (most recent call last):
    ...
    ValueError: unknown training method 'robust'; valid methods: baseline, dr, no_in, no_out, no_ucb, robustvla

The robust methods (paper section 4 and Table 1's ablations) are in
:mod:`robustvla.robust.robust_methods`; their keyword arguments (``lambda_in``, ``lambda_out``,
``eps_out``, ``action_eps_space``, ``ucb_window_over``, ...) default to the paper's values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from torch import Tensor

from robustvla.policies.autoregressive import is_token_policy
from robustvla.policies.pi0.flow_matching import per_sample_flow_matching_loss
from robustvla.robust.robust_methods import DomainRandomisation, RobustObjective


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
    """Plain flow matching (lerobot's pi0 loss, masked to real action dims and non-padded steps);
    the token heads' own cross-entropy for the autoregressive policies."""

    def objective(self, policy, batch: dict, noise: Tensor, time: Tensor) -> dict[str, Tensor]:
        if is_token_policy(policy):  # pi0-FAST, OpenVLA-style: their cross-entropy on action tokens
            ce = policy.token_loss(batch)
            return {"loss": ce, "cross_entropy": ce}
        fm = per_sample_flow_matching_loss(policy, batch, noise, time).mean()
        return {"loss": fm, "flow_matching": fm}


# ---- RobustVLA and its ablations (paper Table 1); see robustvla.robust.robust_methods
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
