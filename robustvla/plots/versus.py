"""Fig. 3b: two policies' success per perturbation, paired, with Wilson 95% intervals."""

from __future__ import annotations

import numpy as np

from robustvla.plots.bars import finish_rate_axes


def versus_figure(table, a: str, b: str, title: str | None = None):
    """Grouped bars from a paired table (:func:`robustvla.eval.table1.paired_table_from_episodes`):
    per row (clean, the perturbations, the modality averages), ``a`` and ``b`` side by side."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    rows = table[~table.perturbation.str.startswith("all ")]
    x = np.arange(len(rows))
    ca, cb = sns.color_palette("colorblind", 2)
    fig, ax = plt.subplots(figsize=(max(8, 0.45 * len(rows) + 2), 3.6))
    for off, (who, col, key) in zip((-0.2, 0.2), ((a, ca, "a"), (b, cb, "b"))):
        rate = 100 * rows[f"{key}_rate"].to_numpy(float)
        err = np.clip(np.vstack([rate - 100 * rows[f"{key}_low"].to_numpy(float), 100 * rows[f"{key}_high"].to_numpy(float) - rate]), 0, None)
        ax.bar(x + off, rate, width=0.4, color=col, label=who)
        ax.errorbar(x + off, rate, yerr=err, fmt="none", ecolor="black", lw=0.7, capsize=1.5)
    labels = [p.replace("average ", "avg ").split("/")[-1] for p in rows.perturbation]
    ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=7)
    return finish_rate_axes(fig, ax, title, legend_size=8)
