"""The ``robustvla`` command: ``robustvla <subcommand> --help`` for each.

Subcommands: ``envs`` (list LIBERO suites and tasks), ``quickstart`` (one recorded random
episode), ``demos`` (scripted-expert demonstrations), ``eval`` / ``sweep`` / ``results``
(evaluation grids), ``reproduce`` (every notebook through papermill at a profile), ``view``
(open a Rerun recording, from a file or an MLflow run).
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


def _cmd_demos(args) -> int:
    from robustvla.data.cli_demos import parse_tasks, run_demos
    from robustvla.data.demos import DatasetError, DemoConfig, _check_writable, data_dir

    cfg = DemoConfig(
        suite=args.suite, tasks=parse_tasks(args.tasks), episodes=args.episodes, resolution=args.resolution, seed=args.seed,
        dart_sigma=args.dart_sigma, joint_noise=args.joint_noise, object_shift=args.object_shift, fast_visuals=not args.full_visuals,
    )
    root = args.data_dir / "demos" if args.data_dir else data_dir() / "demos"
    try:
        _check_writable(root)
        path = run_demos(cfg, root, profile=args.profile)
    except DatasetError as err:
        raise ValueError(str(err)) from None
    print(path)
    return 0


def _sweep_from_args(args):
    from robustvla.data.cli_demos import parse_tasks
    from robustvla.eval.sweep import SweepConfig

    env = {"resolution": args.resolution, "n_action_steps": args.n_action_steps}
    if args.max_steps:
        env["max_steps"] = args.max_steps
    return SweepConfig.from_dict(
        {
            "policies": args.policy, "suite": args.suite, "tasks": list(parse_tasks(args.tasks)), "perturbations": args.perturbation,
            "levels": args.levels, "episodes": args.episodes, "base_seed": args.seed, "env": env, "workers": args.workers,
            "executor": args.executor, "record_episodes": args.record, "profile": args.profile,
        }
    )


def _cmd_eval(args) -> int:
    from robustvla.eval.harness import check_complete
    from robustvla.eval.sweep import run_sweep

    cfg = _sweep_from_args(args)
    df = run_sweep(cfg, root=args.results_dir)
    print(df[["policy", "task", "perturbation", "episodes_done", "errors", "success_rate", "ci_low", "ci_high", "mean_length"]].to_string(index=False))
    check_complete(df)  # errored or missing episodes: IncompleteCellsError (a ValueError: exit 2) listing the cells
    return 0


def _cmd_sweep(args) -> int:
    from robustvla.eval.harness import check_complete
    from robustvla.eval.sweep import load_sweep_config, run_sweep

    cfg = load_sweep_config(args.config)
    if args.profile:
        cfg.profile = args.profile
    df = run_sweep(cfg, root=args.results_dir)
    print(df[["policy", "task", "perturbation", "episodes_done", "errors", "success_rate", "ci_low", "ci_high"]].to_string(index=False))
    check_complete(df)
    return 0


def _cmd_results(args) -> int:
    from robustvla.eval.harness import results_dir
    from robustvla.eval.sweep import results_table

    df = results_table(args.results_dir or results_dir(args.profile))
    if df.empty:
        print("no results yet")
        return 0
    if args.csv:
        df.to_csv(args.csv, index=False)
    print(df[["policy", "task", "perturbation", "episodes_done", "errors", "complete", "success_rate", "ci_low", "ci_high"]].to_string(index=False))
    return 0


def _cmd_reproduce(args) -> int:
    from robustvla.notebooks import parse_parameters, reproduce

    for path in reproduce(args.profile, notebooks=args.notebooks, reports_dir=args.reports_dir, parameters=parse_parameters(args.param)):
        print(path)
    return 0


def _cmd_train(args) -> int:
    from robustvla.profiles import get_profile
    from robustvla.robust.trainer import NonFiniteLossError, TrainArgs, train

    prof = get_profile(args.profile)
    pick = lambda value, default: default if value is None else value  # noqa: E731
    targs = TrainArgs(
        dataset=args.dataset, policy=args.policy, size=pick(args.size, prof.policy_size), method=args.method,
        steps=pick(args.steps, prof.train_steps), batch_size=pick(args.batch_size, prof.batch_size), seed=args.seed, profile=prof.name,
        chunk_size=pick(args.chunk_size, prof.chunk_size), n_action_steps=pick(args.n_action_steps, prof.n_action_steps),
        normalization=args.normalization, init_from=args.init_from, **({"lr": args.lr} if args.lr is not None else {}),
        **({"checkpoint_every": args.checkpoint_every} if args.checkpoint_every is not None else {}), run_name=args.run_name,
    )
    try:
        res = train(targs, resume=not args.no_resume, force=args.force, progress=not args.no_progress, num_threads=args.num_threads, out_dir=args.out_dir)
    except NonFiniteLossError as err:
        print(f"robustvla train: stopped: {err}", file=sys.stderr)
        return 3
    if res.reused:
        print(f"a finished run with these params exists: MLflow run {res.run_id} (use --force to train again)")
    else:
        print(f"MLflow run {res.run_id}: {len(res.losses)} steps, final loss {res.losses[-1]:.4f}, {res.steps_per_s:.2f} steps/s; checkpoint {res.checkpoint_dir}")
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

    p = sub.add_parser("demos", help="generate scripted-expert demonstrations as a LeRobotDataset")
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--tasks", default="0,1,2,3", help="task ids, e.g. 0,1,2,3 or 0-3")
    p.add_argument("--episodes", type=int, default=50, help="successful episodes per task")
    p.add_argument("--resolution", type=int, default=128, help="camera height = width (pixels)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dart-sigma", type=float, default=0.1, help="std of noise on the executed arm action (labels stay clean)")
    p.add_argument("--joint-noise", type=float, default=0.05, help="std (rad) of start-joint noise")
    p.add_argument("--object-shift", type=float, default=0.02, help="max start xy shift of each object (m)")
    p.add_argument("--full-visuals", action="store_true", help="render with the original meshes (default: fast visuals)")
    p.add_argument("--data-dir", type=Path, default=None, help="data folder (default $ROBUSTVLA_DATA or ./data)")
    p.add_argument("--profile", choices=profiles, default=DEFAULT_PROFILE)
    p.set_defaults(func=_cmd_demos)

    def eval_flags(p):
        p.add_argument("--policy", nargs="+", default=["expert"], help="expert, random, a checkpoint folder, or mlflow:<run_id>")
        p.add_argument("--suite", default="libero_spatial")
        p.add_argument("--tasks", default="0")
        p.add_argument("--perturbation", nargs="+", default=["clean"], help="clean, a registry name (name@level, name:k=v), a+b, mixed, all")
        p.add_argument("--levels", nargs="*", type=float, default=None)
        p.add_argument("--episodes", type=int, default=10)
        p.add_argument("--seed", type=int, default=0, help="base seed of the paired episodes")
        p.add_argument("--resolution", type=int, default=128)
        p.add_argument("--n-action-steps", type=int, default=5)
        p.add_argument("--max-steps", type=int, default=None)
        p.add_argument("--workers", type=int, default=1)
        p.add_argument("--executor", default="process", help="process or ray")
        p.add_argument("--record", type=int, default=2, help="Rerun recordings per cell")
        p.add_argument("--profile", choices=profiles, default=DEFAULT_PROFILE)
        p.add_argument("--results-dir", type=Path, default=None)

    p = sub.add_parser("eval", help="evaluate policies on tasks under one perturbation (or none) for N paired episodes")
    eval_flags(p)
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("sweep", help="run a grid of evaluation cells from a YAML/TOML config")
    p.add_argument("config", type=Path)
    p.add_argument("--profile", choices=profiles, default=None)
    p.add_argument("--results-dir", type=Path, default=None)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("results", help="print the tidy table of evaluation results")
    p.add_argument("--profile", choices=profiles, default=DEFAULT_PROFILE)
    p.add_argument("--results-dir", type=Path, default=None)
    p.add_argument("--csv", type=Path, default=None)
    p.set_defaults(func=_cmd_results)

    p = sub.add_parser("reproduce", help="run every notebook through papermill at a profile (the main job)")
    p.add_argument("--profile", choices=profiles, default=DEFAULT_PROFILE)
    p.add_argument("--notebooks", nargs="*", default=None, help="only these (e.g. 00_quickstart)")
    p.add_argument("--reports-dir", type=Path, default=None, help="write reports here instead of reports/")
    p.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE", help="a notebook parameter, e.g. -p method=no_ucb -p episodes=20 (repeatable)")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("train", help="train a policy from demonstrations (one MLflow run; resumes an unfinished one with the same params)")
    p.add_argument("--profile", choices=profiles, default=DEFAULT_PROFILE, help="sizes not given below come from it; MLflow experiment robustvla/<profile>/train")
    p.add_argument("--policy", default="pi0", choices=["pi0"])
    p.add_argument("--size", default=None, help="pi0 size (tiny, small, full, ...; default: the profile's)")
    p.add_argument("--dataset", required=True, help="LeRobot dataset folder (robustvla demos) or hub repo id")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None, help="global batch (split over accelerate processes)")
    p.add_argument("--method", default="baseline", help="training objective (robustvla.robust.methods)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--init-from", default=None, help="fine-tune: start from this checkpoint folder, MLflow run id or mlflow:<run id> (same size)")
    p.add_argument("--chunk-size", type=int, default=None)
    p.add_argument("--n-action-steps", type=int, default=None)
    p.add_argument("--normalization", choices=["MEAN_STD", "QUANTILES"], default="MEAN_STD")
    p.add_argument("--checkpoint-every", type=int, default=None)
    p.add_argument("--num-threads", type=int, default=None, help="torch CPU threads (not a run param)")
    p.add_argument("--run-name", default=None)
    p.add_argument("--out-dir", type=Path, default=None, help="local checkpoint folder (default outputs/train/<run id>)")
    p.add_argument("--force", action="store_true", help="train even if a finished run with these params exists")
    p.add_argument("--no-resume", action="store_true", help="start a new run instead of resuming an unfinished one")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_train)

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
