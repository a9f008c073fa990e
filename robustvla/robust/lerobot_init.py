"""A lerobot ``pi0`` checkpoint as the start of a fine-tune (``train --init-from lerobot:<folder or hub id>``).

The paper fine-tunes RobustVLA from a trained pi0 (section 5.1). A user's pi0 comes from
lerobot: ``config.json`` of type ``pi0``, ``model.safetensors`` and the saved pre/post-processor
pipelines. The fine-tune keeps what the checkpoint learned with:

- **weights**: loaded strictly into :class:`~robustvla.policies.pi0.RobustPI0Policy` at the
  run's ``size`` (``full`` for the released checkpoints) after lerobot's own key fixes;
- **processors**: the checkpoint's pipelines (its tokenizer, image steps, relative actions),
  with the normaliser re-fitted to the demonstrations' statistics, as ``lerobot-train`` does when
  it fine-tunes a pretrained policy on another dataset.
"""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors.torch import load_file

from robustvla.policies.lerobot_policy import is_lerobot_spec, read_lerobot_config, resolve_lerobot_checkpoint
from robustvla.policies.loading import CheckpointError, policy_version

LEROBOT_PI0_TYPES = ("pi0",)  # lerobot policy types RobustPI0Policy loads (same modules, same keys)


def lerobot_pi0_folder(spec: str) -> Path:
    """The local folder of a ``lerobot:`` pi0 checkpoint; a :class:`CheckpointError` naming the
    valid types when the checkpoint is another lerobot policy (ACT, Diffusion, SmolVLA, ...)."""
    folder = resolve_lerobot_checkpoint(spec)
    kind = read_lerobot_config(folder).type
    if kind not in LEROBOT_PI0_TYPES:
        raise CheckpointError(
            f"init_from {spec!r} is a lerobot {kind!r} policy; RobustVLA fine-tuning starts from lerobot "
            f"{' or '.join(LEROBOT_PI0_TYPES)} checkpoints (evaluate other types with --policy {spec})"
        )
    if not (folder / "model.safetensors").exists():
        raise CheckpointError(f"init_from {spec!r}: {folder} holds no model.safetensors")
    return folder


def lerobot_pi0_processors(spec: str, config, stats: dict, device: str):
    """(preprocessor, postprocessor): the checkpoint's saved pipelines, normalising state and
    action with ``stats`` (the demonstrations') under ``config``'s normalisation mapping."""
    from lerobot.policies.factory import make_pre_post_processors  # heavy: every lerobot policy module

    folder = lerobot_pi0_folder(spec)
    if not (folder / "policy_preprocessor.json").exists():
        raise CheckpointError(f"init_from {spec!r}: {folder} holds no policy_preprocessor.json (save the processors with the policy)")
    features = {**config.input_features, **config.output_features}
    return make_pre_post_processors(
        config, pretrained_path=str(folder),
        preprocessor_overrides={"device_processor": {"device": str(device)}, "normalizer_processor": {"stats": stats, "features": features, "norm_map": config.normalization_mapping}},
        postprocessor_overrides={"unnormalizer_processor": {"stats": stats, "features": dict(config.output_features), "norm_map": config.normalization_mapping}},
    )


def load_lerobot_pi0_weights(policy: torch.nn.Module, spec: str) -> dict:
    """Load the checkpoint's weights (lerobot's key fixes, then ``strict``) into ``policy``.
    Returns the source and the folder's content hash for the run's params."""
    folder = lerobot_pi0_folder(spec)
    try:
        raw = load_file(str(folder / "model.safetensors"))
    except Exception as err:  # safetensors' own error names neither the file nor the source
        raise CheckpointError(f"init_from {spec!r}: {folder / 'model.safetensors'} cannot be read ({type(err).__name__}: {err})") from None
    state = policy._fix_pytorch_state_dict_keys(raw, policy.config)
    state = {k if k.startswith("model.") else f"model.{k}": v for k, v in state.items()}
    own = policy.state_dict()
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    shapes = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or shapes:
        raise CheckpointError(
            f"init_from {spec!r} does not fit a pi0 of this --size (released checkpoints: --size full): {len(missing)} missing keys {missing[:3]}, "
            f"{len(unexpected)} unexpected {unexpected[:3]}, {len(shapes)} with other shapes {shapes[:3]}"
        )
    policy.load_state_dict(state, strict=True)
    return {"source": str(spec), "version": policy_version(spec if is_lerobot_spec(spec) else f"lerobot:{spec}")}


__all__ = ["LEROBOT_PI0_TYPES", "is_lerobot_spec", "lerobot_pi0_folder", "lerobot_pi0_processors", "load_lerobot_pi0_weights"]
