"""``robustvla train``: its flags are :class:`~robustvla.robust.trainer.TrainArgs`' (every field), plus how to run."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path

from robustvla.cli.commands import Command
from robustvla.profiles import Profile
from robustvla.robust.trainer import NonFiniteLossError, TrainArgs, train

TRAIN_POLICIES = ("pi0", "pi0_fast", "openvla")  # robustvla.policies.POLICIES
TRAIN_NORMALIZATIONS = ("MEAN_STD", "QUANTILES")  # lerobot pi0's and pi05's state/action normalisation


@dataclass
class TrainCommand(TrainArgs):
    """Train a policy from demonstrations (one MLflow run; resumes an unfinished one with the same params)."""

    force: bool = False  # train even if a finished run with these params exists
    resume: bool = True  # resume an unfinished run with the same params (--no-resume: start a new run)
    progress: bool = True  # show a progress bar
    num_threads: int | None = None  # torch CPU threads (not a run param)
    out_dir: Path | None = None  # local checkpoint folder (default outputs/train/<run id>)

    def __post_init__(self):
        if self.policy not in TRAIN_POLICIES:
            raise ValueError(f"unknown policy {self.policy!r}; valid: {', '.join(TRAIN_POLICIES)}")
        if self.normalization not in TRAIN_NORMALIZATIONS:
            raise ValueError(f"unknown normalization {self.normalization!r}; valid: {', '.join(TRAIN_NORMALIZATIONS)}")

    def train_args(self) -> TrainArgs:
        return TrainArgs(**{f.name: getattr(self, f.name) for f in dataclasses.fields(TrainArgs)})


def train_defaults(prof: Profile) -> dict:
    return {"policy": prof.policy, "size": prof.policy_size, "steps": prof.train_steps, "batch_size": prof.batch_size, "chunk_size": prof.chunk_size, "n_action_steps": prof.n_action_steps, "profile": prof.name}


def run_train(cmd: TrainCommand) -> int:
    try:
        res = train(cmd.train_args(), resume=cmd.resume, force=cmd.force, progress=cmd.progress, num_threads=cmd.num_threads, out_dir=cmd.out_dir)
    except NonFiniteLossError as err:
        print(f"robustvla train: stopped: {err}", file=sys.stderr)
        return 3
    if res.reused:
        print(f"a finished run with these params exists: MLflow run {res.run_id} (use --force to train again)")
    else:
        print(f"MLflow run {res.run_id}: {len(res.losses)} steps, final loss {res.losses[-1]:.4f}, {res.steps_per_s:.2f} steps/s; checkpoint {res.checkpoint_dir}")
    return 0


COMMANDS = {"train": Command(TrainCommand, run_train, train_defaults)}
