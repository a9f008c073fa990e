"""The noise-level comparison of pi0 and RobustVLA (07_robust_sweep): its grid, paired gains and trend test."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from robustvla.eval.robust_sweep import interaction_power, interaction_test, paired_gains, paper_gain_curve, robust_sweep_config, trend_verdict


def _episodes(rate, levels=(0.0, 0.02, 0.05), pairs=200, seed=0, perturbation="action/gaussian"):
    """Synthetic paired episodes: ``rate(policy, level)`` is each policy's success probability."""
    rng = np.random.default_rng(seed)
    rows = []
    for level in levels:
        for i in range(pairs):
            for who in ("pi0", "RobustVLA"):
                rows.append({"policy": who, "task": i % 2, "perturbation": "clean" if level == 0 else perturbation, "level": level, "index": i // 2,
                             "outcome": "done", "success": bool(rng.random() < rate(who, level))})
    return pd.DataFrame(rows)


def test_the_grid_is_clean_plus_each_level_and_shares_table1s_clean_cell():
    cfg = robust_sweep_config("smoke", ["expert", "random"])
    assert cfg.perturbations == ["clean", "action/gaussian@0.05", "observation/gaussian@0.35"]
    with pytest.raises(ValueError, match="no levels for 'action/gaussian'"):
        robust_sweep_config("smoke", ["expert"], levels={"action/gaussian": []})


def test_paired_gains_count_pairs_and_leave_errors_out():
    eps = _episodes(lambda who, lv: 1.0 if who == "RobustVLA" else 0.0, levels=(0.0, 0.05), pairs=20)
    eps.loc[(eps.policy == "pi0") & (eps.level == 0.05) & (eps["index"] == 0) & (eps.task == 0), "outcome"] = "error"  # one pair loses its control
    g = paired_gains(eps)
    assert g.level.tolist() == [0.0, 0.05] and g.pairs.tolist() == [20, 19]  # the pair whose control errored is left out
    assert np.allclose(g.gain, 1.0) and (g.control_rate == 0).all() and (g.mcnemar_p < 1e-4).all()
    assert np.isnan(g.paper_gain.iloc[0]) and np.isclose(g.paper_gain.iloc[1], paper_gain_curve("action/gaussian", [0.05])[0])


def test_the_trend_test_tells_a_growing_gain_from_a_constant_one():
    growing = _episodes(lambda who, lv: 0.9 - (12 if who == "pi0" else 2) * lv, pairs=300)
    constant = _episodes(lambda who, lv: 0.8 - 8 * lv + (0.1 if who == "RobustVLA" else 0.0), pairs=300, seed=1)
    up = interaction_test(growing, "action/gaussian")
    flat = interaction_test(constant, "action/gaussian")
    assert up["coef"] > 0 and up["p_value"] < 0.001 and up["levels"] == 3
    assert flat["p_value"] > 0.01  # a constant gain in points: no large log-odds interaction at these rates


def test_the_trend_test_says_why_it_cannot_fit():
    same = _episodes(lambda who, lv: 1.0, pairs=10)
    assert np.isnan(interaction_test(same, "action/gaussian")["p_value"])
    assert "same outcome" in interaction_test(same, "action/gaussian")["note"]
    one_level = _episodes(lambda who, lv: 0.5, levels=(0.0,), pairs=10)
    assert interaction_test(one_level, "action/gaussian")["note"] == "fewer than two levels"


def test_the_trend_verdict_reads_direction_significance_and_a_thin_design():
    from types import SimpleNamespace as Row

    def read(**kw):
        return trend_verdict(Row(**{"pairs": 80, "note": "", **kw}), "the gain grows", "the gain shrinks")

    assert read(coef=1.5, p_value=0.01) == "the gain grows with the level, as in the paper"
    assert read(coef=-1.5, p_value=0.01) == "the gain shrinks with the level: against the paper"
    assert read(coef=1.5, p_value=0.3) == "no trend these 80 pairs can tell from zero"  # no power column: nothing said about the design
    assert read(coef=1.5, p_value=0.3, power=0.4).endswith("(a thin design: power under 80%)")
    assert not read(coef=1.5, p_value=0.3, power=0.9).endswith("80%)")
    assert read(coef=np.nan, p_value=np.nan, note="fewer than two levels") == "not testable: fewer than two levels"


def test_power_is_near_alpha_without_an_effect_and_grows_with_pairs():
    rates = {0.0: 0.8, 0.02: 0.6, 0.05: 0.4}
    none = interaction_power(rates, dict.fromkeys(rates, 0.0), 100, sims=200, seed=3)
    assert none["power"] < 0.12  # only the false positives with b3 > 0: about alpha / 2
    gains = dict(zip(rates, paper_gain_curve("observation/gaussian", [0.0, 0.2, 0.35])))
    small, large = (interaction_power(rates, gains, n, sims=100, seed=4)["power"] for n in (10, 200))
    assert large > small and large > 0.8


def test_a_rebuild_from_committed_data_writes_the_same_bytes(tmp_path):
    from robustvla.reports import rebuild_from_committed, write_robust_sweep_report

    eps = _episodes(lambda who, lv: 0.6, levels=(0.0, 0.05), pairs=20)
    eps["seconds"] = 3.8832321057798254  # pandas' default parser reads this back as ...826
    eps["decode_failed"] = np.where(eps.policy == "RobustVLA", 0.0, np.nan)  # a token head's counter, none for the other policy
    out = tmp_path / "smoke"
    out.mkdir()
    write_robust_sweep_report(eps, out, "smoke", {"command": "test", "machine": "here", "control": "pi0", "treated": "RobustVLA"})
    committed = {p.name: p.read_bytes() for p in out.iterdir()}
    assert b"3.8832321057798254" in committed["robust_sweep_episodes.csv"] and b",0," in committed["robust_sweep_episodes.csv"]
    rebuild_from_committed("smoke", ["07_robust_sweep"], reports_dir=tmp_path, log=lambda _: None)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.suffix != ".png"} == {k: v for k, v in committed.items() if not k.endswith(".png")}
