"""The OpenVLA-style policy's processors: the action bins and the pre/post-processing pipelines.

Bins (OpenVLA, Kim et al. 2024, sec. 3.2): after normalisation (1st-99th percentile -> [-1, 1]),
each action dim is cut into ``n_bins`` equal bins over [-1, 1] (values outside are clipped to
the end bins) and decoded to the bin's centre, so a value in [-1, 1] comes back within half a
bin, ``1 / n_bins``. (The public OpenVLA code uses 256 edges, i.e. 255 centres; this is the
paper's 256 bins.)

Pipelines: our small pi0's (rename, batch, MiniLM instruction embedding, device, normalisation),
the instruction embedded inside the OpenVLA prompt (:class:`MiniLMPromptEmbeddingStep`; the
``task`` string itself is left as it is, so instruction perturbations act on the instruction).
The gripper dim is left unnormalised: its q01/q99 are set to -1/1, where the quantile map is the
identity.

Example:
    >>> import torch
    >>> bins = ActionBins(256)
    >>> x = torch.tensor([-1.0, -0.3, 0.0, 0.999, 1.5])
    >>> bins.encode(x).tolist(), bool((bins.decode(bins.encode(x[:4])) - x[:4]).abs().max() <= bins.half_width)
    ([0, 89, 128, 255, 255], True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ProcessorStepRegistry, make_default_policy_processor_steps, make_policy_processor_pipelines

from robustvla.policies.pi0.configuration import OBS_LANGUAGE_EMBEDDING
from robustvla.policies.pi0.processor import MiniLMTaskEmbeddingStep, load_pre_post_processors
from robustvla.policies.text_encoder import get_text_encoder


class ActionBins:
    """``n_bins`` uniform bins over [-1, 1]: ``encode`` -> bin ids, ``decode`` -> bin centres."""

    def __init__(self, n_bins: int = 256):
        self.n_bins = int(n_bins)
        self.half_width = 1.0 / self.n_bins

    def encode(self, x: Tensor) -> Tensor:
        """Normalised values -> bin ids (long, same shape), clipped to [0, n_bins - 1]."""
        return torch.floor((x.clamp(-1.0, 1.0) + 1.0) * (self.n_bins / 2.0)).long().clamp(0, self.n_bins - 1)

    def decode(self, ids: Tensor) -> Tensor:
        """Bin ids -> their centres (float)."""
        return -1.0 + (ids.to(torch.float32) + 0.5) * (2.0 / self.n_bins)


@ProcessorStepRegistry.register(name="robustvla_minilm_prompt_embedding")
@dataclass
class MiniLMPromptEmbeddingStep(MiniLMTaskEmbeddingStep):
    """``template.format(instruction=task)`` -> its frozen MiniLM embedding (the task is kept)."""

    template: str = "{instruction}"

    def observation(self, observation):
        comp = self.transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        task = comp.get(self.task_key)
        if task is None:
            raise ValueError(f"no {self.task_key!r} (the instruction) in the batch: the MiniLM language path needs it")
        tasks = [task] if isinstance(task, str) else list(task)
        emb = get_text_encoder().encode([self.template.format(instruction=t) for t in tasks])
        device = next((v.device for v in observation.values() if isinstance(v, torch.Tensor)), None)
        return {**observation, OBS_LANGUAGE_EMBEDDING: emb.to(device) if device is not None else emb}

    def get_config(self) -> dict[str, Any]:
        return {"task_key": self.task_key, "template": self.template}


def gripper_unnormalised_stats(stats: dict, gripper_index: int | None) -> dict:
    """A copy of ``stats`` whose action q01/q99 at ``gripper_index`` are -1/1 (identity there)."""
    out = {k: dict(v) for k, v in stats.items()}
    if gripper_index is not None and "action" in out:
        for key, value in (("q01", -1.0), ("q99", 1.0)):
            q = torch.as_tensor(out["action"][key], dtype=torch.float32).clone()
            q[gripper_index] = value
            out["action"][key] = q
    return out


def make_openvla_pre_post_processors(config, dataset_stats: dict | None = None):
    """(preprocessor, postprocessor) for ``config``: see the module docstring."""
    if dataset_stats is not None:
        dataset_stats = gripper_unnormalised_stats(dataset_stats, config.gripper_index)
    steps = make_default_policy_processor_steps(config, dataset_stats)
    embed = MiniLMPromptEmbeddingStep(template=config.prompt_template)
    input_steps = [steps.rename_observations, steps.add_batch_dim, embed, steps.to_device, steps.normalize]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=[steps.unnormalize, steps.to_cpu])


__all__ = ["ActionBins", "MiniLMPromptEmbeddingStep", "gripper_unnormalised_stats", "load_pre_post_processors", "make_openvla_pre_post_processors"]
