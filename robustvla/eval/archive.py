"""Episode records committed with the reports, so that evaluation adds up across machines.

A cell's episodes live under the results folder (``$ROBUSTVLA_RESULTS``, one JSON record per
episode), which a fresh machine does not have. Table 1 alone is thousands of episodes, more
than one sitting on 2 cores computes. The archive keeps them in the repository, one JSON-lines
file per cell under ``reports/<profile>/episodes/<cell key>.jsonl``: a header line with the
archive version and the cell's params, then the finished episodes (successes and failures;
errors are never archived), in index order.

- :func:`archive_results` adds the finished episodes of a results folder to the archive. A record
  already archived is never replaced, so re-archiving is safe and the archive only grows.
- :func:`restore_cell` writes a cell's archived episodes that its results folder lacks, before
  the harness looks for what is missing (:func:`robustvla.eval.harness.run_cells` calls it), so
  only new episodes are computed.

A cell key hashes the policy's content, the env settings, the simulation version and the
perturbation as resolved (:meth:`robustvla.eval.specs.Cell.key`), so an archived episode is
restored only into the very cell it was computed for. A damaged line is named and its episode
runs again; nothing archived is ever rewritten.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from robustvla.profiles import PROJECT_ROOT

ARCHIVE_VERSION = 1


def archive_dir(profile: str) -> Path:
    """``reports/<profile>/episodes``: where a profile's episode records are committed."""
    return PROJECT_ROOT / "reports" / profile / "episodes"


def read_archive(path: Path) -> tuple[dict, dict[int, dict], list[int]]:
    """(cell params, {index: record}, damaged line numbers) of one archive file."""
    lines = Path(path).read_text().splitlines()
    try:
        header = json.loads(lines[0])
        params = header["cell"]
        version = header["archive_version"]
    except (IndexError, KeyError, TypeError, json.JSONDecodeError):
        raise ValueError(f"{path} is not an episode archive: its first line is not the header") from None
    if version > ARCHIVE_VERSION:
        raise ValueError(f"{path} is archive version {version}; this robustvla reads up to {ARCHIVE_VERSION}")
    records, damaged = {}, []
    for n, line in enumerate(lines[1:], start=2):
        try:
            rec = json.loads(line)
            records[int(rec["index"])] = rec
        except (KeyError, TypeError, ValueError):
            damaged.append(n)
    return params, records, damaged


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _archive_path(cell, dest: str | Path) -> Path:
    """The archive file of ``cell`` in the archive folder ``dest``: ``<Cell.key>.jsonl``."""
    return Path(dest) / f"{cell.key}.jsonl"


def archive_results(root: str | Path, dest: str | Path) -> dict[str, int]:
    """Add the finished episodes of every cell under the results folder ``root`` to the archive
    ``dest``; returns {cell key: episodes newly archived} for the cells that gained some."""
    from robustvla.eval.harness import cell_from_params, episode_outcome, scan_episodes  # cycle: the harness restores from here

    added = {}
    for cell_json in sorted(Path(root).glob("*/cell.json")):
        params = json.loads(cell_json.read_text())
        params["episodes"] = 1 + max((int(p.stem) for p in (cell_json.parent / "episodes").glob("[0-9]*.json")), default=-1)
        if params["episodes"] == 0:
            continue
        cell = cell_from_params(params)
        found, _ = scan_episodes(cell, root)
        done = {i: r for i, r in found.items() if episode_outcome(r) != "error"}
        path = _archive_path(cell, dest)
        kept: dict[int, dict] = read_archive(path)[1] if path.exists() else {}
        new = {i: r for i, r in done.items() if i not in kept}
        if not new:
            continue
        merged = {**new, **kept}  # an archived record is never replaced
        header = {"archive_version": ARCHIVE_VERSION, "cell": {**cell.to_params(), "episodes": max(merged) + 1}}
        body = [json.dumps(header, sort_keys=True)] + [json.dumps(merged[i], sort_keys=True, default=str) for i in sorted(merged)]
        _write_atomic(path, "\n".join(body) + "\n")
        added[cell.key] = len(new)
    return added


def archived_episodes(cell, dest: str | Path) -> dict[int, dict]:
    """{index: record} of the archived episodes of ``cell`` among its first ``cell.episodes``
    (successes and failures only: errors are never archived); {} when it has no archive."""
    path = _archive_path(cell, dest)
    if not path.exists():
        return {}
    return {i: rec for i, rec in read_archive(path)[1].items() if i < cell.episodes}


def restore_cell(cell, root: str | Path, dest: str | Path) -> int:
    """Write the archived episodes of ``cell`` (its first ``cell.episodes``) that the results
    folder ``root`` lacks; returns how many. No archive for the cell: 0."""
    from robustvla.eval.harness import _write_json_atomic, cell_dir  # cycle: the harness restores from here

    path = _archive_path(cell, dest)
    if not path.exists():
        return 0
    _, records, damaged = read_archive(path)
    for n in damaged:
        print(f"robustvla: damaged line {n} of episode archive {path}: that episode runs again", file=sys.stderr)
    folder = cell_dir(cell, root) / "episodes"
    restored = 0
    for i, rec in sorted(records.items()):
        target = folder / f"{i:05d}.json"
        if i < cell.episodes and not target.exists():
            _write_json_atomic(target, rec)
            restored += 1
    return restored


__all__ = ["ARCHIVE_VERSION", "archive_dir", "archive_results", "archived_episodes", "read_archive", "restore_cell"]
