"""Fig. 3b's reading: per modality, helps / hurts / no difference shown, from Table 1's paired rows."""

from __future__ import annotations

import pandas as pd

from robustvla import perturbations as P
from robustvla.eval.table1 import paired_table_from_episodes
from robustvla.eval.versus import modality_verdicts, versus_markdown
from robustvla.plots.versus import versus_figure


def _episodes(n: int = 40) -> pd.DataFrame:
    """pi0 fails every observation episode that BYOVLA succeeds on; elsewhere they are the same."""
    rows = []
    for p in ["clean", *P.names()]:
        for i in range(n):
            same = i % 2 == 0
            for policy in ("pi0", "BYOVLA"):
                ok = same if not p.startswith("observation/") else (policy == "BYOVLA")
                rows.append({"policy": policy, "task": 0, "perturbation": p, "index": i, "success": ok, "outcome": "success" if ok else "failure"})
    return pd.DataFrame(rows)


def test_a_gain_on_observation_only_reads_as_visual_help_only():
    table = paired_table_from_episodes(_episodes(), "pi0", "BYOVLA")
    verdicts = modality_verdicts(table).set_index("modality").verdict.to_dict()
    assert verdicts == {"action": "no difference shown", "observation": "helps", "environment": "no difference shown", "instruction": "no difference shown"}
    md = versus_markdown(table, "pi0", "BYOVLA", "smoke", "cmd", "machine", {"pi0": 40, "BYOVLA": 40})
    assert "it helps on a visual modality, and no non-visual modality shows one." in md
    assert len(versus_figure(table, "pi0", "BYOVLA").axes[0].patches) == 2 * (18 + 4)
