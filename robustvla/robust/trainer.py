"""Train a policy from demonstrations: one readable loop (CleanRL style), one MLflow run.

``train(TrainArgs(dataset=..., steps=...))`` or ``robustvla train --dataset PATH --steps N``.

Top to bottom: arguments (one dataclass, all logged as the run's params) -> data decoded into RAM
-> policy, lerobot pre/post-processors with the dataset's stats -> AdamW + warmup/cosine (lerobot's
pi0 schedule) -> EMA of the weights -> the loop: sample a batch, random-shift it, normalise it,
``method.objective`` -> backward -> clip -> step -> EMA -> log; a checkpoint every
``checkpoint_every`` steps and at the end.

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
``checkpoints/last/`` = the latest ``pretrained_model`` plus ``training_state.pt`` (raw weights,
optimiser, scheduler, EMA, generators, sampler position, loss history).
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
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from torch import nn

TRAIN_KIND = "train"
RESUMABLE_STATUSES = ("RUNNING", "FAILED", "KILLED")


@dataclass
class TrainArgs:
    """Everything that defines a training run (all of it is logged as MLflow params)."""

    dataset: str  # a dataset folder (LeRobot format) or hub repo id
    policy: str = "pi0"
    size: str = "small"  # robustvla.policies.pi0.sizes
    method: str = "baseline"  # robustvla.robust.methods
    steps: int = 20_000
    batch_size: int = 64  # global batch (split over processes)
    seed: int = 0
    profile: str = "cpu"  # names the MLflow experiment robustvla/<profile>/train
    init_from: str | None = None  # fine-tune: a checkpoint folder, run id or mlflow:<run id> whose (EMA) weights start the run
    # policy
    chunk_size: int = 10  # H, actions per query (issue 4's reference: 10)
    n_action_steps: int = 5  # executed per query at evaluation
    num_inference_steps: int = 10  # Euler steps (lerobot pi0 default)
    normalization: str = "MEAN_STD"  # state/action: MEAN_STD (lerobot pi0) or QUANTILES (lerobot pi05)
    # optimiser: AdamW with lerobot pi0's betas/eps/weight decay/clip; peak lr for training from scratch
    lr: float = 3e-4
    min_lr: float = 3e-5  # cosine floor (lerobot pi0: peak / 10)
    warmup_steps: int = 500  # linear warmup, capped at 10% of the steps
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = 1e-8
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    ema_decay: float = 0.999  # EMA of weights, warmed up as min(decay, (1+k)/(10+k))
    shift_px: int | None = None  # random-shift pad in pixels; None: resolution // 16 (4 px at 64 px)
    # bookkeeping
    checkpoint_every: int = 1000
    log_every: int = 10
    run_name: str | None = None

    def identity(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("run_name")
        if d["init_from"] is None:  # runs from scratch keep the params they had before fine-tuning existed
            d.pop("init_from")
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


def build_policy(args: TrainArgs, demos, device: str = "cpu"):
    """(policy, preprocessor, postprocessor) for ``args`` with the stats of ``demos``."""
    from lerobot.configs import NormalizationMode

    from robustvla.policies.pi0 import RobustPI0Policy, make_pi0_config, make_pi0_pre_post_processors

    if args.policy != "pi0":
        raise ValueError(f"unknown policy {args.policy!r}; valid policies: pi0")
    if args.normalization not in ("MEAN_STD", "QUANTILES"):
        raise ValueError(f"normalization must be MEAN_STD or QUANTILES, got {args.normalization!r}")
    from robustvla.policies.pi0.configuration import libero_policy_features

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
    pre, post = make_pi0_pre_post_processors(config, stats)
    from lerobot.processor import DeviceProcessorStep

    for i, step in enumerate(pre.steps):  # this process's device (e.g. cuda:1 under accelerate), not just its type
        if isinstance(step, DeviceProcessorStep):
            pre.steps[i] = DeviceProcessorStep(device=str(device), float_dtype=step.float_dtype)
    return policy, pre, post


def _load_init_weights(policy: nn.Module, source: str) -> dict:
    """Load a trained checkpoint's weights into ``policy`` (fine-tuning, as the paper fine-tunes
    RobustVLA from the clean policy). The sizes must match: every key, every shape. Returns the
    source and its content hash (:func:`robustvla.policies.policy_version`) for the run's params."""
    from safetensors.torch import load_file

    from robustvla.policies.loading import policy_version, resolve_checkpoint

    path = resolve_checkpoint(source)
    state = load_file(str(path / "model.safetensors"))
    own = policy.state_dict()
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    shapes = [k for k in set(own) & set(state) if own[k].shape != state[k].shape]
    if missing or unexpected or shapes:
        raise ValueError(
            f"init_from {source!r} does not fit this policy (different size?): {len(missing)} missing keys {missing[:3]}, "
            f"{len(unexpected)} unexpected {unexpected[:3]}, {len(shapes)} with other shapes {sorted(shapes)[:3]}"
        )
    policy.load_state_dict(state, strict=True)
    return {"source": str(source), "version": policy_version(path)}


def _to_float(x) -> float:
    return float(x.detach()) if isinstance(x, torch.Tensor) else float(x)


# ----------------------------------------------------------------------------- MLflow run
def _find_runs(experiment: str, params: dict, statuses) -> list:
    import mlflow

    from robustvla.track import setup_mlflow
    from robustvla.track.mlflow_runs import PARAMS_HASH_TAG, params_hash

    setup_mlflow()
    exp = mlflow.get_experiment_by_name(experiment)
    if exp is None:
        return []
    runs = mlflow.search_runs(
        experiment_ids=[exp.experiment_id], filter_string=f"tags.`{PARAMS_HASH_TAG}` = '{params_hash(params)}'",
        order_by=["attributes.start_time DESC"], output_format="list",
    )
    return [r for r in runs if r.info.status in statuses]


@contextlib.contextmanager
def _open_run(experiment: str, params: dict, run_name: str | None, resume: bool, force: bool, context: dict | None = None):
    """(active run, 'new' | 'resumed' | 'finished')."""
    import mlflow

    from robustvla.track import setup_mlflow, start_run

    if not force:
        done = _find_runs(experiment, params, ("FINISHED",))
        if done:
            yield done[0], "finished"
            return
    unfinished = _find_runs(experiment, params, RESUMABLE_STATUSES) if resume else []
    if unfinished:
        setup_mlflow(experiment)
        with mlflow.start_run(run_id=unfinished[0].info.run_id) as run:
            yield run, "resumed"
    else:
        with start_run(experiment, params, kind=TRAIN_KIND, run_name=run_name, context=context) as run:
            yield run, "new"


def _download_last_checkpoint(run_id: str, dst: Path) -> Path | None:
    import mlflow

    try:
        names = [a.path for a in mlflow.MlflowClient().list_artifacts(run_id, "checkpoints/last")]
    except Exception:  # noqa: BLE001  mlflow raises store-specific errors
        return None
    if "checkpoints/last/training_state.pt" not in names:
        return None
    return Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path="checkpoints/last", dst_path=str(dst)))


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
) -> TrainResult:
    """Train ``args`` in an MLflow run (resuming an unfinished one with the same params; reusing a
    finished one unless ``force``). ``callback(step, metrics)`` runs after every step (tests).
    Local checkpoints go to ``out_dir`` (default ``<project>/outputs/train/<run id>``)."""
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs, broadcast_object_list
    from tqdm.auto import tqdm

    from robustvla.data import open_dataset
    from robustvla.profiles import get_profile
    from robustvla.robust.data import InMemoryDemos
    from robustvla.robust.flow_matching import sample_flow_noise_time
    from robustvla.robust.methods import get_method
    from robustvla.track import experiment_name

    if num_threads:
        torch.set_num_threads(num_threads)
    method = get_method(args.method, **(method_kwargs or {}))
    profile = get_profile(args.profile)
    accelerator = Accelerator(cpu=not torch.cuda.is_available(), kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)])
    rank, world, main = accelerator.process_index, accelerator.num_processes, accelerator.is_main_process
    if args.batch_size % world:
        raise ValueError(f"batch size {args.batch_size} is not divisible by the {world} processes")
    local_bs = args.batch_size // world

    # ---- data (all frames in RAM, at the policy's resolution)
    from robustvla.policies.pi0.sizes import get_size

    size = get_size(args.size)  # fails before the slow data decode
    dataset = open_dataset(args.dataset)
    demos = InMemoryDemos(dataset, chunk_size=args.chunk_size, resolution=size.image_resolution)
    shift_px = args.shift_px if args.shift_px is not None else max(1, demos.resolution // 16)

    # ---- policy, processors, optimiser, schedule, EMA
    torch.manual_seed(args.seed)  # weight init
    policy, preprocessor, postprocessor = build_policy(args, demos, device=str(accelerator.device))
    init = _load_init_weights(policy, args.init_from) if args.init_from else None
    policy.train()
    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=args.lr, betas=tuple(args.betas), eps=args.eps, weight_decay=args.weight_decay)
    scheduler = policy.config.get_scheduler_preset().build(optimizer, args.steps)
    ema = EMA(policy, args.ema_decay)
    data_gen = torch.Generator().manual_seed(args.seed)
    noise_gen = torch.Generator().manual_seed(args.seed + 1)
    sampler = EpochSampler(len(demos), args.batch_size, data_gen)
    objective = accelerator.prepare(Objective(policy, method))

    run_params = {
        "train": args.identity(),
        "data": {"frames": len(demos), "episodes": demos.num_episodes, "tasks": len(demos.tasks), "fingerprint": demos.fingerprint(), "resolution": demos.resolution},
        "policy": {"size": args.size, **policy.num_parameters(), "image_resolution": policy.config.image_resolution[0], "max_action_dim": policy.config.max_action_dim},
        **({"init": init} if init else {}),
        **({"method": method.params()} if hasattr(method, "params") else {}),  # robust methods' hyperparameters
    }
    experiment = experiment_name(TRAIN_KIND, args.profile)
    losses: list[float] = []
    start_step, resumed_from, run_id, sps = 0, None, None, 0.0

    # the profile's other settings (evaluation sizes, ...) are logged but do not key the run:
    # changing how a profile evaluates never retrains its policies
    with (_open_run(experiment, run_params, args.run_name, resume, force, context=profile.to_params()) if main else contextlib.nullcontext((None, None))) as (run, state):
        status = [state, run.info.run_id if run is not None else None]
        broadcast_object_list(status)
        state, run_id = status
        if state == "finished":
            return _finished_result(run_id)
        from robustvla.profiles import PROJECT_ROOT

        work = Path(out_dir) if out_dir is not None else PROJECT_ROOT / "outputs" / "train" / run_id
        if main:
            work.mkdir(parents=True, exist_ok=True)
        # ---- resume from the run's last checkpoint
        ckpt = [None]
        if state == "resumed" and main:
            got = _download_last_checkpoint(run_id, work / "resume")
            ckpt = [str(got) if got else None]
        broadcast_object_list(ckpt)
        if ckpt[0] is not None:
            ts = torch.load(Path(ckpt[0]) / "training_state.pt", weights_only=False)
            policy.load_state_dict(ts["model"])
            optimizer.load_state_dict(ts["optimizer"])
            scheduler.load_state_dict(ts["scheduler"])
            ema.load_state_dict(ts["ema"])
            data_gen.set_state(ts["data_gen"])
            noise_gen.set_state(ts["noise_gen"])
            sampler.load_state_dict(ts["sampler"])
            losses, start_step = list(ts["losses"]), ts["step"]
            if "method" in ts and hasattr(method, "load_state_dict"):
                method.load_state_dict(ts["method"])
            resumed_from = start_step
        if main:
            import mlflow

            mlflow.set_tags({"robustvla.world_size": str(world), "robustvla.device": str(accelerator.device), "robustvla.num_threads": str(torch.get_num_threads())})
            if resumed_from is not None:
                mlflow.set_tag("robustvla.resumed_from_step", str(resumed_from))
                print(f"resuming MLflow run {run_id} from step {resumed_from}")

        bar = tqdm(total=args.steps, initial=start_step, disable=not (progress and main), desc=f"train {args.size}/{args.method}", dynamic_ncols=True)
        last_good = resumed_from
        pending: list[tuple[int, dict]] = []
        t_window, n_window = time.perf_counter(), 0
        for step in range(start_step + 1, args.steps + 1):
            # -- batch: the same global draw on every process, each takes its slice
            idx = sampler.next()
            raw = demos.batch(idx, shift_px=shift_px, generator=data_gen)
            noise, flow_t = sample_flow_noise_time(policy, args.batch_size, generator=noise_gen)
            sl = slice(rank * local_bs, (rank + 1) * local_bs)
            raw = {k: v[sl] for k, v in raw.items()}
            batch = preprocessor(raw)
            noise, flow_t = noise[sl].to(accelerator.device), flow_t[sl].to(accelerator.device)
            if hasattr(method, "reseed"):  # robust methods: their per-sample draws derive from the noise generator
                method.reseed(int(torch.randint(0, 2**62, (1,), generator=noise_gen)) + rank)

            # -- objective, backward, step
            losses_now = objective(batch, noise, flow_t)
            loss = losses_now["loss"]
            global_loss = accelerator.reduce(loss.detach().clone(), reduction="mean")
            if not torch.isfinite(global_loss):
                where = f"the last good checkpoint is step {last_good} (MLflow run {run_id}, artifacts checkpoints/last)" if last_good else "no checkpoint was written yet"
                raise NonFiniteLossError(f"loss is {float(global_loss)} at step {step}: training stopped before applying it; {where}")
            optimizer.zero_grad(set_to_none=True)
            accelerator.backward(loss)
            grad_norm = torch.nn.utils.clip_grad_norm_(params, args.grad_clip)
            optimizer.step()
            scheduler.step()
            ema.update(policy, step)

            # -- log
            metrics = {f"train/{k}": _to_float(accelerator.reduce(v.detach().clone(), reduction="mean")) for k, v in losses_now.items() if k != "loss"}
            metrics.update({"train/loss": _to_float(global_loss), "train/grad_norm": _to_float(grad_norm), "train/lr": scheduler.get_last_lr()[0]})
            losses.append(metrics["train/loss"])
            n_window += 1
            pending.append((step, metrics))
            if step % args.log_every == 0 or step == args.steps:
                sps = n_window / max(time.perf_counter() - t_window, 1e-9)
                pending[-1][1].update({"train/steps_per_s": sps, "train/samples_per_s": sps * args.batch_size})
                if main:
                    _log_metrics(run_id, pending)
                bar.set_postfix(loss=f"{metrics['train/loss']:.4f}", sps=f"{sps:.2f}")
                pending, t_window, n_window = [], time.perf_counter(), 0
            bar.update(1)
            if callback is not None:
                callback(step, metrics)

            # -- checkpoint
            if step % args.checkpoint_every == 0 or step == args.steps:
                if main:
                    _log_metrics(run_id, pending)
                    pending = []
                    _save_checkpoint(work, step, args, policy, ema, preprocessor, postprocessor, optimizer, scheduler, data_gen, noise_gen, sampler, losses, method)
                accelerator.wait_for_everyone()
                last_good = step
                t_window, n_window = time.perf_counter(), 0
        bar.close()
        if main:
            import mlflow

            mlflow.log_metric("train/final_loss", losses[-1] if losses else float("nan"), step=args.steps)
            _log_loss_curve(losses)
    accelerator.wait_for_everyone()
    final = work / "last" / "pretrained_model"
    return TrainResult(run_id, losses, final if final.exists() else None, sps, resumed_from)


def _log_metrics(run_id: str, pending: list[tuple[int, dict]]) -> None:
    """Every step's metrics in one MLflow call (one sqlite write per log interval)."""
    if not pending:
        return
    import mlflow
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    metrics = [Metric(k, float(v), now, step) for step, m in pending for k, v in m.items() if math.isfinite(float(v))]
    for i in range(0, len(metrics), 900):
        mlflow.MlflowClient().log_batch(run_id, metrics=metrics[i : i + 900])


def _log_loss_curve(losses: list[float]) -> None:
    import mlflow

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "loss_curve.csv"
        path.write_text("step,loss\n" + "".join(f"{i + 1},{v!r}\n" for i, v in enumerate(losses)))
        mlflow.log_artifact(str(path))


def _save_checkpoint(work: Path, step: int, args: TrainArgs, policy, ema: EMA, pre, post, optimizer, scheduler, data_gen, noise_gen, sampler, losses, method=None) -> None:
    """Write ``checkpoints/step_XXXXXXX/pretrained_model`` and ``checkpoints/last`` (MLflow artifacts)."""
    import mlflow

    last = work / "last"
    tmp = work / "last.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    pretrained = tmp / "pretrained_model"
    ema_policy = copy.deepcopy(policy)
    ema_policy.load_state_dict({**policy.state_dict(), **ema.shadow})
    ema_policy.save_pretrained(pretrained)
    pre.save_pretrained(pretrained)
    post.save_pretrained(pretrained)
    (pretrained / "train_config.json").write_text(json.dumps({**dataclasses.asdict(args), "step": step}, indent=2))
    state = {
        "step": step, "model": policy.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "ema": ema.state_dict(),
        "data_gen": data_gen.get_state(), "noise_gen": noise_gen.get_state(), "sampler": sampler.state_dict(), "losses": list(losses),
        "torch_rng": torch.get_rng_state(),
    }
    if method is not None and hasattr(method, "state_dict"):  # e.g. the UCB balancer
        state["method"] = method.state_dict()
    torch.save(state, tmp / "training_state.pt")
    shutil.rmtree(last, ignore_errors=True)
    os.replace(tmp, last)
    mlflow.log_artifacts(str(last / "pretrained_model"), artifact_path=f"checkpoints/step_{step:07d}/pretrained_model")
    mlflow.log_artifacts(str(last / "pretrained_model"), artifact_path="checkpoints/last/pretrained_model")
    mlflow.log_artifact(str(last / "training_state.pt"), artifact_path="checkpoints/last")  # last: it marks the checkpoint complete
    mlflow.log_metric("checkpoint/step", step, step=step)


def _finished_result(run_id: str) -> TrainResult:
    import mlflow

    hist = mlflow.MlflowClient().get_metric_history(run_id, "train/loss")
    by_step = {m.step: m.value for m in hist}
    run = mlflow.get_run(run_id)
    sps = float(run.data.metrics.get("train/steps_per_s", 0.0))
    return TrainResult(run_id, [by_step[k] for k in sorted(by_step)], None, sps, None, reused=True)
