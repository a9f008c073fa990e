"""Config of the sized pi0 policy: lerobot's ``PI0Config`` plus a ``size`` name.

Registered with lerobot as ``robustvla_pi0`` so that ``PreTrainedConfig.from_pretrained`` reads
our checkpoints' ``config.json``. Every field of lerobot's ``PI0Config`` keeps its meaning; the
size (``robustvla.policies.pi0.sizes``) sets the widths and depths lerobot fixes by variant name.

Example:
    >>> cfg = make_pi0_config("tiny", chunk_size=10, n_action_steps=5)
    >>> cfg.type, cfg.size, cfg.image_resolution, cfg.max_action_dim
    ('robustvla_pi0', 'tiny', (32, 32), 7)
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.policies.pi0.configuration_pi0 import PI0Config

from robustvla.policies.pi0.sizes import MINILM_DIM, get_size

OBS_LANGUAGE_EMBEDDING = "observation.language.embedding"  # (B, 384) frozen MiniLM sentence embedding


@PreTrainedConfig.register_subclass("robustvla_pi0")
@dataclass
class RobustPI0Config(PI0Config):
    # Size of the architecture (robustvla.policies.pi0.sizes.SIZES); "full" is lerobot's pi0 as released.
    size: str = "small"

    def __post_init__(self):
        super().__post_init__()
        self.size_spec.check()  # raises ValueError naming the valid sizes

    @property
    def size_spec(self):
        return get_size(self.size)

    @property
    def language_feature(self) -> PolicyFeature | None:
        """The language input the model reads besides images and state (None: token ids)."""
        if self.size_spec.language == "minilm":
            return PolicyFeature(type=FeatureType.LANGUAGE, shape=(MINILM_DIM,))
        return None


def libero_policy_features(resolution: int, image_keys=("observation.images.image", "observation.images.image2")) -> tuple[dict, dict]:
    """(input_features, output_features) of a LIBERO policy: cameras (3,H,W), 8-d state, 7-d action."""
    inputs = {k: PolicyFeature(type=FeatureType.VISUAL, shape=(3, resolution, resolution)) for k in image_keys}
    inputs["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(8,))
    return inputs, {"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))}


def make_pi0_config(size: str = "small", input_features: dict | None = None, output_features: dict | None = None, **overrides) -> RobustPI0Config:
    """A ``RobustPI0Config`` with the size's defaults (image resolution, state/action padding),
    LIBERO features unless given, and ``overrides`` (any ``PI0Config`` field) applied last."""
    spec = get_size(size)  # fails first, with the list of sizes
    fields = dict(
        size=size,
        image_resolution=(spec.image_resolution, spec.image_resolution),
        max_state_dim=spec.max_state_dim,
        max_action_dim=spec.max_action_dim,
        device="cpu",
    )
    fields.update(overrides)
    if input_features is None or output_features is None:
        ins, outs = libero_policy_features(fields["image_resolution"][0])
        input_features = ins if input_features is None else input_features
        output_features = outs if output_features is None else output_features
    return RobustPI0Config(input_features=dict(input_features), output_features=dict(output_features), **fields)
