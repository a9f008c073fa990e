"""pi0's flow-matching loss, per sample, in lerobot/openpi's convention (the policy's training loss).

``x_t = t * noise + (1 - t) * A``, target velocity ``u_t = noise - A``, ``t ~ Beta(1.5, 1) *
0.999 + 0.001`` (t = 1 is pure noise; lerobot's own sampler). ``A`` is the normalised action
chunk padded to ``max_action_dim``; the squared error is averaged over the real action dims and
over the chunk steps that are not padding (``action_is_pad``, True past an episode's end).

The prefix (images + instruction through the VLM) can be computed once and passed in, so that
several suffix passes (e.g. PGD steps on the action noise) share it.

Example:
    >>> import torch
    >>> from robustvla.policies.pi0 import RobustPI0Policy, make_pi0_config
    >>> policy = RobustPI0Policy(make_pi0_config("tiny", chunk_size=4, n_action_steps=2))
    >>> batch = {"observation.images.image": torch.rand(2, 3, 32, 32), "observation.images.image2": torch.rand(2, 3, 32, 32),
    ...          "observation.state": torch.zeros(2, 8), "observation.language.embedding": torch.zeros(2, 384),
    ...          "action": torch.zeros(2, 4, 7), "action_is_pad": torch.tensor([[False] * 4, [False, False, True, True]])}
    >>> g = torch.Generator().manual_seed(0)
    >>> noise, time = sample_flow_noise_time(policy, 2, generator=g)
    >>> per_sample_flow_matching_loss(policy, batch, noise, time).shape
    torch.Size([2])
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot.policies.common.flow_matching import sample_time_beta
from lerobot.utils.constants import ACTION


def sample_time(config, bsize: int, generator: torch.Generator | None = None, device="cpu") -> Tensor:
    """(B,) flow times from lerobot's ``sample_time_beta`` with ``config``'s Beta parameters; with a
    ``generator`` the draw depends on it alone (the global RNG is left untouched)."""
    kw = dict(alpha=config.time_sampling_beta_alpha, beta=config.time_sampling_beta_beta, scale=config.time_sampling_scale, offset=config.time_sampling_offset)
    if generator is None:
        return sample_time_beta(bsize, device, **kw)
    seed = int(torch.randint(0, 2**62, (1,), generator=generator))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return sample_time_beta(bsize, "cpu", **kw).to(device)


def sample_flow_noise_time(policy, bsize: int, generator: torch.Generator | None = None, device="cpu") -> tuple[Tensor, Tensor]:
    """Noise (B, chunk_size, max_action_dim) ~ N(0, 1) and times (B,) for one training batch."""
    cfg = policy.config
    noise = torch.randn((bsize, cfg.chunk_size, cfg.max_action_dim), generator=generator, dtype=torch.float32).to(device)
    return noise, sample_time(cfg, bsize, generator, device)


def interpolate(actions: Tensor, noise: Tensor, time: Tensor) -> tuple[Tensor, Tensor]:
    """(x_t, u_t) for actions and noise (B, H, D) at times (B,)."""
    t = time[:, None, None]
    return t * noise + (1 - t) * actions, noise - actions


def masked_flow_error(v_t: Tensor, u_t: Tensor, action_dim: int, action_is_pad: Tensor | None) -> Tensor:
    """(B,) mean of (v_t - u_t)^2 over the first ``action_dim`` dims and the non-padded steps."""
    err = (v_t[..., :action_dim] - u_t[..., :action_dim]).pow(2).mean(-1)  # (B, H)
    if action_is_pad is None:
        return err.mean(-1)
    valid = (~action_is_pad.bool()).to(err.dtype)
    return (err * valid).sum(-1) / valid.sum(-1).clamp(min=1.0)


def per_sample_flow_matching_loss(policy, batch: dict[str, Tensor], noise: Tensor, time: Tensor, prefix=None) -> Tensor:
    """(B,) flow-matching loss of ``policy`` on a preprocessed (normalised) ``batch``.

    ``noise``: (B, chunk_size, max_action_dim); ``time``: (B,); ``prefix``: a
    ``PrefixCache`` of this batch (``policy.encode_prefix(batch)``), computed if None."""
    actions = policy.prepare_action(batch)  # padded to max_action_dim
    state = policy.prepare_state(batch)
    if prefix is None:
        prefix = policy.encode_prefix(batch)
    x_t, u_t = interpolate(actions, noise, time)
    v_t = policy.model.velocity(prefix, state, x_t, time)
    return masked_flow_error(v_t, u_t, batch[ACTION].shape[-1], batch.get("action_is_pad"))
