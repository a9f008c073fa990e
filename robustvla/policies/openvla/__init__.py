"""The OpenVLA-style policy (Kim et al. 2024's binning recipe) on the shared token trunk:
config / modeling / processor."""

from robustvla.policies.openvla.configuration import OPENVLA_PROMPT, OPENVLA_SIZES, RobustOpenVLAConfig, make_openvla_config
from robustvla.policies.openvla.modeling import BIN_SHIFTS, RobustOpenVLAPolicy
from robustvla.policies.openvla.processor import ActionBins, MiniLMPromptEmbeddingStep, gripper_unnormalised_stats, make_openvla_pre_post_processors

__all__ = [
    "BIN_SHIFTS",
    "OPENVLA_PROMPT",
    "OPENVLA_SIZES",
    "ActionBins",
    "MiniLMPromptEmbeddingStep",
    "RobustOpenVLAConfig",
    "RobustOpenVLAPolicy",
    "gripper_unnormalised_stats",
    "make_openvla_config",
    "make_openvla_pre_post_processors",
]
