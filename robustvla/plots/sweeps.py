"""Success rate against noise level (the paper's Fig. 3a), with Wilson 95% bands."""

from __future__ import annotations

import pandas as pd

from robustvla.eval.stats import wilson_interval
from robustvla.perturbations import MODALITIES


def pooled_curve(rows: pd.DataFrame) -> pd.DataFrame:
    """Per ``level``: the successes and finished episodes of every task pooled, their rate and
    its Wilson 95% interval (one binomial per level, so the band narrows with the tasks pooled;
    averaging per-task bounds would give a band as wide as one task's).

    >>> pooled_curve(pd.DataFrame({"level": [0.5, 0.5], "successes": [3, 5], "episodes_done": [5, 5]})).round(3).to_dict("records")
    [{'level': 0.5, 'successes': 8, 'episodes_done': 10, 'success_rate': 0.8, 'ci_low': 0.49, 'ci_high': 0.943}]
    """
    curve = rows.groupby("level", as_index=False)[["successes", "episodes_done"]].sum().sort_values("level")
    curve["success_rate"] = curve["successes"] / curve["episodes_done"].where(curve["episodes_done"] > 0)
    bounds = [wilson_interval(int(k), int(n)) for k, n in zip(curve["successes"], curve["episodes_done"])]
    curve["ci_low"], curve["ci_high"] = [b[0] for b in bounds], [b[1] for b in bounds]
    return curve.reset_index(drop=True)


def noise_sweep_figure(df: pd.DataFrame, policies: list[str] | None = None, title: str | None = None, labels: dict | None = None):
    """One panel per modality; one line per (policy, perturbation) over ``level``.

    ``df`` is :func:`robustvla.eval.sweep.results_table` output (columns policy, name,
    modality, level, successes, episodes_done); rows of several tasks are pooled per level
    (:func:`pooled_curve`). Level-0 / clean rows are shared by every perturbation of a policy."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    labels = labels or {}
    data = df[df["level"].notna() | (df["perturbation"] == "clean")].copy()
    policies = policies or list(dict.fromkeys(data["policy"]))
    modalities = [m for m in MODALITIES if m in set(data["modality"])]
    if not modalities:
        raise ValueError("the results hold no perturbation with a level: run a sweep with levels")
    fig, axes = plt.subplots(1, len(modalities), figsize=(4.2 * len(modalities), 3.4), sharey=True, squeeze=False)
    palette = sns.color_palette("colorblind", n_colors=max(3, len(policies)))
    styles = ["-", "--", ":", "-."]
    for ax, modality in zip(axes[0], modalities):
        names = list(dict.fromkeys(data.loc[data["modality"] == modality, "name"]))
        for pi, policy in enumerate(policies):
            clean = data[(data["policy"] == policy) & (data["perturbation"] == "clean")]
            for ni, name in enumerate(names):
                rows = data[(data["policy"] == policy) & (data["name"] == name)]
                if not clean.empty:
                    rows = pd.concat([clean.assign(level=0.0, name=name), rows])
                curve = pooled_curve(rows)
                if curve.empty:
                    continue
                x = 100 * curve["level"]
                ax.plot(x, 100 * curve["success_rate"], styles[ni % len(styles)], marker="o", ms=3, color=palette[pi], label=f"{labels.get(policy, policy)}: {name.split('/')[-1]}")
                ax.fill_between(x, 100 * curve["ci_low"], 100 * curve["ci_high"], color=palette[pi], alpha=0.12, lw=0)
        ax.set_title(modality.capitalize())
        ax.set_xlabel("noise level (% of max)")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="lower left")
    axes[0][0].set_ylabel("success rate (%)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
