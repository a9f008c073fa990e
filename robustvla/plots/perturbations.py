"""The paper's Fig. 2: the 17 perturbations across the four modalities, on LIBERO.

Data come from :mod:`robustvla.figures.perturbation_examples` (``example_frames``,
``example_actions``, ``example_instructions``); these helpers only draw them.

Example:
    >>> import numpy as np
    >>> from robustvla.figures.perturbation_examples import example_actions, smooth_actions
    >>> clean = smooth_actions(60, seed=0)
    >>> fig = action_traces(clean, example_actions(clean, seed=0))
    >>> len(fig.axes)
    5
    >>> print(instruction_table([{"original": "pick up the bowl", "instruction/lexical": "grab the bowl"}]).splitlines()[2])
    | 1 | Original | pick up the bowl |
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence

import numpy as np

from robustvla import perturbations as P

#: panel titles in the paper's words
TITLES = {
    "clean": "Clean",
    "action/uniform": "Uniform noise",
    "action/gaussian": "Gaussian noise",
    "action/bias": "Action bias",
    "action/flip": "Random flips",
    "action/spike": "Sudden spikes",
    "observation/gaussian": "Gaussian noise",
    "observation/dead_pixel": "Dead pixel",
    "observation/motion_blur": "Motion blur",
    "observation/color_jitter": "Color jitter",
    "observation/rotation": "Image rotation",
    "observation/shift": "Image shift",
    "environment/external_force": "External force",
    "environment/irrelevant_objects": "Irrelevant objects",
    "environment/lighting": "Lighting variation",
    "instruction/lexical": "Lexical transform",
    "instruction/syntactic": "Syntactic transform",
    "instruction/adversarial": "Adversarial prompt",
    "original": "Original",
}
MODALITY_COLORS = {"observation": "#4C72B0", "environment": "#55A868", "action": "#C44E52", "instruction": "#8172B2"}
ACTION_DIMS = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")


def title(name: str) -> str:
    return TITLES.get(name, name)


def _image_panel(ax, img, name, note=None, color=None):
    ax.imshow(img)
    ax.set_xticks([])
    ax.set_yticks([])
    for side in ax.spines.values():
        side.set_edgecolor(color or "0.6")
        side.set_linewidth(2 if color else 0.8)
    ax.set_title(title(name), fontsize=9)
    if note:
        ax.set_xlabel("\n".join(textwrap.wrap(note, 26)), fontsize=6.5)


def _force_arrow(ax, arrow):
    """The push: a ring where the end effector was before it, an arrow along the force."""
    (r0, c0), (r1, c1) = arrow
    ax.annotate("", xy=(c1, r1), xytext=(c0, r0), arrowprops=dict(arrowstyle="-|>", color="#C44E52", lw=2))
    ax.plot([c0], [r0], "o", mfc="none", mec="#C44E52", ms=7, mew=1.5)
    ax.text(c1 + 2, r1, "F", color="#C44E52", fontsize=9, fontweight="bold", va="center")


def image_panels(axes, frames: Mapping[str, np.ndarray], names: Sequence[str], notes: Mapping[str, str] | None = None,
                 force_arrow=None):
    """Fill ``axes`` with ``frames[name]`` for each of ``names`` (titles in the paper's words);
    ``force_arrow`` ((row, col) from, to) is drawn on the external-force panel."""
    notes = notes or {}
    for ax, name in zip(axes, names):
        modality = name.split("/")[0] if "/" in name else None
        _image_panel(ax, frames[name], name, notes.get(name), MODALITY_COLORS.get(modality))
        if name == "environment/external_force" and force_arrow is not None:
            _force_arrow(ax, force_arrow)
    for ax in list(axes)[len(names):]:
        ax.axis("off")


def image_overview(examples, size: float = 1.9):
    """Two rows on one LIBERO frame: clean + the 6 observation perturbations, clean + the 3
    environment perturbations (``examples``: :class:`robustvla.figures.perturbation_examples.ExampleFrames`)."""
    import matplotlib.pyplot as plt

    frames, notes = examples.frames, examples.notes
    obs = ["clean"] + P.names("observation")
    env = ["clean"] + P.names("environment")
    fig, axes = plt.subplots(2, len(obs), figsize=(size * len(obs), 2 * size + 1.2), squeeze=False)
    image_panels(axes[0], frames, obs, notes)
    image_panels(axes[1], frames, env, notes, examples.force_arrow)
    axes[0][0].set_ylabel("observation", fontsize=10, color=MODALITY_COLORS["observation"])
    axes[1][0].set_ylabel("environment", fontsize=10, color=MODALITY_COLORS["environment"])
    fig.tight_layout()
    return fig


def action_panels(axes, clean: np.ndarray, perturbed: Mapping[str, np.ndarray], dim: int = 0):
    """One panel per action perturbation: the clean and the executed (perturbed, clipped)
    value of action dimension ``dim`` over the steps."""
    steps = np.arange(len(clean))
    for ax, (name, seq) in zip(axes, perturbed.items()):
        ax.plot(steps, clean[:, dim], color="0.35", lw=1.4, label="clean")
        ax.plot(steps, seq[:, dim], color=MODALITY_COLORS["action"], lw=1.0, alpha=0.9, label="perturbed")
        ax.set_ylim(-1.1, 1.1)
        ax.set_title(title(name), fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel(f"action {ACTION_DIMS[dim] if dim < len(ACTION_DIMS) else dim}", fontsize=8)
    axes[0].legend(fontsize=7, loc="lower left", frameon=False)


def action_traces(clean: np.ndarray, perturbed: Mapping[str, np.ndarray], dim: int = 0, size: float = 2.2):
    """Clean vs perturbed action sequences, one panel per action perturbation."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(perturbed), figsize=(size * len(perturbed), size + 0.4), sharey=True, squeeze=False)
    action_panels(axes[0], clean, perturbed, dim)
    fig.tight_layout()
    return fig


def instruction_table(rows: Sequence[Mapping[str, str]]) -> str:
    """A markdown table: for each instruction its original and perturbed versions."""
    out = ["| # | Type | Instruction |", "|---|---|---|"]
    for i, row in enumerate(rows, 1):
        for key, text in row.items():
            text = str(text).replace("|", "\\|")
            out.append(f"| {i} | {title(key)} | {text} |")
    return "\n".join(out) + "\n"


def overview_figure(examples, clean_actions: np.ndarray, perturbed_actions: Mapping[str, np.ndarray],
                    instruction_row: Mapping[str, str], dim: int = 0, size: float = 1.9):
    """Fig. 2: the 17 perturbations in four blocks (observation, environment, action,
    instruction), each image one on a real LIBERO frame (``examples``: ``ExampleFrames``)."""
    import matplotlib.pyplot as plt

    frames, notes = examples.frames, examples.notes
    ncol = 7
    fig = plt.figure(figsize=(size * ncol, 4 * size + 2.6))
    grid = fig.add_gridspec(4, ncol, height_ratios=[1.15, 1.15, 1.0, 0.75], hspace=0.6, wspace=0.12,
                            left=0.085, right=0.99, top=0.93, bottom=0.02)
    obs_axes = [fig.add_subplot(grid[0, i]) for i in range(ncol)]
    image_panels(obs_axes, frames, ["clean"] + P.names("observation"), notes)
    env = ["clean"] + P.names("environment")
    env_axes = [fig.add_subplot(grid[1, i]) for i in range(len(env))]
    image_panels(env_axes, frames, env, notes, examples.force_arrow)
    act_axes = [fig.add_subplot(grid[2, i]) for i in range(len(perturbed_actions))]
    action_panels(act_axes, clean_actions, perturbed_actions, dim)
    for ax in act_axes[1:]:
        ax.set_yticklabels([])
    text_ax = fig.add_subplot(grid[3, :])
    text_ax.axis("off")
    lines = []
    for key, text in instruction_row.items():
        wrapped = textwrap.wrap(str(text), 120) or [""]
        lines.append(f"{title(key):<20s} {wrapped[0]}")
        lines += [" " * 21 + w for w in wrapped[1:]]
    text_ax.text(0.0, 1.0, "\n".join(lines), family="monospace", fontsize=8, va="top", ha="left",
                 transform=text_ax.transAxes)
    for modality, ax in zip(("observation", "environment", "action", "instruction"),
                            (obs_axes[0], env_axes[0], act_axes[0], text_ax)):
        box = ax.get_position()
        fig.text(0.008, (box.y0 + box.y1) / 2, modality, rotation=90, fontsize=11, va="center",
                 color=MODALITY_COLORS[modality], fontweight="bold")
    fig.suptitle("17 perturbations across observation, environment, action and instruction", fontsize=12)
    return fig


__all__ = ["TITLES", "action_panels", "action_traces", "image_overview", "image_panels", "instruction_table",
           "overview_figure", "title"]
