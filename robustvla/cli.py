"""The ``robustvla`` command: ``robustvla <subcommand> --help`` for each.

Subcommands so far: ``envs`` (list LIBERO suites and tasks), ``quickstart`` (one recorded
random episode), ``reproduce`` (every notebook through papermill at a profile), ``view`` (open
a Rerun recording, from a file or an MLflow run).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from robustvla.profiles import DEFAULT_PROFILE, PROFILES


def _cmd_envs(args) -> int:
    from robustvla import envs

    suites = [args.suite] if args.suite else envs.suites()
    for s in suites:
        n = envs.num_tasks(s)
        print(f"{s}: {n} tasks")
        for t in range(n):
            print(f"  {t:2d}  {envs.task_instruction(s, t)}")
    return 0


def _cmd_quickstart(args) -> int:
    from robustvla.quickstart import quickstart_episode

    out = quickstart_episode(profile=args.profile, suite=args.suite, task=args.task, seed=args.seed, init_state=args.init_state, steps=args.steps, out_dir=args.out)
    print(out["result"].summary())
    print(f"MLflow run {out['run_id']}; Rerun recording {out['rrd_path']}")
    return 0


def _cmd_reproduce(args) -> int:
    from robustvla.notebooks import reproduce

    for path in reproduce(args.profile, notebooks=args.notebooks, reports_dir=args.reports_dir):
        print(path)
    return 0


def _cmd_view(args) -> int:
    target = Path(args.target)
    if target.exists():
        rrd = target
    else:
        import mlflow

        from robustvla.track import setup_mlflow

        setup_mlflow()
        try:
            arts = [a.path for a in mlflow.MlflowClient().list_artifacts(args.target, "rerun")]
        except Exception as err:  # mlflow raises its own exception types
            raise SystemExit(f"{args.target!r} is neither a .rrd file nor an MLflow run id with a rerun/ artifact: {err}")
        if not arts:
            raise SystemExit(f"MLflow run {args.target} has no rerun/*.rrd artifact")
        rrd = Path(mlflow.artifacts.download_artifacts(run_id=args.target, artifact_path=arts[0]))
    exe = Path(sys.executable).with_name("rerun")
    cmd = [str(exe) if exe.exists() else "rerun", str(rrd), *(["--web-viewer"] if args.web else [])]
    print(" ".join(cmd))
    return 0 if args.dry_run else subprocess.call(cmd)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="robustvla", description="Robustness of VLA policies under multi-modal perturbations (RobustVLA reproduction).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND")
    profiles = list(PROFILES)

    p = sub.add_parser("envs", help="list LIBERO suites and their tasks")
    p.add_argument("--suite", default=None)
    p.set_defaults(func=_cmd_envs)

    p = sub.add_parser("quickstart", help="run, record (Rerun) and log (MLflow) one random-action LIBERO episode")
    p.add_argument("--profile", choices=profiles, default=DEFAULT_PROFILE)
    p.add_argument("--suite", default=None)
    p.add_argument("--task", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init-state", type=int, default=0)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--out", type=Path, default=None, help="output folder (default reports/<profile>/)")
    p.set_defaults(func=_cmd_quickstart)

    p = sub.add_parser("reproduce", help="run every notebook through papermill at a profile (the main job)")
    p.add_argument("--profile", choices=profiles, default=DEFAULT_PROFILE)
    p.add_argument("--notebooks", nargs="*", default=None, help="only these (e.g. 00_quickstart)")
    p.add_argument("--reports-dir", type=Path, default=None, help="write reports here instead of reports/")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("view", help="open a Rerun recording: a .rrd file or an MLflow run id")
    p.add_argument("target")
    p.add_argument("--web", action="store_true", help="serve the web viewer instead of the native one")
    p.add_argument("--dry-run", action="store_true", help="print the command only")
    p.set_defaults(func=_cmd_view)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:
        print(f"robustvla {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
