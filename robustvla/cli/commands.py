"""The light ``robustvla`` subcommands (their configs import nothing heavy), and :class:`Command`.

Each command is a config dataclass (its fields are the flags), the function it runs, and the
defaults a profile sets for it. The commands whose config is a library config (``demos``,
``train``, ``eval``) live in their own modules, imported only when they run.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from robustvla.profiles import DEFAULT_PROFILE, Profile

RESULT_COLUMNS = ["policy", "task", "perturbation", "episodes_done", "errors", "success_rate", "ci_low", "ci_high"]


@dataclass
class EnvsCommand:
    """List LIBERO suites and their tasks."""

    suite: str | None = None  # only this suite


@dataclass
class QuickstartCommand:
    """Run, record (Rerun) and log (MLflow) one random-action LIBERO episode."""

    profile: str = DEFAULT_PROFILE  # smoke, cpu or paper
    suite: str | None = None  # None: the profile's suite
    task: int | None = None  # None: the profile's first task
    seed: int = 0  # episode seed
    init_state: int = 0  # LIBERO stored init state (0..49)
    steps: int | None = None  # None: the profile's quickstart_steps
    out: Path | None = None  # output folder (default reports/<profile>/)


@dataclass
class SweepCommand:
    """Run a grid of evaluation cells from a YAML/TOML file (its keys: robustvla/eval/sweep.py)."""

    config: Path  # the grid file (.yaml, .yml or .toml)
    profile: str | None = None  # names the sweep and fills the keys the file does not set (suite, tasks, episodes, env, workers)
    results_dir: Path | None = None  # results folder (default $ROBUSTVLA_RESULTS/<profile>)
    positional: ClassVar[tuple] = ("config",)


@dataclass
class ResultsCommand:
    """Print the tidy table of evaluation results (one row per cell)."""

    profile: str = DEFAULT_PROFILE  # whose results folder
    results_dir: Path | None = None  # results folder (default $ROBUSTVLA_RESULTS/<profile>)
    csv: Path | None = None  # also write the table to this CSV file
    archive: bool = False  # also add every finished episode to the committed archive (reports/<profile>/episodes), so other machines restore them instead of running them


@dataclass
class ReproduceCommand:
    """Run every notebook through papermill at a profile (the main job); or plan it; or rebuild its reports from committed data."""

    profile: str = DEFAULT_PROFILE  # smoke, cpu or paper
    notebooks: list[str] | None = None  # only these, e.g. 00_quickstart 04_table1 (default: all)
    reports_dir: Path | None = None  # write reports here instead of reports/
    param: list[str] = field(default_factory=list)  # a notebook parameter NAME=VALUE, e.g. -p method=no_ucb -p episodes=20
    plan: bool = False  # print what is computed and what is missing (episodes, training steps, hours); compute nothing
    from_committed: bool = False  # rebuild every report and figure from the data committed under reports/<profile>/, no simulation
    progress: bool = True  # show the current notebook and cell and forward their output (demos, training, sweeps)
    aliases: ClassVar[dict] = {"p": "param"}

    def __post_init__(self):
        if self.plan and self.from_committed:
            raise ValueError("--plan and --from-committed are two different runs: choose one")
        if self.param and (self.plan or self.from_committed):
            # the plan prices each notebook at its profile's defaults, and the rebuild redraws the
            # committed reports as they were made: neither would honour a parameter
            raise ValueError(f"-p {' '.join(self.param)} applies to a notebook run only: --plan prices the notebooks at the profile's defaults and "
                             "--from-committed rebuilds the committed reports as they were made; drop -p, or run without --plan/--from-committed")


@dataclass
class ViewCommand:
    """Open a Rerun recording: a .rrd file, an MLflow run id with a rerun/ artifact, or (--replay) an evaluated episode re-simulated into one."""

    target: str | None = None  # a .rrd file or an MLflow run id
    replay: Path | None = None  # an episode record, <results>/<cell>/episodes/<index>.json: re-simulate it (seeded) into a recording and open that
    out: Path | None = None  # where --replay writes the recording (default <cell>/recordings/replay_<index>.rrd)
    web: bool = False  # serve the web viewer instead of the native one
    dry_run: bool = False  # print the command only
    positional: ClassVar[tuple] = ("target",)

    def __post_init__(self):
        if (self.target is None) == (self.replay is None):
            raise ValueError("give a recording (a .rrd file or an MLflow run id) or --replay <episode record>: one of the two")


# ------------------------------------------------------------------------------ defaults
def profile_only(prof: Profile) -> dict:
    return {"profile": prof.name}


# ------------------------------------------------------------------------------ what each runs
def run_envs(cmd: EnvsCommand) -> int:
    from robustvla import envs  # builds LIBERO's benchmark tables

    for s in [cmd.suite] if cmd.suite else envs.suites():
        n = envs.num_tasks(s)
        print(f"{s}: {n} tasks")
        for t in range(n):
            print(f"  {t:2d}  {envs.task_instruction(s, t)}")
    return 0


def run_quickstart(cmd: QuickstartCommand) -> int:
    from robustvla.quickstart import quickstart_episode  # imports the simulator

    out = quickstart_episode(profile=cmd.profile, suite=cmd.suite, task=cmd.task, seed=cmd.seed, init_state=cmd.init_state, steps=cmd.steps, out_dir=cmd.out)
    print(out["result"].summary())
    print(f"MLflow run {out['run_id']}; Rerun recording {out['rrd_path']}")
    return 0


def run_and_print(cfg, results_dir: Path | None, columns: list[str]) -> int:
    """Run (or resume) a sweep, print its cells, and fail (exit 2) if any cell is incomplete."""
    from robustvla.eval.harness import check_complete  # the evaluation stack: only for the commands that evaluate
    from robustvla.eval.sweep import run_sweep  # pandas and the evaluation stack

    df = run_sweep(cfg, root=results_dir)
    print(df[columns].to_string(index=False))
    check_complete(df)  # errored or missing episodes: IncompleteCellsError (a ValueError: exit 2) listing the cells
    return 0


def run_sweep_file(cmd: SweepCommand) -> int:
    from robustvla.eval.sweep import load_sweep_config  # see run_and_print

    return run_and_print(load_sweep_config(cmd.config, profile=cmd.profile), cmd.results_dir, RESULT_COLUMNS)


def run_results(cmd: ResultsCommand) -> int:
    from robustvla.eval.harness import results_dir  # see run_and_print
    from robustvla.eval.sweep import results_table  # see run_and_print

    root = cmd.results_dir or results_dir(cmd.profile)
    if cmd.archive:
        from robustvla.eval.archive import archive_dir, archive_results  # see run_and_print

        added = archive_results(root, archive_dir(cmd.profile))
        print(f"archived {sum(added.values())} new episodes of {len(added)} cells in {archive_dir(cmd.profile)}")
    df = results_table(root)
    if df.empty:
        print("no results yet")
        return 0
    if cmd.csv:
        df.to_csv(cmd.csv, index=False)
    print(df[RESULT_COLUMNS[:5] + ["complete"] + RESULT_COLUMNS[5:]].to_string(index=False))
    return 0


def run_reproduce(cmd: ReproduceCommand) -> int:
    from robustvla.notebooks import choose_notebooks, parse_parameters, reproduce  # imports jupyter_client

    chosen = [p.stem for p in choose_notebooks(cmd.notebooks)]
    if cmd.plan:
        from robustvla.reproduce_plan import format_plan, plan  # reads the MLflow store

        print(format_plan(plan(cmd.profile, chosen), cmd.profile))
        return 0
    if cmd.from_committed:
        from robustvla.reports import rebuild_from_committed  # draws figures (matplotlib)

        rebuild_from_committed(cmd.profile, chosen, reports_dir=cmd.reports_dir)
        return 0
    for path in reproduce(cmd.profile, notebooks=cmd.notebooks, reports_dir=cmd.reports_dir, parameters=parse_parameters(cmd.param), progress=cmd.progress):
        print(path)
    return 0


def run_view(cmd: ViewCommand) -> int:
    if cmd.replay is not None:
        from robustvla.track.replay import replay_episode, replay_verdict  # runs the simulator

        rrd, record = replay_episode(cmd.replay, out=cmd.out)
        print(f"episode {record['index']} re-simulated: {record['outcome']} after {record['length']} steps ({replay_verdict(record)}); recording {rrd}")
        target = rrd
    else:
        target = Path(cmd.target)
    if target.exists():
        rrd = target
    else:
        import mlflow  # only to find a run's recording

        from robustvla.track import setup_mlflow  # imports mlflow and rerun

        setup_mlflow()
        try:
            arts = [a.path for a in mlflow.MlflowClient().list_artifacts(cmd.target, "rerun")]
        except Exception as err:  # mlflow raises its own exception types
            raise ValueError(f"{cmd.target!r} is neither a .rrd file nor an MLflow run id with a rerun/ artifact: {err}") from None
        if not arts:
            raise ValueError(f"MLflow run {cmd.target} has no rerun/*.rrd artifact")
        rrd = Path(mlflow.artifacts.download_artifacts(run_id=cmd.target, artifact_path=arts[0]))
    exe = Path(sys.executable).with_name("rerun")
    args = [str(exe) if exe.exists() else "rerun", str(rrd), *(["--web-viewer"] if cmd.web else [])]
    print(" ".join(args))
    return 0 if cmd.dry_run else subprocess.call(args)


@dataclass(frozen=True)
class Command:
    config: type  # the dataclass whose fields are the flags
    run: object  # config -> exit status
    defaults: object = profile_only  # profile -> the flag defaults it sets
    profile_flag: bool = True  # whether --profile sets the defaults


COMMANDS: dict[str, Command] = {
    "envs": Command(EnvsCommand, run_envs, lambda prof: {}, profile_flag=False),
    "quickstart": Command(QuickstartCommand, run_quickstart),
    "sweep": Command(SweepCommand, run_sweep_file, lambda prof: {}, profile_flag=False),
    "results": Command(ResultsCommand, run_results),
    "reproduce": Command(ReproduceCommand, run_reproduce),
    "view": Command(ViewCommand, run_view, lambda prof: {}, profile_flag=False),
}
