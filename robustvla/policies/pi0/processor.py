"""Pre/post-processing of the sized pi0: lerobot's pi0 pipeline, MiniLM in place of the tokenizer.

Pre: rename -> add batch dim -> instruction (``task``) to a frozen MiniLM sentence embedding
(``observation.language.embedding``; the PaliGemma path keeps lerobot's newline + tokenizer
steps) -> device -> relative actions (off unless configured) -> normalise (lerobot's
``NormalizerProcessorStep``, stats from the dataset, ``config.normalization_mapping``:
MEAN_STD as lerobot's pi0, or QUANTILES). Post: unnormalise -> absolute actions -> cpu.
``save_pretrained``/``from_pretrained`` of the pipelines carry the stats.

Example:
    >>> import torch
    >>> from robustvla.policies.pi0.configuration import make_pi0_config
    >>> cfg = make_pi0_config("tiny")
    >>> stats = {"observation.state": {"mean": torch.zeros(8), "std": torch.ones(8) * 2},
    ...          "action": {"mean": torch.ones(7), "std": torch.ones(7)}}
    >>> pre, post = make_pi0_pre_post_processors(cfg, stats)
    >>> out = pre({"observation.state": torch.ones(8), "task": "open the drawer"})
    >>> out["observation.state"][0, :2].tolist(), out["observation.language.embedding"].shape
    ([0.5, 0.5], torch.Size([1, 384]))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.policies.pi0.processor_pi0 import make_pi0_pre_post_processors as lerobot_make_pi0_pre_post_processors
from lerobot.processor import (
    AbsoluteActionsProcessorStep,
    ObservationProcessorStep,
    ProcessorStepRegistry,
    RelativeActionsProcessorStep,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.lerobot_types import TransitionKey

from robustvla.policies.pi0.configuration import OBS_LANGUAGE_EMBEDDING, RobustPI0Config


@ProcessorStepRegistry.register(name="robustvla_minilm_task_embedding")
@dataclass
class MiniLMTaskEmbeddingStep(ObservationProcessorStep):
    """The transition's ``task`` (a string or a list of strings) -> its frozen MiniLM sentence
    embedding in ``observation.language.embedding`` (B, 384), cached per distinct string."""

    task_key: str = "task"

    def observation(self, observation):
        comp = self.transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        task = comp.get(self.task_key)
        if task is None:
            raise ValueError(f"no {self.task_key!r} (the instruction) in the batch: the MiniLM language path needs it")
        from robustvla.policies.text_encoder import get_text_encoder

        emb = get_text_encoder().encode([task] if isinstance(task, str) else list(task))
        device = next((v.device for v in observation.values() if isinstance(v, torch.Tensor)), None)
        new = dict(observation)
        new[OBS_LANGUAGE_EMBEDDING] = emb.to(device) if device is not None else emb
        return new

    def get_config(self) -> dict[str, Any]:
        return {"task_key": self.task_key}

    def transform_features(self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]):
        from lerobot.configs import FeatureType

        features[PipelineFeatureType.OBSERVATION][OBS_LANGUAGE_EMBEDDING] = PolicyFeature(type=FeatureType.LANGUAGE, shape=(384,))
        return features


def make_pi0_pre_post_processors(config: RobustPI0Config, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None):
    """(preprocessor, postprocessor) for ``config``: lerobot's own pi0 pipelines on the PaliGemma
    language path (its tokenizer is hub-only), else the same steps with the MiniLM step."""
    if config.size_spec.language == "paligemma":
        return lerobot_make_pi0_pre_post_processors(config, dataset_stats)
    relative_step = RelativeActionsProcessorStep(
        enabled=config.use_relative_actions,
        exclude_joints=getattr(config, "relative_exclude_joints", []),
        action_names=getattr(config, "action_feature_names", None),
    )
    steps = make_default_policy_processor_steps(config, dataset_stats)
    input_steps = [steps.rename_observations, steps.add_batch_dim, MiniLMTaskEmbeddingStep(), steps.to_device, relative_step, steps.normalize]
    output_steps = [steps.unnormalize, AbsoluteActionsProcessorStep(enabled=config.use_relative_actions, relative_step=relative_step), steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)


def load_pre_post_processors(path, device: str = "cpu"):
    """The pipelines saved beside a checkpoint (``policy_preprocessor.json`` / ``policy_postprocessor.json``),
    the preprocessor moving inputs to ``device``."""
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

    pre = PolicyProcessorPipeline.from_pretrained(path, config_filename="policy_preprocessor.json", overrides={"device_processor": {"device": device}})
    post = PolicyProcessorPipeline.from_pretrained(
        path, config_filename="policy_postprocessor.json", to_transition=policy_action_to_transition, to_output=transition_to_policy_action
    )
    return pre, post
