"""pi0-FAST's processors: the FAST action tokenizer (fitted on the demos, saved with the
checkpoint) and the pre/post-processing pipelines (our small pi0's: MiniLM instruction embedding,
normalisation; actions by their 1st-99th percentiles).

The tokenizer is lerobot's fittable FAST implementation (``UniversalActionProcessor``: DCT over
time per action dim, coefficients x ``scale`` rounded to integers, BPE over them). Decoding never
raises (:meth:`FastActionTokenizer.decode`): as lerobot's ``PI0FastPolicy.decode_actions_with_fast``,
a sequence whose coefficient count is wrong is padded with zeros or cut ("relaxed"), and one that
cannot be decoded at all gives zero coefficients, i.e. zero actions in the normalised space (the
demos' 1st-99th percentile midpoint once unnormalised); both are counted per sequence.

Round trip (:meth:`FastActionTokenizer.error_bound`): BPE is lossless, so the only error is the
rounding of each DCT coefficient (at most ``0.5 / scale``); the orthonormal inverse DCT spreads it
over a dim's ``H`` steps, so each normalised action entry is off by at most ``0.5 * sqrt(H) / scale``
(0.158 for H = 10, scale 10; the RMS error is about ``0.5 / (scale * sqrt(3))`` = 0.029).

Example:
    >>> import numpy as np
    >>> t = np.linspace(0, 1, 10)[:, None]
    >>> chunks = [np.tanh(np.sin(6 * t + p) * np.ones((1, 7))) for p in np.linspace(0, 3, 200)]
    >>> tok = FastActionTokenizer.fit(chunks, scale=10, vocab_size=1024)
    >>> ids = tok.encode(np.stack(chunks[:2]))
    >>> actions, counters = tok.decode(ids, 10, 7)
    >>> bool(np.abs(actions - np.stack(chunks[:2])).max() <= tok.error_bound(10)), counters["decode_failed"].tolist()
    (True, [False, False])
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from scipy.fft import dct, idct

# lerobot's FAST tokenizer (Apache-2.0); importing it loads molmoact2's modeling module too
from lerobot.policies.molmoact2.molmoact2_hf_model.action_tokenizer import UniversalActionProcessor
from transformers import PreTrainedTokenizerFast

from robustvla.policies.pi0.processor import load_pre_post_processors, make_pi0_pre_post_processors

TOKENIZER_DIR = "fast_tokenizer"  # beside model.safetensors in a checkpoint
PROCESSOR_CONFIG = "processor_config.json"  # UniversalActionProcessor.from_pretrained_local reads it


class FastActionTokenizer:
    """A fitted FAST tokenizer: ``encode`` normalised chunks to id lists, ``decode`` them back."""

    def __init__(self, processor: UniversalActionProcessor, alphabet_size: int):
        self.processor, self.alphabet_size = processor, int(alphabet_size)

    @property
    def vocab_size(self) -> int:
        return len(self.processor.bpe_tokenizer)

    @property
    def scale(self) -> float:
        return float(self.processor.scale)

    @classmethod
    def fit(cls, chunks, scale: float = 10.0, vocab_size: int = 1024) -> "FastActionTokenizer":
        """Fit on normalised action chunks (each (H, D)), the FAST paper's settings by default."""
        chunks = [np.asarray(c, dtype=np.float64) for c in chunks]
        if not chunks:
            raise ValueError("no action chunks to fit the FAST tokenizer on")
        proc = UniversalActionProcessor.fit(chunks, scale=scale, vocab_size=vocab_size, time_horizon=chunks[0].shape[0], action_dim=chunks[0].shape[1])
        top = max(int(np.around(dct(c, axis=0, norm="ortho") * scale).max()) for c in chunks)
        return cls(proc, alphabet_size=top - proc.min_token + 1)

    def encode(self, chunks: np.ndarray) -> list[list[int]]:
        """(B, H, D) normalised chunks -> B lists of FAST ids."""
        return [list(map(int, ids)) for ids in self.processor(np.asarray(chunks, dtype=np.float64))]

    def decode(self, sequences, horizon: int, action_dim: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """B id sequences -> ((B, H, D) normalised actions, counters): ``decode_failed`` (not
        decodable: ids outside the tokenizer, no coefficients, or characters outside the fitted
        alphabet; zero actions) and ``decode_relaxed`` (wrong coefficient count: zero-padded or cut)."""
        n = horizon * action_dim
        out = np.zeros((len(sequences), horizon, action_dim))
        failed, relaxed = np.zeros(len(sequences), bool), np.zeros(len(sequences), bool)
        for i, ids in enumerate(sequences):
            ids = [int(x) for x in ids]
            if not ids or min(ids) < 0 or max(ids) >= self.vocab_size:
                failed[i] = True
                continue
            codes = np.array([ord(ch) for ch in self.processor.bpe_tokenizer.decode(ids)], dtype=np.int64)
            if codes.size == 0 or codes.max() >= self.alphabet_size:
                failed[i] = True
                continue
            coeff = (codes + self.processor.min_token).astype(np.float64)
            if coeff.size != n:
                relaxed[i] = True
                coeff = np.pad(coeff, (0, n - coeff.size)) if coeff.size < n else coeff[:n]
            out[i] = idct(coeff.reshape(horizon, action_dim) / self.scale, axis=0, norm="ortho")
        return out, {"decode_failed": failed, "decode_relaxed": relaxed}

    def error_bound(self, horizon: int) -> float:
        """The largest round-trip error of one normalised action entry (see the module docstring)."""
        return 0.5 * math.sqrt(horizon) / self.scale

    def save(self, directory: str | Path) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        p = self.processor
        self.processor.tokenizer.save_pretrained(str(directory))
        cfg = {"scale": p.scale, "vocab_size": p.vocab_size, "min_token": p.min_token, "action_dim": p.action_dim, "time_horizon": p.time_horizon, "alphabet_size": self.alphabet_size}
        (directory / PROCESSOR_CONFIG).write_text(json.dumps(cfg, indent=2))

    @classmethod
    def load(cls, directory: str | Path) -> "FastActionTokenizer":
        directory = Path(directory)
        if not (directory / PROCESSOR_CONFIG).exists():
            raise FileNotFoundError(f"{directory} holds no FAST tokenizer ({PROCESSOR_CONFIG})")
        cfg = json.loads((directory / PROCESSOR_CONFIG).read_text())
        tok = PreTrainedTokenizerFast.from_pretrained(str(directory))
        proc = UniversalActionProcessor(tok, scale=cfg["scale"], vocab_size=cfg["vocab_size"], min_token=cfg["min_token"], action_dim=cfg["action_dim"], time_horizon=cfg["time_horizon"])
        return cls(proc, cfg["alphabet_size"])


def quantile_normalize(actions: torch.Tensor, stats: dict, eps: float = 1e-8) -> torch.Tensor:
    """lerobot's QUANTILES normalisation (``NormalizerProcessorStep``): q01 -> -1, q99 -> 1."""
    q01, q99 = (torch.as_tensor(stats[k], dtype=torch.float32) for k in ("q01", "q99"))
    denom = torch.where(q99 - q01 == 0, torch.full_like(q01, eps), q99 - q01)
    return 2.0 * (actions - q01) / denom - 1.0


def make_pi0_fast_pre_post_processors(config, dataset_stats: dict | None = None):
    """(preprocessor, postprocessor): our small pi0's pipelines (MiniLM instruction embedding,
    normalisation with ``config``'s modes); actions are tokenized by the policy."""
    return make_pi0_pre_post_processors(config, dataset_stats)


__all__ = ["TOKENIZER_DIR", "FastActionTokenizer", "load_pre_post_processors", "make_pi0_fast_pre_post_processors", "quantile_normalize"]
