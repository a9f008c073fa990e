"""Table 7's reading against the paper (robustvla.eval.openvla_table), on constructed episodes."""

from __future__ import annotations

import pandas as pd
import pytest

from robustvla import perturbations as P
from robustvla.eval.backbones import OPENVLA_COLUMNS, byovla_rows
from robustvla.eval.openvla_table import PAPER_TABLE7, openvla_verdict, paper_mean

CONTROL, BYOVLA, ROBUST = OPENVLA_COLUMNS


def test_the_transcribed_table_7_gives_the_papers_printed_averages():
    assert set(PAPER_TABLE7) == set(P.names())
    # Table 7's "Average" row: 34.4, 37.2, 47.6 (one decimal, as printed)
    assert [round(paper_mean(c), 1) for c in ("OpenVLA", "BYOVLA", "RobustVLA")] == [34.4, 37.2, 47.6]
    with pytest.raises(ValueError, match="valid: OpenVLA, BYOVLA, RobustVLA"):
        paper_mean("pi0")
    with pytest.raises(ValueError, match="not a Table 7 row"):
        paper_mean("OpenVLA", ["clean"])


def _episodes(successes: dict[str, int], rows_of: dict[str, list[str]], n: int = 10) -> pd.DataFrame:
    """``n`` paired episodes per row; a policy succeeds on indices below its count."""
    out = []
    for policy, k in successes.items():
        for p in rows_of[policy]:
            for i in range(n):
                out.append({"policy": policy, "suite": "libero_spatial", "task": 0, "perturbation": p, "index": i, "outcome": "success" if i < k else "failure", "success": i < k})
    return pd.DataFrame(out)


def test_the_verdict_pairs_each_comparison_on_its_rows_and_sets_the_papers_difference_beside_it():
    every = ["clean", *P.names()]
    eps = _episodes({CONTROL: 4, BYOVLA: 5, ROBUST: 7}, {CONTROL: every, ROBUST: every, BYOVLA: byovla_rows()})
    text = "\n".join(openvla_verdict(eps, OPENVLA_COLUMNS, byovla_rows()))
    assert "OpenVLA-style succeeds in 4/10 clean episodes (40%" in text and "**a floor**" in text
    visual = len(byovla_rows()) - 1
    assert f"| {ROBUST} - {CONTROL} | every perturbation (17) | 170 | +30.0 pts [" in text
    assert f"| {BYOVLA} - {CONTROL} | BYOVLA's rows ({visual}) | {10 * visual} | +10.0 pts [" in text
    assert f"| {ROBUST} - {BYOVLA} | BYOVLA's rows ({visual}) | {10 * visual} | +20.0 pts [" in text
    # the paper's differences over the same rows: +13.2 over the 17; over the visual rows +3.1 and +13.9
    rows = [ln for ln in text.splitlines() if ln.startswith(f"| {ROBUST}") or ln.startswith(f"| {BYOVLA}")]
    assert [ln.rsplit("|", 2)[1].strip() for ln in rows] == ["+13.2 pts", "+3.1 pts", "+13.9 pts"]


def test_a_column_not_evaluated_yet_is_said_and_a_control_above_the_line_is_no_floor():
    every = ["clean", *P.names()]
    eps = _episodes({CONTROL: 6, ROBUST: 6}, {CONTROL: every, ROBUST: every})
    text = "\n".join(openvla_verdict(eps, OPENVLA_COLUMNS, byovla_rows()))
    assert "floor**" not in text and "(60% [" in text
    assert f"| {BYOVLA} - {CONTROL} | BYOVLA's rows (9) | 0 | not evaluated yet |" in text
    assert f"| {ROBUST} - {CONTROL} | every perturbation (17) | 170 | +0.0 pts [" in text


def test_byovlas_rows_follow_the_profiles_backbone_rows():
    """cpu: clean and every observation and environment row; smoke: those among its backbone rows."""
    from robustvla import perturbations as P
    from robustvla.profiles import get_profile

    assert byovla_rows("cpu") == byovla_rows() == ["clean", *P.names("observation"), *P.names("environment")]
    assert byovla_rows("smoke") == ["clean", "observation/gaussian", "environment/lighting"]
    assert set(byovla_rows("smoke")) <= set(get_profile("smoke").backbone_perturbations)
