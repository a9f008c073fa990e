"""Config of pi0-FAST at a size: lerobot's ``PI0FastConfig`` plus ``size`` and the FAST settings.

Registered with lerobot as ``robustvla_pi0_fast``. At ``full`` the model is lerobot's own
``PI0FastPytorch`` (PaliGemma 2B, 257,152-id vocabulary, hub tokenizers); at ``tiny``/``small``
it is the shared token trunk (:mod:`robustvla.policies.autoregressive`) with a table of the FAST
ids plus BOS, EOS and PAD.

Example:
    >>> cfg = make_pi0_fast_config("tiny", chunk_size=10, n_action_steps=5)
    >>> cfg.type, cfg.size, cfg.fast_vocab_size, cfg.vocab_size, cfg.normalization_mapping["ACTION"].value
    ('robustvla_pi0_fast', 'tiny', 1024, 1027, 'QUANTILES')
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.policies.pi0_fast.configuration_pi0_fast import PI0FastConfig

from robustvla.policies.autoregressive import get_token_size
from robustvla.policies.pi0.configuration import libero_policy_features

PI0_FAST_SIZES = ("tiny", "small", "full")


@PreTrainedConfig.register_subclass("robustvla_pi0_fast")
@dataclass
class RobustPI0FastConfig(PI0FastConfig):
    # Size (robustvla.policies.pi0.sizes): tiny/small use the CPU trunk, "full" is lerobot's PI0FastPytorch.
    size: str = "small"
    # FAST tokenizer (Pertsch et al. 2025, sec. 4): DCT coefficients scaled by fast_scale and rounded,
    # then BPE with fast_vocab_size ids, fitted on the training demos' normalised action chunks.
    fast_scale: float = 10.0
    fast_vocab_size: int = 1024
    # The state as one prefix token (lerobot writes it as discretised text; the MiniLM path cannot).
    use_state: bool = True

    def __post_init__(self):
        super().__post_init__()
        get_token_size(self.size, PI0_FAST_SIZES)  # raises ValueError naming the valid sizes

    @property
    def size_spec(self):
        return get_token_size(self.size, PI0_FAST_SIZES)

    @property
    def bos_id(self) -> int:
        return self.fast_vocab_size

    @property
    def eos_id(self) -> int:
        return self.fast_vocab_size + 1

    @property
    def pad_id(self) -> int:
        return self.fast_vocab_size + 2

    @property
    def vocab_size(self) -> int:
        """The token table: the FAST ids, then BOS, EOS, PAD."""
        return self.fast_vocab_size + 3


def make_pi0_fast_config(size: str = "small", input_features: dict | None = None, output_features: dict | None = None, **overrides) -> RobustPI0FastConfig:
    """A ``RobustPI0FastConfig`` at ``size`` with LIBERO features unless given. Actions are
    normalised by their 1st-99th percentiles to [-1, 1] (QUANTILES, the FAST paper's setting);
    greedy decoding (temperature 0). ``overrides``: any field."""
    spec = get_token_size(size, PI0_FAST_SIZES)
    fields = dict(size=size, image_resolution=(spec.image_resolution, spec.image_resolution), max_state_dim=spec.max_state_dim,
                  max_action_dim=spec.max_action_dim, device="cpu", temperature=0.0,
                  normalization_mapping={"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.MEAN_STD, "ACTION": NormalizationMode.QUANTILES})
    fields.update(overrides)
    if input_features is None or output_features is None:
        ins, outs = libero_policy_features(fields["image_resolution"][0])
        input_features = ins if input_features is None else input_features
        output_features = outs if output_features is None else output_features
    return RobustPI0FastConfig(input_features=dict(input_features), output_features=dict(output_features), **fields)
