"""``robustvla demos``: its flags are :class:`~robustvla.data.demos.DemoConfig`'s, plus the profile and the data folder."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from robustvla import pipeline
from robustvla.cli.commands import Command
from robustvla.data.demos import DatasetError, DemoConfig, _check_writable, data_dir
from robustvla.profiles import DEFAULT_PROFILE, Profile


@dataclass(frozen=True)
class DemosCommand(DemoConfig):
    """Generate scripted-expert demonstrations as a LeRobotDataset (one MLflow demos run)."""

    profile: str = DEFAULT_PROFILE  # smoke, cpu or paper: sets suite, tasks, episodes, resolution and visuals
    data_dir: Path | None = None  # data folder (default $ROBUSTVLA_DATA or ./data); the dataset goes to <data_dir>/demos/
    workers: int = 1  # processes, one task each at a time (the profile sets it: cpu 2); the dataset is the same for any count
    negations: ClassVar[dict] = {"full-visuals": "fast_visuals", "full_visuals": "fast_visuals"}

    def __post_init__(self):
        super().__post_init__()
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")

    def demo_config(self) -> DemoConfig:
        return DemoConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(DemoConfig)})


def demos_defaults(prof: Profile) -> dict:
    cfg = pipeline.demo_config(prof)
    return {"suite": cfg.suite, "tasks": list(cfg.tasks), "episodes": cfg.episodes, "resolution": cfg.resolution, "fast_visuals": cfg.fast_visuals, "lite": cfg.lite, "workers": prof.workers, "profile": prof.name}


def run_demos_command(cmd: DemosCommand) -> int:
    from robustvla.data.cli_demos import run_demos  # imports lerobot's dataset writer and MLflow

    root = (cmd.data_dir or data_dir()) / "demos"
    try:
        _check_writable(root)
        path = run_demos(cmd.demo_config(), root, profile=cmd.profile, workers=cmd.workers)
    except DatasetError as err:
        raise ValueError(str(err)) from None
    print(path)
    return 0


COMMANDS = {"demos": Command(DemosCommand, run_demos_command, demos_defaults)}
