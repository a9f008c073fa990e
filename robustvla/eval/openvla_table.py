"""Table 7 and Fig. 4a read against the paper: OpenVLA-style, BYOVLA(OpenVLA-style) and
RobustVLA(OpenVLA-style), each pooled difference paired on the episodes both columns finished.

The paper (section 5, "RobustVLA is also robust on OpenVLA backbone"; appendix Table 7,
:data:`PAPER_TABLE7`) averages 34.4% (OpenVLA), 37.2% (BYOVLA) and 47.6% (RobustVLA) over the 17
perturbations: RobustVLA +13.2 points over OpenVLA and +10.4 over BYOVLA. Here BYOVLA runs on
clean and the observation and environment rows only (it edits images), so its comparisons are
made on those rows, and the paper's numbers beside them are Table 7's means over the same rows.
The comparisons pool every paired episode of their rows (Newcombe's 95% interval for paired
proportions, the exact McNemar test: :func:`robustvla.eval.table1_stats.paired_comparisons`).

Example:
    >>> round(paper_mean("RobustVLA") - paper_mean("OpenVLA"), 1)  # the paper's +13.2 over the 17
    13.2
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robustvla.eval.backbones import backbone_summary
from robustvla.eval.stats import COMPARABLE_CLEAN, points_text
from robustvla.eval.table1_stats import paired_comparisons

#: the paper's appendix Table 7, success (%) per perturbation: (OpenVLA, BYOVLA, RobustVLA)
PAPER_TABLE7 = {
    "action/uniform": (25.4, 24.2, 37.6), "action/gaussian": (7.4, 8.3, 10.1), "action/bias": (11.8, 12.6, 24.9),
    "action/flip": (21.6, 20.3, 25.4), "action/spike": (22.2, 21.5, 28.8),
    "observation/gaussian": (0.8, 1.5, 60.9), "observation/dead_pixel": (21.6, 25.1, 68.9), "observation/color_jitter": (31.0, 37.3, 38.1),
    "observation/rotation": (22.3, 26.3, 26.6), "observation/shift": (42.9, 46.6, 47.3), "observation/motion_blur": (59.3, 66.1, 80.9),
    "instruction/lexical": (57.7, 55.2, 58.7), "instruction/syntactic": (59.1, 69.5, 76.1), "instruction/adversarial": (49.3, 62.6, 64.5),
    "environment/irrelevant_objects": (72.3, 72.7, 77.0), "environment/lighting": (64.4, 67.4, 64.9), "environment/external_force": (15.0, 14.6, 18.2),
}
PAPER_COLUMNS = ("OpenVLA", "BYOVLA", "RobustVLA")  # Table 7's columns, in PAPER_TABLE7's order


def paper_mean(column: str, rows=None) -> float:
    """Table 7's mean success (%) of ``column`` (one of :data:`PAPER_COLUMNS`) over ``rows``
    (perturbation names; default: all 17)."""
    if column not in PAPER_COLUMNS:
        raise ValueError(f"unknown Table 7 column {column!r}; valid: {', '.join(PAPER_COLUMNS)}")
    rows = list(PAPER_TABLE7) if rows is None else list(rows)
    unknown = sorted(set(rows) - set(PAPER_TABLE7))
    if unknown:
        raise ValueError(f"not a Table 7 row: {unknown}; valid: {', '.join(PAPER_TABLE7)}")
    return float(np.mean([PAPER_TABLE7[r][PAPER_COLUMNS.index(column)] for r in rows]))


def _pooled(episodes: pd.DataFrame, a: str, b: str, rows: list[str]) -> dict | None:
    """``b - a`` pooled over the paired episodes of ``rows``; None when they share none."""
    sel = episodes[episodes.perturbation.isin(rows) & episodes.policy.isin([a, b])]
    if sel.empty:
        return None
    out = paired_comparisons(sel, [(a, b)], kinds=("all",))
    return out.iloc[0].to_dict() if len(out) and out.iloc[0].pairs > 0 else None


def _clean_line(episodes: pd.DataFrame, control: str) -> str:
    """The control's clean success and whether it leaves room for a comparison: the backbones'
    comparability line (:func:`robustvla.eval.backbones.backbone_summary`, below it a floor)."""
    mine = backbone_summary(episodes[episodes.policy == control])
    if mine.empty or not mine.clean_episodes.iloc[0]:
        return f"{control} has no finished clean episode yet."
    r = mine.iloc[0]
    n = int(r.clean_episodes)
    line = f"{control} succeeds in {round(r.clean * n)}/{n} clean episodes ({100 * r.clean:.0f}% [{100 * r.clean_low:.0f}, {100 * r.clean_high:.0f}])"
    if not r.comparable:
        return line + f": **a floor** (below {100 * COMPARABLE_CLEAN:.0f}%), so a perturbation has little to take away and the differences below are read as such."
    return line + f", at or above the {100 * COMPARABLE_CLEAN:.0f}% line below which a backbone is read as a floor."


def openvla_verdict(episodes: pd.DataFrame, columns: tuple[str, str, str], byovla_rows: list[str]) -> list[str]:
    """The report's "Against the paper" lines: the control's clean rate, then RobustVLA minus the
    control over every perturbation, and BYOVLA minus the control and RobustVLA minus BYOVLA over
    BYOVLA's perturbed rows, each beside the paper's difference over the same rows.
    ``columns``: (control, BYOVLA, RobustVLA) labels; ``episodes``: one row per episode."""
    control, byovla, robust = columns
    perturbed = [p for p in PAPER_TABLE7 if p in set(episodes.perturbation)]
    visual = [p for p in byovla_rows if p != "clean"]
    lines = ["## Against the paper", "", _clean_line(episodes, control), ""]
    items = [(control, robust, perturbed, "OpenVLA", "RobustVLA", "every perturbation"),
             (control, byovla, visual, "OpenVLA", "BYOVLA", "BYOVLA's rows"),
             (byovla, robust, visual, "BYOVLA", "RobustVLA", "BYOVLA's rows")]
    lines += ["| comparison | rows | pairs | here (paired, 95% interval) | McNemar p | the paper (Table 7, same rows) |", "|---|---|---|---|---|---|"]
    for a, b, rows, pa, pb, where in items:
        d = _pooled(episodes, a, b, rows)
        paper = paper_mean(pb, rows) - paper_mean(pa, rows) if rows else float("nan")
        if d is None:
            lines.append(f"| {b} - {a} | {where} ({len(rows)}) | 0 | not evaluated yet | - | {paper:+.1f} pts |")
            continue
        lines.append(f"| {b} - {a} | {where} ({len(rows)}) | {int(d['pairs'])} | {points_text(d['diff'], d['low'], d['high'])} "
                     f"| {d['p']:.2g} | {paper:+.1f} pts |")
    lines += ["", f"The paper's headline differences are over all 17 perturbations with BYOVLA on every row: RobustVLA "
              f"{paper_mean('RobustVLA') - paper_mean('OpenVLA'):+.1f} pts over OpenVLA and {paper_mean('RobustVLA') - paper_mean('BYOVLA'):+.1f} over BYOVLA "
              f"({paper_mean('OpenVLA'):.1f}%, {paper_mean('BYOVLA'):.1f}%, {paper_mean('RobustVLA'):.1f}%). A difference whose interval holds 0 is not resolved at this count.", ""]
    return lines


__all__ = ["PAPER_COLUMNS", "PAPER_TABLE7", "openvla_verdict", "paper_mean"]
