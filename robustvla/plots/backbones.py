"""Fig. 3c: each backbone's success on clean and per modality, with Wilson 95% intervals."""

from __future__ import annotations

import numpy as np

from robustvla.perturbations import MODALITIES
from robustvla.plots.bars import finish_rate_axes, rate_bars


def backbones_figure(summary, title: str | None = None):
    """Grouped bars from :func:`robustvla.eval.backbones.backbone_summary`: per group (clean and
    the four modalities) one bar per backbone; a backbone that is not comparable is hatched."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    groups = ["clean", *MODALITIES]
    x = np.arange(len(groups))
    width = 0.8 / max(1, len(summary))
    colors = sns.color_palette("colorblind", n_colors=max(3, len(summary)))
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    for i, r in enumerate(summary.to_dict("records")):
        rate = np.array([r["clean"], *(r[m] for m in MODALITIES)], float) * 100
        low = np.array([r["clean_low"], *(r[f"{m}_low"] for m in MODALITIES)], float) * 100
        high = np.array([r["clean_high"], *(r[f"{m}_high"] for m in MODALITIES)], float) * 100
        off = x + (i - (len(summary) - 1) / 2) * width
        label = r["policy"] + ("" if r["comparable"] else " (not comparable)")
        rate_bars(ax, off, rate, low, high, width, colors[i], label, hatch="" if r["comparable"] else "//")
    ax.set_xticks(x, groups)
    return finish_rate_axes(fig, ax, title)
