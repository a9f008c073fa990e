"""Table 1 as a figure: every column's success per row with Wilson 95% intervals, and a forest
plot of the paired differences from pi0 (and seed to seed) with Newcombe 95% intervals."""

from __future__ import annotations

import numpy as np


def table1_figure(stats, title: str | None = None):
    """Two panels from :class:`robustvla.eval.table1_stats.Table1Statistics`: left, one line per
    table row (clean, the perturbations, the averages) with a dot and interval per column; right,
    the paired differences over all perturbations, the unseen ones and clean, each column minus
    the control, then each second training seed minus its first (the seed spread)."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    rates = stats.rates
    rows = list(dict.fromkeys(rates.row))[::-1]  # first row on top
    cols = stats.columns
    colors = dict(zip(cols, sns.color_palette("colorblind", n_colors=max(len(cols), 1))))
    fig, (ax, fx) = plt.subplots(1, 2, figsize=(13, 0.3 * len(rows) + 1.8), gridspec_kw={"width_ratios": [1.25, 1]})
    step = 0.8 / max(len(cols), 1)
    for j, col in enumerate(cols):
        sel = rates[rates.policy == col].set_index("row").reindex(rows)
        y = np.arange(len(rows)) + 0.4 - step * (j + 0.5)
        rate = sel.rate.to_numpy(float)
        err = np.clip(np.vstack([rate - sel.low.to_numpy(float), sel.high.to_numpy(float) - rate]), 0.0, None)
        ax.errorbar(100 * rate, y, xerr=100 * err, fmt="o", ms=3, lw=0.8, capsize=1.5, color=colors[col], label=col)
    ax.set_yticks(np.arange(len(rows)), rows, fontsize=7)
    for i, row in enumerate(rows):
        if not (rates[rates.row == row].kind == "row").all():
            ax.get_yticklabels()[i].set_fontweight("bold")
    ax.set_xlim(-2, 102)
    ax.set_xlabel("success rate (%), Wilson 95% interval")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=7, ncol=min(len(cols), 5), frameon=False)

    v = stats.versus_control
    forest = [(f"{r.b} - {r.a}: {r.row}", r) for r in v[v.kind.isin(["all", "unseen"]) | (v.row == "clean")].itertuples()]
    forest += [(f"{r.b} - {r.a}: {r.row}", r) for r in stats.seeds[stats.seeds.kind == "all"].itertuples()]
    forest = [f for f in forest if f[1].pairs][::-1]
    for i, (_, r) in enumerate(forest):
        color = "0.4" if "(seed " in r.b else colors.get(r.b, "0.4")
        fx.errorbar([100 * r.diff], [i], xerr=[[100 * (r.diff - r.low)], [100 * (r.high - r.diff)]], fmt="s" if r.kind == "all" else "o", ms=4, lw=1, capsize=2, color=color)
    spread = stats.seed_spread()
    if not np.isnan(spread):
        fx.axvspan(-100 * spread, 100 * spread, color="0.85", zorder=0, label="seed spread")
        fx.legend(loc="lower right", fontsize=7)
    fx.axvline(0, color="0.3", lw=0.8)
    fx.set_yticks(np.arange(len(forest)), [f[0] for f in forest], fontsize=7)
    fx.set_xlabel("paired difference (pts), Newcombe 95% interval")
    fx.grid(axis="x", alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
