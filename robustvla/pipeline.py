"""The resumable chain the notebooks stand on: demonstrations -> trained baseline -> evaluations.

Each step is looked up by its parameters and computed only when missing (a finished dataset
folder with its manifest, a finished MLflow training run), so ``robustvla reproduce`` resumes
where it stopped and re-running a notebook reuses what exists. Training runs committed as
bundles under ``reports/<profile>/runs/`` (:mod:`robustvla.track.bundles`) are imported into the
local MLflow store first, so a fresh machine trains only what no bundle holds.

The expert's demonstrations of one config are not bit-identical across machines (two 2-core
Xeons made cpu datasets of 18,557 and 18,556 frames), and the data's content keys a training run.
So that the committed runs are still what a fresh machine evaluates, the pipeline trains with
``reuse_imported=REUSE_IMPORTED``: a committed run with every parameter of the wanted one but the
data's frame count and fingerprint is reused, and the trainer prints both datasets. On a machine
that has not built the demonstrations, a committed run that fits is reused before they are
built (:func:`robustvla.robust.run_lookup.matching_runs`: the same training arguments and demo
config), so evaluating the committed models costs no demonstrations. Set
``pipeline.REUSE_IMPORTED = False`` to train every run on this machine's own demonstrations.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from robustvla.profiles import PROJECT_ROOT, Profile, get_profile

HELDOUT_DEMO_SEED = 1  # base seed of the held-out demonstrations (the training demos: 0; seeds are disjoint across base seeds)
REUSE_IMPORTED = True  # see the module docstring
RESUME_EVERY = 250  # steps between resume points of a training run (about 5 min of a cpu robust fine-tune, 40 s of a clean one)
_IMPORTED: set[tuple[str, str]] = set()  # (profile, tracking uri) whose committed bundles this process imported


def demo_config(profile: str | Profile):
    """The demonstration dataset a profile trains on."""
    from robustvla.data import DemoConfig  # heavy: mujoco (robustvla.data imports the envs)

    prof = get_profile(profile)
    return DemoConfig(suite=prof.suite, tasks=prof.tasks, episodes=prof.demos_per_task, **prof.env_kwargs())


def demos(profile: str | Profile, root: str | Path | None = None) -> Path:
    """The profile's dataset folder, generated (inside an MLflow ``demos`` run) when missing."""
    return _demos_of(profile, demo_config(profile), root)


def demos_path(profile: str | Profile, root: str | Path | None = None) -> Path:
    """Where the profile's dataset is (or will be): ``<root or data_dir()/demos>/<config name>``."""
    from robustvla.data import data_dir  # heavy: mujoco

    return (Path(root) if root is not None else data_dir() / "demos") / demo_config(profile).name


def train_args(profile: str | Profile, dataset: str | Path, method: str = "baseline", steps: int | None = None, seed: int = 0, **changes):
    from robustvla.robust.trainer import TrainArgs  # heavy: torch and lerobot

    prof = get_profile(profile)
    args = TrainArgs(
        dataset=str(dataset), policy=prof.policy, size=prof.policy_size, method=method, steps=steps or prof.train_steps,
        batch_size=prof.batch_size, seed=seed, profile=prof.name, chunk_size=prof.chunk_size, n_action_steps=prof.n_action_steps,
        checkpoint_every=max(1, min(1000, (steps or prof.train_steps) // 4)), resume_every=RESUME_EVERY,
    )
    return dataclasses.replace(args, **changes)


def committed_runs(profile: str | Profile) -> Path:
    """Where a profile's training runs are committed as bundles: ``reports/<profile>/runs``."""
    return PROJECT_ROOT / "reports" / get_profile(profile).name / "runs"


def import_committed_runs(profile: str | Profile) -> list:
    """Import the profile's committed run bundles into the local MLflow store (once per process
    and store; a bundle already there is skipped): (folder, run id, imported) per bundle."""
    from robustvla.track.bundles import import_bundles  # heavy: mlflow
    from robustvla.track.mlflow_runs import tracking_uri  # heavy: mlflow

    prof = get_profile(profile)
    key = (prof.name, tracking_uri())
    if key in _IMPORTED:
        return []
    done = import_bundles(committed_runs(prof))
    _IMPORTED.add(key)
    return done


def run_policy(run_id: str) -> str:
    """``mlflow:<id>`` of a local training run, named by the id it was trained under
    (:func:`robustvla.track.mlflow_runs.origin_run_id`): a run imported from a committed bundle
    keeps its name on every machine, so its evaluation cells (keyed by the policy's name) and
    their archived episodes are found again."""
    from robustvla.track.mlflow_runs import get_local_run, origin_run_id  # heavy: mlflow

    return f"mlflow:{origin_run_id(get_local_run(run_id))}"


def baseline_policy(profile: str | Profile, progress: bool = True, backbone: str | None = None) -> str:
    """``mlflow:<run_id>`` of the profile's trained baseline (trained when missing): its pi0, or
    ``backbone`` (``pi0_fast``, ``openvla``) on the same demos with the same budget and settings."""
    from robustvla.robust.trainer import train  # heavy: torch and lerobot

    prof = get_profile(profile)
    import_committed_runs(prof)
    found = imported_without_demos(prof, train_args(prof, demos_path(prof), policy=backbone or prof.policy))
    if found:
        return found
    result = train(train_args(prof, demos(prof), policy=backbone or prof.policy), progress=progress, reuse_imported=REUSE_IMPORTED)
    return run_policy(result.run_id)


def finetuned_policy(profile: str | Profile, method: str, progress: bool = True, seed: int = 0, method_kwargs: dict | None = None, backbone: str | None = None) -> str:
    """``mlflow:<run_id>`` of the baseline fine-tuned for the profile's ``finetune_steps`` with
    ``method`` and training seed ``seed`` (paper section 5.1: RobustVLA starts from the clean
    policy). ``method="baseline"`` is the matched control: the same extra steps of the clean
    objective, so every Table 1 column starts from the same checkpoint and sees the same data,
    optimiser settings and number of steps (Table 1's protocol). ``method_kwargs`` changes the
    method's hyperparameters (e.g. ``{"eps_out": 0.06}``); the run is keyed by the resolved
    values, so the paper's defaults named explicitly are the same run as none. ``backbone``:
    the same protocol from that backbone's baseline (:func:`baseline_policy`)."""
    from robustvla.robust.trainer import train  # heavy: torch and lerobot

    prof = get_profile(profile)
    base = baseline_policy(prof, progress=progress, backbone=backbone)
    found = imported_without_demos(prof, finetune_args(prof, demos_path(prof), method, base, seed=seed, policy=backbone or prof.policy), method_kwargs)
    if found:
        return found
    args = finetune_args(prof, demos(prof), method, base, seed=seed, policy=backbone or prof.policy)
    return run_policy(train(args, progress=progress, method_kwargs=method_kwargs, reuse_imported=REUSE_IMPORTED).run_id)


def finetuned_variants(profile: str | Profile, model_kwargs: dict[str, dict | None], progress: bool = True) -> dict[str, str]:
    """{label: policy spec} of an ablation's models, each a fine-tune of the baseline under Table
    1's protocol at the profile's first training seed, trained when missing: ``None`` is the clean
    control (Table 1's pi0), a dict RobustVLA with those hyperparameters (``{}``: Table 1's own
    RobustVLA, the same run)."""
    prof = get_profile(profile)
    seed = prof.table1_seeds[0]
    return {label: finetuned_policy(prof, "baseline" if kwargs is None else "robustvla", progress=progress, seed=seed, method_kwargs=kwargs)
            for label, kwargs in model_kwargs.items()}


def fr5_demo_config(profile: str | Profile):
    """The FR5 twin's demonstrations (paper section 5.3): ``fr5_demos_per_task`` per task of ``fr5_tasks``."""
    from robustvla.data import DemoConfig  # heavy: mujoco

    prof = get_profile(profile)
    return DemoConfig(suite="fr5", tasks=prof.fr5_tasks, episodes=prof.fr5_demos_per_task, **prof.env_kwargs())


def fr5_demos(profile: str | Profile, root: str | Path | None = None) -> Path:
    """The profile's FR5 dataset folder (:func:`fr5_demo_config`), generated when missing."""
    return _demos_of(profile, fr5_demo_config(profile), root)


def fr5_baseline_policy(profile: str | Profile, progress: bool = True) -> str:
    """``mlflow:<run_id>`` of a multi-task pi0 trained from scratch on the FR5 demos, with the
    LIBERO baseline's budget and settings (as the paper trains its real-robot pi0 on its own demos)."""
    return _scratch_policy(profile, fr5_demo_config(profile), progress)


def fr5_finetuned_policy(profile: str | Profile, method: str, progress: bool = True, seed: int = 0) -> str:
    """The FR5 baseline fine-tuned under Table 1's protocol with ``method`` (``baseline``: the control)."""
    return _finetuned_on(profile, fr5_demo_config(profile), method, progress, seed)


def fr5_demos_path(profile: str | Profile, root: str | Path | None = None) -> Path:
    """Where the profile's FR5 dataset is (or will be), beside the LIBERO one."""
    return _demos_path_of(profile, fr5_demo_config(profile), root)


def fr5_scaling_demo_config(profile: str | Profile, demos: int):
    """Fig. 6's demonstrations: ``demos`` of the profile's ``fr5_scaling_task`` alone."""
    from robustvla.data import DemoConfig  # heavy: mujoco

    prof = get_profile(profile)
    return DemoConfig(suite="fr5", tasks=(prof.fr5_scaling_task,), episodes=int(demos), **prof.env_kwargs())


def fr5_scaling_policy(profile: str | Profile, demos: int, method: str, progress: bool = True, seed: int = 0) -> str:
    """Fig. 6: a pi0 trained from scratch on ``demos`` demonstrations of the scaling task (the
    LIBERO baseline's budget), fine-tuned under Table 1's protocol with ``method``."""
    return _finetuned_on(profile, fr5_scaling_demo_config(profile, demos), method, progress, seed)


def fr5_scaling_demos_path(profile: str | Profile, demos: int, root: str | Path | None = None) -> Path:
    return _demos_path_of(profile, fr5_scaling_demo_config(profile, demos), root)


def long_demo_config(profile: str | Profile):
    """LIBERO-long's demonstrations (the paper's appendix ``fig:long``): ``long_demos_per_task``
    per task of ``long_tasks`` of ``long_suite``, in the profile's env settings."""
    from robustvla.data import DemoConfig  # heavy: mujoco

    prof = get_profile(profile)
    return DemoConfig(suite=prof.long_suite, tasks=prof.long_tasks, episodes=prof.long_demos_per_task, **prof.env_kwargs())


def long_policy(profile: str | Profile, method: str, progress: bool = True, seed: int = 0) -> str:
    """A multi-task pi0 trained from scratch on the LIBERO-long demos (the LIBERO baseline's budget
    and settings), fine-tuned under Table 1's protocol with ``method`` (``baseline``: the control)."""
    return _finetuned_on(profile, long_demo_config(profile), method, progress, seed)


def long_demos_path(profile: str | Profile, root: str | Path | None = None) -> Path:
    """Where the profile's LIBERO-long dataset is (or will be), beside the LIBERO one."""
    return _demos_path_of(profile, long_demo_config(profile), root)


def _demos_path_of(profile: str | Profile, cfg, root: str | Path | None = None) -> Path:
    """Where the demonstrations ``cfg`` are (or will be), beside the LIBERO ones."""
    return demos_path(profile, root).parent / cfg.name


def _scratch_policy(profile: str | Profile, cfg, progress: bool = True) -> str:
    """``mlflow:<run_id>`` of a pi0 trained from scratch on the demonstrations ``cfg`` (built when missing)."""
    from robustvla.robust.trainer import train  # heavy: torch and lerobot

    prof = get_profile(profile)
    import_committed_runs(prof)
    found = imported_without_demos(prof, train_args(prof, _demos_path_of(prof, cfg)))
    return found or run_policy(train(train_args(prof, _demos_of(prof, cfg)), progress=progress, reuse_imported=REUSE_IMPORTED).run_id)


def _finetuned_on(profile: str | Profile, cfg, method: str, progress: bool = True, seed: int = 0) -> str:
    """:func:`_scratch_policy` of ``cfg`` fine-tuned under Table 1's protocol with ``method``."""
    from robustvla.robust.trainer import train  # heavy: torch and lerobot

    prof = get_profile(profile)
    base = _scratch_policy(prof, cfg, progress=progress)
    found = imported_without_demos(prof, finetune_args(prof, _demos_path_of(prof, cfg), method, base, seed=seed))
    return found or run_policy(train(finetune_args(prof, _demos_of(prof, cfg), method, base, seed=seed), progress=progress, reuse_imported=REUSE_IMPORTED).run_id)


def imported_without_demos(profile: str | Profile, args, method_kwargs: dict | None = None) -> str | None:
    """``mlflow:<run id>`` of the newest finished run imported from a committed bundle with the
    training arguments ``args`` (:func:`robustvla.robust.run_lookup.matching_runs`), when
    ``args.dataset`` is not on this machine and ``REUSE_IMPORTED`` holds; else None (the trainer
    then looks the run up by the data's content, building the demonstrations first)."""
    if not REUSE_IMPORTED or Path(args.dataset).exists():
        return None
    from robustvla.robust.run_lookup import matching_runs, training_runs  # heavy: torch
    from robustvla.track.mlflow_runs import IMPORTED_TAG  # heavy: mlflow

    done = [r for r in matching_runs(args, training_runs(get_profile(profile).name), method_kwargs) if r.info.status == "FINISHED" and IMPORTED_TAG in r.data.tags]
    if not done:
        return None
    run = done[0]
    print(f"reusing imported run {run.info.run_id} ({run.info.run_name}, bundle of run {run.data.tags[IMPORTED_TAG]}) without building its "
          f"demonstrations: {Path(args.dataset).name} is not on this machine")
    return run_policy(run.info.run_id)


def _demos_of(profile: str | Profile, cfg, root: str | Path | None = None) -> Path:
    """The folder of demonstrations ``cfg`` under ``root`` (default ``data_dir()/demos``), generated when missing."""
    from robustvla.data import data_dir
    from robustvla.data.cli_demos import run_demos
    from robustvla.data.demos import verify_dataset

    path = (Path(root) if root is not None else data_dir() / "demos") / cfg.name
    if path.exists():
        verify_dataset(path)
        return path
    prof = get_profile(profile)
    return run_demos(cfg, path.parent, profile=prof.name, workers=prof.workers)


def heldout_demo_config(profile: str | Profile):
    """Demonstrations no policy trains on: the profile's tasks and settings, another base seed
    (so other placements and start noise), ``heldout_demos_per_task`` episodes per task."""
    prof = get_profile(profile)
    return dataclasses.replace(demo_config(prof), episodes=prof.heldout_demos_per_task, seed=HELDOUT_DEMO_SEED)


def heldout_demos(profile: str | Profile, root: str | Path | None = None) -> Path:
    """The profile's held-out demonstration folder (:func:`heldout_demo_config`), generated when missing."""
    return _demos_of(profile, heldout_demo_config(profile), root)


def finetune_args(profile: str | Profile, dataset: str | Path, method: str, init_from: str, seed: int = 0, **changes):
    """The training arguments of a fine-tune of ``init_from`` (see :func:`finetuned_policy`)."""
    prof = get_profile(profile)
    return train_args(prof, dataset, method=method, steps=prof.finetune_steps, seed=seed, init_from=init_from, lr=prof.finetune_lr, min_lr=prof.finetune_lr / 10,
                      warmup_steps=max(1, prof.finetune_steps // 10), **changes)
