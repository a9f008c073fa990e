"""Policies: pi0 at any size (``robustvla.policies.pi0``), the autoregressive pi0-FAST
(``robustvla.policies.pi0_fast``) and OpenVLA-style (``robustvla.policies.openvla``) heads on the
same trunk, and loading a trained one for evaluation.

``make_policy(size, policy, **config)`` builds an untrained one; ``load_policy(checkpoint_or_run_id)``
returns a trained one wrapped for :func:`robustvla.eval.rollout` (``reset`` / ``select_chunk``).
"""

from __future__ import annotations

from robustvla.policies.loading import PolicyRunner, actions_per_query, decodes_tokens, load_policy, policy_version, resolve_checkpoint
from robustvla.policies.pi0 import (
    SIZES,
    PrefixCache,
    RobustPI0Config,
    RobustPI0Policy,
    get_size,
    make_pi0_config,
    make_pi0_pre_post_processors,
)

from robustvla.policies.openvla import RobustOpenVLAPolicy, make_openvla_config
from robustvla.policies.pi0_fast import RobustPI0FastPolicy, make_pi0_fast_config

POLICIES = ("pi0", "pi0_fast", "openvla")


def make_policy(size: str = "small", policy: str = "pi0", **config):
    """An untrained policy at ``size`` (``config``: any field of that policy's config; a pi0-FAST
    policy gets its FAST tokenizer from the demos, see ``robustvla.robust.trainer.build_policy``)."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; valid policies: {', '.join(POLICIES)}")
    if policy == "pi0_fast":
        return RobustPI0FastPolicy(make_pi0_fast_config(size, **config))
    if policy == "openvla":
        return RobustOpenVLAPolicy(make_openvla_config(size, **config))
    return RobustPI0Policy(make_pi0_config(size, **config))


__all__ = [
    "POLICIES",
    "SIZES",
    "PolicyRunner",
    "PrefixCache",
    "RobustOpenVLAPolicy",
    "RobustPI0Config",
    "RobustPI0FastPolicy",
    "RobustPI0Policy",
    "get_size",
    "load_policy",
    "make_pi0_config",
    "make_pi0_pre_post_processors",
    "make_policy",
    "policy_version",
    "actions_per_query",
    "decodes_tokens",
    "resolve_checkpoint",
]
