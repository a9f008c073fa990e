"""Fig. 4c's statistics: paired on (task, index), errors left out, the paper's tests."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from robustvla.eval.mixed import mixed_markdown, mixed_statistics
from robustvla.plots import mixed_figure


def _episodes(pi0, robust, errors=()):
    rows = []
    for policy, outcomes in (("pi0", pi0), ("RobustVLA", robust)):
        for i, ok in enumerate(outcomes):
            rows.append({"policy": policy, "task": i % 2, "index": i // 2, "success": bool(ok),
                         "outcome": "error" if (policy, i) in errors else ("success" if ok else "failure")})
    return pd.DataFrame(rows)


def test_paired_gain_tests_and_intervals():
    rng = np.random.default_rng(0)
    pi0 = rng.random(200) < 0.45
    robust = pi0 | (rng.random(200) < 0.2)  # never worse on an episode: a real gain
    stats = mixed_statistics(_episodes(pi0, robust)).set_index("policy")
    r = stats.loc["RobustVLA"]
    assert r.pairs == 200 and r.gain == pytest.approx(robust.mean() - pi0.mean())
    assert r.gain_low > 0 and r.t_test_p < 1e-3 and r.mcnemar_p < 1e-3
    assert stats.loc["pi0"].ci_low < pi0.mean() < stats.loc["pi0"].ci_high
    md = mixed_markdown(stats.reset_index(), "smoke", "cmd", "machine")
    assert "a gain, as in the paper" in md and "| RobustVLA | 200 |" in md
    assert mixed_figure(stats.reset_index(), paper_gain=14.5).axes[1].get_xlabel().startswith("paired difference")


def test_errors_never_count_and_no_difference_is_said_plainly():
    same = [True, False] * 10
    stats = mixed_statistics(_episodes(same, same, errors={("RobustVLA", 0)})).set_index("policy")
    assert stats.loc["RobustVLA"].episodes == 19 and stats.loc["RobustVLA"].pairs == 19
    assert stats.loc["RobustVLA"].gain == 0 and stats.loc["RobustVLA"].mcnemar_p == 1.0
    md = mixed_markdown(stats.reset_index(), "smoke", "cmd", "machine")
    assert "no gain that these episodes can tell from zero" in md and "a thin result" in md
