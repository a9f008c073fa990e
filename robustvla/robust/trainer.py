"""Train a policy from demonstrations: one readable loop (CleanRL style), one MLflow run.

``train(TrainArgs(dataset=..., steps=...))`` or ``robustvla train --dataset PATH --steps N``.

Top to bottom: arguments (one dataclass, all logged as the run's params) -> data decoded into RAM
-> policy, lerobot pre/post-processors with the dataset's stats -> AdamW + warmup/cosine (lerobot's
pi0 schedule) -> EMA of the weights -> the loop: sample a batch, random-shift it, normalise it,
``method.objective`` -> backward -> clip -> step -> EMA -> log; a checkpoint every
``checkpoint_every`` steps and at the end, and a resume point (``checkpoints/last`` only) every
``resume_every`` steps between them, so that a slow fine-tune killed mid-way loses minutes.

Reproducible: every random draw (batch order, shifts, flow noise and times) comes from two
seeded generators whose states are checkpointed with the model, optimiser, scheduler and EMA, so
the same seed and data give the same loss curve and a run killed and resumed reproduces the
uninterrupted one. A run that did not finish (crashed, killed) is resumed by the next call with
the same params, in the same MLflow run, from its last checkpoint. A non-finite loss stops the
run (``NonFiniteLossError``) before the bad step touches the weights; the last checkpoint stays.

Data-parallel under ``accelerate launch`` without changes: every process draws the same global
batch and noise and trains on its slice, DDP averages gradients, so ``N`` processes take the
same step as one process on the whole batch. ``batch_size`` is the global batch.

Checkpoint layout (MLflow artifacts of the run): ``checkpoints/step_XXXXXXX/pretrained_model``
(EMA weights, lerobot ``save_pretrained`` layout: config.json, model.safetensors, pre/post-
processor json + normalisation stats, train_config.json) for every checkpoint, and
``checkpoints/last/`` = the latest ``pretrained_model`` (a checkpoint's or a resume point's) plus ``training_state.pt``
(:class:`TrainState`: raw weights, optimiser, scheduler, EMA, generators, sampler position, the
method's state, loss history).

Methods over input arms (``robustvla``, its ablations, ``dr``) also score every arm on the step's
batch every ``arm_gap_every`` steps (no PGD, its own generator: training is unchanged) and log each
arm's raw loss gap as ``arm_gap/<arm>``.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import mlflow
import torch
from accelerate import Accelerator
from accelerate.utils import DistributedDataParallelKwargs, broadcast_object_list
from lerobot.configs import NormalizationMode
from lerobot.processor import DeviceProcessorStep
from mlflow.entities import Metric
from safetensors.torch import load_file
from torch import nn
from tqdm.auto import tqdm

from robustvla.data import open_dataset
from robustvla.policies import POLICIES
from robustvla.policies.autoregressive import is_token_policy
from robustvla.policies.loading import policy_version, resolve_checkpoint
from robustvla.policies.openvla import RobustOpenVLAPolicy, make_openvla_config, make_openvla_pre_post_processors
from robustvla.policies.pi0 import RobustPI0Policy, make_pi0_config, make_pi0_pre_post_processors
from robustvla.policies.pi0.configuration import libero_policy_features
from robustvla.policies.pi0.flow_matching import sample_flow_noise_time
from robustvla.policies.pi0.sizes import get_size
from robustvla.policies.pi0_fast import FastActionTokenizer, RobustPI0FastPolicy, make_pi0_fast_config, make_pi0_fast_pre_post_processors, quantile_normalize
from robustvla.profiles import PROJECT_ROOT, get_profile
from robustvla.robust.data import InMemoryDemos, normalized_per_raw
from robustvla.robust.lerobot_init import is_lerobot_spec, lerobot_pi0_processors, load_lerobot_pi0_weights
from robustvla.robust.methods import get_method
from robustvla.robust.robust_methods import arm_short
from robustvla.track import experiment_name, setup_mlflow
from robustvla.track.bundles import IMPORTED_TAG
from robustvla.track.mlflow_runs import experiment_runs, find_run_by_hash, flatten_params, params_hash, runs_with_hash, start_or_resume_run, tracking_uri, training_run_name
from robustvla.track.registry import register_training_run

TRAIN_KIND = "train"
ARM_GAP_EVERY = 100


@dataclass
class TrainArgs:
    """Everything that defines a training run (all of it is logged as MLflow params)."""

    dataset: str  # a dataset folder (LeRobot format) or hub repo id
    policy: str = "pi0"  # policy type (robustvla.policies)
    size: str = "small"  # robustvla.policies.pi0.sizes
    method: str = "baseline"  # robustvla.robust.methods
    steps: int = 20_000  # optimiser steps
    batch_size: int = 64  # global batch (split over processes)
    seed: int = 0  # training seed: batch order, shifts, flow noise and times
    profile: str = "cpu"  # names the MLflow experiment robustvla/<profile>/train
    init_from: str | None = None  # fine-tune: a checkpoint folder, run id, mlflow:<run id> or lerobot:<folder or hub id> (a lerobot pi0) whose weights start the run
    # policy
    chunk_size: int = 10  # H, actions per query
    n_action_steps: int = 5  # executed per query at evaluation
    num_inference_steps: int = 10  # Euler steps (lerobot pi0 default)
    normalization: str = "MEAN_STD"  # state/action: MEAN_STD (lerobot pi0) or QUANTILES (lerobot pi05)
    # optimiser: AdamW with lerobot pi0's betas/eps/weight decay/clip; peak lr for training from scratch
    lr: float = 3e-4  # peak learning rate (training from scratch)
    min_lr: float = 3e-5  # cosine floor (lerobot pi0: peak / 10)
    warmup_steps: int = 500  # linear warmup, capped at 10% of the steps
    betas: tuple[float, float] = (0.9, 0.95)  # AdamW betas (lerobot pi0)
    eps: float = 1e-8  # AdamW epsilon (lerobot pi0)
    weight_decay: float = 0.01  # AdamW weight decay (lerobot pi0)
    grad_clip: float = 1.0  # gradient-norm clip (lerobot pi0)
    ema_decay: float = 0.999  # EMA of weights, warmed up as min(decay, (1+k)/(10+k))
    shift_px: int | None = None  # random-shift pad in pixels; None: resolution // 16 (4 px at 64 px)
    # bookkeeping
    checkpoint_every: int = 1000  # steps between checkpoints (each kept as checkpoints/step_XXXXXXX, and a resume point)
    resume_every: int | None = None  # steps between extra resume points (checkpoints/last only); None: checkpoints only. Not part of the run's identity
    log_every: int = 10  # steps between MLflow metric writes
    arm_gap_every: int = ARM_GAP_EVERY  # methods over input arms: log every arm's loss gap every N steps (0: never)
    run_name: str | None = None  # MLflow run name (not part of the run's identity)

    def identity(self) -> dict:
        """The params that key the run. Fields added after the first runs leave it when at their
        default, so those runs keep their keys."""
        d = dataclasses.asdict(self)
        d.pop("run_name")
        d.pop("resume_every")  # where a killed run resumes from changes nothing it computes
        if d["init_from"] is None:  # runs from scratch keep the params they had before fine-tuning existed
            d.pop("init_from")
        if d["arm_gap_every"] == ARM_GAP_EVERY:
            d.pop("arm_gap_every")
        return d


@dataclass
class TrainResult:
    run_id: str
    losses: list[float]  # per step, from step 1
    checkpoint_dir: Path | None  # local copy of the last checkpoint's pretrained_model
    steps_per_s: float
    resumed_from: int | None = None
    reused: bool = False  # a finished run with these params existed; nothing was trained


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite; the run stopped before applying that step."""


# ----------------------------------------------------------------------------- pieces
class Objective(nn.Module):
    """What accelerate wraps: DDP syncs gradients of a module whose forward was called, so the
    method's whole objective (any number of prefix/suffix passes) runs inside this forward."""

    def __init__(self, policy: nn.Module, method):
        super().__init__()
        self.policy, self.method = policy, method

    def forward(self, batch, noise, time):
        return self.method.objective(self.policy, batch, noise, time)


class EMA:
    """Exponential moving average of a module's floating-point state."""

    def __init__(self, module: nn.Module, decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in module.state_dict().items() if v.is_floating_point()}

    @torch.no_grad()
    def update(self, module: nn.Module, step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        current = module.state_dict()
        keys = list(self.shadow)
        shadow = [self.shadow[k] for k in keys]
        torch._foreach_mul_(shadow, d)
        torch._foreach_add_(shadow, [current[k].detach() for k in keys], alpha=1 - d)

    def state_dict(self) -> dict:
        return {"decay": self.decay, "shadow": self.shadow}

    def load_state_dict(self, state: dict) -> None:
        self.decay = state["decay"]
        for k, v in state["shadow"].items():
            self.shadow[k].copy_(v)


class EpochSampler:
    """Global batches of frame indices: a fresh permutation per epoch (drawn from ``generator``),
    the tail that does not fill a batch dropped. Its state is the permutation and position."""

    def __init__(self, n: int, batch_size: int, generator: torch.Generator):
        if batch_size > n:
            raise ValueError(f"batch size {batch_size} exceeds the {n} frames of the dataset")
        self.n, self.batch_size, self.generator = n, batch_size, generator
        self.perm, self.pos, self.epoch = torch.randperm(n, generator=generator), 0, 0

    def next(self) -> torch.Tensor:
        if self.pos + self.batch_size > self.n:
            self.perm, self.pos, self.epoch = torch.randperm(self.n, generator=self.generator), 0, self.epoch + 1
        idx = self.perm[self.pos : self.pos + self.batch_size]
        self.pos += self.batch_size
        return idx

    def state_dict(self) -> dict:
        return {"perm": self.perm, "pos": self.pos, "epoch": self.epoch}

    def load_state_dict(self, s: dict) -> None:
        self.perm, self.pos, self.epoch = s["perm"], s["pos"], s["epoch"]


class _GeneratorState:
    """A ``torch.Generator`` behind ``state_dict``/``load_state_dict``."""

    def __init__(self, generator: torch.Generator):
        self.generator = generator

    def state_dict(self) -> torch.Tensor:
        return self.generator.get_state()

    def load_state_dict(self, state: torch.Tensor) -> None:
        self.generator.set_state(state)


@dataclass
class TrainState:
    """Everything a run needs to go on exactly where it stopped: the step, the loss history and
    the stateful objects. ``state_dict()`` is the checkpoint's ``training_state.pt``; its keys are
    those of the first checkpoints, so they still load. The method's state (e.g. the UCB
    balancer) is there when the method has one."""

    policy: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    ema: EMA
    data_gen: torch.Generator  # batch order and random shifts
    noise_gen: torch.Generator  # flow noise and times, and the method's per-step seed
    sampler: EpochSampler
    method: object = None
    step: int = 0
    losses: list[float] = field(default_factory=list)

    @classmethod
    def create(cls, args: TrainArgs, policy: nn.Module, num_frames: int, method=None) -> "TrainState":
        """A fresh state: AdamW + lerobot pi0's warmup/cosine schedule, the weights' EMA, two
        generators seeded from ``args.seed`` and the first epoch's permutation."""
        params = [p for p in policy.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(params, lr=args.lr, betas=tuple(args.betas), eps=args.eps, weight_decay=args.weight_decay)
        scheduler = policy.config.get_scheduler_preset().build(optimizer, args.steps)
        ema = EMA(policy, args.ema_decay)
        data_gen = torch.Generator().manual_seed(args.seed)
        noise_gen = torch.Generator().manual_seed(args.seed + 1)
        return cls(policy, optimizer, scheduler, ema, data_gen, noise_gen, EpochSampler(num_frames, args.batch_size, data_gen), method)

    def _parts(self) -> dict:
        """Name in ``training_state.pt`` -> the object whose ``state_dict`` is stored there."""
        parts = {"model": self.policy, "optimizer": self.optimizer, "scheduler": self.scheduler, "ema": self.ema,
                 "data_gen": _GeneratorState(self.data_gen), "noise_gen": _GeneratorState(self.noise_gen), "sampler": self.sampler}
        if hasattr(self.method, "state_dict"):
            parts["method"] = self.method
        return parts

    def state_dict(self) -> dict:
        return {"step": self.step, "losses": list(self.losses), "torch_rng": torch.get_rng_state(), **{k: p.state_dict() for k, p in self._parts().items()}}

    def load_state_dict(self, state: dict) -> None:
        for name, part in self._parts().items():
            if name != "method" or name in state:  # a method's state is optional (the baseline has none)
                part.load_state_dict(state[name])
        self.step, self.losses = state["step"], list(state["losses"])
        if "torch_rng" in state:
            torch.set_rng_state(state["torch_rng"])

    def save(self, path: Path) -> None:
        torch.save(self.state_dict(), path)

    def load(self, path: Path) -> None:
        self.load_state_dict(torch.load(path, weights_only=False))


def build_policy(args: TrainArgs, demos, device: str = "cpu"):
    """(policy, preprocessor, postprocessor) for ``args`` with the stats of ``demos``."""
    if args.policy not in POLICIES:
        raise ValueError(f"unknown policy {args.policy!r}; valid policies: {', '.join(POLICIES)}")
    if args.normalization not in ("MEAN_STD", "QUANTILES"):
        raise ValueError(f"normalization must be MEAN_STD or QUANTILES, got {args.normalization!r}")
    if is_lerobot_spec(args.init_from) and args.policy != "pi0":
        raise ValueError(f"init_from {args.init_from!r} (a lerobot checkpoint) fine-tunes policy 'pi0'; got policy {args.policy!r}")
    if args.policy != "pi0":
        return _build_token_policy(args, demos, device)
    inputs, outputs = libero_policy_features(demos.resolution, demos.image_keys)
    mode = NormalizationMode[args.normalization]
    config = make_pi0_config(
        args.size, input_features=inputs, output_features=outputs, chunk_size=args.chunk_size, n_action_steps=args.n_action_steps,
        num_inference_steps=args.num_inference_steps, device=torch.device(device).type,
        normalization_mapping={"VISUAL": NormalizationMode.IDENTITY, "STATE": mode, "ACTION": mode},
        optimizer_lr=args.lr, optimizer_betas=tuple(args.betas), optimizer_eps=args.eps, optimizer_weight_decay=args.weight_decay,
        optimizer_grad_clip_norm=args.grad_clip, scheduler_warmup_steps=min(args.warmup_steps, max(1, args.steps // 10)), scheduler_decay_steps=args.steps, scheduler_decay_lr=args.min_lr,
    )
    stats = {k: {s: torch.as_tensor(v, dtype=torch.float32) for s, v in demos.stats[k].items()} for k in ("observation.state", "action")}
    policy = RobustPI0Policy(config).to(device)
    if is_lerobot_spec(args.init_from):  # a lerobot pi0: its own pipelines (tokenizer, image steps), the demos' stats
        pre, post = lerobot_pi0_processors(args.init_from, config, stats, device)
    else:
        pre, post = make_pi0_pre_post_processors(config, stats)
    _preprocess_on(pre, device)
    return policy, pre, post


def _preprocess_on(pre, device: str) -> None:
    for i, step in enumerate(pre.steps):  # this process's device (e.g. cuda:1 under accelerate), not just its type
        if isinstance(step, DeviceProcessorStep):
            pre.steps[i] = DeviceProcessorStep(device=str(device), float_dtype=step.float_dtype)


def _build_token_policy(args: TrainArgs, demos, device: str):
    """pi0-FAST or OpenVLA-style at ``args.size``. Their recipes fix the action normalisation:
    1st-99th percentiles to [-1, 1] (QUANTILES); ``args.normalization`` applies to the state.
    pi0-FAST fits its FAST tokenizer on the demos' normalised chunks (every frame's chunk of
    ``chunk_size``, padded steps repeating the episode's last action, as it trains on them); the
    OpenVLA-style head predicts one action per query (``chunk_size``/``n_action_steps`` 1 in its
    config whatever ``args`` say; its targets are each chunk's first action)."""
    inputs, outputs = libero_policy_features(demos.resolution, demos.image_keys)
    norm = {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode[args.normalization], "ACTION": NormalizationMode.QUANTILES}
    common = dict(
        input_features=inputs, output_features=outputs, device=torch.device(device).type, normalization_mapping=norm,
        optimizer_lr=args.lr, optimizer_betas=tuple(args.betas), optimizer_eps=args.eps, optimizer_weight_decay=args.weight_decay,
        optimizer_grad_clip_norm=args.grad_clip, scheduler_warmup_steps=min(args.warmup_steps, max(1, args.steps // 10)), scheduler_decay_steps=args.steps, scheduler_decay_lr=args.min_lr,
    )
    stats = {k: {s: torch.as_tensor(v, dtype=torch.float32) for s, v in demos.stats[k].items()} for k in ("observation.state", "action")}
    if args.policy == "openvla":
        config = make_openvla_config(args.size, **common)
        policy = RobustOpenVLAPolicy(config).to(device)
        pre, post = make_openvla_pre_post_processors(config, stats)
    else:
        chunks = quantile_normalize(demos.action[demos.chunk_index], stats["action"]).numpy()
        config = make_pi0_fast_config(args.size, chunk_size=args.chunk_size, n_action_steps=args.n_action_steps, **common)
        tokenizer = FastActionTokenizer.fit(list(chunks), scale=config.fast_scale, vocab_size=config.fast_vocab_size)
        longest = max(len(ids) for ids in tokenizer.encode(chunks))
        config.max_action_tokens = longest + 2  # BOS + the longest demo chunk + EOS
        config.max_decoding_steps = 2 * longest + 1  # greedy decoding stops at EOS; room for longer outputs
        policy = RobustPI0FastPolicy(config, action_tokenizer=tokenizer).to(device)
        pre, post = make_pi0_fast_pre_post_processors(config, stats)
    _preprocess_on(pre, device)
    return policy, pre, post


def _load_init_weights(policy: nn.Module, source: str) -> dict:
    """Load a trained checkpoint's weights into ``policy`` (fine-tuning, as the paper fine-tunes
    RobustVLA from the clean policy). The sizes must match: every key, every shape. Returns the
    source and its content hash (:func:`robustvla.policies.policy_version`) for the run's params."""
    path = resolve_checkpoint(source)
    try:
        state = load_file(str(path / "model.safetensors"))
    except Exception as err:  # safetensors' own error names neither the file nor the run
        raise ValueError(f"init_from {source!r}: {path / 'model.safetensors'} cannot be read ({type(err).__name__}: {err}); the checkpoint is damaged or incomplete") from None
    own = policy.state_dict()
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    shapes = [k for k in set(own) & set(state) if own[k].shape != state[k].shape]
    if missing or unexpected or shapes:
        raise ValueError(
            f"init_from {source!r} does not fit this policy (different size?): {len(missing)} missing keys {missing[:3]}, "
            f"{len(unexpected)} unexpected {unexpected[:3]}, {len(shapes)} with other shapes {sorted(shapes)[:3]}"
        )
    policy.load_state_dict(state, strict=True)
    if hasattr(policy, "load_checkpoint_files"):  # e.g. pi0-FAST's tokenizer: the one the weights were trained with
        policy.load_checkpoint_files(path)
    return {"source": str(source), "version": policy_version(path)}


def _run_params(args: TrainArgs, demos, policy, init: dict | None, method) -> tuple[dict, dict]:
    """(key, where): the run's params. ``key`` (its hash keys the run) is what the run computes
    from: the arguments, the data's content, the policy, the fine-tune start's content hash and
    the method's hyperparameters (robust methods only). ``where`` is logged beside them but keys
    nothing: where the data and the start live (a dataset path, an MLflow run id), so that the
    same run computed on another machine, or imported from a bundle
    (:mod:`robustvla.track.bundles`), has the same key."""
    train = args.identity()
    where = {"train": {k: train.pop(k) for k in ("dataset", "init_from") if k in train}}
    key = {
        "train": train,
        "data": {"frames": len(demos), "episodes": demos.num_episodes, "tasks": len(demos.tasks), "fingerprint": demos.fingerprint(), "resolution": demos.resolution},
        "policy": {"size": args.size, **policy.num_parameters(), "image_resolution": policy.config.image_resolution[0], "max_action_dim": policy.config.max_action_dim},
        **({"init": {"version": init["version"]}} if init else {}),
        **({"method": method.params()} if hasattr(method, "params") else {}),
    }
    if init:
        where["init"] = {"source": init["source"]}
    return key, where


def _to_float(x) -> float:
    return float(x.detach()) if isinstance(x, torch.Tensor) else float(x)


@dataclass
class _Processes:
    """This process's share of the global batch under accelerate (one process: all of it)."""

    accelerator: Accelerator
    batch_size: int

    def __post_init__(self):
        world = self.accelerator.num_processes
        if self.batch_size % world:
            raise ValueError(f"batch size {self.batch_size} is not divisible by the {world} processes")
        self.rank, self.world, self.main, self.device = self.accelerator.process_index, world, self.accelerator.is_main_process, self.accelerator.device
        local = self.batch_size // world
        self.slice = slice(self.rank * local, (self.rank + 1) * local)

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """The mean of ``x`` over the processes (detached)."""
        return self.accelerator.reduce(x.detach().clone(), reduction="mean")


# ----------------------------------------------------------------------------- MLflow run
@contextlib.contextmanager
def _open_run(experiment: str, params: dict, run_name: str | None, resume: bool, force: bool, context: dict | None = None, reuse_imported: bool = False):
    """(active run, 'new' | 'resumed' | 'finished')."""
    if not force:
        done = runs_with_hash(experiment, params_hash(params), ("FINISHED",))
        if not done and reuse_imported:
            reusable = [(run, diff) for run, diff in _other_data_matches(experiment, params) if IMPORTED_TAG in run.data.tags and _same_recipe(diff)]
            if reusable:
                run, diff = reusable[0]
                print(f"reusing imported run {run.info.run_id} ({run.info.run_name}, bundle of run {run.data.tags[IMPORTED_TAG]}): "
                      f"it has these training parameters and was trained on demonstrations of the same config made on another machine "
                      f"({_say_diff(diff)}); pass reuse_imported=False to train on this machine's")
                done = [run]
        if done:
            yield done[0], "finished"
            return
    with start_or_resume_run(experiment, params, kind=TRAIN_KIND, run_name=run_name, context=context, resume=resume) as (run, resumed):
        if not resumed:
            for note in other_data_runs(experiment, params):  # finished runs of other demonstrations: why this one trains anew
                print(note)
        yield run, "resumed" if resumed else "new"


# what demonstrations of one config made on two machines may differ in (the expert's episodes can
# end a step apart); the episode and task counts and the resolution are the config's
_RECIPE_FREE = ("data.frames", "data.fingerprint")


def _other_data_diff(run, params: dict) -> dict[str, tuple]:
    """{param: (theirs, ours)} of the data.* params where ``run`` differs from ``params``."""
    flat = flatten_params(params)
    return {k: (run.data.params.get(k), v) for k, v in flat.items() if k.startswith("data.") and run.data.params.get(k) != v}


def _same_recipe(diff: dict) -> bool:
    return all(k in _RECIPE_FREE for k in diff)


def _say_diff(diff: dict) -> str:
    return "; ".join(f"{k.removeprefix('data.')} {theirs} there, {ours} here" for k, (theirs, ours) in diff.items())


def _other_data_matches(experiment: str, params: dict) -> list[tuple]:
    """(run, data diff) of each finished run, newest first, with every one of ``params`` but some data.* ones."""
    same = {k: v for k, v in flatten_params(params).items() if not k.startswith("data.")}
    matches = []
    for run in experiment_runs(experiment, "attributes.status = 'FINISHED'"):
        if all(run.data.params.get(k) == v for k, v in same.items()):
            diff = _other_data_diff(run, params)
            if diff:
                matches.append((run, diff))
    return matches


def other_data_runs(experiment: str, params: dict) -> list[str]:
    """Why a run trains anew although a finished run (an imported bundle, say) has every one of
    its parameters but the data's: one line per such run, naming both datasets. The expert's
    demonstrations are not bit-identical across machines (a cpu dataset made on one 2-core Xeon
    had 18,557 frames, the same config on another 18,556), and the data's content keys a run.
    ``train(reuse_imported=True)`` (the pipeline's default) reuses an imported one instead."""
    return [f"training anew: finished run {run.info.run_id} ({run.info.run_name}) has these training parameters but was "
            f"trained on other demonstrations ({_say_diff(diff)}); demonstrations made on another machine can differ"
            for run, diff in _other_data_matches(experiment, params)]


@contextlib.contextmanager
def _shared_run(procs: _Processes, experiment: str, params: dict, args: TrainArgs, resume: bool, force: bool, context: dict, reuse_imported: bool = False):
    """The main process opens the MLflow run; every process gets ('new' | 'resumed' | 'finished', run id)."""
    run_name = args.run_name or training_run_name(args.policy, args.size, args.method, args.dataset, args.seed)
    with (_open_run(experiment, params, run_name, resume, force, context=context, reuse_imported=reuse_imported) if procs.main else contextlib.nullcontext((None, None))) as (run, status):
        shared = [status, run.info.run_id if run is not None else None]
        broadcast_object_list(shared)
        yield shared[0], shared[1]


def _download_last_checkpoint(run_id: str, dst: Path) -> Path | None:
    try:
        names = [a.path for a in mlflow.MlflowClient().list_artifacts(run_id, "checkpoints/last")]
    except Exception:  # noqa: BLE001  mlflow raises store-specific errors
        return None
    if "checkpoints/last/training_state.pt" not in names:
        return None
    return Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path="checkpoints/last", dst_path=str(dst)))


def _resume(state: TrainState, procs: _Processes, status: str, run_id: str, work: Path) -> int | None:
    """Load the run's last checkpoint into ``state`` (every process); the step it resumed from."""
    ckpt = [None]
    if status == "resumed" and procs.main:
        got = _download_last_checkpoint(run_id, work / "resume")
        ckpt = [str(got) if got else None]
    broadcast_object_list(ckpt)
    if ckpt[0] is None:
        return None
    state.load(Path(ckpt[0]) / "training_state.pt")
    return state.step


class _MetricLog:
    """Each step's metrics, written to the MLflow run (main process) in one call every
    ``every`` steps, the last of them with the interval's throughput."""

    def __init__(self, run_id: str, enabled: bool, every: int, last_step: int, batch_size: int):
        self.run_id, self.enabled, self.every, self.last_step, self.batch_size = run_id, enabled, every, last_step, batch_size
        self.pending: list[tuple[int, dict]] = []
        self.steps_per_s = 0.0
        self.restart_clock()

    def restart_clock(self) -> None:
        self.t0, self.n = time.perf_counter(), 0

    def add(self, step: int, metrics: dict) -> bool:
        """Queue ``metrics``; at a log step add the throughput and write. True when written."""
        self.n += 1
        self.pending.append((step, metrics))
        if step % self.every and step != self.last_step:
            return False
        self.steps_per_s = self.n / max(time.perf_counter() - self.t0, 1e-9)
        metrics.update({"train/steps_per_s": self.steps_per_s, "train/samples_per_s": self.steps_per_s * self.batch_size})
        self.flush()
        self.restart_clock()
        return True

    def flush(self) -> None:
        if self.enabled:
            _log_metrics(self.run_id, self.pending)
        self.pending = []


# ----------------------------------------------------------------------------- one step
def _next_batch(state: TrainState, demos: InMemoryDemos, preprocessor, shift_px: int, procs: _Processes, batch_size: int):
    """The step's global draw (the same on every process: frames, shifts, flow noise and times),
    this process's slice of it, normalised: (batch, noise, time)."""
    raw = demos.batch(state.sampler.next(), shift_px=shift_px, generator=state.data_gen)
    batch = preprocessor({k: v[procs.slice] for k, v in raw.items()})
    if is_token_policy(state.policy):  # cross-entropy on action tokens: no flow noise or times
        return batch, None, None
    noise, flow_t = sample_flow_noise_time(state.policy, batch_size, generator=state.noise_gen)
    return batch, noise[procs.slice].to(procs.device), flow_t[procs.slice].to(procs.device)


def _optimizer_step(state: TrainState, procs: _Processes, loss: torch.Tensor, grad_clip: float, step: int) -> torch.Tensor:
    """backward -> clip -> AdamW -> schedule -> EMA; the gradient norm before clipping."""
    state.optimizer.zero_grad(set_to_none=True)
    procs.accelerator.backward(loss)
    grad_norm = torch.nn.utils.clip_grad_norm_([p for g in state.optimizer.param_groups for p in g["params"]], grad_clip)
    state.optimizer.step()
    state.scheduler.step()
    state.ema.update(state.policy, step)
    return grad_norm


def _arm_gap_metrics(method, state: TrainState, procs: _Processes, batch, noise, flow_t, seed: int, step: int) -> dict[str, float]:
    """``arm_gap/<arm>``: every arm's raw loss gap on the step's batch, its random draws from a
    generator of its own (the training draws are untouched), averaged over the processes."""
    generator = torch.Generator().manual_seed((seed * 1_000_003 + step) * 64 + procs.rank)
    gaps = method.arm_gaps(state.policy, batch, noise, flow_t, generator)
    return {f"arm_gap/{arm_short(a)}": _to_float(procs.mean(torch.tensor(v, device=procs.device))) for a, v in gaps.items()}


# ----------------------------------------------------------------------------- the loop
def train(
    args: TrainArgs,
    *,
    resume: bool = True,
    force: bool = False,
    progress: bool = True,
    num_threads: int | None = None,
    callback: Callable[[int, dict], None] | None = None,
    method_kwargs: dict | None = None,
    out_dir: str | Path | None = None,
    reuse_imported: bool = False,
) -> TrainResult:
    """Train ``args`` in an MLflow run (resuming an unfinished one with the same params; reusing a
    finished one unless ``force``). ``reuse_imported``: when no run has these params, reuse a
    finished run imported from a committed bundle (:mod:`robustvla.track.bundles`) that has all of
    them but was trained on demonstrations of the same config made on another machine (they can
    differ by a few frames: only ``data.frames`` and ``data.fingerprint`` may differ); it says so.
    ``callback(step, metrics)`` runs after every step (tests).
    Local checkpoints go to ``out_dir`` (default ``<project>/outputs/train/<run id>``)."""
    # ---- setup: method, processes, data (all frames in RAM), policy, training state
    if num_threads:
        torch.set_num_threads(num_threads)
    memo = None if force or int(os.environ.get("WORLD_SIZE", "1")) > 1 else _finished_memo_key(args, method_kwargs, reuse_imported)
    if memo is not None and (known := _known_finished_run(memo, experiment_name(TRAIN_KIND, args.profile))) is not None:
        return _finished_result(known)
    method = get_method(args.method, **(method_kwargs or {}))
    profile = get_profile(args.profile)
    accelerator = Accelerator(cpu=not torch.cuda.is_available(), kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)])
    procs = _Processes(accelerator, args.batch_size)
    size = get_size(args.size)  # fails before the slow data decode
    demos = InMemoryDemos(open_dataset(args.dataset), chunk_size=args.chunk_size, resolution=size.image_resolution)
    shift_px = args.shift_px if args.shift_px is not None else max(1, demos.resolution // 16)
    torch.manual_seed(args.seed)  # weight init
    policy, preprocessor, postprocessor = build_policy(args, demos, device=str(procs.device))
    if is_lerobot_spec(args.init_from):
        init = load_lerobot_pi0_weights(policy, args.init_from)
    else:
        init = _load_init_weights(policy, args.init_from) if args.init_from else None
    if hasattr(method, "check_policy"):  # e.g. an output term the policy's head does not define
        method.check_policy(policy)
    if hasattr(method, "set_action_units"):  # e.g. an action ball in raw (env) units
        method.set_action_units(normalized_per_raw(demos.stats["action"], args.normalization))
    policy.train()
    state = TrainState.create(args, policy, len(demos), method)
    objective = accelerator.prepare(Objective(policy, method))
    run_params, where = _run_params(args, demos, policy, init, method)

    # the profile's other settings (evaluation sizes, ...) are logged but do not key the run:
    # changing how a profile evaluates never retrains its policies
    with _shared_run(procs, experiment_name(TRAIN_KIND, args.profile), run_params, args, resume, force, {**profile.to_params(), **where}, reuse_imported) as (status, run_id):
        if status == "finished":
            if memo is not None:
                _FINISHED_RUNS[memo] = (run_id, params_hash(run_params))
            return _finished_result(run_id)
        work = Path(out_dir) if out_dir is not None else PROJECT_ROOT / "outputs" / "train" / run_id
        if procs.main:
            work.mkdir(parents=True, exist_ok=True)
        resumed_from = _resume(state, procs, status, run_id, work)
        if procs.main:
            _tag_run(procs, resumed_from, run_id)
        log = _MetricLog(run_id, procs.main, args.log_every, args.steps, args.batch_size)
        bar = tqdm(total=args.steps, initial=state.step, disable=not (progress and procs.main), desc=f"train {args.size}/{args.method}", dynamic_ncols=True)
        last_good = resumed_from

        for step in range(state.step + 1, args.steps + 1):
            # -- batch: the same global draw on every process, each takes its slice
            batch, noise, flow_t = _next_batch(state, demos, preprocessor, shift_px, procs, args.batch_size)
            if hasattr(method, "reseed"):  # robust methods: their per-sample draws derive from the noise generator
                method.reseed(int(torch.randint(0, 2**62, (1,), generator=state.noise_gen)) + procs.rank)

            # -- objective (stopping before a non-finite loss touches the weights), step
            terms = objective(batch, noise, flow_t)
            loss = procs.mean(terms["loss"])
            if not torch.isfinite(loss):
                where = f"the last good checkpoint is step {last_good} (MLflow run {run_id}, artifacts checkpoints/last)" if last_good else "no checkpoint was written yet"
                raise NonFiniteLossError(f"loss is {float(loss)} at step {step}: training stopped before applying it; {where}")
            grad_norm = _optimizer_step(state, procs, terms["loss"], args.grad_clip, step)
            state.step = step

            # -- log
            metrics = {f"train/{k}": _to_float(procs.mean(v)) for k, v in terms.items() if k != "loss"}
            metrics.update({"train/loss": _to_float(loss), "train/grad_norm": _to_float(grad_norm), "train/lr": state.scheduler.get_last_lr()[0]})
            if args.arm_gap_every and hasattr(method, "arm_gaps") and step % args.arm_gap_every == 0:
                metrics.update(_arm_gap_metrics(method, state, procs, batch, noise, flow_t, args.seed, step))
            state.losses.append(metrics["train/loss"])
            if log.add(step, metrics):
                bar.set_postfix(loss=f"{metrics['train/loss']:.4f}", sps=f"{log.steps_per_s:.2f}")
            bar.update(1)
            if callback is not None:
                callback(step, metrics)

            # -- checkpoint (kept), or only a resume point (checkpoints/last)
            kept = step % args.checkpoint_every == 0 or step == args.steps
            if kept or (args.resume_every and step % args.resume_every == 0):
                log.flush()
                if procs.main:
                    _save_checkpoint(work, state, args, preprocessor, postprocessor, kept=kept)
                accelerator.wait_for_everyone()
                last_good = step
                log.restart_clock()
        bar.close()
        if procs.main:
            mlflow.log_metric("train/final_loss", state.losses[-1] if state.losses else float("nan"), step=args.steps)
            _log_loss_curve(state.losses)
            register_training_run(run_id, args.policy, args.size, args.profile, args.method, args.identity(), args.dataset, args.init_from)
    accelerator.wait_for_everyone()
    if memo is not None:
        _FINISHED_RUNS[memo] = (run_id, params_hash(run_params))
    final = work / "last" / "pretrained_model"
    return TrainResult(run_id, state.losses, final if final.exists() else None, log.steps_per_s, resumed_from)


# What each train() call of this process ended with, by what keys it (its arguments, the
# method's overrides, the store, and the files of its data and start as they were): the run and
# the params hash the call computed from the data. Asking again, as every notebook does for the
# runs it evaluates, skips opening the demos, sampling their frames for the fingerprint and
# building the policy (0.8 s at smoke) when nothing changed.
_FINISHED_RUNS: dict[tuple, tuple[str, str]] = {}


def _files_stamp(source: str | None):
    """What tells a local folder's (or file's) content changed: every file's path, size and
    modification time; anything else (``mlflow:<id>``, a hub id, None) as given."""
    if source is None or not os.path.exists(source):
        return source
    root = Path(source)
    files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return tuple((str(p.relative_to(root)) if p != root else "", p.stat().st_size, p.stat().st_mtime_ns) for p in files)


def _finished_memo_key(args: TrainArgs, method_kwargs: dict | None, reuse_imported: bool) -> tuple:
    return (tracking_uri(), json.dumps(dataclasses.asdict(args), sort_keys=True, default=str), json.dumps(method_kwargs or {}, sort_keys=True, default=str),
            bool(reuse_imported), _files_stamp(args.dataset), _files_stamp(args.init_from))


def _known_finished_run(memo: tuple, experiment: str) -> str | None:
    """What the full lookup would return for a call an earlier one answered (``memo``): the
    newest finished run with the params hash that call computed, else the run it reused on other
    demonstrations (an imported bundle) while that is still finished and not deleted. None: look
    it up the full way."""
    entry = _FINISHED_RUNS.get(memo)
    if entry is None:
        return None
    run_id, key = entry
    exact = find_run_by_hash(experiment, key)
    if exact is not None:
        return exact.info.run_id
    try:
        run = mlflow.get_run(run_id)
    except mlflow.exceptions.MlflowException:
        return None
    return run_id if run.info.status == "FINISHED" and run.info.lifecycle_stage == "active" else None


def _tag_run(procs: _Processes, resumed_from: int | None, run_id: str) -> None:
    mlflow.set_tags({"robustvla.world_size": str(procs.world), "robustvla.device": str(procs.device), "robustvla.num_threads": str(torch.get_num_threads())})
    if resumed_from is not None:
        mlflow.set_tag("robustvla.resumed_from_step", str(resumed_from))
        print(f"resuming MLflow run {run_id} from step {resumed_from}")


def _log_metrics(run_id: str, pending: list[tuple[int, dict]]) -> None:
    """Every step's metrics in one MLflow call (one sqlite write per log interval)."""
    if not pending:
        return
    now = int(time.time() * 1000)
    metrics = [Metric(k, float(v), now, step) for step, m in pending for k, v in m.items() if math.isfinite(float(v))]
    for i in range(0, len(metrics), 900):
        mlflow.MlflowClient().log_batch(run_id, metrics=metrics[i : i + 900])


def _log_loss_curve(losses: list[float]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "loss_curve.csv"
        path.write_text("step,loss\n" + "".join(f"{i + 1},{v!r}\n" for i, v in enumerate(losses)))
        mlflow.log_artifact(str(path))


def _save_checkpoint(work: Path, state: TrainState, args: TrainArgs, pre, post, kept: bool = True) -> None:
    """Write ``checkpoints/last`` (MLflow artifacts: the model and the training state, what a
    killed run resumes from) and, when ``kept``, ``checkpoints/step_XXXXXXX/pretrained_model``."""
    step = state.step
    last = work / "last"
    tmp = work / "last.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    pretrained = tmp / "pretrained_model"
    ema_policy = copy.deepcopy(state.policy)
    ema_policy.load_state_dict({**state.policy.state_dict(), **state.ema.shadow})
    ema_policy.save_pretrained(pretrained)
    pre.save_pretrained(pretrained)
    post.save_pretrained(pretrained)
    (pretrained / "train_config.json").write_text(json.dumps({**dataclasses.asdict(args), "step": step}, indent=2))
    state.save(tmp / "training_state.pt")
    shutil.rmtree(last, ignore_errors=True)
    os.replace(tmp, last)
    if kept:
        mlflow.log_artifacts(str(last / "pretrained_model"), artifact_path=f"checkpoints/step_{step:07d}/pretrained_model")
    mlflow.log_artifacts(str(last / "pretrained_model"), artifact_path="checkpoints/last/pretrained_model")
    mlflow.log_artifact(str(last / "training_state.pt"), artifact_path="checkpoints/last")  # last: it marks the checkpoint complete
    mlflow.log_metric("checkpoint/step", step, step=step)


def _finished_result(run_id: str) -> TrainResult:
    hist = mlflow.MlflowClient().get_metric_history(run_id, "train/loss")
    by_step = {m.step: m.value for m in hist}
    run = mlflow.get_run(run_id)
    sps = float(run.data.metrics.get("train/steps_per_s", 0.0))
    return TrainResult(run_id, [by_step[k] for k in sorted(by_step)], None, sps, None, reused=True)
