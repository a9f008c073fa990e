"""Fig. 4b: inference time per query and per episode, and BYOVLA's time split."""

from __future__ import annotations

import textwrap

import numpy as np


def _tick(label: str) -> str:
    return "\n".join(textwrap.wrap(label, 14))


def inference_speed_figure(report: dict, title: str | None = None):
    """From :func:`robustvla.eval.inference_speed.measure_inference_speed`'s report: per-query
    seconds of every policy (box plots, log scale, with the BYOVLA / policy median ratio), BYOVLA's
    per-query split, and the per-episode seconds of fixed-length episodes when measured."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    raw = report["raw_query_seconds"]
    labels = list(raw)
    colors = sns.color_palette("colorblind", n_colors=max(3, len(labels)))
    episodes = report.get("episodes")
    fig, axes = plt.subplots(1, 3 if episodes else 2, figsize=(12 if episodes else 8.5, 3.4))
    ax = axes[0]
    box = ax.boxplot([raw[k] for k in labels], tick_labels=[_tick(k) for k in labels], patch_artist=True, widths=0.5)
    for patch, c in zip(box["boxes"], colors):
        patch.set_facecolor(c)
        patch.set_alpha(0.7)
    ax.set_yscale("log")
    ax.set_ylabel("seconds per query")
    ratios = "\n".join(f"{v['median']:.2g}x {k}" for k, v in report["ratio_per_query"].items())
    ax.set_title(f"BYOVLA / policy per query:\n{ratios}", fontsize=7)
    ax.tick_params(axis="x", labelsize=7)
    split = report["byovla_split_seconds"]
    parts = list(split)
    bottom = 0.0
    for part, c in zip(parts, sns.color_palette("pastel", n_colors=len(parts))):
        v = split[part]["median"]
        axes[1].bar([0], [v], bottom=bottom, color=c, label=f"{part}: {v:.3f} s")
        bottom += v
    axes[1].set_xticks([0], [report["byovla_label"]], fontsize=7)
    axes[1].set_ylabel("median seconds per query")
    axes[1].legend(fontsize=7)
    f = report["byovla_forward_passes_per_query"]
    axes[1].set_title(f"forward passes per query: median {f['median']:.0f}", fontsize=7)
    if episodes:
        secs = episodes["policy_seconds"]
        x = np.arange(len(secs))
        med = np.array([v["median"] for v in secs.values()])
        err = np.vstack([med - [v["q25"] for v in secs.values()], [v["q75"] for v in secs.values()] - med])
        axes[2].bar(x, med, color=colors[: len(secs)], alpha=0.8)
        axes[2].errorbar(x, med, yerr=np.clip(err, 0, None), fmt="none", ecolor="black", capsize=3)
        axes[2].set_xticks(x, [_tick(k) for k in secs], fontsize=7)
        axes[2].set_ylabel(f"policy seconds per {episodes['episode_steps']}-step episode")
        axes[2].set_title("\n".join(f"BYOVLA / {k}: {v['median']:.2g}x" for k, v in episodes["ratio"].items()), fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig
