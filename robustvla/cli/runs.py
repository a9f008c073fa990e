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
    """Export finished training runs as bundles to commit (reports/<profile>/runs), import bundles
    into the local MLflow store (the pipeline does this by itself), or list the bundles."""

    action: str  # export, import or list
    profile: str = DEFAULT_PROFILE  # whose training runs and bundles folder
    folder: Path | None = None  # the bundles folder (default reports/<profile>/runs)
    run: list[str] | None = None  # export: these MLflow run ids (default: every finished training run of the profile)
    positional: ClassVar[tuple] = ("action",)

    def __post_init__(self):
        if self.action not in RUNS_ACTIONS:
            raise ValueError(f"unknown runs action {self.action!r}; valid: {', '.join(RUNS_ACTIONS)}")


def run_runs(cmd: RunsCommand) -> int:
    from robustvla import pipeline
    from robustvla.track.bundles import export_runs, import_bundles, read_bundle  # heavy: mlflow

    folder = cmd.folder or pipeline.committed_runs(cmd.profile)
    if cmd.action == "export":
        for path in export_runs(cmd.profile, folder, cmd.run):
            print(f"{path} ({sum(f.stat().st_size for f in path.rglob('*') if f.is_file()) / 2**20:.1f} MiB)")
    elif cmd.action == "import":
        for path, run_id, imported in import_bundles(folder):
            print(f"{'imported' if imported else 'present '} {run_id} {path.name}")
    else:
        for path in sorted(p for p in folder.iterdir() if (p / "run.json").exists()) if folder.is_dir() else []:
            meta = read_bundle(path)
            print(f"{path.name}: {meta['experiment']}, from run {meta['run_id']}, {meta['params'].get('train.steps', '?')} steps")
    return 0


COMMANDS = {"runs": Command(RunsCommand, run_runs)}
