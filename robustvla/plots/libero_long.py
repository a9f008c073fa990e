"""The paper's ``fig:long``: pi0 and RobustVLA on LIBERO-long, per modality, and the paired gain."""

from __future__ import annotations

import numpy as np

from robustvla.plots.bars import finish_rate_axes, rate_bars


def long_figure(rates, gains, title: str | None = None):
    """Two panels: left, success per group (clean, then each modality pooled) and policy with
    Wilson 95% intervals (:func:`robustvla.eval.libero_long.long_rates`); right, RobustVLA minus
    the control per modality and over all perturbations on paired episodes with Newcombe's 95%
    interval, the paper's gain as a grey star (:func:`robustvla.eval.libero_long.long_gains`)."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    groups = list(dict.fromkeys(rates.group))
    policies = list(dict.fromkeys(rates.policy))
    colors = sns.color_palette("colorblind", n_colors=max(3, len(policies)))
    fig, (ax, gx) = plt.subplots(1, 2, figsize=(10, 3.4), gridspec_kw={"width_ratios": [1.4, 1]})
    x = np.arange(len(groups))
    width = 0.8 / max(1, len(policies))
    for i, policy in enumerate(policies):
        rows = rates[rates.policy == policy].set_index("group").reindex(groups)
        rate, low, high = (100 * rows[c].to_numpy(float) for c in ("rate", "low", "high"))
        rate_bars(ax, x + (i - (len(policies) - 1) / 2) * width, rate, low, high, width, colors[i], policy)
    n = rates[rates.policy == policies[0]].set_index("group").reindex(groups).episodes
    ax.set_xticks(x, [f"{g}\n(n={int(k)})" for g, k in zip(groups, n)], fontsize=8)
    finish_rate_axes(fig, ax, None)
    y = np.arange(len(gains))[::-1]
    done = gains.pairs.to_numpy() > 0
    d, lo, hi = (100 * gains[c].to_numpy(float) for c in ("diff", "low", "high"))
    gx.errorbar(d[done], y[done], xerr=np.clip(np.vstack([d - lo, hi - d])[:, done], 0, None), fmt="o", color=colors[min(1, len(colors) - 1)], capsize=3, label="here")
    gx.plot(gains.paper.to_numpy(float), y, marker="*", color="grey", ms=10, ls="none", label="paper (10 tasks)")
    gx.axvline(0, color="black", lw=0.8)
    gx.set_yticks(y, [f"{m}\n(n={int(k)})" for m, k in zip(gains.modality, gains.pairs)], fontsize=8)
    gx.set_xlabel(f"{policies[-1]} - {policies[0]} (points, paired 95% CI)")
    gx.grid(axis="x", alpha=0.3)
    gx.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
