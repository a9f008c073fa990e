"""Fig. 4c: success under mixed input + output perturbations, and each policy's paired gain."""

from __future__ import annotations

import numpy as np


def mixed_figure(stats, control: str = "pi0", paper_gain: float | None = None, title: str | None = None):
    """Two panels from :func:`robustvla.eval.mixed.mixed_statistics`: left, each policy's success
    rate with its Wilson 95% interval; right, each policy minus ``control`` on paired episodes with
    Newcombe's 95% interval (the paper's RobustVLA gain as a mark when given)."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    colors = dict(zip(stats.policy, sns.color_palette("colorblind", n_colors=max(len(stats), 3))))
    fig, (ax, fx) = plt.subplots(1, 2, figsize=(9, 3.2), gridspec_kw={"width_ratios": [1, 1.2]})
    x = np.arange(len(stats))
    rate = 100 * stats.success.to_numpy(float)
    err = np.clip(np.vstack([rate - 100 * stats.ci_low.to_numpy(float), 100 * stats.ci_high.to_numpy(float) - rate]), 0, None)
    ax.bar(x, rate, color=[colors[p] for p in stats.policy], alpha=0.8)
    ax.errorbar(x, rate, yerr=err, fmt="none", ecolor="black", lw=1, capsize=3)
    ax.set_xticks(x, [f"{p}\n(n={n})" for p, n in zip(stats.policy, stats.episodes)], fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    others = stats[stats.policy != control]
    y = np.arange(len(others))[::-1]
    for yi, r in zip(y, others.itertuples()):
        fx.errorbar([100 * r.gain], [yi], xerr=[[100 * (r.gain - r.gain_low)], [100 * (r.gain_high - r.gain)]], fmt="o", color=colors[r.policy], capsize=3)
        fx.annotate(f"t-test p={r.t_test_p:.2g}, McNemar p={r.mcnemar_p:.2g}", (100 * r.gain, yi), xytext=(0, 7), textcoords="offset points", ha="center", fontsize=7)
        if paper_gain is not None and r.policy == "RobustVLA":
            fx.plot([paper_gain], [yi], marker="*", color="grey", ms=10, ls="none", label=f"paper: {paper_gain:+.1f}")
    fx.axvline(0, color="black", lw=0.8)
    fx.set_yticks(y, [f"{p} - {control}" for p in others.policy], fontsize=8)
    fx.set_ylim(-0.7, max(len(others) - 0.3, 0.7))
    fx.set_xlabel("paired difference (points, 95% CI)")
    fx.grid(axis="x", alpha=0.3)
    if paper_gain is not None and "RobustVLA" in set(others.policy):
        fx.legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
