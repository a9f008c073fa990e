"""Training: methods by name (the baseline, RobustVLA and its ablations) and the trainer.

pi0's flow-matching loss itself lives with the policy (:mod:`robustvla.policies.pi0.flow_matching`).
"""

from robustvla.robust.methods import METHODS, get_method, register_method
from robustvla.robust.trainer import NonFiniteLossError, TrainArgs, TrainResult, TrainState, train

__all__ = [
    "METHODS",
    "NonFiniteLossError",
    "TrainArgs",
    "TrainResult",
    "TrainState",
    "get_method",
    "register_method",
    "train",
]
