"""LIBERO-long (15_libero_long, the paper's fig:long): its tasks, its reading against the paper, its price."""

from __future__ import annotations

import pandas as pd
import pytest

from robustvla.eval.libero_long import LONG_COLUMNS, PAPER_LONG_GAIN, long_gains, long_markdown, long_rates
from robustvla.perturbations import names
from robustvla.profiles import PROFILES


def test_every_profiles_long_tasks_are_tasks_the_scripted_expert_plans():
    """A task the expert cannot script (a drawer, a knob, a door) would leave the demos short: the
    build stops on it. Four of libero_10's ten need one; the profiles' tasks must avoid them."""
    from robustvla.experts.pick_place import supported_tasks

    reasons = supported_tasks("libero_10")
    assert sorted(t for t, why in reasons.items() if why is None) == [0, 1, 4, 5, 6, 7] == list(PROFILES["paper"].long_tasks)
    for name, prof in PROFILES.items():
        assert prof.long_suite == "libero_10" and all(reasons[t] is None for t in prof.long_tasks), (name, prof.long_tasks)


def _episodes(control_clean: int, robust_observation_gain: int, per_row: int = 4) -> pd.DataFrame:
    """Episodes of both columns on one task: the control succeeds ``control_clean`` of ``per_row``
    clean episodes and one per perturbed row; RobustVLA matches it except on the observation rows,
    where it succeeds ``robust_observation_gain`` more."""
    rows = []
    for p in ["clean", *names()]:
        for i in range(per_row):
            base = i < control_clean if p == "clean" else i < 1
            robust = base or (p.startswith("observation/") and i < 1 + robust_observation_gain)
            for policy, ok in zip(LONG_COLUMNS, (base, robust)):
                rows.append({"policy": policy, "suite": "libero_10", "task": 0, "perturbation": p, "index": i, "seed": 7 * i, "outcome": "success" if ok else "failure", "success": ok})
    return pd.DataFrame(rows)


def test_the_gain_is_paired_per_modality_beside_the_papers_and_a_low_control_is_called_a_floor():
    eps = _episodes(control_clean=3, robust_observation_gain=2)
    gains = long_gains(eps).set_index("modality")
    assert list(gains.index) == ["action", "observation", "environment", "instruction", "all"]
    assert gains.loc["observation", "diff"] == pytest.approx(0.5) and gains.loc["observation", "pairs"] == 24  # 6 rows x 4 episodes, 2 more of 4 each
    assert gains.loc["action", "diff"] == 0 and gains.loc["all", "diff"] == pytest.approx(12 / 68)
    assert gains.loc["observation", "paper"] == PAPER_LONG_GAIN["observation"] and gains.loc["all", "paper"] == 19.61
    md = long_markdown(eps, {"profile": "smoke", "tasks": [0], "suite": "libero_10"})
    assert "pi0 succeeds in 3/4 clean episodes (75%)." in md and "| observation | 24 | +50.0 pts [" in md and "| +39.93 pts |" in md
    assert "A floor" not in md and "## The two fine-tunes" not in md  # no training summary given
    low = long_markdown(_episodes(control_clean=1, robust_observation_gain=2), {"profile": "smoke", "tasks": [0], "suite": "libero_10"})
    assert "**A floor on LIBERO-long**: pi0 succeeds in 25% of its clean trials" in low


def test_the_figures_groups_are_clean_then_each_modality_pooled():
    rates = long_rates(_episodes(control_clean=3, robust_observation_gain=2))
    assert list(dict.fromkeys(rates.group)) == ["clean", "action", "observation", "environment", "instruction"]
    obs = rates[rates.group == "observation"].set_index("policy")
    assert obs.loc["pi0", "rate"] == pytest.approx(0.25) and obs.loc["RobustVLA", "rate"] == pytest.approx(0.75) and obs.loc["pi0", "episodes"] == 24


def test_the_plan_prices_long_episodes_and_demos_at_the_long_episodes_cost(tmp_path, monkeypatch):
    from robustvla.reproduce_plan import DEMO_EPISODES_PER_MIN, LONG_EPISODE_COST, _long_items

    monkeypatch.setenv("ROBUSTVLA_DATA", str(tmp_path / "data"))
    monkeypatch.setenv("ROBUSTVLA_RESULTS", str(tmp_path / "results"))
    items = _long_items(PROFILES["smoke"], [])
    demos, cells = items[0], items[-1]
    assert demos.demos == 1 and demos.demos_per_min == pytest.approx(DEMO_EPISODES_PER_MIN / LONG_EPISODE_COST)
    assert cells.episodes == 2 * len(PROFILES["smoke"].long_perturbations) and cells.episode_cost == LONG_EPISODE_COST
    assert [it.what for it in items[1:4]] == ["train LIBERO-long pi0 from scratch (baseline, 20 steps)", "train LIBERO-long pi0 fine-tune (baseline, 4 steps)",
                                              "train LIBERO-long RobustVLA fine-tune (robustvla, 4 steps)"]
