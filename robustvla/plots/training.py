"""Training dynamics (the paper's Fig. 12 loss curves, the UCB arm-pull shares and every arm's
loss gap over training), drawn from metric tables it is given
(:func:`robustvla.robust.history.metric_history`).

Histories are keyed ``<method>_seed<seed>`` (:mod:`robustvla.robust.dynamics`) or by a bare
method name. Runs of one method are drawn as their mean with the range over seeds as a band."""

from __future__ import annotations

import re

import pandas as pd

ARM_GAP_PREFIX = "arm_gap/"
_SEED_SUFFIX = re.compile(r"_seed(\d+)$")


def method_of(key: str) -> str:
    """``robustvla_seed1`` -> ``robustvla``; a key without a seed is its own method."""
    return _SEED_SUFFIX.sub("", key)


def by_method(histories: dict[str, pd.DataFrame]) -> dict[str, list[pd.DataFrame]]:
    """{method: its runs' histories} in first-seen order (``robustvla_seed1`` is a ``robustvla`` run)."""
    groups: dict[str, list[pd.DataFrame]] = {}
    for key, h in histories.items():
        groups.setdefault(method_of(key), []).append(h)
    return groups


def seed_band(series: list[pd.Series]) -> tuple[pd.Series, pd.Series, pd.Series]:
    """(mean, min, max) over runs, step by step, on the steps every run logged."""
    table = pd.concat(series, axis=1, join="inner")
    return table.mean(axis=1), table.min(axis=1), table.max(axis=1)


def _draw(ax, series: list[pd.Series], label: str, color, style: str = "-", **kw) -> None:
    mean, lo, hi = seed_band(series)
    n = len(series)
    ax.plot(mean.index, mean.values, style, color=color, label=label if n == 1 else f"{label} (mean of {n} seeds)", **kw)
    if n > 1:
        ax.fill_between(mean.index, lo.values, hi.values, color=color, alpha=0.2, lw=0)


def training_dynamics_figure(histories: dict[str, pd.DataFrame], smooth: int = 1):
    """Left: component losses (clean, out, in) per method; middle: arm-pull shares of the first
    method that logs ``pulls_*`` counters (stacked area over training steps, the mean over its
    seeds); right: the raw loss gap of every arm (``arm_gap/<arm>``: the loss under the arm minus
    the clean loss, eq. 7) of the first method that logs them, pulled or not. A method with
    several seeds is drawn as the mean with the seeds' range as a band."""
    import matplotlib.pyplot as plt  # heavy (seconds with seaborn): only when a figure is drawn
    import seaborn as sns

    groups = by_method(histories)
    fig, (ax_loss, ax_arms, ax_gaps) = plt.subplots(1, 3, figsize=(16, 3.6))
    palette = sns.color_palette("colorblind", n_colors=max(3, len(groups)))
    for color, (method, runs) in zip(palette, groups.items()):
        for col, style in (("clean", "-"), ("out", "--"), ("in", ":"), ("flow_matching", "-")):
            series = [h[col].rolling(smooth, min_periods=1).mean() for h in runs if col in h]
            if series:
                _draw(ax_loss, series, f"{method}: {col}", color, style)
    ax_loss.set_xlabel("training step")
    ax_loss.set_ylabel("flow-matching loss")
    ax_loss.set_yscale("log")
    ax_loss.grid(alpha=0.3)
    ax_loss.legend(fontsize=7)
    ax_loss.set_title("component losses")
    _arm_shares(ax_arms, groups)
    arm_gap_axes(ax_gaps, histories)
    fig.tight_layout()
    return fig


def _arm_shares(ax, groups: dict[str, list[pd.DataFrame]]) -> None:
    for method, runs in groups.items():
        shares = []
        for h in runs:
            pulls = h[[c for c in h.columns if c.startswith("pulls_")]].ffill().fillna(0)
            if not pulls.empty:
                shares.append(pulls.div(pulls.sum(axis=1).where(lambda s: s > 0), axis=0).fillna(0))
        if not shares:
            continue
        share = (sum(shares) / len(shares)).dropna(how="all")  # steps every seed logged
        ax.stackplot(share.index, share.T.values, labels=[c[len("pulls_"):] for c in share.columns], alpha=0.85)
        ax.set_title(f"UCB arm-pull shares ({method}{f', mean of {len(shares)} seeds' if len(shares) > 1 else ''})")
        ax.legend(fontsize=6, loc="upper left", ncol=2)
        break
    else:
        ax.text(0.5, 0.5, "no method with UCB arms", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("training step")
    ax.set_ylabel("share of pulls so far")
    ax.set_ylim(0, 1)


def arm_gap_axes(ax, histories: dict[str, pd.DataFrame]) -> None:
    """Each arm's raw loss gap over training (one line per arm, the mean over seeds with their
    range as a band) of the first method that has them."""
    import seaborn as sns  # heavy: only when a figure is drawn

    for method, runs in by_method(histories).items():
        gaps = [h[[c for c in h.columns if c.startswith(ARM_GAP_PREFIX)]].dropna(how="all") for h in runs]
        gaps = [g for g in gaps if not g.empty]
        if not gaps:
            continue
        arms = list(dict.fromkeys(c for g in gaps for c in g.columns))
        palette = sns.color_palette("tab10", n_colors=len(arms))
        for color, col in zip(palette, arms):
            mean, lo, hi = seed_band([g[col] for g in gaps if col in g])
            ax.plot(mean.index, mean.values, "o-", ms=2.5, color=color, label=col.removeprefix(ARM_GAP_PREFIX))
            if len(gaps) > 1:
                ax.fill_between(mean.index, lo.values, hi.values, color=color, alpha=0.15, lw=0)
        ax.axhline(0, color="0.5", lw=0.8)
        ax.set_title(f"arm loss gaps ({method}{f', mean of {len(gaps)} seeds' if len(gaps) > 1 else ''}, no PGD)")
        ax.legend(fontsize=6, loc="upper right", ncol=2)
        break
    else:
        ax.text(0.5, 0.5, "no per-arm gaps logged", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("training step")
    ax.set_ylabel("L(arm) - L_clean")
    ax.grid(alpha=0.3)
