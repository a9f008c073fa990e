"""What BYOVLA's probe finds per backbone (robustvla.eval.byovla_probe): the regions' Delta
against the threshold, and the share of each episode's queries it edits."""

from __future__ import annotations

import numpy as np


def probe_figure(rows, threshold: float, title: str | None = None):
    """From one row per probed region: left, each policy's distribution of Delta (log scale; the
    regions at Delta exactly 0 as a bar of their own) with the sensitivity threshold; right, the
    share of edited queries in each episode (one dot per episode) with the pooled share and its
    Wilson 95% interval (queries of an episode are not independent: the dots show the spread)."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    from robustvla.eval.byovla_probe import edited_queries
    from robustvla.eval.stats import wilson_interval

    policies = list(dict.fromkeys(rows.policy))
    colors = dict(zip(policies, sns.color_palette("colorblind", n_colors=max(3, len(policies)))))
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.4), gridspec_kw={"width_ratios": [1.6, 1]})
    positive = rows.delta[rows.delta > 0]
    lo = max(float(positive.min()) if len(positive) else threshold / 10, 1e-6)
    hi = max(float(rows.delta.max()), threshold * 10)
    bins = np.geomspace(lo, hi, 40)
    for p in policies:
        d = rows.delta[rows.policy == p].to_numpy(float)
        zero = float((d == 0).mean()) if len(d) else 0.0
        weights = np.full((d > 0).sum(), 1.0 / max(len(d), 1))
        left.hist(d[d > 0], bins=bins, weights=weights, histtype="step", linewidth=1.6, color=colors[p],
                  label=f"{p}: {100 * zero:.1f}% of regions at Delta = 0")
    left.axvline(threshold, color="k", linestyle="--", linewidth=1)
    left.text(threshold, left.get_ylim()[1] * 0.5, f"threshold {threshold:g} ", fontsize=7, rotation=90, ha="right", va="center")
    left.set_xscale("log")
    left.set_xlabel("Delta of a probed region (env action units, translation)")
    left.set_ylabel("share of the policy's regions")
    left.legend(fontsize=7, loc="upper left")
    for i, p in enumerate(policies):
        per_query, share = edited_queries(rows[rows.policy == p])
        jitter = np.linspace(-0.15, 0.15, len(share)) if len(share) > 1 else np.zeros(len(share))
        right.scatter(i + jitter, 100 * share.to_numpy(float), s=14, color=colors[p], alpha=0.7, zorder=2)
        k, n = int(per_query.sum()), len(per_query)
        ci_lo, ci_hi = wilson_interval(k, n)
        mid = 100 * k / max(n, 1)
        right.errorbar([i + 0.3], [mid], yerr=[[mid - 100 * ci_lo], [100 * ci_hi - mid]], fmt="D", color="k", markersize=4, capsize=3, zorder=3)
    right.set_xticks(range(len(policies)), policies, fontsize=8)
    right.set_xlim(-0.6, len(policies) - 0.3)
    right.set_ylim(-3, 103)
    right.set_ylabel("edited queries per episode (%)")
    right.set_title("dots: episodes; diamond: all queries, Wilson 95%", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


__all__ = ["probe_figure"]
