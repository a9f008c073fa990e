"""The eps ablation's paired comparison of every model against pi0 on the action rows."""

from __future__ import annotations

import pandas as pd

from robustvla.eval.action_eps import ACTION_ROWS, eps_versus_control, versus_markdown


def _episodes(successes: dict[str, list[int]], row: str = ACTION_ROWS[0]) -> pd.DataFrame:
    return pd.concat([pd.DataFrame({"policy": p, "perturbation": row, "task": 0, "index": range(len(s)), "outcome": "done", "success": s})
                      for p, s in successes.items()], ignore_index=True)


def test_models_are_paired_with_pi0_on_the_action_rows_only_on_episodes_both_finished():
    eps = _episodes({"pi0": [0] * 40, "eps=0.03": [1] * 40, "eps=0.06": [0] * 40})
    eps = pd.concat([eps, _episodes({"pi0": [1] * 40, "eps=0.03": [0] * 40}, row="clean")], ignore_index=True)
    eps.loc[(eps.policy == "eps=0.03") & (eps["index"] == 0) & (eps.perturbation != "clean"), "outcome"] = "error"
    versus = eps_versus_control(eps).set_index("policy")
    assert list(versus.index) == ["eps=0.03", "eps=0.06"]  # pi0 is the control, not a row
    assert versus.loc["eps=0.03", "pairs"] == 39 and versus.loc["eps=0.03", "diff"] == 1.0  # the errored pair and the clean row left out
    assert versus.loc["eps=0.06", "diff"] == 0.0 and versus.loc["eps=0.06", "mcnemar_p"] == 1.0
    assert versus.loc["eps=0.03", "holm_p"] == 2 * versus.loc["eps=0.03", "mcnemar_p"]  # Holm over the two models
    text = "\n".join(versus_markdown(versus.reset_index(), episodes_per_cell=10))
    # a gain of 100 pts lies far above the paper's +8.8; no difference on 40 pairs cannot exclude +8.7
    assert "Resolved from pi0's (Holm p < 0.05): eps=0.03 (+100.0 pts)" in text
    assert "the paper's difference lies outside the interval of eps=0.03; inside the interval of eps=0.06" in text and "a thin result" in text
