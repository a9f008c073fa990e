"""Fig. 3c: each backbone's success on clean and per modality, with Wilson 95% intervals."""

from __future__ import annotations

import numpy as np

from robustvla.perturbations import MODALITIES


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
        ax.bar(off, np.nan_to_num(rate), width=width, color=colors[i], hatch="" if r["comparable"] else "//", label=label, alpha=0.85)
        ax.errorbar(off, rate, yerr=np.clip(np.vstack([rate - low, high - rate]), 0, None), fmt="none", ecolor="black", lw=0.7, capsize=2)
    ax.set_xticks(x, groups)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
