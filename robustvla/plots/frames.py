"""Frame strips: a row of rollout frames with their step numbers."""

from __future__ import annotations

import numpy as np


def frame_strip(frames, n: int = 6, steps=None, title: str | None = None, height: float = 2.2):
    """Plot ``n`` evenly spaced frames in one row; returns the matplotlib figure."""
    import matplotlib.pyplot as plt

    frames = list(frames)
    if not frames:
        raise ValueError("frame_strip needs at least one frame")
    idx = np.linspace(0, len(frames) - 1, num=min(n, len(frames))).round().astype(int)
    fig, axes = plt.subplots(1, len(idx), figsize=(height * len(idx), height + 0.4), squeeze=False)
    for ax, i in zip(axes[0], idx):
        ax.imshow(frames[i])
        ax.set_title(f"step {steps[i] if steps is not None else i}", fontsize=9)
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
