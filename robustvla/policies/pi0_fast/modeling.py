"""pi0-FAST (Pertsch et al. 2025) at a size: ``RobustPI0FastPolicy``.

At ``tiny``/``small``: the shared token trunk (:mod:`robustvla.policies.autoregressive`: our small
pi0's CNN towers and MiniLM instruction path, lerobot's ``PI0FastPaliGemma`` decoder at the size's
widths) with a FAST head. A normalised chunk (H, 7) becomes ``[BOS] + FAST ids + [EOS]``
(lerobot's ``ActionTokenizerProcessorStep`` layout without its "Action: " text prefix, which needs
the PaliGemma tokenizer and carries no information), padded with PAD to the batch's longest and
truncated at ``max_action_tokens``; the loss is lerobot's (``PI0FastPytorch.forward``:
cross-entropy averaged over the valid target tokens, padded chunk steps included, as lerobot
tokenizes whole chunks). Decoding is greedy up to EOS or ``max_decoding_steps``, over the FAST ids
and EOS; the whole chunk (``chunk_size`` x 7) is decoded.

At ``full``: the model is lerobot's ``PI0FastPytorch`` itself, so the state dict has exactly
``PI0FastPolicy``'s keys and shapes (built offline: the hub tokenizers lerobot loads in
``PI0FastPolicy.__init__`` are not needed for the weights). Running it needs those tokenizers:
use lerobot's ``PI0FastPolicy``.

The fitted FAST tokenizer is saved with the checkpoint (``fast_tokenizer/``) and loaded with it.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from lerobot.policies.pi0_fast.modeling_pi0_fast import PI0FastPytorch
from lerobot.policies.pretrained import PreTrainedPolicy

from robustvla.policies.autoregressive import TokenPolicy, TokenTrunk
from robustvla.policies.pi0_fast.configuration import RobustPI0FastConfig
from robustvla.policies.pi0_fast.processor import TOKENIZER_DIR, FastActionTokenizer


class RobustPI0FastPolicy(TokenPolicy):
    """pi0-FAST at ``config.size``; see the module docstring."""

    config_class = RobustPI0FastConfig
    name = "robustvla_pi0_fast"

    def __init__(self, config: RobustPI0FastConfig, action_tokenizer: FastActionTokenizer | None = None, **kwargs):
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        self.is_full = config.size == "full"
        self.model = PI0FastPytorch(config) if self.is_full else TokenTrunk(config, config.vocab_size)
        self.action_tokenizer = action_tokenizer
        self.model.to(config.device)
        self.reset()

    # ------------------------------------------------------------------ checkpoint
    def _save_pretrained(self, save_directory: Path, state_dict=None) -> None:
        super()._save_pretrained(save_directory, state_dict)
        if self.action_tokenizer is not None:
            self.action_tokenizer.save(Path(save_directory) / TOKENIZER_DIR)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config=None, strict: bool = True, **kwargs):
        """A checkpoint folder written by ``save_pretrained`` (weights strict, its FAST tokenizer)."""
        policy = PreTrainedPolicy.from_pretrained.__func__(cls, pretrained_name_or_path, config=config, strict=strict, **kwargs)
        policy.load_checkpoint_files(pretrained_name_or_path)
        return policy

    def load_checkpoint_files(self, path) -> None:
        """The checkpoint's FAST tokenizer (``fast_tokenizer/``)."""
        self.action_tokenizer = FastActionTokenizer.load(Path(path) / TOKENIZER_DIR)

    # ------------------------------------------------------------------ the FAST head
    def _check_runnable(self) -> None:
        if self.is_full:
            raise ValueError("size 'full' is lerobot's PI0FastPytorch: run it with lerobot's PI0FastPolicy (its tokenizers come from the hub); valid sizes here: tiny, small")
        if self.action_tokenizer is None:
            raise ValueError("no FAST tokenizer: fit one on the demos (robustvla train does) or load a checkpoint")

    @property
    def bos_id(self) -> int:
        return self.config.bos_id

    @property
    def eos_id(self) -> int:
        return self.config.eos_id

    @property
    def decode_steps(self) -> int:
        return self.config.max_decoding_steps

    @property
    def output_ids(self) -> Tensor:
        """FAST ids of the fitted tokenizer and EOS (BOS and PAD are inputs only)."""
        self._check_runnable()
        allowed = torch.zeros(self.config.vocab_size, dtype=torch.bool)
        allowed[: self.action_tokenizer.vocab_size] = True
        allowed[self.eos_id] = True
        return allowed

    def encode_actions(self, actions: Tensor, action_is_pad: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """(B, H, D) normalised chunks -> targets ``FAST ids + [EOS]`` (B, S) and their valid mask."""
        self._check_runnable()
        seqs = [ids + [self.eos_id] for ids in self.action_tokenizer.encode(actions.detach().cpu().numpy())]
        longest = min(max(len(s) for s in seqs), self.config.max_action_tokens - 1)  # -1: the BOS input
        tokens = torch.full((len(seqs), longest), self.config.pad_id, dtype=torch.long)
        pads = torch.zeros((len(seqs), longest), dtype=torch.bool)
        for i, s in enumerate(seqs):
            s = s[:longest]
            tokens[i, : len(s)], pads[i, : len(s)] = torch.tensor(s), True
        return tokens.to(actions.device), pads.to(actions.device)

    def decode_tokens(self, tokens: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """Greedy tokens (B, T) -> ((B, chunk_size, D) normalised actions, per-row counters)."""
        seqs = []
        for row in tokens.tolist():
            seqs.append(row[: row.index(self.eos_id)] if self.eos_id in row else row)
        actions, counters = self.action_tokenizer.decode(seqs, self.config.chunk_size, self.action_dim)
        return torch.as_tensor(actions, dtype=torch.float32), {k: torch.as_tensor(v) for k, v in counters.items()}

    def encode_prefix(self, batch: dict):
        self._check_runnable()
        return super().encode_prefix(batch)
