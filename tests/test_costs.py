"""A report's cost: new episodes against reused ones, trained runs against found ones."""

from __future__ import annotations

import json
import time

import numpy as np
import pandas as pd

from robustvla.eval.costs import cost_markdown, run_costs, training_costs


def test_new_episodes_are_those_written_after_the_run_started():
    eps = pd.DataFrame({"finished_at": [10.0, 20.0, 30.0, np.nan], "seconds": [60.0, 120.0, 30.0, 99.0], "machine": ["A", "A", "B", None]})
    cost = run_costs(eps, since=15.0, now=135.0)
    assert cost["episodes"] == 4 and cost["new_episodes"] == 2 and cost["wall_minutes"] == 2.0
    assert cost["new_by_machine"] == {"A": {"episodes": 1, "compute_minutes": 2.0}, "B": {"episodes": 1, "compute_minutes": 0.5}}
    text = "\n".join(cost_markdown(cost))
    assert "- Evaluation: 2 new episodes (1 on A (2.0 min of policy and env time); 1 on B (0.5 min of policy and env time)); 2 of the report's 4 were reused" in text
    assert cost["all_by_machine"] == {"A": {"episodes": 2, "compute_minutes": 3.0}, "B": {"episodes": 1, "compute_minutes": 0.5}, "not recorded": {"episodes": 1, "compute_minutes": 1.6}}
    assert ("- All 4 episodes the report rests on, whenever and wherever computed: 2 on A (3.0 min of policy and env time); 1 on B (0.5 min of policy and env time); "
            "1 on machines not recorded (written before 2026-12-22; 1.6 min of policy and env time).") in text
    saved = json.loads(json.dumps({**cost, "all_by_machine": dict(reversed(cost["all_by_machine"].items()))}, sort_keys=True))
    assert cost_markdown(saved) == cost_markdown(cost)  # the page a rebuild writes from the saved record, whatever order it keeps
    assert "- Training: none (no learned policy)." in text and cost_markdown(None) == []
    older_record = {k: v for k, v in cost.items() if k != "all_by_machine"}  # a committed run record from before the field: its page is unchanged
    assert "- All 4 episodes" not in "\n".join(cost_markdown(older_record))
    old = eps.drop(columns=["finished_at"])  # records older than the field: nothing counts as new
    assert run_costs(old, since=0.0, now=60.0)["new_episodes"] == 0


def test_a_run_started_after_the_report_is_trained_by_it(mlflow_store):
    import mlflow

    before = time.time() - 1
    with mlflow.start_run() as run:
        pass
    policies = {"pi0": f"mlflow:{run.info.run_id}", "expert": "expert"}
    now, later = training_costs(policies, before), training_costs(policies, time.time() + 60)
    assert [t["label"] for t in now] == ["pi0"] and now[0]["trained_now"] and not later[0]["trained_now"]
    text = "\n".join(cost_markdown(run_costs(pd.DataFrame({"finished_at": [], "seconds": [], "machine": []}), before, policies)))
    assert f"- Training: pi0 (0.0 min, run `{run.info.run_id}`) trained by this run (minutes from the run's start to its end" in text


def test_a_fine_tunes_start_is_counted_once_after_the_policies(mlflow_store):
    import mlflow

    before = time.time() - 1
    with mlflow.start_run() as start:
        pass
    tuned = []
    for _ in range(2):  # two fine-tunes from one baseline (a control and RobustVLA)
        with mlflow.start_run() as run:
            mlflow.log_param("train.init_from", f"mlflow:{start.info.run_id}")
        tuned.append(run.info.run_id)
    costs = training_costs({"pi0": f"mlflow:{tuned[0]}", "RobustVLA": f"mlflow:{tuned[1]}", "BYOVLA": f"byovla:mlflow:{tuned[0]}"}, before)
    assert [(t["label"], t["run"]) for t in costs] == [("pi0", tuned[0]), ("RobustVLA", tuned[1]), ("the start of pi0 and RobustVLA", start.info.run_id)]
    assert all(t["trained_now"] for t in costs)
    assert [t["label"] for t in training_costs({"base": f"mlflow:{start.info.run_id}", "pi0": f"mlflow:{tuned[0]}"}, before)] == ["base", "pi0"]  # a start already listed stays once
