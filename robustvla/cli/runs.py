"""``robustvla runs``: finished training runs as committed bundles (:mod:`robustvla.track.bundles`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from robustvla.cli.commands import Command
from robustvla.profiles import DEFAULT_PROFILE

RUNS_ACTIONS = ("export", "import", "list")


@dataclass
class RunsCommand:
    """Export finished training runs as bundles to commit (reports/<profile>/runs) (with --unfinished,
    a run still training, from its last checkpoint), import bundles
    into the local MLflow store (the pipeline does this by itself), or list the bundles."""

    action: str  # export, import or list
    profile: str = DEFAULT_PROFILE  # whose training runs and bundles folder
    folder: Path | None = None  # the bundles folder (default reports/<profile>/runs)
    run: list[str] | None = None  # export: these MLflow run ids (default: every finished training run of the profile)
    unfinished: bool = False  # export: also a --run that has not finished, from its last checkpoint, for another machine to resume (pause its training first)
    positional: ClassVar[tuple] = ("action",)

    def __post_init__(self):
        if self.action not in RUNS_ACTIONS:
            raise ValueError(f"unknown runs action {self.action!r}; valid: {', '.join(RUNS_ACTIONS)}")


def run_runs(cmd: RunsCommand) -> int:
    from robustvla import pipeline
    from robustvla.track.bundles import bundle_folders, export_runs, import_bundles, read_bundle  # heavy: mlflow

    folder = cmd.folder or pipeline.committed_runs(cmd.profile)
    if cmd.action == "export":
        if cmd.unfinished and not cmd.run:
            raise ValueError("--unfinished exports the runs named by --run (an unfinished run is exported only when asked for by id)")
        for path in export_runs(cmd.profile, folder, cmd.run, unfinished=cmd.unfinished):
            print(f"{path} ({sum(f.stat().st_size for f in path.rglob('*') if f.is_file()) / 2**20:.1f} MiB)")
    elif cmd.action == "import":
        for path, run_id, imported in import_bundles(folder):
            print(f"{'imported' if imported else 'present '} {run_id} {path.name}")
    else:
        for path in bundle_folders(folder):
            meta = read_bundle(path)
            done = f"unfinished at step {meta['step']:,} of " if meta.get("status") == "UNFINISHED" else ""
            print(f"{path.name}: {meta['experiment']}, from run {meta['run_id']}, {done}{meta['params'].get('train.steps', '?')} steps")
    return 0


COMMANDS = {"runs": Command(RunsCommand, run_runs)}
