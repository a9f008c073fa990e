"""``tab:ucb_ablation`` as a figure: each model's success per row with its Wilson 95% interval,
the paper's value as a marker."""

from __future__ import annotations

import numpy as np

from robustvla.plots.bars import finish_rate_axes, rate_bars


def ucb_ablation_figure(success, paper_value, title: str | None = None):
    """Grouped bars from :func:`robustvla.eval.ucb_ablation.ucb_success_table` (one group per row,
    one bar per model); ``paper_value(model, row)`` gives the paper's success (%) or None."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    rows = list(dict.fromkeys(success.row))
    policies = list(dict.fromkeys(success.policy))
    x = np.arange(len(rows))
    width = 0.8 / max(1, len(policies))
    colors = sns.color_palette("colorblind", n_colors=max(3, len(policies)))
    fig, ax = plt.subplots(figsize=(10, 3.6))
    marked = False  # the paper's markers enter the legend once
    for i, p in enumerate(policies):
        mine = success[success.policy == p].set_index("row").reindex(rows)
        off = x + (i - (len(policies) - 1) / 2) * width
        rate_bars(ax, off, 100 * mine.success, 100 * mine.ci_low, 100 * mine.ci_high, width, colors[i], p)
        paper = [paper_value(p, r) for r in rows]
        if any(v is not None for v in paper):
            ax.plot(off, [np.nan if v is None else v for v in paper], "_", color="black", markersize=10, mew=2, label=None if marked else "the paper")
            marked = True
    ax.set_xticks(x, [r.removeprefix("observation/") for r in rows], fontsize=8)
    return finish_rate_axes(fig, ax, title)
