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


def fr5_scaling_figure(stats, title: str | None = None):
    """Fig. 6 from :func:`robustvla.eval.fr5_scaling.scaling_statistics`: success under the
    perturbations (solid, Wilson 95% band) and on clean (dotted) against the number of demos, one
    colour per policy."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    columns = list(dict.fromkeys(stats.column))
    colors = sns.color_palette("colorblind", n_colors=max(3, len(columns)))
    fig, ax = plt.subplots(figsize=(5.0, 3.4))
    for color, col in zip(colors, columns):
        for kind, style in (("perturbed", "o-"), ("clean", "s:")):
            rows = stats[(stats.column == col) & (stats.kind == kind)].sort_values("demos")
            x = rows.demos.to_numpy(float)
            ax.plot(x, 100 * rows.rate, style, color=color, ms=4, label=f"{col}: {kind}")
            if kind == "perturbed":
                ax.fill_between(x, 100 * rows.ci_low, 100 * rows.ci_high, color=color, alpha=0.15, lw=0)
    demos = sorted(set(stats.demos))
    ax.set_xscale("log", base=2)
    ax.set_xticks(demos, [str(d) for d in demos])
    ax.set_xlabel("demonstrations of the task")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
