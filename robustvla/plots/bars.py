"""Shared pieces of the bar figures: a bar series with its 95% interval, and the success-rate axes."""

from __future__ import annotations

import numpy as np


def rate_bars(ax, x, rate, low, high, width: float, color, label: str, hatch: str = "") -> None:
    """Bars of ``rate`` (%) at ``x`` with black error bars from ``low`` to ``high`` (%); NaN draws no bar."""
    rate, low, high = (np.asarray(v, float) for v in (rate, low, high))
    ax.bar(x, np.nan_to_num(rate), width=width, color=color, hatch=hatch, label=label, alpha=0.85)
    ax.errorbar(x, rate, yerr=np.clip(np.vstack([rate - low, high - rate]), 0, None), fmt="none", ecolor="black", lw=0.7, capsize=2)


def finish_rate_axes(fig, ax, title: str | None = None, legend_size: int = 7):
    """Label ``ax`` as success rate (%) on 0-105 with a grid and a legend, title it, lay ``fig`` out."""
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=legend_size)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
