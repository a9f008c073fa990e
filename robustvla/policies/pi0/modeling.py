"""pi0 at any size, on lerobot's own modules: ``RobustPI0Policy`` (a lerobot ``PI0Policy``).

What is lerobot's, unchanged: the action expert (``PiGemmaForCausalLM``), the VLM transformer
(``PaliGemmaForConditionalGenerationWithPiGemma``'s language model), the joint-attention layer
(``compute_layer_complete``), the suffix embedding (``embed_suffix``: state token, action-time
MLP), the denoising step (``denoise_step``: suffix attends to the prefix's KV cache), Euler
integration, image preprocessing and the state-dict names of all of these. At ``size="full"``
the whole ``PaliGemmaWithExpertModel`` is built by lerobot's own constructor, so a lerobot pi0
checkpoint loads with ``strict=True`` (:meth:`RobustPI0Policy.from_lerobot_pi0`).

What a size changes: widths/depths (lerobot fixes them by variant name), and on the CPU two
prefix paths lerobot's checkpoints do not have: a spatial-softmax CNN per camera
(``paligemma_with_expert.cnn_towers``) instead of SigLIP, and a frozen MiniLM sentence embedding
projected by ``model.language_proj`` instead of PaliGemma token embeddings.

Prefix and suffix are separable: :meth:`RobustPI0Pytorch.encode_prefix` runs the VLM once and
returns a :class:`PrefixCache` (its KV cache, differentiable in training); any number of
:meth:`RobustPI0Pytorch.velocity` calls then run only the action expert against it (the robust
objective's PGD steps on the action noise reuse one prefix).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from huggingface_hub import hf_hub_download
from safetensors.torch import load_file
from torch import Tensor, nn
from transformers import DynamicCache

from lerobot.configs import PreTrainedConfig
from lerobot.policies.common.flow_matching import euler_integrate
from lerobot.policies.common.vla_utils import make_att_2d_masks, prepare_attention_masks_4d
from lerobot.policies.pi0 import modeling_pi0
from lerobot.policies.pi0.modeling_pi0 import PaliGemmaWithExpertModel, PI0Policy, PI0Pytorch, get_gemma_config
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from robustvla.policies.pi0.configuration import OBS_LANGUAGE_EMBEDDING, RobustPI0Config
from robustvla.policies.pi0.flow_matching import per_sample_flow_matching_loss, sample_flow_noise_time
from robustvla.policies.pi0.sizes import MINILM_DIM, CNNSpec, PI0Size, SiglipSpec

log = logging.getLogger(__name__)

# Prefixes (in RobustPI0Policy.state_dict()) of the modules shared with lerobot's PI0Policy at every size.
SHARED_MODULES = (
    "model.paligemma_with_expert.gemma_expert.model.",
    "model.paligemma_with_expert.paligemma.model.language_model.layers.",
    "model.paligemma_with_expert.paligemma.model.language_model.norm.",
    "model.action_in_proj.",
    "model.action_out_proj.",
    "model.state_proj.",
    "model.action_time_mlp_in.",
    "model.action_time_mlp_out.",
)
# lerobot's vision and language paths (present when the size uses SigLIP / PaliGemma tokens).
LEROBOT_VISION_MODULES = ("model.paligemma_with_expert.paligemma.model.vision_tower.", "model.paligemma_with_expert.paligemma.model.multi_modal_projector.")
# (the LM heads are vocabulary-sized and unused by pi0's flow matching; the MiniLM path drops them)
LEROBOT_LANGUAGE_MODULES = (
    "model.paligemma_with_expert.paligemma.model.language_model.embed_tokens.",
    "model.paligemma_with_expert.paligemma.lm_head.",
    "model.paligemma_with_expert.gemma_expert.lm_head.",
)


# ----------------------------------------------------------------------------- vision: CNN tower
class SpatialSoftmax(nn.Module):
    """Expected (x, y) in [-1, 1] of each channel's softmax over the feature map (Levine et al. 2016)."""

    def __init__(self):
        super().__init__()
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, feat: Tensor) -> Tensor:  # (B, K, h, w) -> (B, K, 2)
        b, k, h, w = feat.shape
        attn = torch.softmax(feat.flatten(2) / self.log_temperature.exp(), dim=-1)  # (B, K, h*w)
        ys = torch.linspace(-1, 1, h, device=feat.device, dtype=feat.dtype)
        xs = torch.linspace(-1, 1, w, device=feat.device, dtype=feat.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        grid = torch.stack([grid_x.reshape(-1), grid_y.reshape(-1)], dim=-1)  # (h*w, 2)
        return attn @ grid


class CNNTower(nn.Module):
    """One camera's image in [-1, 1] -> ``tokens_per_camera`` prefix tokens of the VLM width."""

    def __init__(self, spec: CNNSpec, width: int):
        super().__init__()
        layers, c_in = [], 3
        for c_out, k, s in spec.convs:
            # no conv bias: GroupNorm removes it (its gradient is identically zero)
            layers += [nn.Conv2d(c_in, c_out, k, stride=s, padding=k // 2, bias=False), nn.GroupNorm(min(8, c_out), c_out), nn.GELU()]
            c_in = c_out
        self.convs = nn.Sequential(*layers)
        self.keypoint_logits = nn.Conv2d(c_in, spec.keypoints, 1, bias=False)  # a bias would not move a softmax
        self.spatial_softmax = SpatialSoftmax()
        self.to_tokens = nn.Linear(2 * spec.keypoints, spec.tokens_per_camera * width)
        self.n_tokens, self.width = spec.tokens_per_camera, width

    def forward(self, image: Tensor) -> Tensor:
        keypoints = self.spatial_softmax(self.keypoint_logits(self.convs(image)))  # (B, K, 2)
        return self.to_tokens(keypoints.flatten(1)).view(image.shape[0], self.n_tokens, self.width)


# ----------------------------------------------------------------------------- the VLM + expert
class SizedPaliGemmaWithExpertModel(PaliGemmaWithExpertModel):
    """lerobot's ``PaliGemmaWithExpertModel`` at any width/depth (same modules, same names).

    A faithful copy of lerobot's constructor with the numbers it hardcodes made parameters (vision
    config, vocabulary, projector width = VLM width); plus, for the CPU paths, the SigLIP tower
    replaced by ``cnn_towers`` and the token embedding / LM head dropped (MiniLM instead). Forward
    code is lerobot's (inherited)."""

    def __init__(self, vlm_config, action_expert_config, size: PI0Size, num_cameras: int, use_adarms=None, precision: str = "float32",
                 image_size: int = 224, freeze_vision_encoder: bool = False, train_expert_only: bool = False):
        if use_adarms is not None and any(use_adarms):
            raise ValueError("pi0 uses plain RMSNorm (use_adarms=[False, False]); adaRMS is pi05's")
        nn.Module.__init__(self)
        self.freeze_vision_encoder = freeze_vision_encoder
        self.train_expert_only = train_expert_only
        self.size_spec = size
        CONFIG_MAPPING = modeling_pi0.CONFIG_MAPPING  # noqa: N806
        vocab = size.vocab_size if size.language == "paligemma" else 8  # MiniLM path: the table is dropped below

        vlm_config_hf = CONFIG_MAPPING["paligemma"]()
        vlm_config_hf._vocab_size = vocab  # noqa: SLF001
        vlm_config_hf.image_token_index = vocab
        vlm_config_hf.text_config.hidden_size = vlm_config.width
        vlm_config_hf.text_config.intermediate_size = vlm_config.mlp_dim
        vlm_config_hf.text_config.num_attention_heads = vlm_config.num_heads
        vlm_config_hf.text_config.head_dim = vlm_config.head_dim
        vlm_config_hf.text_config.num_hidden_layers = vlm_config.depth
        vlm_config_hf.text_config.num_key_value_heads = vlm_config.num_kv_heads
        vlm_config_hf.text_config.hidden_activation = "gelu_pytorch_tanh"
        vlm_config_hf.text_config.dtype = "float32"
        vlm_config_hf.text_config.vocab_size = vocab
        vlm_config_hf.text_config.use_adarms = False
        vlm_config_hf.text_config.adarms_cond_dim = None
        vision = size.vision if isinstance(size.vision, SiglipSpec) else SiglipSpec(hidden_size=8, intermediate_size=8, num_layers=0, num_heads=1, patch_size=image_size)
        vlm_config_hf.vision_config.image_size = image_size
        vlm_config_hf.vision_config.hidden_size = vision.hidden_size
        vlm_config_hf.vision_config.intermediate_size = vision.intermediate_size
        vlm_config_hf.vision_config.num_hidden_layers = vision.num_layers
        vlm_config_hf.vision_config.num_attention_heads = vision.num_heads
        vlm_config_hf.vision_config.patch_size = vision.patch_size
        vlm_config_hf.vision_config.projection_dim = vlm_config.width  # lerobot: 2048 = gemma_2b width
        vlm_config_hf.vision_config.projector_hidden_act = "gelu_fast"
        vlm_config_hf.vision_config.dtype = "float32"

        action_expert_config_hf = CONFIG_MAPPING["gemma"](
            head_dim=action_expert_config.head_dim,
            hidden_size=action_expert_config.width,
            intermediate_size=action_expert_config.mlp_dim,
            num_attention_heads=action_expert_config.num_heads,
            num_hidden_layers=action_expert_config.depth,
            num_key_value_heads=action_expert_config.num_kv_heads,
            vocab_size=vocab,
            hidden_activation="gelu_pytorch_tanh",
            dtype="float32",
            use_adarms=False,
            adarms_cond_dim=None,
        )

        self.paligemma = modeling_pi0.PaliGemmaForConditionalGenerationWithPiGemma(config=vlm_config_hf)
        self.gemma_expert = modeling_pi0.PiGemmaForCausalLM(config=action_expert_config_hf)
        self.gemma_expert.model.embed_tokens = None

        if isinstance(size.vision, CNNSpec):  # CPU vision path: no SigLIP
            del self.paligemma.model.vision_tower, self.paligemma.model.multi_modal_projector
            n = num_cameras if size.vision.per_camera else 1
            self.cnn_towers = nn.ModuleList([CNNTower(size.vision, vlm_config.width) for _ in range(n)])
        if size.language == "minilm":  # CPU language path: no token embedding, no LM heads
            self.paligemma.model.language_model.embed_tokens = None
            self.paligemma.lm_head = None
            self.gemma_expert.lm_head = None

        self.to_bfloat16_for_selected_params(precision)
        self._set_requires_grad()

    @property
    def has_siglip(self) -> bool:
        return not hasattr(self, "cnn_towers")

    def _set_requires_grad(self):
        if self.freeze_vision_encoder:
            tower = self.paligemma.model.vision_tower if self.has_siglip else self.cnn_towers
            tower.eval()
            for param in tower.parameters():
                param.requires_grad = False
        if self.train_expert_only:
            self.paligemma.eval()
            for param in self.paligemma.parameters():
                param.requires_grad = False

    def train(self, mode: bool = True):
        nn.Module.train(self, mode)
        if self.freeze_vision_encoder:
            (self.paligemma.model.vision_tower if self.has_siglip else self.cnn_towers).eval()
        if self.train_expert_only:
            self.paligemma.eval()
        return self

    def embed_image(self, image: Tensor, camera_index: int = 0) -> Tensor:
        """(B, 3, H, W) in [-1, 1] -> (B, tokens, VLM width): lerobot's SigLIP path or the CNN tower."""
        if self.has_siglip:
            return super().embed_image(image)
        towers = self.cnn_towers
        return towers[camera_index if len(towers) > 1 else 0](image.to(torch.float32))


@dataclass
class PrefixCache:
    """The VLM's output for a prefix (images + language): per-layer keys/values and the pad mask."""

    past_key_values: object  # transformers DynamicCache, one (key, value) per layer
    pad_masks: Tensor  # (B, P) bool

    def expand(self, repeats: int) -> "PrefixCache":
        """The same prefix for ``repeats`` x the batch (e.g. several noise draws per sample)."""
        pkv = DynamicCache(tuple((k.repeat_interleave(repeats, 0), v.repeat_interleave(repeats, 0), sw) for k, v, sw in self.past_key_values))
        return PrefixCache(pkv, self.pad_masks.repeat_interleave(repeats, 0))

    def detach(self) -> "PrefixCache":
        """The same prefix cut from the graph (e.g. for attack steps whose gradient is wanted
        w.r.t. the action input only)."""
        pkv = DynamicCache(tuple((k.detach(), v.detach(), *rest) for k, v, *rest in self.past_key_values))
        return PrefixCache(pkv, self.pad_masks)


class RobustPI0Pytorch(PI0Pytorch):
    """lerobot's ``PI0Pytorch`` with the sizes, the CPU prefix paths and a separable prefix/suffix."""

    def __init__(self, config: RobustPI0Config, rtc_processor=None):
        nn.Module.__init__(self)
        self.config = config
        self.rtc_processor = rtc_processor
        size = config.size_spec
        if size.is_lerobot_full:
            paligemma_config = get_gemma_config(config.paligemma_variant)
            action_expert_config = get_gemma_config(config.action_expert_variant)
        else:
            paligemma_config, action_expert_config = size.vlm.to_lerobot(), size.expert.to_lerobot()
        if config.image_resolution[0] != config.image_resolution[1]:
            raise ValueError(f"PaliGemma expects square image resolution, invalid resolution: {config.image_resolution}")
        common = dict(precision=config.dtype, image_size=config.image_resolution[0], freeze_vision_encoder=config.freeze_vision_encoder, train_expert_only=config.train_expert_only)
        if size.is_lerobot_full:  # lerobot's own constructor: the released checkpoints' exact modules
            self.paligemma_with_expert = PaliGemmaWithExpertModel(paligemma_config, action_expert_config, use_adarms=[False, False], **common)
        else:
            self.paligemma_with_expert = SizedPaliGemmaWithExpertModel(paligemma_config, action_expert_config, size, num_cameras=max(1, len(config.image_features)), **common)

        # As in lerobot's PI0Pytorch (same names, same shapes).
        self.action_in_proj = nn.Linear(config.max_action_dim, action_expert_config.width)
        self.action_out_proj = nn.Linear(action_expert_config.width, config.max_action_dim)
        self.state_proj = nn.Linear(config.max_state_dim, action_expert_config.width)
        self.action_time_mlp_in = nn.Linear(2 * action_expert_config.width, action_expert_config.width)
        self.action_time_mlp_out = nn.Linear(action_expert_config.width, action_expert_config.width)
        if size.language == "minilm":
            self.language_proj = nn.Linear(MINILM_DIM, size.lang_tokens * paligemma_config.width)
        self.vlm_width = paligemma_config.width
        self.gradient_checkpointing_enabled = False
        if config.compile_model:
            self.sample_actions = torch.compile(self.sample_actions, mode=config.compile_mode)

    def gradient_checkpointing_enable(self):
        self.gradient_checkpointing_enabled = True
        self.paligemma_with_expert.paligemma.model.language_model.gradient_checkpointing = True
        self.paligemma_with_expert.gemma_expert.model.gradient_checkpointing = True

    # ------------------------------------------------------------------ prefix
    def embed_prefix(self, images, img_masks, lang_tokens, lang_masks):
        """Images then language, bidirectional (as lerobot). ``lang_tokens``: token ids (B, L) on
        the PaliGemma path, or MiniLM embeddings (B, 384) on the MiniLM path (``lang_masks`` None)."""
        if self.config.size_spec.is_lerobot_full or (self.paligemma_with_expert.has_siglip and self.config.size_spec.language == "paligemma"):
            return super().embed_prefix(images, img_masks, lang_tokens, lang_masks)
        embs, pad_masks = [], []
        for i, (img, img_mask) in enumerate(zip(images, img_masks, strict=True)):
            img_emb = self._apply_checkpoint(self.paligemma_with_expert.embed_image, img, i)
            embs.append(img_emb)
            pad_masks.append(img_mask[:, None].expand(*img_emb.shape[:2]))
        if self.config.size_spec.language == "minilm":
            bsize = lang_tokens.shape[0]
            lang_emb = self.language_proj(lang_tokens.to(self.language_proj.weight.dtype)).view(bsize, -1, self.vlm_width)
            lang_masks = torch.ones(lang_emb.shape[:2], dtype=torch.bool, device=lang_emb.device)
        else:
            lang_emb = self.paligemma_with_expert.embed_language_tokens(lang_tokens)
        embs.append(lang_emb)
        pad_masks.append(lang_masks)
        embs = torch.cat(embs, dim=1)
        pad_masks = torch.cat(pad_masks, dim=1)
        att_masks = torch.zeros(pad_masks.shape, dtype=torch.bool, device=pad_masks.device)
        return embs, pad_masks, att_masks

    def encode_prefix(self, images, img_masks, lang_tokens, lang_masks) -> PrefixCache:
        """Run the VLM over the prefix once; the KV cache every suffix pass attends to
        (lerobot's prefill in ``sample_actions``; differentiable when grad is enabled)."""
        prefix_embs, prefix_pad_masks, prefix_att_masks = self.embed_prefix(images, img_masks, lang_tokens, lang_masks)
        att_2d = prepare_attention_masks_4d(make_att_2d_masks(prefix_pad_masks, prefix_att_masks))
        position_ids = torch.cumsum(prefix_pad_masks, dim=1) - 1
        self.paligemma_with_expert.paligemma.model.language_model.config._attn_implementation = "eager"  # noqa: SLF001
        _, past_key_values = self.paligemma_with_expert.forward(
            attention_mask=att_2d, position_ids=position_ids, past_key_values=None, inputs_embeds=[prefix_embs, None], use_cache=True
        )
        return PrefixCache(past_key_values, prefix_pad_masks)

    # ------------------------------------------------------------------ suffix
    def velocity(self, prefix: PrefixCache, state: Tensor, x_t: Tensor, time: Tensor) -> Tensor:
        """The action expert's velocity v(x_t, t | prefix, state), (B, H, max_action_dim)."""
        return self.denoise_step(state=state, prefix_pad_masks=prefix.pad_masks, past_key_values=prefix.past_key_values, x_t=x_t, timestep=time)

    @torch.no_grad()
    def sample_actions_from_prefix(self, prefix: PrefixCache, state: Tensor, noise: Tensor, num_steps: int | None = None) -> Tensor:
        """Euler integration from noise (t=1) to actions (t=0) against a computed prefix."""
        return euler_integrate(lambda x_t, t: self.velocity(prefix, state, x_t, t), noise, num_steps or self.config.num_inference_steps)

    @torch.no_grad()
    def sample_actions(self, images, img_masks, lang_tokens, lang_masks, state, noise=None, num_steps=None, **kwargs) -> Tensor:
        if noise is None:
            noise = self.sample_noise((state.shape[0], self.config.chunk_size, self.config.max_action_dim), state.device)
        if self._rtc_enabled() or kwargs:
            return super().sample_actions(images, img_masks, lang_tokens, lang_masks, state, noise=noise, num_steps=num_steps, **kwargs)
        return self.sample_actions_from_prefix(self.encode_prefix(images, img_masks, lang_tokens, lang_masks), state, noise, num_steps)


class RobustPI0Policy(PI0Policy):
    """lerobot's ``PI0Policy`` at a named size (``config.size``); see the module docstring."""

    config_class = RobustPI0Config
    name = "robustvla_pi0"

    def __init__(self, config: RobustPI0Config, **kwargs):
        PreTrainedPolicy.__init__(self, config)  # not PI0Policy.__init__: it would build the full-size model
        config.validate_features()
        self.config = config
        self.init_rtc_processor()
        self.model = RobustPI0Pytorch(config, rtc_processor=self.rtc_processor)
        if config.gradient_checkpointing:
            self.model.gradient_checkpointing_enable()
        self.model.to(config.device)
        self.reset()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, strict: bool = True, **kwargs):
        """A checkpoint written by ``save_pretrained`` (our ``robustvla_pi0`` config), loaded strictly."""
        return PreTrainedPolicy.from_pretrained.__func__(cls, pretrained_name_or_path, config=config, strict=strict, **kwargs)

    @classmethod
    def from_lerobot_pi0(cls, pretrained_name_or_path: str | Path, strict: bool = True, **config_overrides) -> "RobustPI0Policy":
        """A lerobot ``pi0`` checkpoint (e.g. a LIBERO fine-tune: folder or hub id, needs the
        files locally or internet) loaded into this code at ``size="full"`` (lerobot's key fixes)."""
        lerobot_cfg = PreTrainedConfig.from_pretrained(pretrained_name_or_path)
        fields = {f.name: getattr(lerobot_cfg, f.name) for f in dataclasses.fields(lerobot_cfg) if f.init}
        fields.update({"size": "full", **config_overrides})
        policy = cls(RobustPI0Config(**fields))
        path = Path(pretrained_name_or_path)
        if path.is_dir():
            model_file = path / "model.safetensors"
        else:
            model_file = hf_hub_download(str(pretrained_name_or_path), "model.safetensors")
        state = policy._fix_pytorch_state_dict_keys(load_file(str(model_file)), policy.config)
        state = {k if k.startswith("model.") else f"model.{k}": v for k, v in state.items()}
        policy.load_state_dict(state, strict=strict)
        return policy.eval()

    # ------------------------------------------------------------------ batch -> model inputs
    def prepare_language(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """(lang_tokens, lang_masks): PaliGemma token ids + mask, or the MiniLM embedding + None."""
        if self.config.size_spec.language == "minilm":
            if OBS_LANGUAGE_EMBEDDING not in batch:
                raise KeyError(f"batch lacks {OBS_LANGUAGE_EMBEDDING!r}: run it through the policy's preprocessor (robustvla.policies.make_pre_post_processors)")
            return batch[OBS_LANGUAGE_EMBEDDING], None
        return batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK]

    def prepare_inputs(self, batch: dict[str, Tensor]) -> tuple[list, list, Tensor, Tensor | None, Tensor]:
        images, img_masks = self._preprocess_images(batch)
        lang_tokens, lang_masks = self.prepare_language(batch)
        return images, img_masks, lang_tokens, lang_masks, self.prepare_state(batch)

    def encode_prefix(self, batch: dict[str, Tensor]) -> PrefixCache:
        images, img_masks, lang_tokens, lang_masks, _ = self.prepare_inputs(batch)
        return self.model.encode_prefix(images, img_masks, lang_tokens, lang_masks)

    @property
    def action_dim(self) -> int:
        return self.config.output_features[ACTION].shape[0]

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None, **kwargs) -> Tensor:
        """(B, chunk_size, action_dim) normalised actions; ``noise`` (B, chunk_size, max_action_dim) fixes the draw."""
        self.eval()
        images, img_masks, lang_tokens, lang_masks, state = self.prepare_inputs(batch)
        actions = self.model.sample_actions(images, img_masks, lang_tokens, lang_masks, state, noise=noise, **kwargs)
        return actions[:, :, : self.action_dim]

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean", noise: Tensor | None = None, time: Tensor | None = None):
        """lerobot's training interface (loss, info); the masked per-sample loss is
        :func:`robustvla.policies.pi0.flow_matching.per_sample_flow_matching_loss`."""
        if noise is None or time is None:
            noise, time = sample_flow_noise_time(self, batch[ACTION].shape[0], device=batch[ACTION].device)
        per_sample = per_sample_flow_matching_loss(self, batch, noise, time)
        if reduction == "none":
            return per_sample, {"loss": per_sample.mean().item()}
        loss = per_sample.mean()
        return loss, {"loss": loss.item()}

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts by part (trainable and frozen alike; the frozen MiniLM is not here)."""
        pwe = self.model.paligemma_with_expert
        parts = {
            "vlm": pwe.paligemma.model.language_model,
            "expert": pwe.gemma_expert,
            "vision": pwe.paligemma.model.vision_tower if getattr(pwe, "has_siglip", True) else pwe.cnn_towers,
        }
        counts = {k: sum(p.numel() for p in m.parameters()) for k, m in parts.items()}
        counts["total"] = sum(p.numel() for p in self.parameters())
        counts["other"] = counts["total"] - sum(counts[k] for k in parts)
        return counts
