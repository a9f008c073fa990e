"""Fig. 5: the FR5 twin's success per noise modality and policy, all tasks pooled, with Wilson 95% intervals."""

from __future__ import annotations

import numpy as np

from robustvla.plots.bars import finish_rate_axes, rate_bars


def fr5_figure(stats, title: str | None = None):
    """Grouped bars from :func:`robustvla.eval.fr5_eval.fr5_statistics` (its ``task == "all"`` rows):
    one group per modality (clean first), one bar per policy, trials under each group."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    pooled = stats[stats.task == "all"]
    groups = list(dict.fromkeys(pooled.modality))
    policies = list(dict.fromkeys(pooled.policy))
    colors = sns.color_palette("colorblind", n_colors=max(3, len(policies)))
    x = np.arange(len(groups))
    width = 0.8 / max(1, len(policies))
    fig, ax = plt.subplots(figsize=(7.0, 3.4))
    for i, policy in enumerate(policies):
        rows = pooled[pooled.policy == policy].set_index("modality").reindex(groups)
        rate, low, high = (100 * rows[c].to_numpy(float) for c in ("rate", "ci_low", "ci_high"))
        off = x + (i - (len(policies) - 1) / 2) * width
        rate_bars(ax, off, rate, low, high, width, colors[i], policy)
    trials = pooled[pooled.policy == policies[0]].set_index("modality").reindex(groups).trials
    ax.set_xticks(x, [f"{g}\n(n={int(n)})" for g, n in zip(groups, trials)])
    return finish_rate_axes(fig, ax, title)
