"""The trunk the autoregressive heads share (pi0-FAST and OpenVLA-style): a prefix of image,
instruction and state tokens read by a Gemma decoder, then action tokens predicted one by one.

The decoder is lerobot's ``PI0FastPaliGemma`` (pi0_fast's VLM: PaliGemma's language model with
its LM head) at one of pi0's sizes (:mod:`robustvla.policies.pi0.sizes`), with our small pi0's
CPU prefix paths: a spatial-softmax CNN per camera (``paligemma_with_expert.cnn_towers``, pi0's
:class:`~robustvla.policies.pi0.modeling.CNNTower`) and the frozen MiniLM instruction embedding
projected by ``language_proj``. The state is one more prefix token (``state_proj``): lerobot's
pi0_fast writes the discretised state into the PaliGemma text prompt, which the MiniLM path cannot
carry. The token table is the head's own (its action ids plus BOS/EOS/PAD), not PaliGemma's
257,152 ids.

Attention is lerobot's pi0_fast pattern (``PI0FastPytorch.embed_prefix_fast``): the prefix is
bidirectional, action tokens attend to the whole prefix and causally to each other. Training is
teacher-forced next-token cross-entropy on the action tokens only; inference is greedy decoding
with a KV cache over the head's output ids (``TokenPolicy.output_ids``; BOS and PAD are input-only).

A head (:class:`TokenPolicy` subclass) says how a normalised action chunk becomes target tokens
(``encode_actions``) and how generated tokens become actions (``decode_tokens``, which never
raises: a sequence that does not decode is counted in ``last_query_counters``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lerobot.configs import PreTrainedConfig
from lerobot.policies.common.vla_utils import pad_vector, prepare_attention_masks_4d
from lerobot.policies.pi0_fast.modeling_pi0_fast import CONFIG_MAPPING, PaliGemmaForConditionalGenerationWithPiGemma, PI0FastPaliGemma, PI0FastPolicy
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE

from robustvla.policies.pi0.configuration import OBS_LANGUAGE_EMBEDDING
from robustvla.policies.pi0.modeling import CNNTower, PrefixCache
from robustvla.policies.pi0.sizes import MINILM_DIM, CNNSpec, PI0Size, get_size

TOKEN_SIZES = ("tiny", "small")  # the CPU sizes of the token heads (pi0's, with the CNN + MiniLM paths)


def get_token_size(name: str, valid=TOKEN_SIZES) -> PI0Size:
    """pi0's size ``name`` for a token head; ``ValueError`` naming the valid sizes otherwise."""
    if name not in valid:
        raise ValueError(f"unknown size {name!r} for this policy; valid sizes: {', '.join(valid)}")
    size = get_size(name)
    if name != "full" and not (isinstance(size.vision, CNNSpec) and size.language == "minilm"):
        raise ValueError(f"size {name!r}: the token heads use the CNN vision and MiniLM language paths")
    return size


class SizedPI0FastPaliGemma(PI0FastPaliGemma):
    """lerobot's ``PI0FastPaliGemma`` at a size: the same modules and names (``paligemma.model.
    language_model``, ``paligemma.lm_head``) with the size's widths and a ``vocab_size``-id table;
    CNN towers instead of SigLIP. Forward code is lerobot's (inherited)."""

    def __init__(self, size: PI0Size, vocab_size: int, num_cameras: int, image_size: int):
        nn.Module.__init__(self)
        vlm = size.vlm
        cfg = CONFIG_MAPPING["paligemma"]()
        cfg._vocab_size = vocab_size  # noqa: SLF001
        cfg.image_token_index = vocab_size  # an id outside the table: no image placeholder tokens here
        text = cfg.text_config
        text.hidden_size, text.intermediate_size, text.num_hidden_layers = vlm.width, vlm.mlp_dim, vlm.depth
        text.num_attention_heads, text.num_key_value_heads, text.head_dim = vlm.num_heads, vlm.num_kv_heads, vlm.head_dim
        text.hidden_activation, text.dtype, text.vocab_size = "gelu_pytorch_tanh", "float32", vocab_size
        text.use_adarms, text.adarms_cond_dim = False, None
        # a zero-layer SigLIP placeholder (deleted below): PaliGemma's constructor always builds one
        vis = cfg.vision_config
        vis.image_size, vis.patch_size, vis.hidden_size, vis.intermediate_size = image_size, image_size, 8, 8
        vis.num_hidden_layers, vis.num_attention_heads, vis.projection_dim, vis.dtype = 0, 1, vlm.width, "float32"
        self.paligemma = PaliGemmaForConditionalGenerationWithPiGemma(config=cfg)
        del self.paligemma.model.vision_tower, self.paligemma.model.multi_modal_projector
        n = num_cameras if size.vision.per_camera else 1
        self.cnn_towers = nn.ModuleList([CNNTower(size.vision, vlm.width) for _ in range(n)])
        self.to_bfloat16_for_selected_params("float32")

    def embed_image(self, image: Tensor, camera_index: int = 0) -> Tensor:
        towers = self.cnn_towers
        return towers[camera_index if len(towers) > 1 else 0](image.to(torch.float32))


class TokenTrunk(nn.Module):
    """Prefix encoder + decoder + LM head of a token head at a CPU size."""

    def __init__(self, config, vocab_size: int):
        super().__init__()
        size = config.size_spec
        self.paligemma_with_expert = SizedPI0FastPaliGemma(size, vocab_size, max(1, len(config.image_features)), config.image_resolution[0])
        width = size.vlm.width
        self.language_proj = nn.Linear(MINILM_DIM, size.lang_tokens * width)
        self.state_proj = nn.Linear(config.max_state_dim, width) if config.use_state else None
        self.width, self.vocab_size = width, vocab_size

    @property
    def language_model(self):
        return self.paligemma_with_expert.paligemma.model.language_model

    def _lm(self, embs: Tensor, att_2d: Tensor, position_ids: Tensor, past_key_values=None):
        self.language_model.config._attn_implementation = "eager"  # noqa: SLF001  (as pi0's encode_prefix)
        (out, _), pkv = self.paligemma_with_expert.forward(
            attention_mask=prepare_attention_masks_4d(att_2d, dtype=embs.dtype), position_ids=position_ids,
            past_key_values=past_key_values, inputs_embeds=[embs, None], use_cache=True,
        )
        return out, pkv

    def embed_prefix(self, images, img_masks, lang_emb: Tensor, state: Tensor | None) -> tuple[Tensor, Tensor]:
        """(embeddings (B, P, W), pad masks (B, P)): cameras, instruction, state."""
        embs, pads = [], []
        for i, (img, mask) in enumerate(zip(images, img_masks, strict=True)):
            e = self.paligemma_with_expert.embed_image(img, i)
            embs.append(e)
            pads.append(mask[:, None].expand(*e.shape[:2]))
        b = lang_emb.shape[0]
        embs.append(self.language_proj(lang_emb.to(self.language_proj.weight.dtype)).view(b, -1, self.width))
        if self.state_proj is not None:
            embs.append(self.state_proj(state.to(self.state_proj.weight.dtype))[:, None])
        pads.extend(torch.ones(e.shape[:2], dtype=torch.bool, device=e.device) for e in embs[len(pads):])
        return torch.cat(embs, 1), torch.cat(pads, 1)

    def encode_prefix(self, images, img_masks, lang_emb, state) -> PrefixCache:
        """The decoder's KV cache of the bidirectional prefix (differentiable when grad is on)."""
        embs, pads = self.embed_prefix(images, img_masks, lang_emb, state)
        att = pads[:, None, :] & pads[:, :, None]
        _, pkv = self._lm(embs, att, torch.cumsum(pads, 1) - 1)
        return PrefixCache(pkv, pads)

    def token_logits(self, prefix: PrefixCache, tokens: Tensor, token_pads: Tensor | None = None) -> Tensor:
        """(B, S, V) logits after each of ``tokens`` (B, S): the tokens attend to the prefix and
        causally to each other; the prefix cache is copied, never extended."""
        b, s = tokens.shape
        if token_pads is None:
            token_pads = torch.ones_like(tokens, dtype=torch.bool)
        pkv = prefix.expand(1).past_key_values  # a copy: the decoder appends to the cache it is given
        causal = torch.tril(torch.ones(s, s, dtype=torch.bool, device=tokens.device))[None] & token_pads[:, None, :]
        att = torch.cat([prefix.pad_masks[:, None, :].expand(b, s, -1), causal], dim=2)
        pos = prefix.pad_masks.sum(1, keepdim=True) + torch.arange(s, device=tokens.device)[None]
        out, _ = self._lm(self.paligemma_with_expert.embed_language_tokens(tokens), att, pos, pkv)
        return self.paligemma_with_expert.paligemma.lm_head(out)

    @torch.no_grad()
    def greedy(self, prefix: PrefixCache, bos_id: int, steps: int, allowed: Tensor, eos_id: int | None = None) -> Tensor:
        """(B, steps) greedy tokens after BOS, the argmax over ``allowed`` ids (V,) bool; stops
        early once every row has emitted ``eos_id`` (the rest is filled with it)."""
        b, dev = prefix.pad_masks.shape[0], prefix.pad_masks.device
        pkv, pads = prefix.expand(1).past_key_values, prefix.pad_masks
        token = torch.full((b, 1), bos_id, dtype=torch.long, device=dev)
        out = torch.full((b, steps), eos_id if eos_id is not None else bos_id, dtype=torch.long, device=dev)
        done = torch.zeros(b, dtype=torch.bool, device=dev)
        for t in range(steps):
            pads = torch.cat([pads, torch.ones((b, 1), dtype=torch.bool, device=dev)], 1)
            h, pkv = self._lm(self.paligemma_with_expert.embed_language_tokens(token), pads[:, None, :], pads.sum(1, keepdim=True) - 1, pkv)
            logits = self.paligemma_with_expert.paligemma.lm_head(h[:, -1]).masked_fill(~allowed.to(dev), float("-inf"))
            token = logits.argmax(-1, keepdim=True)
            if eos_id is not None:
                token = torch.where(done[:, None], torch.full_like(token, eos_id), token)
                done |= token[:, 0] == eos_id
            out[:, t] = token[:, 0]
            if eos_id is not None and bool(done.all()):
                break
        return out


class TokenPolicy(PreTrainedPolicy):
    """What the token heads share: inputs, prefix, teacher-forced cross-entropy, greedy decoding.

    A subclass sets ``self.model`` (a :class:`TokenTrunk`) and defines ``bos_id``, ``eos_id``
    (None: fixed length), ``decode_steps``, ``output_ids`` (V,) bool, ``encode_actions(actions,
    action_is_pad) -> (tokens, pads)`` (targets after BOS) and ``decode_tokens(tokens) ->
    (actions (B, H, D), counters {name: (B,) bool})``."""

    config_class = PreTrainedConfig  # each head sets its own
    name = "robustvla_token_head"
    action_head = "tokens"  # robustvla.robust: cross-entropy instead of flow matching; no flow noise
    _preprocess_images = PI0FastPolicy._preprocess_images  # lerobot's: resize with pad, [0, 1] -> [-1, 1]

    def reset(self):
        self.last_query_counters: dict[str, Tensor] = {}

    def get_optim_params(self):
        return self.parameters()

    @property
    def action_dim(self) -> int:
        return self.config.output_features[ACTION].shape[0]

    def prepare_state(self, batch: dict) -> Tensor:
        return pad_vector(batch[OBS_STATE], self.config.max_state_dim)

    def encode_prefix(self, batch: dict) -> PrefixCache:
        if OBS_LANGUAGE_EMBEDDING not in batch:
            raise KeyError(f"batch lacks {OBS_LANGUAGE_EMBEDDING!r}: run it through the policy's preprocessor")
        images, img_masks = self._preprocess_images(batch)
        return self.model.encode_prefix(images, img_masks, batch[OBS_LANGUAGE_EMBEDDING], self.prepare_state(batch))

    def target_tokens(self, batch: dict) -> tuple[Tensor, Tensor]:
        """(tokens, pads) (B, S): the batch's normalised actions as this head's target tokens."""
        return self.encode_actions(batch[ACTION], batch.get("action_is_pad"))

    def per_token_loss(self, batch: dict, prefix: PrefixCache | None = None, targets: Tensor | None = None, pads: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """(cross-entropy (B, S), valid (B, S)) of the targets (default: the batch's actions),
        teacher-forced: inputs BOS + targets[:-1]."""
        if targets is None:
            targets, pads = self.target_tokens(batch)
        if pads is None:
            pads = torch.ones_like(targets, dtype=torch.bool)
        if prefix is None:
            prefix = self.encode_prefix(batch)
        bos = torch.full_like(targets[:, :1], self.bos_id)
        inputs = torch.cat([bos, targets[:, :-1]], 1)
        in_pads = torch.cat([torch.ones_like(pads[:, :1]), pads[:, :-1]], 1)
        logits = self.model.token_logits(prefix, inputs, in_pads)
        ce = nn.functional.cross_entropy(logits.flatten(0, 1).float(), targets.flatten(), reduction="none").view(targets.shape)
        return ce * pads, pads

    def token_loss(self, batch: dict, prefix: PrefixCache | None = None, targets: Tensor | None = None, pads: Tensor | None = None) -> Tensor:
        """The batch's cross-entropy, averaged over its valid target tokens (lerobot pi0_fast)."""
        ce, valid = self.per_token_loss(batch, prefix, targets, pads)
        return ce.sum() / valid.sum().clamp(min=1)

    def forward(self, batch: dict, reduction: str = "mean", **_) -> tuple[Tensor, dict]:
        if reduction == "none":
            ce, valid = self.per_token_loss(batch)
            per_sample = ce.sum(1) / valid.sum(1).clamp(min=1)
            return per_sample, {"loss": per_sample.mean().item()}
        loss = self.token_loss(batch)
        return loss, {"loss": loss.item()}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, noise: Tensor | None = None, **_) -> Tensor:
        """(B, H, action_dim) normalised actions, greedy (``noise`` is ignored: decoding is
        deterministic). ``last_query_counters``: per row, which sequences did not decode."""
        self.eval()
        tokens = self.model.greedy(self.encode_prefix(batch), self.bos_id, self.decode_steps, self.output_ids, self.eos_id)
        actions, self.last_query_counters = self.decode_tokens(tokens)
        return actions.to(tokens.device)

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> Tensor:
        return self.predict_action_chunk(batch)[:, 0]

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts by part (the frozen MiniLM is not here)."""
        pwe = self.model.paligemma_with_expert
        parts = {"vlm": pwe.paligemma.model.language_model, "vision": pwe.cnn_towers, "lm_head": pwe.paligemma.lm_head}
        counts = {k: sum(p.numel() for p in m.parameters()) for k, m in parts.items()}
        counts["total"] = sum(p.numel() for p in self.parameters())
        counts["other"] = counts["total"] - sum(counts[k] for k in parts)
        return counts


def is_token_policy(policy) -> bool:
    """True for the autoregressive heads (cross-entropy on action tokens), False for pi0."""
    return getattr(policy, "action_head", "flow") == "tokens"
