"""The ``robustvla`` command: ``robustvla <command> --help`` lists each command's flags.

Each command's flags are generated from its config dataclass (:mod:`robustvla.cli.commands`;
``demos``, ``train`` and ``eval`` take the library's own ``DemoConfig``, ``TrainArgs`` and
``SweepConfig``), with the help text of the fields' comments and, where the command reads
``--profile``, the profile's sizes as defaults.
"""

from __future__ import annotations

import importlib
import sys

from robustvla.cli.flags import parse_flags
from robustvla.profiles import DEFAULT_PROFILE, get_profile

# command: (the module that defines it, what it does); a module is imported only when its command
# runs, so `robustvla --help` or `robustvla envs` does not import torch and lerobot
COMMANDS = {
    "envs": ("robustvla.cli.commands", "list LIBERO suites and their tasks"),
    "quickstart": ("robustvla.cli.commands", "run, record (Rerun) and log (MLflow) one random-action LIBERO episode"),
    "demos": ("robustvla.cli.demos", "generate scripted-expert demonstrations as a LeRobotDataset"),
    "train": ("robustvla.cli.train", "train a policy from demonstrations (one MLflow run, resumable)"),
    "eval": ("robustvla.cli.evaluate", "evaluate policies under perturbations for N paired episodes (resumable cells)"),
    "sweep": ("robustvla.cli.commands", "run a grid of evaluation cells from a YAML/TOML file"),
    "results": ("robustvla.cli.commands", "print the tidy table of evaluation results"),
    "reproduce": ("robustvla.cli.commands", "run every notebook at a profile (the main job); --plan, --from-committed"),
    "runs": ("robustvla.cli.runs", "export finished training runs as bundles to commit, or import bundles into the local MLflow store"),
    "view": ("robustvla.cli.commands", "open a Rerun recording (a .rrd file or an MLflow run id); --replay re-simulates an evaluated episode into one"),
}


def usage() -> str:
    lines = ["usage: robustvla COMMAND [flags]   (robustvla COMMAND --help for its flags)", "",
             "Robustness of VLA policies under multi-modal perturbations (RobustVLA reproduction).", "", "commands:"]
    lines += [f"  {name:<11} {summary}" for name, (_, summary) in COMMANDS.items()]
    return "\n".join(lines)


def load_command(name: str):
    """The :class:`~robustvla.cli.commands.Command` called ``name``."""
    return importlib.import_module(COMMANDS[name][0]).COMMANDS[name]


def given_profile(argv: list[str]) -> str | None:
    """The value of ``--profile`` in ``argv`` (the last one given), or None."""
    found = None
    for i, tok in enumerate(argv):
        if tok == "--profile" and i + 1 < len(argv):
            found = argv[i + 1]
        elif tok.startswith("--profile="):
            found = tok.partition("=")[2]
    return found


def parse_command(name: str, argv: list[str]):
    """The config of command ``name`` from its flags (``--profile`` first sets the defaults)."""
    cmd = load_command(name)
    prof = get_profile(given_profile(argv) or DEFAULT_PROFILE) if cmd.profile_flag else None
    epilog = f"Defaults shown are profile {prof.name}'s; --profile sets them." if prof else None
    return parse_flags(cmd.config, argv, prog=f"robustvla {name}", defaults=cmd.defaults(prof), epilog=epilog)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"robustvla: unknown command {name!r}; valid: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    try:
        return load_command(name).run(parse_command(name, rest))
    except ValueError as err:  # bad input: flags, specs, configs, damaged datasets or checkpoints
        print(f"robustvla {name}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a full disk, an unwritable folder: nothing written is damaged
        print(f"robustvla {name}: error: {type(err).__name__}: {err}", file=sys.stderr)
        return 2


__all__ = ["main", "parse_command", "usage"]
