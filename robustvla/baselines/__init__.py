"""Baselines the paper compares against that are not trained models: BYOVLA, a run-time
intervention around any policy (:mod:`robustvla.baselines.byovla`)."""

from robustvla.baselines.byovla import BYOVLA, BYOVLAConfig, Intervention, RegionProbe, action_delta, noise_floor

__all__ = ["BYOVLA", "BYOVLAConfig", "Intervention", "RegionProbe", "action_delta", "noise_floor"]
