"""Fig. 3a: success against the unified noise level, per modality (paper section 4, Fig. 3a).

:func:`run_noise_sweep` runs (or resumes) the sweep of the learned pi0 with the privileged expert
as a reference, and of each other backbone at the profile's ``backbone_episodes``, and returns its
cells and its episodes. :func:`noise_sweep_table` pools the tasks per (policy, perturbation,
level) into one binomial with its Wilson 95% interval (:func:`robustvla.plots.sweeps.pooled_curve`;
the clean cells are level 0 of every perturbation), and :func:`noise_sweep_markdown` writes it
with the drop from clean at the strongest level.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from robustvla.eval.harness import results_dir
from robustvla.eval.sweep import labelled_episode_rows, noise_sweep_config, run_sweep
from robustvla.plots.sweeps import pooled_curve
from robustvla.profiles import get_profile

EXPERT_LABEL = "scripted expert (privileged)"
CONTROL_LABEL = "pi0"


def run_noise_sweep(profile, policy: str, others: dict[str, str] | None = None, include_expert: bool = True, perturbations=None, levels=None,
                    episodes: int | None = None, workers: int | None = None, root: Path | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(cells, episodes) of Fig. 3a's sweeps: ``policy`` (labelled pi0) and the expert at
    ``episodes`` per cell (default the profile's ``sweep_episodes``), each of ``others``
    ({label: spec}) at the profile's ``backbone_episodes``. ``cells`` is
    :func:`robustvla.eval.sweep.results_table` with a ``label``; ``episodes`` one row per episode
    (:func:`robustvla.eval.sweep.labelled_episode_rows`)."""
    prof = get_profile(profile)
    root = Path(root) if root is not None else results_dir(prof.name)
    runs = [(noise_sweep_config(prof, policy, include_expert=include_expert, perturbations=perturbations, levels=levels, episodes=episodes, workers=workers),
             {CONTROL_LABEL: policy, **({EXPERT_LABEL: "expert"} if include_expert else {})})]
    runs += [(noise_sweep_config(prof, spec, include_expert=False, perturbations=perturbations, levels=levels, episodes=prof.backbone_episodes, workers=workers), {label: spec})
             for label, spec in (others or {}).items()]
    cells, rows = [], []
    for cfg, labels in runs:
        by_spec = {spec: label for label, spec in labels.items()}
        cells.append(run_sweep(cfg, root=root).assign(label=lambda d, m=by_spec: d.policy.map(m)))
        rows.append(labelled_episode_rows(root, cfg, labels))
    return pd.concat(cells, ignore_index=True), pd.concat(rows, ignore_index=True)


def noise_sweep_table(cells: pd.DataFrame) -> pd.DataFrame:
    """Per (label, modality, perturbation name, level): the tasks' successes and episodes pooled,
    the rate and its Wilson 95% interval; the clean cells are level 0 of every perturbation."""
    labels = cells["label"].fillna(cells["policy"]) if "label" in cells else cells["policy"]
    data = cells.assign(label=labels)
    out = []
    for label in dict.fromkeys(data["label"]):
        mine = data[data["label"] == label]
        clean = mine[mine["perturbation"] == "clean"]
        for (modality, name), rows in mine[mine["level"].notna() & (mine["perturbation"] != "clean")].groupby(["modality", "name"], sort=False):
            curve = pooled_curve(pd.concat([clean.assign(level=0.0), rows]))
            out.append(curve.assign(label=label, modality=modality, name=name))
    cols = ["label", "modality", "name", "level", "successes", "episodes_done", "success_rate", "ci_low", "ci_high"]
    return pd.concat(out, ignore_index=True)[cols] if out else pd.DataFrame(columns=cols)


def _cell(r) -> str:
    return f"{100 * r.success_rate:.0f}% [{100 * r.ci_low:.0f}, {100 * r.ci_high:.0f}] ({int(r.episodes_done)})" if r.episodes_done else "-"


def noise_sweep_markdown(table: pd.DataFrame, made: dict) -> str:
    """``noise_sweep.md``: per perturbation, the pooled rate of each policy at each level (level 0 is
    clean), then the drop of each learned policy from clean to the strongest level."""
    labels = list(dict.fromkeys(table["label"]))
    from robustvla.eval.costs import cost_markdown

    lines = ["# Fig. 3a: success against noise level (paper Fig. 3a)", "",
             f"Profile `{made.get('profile', '?')}`; made by `{made.get('command', '?')}` on {made.get('machine', '?')}. pi0 is Table 1's control (seed 0). "
             "Each entry pools the tasks: success rate [Wilson 95% CI] (episodes). The expert reads the simulator, so image and instruction noise cannot reach it.", "",
             "![Fig. 3a](fig3a_noise_sweep.png)"]
    for (modality, name), grp in table.groupby(["modality", "name"], sort=False):
        lines += ["", f"## {name} ({modality})", "", "| level (% of max) | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
        for level, at in grp.groupby("level", sort=True):
            by_label = {r.label: r for r in at.itertuples()}
            lines.append(f"| {100 * level:g} | " + " | ".join(_cell(by_label[lab]) if lab in by_label else "-" for lab in labels) + " |")
    learned = [lab for lab in labels if lab != EXPERT_LABEL]
    if learned and len(table):
        lines += ["", "## Drop from clean at the strongest level", "", "| policy | perturbation | strongest level | clean | at the strongest level | drop (points) |", "|---|---|---|---|---|---|"]
        for lab in learned:
            for (_, name), grp in table[table["label"] == lab].groupby(["modality", "name"], sort=False):
                clean, top = grp[grp.level == 0.0], grp[grp.level == grp.level.max()]
                if clean.empty or top.empty or grp.level.max() == 0:
                    continue
                c, t = clean.iloc[0], top.iloc[0]
                lines.append(f"| {lab} | {name} | {100 * t.level:g}% | {100 * c.success_rate:.0f}% | {100 * t.success_rate:.0f}% | {100 * (t.success_rate - c.success_rate):+.0f} |")
    lines += cost_markdown(made.get("cost"))
    return "\n".join(lines) + "\n"
