"""The BYOVLA probe statistics (robustvla.eval.byovla_probe): reuse of committed rows."""

import pandas as pd
import pytest

from robustvla.eval import byovla_probe as bp
from robustvla.reports import write_byovla_probe_report


def _rows():
    return pd.DataFrame([{"policy": "e", "spec": "expert", "task": 0, "episode": 0, "query": q, "region": "background/table", "kind": "background", "pixels": 100,
                          "delta": d, "sensitive": d >= 0.002, "edited": d >= 0.002, "success": True} for q, d in enumerate([0.0, 0.0031, 0.0017])], columns=list(bp.PROBE_COLUMNS))


def test_committed_probe_rows_are_reused_only_when_made_with_the_same_settings(tmp_path, monkeypatch):
    args = ({"e": "expert"}, "libero_spatial", [0], 1, 64, 5, {"lite": True, "fast_visuals": True})
    settings = bp.probe_settings(*args)
    assert settings["versions"]["e"].startswith("byovla-") and settings["tasks"] == [0]
    write_byovla_probe_report(_rows(), tmp_path, "smoke", {"command": "c", "machine": "m", "threshold": 0.002, "settings": settings})
    page = (tmp_path / "byovla_probe.md").read_text()
    assert "| e | 1 | 3 | 1 (33.3%) |" in page and "| 33.3% |" in page  # 1 of 3 queries edited; 1 of 3 regions at Delta exactly 0
    assert "(libero_spatial tasks [0], 1 per task:" in page  # what ran, from the settings the rows were made with
    assert (tmp_path / "fig_byovla_probe.png").stat().st_size > 1000

    def must_not_run(*a, **k):
        raise AssertionError("the committed rows have these settings: nothing to run")

    monkeypatch.setattr(bp, "probe_episodes", must_not_run)
    rows, made = bp.probe_or_committed(tmp_path, *args)
    pd.testing.assert_frame_equal(rows, _rows())
    assert made["command"] == "c" and made["settings"] == settings
    # another episode count, another policy, other env settings: the committed rows do not stand for them
    assert bp.committed_probe(tmp_path, {**settings, "episodes": 2}) is None
    assert bp.committed_probe(tmp_path, bp.probe_settings({"e": "random"}, *args[1:])) is None
    assert bp.committed_probe(tmp_path, bp.probe_settings(args[0], *args[1:6], {"lite": False, "fast_visuals": True})) is None
    with pytest.raises(AssertionError, match="nothing to run"):
        bp.probe_or_committed(tmp_path, *args[:3], 2, *args[4:])


def test_the_plan_prices_the_probe_until_rows_of_its_policies_and_settings_are_committed(tmp_path):
    from robustvla.profiles import get_profile
    from robustvla.reproduce_plan import _probe_items

    prof, specs = get_profile("smoke"), {"pi0": "expert", "OpenVLA-style": "random"}
    todo = _probe_items(prof, specs, tmp_path)
    assert [i.episodes for i in todo] == [len(prof.tasks)] * 2 and all(i.byovla_episodes == i.episodes for i in todo)
    assert [i.episodes for i in _probe_items(prof, {**specs, "pi0": None}, tmp_path)] == [len(prof.tasks)] * 2  # a policy not trained yet: all to do
    settings = bp.probe_settings(specs, prof.suite, prof.tasks, bp.probe_episodes_per_task(prof), prof.resolution, prof.n_action_steps, prof.env_kwargs(), prof.eval_max_steps)
    (tmp_path / "smoke").mkdir()
    write_byovla_probe_report(_rows(), tmp_path / "smoke", prof, {"settings": settings})
    done = _probe_items(prof, specs, tmp_path)
    assert len(done) == 1 and done[0].episodes == 0 and "committed rows" in done[0].found
