"""Named run sizes: ``smoke`` (CI), ``cpu`` (the default honest small reproduction), ``paper``.

One parameter, ``profile``, sizes every notebook and CLI command (docs/architecture.md, "Profiles").
Outputs of a profile go to ``reports/<profile>/`` unless an output folder is given.

Example:
    >>> from robustvla.profiles import get_profile
    >>> p = get_profile("smoke")
    >>> p.name, p.suite, p.tasks
    ('smoke', 'libero_spatial', (0,))
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Profile:
    """Every size a notebook or command needs, in one place."""

    name: str
    description: str
    # --- environment ---
    suite: str = "libero_spatial"
    tasks: tuple[int, ...] = (0,)
    suites: tuple[str, ...] = ("libero_spatial",)  # suites swept by the evaluation tables
    resolution: int = 128  # camera height = width, pixels
    fast_visuals: bool = True  # decimated visual meshes (envs.fast_visuals)
    lite_render: bool = True  # shadows / reflections off
    # --- demonstrations ---
    demos_per_task: int = 50
    # --- policy and training ---
    policy: str = "pi0"
    policy_size: str = "small"
    train_steps: int = 20_000
    batch_size: int = 64
    chunk_size: int = 10  # H: actions predicted per query
    n_action_steps: int = 5  # k: actions executed per query
    # --- evaluation ---
    episodes_per_cell: int = 50  # episodes per (policy, perturbation, task)
    quickstart_steps: int = 40  # length of the quick-start episode
    eval_max_steps: int | None = None  # None: the suite's LIBERO episode limit
    # Fig. 3a noise levels (level 0 = the clean cell): from the paper's action range (pi0 at 52% at
    # 2.5%, failing at 5%) up to where every modality drives pi0 well below its clean rate
    levels: tuple[float, ...] = (0.025, 0.05, 0.1, 0.25, 0.5, 1.0)
    sweep_perturbations: tuple[str, ...] = ("action/gaussian", "observation/gaussian", "environment/external_force", "instruction/adversarial")
    sweep_episodes: int = 5  # episodes per (task, perturbation, level) cell of the Fig. 3a sweep
    workers: int = 2
    # episodes each worker steps in lockstep, the policy queried once for all of them (eval.lockstep;
    # above 1 it is part of the cell key: batched products round otherwise than batch 1)
    envs_per_worker: int = 4
    # --- robust fine-tuning (Table 1's protocol): every trained column starts from the same
    # baseline checkpoint and trains finetune_steps at batch_size on the same demonstrations with
    # the same optimiser settings; the control ("pi0") is the clean objective for those steps ---
    finetune_steps: int = 5_000
    finetune_lr: float = 1e-4
    table1_episodes: int = 10  # paired episodes per (task, row) for the main columns (pi0, w/o UCB, w/o out, RobustVLA)
    table1_minor_episodes: int = 5  # per (task, row) for DR, w/o in and BYOVLA
    table1_seed_episodes: int = 5  # per (task, row) for the second training seed of pi0 and RobustVLA
    table1_seeds: tuple[int, ...] = (0, 1)  # training seeds of pi0 and RobustVLA (the other columns: the first)
    mixed_episodes: int = 50  # paired episodes per task of the mixed-perturbation comparison (Fig. 4c: >= 200 per policy over the tasks)
    table1_column_labels: tuple[str, ...] | None = None  # the Table 1 notebook's default columns (None: all of table1_columns())
    table1_perturbations: tuple[str, ...] = ("all",)  # Table 1's rows: clean + the 17 at their paper defaults; smoke: SMOKE_TABLE1_ROWS
    # pi0 against RobustVLA under varying noise level (07_robust_sweep): (perturbation, its unified
    # levels) pairs on the paper's range (action 0.5-5%, images 3.9-35% of the largest value)
    robust_sweep_levels: tuple[tuple[str, tuple[float, ...]], ...] = (("action/gaussian", (0.005, 0.0125, 0.025, 0.05)), ("observation/gaussian", (0.039, 0.1, 0.2, 0.35)))
    robust_sweep_episodes: int = 10  # paired episodes per (task, level) of 07_robust_sweep
    # the action-eps ablation and the loss-success correlation (09_action_eps)
    eps_ablation: tuple[float, ...] = (0.015, 0.03, 0.06)  # RobustVLA's eps_out (0.03: Table 1's own model)
    eps_ablation_episodes: int = 10  # paired episodes per (task, row) on clean and the 5 action rows
    ucb_ablation_episodes: int = 10  # paired episodes per (task, row) of 10_ucb_ablation, on clean and the 6 observation rows
    heldout_demos_per_task: int = 5  # demonstrations no model trains on, for the adversarial loss
    heldout_loss_frames: int = 512  # held-out frames the adversarial loss is averaged over
    backbone_episodes: int = 5  # paired episodes per (task, row) and per (task, level) of 05_backbones and 06_openvla_table
    backbone_perturbations: tuple[str, ...] = ("all",)  # the rows of 05_backbones and 06_openvla_table: Table 1's (clean + the 17); smoke: SMOKE_ROWS
    # the FR5 twin (13_fr5, paper section 5.3): a pi0 from scratch on its own demos, then Table 1's protocol
    fr5_tasks: tuple[int, ...] = (0, 1, 2, 3)
    fr5_demos_per_task: int = 25
    fr5_trials: int = 10  # paired trials per task per noise modality (and clean)
    # Fig. 6 (14_fr5_scaling): pi0 and RobustVLA on 25 / 50 / 100 demos of one task (the paper's task 1)
    fr5_scaling_demos: tuple[int, ...] = (25, 50, 100)
    fr5_scaling_task: int = 0  # the FR5 task index (robustvla.envs.fr5.TASKS): 0 is the paper's task 1, the blue bowl
    # LIBERO-long (15_libero_long, the paper's appendix fig:long): a pi0 from scratch on that suite's
    # demos, then Table 1's protocol. cpu: the first four tasks of libero_10 with two pick-and-place
    # subgoals (0, 1, 4, 6); the scripted expert solved 30/30 episodes of its six plannable tasks
    # (0, 1, 4, 5, 6, 7; 5 is one subgoal, 7 repeats 0's scene), the four in 201 steps on average of
    # the 520 allowed (seeds 0-4 each, 2026-12-24)
    long_suite: str = "libero_10"
    long_tasks: tuple[int, ...] = (0, 1, 4, 6)
    long_demos_per_task: int = 50
    long_episodes: int = 5  # paired episodes per (task, row)
    long_perturbations: tuple[str, ...] = ("all",)  # its rows: Table 1's (clean + the 17); smoke: clean + one per modality
    extra: dict = field(default_factory=dict)

    def replace(self, **changes) -> "Profile":
        """A copy with some fields changed (e.g. from notebook parameters)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"unknown profile fields {sorted(unknown)}; valid: {sorted(f.name for f in dataclasses.fields(self))}")
        return dataclasses.replace(self, **changes)

    def report_dir(self, root: str | Path | None = None) -> Path:
        """``reports/<profile>/`` under the project (or under ``root`` when given), created."""
        base = Path(root) if root is not None else PROJECT_ROOT / "reports"
        out = base / self.name
        out.mkdir(parents=True, exist_ok=True)
        return out

    def env_kwargs(self) -> dict:
        """The env settings this profile evaluates and records with (``envs.make`` keywords)."""
        return {"resolution": self.resolution, "lite": self.lite_render, "fast_visuals": self.fast_visuals}

    def table1_columns(self) -> tuple[tuple[str, str, int], ...]:
        """Table 1's columns in the paper's order: (label, method, paired episodes per (task, row))."""
        main, minor = self.table1_episodes, self.table1_minor_episodes
        return (("pi0", "baseline", main), ("DR", "dr", minor), ("BYOVLA", "byovla", minor), ("w/o in", "no_in", minor),
                ("w/o out", "no_out", main), ("w/o UCB", "no_ucb", main), ("RobustVLA", "robustvla", main))

    def to_params(self) -> dict:
        """Flat dict for MLflow params."""
        d = dataclasses.asdict(self)
        d.pop("extra")
        d.pop("description")
        return {f"profile.{k}": (",".join(map(str, v)) if isinstance(v, tuple) else v) for k, v in d.items()}


def render_settings(env_kwargs: dict | None) -> dict[str, bool]:
    """The render settings among ``envs.make`` keywords (``lite``, ``fast_visuals``), as booleans.

    >>> render_settings({"resolution": 128, "lite": 1, "fast_visuals": True})
    {'lite': True, 'fast_visuals': True}
    """
    return {k: bool(v) for k, v in (env_kwargs or {}).items() if k in ("lite", "fast_visuals")}


# CI time: the smoke rows of the notebooks that evaluate all 18 rows for several policies
# (05, 06, 15; 02 sweeps the perturbed ones): clean and one row per modality; Table 1's smoke run
# adds the other two unseen ones, so that every kind of its rows (a row, a modality's average, the
# unseen group, all) and its render check have their perturbations
SMOKE_ROWS = ("clean", "action/gaussian", "observation/gaussian", "environment/lighting", "instruction/lexical")
SMOKE_TABLE1_ROWS = (*SMOKE_ROWS, "environment/external_force", "environment/irrelevant_objects")

PROFILES: dict[str, Profile] = {
    "smoke": Profile(
        name="smoke",
        description="CI plumbing check: 1 task, tiny model, tens of steps, 1-2 episodes per cell. Numbers mean nothing.",
        tasks=(0,),
        resolution=64,
        demos_per_task=2,
        policy_size="tiny",
        train_steps=20,
        batch_size=8,
        episodes_per_cell=1,
        quickstart_steps=10,
        eval_max_steps=5,  # CI time (1 policy query an episode): smoke numbers mean nothing
        levels=(1.0,),
        sweep_perturbations=SMOKE_ROWS[1:],
        sweep_episodes=1,
        workers=1,
        envs_per_worker=1,
        finetune_steps=4,
        table1_episodes=1,
        table1_minor_episodes=1,
        table1_seed_episodes=1,
        mixed_episodes=1,
        robust_sweep_levels=(("action/gaussian", (0.05,)), ("observation/gaussian", (0.35,))),
        robust_sweep_episodes=1,
        eps_ablation=(0.015, 0.03),
        eps_ablation_episodes=1,
        ucb_ablation_episodes=1,
        heldout_demos_per_task=1,
        heldout_loss_frames=16,
        backbone_episodes=1,
        fr5_tasks=(1,),
        fr5_demos_per_task=2,
        fr5_trials=1,
        fr5_scaling_demos=(1, 3),  # not fr5_demos_per_task: its own datasets and runs, as at cpu
        fr5_scaling_task=1,
        long_tasks=(0,),
        long_demos_per_task=1,
        long_episodes=1,
        long_perturbations=SMOKE_ROWS,
        backbone_perturbations=SMOKE_ROWS,
        table1_perturbations=SMOKE_TABLE1_ROWS,
        table1_column_labels=("pi0", "BYOVLA", "w/o UCB", "RobustVLA"),  # CI: the control, the run-time wrapper, one ablation, the method
    ),
    # the dataclass defaults are the cpu profile's sizes: it names only what differs from them
    "cpu": Profile(
        name="cpu",
        description="Honest small-scale reproduction on a 2-8 core CPU machine: 4 LIBERO tasks, small pi0-architecture policy trained from scripted demos.",
        tasks=(0, 1, 2, 3),
    ),
    "paper": Profile(
        name="paper",
        description="The paper's settings: 4 LIBERO suites, 50 episodes per task, pretrained pi0 / pi0-FAST from lerobot, GPU.",
        suite="libero_spatial",
        suites=("libero_spatial", "libero_object", "libero_goal", "libero_10"),
        tasks=tuple(range(10)),
        resolution=256,
        fast_visuals=False,
        lite_render=False,
        demos_per_task=50,
        policy="pi0",
        policy_size="full",
        train_steps=30_000,
        batch_size=32,
        chunk_size=50,
        n_action_steps=50,
        episodes_per_cell=50,
        quickstart_steps=100,
        sweep_episodes=50,
        workers=8,
        envs_per_worker=1,  # not measured on a GPU machine yet
        finetune_steps=5_000,
        finetune_lr=2.5e-5,
        table1_episodes=50,
        table1_minor_episodes=50,
        table1_seed_episodes=50,
        robust_sweep_episodes=50,
        eps_ablation_episodes=50,
        heldout_demos_per_task=10,
        heldout_loss_frames=4096,
        backbone_episodes=50,
        long_tasks=(0, 1, 4, 5, 6, 7),  # every libero_10 task the scripted expert plans (the other four need a drawer, a knob or a door)
        long_episodes=50,
    ),
}

DEFAULT_PROFILE = "cpu"


def get_profile(name: str | Profile = DEFAULT_PROFILE, **overrides) -> Profile:
    """Look up a profile by name (``smoke``, ``cpu``, ``paper``), optionally overriding fields."""
    if isinstance(name, Profile):
        prof = name
    else:
        if name not in PROFILES:
            raise ValueError(f"unknown profile {name!r}; valid profiles: {', '.join(PROFILES)}")
        prof = PROFILES[name]
    return prof.replace(**overrides) if overrides else prof
