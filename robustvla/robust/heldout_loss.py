"""The adversarial flow-matching loss of a trained pi0 on held-out demonstration frames (eq. 4).

The paper's ``fig:loss_success`` relates each model's adversarial loss to its success under action
perturbations. Here the loss is measured the same way for every model, so that the numbers compare:

- on frames of demonstrations that no model trained on (:func:`robustvla.pipeline.heldout_demos`);
- with the ball fixed for all models (``eps`` in one ``space``, ``steps`` PGD steps of
  :func:`robustvla.robust.robust_methods.action_pgd`), whatever eps a model was trained with;
- with the same frames, flow noise, flow times and PGD starts for every model: batch ``i`` draws
  them from a generator seeded by ``(seed, i)``.

Each model reads the frames through its own preprocessor (its training data's normalisation). The
result is the mean over frames of the per-frame loss ``||v(o, A^adv) - u^adv||^2`` with its
standard error, and the clean loss on the same draws beside it.
"""

from __future__ import annotations

import numpy as np
import torch

from robustvla.policies.pi0.flow_matching import sample_flow_noise_time
from robustvla.robust.robust_methods import action_fm_loss, action_pgd


def heldout_frames(num_frames: int, available: int) -> np.ndarray:
    """``num_frames`` frame indices spread evenly over ``available`` frames (all when fewer).

    >>> heldout_frames(4, 10).tolist(), heldout_frames(20, 3).tolist()
    ([0, 3, 6, 9], [0, 1, 2])
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    return np.unique(np.linspace(0, available - 1, min(num_frames, available)).round().astype(int))


def action_ball(eps: float, space: str, action_units, max_action_dim: int, alpha: float):
    """(eps, alpha) for :func:`action_pgd`, as RobustVLA's own output term sets them
    (:meth:`RobustObjective.action_ball`): floats in the normalised space, or per-dim tensors in
    the env's raw units (``action_units``: normalised units per raw unit of the training data)."""
    from robustvla.robust.methods import get_method

    method = get_method("robustvla", eps_out=eps, alpha_out=alpha, action_eps_space=space)
    if action_units is not None:
        method.set_action_units(action_units)
    return method.action_ball(max_action_dim)


@torch.no_grad()  # the PGD alone takes gradients (of the loss in delta), inside
def heldout_adversarial_loss(runner, demos, frames, eps: float = 0.03, space: str = "normalized", steps: int = 3, alpha: float | None = None,
                             action_units: torch.Tensor | None = None, batch_size: int = 32, seed: int = 0) -> dict:
    """Eq. 4's loss of ``runner`` (a :class:`robustvla.policies.loading.PolicyRunner` of a pi0)
    on ``frames`` of ``demos`` (:class:`robustvla.robust.data.InMemoryDemos` of held-out data):
    ``{"loss", "loss_se", "clean", "clean_se", "frames"}``. ``alpha`` defaults to ``eps / 3``."""
    policy, pre = runner.policy, runner.preprocessor
    if not hasattr(policy, "model") or not hasattr(policy.model, "velocity"):
        raise ValueError(f"the adversarial flow-matching loss needs a flow-matching policy (pi0); got {type(policy).__name__}")
    alpha = eps / 3 if alpha is None else alpha
    ball = action_ball(eps, space, action_units, policy.config.max_action_dim, alpha)
    frames = np.asarray(frames)
    adv, clean = [], []
    for i, start in enumerate(range(0, len(frames), batch_size)):
        idx = torch.as_tensor(frames[start : start + batch_size])
        batch = pre(demos.batch(idx))
        gen = torch.Generator().manual_seed(seed * 1_000_003 + i)
        noise, time = sample_flow_noise_time(policy, len(idx), generator=gen)
        prefix = policy.encode_prefix(batch)
        actions, state = policy.prepare_action(batch), policy.prepare_state(batch)
        with torch.enable_grad():
            delta, _ = action_pgd(policy, batch, prefix, noise, time, ball[0], ball[1], steps, gen)
        adv.append(action_fm_loss(policy, batch, prefix, state, actions, delta, noise, time))
        clean.append(action_fm_loss(policy, batch, prefix, state, actions, torch.zeros_like(actions), noise, time))
    adv, clean = torch.cat(adv).double().numpy(), torch.cat(clean).double().numpy()
    n = len(adv)
    se = (lambda x: float(x.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan"))
    return {"loss": float(adv.mean()), "loss_se": se(adv), "clean": float(clean.mean()), "clean_se": se(clean), "frames": n}


__all__ = ["action_ball", "heldout_adversarial_loss", "heldout_frames"]
