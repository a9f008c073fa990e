"""Demonstrations held in RAM for CPU training: every frame decoded once into uint8 tensors, action
chunks gathered by index (no DataLoader workers, no per-step PNG decoding).

A chunk of ``H`` actions starting at frame ``i`` takes frames ``i .. i+H-1`` of the same episode;
steps past the episode's last frame repeat it and are flagged in ``action_is_pad`` (lerobot's
``delta_timestamps`` convention). Random-shift augmentation (DrQ: pad by replication, crop back
at a random offset) draws its offsets from the generator it is given.

Example:
    >>> import tempfile, torch
    >>> from robustvla.policies.fake_data import make_fake_dataset
    >>> ds = make_fake_dataset(tempfile.mkdtemp() + "/fake", episodes=2, length=6, resolution=32)
    >>> demos = InMemoryDemos(ds, chunk_size=4)
    >>> b = demos.batch(torch.tensor([5, 0]))
    >>> b["action"].shape, b["action_is_pad"][0].tolist(), b["observation.images.image"].dtype
    (torch.Size([2, 4, 7]), [False, True, True, True], torch.float32)
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
from torch import Tensor

from robustvla.data.features import ACTION_KEY, IMAGE_KEYS, STATE_KEY, check_schema


class InMemoryDemos:
    """All frames of a LeRobotDataset as tensors; ``batch(indices)`` builds a training batch."""

    def __init__(self, dataset, chunk_size: int, image_keys=IMAGE_KEYS, resolution: int | None = None):
        check_schema(dataset.features, required=(*image_keys, STATE_KEY, ACTION_KEY))
        self.chunk_size, self.image_keys = chunk_size, tuple(image_keys)
        hf = dataset.hf_dataset
        cols = hf.with_format(None)
        self.state = torch.tensor(np.asarray(cols[STATE_KEY], dtype=np.float32))
        self.action = torch.tensor(np.asarray(cols[ACTION_KEY], dtype=np.float32))
        self.episode_index = torch.tensor(np.asarray(cols["episode_index"], dtype=np.int64))
        self.task_index = torch.tensor(np.asarray(cols["task_index"], dtype=np.int64))
        tasks = dataset.meta.tasks  # DataFrame indexed by the task string, column task_index
        self.tasks = [None] * (int(tasks["task_index"].max()) + 1)
        for text, row in tasks.iterrows():
            self.tasks[int(row["task_index"])] = str(text)
        self._hf, self._images = hf, None  # frames decode on first use: finding a finished run needs none
        native = {int(dataset.features[k]["shape"][1]) for k in self.image_keys}  # (H, W, C)
        if resolution is None and len(native) > 1:
            raise ValueError(f"cameras {self.image_keys} have different resolutions {sorted(native)}: give one")
        self.resolution = int(resolution) if resolution is not None else native.pop()  # frames of another size are resized to it
        n = len(self.state)
        if not torch.all(self.episode_index[1:] >= self.episode_index[:-1]):
            raise ValueError("frames are not grouped by episode (episode_index must be non-decreasing)")
        last = torch.zeros(n, dtype=torch.int64)  # index of the last frame of each frame's episode
        ends = torch.nonzero(torch.diff(self.episode_index, append=self.episode_index[-1:] + 1)).flatten()
        start = 0
        for e in ends.tolist():
            last[start : e + 1] = e
            start = e + 1
        offsets = torch.arange(chunk_size)
        raw = torch.arange(n)[:, None] + offsets[None]
        self.chunk_index = torch.minimum(raw, last[:, None])  # (N, H)
        self.chunk_is_pad = raw > last[:, None]
        self.stats = dataset.meta.stats

    @property
    def images(self) -> dict[str, Tensor]:
        """Every frame of each camera, (N, 3, R, R) uint8 (decoded at first access, ~1 min for 20k frames)."""
        if self._images is None:
            self._images = {k: self._decode(self._hf, k, self.resolution) for k in self.image_keys}
        return self._images

    @staticmethod
    def _decode(hf, key: str, resolution: int | None, chunk: int = 512, indices: list[int] | None = None) -> Tensor:
        """One camera's frames (or those at ``indices``) as (N, 3, R, R) uint8, decoded (and
        resized) chunk by chunk."""
        col = hf.select_columns([key]).with_format(None)
        if indices is not None:
            col = col.select(indices)
        out = None
        for start in range(0, len(col), chunk):
            frames = np.stack([np.asarray(im.convert("RGB")) for im in col[start : start + chunk][key]])
            images = torch.from_numpy(frames).permute(0, 3, 1, 2).contiguous()
            if resolution is not None and images.shape[-1] != resolution:
                images = resize_uint8(images, resolution)
            if out is None:
                out = torch.empty((len(col), *images.shape[1:]), dtype=torch.uint8)
            out[start : start + len(images)] = images
        return out

    def __len__(self) -> int:
        return len(self.state)

    @property
    def num_episodes(self) -> int:
        return int(torch.unique(self.episode_index).numel())

    def fingerprint(self) -> str:
        """Content hash of states, actions and episode boundaries (not the pixels: too slow)."""
        h = hashlib.sha256()
        for t in (self.state, self.action, self.episode_index, self.task_index):
            h.update(t.numpy().tobytes())
        every = max(1, len(self) // 64)
        for k in self.image_keys:  # the sampled frames only, unless all are decoded already
            sample = self._images[k][::every] if self._images is not None else self._decode(self._hf, k, self.resolution, indices=list(range(0, len(self), every)))
            h.update(sample.numpy().tobytes())
        return h.hexdigest()[:16]

    def batch(self, indices: Tensor, shift_px: int = 0, generator: torch.Generator | None = None) -> dict:
        """A raw (unnormalised) training batch: images float in [0, 1] (B,3,H,W), state, action
        chunks (B,H,7), ``action_is_pad`` (B,H), ``task`` strings; random shifts if ``shift_px``."""
        out = {}
        for k in self.image_keys:
            imgs = self.images[k][indices]
            if shift_px > 0:
                imgs = random_shift(imgs, shift_px, generator)
            out[k] = imgs.to(torch.float32).div_(255.0)
        out[STATE_KEY] = self.state[indices]
        out[ACTION_KEY] = self.action[self.chunk_index[indices]]
        out["action_is_pad"] = self.chunk_is_pad[indices]
        out["task"] = [self.tasks[i] for i in self.task_index[indices].tolist()]
        return out


def resize_uint8(images: Tensor, resolution: int) -> Tensor:
    """(N,3,H,W) uint8 -> resolution x resolution with lerobot's resize-with-pad (as at inference)."""
    from lerobot.policies.common.vla_utils import resize_with_pad_torch  # heavy (loads transformers); only non-native resolutions need it

    out = []
    for i in range(0, len(images), 512):
        x = images[i : i + 512].to(torch.float32) / 255.0
        y = resize_with_pad_torch(x.permute(0, 2, 3, 1), resolution, resolution).permute(0, 3, 1, 2)
        out.append((y * 255.0).round().clamp(0, 255).to(torch.uint8))
    return torch.cat(out)


def random_shift(images: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """DrQ random shift: replicate-pad by ``pad`` pixels and crop back at a random offset per image."""
    n, c, h, w = images.shape
    offs = torch.randint(0, 2 * pad + 1, (n, 2), generator=generator)
    # replicate padding + crop = clamped source coordinates
    rows = (torch.arange(h)[None] + offs[:, :1] - pad).clamp_(0, h - 1)  # (n, h)
    cols = (torch.arange(w)[None] + offs[:, 1:] - pad).clamp_(0, w - 1)  # (n, w)
    flat = images.reshape(n, c, h * w)
    index = (rows[:, :, None] * w + cols[:, None, :]).reshape(n, 1, h * w).expand(n, c, h * w)
    return torch.gather(flat, 2, index).reshape(n, c, h, w)


def normalized_per_raw(stats: dict, mode: str, eps: float = 1e-8) -> Tensor:
    """(D,) normalised units per raw unit of each dim under lerobot's normalisation ``mode`` and
    the dataset's ``stats`` of that feature: ``1 / (std + eps)`` for MEAN_STD, ``2 / (q99 - q01)``
    for QUANTILES (lerobot's ``NormalizerProcessorStep``; a zero range counts as ``eps``).

    Example:
        >>> normalized_per_raw({"std": [0.5, 2.0]}, "MEAN_STD").tolist()
        [2.0, 0.5]
    """
    if mode == "MEAN_STD":
        return 1.0 / (torch.as_tensor(stats["std"], dtype=torch.float32) + eps)
    if mode == "QUANTILES":
        span = torch.as_tensor(stats["q99"], dtype=torch.float32) - torch.as_tensor(stats["q01"], dtype=torch.float32)
        return 2.0 / torch.where(span == 0, torch.full_like(span, eps), span)
    raise ValueError(f"normalisation mode must be MEAN_STD or QUANTILES, got {mode!r}")
