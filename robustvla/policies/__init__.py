"""Policies: pi0 at any size (``robustvla.policies.pi0``) and loading a trained one for evaluation.

``make_policy(size, **config)`` builds an untrained pi0; ``load_policy(checkpoint_or_run_id)``
returns a trained one wrapped for :func:`robustvla.eval.rollout` (``reset`` / ``select_chunk``).
"""

from __future__ import annotations

from robustvla.policies.loading import PolicyRunner, load_policy, policy_version, resolve_checkpoint
from robustvla.policies.pi0 import (
    SIZES,
    PrefixCache,
    RobustPI0Config,
    RobustPI0Policy,
    get_size,
    make_pi0_config,
    make_pi0_pre_post_processors,
)

POLICIES = ("pi0",)


def make_policy(size: str = "small", policy: str = "pi0", **config):
    """An untrained policy at ``size`` (``config``: any ``PI0Config`` field)."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; valid policies: {', '.join(POLICIES)}")
    return RobustPI0Policy(make_pi0_config(size, **config))


__all__ = [
    "POLICIES",
    "SIZES",
    "PolicyRunner",
    "PrefixCache",
    "RobustPI0Config",
    "RobustPI0Policy",
    "get_size",
    "load_policy",
    "make_pi0_config",
    "make_pi0_pre_post_processors",
    "make_policy",
    "policy_version",
    "resolve_checkpoint",
]
