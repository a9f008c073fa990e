"""``robustvla eval``: its flags are :class:`~robustvla.eval.sweep.SweepConfig`'s (the env settings as
``--env.resolution`` or ``--resolution``), plus the results folder."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from robustvla.cli.commands import RESULT_COLUMNS, Command, run_and_print
from robustvla.eval.sweep import SweepConfig, profile_sweep_defaults
from robustvla.profiles import Profile


@dataclass
class EvalCommand(SweepConfig):
    """Evaluate policies on tasks under perturbations (or none) for N paired episodes (resumable cells)."""

    results_dir: Path | None = None  # results folder (default $ROBUSTVLA_RESULTS/<profile>)
    aliases: ClassVar[dict] = {
        "policy": "policies", "perturbation": "perturbations", "seed": "base_seed", "record": "record_episodes",
        "resolution": "env.resolution", "n_action_steps": "env.n_action_steps", "max_steps": "env.max_steps", "lite": "env.lite", "fast_visuals": "env.fast_visuals",
    }

    def sweep_config(self) -> SweepConfig:
        return SweepConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(SweepConfig)})


def eval_defaults(prof: Profile) -> dict:
    return {**profile_sweep_defaults(prof), "policies": ["expert"]}


def run_eval(cmd: EvalCommand) -> int:
    return run_and_print(cmd.sweep_config(), cmd.results_dir, RESULT_COLUMNS + ["mean_length"])


COMMANDS = {"eval": Command(EvalCommand, run_eval, eval_defaults)}
