"""Any lerobot policy as a chunk policy for :func:`robustvla.eval.rollout` (``lerobot:<folder or hub id>``).

The checkpoint is built by lerobot's own factory: ``PreTrainedConfig.from_pretrained``, the policy
class registered for ``config.type`` (``get_policy_class``), and its saved processors
(``make_pre_post_processors(config, pretrained_path=...)``). Its features must be those of
lerobot's LIBERO datasets, which are the env's (:mod:`robustvla.data.features`):

- images ``observation.images.image`` (agent view) and/or ``observation.images.image2`` (wrist),
  ``(3, R, R)``, both at the same ``R``;
- ``observation.state`` ``(8,)``: eef position, eef axis-angle, gripper finger positions (optional);
- ``action`` ``(7,)``: delta eef position, delta rotation, gripper.

A policy that predicts chunks (no observation history, no temporal ensembling) is queried with
``predict_action_chunk`` and executes its config's ``n_action_steps``; any other one (Diffusion's
``n_obs_steps`` history, ACT's temporal ensembling, ...) is queried every step with
``select_action``, which keeps its own queues. Noise is seeded per query from the runner's seed.

The env it is evaluated in is the one its dataset was recorded in (:func:`lerobot_env_settings`):
full visuals, full rendering, the image resolution its config expects. Overriding that (the
sweep's settings) warns, and images are resized to the config's resolution.
"""

from __future__ import annotations

import dataclasses
import hashlib
import warnings
from pathlib import Path

import numpy as np
import torch

from robustvla.data.features import ACTION_KEY, IMAGE_KEYS, STATE_KEY
from robustvla.policies.loading import CAMERA_TO_FEATURE, CheckpointError

PREFIX = "lerobot:"
ENV_MODES = ("dataset", "sweep")  # lerobot: policies get their dataset's env settings, or the sweep's (warned)
STATE_DIM, ACTION_DIM = 8, 7
_HASHED = ("config.json", "model.safetensors")  # plus every saved processor file (policy_*processor*)


def is_lerobot_spec(spec) -> bool:
    return isinstance(spec, str) and spec.startswith(PREFIX)


def resolve_lerobot_checkpoint(spec: str | Path) -> Path:
    """The local folder of ``lerobot:<folder or hub id>`` (a folder holding ``config.json``,
    or its ``pretrained_model/``; a hub id is fetched with ``huggingface_hub.snapshot_download``)."""
    source = str(spec)[len(PREFIX):] if is_lerobot_spec(spec) else str(spec)
    path = Path(source).expanduser()
    if path.exists():
        for cand in (path, path / "pretrained_model"):
            if (cand / "config.json").exists():
                return cand
        raise CheckpointError(f"{path} is not a lerobot checkpoint: it holds no config.json (nor pretrained_model/config.json)")
    if source.count("/") != 1:
        raise CheckpointError(f"lerobot policy {source!r} is neither a folder nor a hub id (<owner>/<name>)")
    from huggingface_hub import snapshot_download

    try:
        return Path(snapshot_download(repo_id=source, allow_patterns=["*.json", "*.safetensors"]))
    except Exception as err:  # noqa: BLE001  hub errors (offline, unknown repo, gated) vary
        raise CheckpointError(f"lerobot policy {source!r} is not a folder and cannot be fetched from the hub ({type(err).__name__}: {err})") from err


def read_lerobot_config(path: Path):
    """The checkpoint's ``PreTrainedConfig``; :class:`CheckpointError` if it is not a lerobot one."""
    from lerobot.configs import PreTrainedConfig

    try:
        return PreTrainedConfig.from_pretrained(path)
    except Exception as err:  # noqa: BLE001  draccus/json raise many types for a foreign config
        raise CheckpointError(f"{path} is not a lerobot checkpoint: {path / 'config.json'} is not a lerobot policy config ({type(err).__name__}: {err})") from err


def check_features(cfg, resolution: int | None = None) -> int:
    """Check a policy config's features against the env's (the module docstring lists them);
    returns the image resolution the policy expects. ``ValueError`` names every mismatch."""
    from lerobot.configs.types import FeatureType

    problems, sizes = [], set()
    inputs, outputs = dict(cfg.input_features or {}), dict(cfg.output_features or {})
    for key, feat in inputs.items():
        shape = tuple(feat.shape)
        if feat.type is FeatureType.VISUAL:
            if key not in IMAGE_KEYS:
                problems.append(f"image {key!r} is not an env camera (valid: {', '.join(IMAGE_KEYS)})")
            elif len(shape) != 3 or shape[0] != 3 or shape[1] != shape[2]:
                problems.append(f"image {key!r} has shape {shape}; the env's cameras are square RGB (3, R, R)")
            else:
                sizes.add(shape[1])
        elif key == STATE_KEY:
            if shape != (STATE_DIM,):
                problems.append(f"{STATE_KEY} has shape {shape}; the env's state is ({STATE_DIM},) (eef pos, eef axis-angle, gripper qpos)")
        else:
            problems.append(f"input {key!r} ({feat.type.name}) is not an env feature (valid: {', '.join((*IMAGE_KEYS, STATE_KEY))})")
    if not any(f.type is FeatureType.VISUAL for f in inputs.values()):
        problems.append(f"the policy reads no image (it needs one of {', '.join(IMAGE_KEYS)})")
    if len(sizes) > 1:
        problems.append(f"the policy's cameras have different resolutions {sorted(sizes)}; the env renders both at one")
    action = outputs.get(ACTION_KEY)
    if action is None:
        problems.append(f"the policy outputs no {ACTION_KEY!r} (it outputs {sorted(outputs)})")
    elif tuple(action.shape) != (ACTION_DIM,):
        problems.append(f"{ACTION_KEY} has shape {tuple(action.shape)}; the env's action is ({ACTION_DIM},) (delta eef pos, delta rotation, gripper)")
    if problems:
        raise ValueError(f"the {cfg.type!r} policy's features do not match the LIBERO env: " + "; ".join(problems))
    return sizes.pop()


def predicts_chunks(cfg) -> bool:
    """Whether the policy is queried for chunks (``predict_action_chunk``) rather than every step."""
    return getattr(cfg, "n_obs_steps", 1) == 1 and getattr(cfg, "temporal_ensemble_coeff", None) is None


def lerobot_env_settings(spec: str, env, mode: str = "dataset"):
    """The :class:`~robustvla.eval.specs.EnvSettings` a ``lerobot:`` policy is evaluated with:
    ``env`` with full visuals, full rendering and the policy's image resolution (``mode="dataset"``),
    or ``env`` as given (``mode="sweep"``, warned when it differs: out of distribution), and the
    policy's own execution steps (its ``n_action_steps``, or 1 for a per-step policy), one env per
    worker (a lerobot policy keeps its own action queues: it is never stepped in lockstep)."""
    if mode not in ENV_MODES:
        raise ValueError(f"unknown lerobot env mode {mode!r}; valid: {', '.join(ENV_MODES)}")
    cfg = read_lerobot_config(resolve_lerobot_checkpoint(spec))
    resolution = check_features(cfg)
    steps = int(cfg.n_action_steps) if predicts_chunks(cfg) else 1
    dataset = {"resolution": resolution, "lite": False, "fast_visuals": False}
    if mode == "dataset":
        return dataclasses.replace(env, n_action_steps=steps, envs_per_worker=1, **dataset)
    differ = {k: getattr(env, k) for k, v in dataset.items() if getattr(env, k) != v}
    if differ:
        warnings.warn(f"{spec}: evaluating with {differ} instead of its dataset's {dataset}: out of distribution for this policy"
                      + (f" (images resized to {resolution} px)" if "resolution" in differ else ""), stacklevel=2)
    return dataclasses.replace(env, n_action_steps=steps, envs_per_worker=1)


class LerobotPolicyRunner:
    """A lerobot policy and its processors as a chunk policy (``reset`` / ``select_chunk``)."""

    needs_images = True

    def __init__(self, policy, preprocessor, postprocessor, seed: int = 0, n_action_steps: int | None = None):
        self.policy = policy.eval()
        self.preprocessor, self.postprocessor = preprocessor, postprocessor
        cfg = policy.config
        self.resolution = check_features(cfg)
        self.chunked = predicts_chunks(cfg)
        self.n_action_steps = (n_action_steps or int(cfg.n_action_steps)) if self.chunked else 1
        self.image_features = [k for k in cfg.input_features if k in IMAGE_KEYS]
        self.reads_state = STATE_KEY in cfg.input_features
        self.seed = seed
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self.n_queries = 0
        self.episode_counters: dict[str, int] = {}
        self.policy.reset()  # the policy's own action / observation queues

    def observation_to_batch(self, obs: dict) -> dict:
        if "pixels" not in obs:
            raise ValueError("the observation has no images: build the env with render_every equal to the executed steps per query")
        batch = {}
        for cam, img in obs["pixels"].items():
            key = CAMERA_TO_FEATURE.get(cam, f"observation.images.{cam}")
            if key in self.image_features:
                x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).to(torch.float32).div_(255.0)
                if x.shape[-1] != self.resolution or x.shape[-2] != self.resolution:
                    x = torch.nn.functional.interpolate(x[None], size=(self.resolution, self.resolution), mode="bilinear", antialias=True, align_corners=False)[0]
                batch[key] = x
        missing = [k for k in self.image_features if k not in batch]
        if missing:
            raise ValueError(f"the observation lacks cameras {missing} that the policy reads (it has {sorted(obs['pixels'])})")
        if self.reads_state:
            batch[STATE_KEY] = torch.as_tensor(np.asarray(obs["agent_pos"], dtype=np.float32))
        batch["task"] = obs.get("task", "")
        return batch

    @torch.no_grad()
    def select_chunk(self, obs: dict) -> np.ndarray:
        batch = self.preprocessor(self.observation_to_batch(obs))
        # lerobot policies draw noise from torch's global generator: seed it per query, restored after
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed * 1_000_003 + self.n_queries)
            if self.chunked:
                actions = self.policy.predict_action_chunk(batch)[:, : self.n_action_steps]
            else:
                actions = self.policy.select_action(batch)[:, None]  # (B, 1, A)
        self.n_queries += 1
        return self.postprocessor(actions)[0].cpu().numpy().astype(np.float32).reshape(-1, ACTION_DIM)


def load_lerobot_policy(spec: str | Path, seed: int = 0, device: str | None = None, n_action_steps: int | None = None) -> LerobotPolicyRunner:
    """``lerobot:<folder or hub id>`` built by lerobot's factory and wrapped for ``rollout``.

    :class:`CheckpointError` for a folder that is not a lerobot checkpoint or damaged files,
    ``ValueError`` naming the mismatch for features the env does not have."""
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    path = resolve_lerobot_checkpoint(spec)
    cfg = read_lerobot_config(path)
    check_features(cfg)
    cfg.device = torch.device(device).type if device is not None else "cpu"
    try:
        policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg)
        pre, post = make_pre_post_processors(cfg, pretrained_path=str(path), preprocessor_overrides={"device_processor": {"device": cfg.device}},
                                             postprocessor_overrides={"device_processor": {"device": "cpu"}})
    except Exception as err:  # noqa: BLE001  safetensors/torch/json/import errors of a damaged or partial checkpoint
        raise CheckpointError(f"lerobot checkpoint {path} cannot be loaded ({type(err).__name__}: {err})") from err
    return LerobotPolicyRunner(policy.to(cfg.device), pre, post, seed=seed, n_action_steps=n_action_steps)


def lerobot_policy_version(spec: str | Path) -> str:
    """Content hash (16 hex digits) of the checkpoint's config, weights and saved processors;
    also checks the features, so a mismatched checkpoint is named before any episode."""
    path = resolve_lerobot_checkpoint(spec)
    check_features(read_lerobot_config(path))
    files = [path / n for n in _HASHED if (path / n).exists()] + sorted(path.glob("policy_*processor*"))
    if not (path / "model.safetensors").exists():
        raise CheckpointError(f"lerobot checkpoint {path} has no model.safetensors")
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]
