"""Training dynamics (the paper's Fig. 12 loss curves, plus UCB arm-pull shares over training)."""

from __future__ import annotations

import pandas as pd


def metric_history(run_id: str, prefix: str = "train/") -> pd.DataFrame:
    """Every ``prefix*`` metric of an MLflow run as a wide table indexed by step."""
    import mlflow

    client = mlflow.MlflowClient()
    keys = [k for k in client.get_run(run_id).data.metrics if k.startswith(prefix)]
    frames = []
    for k in keys:
        hist = client.get_metric_history(run_id, k)
        frames.append(pd.Series({m.step: m.value for m in hist}, name=k[len(prefix):]))
    return pd.concat(frames, axis=1).sort_index() if frames else pd.DataFrame()


def training_dynamics_figure(histories: dict[str, pd.DataFrame], smooth: int = 1):
    """Left: component losses (clean, out, in) per method; right: arm-pull shares of the first
    method that logs ``pulls_*`` counters (stacked area over training steps)."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, (ax_loss, ax_arms) = plt.subplots(1, 2, figsize=(11, 3.6))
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
    shown = False
    for method, h in histories.items():
        pulls = h[[c for c in h.columns if c.startswith("pulls_")]].ffill().fillna(0)
        if pulls.empty:
            continue
        share = pulls.div(pulls.sum(axis=1).where(lambda s: s > 0), axis=0).fillna(0)
        ax_arms.stackplot(share.index, share.T.values, labels=[c[len("pulls_"):] for c in share.columns], alpha=0.85)
        ax_arms.set_title(f"UCB arm-pull shares ({method})")
        shown = True
        break
    if not shown:
        ax_arms.text(0.5, 0.5, "no method with UCB arms", ha="center", va="center", transform=ax_arms.transAxes)
    ax_arms.set_xlabel("training step")
    ax_arms.set_ylabel("share of pulls so far")
    ax_arms.set_ylim(0, 1)
    ax_arms.legend(fontsize=6, loc="upper left", ncol=2)
    fig.tight_layout()
    return fig
