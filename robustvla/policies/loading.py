"""A trained policy as a chunk policy for :func:`robustvla.eval.rollout`: ``reset()`` and
``select_chunk(obs) -> (H, 7)`` in the env's action units.

``load_policy(x)``: ``x`` is a checkpoint folder (a ``pretrained_model`` folder, or a folder that
holds one, e.g. ``.../last``) or an MLflow run id of a training run (its ``checkpoints/last``).
``select_chunk`` turns the env observation (``pixels/image``, ``pixels/image2`` uint8 HxWx3,
``agent_pos`` (8,), ``task`` str) into the dataset's feature names, runs the saved preprocessor
(instruction embedding, normalisation), samples a chunk with seeded noise (the same seed and
observations give the same actions) and unnormalises it with the saved postprocessor. The
autoregressive heads (pi0-FAST, OpenVLA-style) decode greedily and ignore the noise; their
queries whose tokens did not decode are counted per episode in ``PolicyRunner.episode_counters``.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import PreTrainedConfig

from robustvla.policies.openvla import RobustOpenVLAConfig, RobustOpenVLAPolicy
from robustvla.policies.pi0 import RobustPI0Config, RobustPI0Policy, load_pre_post_processors
from robustvla.policies.pi0_fast import RobustPI0FastConfig, RobustPI0FastPolicy

# env observation key -> dataset feature (robustvla.data.features, lerobot's LIBERO names)
CAMERA_TO_FEATURE = {"image": "observation.images.image", "image2": "observation.images.image2"}


class PolicyRunner:
    """Wraps a policy and its processors as a chunk policy (``reset`` / ``select_chunk``)."""

    def __init__(self, policy, preprocessor, postprocessor, seed: int = 0, n_action_steps: int | None = None, num_inference_steps: int | None = None):
        self.policy = policy.eval()
        self.preprocessor, self.postprocessor = preprocessor, postprocessor
        self.seed = seed
        self.n_action_steps = n_action_steps or policy.config.n_action_steps
        self.chunk_size = policy.config.chunk_size
        self.num_inference_steps = num_inference_steps
        self.image_features = list(policy.config.image_features)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self.generator = torch.Generator().manual_seed(self.seed)
        # this episode's counts of the policy's per-query outcomes (token heads: "decode_failed",
        # "decode_relaxed"; see robustvla.policies.autoregressive); empty for pi0
        self.episode_counters: dict[str, int] = {}

    def observation_to_batch(self, obs: dict) -> dict:
        if "pixels" not in obs:
            raise ValueError("the observation has no images: build the env with render_every equal to the executed steps per query (n_action_steps)")
        batch = {}
        for cam, img in obs["pixels"].items():
            key = CAMERA_TO_FEATURE.get(cam, f"observation.images.{cam}")
            if key in self.image_features:
                batch[key] = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).to(torch.float32).div_(255.0)
        missing = [k for k in self.image_features if k not in batch]
        if missing:
            raise ValueError(f"the observation lacks cameras {missing} that the policy was trained on (it has {sorted(obs['pixels'])})")
        batch["observation.state"] = torch.as_tensor(np.asarray(obs["agent_pos"], dtype=np.float32))
        batch["task"] = obs.get("task", "")
        return batch

    @torch.inference_mode()  # bit-identical to no_grad, with less per-op bookkeeping (benchmarks/query_grad_mode.py)
    def select_chunk(self, obs: dict) -> np.ndarray:
        batch = self.preprocessor(self.observation_to_batch(obs))
        cfg = self.policy.config
        noise = torch.randn((1, cfg.chunk_size, cfg.max_action_dim), generator=self.generator).to(next(self.policy.parameters()).device)
        kwargs = {"num_steps": self.num_inference_steps} if self.num_inference_steps else {}
        actions = self.policy.predict_action_chunk(batch, noise=noise, **kwargs)
        for name, flags in getattr(self.policy, "last_query_counters", {}).items():
            self.episode_counters[name] = self.episode_counters.get(name, 0) + int(flags.sum())
        return self.postprocessor(actions)[0].cpu().numpy().astype(np.float32)


def resolve_checkpoint(source: str | Path) -> Path:
    """The local ``pretrained_model`` folder for a checkpoint folder or an MLflow run id
    (bare or as ``mlflow:<run id>``; a run imported from a bundle answers to the id it was
    trained under too), or a registered model version ``models:/<name>/<version>``."""
    if isinstance(source, str) and source.startswith("models:/"):
        from robustvla.track.registry import resolve_model_uri  # heavy: mlflow

        return resolve_model_uri(source)
    source = strip_mlflow_scheme(source)
    path = Path(source)
    if path.exists():
        for cand in (path, path / "pretrained_model", path / "last" / "pretrained_model", path / "checkpoints" / "last" / "pretrained_model"):
            if (cand / "config.json").exists() and (cand / "model.safetensors").exists():
                return cand
        raise FileNotFoundError(f"{path} holds no checkpoint (config.json + model.safetensors, or a pretrained_model/ folder)")
    if not re.fullmatch(r"[0-9a-f]{32}", str(source)):
        raise FileNotFoundError(f"{source!r} is neither a checkpoint folder nor an MLflow run id")
    import mlflow  # heavy: mlflow, only for a run id

    from robustvla.track.mlflow_runs import get_local_run  # heavy: mlflow

    try:
        run_id = get_local_run(str(source)).info.run_id  # a bundle's origin id names its imported run
    except Exception as err:  # noqa: BLE001  mlflow raises store-specific errors
        raise FileNotFoundError(f"{source!r} is neither a checkpoint folder nor an MLflow run id ({err})") from err
    try:
        return Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path="checkpoints/last/pretrained_model"))
    except Exception as err:  # noqa: BLE001
        raise FileNotFoundError(f"MLflow run {source} has no checkpoints/last/pretrained_model artifact") from err


def actions_per_query(source: str | Path) -> int:
    """The actions a checkpoint's policy returns per query, its config's ``chunk_size`` (10 for
    pi0 and pi0-FAST at the cpu profile; 1 for the OpenVLA-style head, which predicts one action
    per query), read from ``config.json`` without loading the weights."""
    return int(json.loads((resolve_checkpoint(source) / "config.json").read_text())["chunk_size"])


def decodes_tokens(source: str | Path) -> bool:
    """Whether a checkpoint's policy is an autoregressive head (pi0-FAST, OpenVLA-style: greedy
    decoding of action tokens, no sampling noise), read from its config without the weights;
    False for pi0 and for ``lerobot:`` policies (the policy class's ``action_head``, which
    :func:`robustvla.policies.autoregressive.is_token_policy` reads on a loaded policy)."""
    if isinstance(source, str) and source.startswith("lerobot:"):
        return False
    cls = _policy_classes().get(type(PreTrainedConfig.from_pretrained(resolve_checkpoint(source))))
    return getattr(cls, "action_head", "flow") == "tokens"


class CheckpointError(ValueError):
    """A checkpoint folder that is not a robustvla policy checkpoint, or whose files are damaged."""


def _policy_classes() -> dict:
    """config class -> policy class of every policy ``robustvla train`` writes."""
    return {RobustPI0Config: RobustPI0Policy, RobustPI0FastConfig: RobustPI0FastPolicy, RobustOpenVLAConfig: RobustOpenVLAPolicy}


def load_policy(source: str | Path, seed: int = 0, device: str | None = None, n_action_steps: int | None = None) -> PolicyRunner:
    """A trained policy from a checkpoint folder or an MLflow run id, ready for ``rollout``.

    Raises :class:`CheckpointError` naming the folder for another policy type (e.g. a lerobot
    ACT checkpoint) or damaged files (truncated weights, unreadable processor files).
    ``lerobot:<folder or hub id>``: any lerobot policy (:mod:`robustvla.policies.lerobot_policy`)."""
    if isinstance(source, str) and source.startswith("lerobot:"):
        from robustvla.policies.lerobot_policy import load_lerobot_policy  # lerobot's factory: a heavy import

        return load_lerobot_policy(source, seed=seed, device=device, n_action_steps=n_action_steps)

    classes = _policy_classes()

    path = resolve_checkpoint(source)
    try:
        cfg = PreTrainedConfig.from_pretrained(path)
    except Exception as err:  # noqa: BLE001  draccus/json raise many types for a foreign or damaged config
        raise CheckpointError(f"{path / 'config.json'} is not a readable policy config ({type(err).__name__}: {err})") from err
    if type(cfg) not in classes:
        valid = ", ".join(k.get_choice_name(k) for k in classes)
        raise CheckpointError(f"{path} holds a {getattr(cfg, 'type', type(cfg).__name__)!r} policy; valid: {valid} checkpoints (robustvla train)")
    cfg.device = torch.device(device).type if device is not None else "cpu"
    try:
        policy = classes[type(cfg)].from_pretrained(path, config=cfg)
        pre, post = load_pre_post_processors(path, device=str(device or "cpu"))
    except Exception as err:  # noqa: BLE001  safetensors/torch/json errors of damaged files
        raise CheckpointError(f"checkpoint {path} is damaged or incomplete ({type(err).__name__}: {err})") from err
    if device is not None:
        policy.to(device)
    return PolicyRunner(policy, pre, post, seed=seed, n_action_steps=n_action_steps)


def strip_mlflow_scheme(source: str | Path) -> str | Path:
    """``mlflow:<run id>`` -> ``<run id>``; anything else unchanged."""
    return source[len("mlflow:") :] if isinstance(source, str) and source.startswith("mlflow:") else source


def policy_version(source: str | Path) -> str:
    """Content hash of a checkpoint's weights and config (16 hex digits): evaluation results are
    keyed by it, so results of different weights are never mixed."""
    if isinstance(source, str) and source.startswith("lerobot:"):
        from robustvla.policies.lerobot_policy import lerobot_policy_version  # cycle: lerobot_policy imports this module

        return lerobot_policy_version(source)
    path = resolve_checkpoint(source)
    h = hashlib.sha256()
    for name in ("config.json", "model.safetensors"):
        h.update((path / name).read_bytes())
    fast = path / "fast_tokenizer" / "tokenizer.json"  # pi0-FAST: the fitted tokenizer decodes its actions
    if fast.exists():
        h.update(fast.read_bytes())
    return h.hexdigest()[:16]
