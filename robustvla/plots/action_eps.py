"""``fig:loss_success``: held-out adversarial loss against action-row success, one point per model."""

from __future__ import annotations

import numpy as np


def loss_success_figure(points, corr: dict, title: str | None = None):
    """Each model at (its held-out adversarial loss +- SE, its action-average success with the
    Wilson 95% interval), the least-squares line, and r with its bootstrap interval in the legend."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, ax = plt.subplots(figsize=(7.6, 3.8))
    colors = sns.color_palette("colorblind", n_colors=max(3, len(points)))
    for c, r in zip(colors, points.itertuples()):
        yerr = [[100 * (r.success - r.ci_low)], [100 * (r.ci_high - r.success)]]
        ax.errorbar([r.loss], [100 * r.success], xerr=[[r.loss_se], [r.loss_se]], yerr=yerr, fmt="o", color=c, capsize=3, label=r.policy)
    if np.isfinite(corr.get("r", np.nan)):
        xs = np.linspace(points.loss.min(), points.loss.max(), 20)
        ax.plot(xs, 100 * (corr["slope"] * xs + corr["intercept"]), "--", color="grey",
                label=f"fit: r = {corr['r']:+.2f} [{corr['r_low']:+.2f}, {corr['r_high']:+.2f}], p = {corr['p_value']:.2g}, {corr['points']} points")
    ax.set_xlabel("held-out adversarial flow-matching loss (eq. 4, +- SE)")
    ax.set_ylabel("action-row success (%, 95% CI)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)  # beside the axes: never over a point
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
