"""The quick-start episode: build a LIBERO env, run a short random episode, record it to Rerun,
log it to MLflow. ``notebooks/00_quickstart.ipynb`` calls :func:`quickstart_episode`."""

from __future__ import annotations

from pathlib import Path

import mlflow

import robustvla
from robustvla import envs
from robustvla.eval import RandomPolicy, rollout
from robustvla.profiles import get_profile
from robustvla.track import Recording, experiment_name, start_run
from robustvla.track.versions import package_versions


def quickstart_episode(
    profile: str = "cpu",
    suite: str | None = None,
    task: int | None = None,
    seed: int = 0,
    init_state: int = 0,
    steps: int | None = None,
    out_dir: str | Path | None = None,
    action_scale: float = 0.5,
) -> dict:
    """Run and record one random-action episode; returns the result, frames and file paths.

    The episode is an MLflow run in ``robustvla/<profile>/quickstart`` whose params describe it
    fully; its ``.rrd`` recording is written to ``out_dir`` and attached to the run."""
    prof = get_profile(profile)
    suite = suite or prof.suite
    task = prof.tasks[0] if task is None else int(task)
    steps = int(steps or prof.quickstart_steps)
    out = Path(out_dir) if out_dir is not None else prof.report_dir()
    out.mkdir(parents=True, exist_ok=True)
    params = {
        "suite": suite,
        "task": task,
        "seed": seed,
        "init_state": init_state,
        "steps": steps,
        **prof.env_kwargs(),
        "policy": "random",
        "action_scale": action_scale,
        "profile": prof.name,
        "robustvla": robustvla.__version__,
        **package_versions(),
    }
    env = envs.make(suite, task=task, render_every=1, **prof.env_kwargs())
    rrd_path = out / f"quickstart_{suite}_task{task}_seed{seed}.rrd"
    try:
        with start_run(experiment_name("quickstart", prof.name), params, kind="quickstart", run_name=f"{suite}/{task}") as run:
            policy = RandomPolicy(env.action_space, chunk_size=10, seed=seed, scale=action_scale)
            with Recording(rrd_path, application_id="robustvla_quickstart") as rec:
                res = rollout(env, policy, seed=seed, init_state=init_state, max_steps=steps, n_action_steps=1, recording=rec, keep_frames=True)
            mlflow.log_metrics(
                {
                    "success": float(res.success),
                    "length": res.length,
                    "env_seconds": res.env_seconds,
                    "env_steps_per_second": res.length / max(res.env_seconds, 1e-9),
                }
            )
            mlflow.log_artifact(str(rrd_path), artifact_path="rerun")
            run_id = run.info.run_id
    finally:
        env.close()
    return {"result": res, "frames": res.frames, "rrd_path": rrd_path, "run_id": run_id, "instruction": env.instruction, "params": params}
