"""Config of the OpenVLA-style policy (Kim et al. 2024) on the shared token trunk.

Registered with lerobot as ``robustvla_openvla`` (lerobot has no OpenVLA policy). The recipe:
each action dim's 1st-99th percentiles map to [-1, 1] (the gripper is left as it is), 256
uniform bins per dim over [-1, 1], one token per dim (7 per step), cross-entropy on the action
tokens only, greedy decoding of one action per query (no chunking), the prompt "What action
should the robot take to {instruction}?".

Example:
    >>> cfg = make_openvla_config("tiny")
    >>> cfg.type, cfg.chunk_size, cfg.n_action_steps, cfg.n_bins, cfg.vocab_size
    ('robustvla_openvla', 1, 1, 256, 257)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig, CosineDecayWithWarmupSchedulerConfig
from lerobot.utils.constants import ACTION

from robustvla.policies.autoregressive import TOKEN_SIZES, get_token_size
from robustvla.policies.pi0.configuration import libero_policy_features

OPENVLA_SIZES = TOKEN_SIZES
OPENVLA_PROMPT = "What action should the robot take to {instruction}?"  # OpenVLA's prompt (prismatic's "In: ... Out:" framing dropped: no LM text here)


@PreTrainedConfig.register_subclass("robustvla_openvla")
@dataclass
class RobustOpenVLAConfig(PreTrainedConfig):
    size: str = "small"  # robustvla.policies.pi0.sizes (tiny, small): the trunk's widths and prefix paths
    n_bins: int = 256  # uniform bins per action dim over [-1, 1] (OpenVLA, sec. 3.2)
    gripper_index: int | None = 6  # left unnormalised (OpenVLA normalises all dims but the gripper)
    prompt_template: str = OPENVLA_PROMPT
    use_state: bool = True  # the same trunk as pi0 and pi0-FAST (OpenVLA itself reads no proprioception)
    chunk_size: int = 1  # one action per query, no chunking
    n_action_steps: int = 1
    max_state_dim: int = 8
    max_action_dim: int = 7
    image_resolution: tuple[int, int] = (64, 64)
    dtype: str = "float32"
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.MEAN_STD, "ACTION": NormalizationMode.QUANTILES}
    )
    # optimiser and schedule: lerobot pi0's (the trainer sets them from its arguments)
    optimizer_lr: float = 2.5e-5
    optimizer_betas: tuple[float, float] = (0.9, 0.95)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 0.01
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int = 1_000
    scheduler_decay_steps: int = 30_000
    scheduler_decay_lr: float = 2.5e-6

    def __post_init__(self):
        super().__post_init__()
        get_token_size(self.size, OPENVLA_SIZES)  # raises ValueError naming the valid sizes
        if self.chunk_size != 1 or self.n_action_steps != 1:
            raise ValueError(f"the OpenVLA-style policy predicts one action per query: chunk_size and n_action_steps must be 1, got {self.chunk_size}, {self.n_action_steps}")
        if self.n_bins < 2:
            raise ValueError(f"n_bins must be at least 2, got {self.n_bins}")
        self.prompt_template.format(instruction="")  # a template without {instruction} fails here

    @property
    def size_spec(self):
        return get_token_size(self.size, OPENVLA_SIZES)

    @property
    def bos_id(self) -> int:
        return self.n_bins

    @property
    def vocab_size(self) -> int:
        """The token table: one id per bin, then BOS."""
        return self.n_bins + 1

    def validate_features(self) -> None:
        if ACTION not in self.output_features:
            raise ValueError("the OpenVLA-style policy needs an 'action' output feature")
        if not self.image_features:
            raise ValueError("the OpenVLA-style policy needs at least one camera")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, betas=self.optimizer_betas, eps=self.optimizer_eps, weight_decay=self.optimizer_weight_decay, grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(peak_lr=self.optimizer_lr, decay_lr=self.scheduler_decay_lr, num_warmup_steps=self.scheduler_warmup_steps, num_decay_steps=self.scheduler_decay_steps)

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list:
        return [0]

    @property
    def reward_delta_indices(self) -> None:
        return None


def make_openvla_config(size: str = "small", input_features: dict | None = None, output_features: dict | None = None, **overrides) -> RobustOpenVLAConfig:
    """A ``RobustOpenVLAConfig`` at ``size``, LIBERO features unless given; ``overrides``: any field."""
    spec = get_token_size(size, OPENVLA_SIZES)
    fields = dict(size=size, image_resolution=(spec.image_resolution, spec.image_resolution), max_state_dim=spec.max_state_dim, max_action_dim=spec.max_action_dim, device="cpu")
    fields.update(overrides)
    if input_features is None or output_features is None:
        ins, outs = libero_policy_features(fields["image_resolution"][0])
        input_features = ins if input_features is None else input_features
        output_features = outs if output_features is None else output_features
    return RobustOpenVLAConfig(input_features=dict(input_features), output_features=dict(output_features), **fields)
