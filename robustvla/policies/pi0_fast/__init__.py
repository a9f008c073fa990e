"""pi0-FAST (lerobot's ``pi0_fast``) at sizes tiny/small on the shared token trunk, and ``full``
as lerobot's own model: config / modeling / processor."""

from robustvla.policies.pi0_fast.configuration import PI0_FAST_SIZES, RobustPI0FastConfig, make_pi0_fast_config
from robustvla.policies.pi0_fast.modeling import RobustPI0FastPolicy
from robustvla.policies.pi0_fast.processor import TOKENIZER_DIR, FastActionTokenizer, make_pi0_fast_pre_post_processors, quantile_normalize

__all__ = [
    "PI0_FAST_SIZES",
    "TOKENIZER_DIR",
    "FastActionTokenizer",
    "RobustPI0FastConfig",
    "RobustPI0FastPolicy",
    "make_pi0_fast_config",
    "make_pi0_fast_pre_post_processors",
    "quantile_normalize",
]
