"""Fig. 12 from Table 1's fine-tunes: which runs it draws, the seed bands, the report and its rebuild."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from robustvla.plots.training import by_method, seed_band, training_dynamics_figure
from robustvla.profiles import get_profile
from robustvla.reports import REBUILDERS, write_training_dynamics_report
from robustvla.robust.dynamics import dynamics_columns, dynamics_summary

ARMS = ("shift", "gaussian")


def _history(seed: int, steps: int = 2000, gaps: bool = True) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    idx = pd.RangeIndex(1, steps + 1)
    h = pd.DataFrame({"clean": 0.3 + 0.01 * seed + 0.001 * rng.standard_normal(steps), "in": 0.35 + 0.01 * seed, "out": 0.32 + 0.01 * seed,
                      "pulls_shift": np.arange(1, steps + 1) * 0.75, "pulls_gaussian": np.arange(1, steps + 1) * 0.25}, index=idx)
    if gaps:
        for i, arm in enumerate(ARMS):
            h[f"arm_gap/{arm}"] = np.where(idx % 100 == 0, 0.05 * (i + 1) + 0.01 * seed, np.nan)
    return h


def test_the_figure_draws_one_mean_and_band_per_method():
    histories = {"robustvla_seed0": _history(0), "robustvla_seed1": _history(1), "no_ucb_seed0": _history(2, gaps=False)}
    assert list(by_method(histories)) == ["robustvla", "no_ucb"]
    mean, lo, hi = seed_band([histories["robustvla_seed0"]["in"], histories["robustvla_seed1"]["in"]])
    assert mean.iloc[0] == pytest.approx(0.355) and lo.iloc[0] == pytest.approx(0.35) and hi.iloc[0] == pytest.approx(0.36)
    fig = training_dynamics_figure(histories)
    ax_loss, ax_arms, ax_gaps = fig.axes[:3]
    labels = [line.get_label() for line in ax_loss.get_lines()]
    assert "robustvla: clean (mean of 2 seeds)" in labels and "no_ucb: clean" in labels
    assert len(ax_loss.collections) == 3  # a band for each of robustvla's three terms, none for the single no_ucb run
    gap_lines = {line.get_label(): line for line in ax_gaps.get_lines() if not line.get_label().startswith("_")}
    assert set(gap_lines) == set(ARMS) and "mean of 2 seeds" in ax_gaps.get_title()
    assert gap_lines["gaussian"].get_ydata()[0] == pytest.approx(0.105)  # (0.10 + 0.11) / 2
    assert "mean of 2 seeds" in ax_arms.get_title()


def test_dynamics_columns_are_table1s_fine_tunes_with_every_seed_of_the_seeded_methods():
    cols = dynamics_columns("smoke", ("RobustVLA", "w/o UCB"), seeds=[0, 1])
    assert [(c.method, c.train_seed) for c in cols] == [("robustvla", 0), ("robustvla", 1), ("no_ucb", 0)]  # the order asked: Fig. 12 draws the first's arms
    assert [(c.method, c.train_seed) for c in dynamics_columns("smoke", ("w/o UCB", "RobustVLA"), seeds=[0, 1])] == [("no_ucb", 0), ("robustvla", 0), ("robustvla", 1)]
    assert [(c.method, c.train_seed) for c in dynamics_columns("smoke", ("w/o UCB",), seeds=[0, 1])] == [("no_ucb", 0)]
    with pytest.raises(ValueError, match="valid: .*RobustVLA"):
        dynamics_columns("smoke", ("BYOVLA",))  # a run-time wrapper: nothing trained to draw


def test_the_report_is_rebuilt_from_its_committed_data(tmp_path):
    histories = {"robustvla_seed0": _history(0), "robustvla_seed1": _history(1), "no_ucb_seed0": _history(2, gaps=False)}  # not in file-name order
    made = {"command": "robustvla reproduce --profile smoke --notebooks 03_training_dynamics", "machine": "test machine",
            "runs": {"robustvla_seed0": "run0", "robustvla_seed1": "run1", "no_ucb_seed0": "run2"}}
    md, fig = write_training_dynamics_report(histories, tmp_path, "smoke", made)
    first = md.read_text()
    assert "| robustvla_seed1 | run1 | 2,000 |" in first and fig.stat().st_size > 1000
    assert first.index("| robustvla_seed0 | run0") < first.index("| no_ucb_seed0 | run2")
    made["order"] = list(histories)
    made["histories"] = {k: {"columns": list(h.columns), "bundle": None} for k, h in histories.items()}  # no bundles here: the CSVs carry the metrics
    summary = dynamics_summary(histories)
    assert summary.loc["robustvla_seed0", "share_shift"] == pytest.approx(0.75) and summary.loc["robustvla_seed0", "in_change"] == pytest.approx(0.0)
    md.unlink()
    rebuilt = REBUILDERS["03_training_dynamics"](tmp_path, get_profile("smoke"))
    assert rebuilt and md.read_text() == first and json.loads((tmp_path / "training_dynamics_run.json").read_text()) == made


def _bundle(root, name: str, run_id: str, history: pd.DataFrame) -> None:
    """A run bundle as ``robustvla runs export`` writes it, as far as its metrics go."""
    import csv
    import gzip

    folder = root / "runs" / name
    folder.mkdir(parents=True)
    (folder / "run.json").write_text(json.dumps({"run_id": run_id}))
    with gzip.open(folder / "metrics.csv.gz", "wt", newline="") as f:
        out = csv.writer(f)
        out.writerow(["key", "step", "value", "timestamp"])
        for col in sorted(history.columns):  # the bundle's order, not the history's
            key = col if col.startswith("arm_gap/") else f"train/{col}"
            out.writerows([key, step, repr(float(v)), 0] for step, v in history[col].dropna().items())


def test_a_run_whose_bundle_is_committed_beside_the_page_is_not_copied_and_the_page_rebuilds_from_the_bundle(tmp_path):
    histories = {"robustvla_seed0": _history(0), "no_ucb_seed0": _history(2, gaps=False)}
    for key, h in histories.items():
        h.attrs["run"] = f"run-{key}"
    _bundle(tmp_path, "pi0-robustvla-seed0", "run-robustvla_seed0", histories["robustvla_seed0"])
    wrong = histories["no_ucb_seed0"].copy()
    wrong["clean"] += 1e-3  # another run's metrics under the same id: not the page's, so the CSV stays
    _bundle(tmp_path, "pi0-no_ucb-seed0", "run-no_ucb_seed0", wrong)
    (tmp_path / "training_dynamics_robustvla_seed0.csv").write_text("stale")
    made = {"command": "c", "machine": "m", "runs": {k: h.attrs["run"] for k, h in histories.items()}}
    md, _ = write_training_dynamics_report(histories, tmp_path, "smoke", made)
    first = md.read_text()
    assert sorted(p.name for p in tmp_path.glob("training_dynamics_*.csv")) == ["training_dynamics_no_ucb_seed0.csv"]
    sources = json.loads((tmp_path / "training_dynamics_run.json").read_text())["histories"]
    assert sources["robustvla_seed0"] == {"columns": list(histories["robustvla_seed0"].columns), "bundle": "runs/pi0-robustvla-seed0"}
    assert sources["no_ucb_seed0"]["bundle"] is None
    md.unlink()
    assert REBUILDERS["03_training_dynamics"](tmp_path, get_profile("smoke")) and md.read_text() == first
    (tmp_path / "training_dynamics_no_ucb_seed0.csv").unlink()
    with pytest.raises(FileNotFoundError, match="no_ucb_seed0"):  # a page whose metrics are gone says which
        REBUILDERS["03_training_dynamics"](tmp_path, get_profile("smoke"))
