"""Table 1's paired comparison: rates, intervals, McNemar and averages from stored episodes."""

from __future__ import annotations

import json

import pytest

from robustvla.eval.harness import cell_dir
from robustvla.eval.specs import Cell
from robustvla.eval.stats import mcnemar_exact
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


def test_table1_config_covers_clean_and_the_17():
    from robustvla.eval.sweep import expand_perturbations

    cfg = table1_config("smoke", ["random", "expert"])
    assert cfg.tasks == [0] and cfg.episodes == 1 and cfg.record_episodes == 0
    assert len(expand_perturbations(cfg.perturbations, cfg.levels)) == 18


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


def test_table1_report_is_rebuilt_from_its_saved_run_alone(tmp_path):
    """A report written from a sweep's episodes and one rebuilt from the saved CSV/JSON files
    (what ``reproduce --from-committed`` does) are the same text, and the figure is redrawn."""
    import pandas as pd

    from robustvla.eval.sweep import episode_table
    from robustvla.eval.table1 import Table1Run, write_table1_report

    outs = {"A": {("clean", 0): [1, 1, 0], ("action/gaussian", 0): [0, 0, 1]}, "B": {("clean", 0): [1, 1, 1], ("action/gaussian", 0): [1, 0, 1]}}
    cells = [_store(tmp_path / "results", pol, p, t, o) for pol, by in outs.items() for (p, t), o in by.items()]
    training = pd.DataFrame([{"policy": "pi0 baseline", "run": "r0", "start": "scratch", "method": "baseline", "steps": 100, "lr": 3e-4, "warmup": 10, "min_lr": 3e-5,
                              "minutes": 1.5, "steps_per_s": 6.0, "losses": "clean 0.500", "pulls": ""}])
    run = Table1Run(profile="smoke", method="dr", baseline="mlflow:base", control="A", robust="B", suite="libero_spatial", tasks=[0], episodes=3,
                    episodes_parameter=3, finetune_steps=4, finetune_lr=1e-4, machine="a test machine", episode_rows=episode_table(tmp_path / "results", cells), training=training)
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir(), second.mkdir()
    written = write_table1_report(run, first).read_text()
    saved = run.save(second)
    assert [p.name for p in saved] == ["table1_dr_episodes.csv", "table1_dr_training.csv", "table1_dr_run.json"]
    rebuilt = write_table1_report(Table1Run.load(second, "table1_dr"), second)
    assert rebuilt.read_text() == written and (second / "table1_dr.png").stat().st_size > 1000
    assert "# Table 1 (profile `smoke`, ablation dr)" in written and "-p method=dr -p episodes=3" in written
    assert "| action/gaussian | 3 | 33% [" in written and "Input-perturbation arms" not in written  # the empty pulls stay empty
