"""The eps ablation's paired comparison of every model against pi0 on the action rows."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from robustvla.eval.action_eps import ACTION_ROWS, eps_versus_control, versus_markdown


def _episodes(successes: dict[str, list[int]], row: str = ACTION_ROWS[0]) -> pd.DataFrame:
    return pd.concat([pd.DataFrame({"policy": p, "perturbation": row, "suite": "libero_spatial", "task": 0, "index": range(len(s)), "outcome": ["success" if x else "failure" for x in s], "success": s})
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


def test_committed_losses_are_reused_only_when_measured_on_the_same_models_and_settings(tmp_path, monkeypatch):
    from robustvla.eval import action_eps as ae
    from robustvla.profiles import get_profile
    from robustvla.reproduce_plan import _heldout_loss_items

    labels = {"pi0": "expert", "eps=0.03": "random"}
    settings = ae.loss_settings("smoke", labels)
    assert settings["frames"] == get_profile("smoke").heldout_loss_frames and settings["heldout_demos"].endswith("_s1")
    losses = pd.DataFrame({"policy": list(labels), "spec": list(labels.values()), "frames": 16, "loss": [0.5, 0.4], "loss_se": 0.01, "clean": 0.3, "clean_se": 0.01})
    folder = tmp_path / "smoke"
    folder.mkdir()
    losses.to_csv(folder / ae.EPS_LOSSES, index=False)
    (folder / ae.EPS_RUN).write_text(json.dumps({"loss_settings": settings}, sort_keys=True))

    def must_not_run(*a, **k):
        raise AssertionError("the committed losses have these settings: nothing to measure")

    monkeypatch.setattr(ae, "eps_losses", must_not_run)
    got, made = ae.eps_losses_or_committed("smoke", labels, folder)
    pd.testing.assert_frame_equal(got, losses)
    assert made == settings
    # other frames, another model: the committed losses do not stand for them
    assert ae.committed_losses(folder, ae.loss_settings("smoke", labels, frames=32)) is None
    assert ae.committed_losses(folder, ae.loss_settings("smoke", {**labels, "pi0": "random"})) is None
    with pytest.raises(AssertionError, match="nothing to measure"):
        ae.eps_losses_or_committed("smoke", labels, folder, frames=32)
    # the plan: nothing to do on these models; the demos and the loss when a model is not trained yet
    done = _heldout_loss_items(get_profile("smoke"), labels, tmp_path)
    assert len(done) == 1 and done[0].minutes == 0 and "committed losses" in done[0].found
    todo = _heldout_loss_items(get_profile("smoke"), {**labels, "pi0": None}, tmp_path)
    assert [i.what.split(" ")[0] for i in todo] == ["held-out", "held-out"] and todo[-1].minutes == 4
