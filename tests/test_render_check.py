"""The render check: Table 1's environment rows again under the full scene, paired episode by episode."""

from __future__ import annotations

import pandas as pd
import pytest

from robustvla.eval.render_check import FULL_LABEL, ROWS, TABLE1_LABEL, render_check_configs, render_check_markdown, render_check_table
from robustvla.eval.sweep import build_cells
from robustvla.eval.table1 import table1_config


def test_the_two_scenes_share_table1s_episodes_but_never_its_cells():
    configs = render_check_configs("cpu", "expert", episodes=2)
    table1, full = (build_cells(configs[k]) for k in (TABLE1_LABEL, FULL_LABEL))
    assert sorted((c.task, c.perturbation) for c in table1) == sorted((t, r) for t in range(4) for r in ROWS)  # cpu: tasks 0-3
    # Table 1's scene is Table 1's own cells: the check adds only the full scene's
    assert {c.key for c in table1} <= {c.key for c in build_cells(table1_config("cpu", ["expert"], episodes=2))}
    assert not {c.key for c in table1} & {c.key for c in full}
    assert all(not c.env.fast_visuals and not c.env.lite for c in full) and all(c.env.fast_visuals and c.env.lite for c in table1)
    for a, b in zip(table1, full, strict=True):  # the same paired episodes: init states and seeds
        assert (a.task, a.perturbation) == (b.task, b.perturbation) and [a.episode(i) for i in range(2)] == [b.episode(i) for i in range(2)]


def test_an_unknown_row_is_named_with_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown rows \['environment/neon'\]; valid: clean, action/"):
        render_check_configs("cpu", "expert", rows=("clean", "environment/neon"))


def _episodes(table1: list[int], full: list[int], row: str = "environment/lighting", error_at: int | None = None) -> pd.DataFrame:
    rows = []
    for scene, outcomes in ((TABLE1_LABEL, table1), (FULL_LABEL, full)):
        for i, ok in enumerate(outcomes):
            outcome = "error" if scene == FULL_LABEL and i == error_at else ("success" if ok else "failure")
            rows.append({"scene": scene, "task": i % 2, "perturbation": row, "index": i // 2, "success": bool(ok), "outcome": outcome})
    return pd.DataFrame(rows)


def test_the_table_pairs_episodes_leaves_errors_out_and_tests_the_discordant_pairs():
    eps = pd.concat([_episodes([0] * 10, [1] * 8 + [0] * 2, error_at=9), _episodes([1] * 10, [1] * 10, row="clean")], ignore_index=True)
    table = render_check_table(eps).set_index("perturbation")
    assert list(table.index) == ["clean", "environment/lighting"]  # in ROWS' order
    light = table.loc["environment/lighting"]
    assert light.episodes == 9 and light.errors == 1  # the errored pair is not a failure
    assert (light.table1_rate, light.full_rate, light.table1_only, light.full_only) == (0.0, 8 / 9, 0, 8)
    assert light.difference == pytest.approx(8 / 9) and light.low < light.difference < light.high and light.mcnemar_p == pytest.approx(2 / 2**8)
    assert table.loc["clean"].mcnemar_p == 1.0
    md = render_check_markdown(render_check_table(eps), "pi0", "cpu", "cmd", "machine")
    assert "| environment/lighting | 9 | 0% | 89% | +89 pts" in md and "environment/lighting differ between the scenes at p < 0.05" in md
    same = render_check_markdown(render_check_table(_episodes([1, 0] * 5, [1, 0] * 5)), "pi0", "cpu", "cmd", "machine")
    assert "no row differs between the two scenes" in same
