"""lerobot's own ``PI0Policy`` built at one of our sizes: the reference the tests compare against.

lerobot sizes pi0 only by variant name (``get_gemma_config``) and hardcodes the vision/vocabulary
numbers in ``PaliGemmaWithExpertModel.__init__``. :func:`build_lerobot_pi0` builds a genuine
``lerobot.policies.pi0.PI0Policy`` (lerobot's ``PI0Policy.__init__``, ``PI0Pytorch.__init__`` and
all of lerobot's forward code) while, for the duration of the construction only, lerobot's
variant lookup answers with the size's widths and its VLM constructor is the sized copy. At
``full`` nothing is substituted. The prefix paths are always lerobot's (SigLIP + PaliGemma token
embeddings), whatever the size's CPU paths are.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from unittest import mock

from lerobot.policies.pi0 import modeling_pi0
from lerobot.policies.pi0.configuration_pi0 import PI0Config

from robustvla.policies.pi0.configuration import RobustPI0Config
from robustvla.policies.pi0.sizes import SiglipSpec

REFERENCE_SIGLIP = SiglipSpec(hidden_size=32, intermediate_size=64, num_layers=2, num_heads=4, patch_size=8)


def lerobot_config(config: RobustPI0Config) -> PI0Config:
    """The same settings as a plain lerobot ``PI0Config`` (every field but ``size``)."""
    fields = {f.name: getattr(config, f.name) for f in dataclasses.fields(PI0Config) if f.init}
    return PI0Config(**fields)


@contextlib.contextmanager
def lerobot_pi0_at_size(config: RobustPI0Config):
    """While active, lerobot's ``PI0Pytorch(config)`` builds at ``config.size``'s widths/depths."""
    size = config.size_spec
    if size.is_lerobot_full:
        yield
        return
    from robustvla.policies.pi0.modeling import SizedPaliGemmaWithExpertModel

    vision = size.vision if isinstance(size.vision, SiglipSpec) else REFERENCE_SIGLIP
    ref_size = dataclasses.replace(size, vision=vision, language="paligemma", vocab_size=size.vocab_size if size.language == "paligemma" else 512)
    variants = {config.paligemma_variant: size.vlm.to_lerobot(), config.action_expert_variant: size.expert.to_lerobot()}
    if config.paligemma_variant == config.action_expert_variant:
        raise ValueError("the reference build tells the VLM from the expert by variant name: keep paligemma_variant != action_expert_variant")
    sized = functools.partial(SizedPaliGemmaWithExpertModel, size=ref_size, num_cameras=max(1, len(config.image_features)))
    with mock.patch.object(modeling_pi0, "get_gemma_config", variants.__getitem__), mock.patch.object(modeling_pi0, "PaliGemmaWithExpertModel", sized):
        yield


def build_lerobot_pi0(config: RobustPI0Config) -> modeling_pi0.PI0Policy:
    """lerobot's ``PI0Policy`` at ``config``'s size (lerobot's vision and language paths)."""
    with lerobot_pi0_at_size(config):
        return modeling_pi0.PI0Policy(lerobot_config(config))
