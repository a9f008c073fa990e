"""The OpenVLA-style policy (Kim et al. 2024) on the shared token trunk: ``RobustOpenVLAPolicy``.

The trunk is pi0-FAST's at the same size (:mod:`robustvla.policies.autoregressive`); the head
predicts one action per query as 7 bin tokens after BOS, teacher-forced with cross-entropy on
those tokens only, decoded greedily over the bin ids. Every greedy output decodes (the argmax
is over bins), so ``decode_failed`` stays False; it is kept for the harness's uniform counters.

RobustVLA's output term on this head (paper sec. 4, "Generalizing to Other VLAs": the actions are
perturbed before binning to maximise the cross-entropy, staying within the original bin and its
neighbours) is :meth:`RobustOpenVLAPolicy.worst_bin_shift`: binning has no gradient, so the search
is exact over shifts of -1, 0, +1 bins per dimension, coordinate by coordinate.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot.policies.pretrained import PreTrainedPolicy

from robustvla.policies.autoregressive import TokenPolicy, TokenTrunk
from robustvla.policies.openvla.configuration import RobustOpenVLAConfig
from robustvla.policies.openvla.processor import ActionBins
from robustvla.policies.pi0.modeling import PrefixCache

BIN_SHIFTS = (0, -1, 1)  # the unshifted target first: a tie keeps it


class RobustOpenVLAPolicy(TokenPolicy):
    """OpenVLA-style: see the module docstring."""

    config_class = RobustOpenVLAConfig
    name = "robustvla_openvla"

    def __init__(self, config: RobustOpenVLAConfig, **kwargs):
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        self.bins = ActionBins(config.n_bins)
        self.model = TokenTrunk(config, config.vocab_size)
        self.model.to(config.device)
        self.reset()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, strict: bool = True, **kwargs):
        """A checkpoint written by ``save_pretrained``, loaded strictly."""
        return PreTrainedPolicy.from_pretrained.__func__(cls, pretrained_name_or_path, config=config, strict=strict, **kwargs)

    bos_id = property(lambda self: self.config.bos_id)
    eos_id = None  # fixed length: one token per action dim
    decode_steps = property(lambda self: self.action_dim)

    @property
    def output_ids(self) -> Tensor:
        allowed = torch.zeros(self.config.vocab_size, dtype=torch.bool)
        allowed[: self.config.n_bins] = True
        return allowed

    def encode_actions(self, actions: Tensor, action_is_pad: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Normalised actions (B, H, D) or (B, D) -> the first step's bin ids (B, D), all valid."""
        first = actions[:, 0] if actions.dim() == 3 else actions
        ids = self.bins.encode(first)
        return ids, torch.ones_like(ids, dtype=torch.bool)

    def decode_tokens(self, tokens: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """(B, D) bin ids -> ((B, 1, D) normalised actions, counters); a non-bin id decodes to 0."""
        bad = tokens >= self.config.n_bins
        actions = torch.where(bad, torch.zeros((), device=tokens.device), self.bins.decode(tokens.clamp(max=self.config.n_bins - 1)))
        return actions[:, None].cpu(), {"decode_failed": bad.any(-1).cpu(), "decode_relaxed": torch.zeros(tokens.shape[0], dtype=torch.bool)}

    # ------------------------------------------------------------------ RobustVLA's output term
    def per_sample_ce(self, prefix: PrefixCache, targets: Tensor, batch: dict | None = None) -> Tensor:
        """(B,) summed cross-entropy of bin targets (B, D) against a computed prefix."""
        ce, _ = self.per_token_loss(batch or {}, prefix, targets, None)
        return ce.sum(1)

    @torch.no_grad()
    def worst_bin_shift(self, prefix: PrefixCache, targets: Tensor) -> tuple[Tensor, list[float]]:
        """The targets (B, D) with each dim's bin shifted by -1, 0 or +1 to raise the
        cross-entropy: coordinate ascent, dim by dim, each candidate scored with the other dims
        at their current choice (inputs and targets alike), a shift kept only when it raises the
        sample's loss, so the result never scores below the unshifted targets. Also the batch's
        cross-entropy per token after each dim (the first entry: unshifted)."""
        b, d = targets.shape
        k = len(BIN_SHIFTS)
        fixed = prefix.detach().expand(k)  # sample-major: rows i*k .. i*k+k-1 are sample i's candidates
        current = targets.clone()
        best = self.per_sample_ce(prefix.detach(), current)
        trace = [float(best.mean()) / d]
        shifts = torch.tensor(BIN_SHIFTS, device=targets.device)
        for j in range(d):
            cand = current[:, None, :].repeat(1, k, 1)  # (B, k, D)
            cand[:, :, j] = (targets[:, j : j + 1] + shifts[None]).clamp(0, self.config.n_bins - 1)
            scores = self.per_sample_ce(fixed, cand.view(b * k, d)).view(b, k)
            pick = scores.argmax(1)  # argmax takes the first maximum: a tie keeps shift 0
            take = scores.gather(1, pick[:, None])[:, 0] > best
            current = torch.where(take[:, None], cand[torch.arange(b, device=targets.device), pick], current)
            best = torch.where(take, scores.gather(1, pick[:, None])[:, 0], best)
            trace.append(float(best.mean()) / d)
        return current, trace
