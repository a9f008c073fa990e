"""Training dynamics (the paper's Fig. 12 loss curves, the UCB arm-pull shares and every arm's
loss gap over training), drawn from metric tables it is given
(:func:`robustvla.robust.history.metric_history`)."""

from __future__ import annotations

import pandas as pd

ARM_GAP_PREFIX = "arm_gap/"


def training_dynamics_figure(histories: dict[str, pd.DataFrame], smooth: int = 1):
    """Left: component losses (clean, out, in) per method; middle: arm-pull shares of the first
    method that logs ``pulls_*`` counters (stacked area over training steps); right: the raw loss
    gap of every arm (``arm_gap/<arm>``: the loss under the arm minus the clean loss, eq. 7) of
    the first method that logs them, pulled or not."""
    import matplotlib.pyplot as plt  # heavy (seconds with seaborn): only when a figure is drawn
    import seaborn as sns

    fig, (ax_loss, ax_arms, ax_gaps) = plt.subplots(1, 3, figsize=(16, 3.6))
    palette = sns.color_palette("colorblind", n_colors=max(3, len(histories)))
    for color, (method, h) in zip(palette, histories.items()):
        for col, style in (("clean", "-"), ("out", "--"), ("in", ":"), ("flow_matching", "-")):
            if col in h:
                y = h[col].rolling(smooth, min_periods=1).mean()
                ax_loss.plot(y.index, y.values, style, color=color, label=f"{method}: {col}")
    ax_loss.set_xlabel("training step")
    ax_loss.set_ylabel("flow-matching loss")
    ax_loss.set_yscale("log")
    ax_loss.grid(alpha=0.3)
    ax_loss.legend(fontsize=7)
    ax_loss.set_title("component losses")
    _arm_shares(ax_arms, histories)
    arm_gap_axes(ax_gaps, histories)
    fig.tight_layout()
    return fig


def _arm_shares(ax, histories: dict[str, pd.DataFrame]) -> None:
    for method, h in histories.items():
        pulls = h[[c for c in h.columns if c.startswith("pulls_")]].ffill().fillna(0)
        if pulls.empty:
            continue
        share = pulls.div(pulls.sum(axis=1).where(lambda s: s > 0), axis=0).fillna(0)
        ax.stackplot(share.index, share.T.values, labels=[c[len("pulls_"):] for c in share.columns], alpha=0.85)
        ax.set_title(f"UCB arm-pull shares ({method})")
        ax.legend(fontsize=6, loc="upper left", ncol=2)
        break
    else:
        ax.text(0.5, 0.5, "no method with UCB arms", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("training step")
    ax.set_ylabel("share of pulls so far")
    ax.set_ylim(0, 1)


def arm_gap_axes(ax, histories: dict[str, pd.DataFrame]) -> None:
    """Each arm's raw loss gap over training (one line per arm) of the first method that has them."""
    import seaborn as sns  # heavy: only when a figure is drawn

    for method, h in histories.items():
        gaps = h[[c for c in h.columns if c.startswith(ARM_GAP_PREFIX)]].dropna(how="all")
        if gaps.empty:
            continue
        palette = sns.color_palette("tab10", n_colors=len(gaps.columns))
        for color, col in zip(palette, gaps.columns):
            ax.plot(gaps.index, gaps[col].values, "o-", ms=2.5, color=color, label=col.removeprefix(ARM_GAP_PREFIX))
        ax.axhline(0, color="0.5", lw=0.8)
        ax.set_title(f"loss gap of every arm ({method}, no PGD)")
        ax.legend(fontsize=6, loc="upper right", ncol=2)
        break
    else:
        ax.text(0.5, 0.5, "no per-arm gaps logged", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("training step")
    ax.set_ylabel("L(arm) - L_clean")
    ax.grid(alpha=0.3)
