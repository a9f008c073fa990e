"""The episode archive: finished episodes committed per cell are restored on another machine
instead of being run again; the archive only grows and names a damaged line."""

from __future__ import annotations

import json

import pytest

from robustvla.eval import harness
from robustvla.eval.archive import archive_results, read_archive, restore_cell
from robustvla.eval.specs import Cell, EnvSettings

ENV = EnvSettings(resolution=32, n_action_steps=2, max_steps=4)


def _cell(episodes: int) -> Cell:
    return Cell("random", "random-1", "libero_spatial", 0, "action/gaussian", episodes=episodes, env=ENV)


def _records(cell: Cell, root) -> dict[int, dict]:
    return {e["index"]: e for e in harness.load_episodes(cell, root)}


def test_archived_episodes_are_restored_not_run_again_and_the_archive_only_grows(tmp_path, capsys):
    here, there, archive = tmp_path / "here", tmp_path / "there", tmp_path / "archive"
    try:
        harness.run_cells([_cell(3)], here, log_mlflow=False, progress=False, archive=False)
        assert archive_results(here, archive) == {_cell(3).key: 3}
        assert archive_results(here, archive) == {}  # nothing new: the file is left as it is
        first = (archive / f"{_cell(3).key}.jsonl").read_text()
        # another machine: the 3 archived episodes come back as they were (timers too), 2 more run
        harness.run_cells([_cell(5)], there, log_mlflow=False, progress=False, archive=archive)
        got, old = _records(_cell(5), there), _records(_cell(3), here)
        assert all(got[i] == old[i] for i in range(3)) and sorted(got) == [0, 1, 2, 3, 4]
        assert archive_results(there, archive) == {_cell(5).key: 2}
        params, records, damaged = read_archive(archive / f"{_cell(3).key}.jsonl")
        assert sorted(records) == [0, 1, 2, 3, 4] and damaged == [] and params["episodes"] == 5
        assert all(records[i] == old[i] for i in range(3)) and first.splitlines()[1:] == (archive / f"{_cell(3).key}.jsonl").read_text().splitlines()[1:4]
        # a damaged line is named, and only that episode runs again
        path = archive / f"{_cell(3).key}.jsonl"
        lines = path.read_text().splitlines()
        path.write_text("\n".join(lines[:2] + ["{not json"] + lines[3:]) + "\n")
        fresh = tmp_path / "fresh"
        assert restore_cell(_cell(5), fresh, archive) == 4
        assert "damaged line 3 of episode archive" in capsys.readouterr().err
        assert sorted(p.name for p in (harness.cell_dir(_cell(5), fresh) / "episodes").glob("*.json")) == ["00000.json", "00002.json", "00003.json", "00004.json"]
    finally:
        harness._close_cached_envs()


def test_errors_are_never_archived_and_a_foreign_file_is_named(tmp_path):
    root, archive = tmp_path / "results", tmp_path / "archive"
    cell = _cell(2)
    folder = harness.cell_dir(cell, root)
    (folder / "episodes").mkdir(parents=True)
    (folder / "cell.json").write_text(json.dumps(cell.to_params()))
    (folder / "episodes" / "00000.json").write_text(json.dumps({"index": 0, "success": True, "length": 3, "outcome": "success"}))
    (folder / "episodes" / "00001.json").write_text(json.dumps({"index": 1, "success": False, "length": 0, "outcome": "error", "error": "RuntimeError: x"}))
    assert archive_results(root, archive) == {cell.key: 1}
    assert sorted(read_archive(archive / f"{cell.key}.jsonl")[1]) == [0]
    (archive / "other.jsonl").write_text("{}\n")
    with pytest.raises(ValueError, match="is not an episode archive"):
        read_archive(archive / "other.jsonl")


def test_the_plan_counts_archived_episodes_a_fresh_machine_has_not_restored_yet(tmp_path):
    from robustvla.reproduce_plan import _episodes_done

    here, fresh, archive = tmp_path / "here", tmp_path / "fresh", tmp_path / "archive"
    try:
        harness.run_cells([_cell(3)], here, log_mlflow=False, progress=False, archive=False)
        archive_results(here, archive)
        # a fresh machine: its results folder is empty, but the harness would restore the 3 archived episodes
        assert _episodes_done(_cell(5), fresh, archive) == 3 and _episodes_done(_cell(2), fresh, archive) == 2
        assert _episodes_done(_cell(5), fresh, tmp_path / "no-archive") == 0
        # episodes in both places count once; one only in the results folder counts too
        harness.run_cells([_cell(4)], here, log_mlflow=False, progress=False, archive=False)
        assert _episodes_done(_cell(5), here, archive) == 4
    finally:
        harness._close_cached_envs()
