"""Training: the flow-matching loss (per sample, prefix reusable), methods by name, the trainer."""

from robustvla.robust.flow_matching import interpolate, masked_flow_error, per_sample_flow_matching_loss, sample_flow_noise_time, sample_time
from robustvla.robust.methods import METHODS, get_method, register_method
from robustvla.robust.trainer import NonFiniteLossError, TrainArgs, TrainResult, train

__all__ = [
    "METHODS",
    "NonFiniteLossError",
    "TrainArgs",
    "TrainResult",
    "get_method",
    "interpolate",
    "masked_flow_error",
    "per_sample_flow_matching_loss",
    "register_method",
    "sample_flow_noise_time",
    "sample_time",
    "train",
]
