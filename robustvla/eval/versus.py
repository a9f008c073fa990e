"""Two of Table 1's columns side by side, from Table 1's own cells in its paired format: Fig. 3b,
pi0 against BYOVLA(pi0) over clean and the 17 perturbations.

The episodes are Table 1's (:func:`robustvla.eval.table1.run_table1_sweeps` computes only what is
missing, so both notebooks share every cell); a column with fewer episodes pairs on the common
indices. :func:`versus_markdown` says per modality whether the second policy helps, hurts or
cannot be told apart, from the paired differences and exact McNemar tests; the paper's finding for
BYOVLA is that it helps on visual perturbations only.
"""

from __future__ import annotations

import pandas as pd

from robustvla.perturbations import MODALITIES

VISUAL = ("observation", "environment")  # the modalities an image edit can reach (BYOVLA edits the images)


def modality_verdicts(table: pd.DataFrame, alpha: float = 0.05) -> pd.DataFrame:
    """One row per modality average of a paired table (:func:`robustvla.eval.table1.paired_table_from_episodes`):
    the difference b - a, McNemar p, and ``verdict``: "helps" / "hurts" (p < alpha), else "no difference shown"."""
    rows = table[table.perturbation.str.startswith("average ")]
    out = rows[["modality", "episodes", "a_rate", "b_rate", "difference", "mcnemar_p"]].copy()
    out["verdict"] = ["no difference shown" if not p < alpha else ("helps" if d > 0 else "hurts") for d, p in zip(out.difference, out.mcnemar_p)]
    return out.reset_index(drop=True)


def versus_markdown(table: pd.DataFrame, a: str, b: str, profile: str, command: str, machine: str, episodes: dict[str, int]) -> str:
    """The report: how it was made, the paired table, and the per-modality reading."""
    from robustvla.eval.table1 import table1_markdown  # table1 imports the sweep machinery and the plots

    verdicts = modality_verdicts(table)
    visual = verdicts[verdicts.modality.isin(VISUAL)]
    other = verdicts[~verdicts.modality.isin(VISUAL)]
    lines = [
        f"# {a} against {b} (paper Fig. 3b)", "",
        f"Profile `{profile}`, Table 1's cells ({', '.join(f'{k}: {v} paired episodes per (task, row)' for k, v in episodes.items())}; pairs on the common indices). "
        f"Made by `{command}` on {machine}.", "",
        table1_markdown(table, a, b), "",
        "## Per modality", "",
        "| modality | pairs | " + f"{b} - {a} | McNemar p | reading |", "|---|---|---|---|---|",
    ]
    lines += [f"| {r.modality} | {r.episodes} | {100 * r.difference:+.1f} pts | {r.mcnemar_p:.3g} | {r.verdict} |" for r in verdicts.itertuples()]
    helps_visual = (visual.verdict == "helps").any()
    helps_other = (other.verdict == "helps").any()
    lines += ["", f"The paper finds that {b} helps on visual perturbations only. Here: "
              + ("it helps on a visual modality" if helps_visual else "no visual modality shows a gain")
              + (" and also on a non-visual one." if helps_other else ", and no non-visual modality shows one.")]
    n = int(verdicts.episodes.min()) if len(verdicts) else 0
    if n < 100:
        lines.append(f"The smallest modality average stands on {n} pairs: differences of a few points cannot be shown at this count.")
    return "\n".join(lines) + "\n"


__all__ = ["MODALITIES", "VISUAL", "modality_verdicts", "versus_markdown"]
