"""Rollouts of policies in the envs (later: sweeps, paired seeds, confidence intervals)."""

from robustvla.eval.rollout import ChunkPolicy, EpisodeResult, RandomPolicy, rollout

__all__ = ["ChunkPolicy", "EpisodeResult", "RandomPolicy", "rollout"]
