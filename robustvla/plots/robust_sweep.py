"""The paper's ``fig:noise_level_robustness``: two policies' success against noise level, and the paired gain."""

from __future__ import annotations

import numpy as np


def robust_sweep_figure(gains, control: str = "pi0", treated: str = "RobustVLA", title: str | None = None):
    """One column per perturbation from :func:`robustvla.eval.robust_sweep.paired_gains`: on top
    each policy's success against the level (tasks pooled, Wilson 95% bands), below the paired
    gain with Newcombe's 95% interval and the paper's endpoint gains as stars."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    names = list(dict.fromkeys(gains.perturbation))
    if not names:
        raise ValueError("no paired episodes to draw: run the sweep first")
    fig, axes = plt.subplots(2, len(names), figsize=(4.4 * len(names), 5.4), squeeze=False, sharex="col", gridspec_kw={"height_ratios": [1.3, 1]})
    colors = dict(zip((control, treated), sns.color_palette("colorblind", 2)))
    for col, name in enumerate(names):
        g = gains[gains.perturbation == name].sort_values("level")
        x = 100 * g.level.to_numpy(float)
        top, bottom = axes[0][col], axes[1][col]
        for who, key in ((control, "control"), (treated, "treated")):
            top.plot(x, 100 * g[f"{key}_rate"], marker="o", ms=3, color=colors[who], label=who)
            top.fill_between(x, 100 * g[f"{key}_low"], 100 * g[f"{key}_high"], color=colors[who], alpha=0.15, lw=0)
        top.set_title(name)
        top.set_ylim(-2, 102)
        top.grid(alpha=0.3)
        top.legend(fontsize=7, loc="lower left")
        gain = 100 * g.gain.to_numpy(float)
        err = np.clip(np.vstack([gain - 100 * g.gain_low.to_numpy(float), 100 * g.gain_high.to_numpy(float) - gain]), 0, None)
        bottom.errorbar(x, gain, yerr=err, fmt="o-", ms=3, color=colors[treated], capsize=3, label=f"{treated} - {control}")
        paper = g[np.isfinite(g.paper_gain.to_numpy(float))]
        if not paper.empty:
            bottom.plot(100 * paper.level, 100 * paper.paper_gain, "*", color="grey", ms=9, label="paper")
        bottom.axhline(0, color="black", lw=0.8)
        bottom.set_xlabel("noise level (% of max; 0 = clean)")
        bottom.grid(alpha=0.3)
        bottom.legend(fontsize=7, loc="upper left")
    axes[0][0].set_ylabel("success rate (%)")
    axes[1][0].set_ylabel("paired gain (points, 95% CI)")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
