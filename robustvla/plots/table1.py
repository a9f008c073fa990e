"""Table 1 as a figure: two policies' success per perturbation, with Wilson 95% intervals."""

from __future__ import annotations

import numpy as np
import pandas as pd


def table1_figure(table: pd.DataFrame, a_label: str, b_label: str, title: str | None = None):
    """Horizontal paired bars, one row per line of :func:`robustvla.eval.table1.paired_table`
    (clean, the perturbations, the averages), grouped by modality."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    rows = table.iloc[::-1].reset_index(drop=True)  # first row on top
    y = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(7.5, 0.32 * len(rows) + 1.4))
    colors = sns.color_palette("colorblind", n_colors=2)
    h = 0.38
    for off, key, label, color in ((h / 2, "a", a_label, colors[0]), (-h / 2, "b", b_label, colors[1])):
        rate = rows[f"{key}_rate"].to_numpy(float)
        err = np.clip(np.vstack([rate - rows[f"{key}_low"], rows[f"{key}_high"] - rate]), 0.0, None)  # rounding at 0 and 1
        ax.barh(y + off, 100 * rate, height=h, color=color, label=label, xerr=100 * err, error_kw={"elinewidth": 0.8, "capsize": 2, "ecolor": "0.3"})
    ax.set_yticks(y, [f"{r.perturbation}  (n={r.episodes})" for r in rows.itertuples()], fontsize=8)
    for i, r in enumerate(rows.itertuples()):
        if r.perturbation.startswith(("average", "all ")):
            ax.get_yticklabels()[i].set_fontweight("bold")
    ax.set_xlim(0, 100)
    ax.set_xlabel("success rate (%), Wilson 95% interval")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(axis="x", alpha=0.3)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
