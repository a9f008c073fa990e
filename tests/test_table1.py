"""Table 1: the two-policy paired table from stored episodes, the seven-column statistics on
synthetic episode tables, the budget check, and the report rebuilt from its committed CSVs."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from robustvla.eval.harness import cell_dir
from robustvla.eval.specs import Cell
from robustvla.eval.stats import holm, mcnemar_exact, paired_proportion_difference, wilson_interval
from robustvla.eval.table1 import paired_table, table1_config, table1_markdown


def _store(root, policy, perturbation, task, outcomes):
    cell = Cell(policy=policy, policy_version="v" + policy, suite="libero_spatial", task=task, perturbation=perturbation, episodes=len(outcomes))
    folder = cell_dir(cell, root) / "episodes"
    folder.mkdir(parents=True)
    (folder.parent / "cell.json").write_text(json.dumps({"policy": policy}))
    for i, ok in enumerate(outcomes):
        (folder / f"{i:05d}.json").write_text(json.dumps({"index": i, "init_state": i, "seed": i, "success": bool(ok), "length": 10, "failure_reason": None}))
    return cell


def test_paired_table_pools_tasks_and_tests_paired_episodes(tmp_path):
    a_out = {("clean", 0): [1, 1, 1, 1], ("clean", 1): [1, 1, 1, 0], ("action/gaussian", 0): [0, 0, 1, 1], ("action/gaussian", 1): [0, 0, 0, 1],
             ("observation/shift", 0): [1, 0, 0, 0], ("observation/shift", 1): [1, 1, 0, 0]}
    b_out = {("clean", 0): [1, 1, 1, 1], ("clean", 1): [1, 1, 1, 1], ("action/gaussian", 0): [1, 1, 1, 1], ("action/gaussian", 1): [1, 1, 0, 1],
             ("observation/shift", 0): [1, 0, 0, 0], ("observation/shift", 1): [1, 1, 0, 0]}
    cells = [_store(tmp_path, pol, p, t, outs[(p, t)]) for pol, outs in (("A", a_out), ("B", b_out)) for (p, t) in outs]
    cells.append(_store(tmp_path, "B", "instruction/lexical", 0, [1, 1]))  # only one policy ran it: not paired, left out
    table = paired_table(tmp_path, cells, "A", "B").set_index("perturbation")
    assert list(table.index) == ["clean", "action/gaussian", "observation/shift", "average action", "average observation", "all 2 perturbations"]
    g = table.loc["action/gaussian"]
    assert g.episodes == 8 and g.a_rate == 3 / 8 and g.b_rate == 7 / 8 and g.difference == 0.5
    assert (g.a_only, g.b_only) == (0, 4) and g.mcnemar_p == pytest.approx(0.125)
    assert g.a_low < g.a_rate < g.a_high
    allp = table.loc["all 2 perturbations"]
    assert allp.episodes == 16 and (allp.a_only, allp.b_only) == (0, 4) and allp.a_rate == 6 / 16
    assert table.loc["observation/shift"].mcnemar_p == 1.0 and table.loc["observation/shift"].difference == 0
    md = table1_markdown(table.reset_index(), "pi0", "RobustVLA")
    assert "| action/gaussian | 8 | 38% [" in md and "+50 pts | 0 / 4 | 0.125 |" in md and "**all 2 perturbations**" in md
    with pytest.raises(ValueError, match="no episode was finished by both"):
        paired_table(tmp_path, [c for c in cells if c.policy == "B"] + [cells[0]], "A", "C")


def test_mcnemar_matches_the_binomial_by_hand():
    assert mcnemar_exact([1, 1, 1, 0], [0, 0, 0, 0])["p_value"] == pytest.approx(0.25)  # 3 discordant, one side: 2 * 0.5^3


def test_table1_config_covers_clean_and_the_17_and_the_smoke_subset():
    from robustvla import perturbations as P
    from robustvla.eval.specs import PerturbationSpec
    from robustvla.eval.sweep import expand_perturbations
    from robustvla.perturbations.base import MODALITIES
    from robustvla.profiles import SMOKE_TABLE1_ROWS

    cfg = table1_config("cpu", ["random", "expert"])
    assert cfg.tasks == [0, 1, 2, 3] and cfg.record_episodes == 0
    assert expand_perturbations(cfg.perturbations, cfg.levels) == ["clean", *P.names()]
    smoke = table1_config("smoke", ["random", "expert"])
    assert smoke.tasks == [0] and smoke.episodes == 1 and expand_perturbations(smoke.perturbations, smoke.levels) == list(SMOKE_TABLE1_ROWS)
    assert {PerturbationSpec(r).modality for r in SMOKE_TABLE1_ROWS[1:]} == set(MODALITIES)  # every modality's average has a row


def test_verdict_names_the_significant_rows_and_the_pooled_result(tmp_path):
    from robustvla.eval.table1 import table1_verdict

    outs = {"A": {("clean", 0): [1] * 10, ("action/gaussian", 0): [0] * 10, ("observation/shift", 0): [1] * 10},
            "B": {("clean", 0): [1] * 10, ("action/gaussian", 0): [1] * 10, ("observation/shift", 0): [1] * 9 + [0]}}
    cells = [_store(tmp_path, pol, p, t, o) for pol, by in outs.items() for (p, t), o in by.items()]
    text = table1_verdict(paired_table(tmp_path, cells, "A", "B"), "pi0", "robust")
    assert "Over all 2 perturbations: pi0 50.0%, robust 95.0% (+45.0 pts, 20 paired episodes, 1 / 10 discordant" in text
    assert "the difference is significant at 0.05" in text
    assert "Rows where robust is better at p < 0.05 (uncorrected): action/gaussian (+100 pts, p = 0.002)" in text
    assert "Rows where pi0 is better at p < 0.05 (uncorrected): none." in text
    assert "action +100 pts" in text and "observation -10 pts (p = 1)" in text


def test_training_summary_reads_the_runs(mlflow_store):
    import mlflow

    from robustvla.eval.table1 import training_markdown, training_summary

    mlflow.set_experiment("t")
    with mlflow.start_run() as base:
        mlflow.log_params({"train.method": "baseline", "train.steps": 100, "train.lr": 3e-4, "train.warmup_steps": 10, "train.min_lr": 3e-5})
        mlflow.log_metrics({"train/flow_matching": 0.5, "train/steps_per_s": 6.0})
    with mlflow.start_run() as robust:
        mlflow.log_params({"train.method": "robustvla", "train.steps": 20, "train.lr": 1e-4, "init.source": f"mlflow:{base.info.run_id}"})
        mlflow.log_metrics({"train/clean": 0.2, "train/out": 0.3, "train/in": 0.4, "train/pulls_shift": 15, "train/pulls_gaussian": 5})
    s = training_summary({"pi0": f"mlflow:{base.info.run_id}", "rvla": f"mlflow:{robust.info.run_id}"}).set_index("policy")
    assert s.loc["pi0", "start"] == "scratch" and s.loc["rvla", "start"] == f"mlflow:{base.info.run_id}"
    assert s.loc["pi0", "losses"] == "clean 0.500" and s.loc["rvla", "losses"] == "clean 0.200, out 0.300, in 0.400"
    assert s.loc["rvla", "pulls"] == "shift 15 (75%), gaussian 5 (25%)" and s.loc["pi0", "pulls"] == ""
    md = training_markdown(s.reset_index())
    assert "| rvla | `" in md and "Input-perturbation arms drawn by rvla over its 20 steps (by the UCB balancer): shift 15 (75%)" in md


def _episodes(outcomes: dict[str, dict[str, list[str]]], tasks=(0,)) -> pd.DataFrame:
    """A synthetic episode table: column label -> perturbation -> outcomes by episode index
    (s = success, f = failure, e = error), the same on every task."""
    rows = []
    for col, by in outcomes.items():
        for pert, outs in by.items():
            for t in tasks:
                for i, o in enumerate(outs):
                    rows.append({"policy": col, "method": col.lower(), "train_seed": 0, "run": "r-" + col, "checkpoint": "c-" + col, "suite": "libero_spatial", "task": t,
                                 "perturbation": pert, "index": i, "init_state": i, "seed": 1000 + i, "outcome": {"s": "success", "f": "failure", "e": "error"}[o],
                                 "length": 10, "failure_reason": "max_steps" if o == "f" else None, "error": "KeyError: 'x'" if o == "e" else None})
    return pd.DataFrame(rows)


def test_wilson_bounds_match_the_closed_form():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(1.959963984540054**2 / (10 + 1.959963984540054**2))  # 0.2775
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))


def test_holm_is_step_down_and_monotone():
    adjusted = holm([0.01, 0.04, 0.03, 0.005, float("nan"), 0.9])
    # sorted 0.005, 0.01, 0.03, 0.04, 0.9 (m = 5): x5, x4, x3 (then the running maximum), x2, x1
    assert adjusted[:4] == pytest.approx([0.04, 0.09, 0.09, 0.025]) and np.isnan(adjusted[4]) and adjusted[5] == pytest.approx(0.9)
    assert holm([0.5, 0.6])[1] == 1.0  # capped at 1


def _pairs(both, b_only, a_only, neither):
    a = [1] * both + [0] * b_only + [1] * a_only + [0] * neither
    b = [1] * both + [1] * b_only + [0] * a_only + [0] * neither
    return np.array(a, bool), np.array(b, bool)


def test_paired_difference_interval_is_newcombes():
    d = paired_proportion_difference(*_pairs(36, 12, 2, 0))  # Newcombe (1998), Table II example (a), method 10
    assert d["diff"] == pytest.approx(0.2) and d["ci_low"] == pytest.approx(0.0569, abs=1e-4) and d["ci_high"] == pytest.approx(0.3404, abs=1e-4)
    flipped = paired_proportion_difference(*_pairs(36, 12, 2, 0)[::-1])
    assert flipped["diff"] == pytest.approx(-0.2) and flipped["ci_low"] == pytest.approx(-d["ci_high"]) and flipped["ci_high"] == pytest.approx(-d["ci_low"])
    wide = paired_proportion_difference(*_pairs(6, 8, 4, 2))
    assert wide["ci_low"] < 0 < wide["diff"] < wide["ci_high"] and np.isnan(paired_proportion_difference([], [])["diff"])


def test_columns_pair_on_common_indices_and_errors_are_left_out():
    from robustvla.eval.table1_stats import column_rates, paired_comparisons

    eps = _episodes({"pi0": {"clean": list("sssfffsfsf"), "action/bias": list("ffffffffff")},
                     "DR": {"clean": list("ssess"), "action/bias": list("sssss")}})  # DR: 5 episodes, one errored
    rates = column_rates(eps, ["pi0", "DR"]).set_index(["row", "policy"])
    assert rates.loc[("clean", "DR")].episodes == 4 and rates.loc[("clean", "DR")].errors == 1 and rates.loc[("clean", "DR")].rate == 1.0
    assert rates.loc[("clean", "pi0")].episodes == 10 and rates.loc[("clean", "pi0")].rate == 0.5
    v = paired_comparisons(eps, [("pi0", "DR")]).set_index("row")
    clean = v.loc["clean"]  # pairs on indices 0, 1, 3, 4 (2 errored in DR; 5..9 only pi0 ran)
    assert clean.pairs == 4 and clean.a_rate == 0.5 and clean.b_rate == 1.0 and (clean.a_only, clean.b_only) == (0, 2)
    assert v.loc["action/bias"].pairs == 5 and v.loc["action/bias"].b_only == 5 and v.loc["action/bias"].p == pytest.approx(0.0625)
    assert v.loc["all 1 perturbations"].pairs == v.loc["average action"].pairs == 5  # clean is in no average


def test_statistics_holm_over_the_per_row_tests_and_the_unseen_rows():
    from robustvla.eval.table1_stats import UNSEEN_ROW, table1_rows, table1_statistics

    perts = ["clean", "action/bias", "environment/external_force", "environment/lighting", "instruction/lexical"]
    good, bad = list("ssssssssss"), list("ffffffffff")
    eps = _episodes({"pi0": {p: bad for p in perts}, "RobustVLA": {p: good for p in perts}, "w/o UCB": {p: bad for p in perts},
                     "pi0 (seed 1)": {p: list("sffff") for p in perts}})
    rows = table1_rows(perts)
    assert [r[0] for r in rows] == perts + ["average action", "average environment", "average instruction", UNSEEN_ROW, "all 4 perturbations"]
    assert dict((r[0], r[2]) for r in rows)[UNSEEN_ROW] == ("environment/external_force", "environment/lighting")
    s = table1_statistics(eps, ["pi0", "w/o UCB", "RobustVLA", "pi0 (seed 1)"], "pi0", "RobustVLA", {"pi0": "pi0 (seed 1)"})
    per_row = s.versus_control[s.versus_control.kind == "row"]
    assert len(per_row) == 2 * 5 and s.versus_control[s.versus_control.kind != "row"].p_holm.isna().all()  # the second seed is no method
    rv = per_row[per_row.b == "RobustVLA"]
    assert np.allclose(rv.p, 2 * 0.5**10) and np.allclose(rv.p_holm, 10 * 2 * 0.5**10)  # 5 equal p-values first of 10
    assert (per_row[per_row.b == "w/o UCB"].p_holm == 1.0).all()
    assert set(s.versus_robust.a) == {"w/o UCB"} and set(s.versus_robust.kind) == {"average", "unseen", "all"}
    seeds = s.seeds[s.seeds.kind == "all"].iloc[0]
    assert seeds.pairs == 4 * 5 and seeds["diff"] == pytest.approx(0.2) and s.seed_spread() == pytest.approx(0.2)
    with pytest.raises(ValueError, match="unknown perturbations"):
        table1_rows(["clean", "action/nope"])


def test_budget_check_reads_the_last_two_blocks():
    from robustvla.robust.history import budget_check

    steps = np.arange(10, 4001, 10)
    h = pd.DataFrame({"clean": 0.2, "in": np.where(steps > 3000, 0.404, 0.4), "out": np.where(steps > 3000, 0.33, 0.3)}, index=steps)
    # arm a gets every pull up to step 2000, then half of them in (2000, 3000], then a quarter in (3000, 4000]
    h["pulls_a"] = np.where(steps <= 2000, steps, np.where(steps <= 3000, 2000 + (steps - 2000) / 2, 2500 + (steps - 3000) / 4))
    h["pulls_b"] = steps - h["pulls_a"]
    r = budget_check(h, block=1000)
    assert r["in_change"] == pytest.approx(0.01) and r["out_change"] == pytest.approx(0.1) and r["arm_tv"] == pytest.approx(0.25) and r["enough"] is False
    calm = budget_check(h[["clean", "in"]], block=1000)
    assert calm["enough"] is True and np.isnan(calm["out_change"]) and np.isnan(calm["arm_tv"])
    assert budget_check(h[["clean"]], block=1000)["enough"] is None  # the clean objective: nothing to check
    short = budget_check(h.loc[:1500], block=1000)
    assert short["enough"] is None and "fewer than two blocks" in short["note"]


def test_table1_columns_follow_the_paper_and_add_the_second_seeds():
    from robustvla.eval.table1 import seed_pairs, table1_columns

    cols = table1_columns("cpu")
    assert [c.label for c in cols] == ["pi0", "DR", "BYOVLA", "w/o in", "w/o out", "w/o UCB", "RobustVLA", "pi0 (seed 1)", "RobustVLA (seed 1)"]
    assert [c.episodes for c in cols] == [10, 5, 5, 5, 10, 10, 10, 5, 5] and cols[-1].train_seed == 1 and cols[-1].method == "robustvla"
    assert seed_pairs(cols) == {"pi0": "pi0 (seed 1)", "RobustVLA": "RobustVLA (seed 1)"}
    assert [c.label for c in table1_columns("smoke", ["pi0", "w/o UCB"], seeds=[0])] == ["pi0", "w/o UCB"]
    assert [c.label for c in table1_columns("smoke")] == ["pi0", "BYOVLA", "w/o UCB", "RobustVLA", "pi0 (seed 1)", "RobustVLA (seed 1)"]  # CI keeps 4 of 7
    with pytest.raises(ValueError, match="valid: pi0, DR, BYOVLA"):
        table1_columns("smoke", ["pi0", "w/o nothing"])
    with pytest.raises(ValueError, match="needs its control column"):
        table1_columns("smoke", ["RobustVLA"])


def _synthetic_run():
    from robustvla.eval.table1 import Table1Column, Table1Run, table1_columns

    cols = table1_columns("cpu")
    outcomes = {}
    rng = np.random.default_rng(0)
    perts = ["clean", "action/bias", "observation/shift", "environment/lighting"]
    for c in cols:
        if c.label == "BYOVLA":
            continue
        p = {"pi0": 0.5, "RobustVLA": 0.7}.get(c.label.split(" (")[0], 0.6)
        outcomes[c.label] = {pert: ["e" if (pert, i, c.label) == ("clean", 1, "DR") else ("s" if rng.random() < p else "f") for i in range(c.episodes)] for pert in perts}
    eps = _episodes(outcomes, tasks=(0, 1))
    eps["machine"] = np.where(eps.task == 0, "machine A", "")  # task 1's records predate the machine field
    columns = [Table1Column(**{**c.__dict__, "spec": f"mlflow:r-{c.label}", "run": f"r-{c.label}", "status": "evaluated" if c.label in outcomes else "not yet evaluated (unknown wrapper)"}) for c in cols]
    training = pd.DataFrame([{"policy": "pi0 baseline", "run": "r0", "start": "scratch", "method": "baseline", "steps": 100, "lr": 3e-4, "warmup": 10, "min_lr": 3e-5,
                              "minutes": 1.5, "steps_per_s": 6.0, "losses": "clean 0.500", "pulls": ""}])
    budget = pd.DataFrame([{"policy": "RobustVLA", "method": "robustvla", "run": "r-RobustVLA", "steps": 5000, "block": 1000, "in_change": 0.02, "out_change": 0.01,
                            "arm_tv": 0.05, "clean_change": 0.01, "enough": True, "note": ""},
                           {"policy": "pi0", "method": "baseline", "run": "r-pi0", "steps": 5000, "block": 1000, "in_change": float("nan"), "out_change": float("nan"),
                            "arm_tv": float("nan"), "clean_change": 0.01, "enough": None, "note": "no robust term (L_in, L_out or arm pulls) logged"}])
    return Table1Run(profile="smoke", baseline="mlflow:base", suite="libero_spatial", tasks=[0, 1], finetune_steps=5000, finetune_lr=1e-4, machine="a test machine",
                     parameters={"columns": None}, columns=columns, episode_rows=eps, training=training, budget=budget)


def test_table1_report_is_rebuilt_from_its_committed_csvs_alone(tmp_path):
    """A report written from the episode rows and one rebuilt from the saved CSV/JSON files
    (what ``reproduce --from-committed`` does) are the same text, and the figure is redrawn."""
    from robustvla.eval.table1 import Table1Run, write_table1_report

    run = _synthetic_run()
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir(), second.mkdir()
    written = write_table1_report(run, first).read_text()
    saved = run.save(second)
    assert [p.name for p in saved] == ["table1_episodes.csv", "table1_training.csv", "table1_budget.csv", "table1_run.json"]
    csv = pd.read_csv(saved[0])
    assert list(csv.columns)[:12] == ["policy", "method", "train_seed", "run", "checkpoint", "suite", "task", "perturbation", "index", "init_state", "seed", "outcome"]
    assert len(csv) == 2 * 4 * (10 + 5 + 5 + 10 + 10 + 10 + 5 + 5)  # tasks x rows x episodes of the evaluated columns
    rebuilt = write_table1_report(Table1Run.load(second), second)
    assert rebuilt.read_text() == written and (second / "table1.png").stat().st_size > 1000
    assert "| perturbation | pi0 | DR | w/o in | w/o out | w/o UCB | RobustVLA | pi0 (seed 1) | RobustVLA (seed 1) |" in written
    assert "Not yet evaluated: BYOVLA (unknown wrapper)." in written and "| BYOVLA | byovla | 0 | 5 |" in written
    assert "A method difference smaller than the seed spread" in written and "Holm's correction" in written
    assert "Errored episodes (never in a rate): DR 2." in written and " (2 err) |" in written  # clean, index 1, on both tasks
    assert "| RobustVLA | 5,000 | 1,000 | 2.0% | 1.0% | 0.050 | 1.0% | yes |" in written and "| pi0 | 5,000 | 1,000 | - | - | - | 1.0% | n/a (no robust term" in written
    assert "Report assembled on a test machine. Episodes by the machine that computed them: 240 on machine A; 240 not recorded" in written
    assert "| **unseen (force, objects, lighting)** |" in written and "| RobustVLA - DR |" in written and "| pi0 (seed 1) - pi0 |" in written


def test_report_numbers_are_the_episode_tables(tmp_path):
    """The report's pooled pi0-vs-RobustVLA numbers are the paired statistics of the CSV's rows."""
    from robustvla.eval.table1 import Table1Run, table1_statistics_of

    run = _synthetic_run()
    run.save(tmp_path)
    eps = pd.read_csv(tmp_path / "table1_episodes.csv")
    done = eps[eps.outcome != "error"]
    a = done[(done.policy == "pi0") & (done.perturbation != "clean")].set_index(["task", "perturbation", "index"]).outcome == "success"
    b = done[(done.policy == "RobustVLA") & (done.perturbation != "clean")].set_index(["task", "perturbation", "index"]).outcome == "success"
    a, b = a.align(b, join="inner")
    expected = paired_proportion_difference(a.to_numpy(), b.to_numpy())
    v = table1_statistics_of(Table1Run.load(tmp_path)).versus_control
    row = v[(v.b == "RobustVLA") & (v.kind == "all")].iloc[0]
    assert row.pairs == expected["n"] == 2 * 3 * 10 and row["diff"] == pytest.approx(expected["diff"]) and row.low == pytest.approx(expected["ci_low"])
