"""pi0 (lerobot's PI0) at any size: config / modeling / processor, and the size registry."""

from robustvla.policies.pi0.configuration import OBS_LANGUAGE_EMBEDDING, RobustPI0Config, make_pi0_config
from robustvla.policies.pi0.modeling import SHARED_MODULES, PrefixCache, RobustPI0Policy, RobustPI0Pytorch
from robustvla.policies.pi0.processor import MiniLMTaskEmbeddingStep, load_pre_post_processors, make_pi0_pre_post_processors
from robustvla.policies.pi0.sizes import SIZES, PI0Size, get_size

__all__ = [
    "OBS_LANGUAGE_EMBEDDING",
    "SHARED_MODULES",
    "SIZES",
    "MiniLMTaskEmbeddingStep",
    "PI0Size",
    "PrefixCache",
    "RobustPI0Config",
    "RobustPI0Policy",
    "RobustPI0Pytorch",
    "get_size",
    "load_pre_post_processors",
    "make_pi0_config",
    "make_pi0_pre_post_processors",
]
