"""RobustVLA's training objective (paper section 4, Algorithm 1, appendix B) and its ablations.

One step of ``robustvla`` on a normalised batch ``(A, o, l)`` with flow noise and times:

1. **Clean term**: the flow-matching loss ``L_clean`` (lerobot's convention, DESIGN.md section 4:
   ``x_t = t * noise + (1 - t) * A``, ``u_t = noise - A``; Algorithm 1's ``tau ~ Beta(1.5, 1)`` is
   read in this convention, t = 1 being pure noise).
2. **Output term** (paper eq. 4): a worst-case additive action perturbation ``delta`` in the
   l_inf ball ``eps_out`` (0.03, normalised action space), random start uniform in the ball per
   sample, ``steps_out`` (3) sign-gradient ascent steps of ``alpha_out`` (0.01) on the
   flow-matching loss of ``A + delta`` -- delta enters both ``x_t`` and the target ``u_t = noise -
   (A + delta)``. The VLM prefix is encoded ONCE per batch and reused for the clean loss, every PGD
   step and the adversarial loss (only the action expert sees delta). delta lives only on the real
   action dims and the non-padded chunk steps (``action_is_pad``).
3. **Input term**: the flow-matching loss on the batch under the UCB-selected input perturbation
   (an image corruption or an instruction variant, its random parameters drawn per sample) with an
   l_inf pixel perturbation ``eta`` (8/255, 3 sign steps of 2/255, random start per sample, pixels
   clamped to [0, 1]) on top, maximising that loss. Each PGD step is a full pass (prefix + suffix).

``loss = L_clean + lambda_out * L_out + lambda_in * L_in``. PGD steps only move delta / eta: their
gradients come from ``torch.autograd.grad(loss, [delta])`` (never ``.backward``), so the inner steps
leave nothing in the parameters' ``.grad``; the final adversarial losses keep their graph to the
parameters.

**Arms** (:data:`DEFAULT_ARMS`): the image corruptions of the registry that have a batched torch
path and are differentiable/cheap at train time -- ``observation/gaussian``, ``dead_pixel``,
``motion_blur``, ``color_jitter``, ``rotation``, ``shift`` -- and the three instruction variants
``instruction/lexical``, ``syntactic``, ``adversarial`` (texts re-embedded by the frozen, cached
MiniLM encoder, so an instruction arm costs a dictionary lookup after its first use). These are the
observation and instruction perturbations of the paper's benchmark that can be applied to a
recorded batch; the action perturbations are covered by the output term and the environment ones
need a simulator, so neither is an arm. The arms run at the benchmark's default (evaluation) parameters, their
random draws per sample (``motion_blur`` is deterministic by the paper's definition, sigma = 1:
nothing to draw; eta's random start still differs per sample). Instruction arms need the batch's ``task`` strings (kept by
the preprocessor); without them only image arms are used.

**UCB** (:class:`UCBBalancer`, paper eq. 7, appendix B): reward of a pull = the flow-matching loss
under the arm minus ``L_clean`` on the same batch and flow draws -- the arm's loss is the first
pixel-PGD pass (eta at its random start, before any ascent step; no extra pass), as eq. 7 scores the
arm ``omega(o)`` itself rather than the eta-maximised ``L_in``. Eq. 7 rewards the arm that *raises*
the loss most, so the balancer concentrates on the most harmful perturbation; Algorithm 1's "update
UCB statistics with -L_in" would reward the least harmful one: we follow eq. 7. Rewards are z-scored with an EMA mean and spread (decay 0.9); index = mean of the
arm's last 100 z-rewards + ``coef`` (1.0) * sqrt(log n / n_i); every arm is pulled ``min_pulls``
(10) times (least-pulled first) before the index applies.

Methods (``--method``): ``robustvla``, ``no_in`` (clean + out), ``no_out`` (clean + in, UCB),
``no_ucb`` (clean + out + in, uniformly random arms), ``dr`` (the clean loss on a uniformly random
input perturbation each step, no PGD). Randomness (starts, arm parameters, uniform arms) comes from
``self.generator``; the trainer reseeds it each step from its checkpointed noise generator
(``reseed``), and checkpoints the balancer (``state_dict``), so runs are reproducible and resumable.

Example:
    >>> b = UCBBalancer(["a", "b"], min_pulls=1)
    >>> [b.select() for _ in range(1)], b.update(0, 1.0)["reward_z"]
    ([0], 0.0)
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import torch
from torch import Tensor

from lerobot.utils.constants import ACTION

from robustvla.robust.flow_matching import interpolate, masked_flow_error, per_sample_flow_matching_loss

IMAGE_ARMS = ("observation/gaussian", "observation/dead_pixel", "observation/motion_blur", "observation/color_jitter", "observation/rotation", "observation/shift")
INSTRUCTION_ARMS = ("instruction/lexical", "instruction/syntactic", "instruction/adversarial")
DEFAULT_ARMS = IMAGE_ARMS + INSTRUCTION_ARMS
LANG_KEY = "observation.language.embedding"


def arm_short(name: str) -> str:
    return name.split("/")[-1]


# ----------------------------------------------------------------------------- UCB
class UCBBalancer:
    """UCB over input-perturbation arms; rewards z-scored with an EMA (see the module docstring)."""

    def __init__(self, arms, coef: float = 1.0, window: int = 100, min_pulls: int = 10, ema_decay: float = 0.9):
        self.arms, self.coef, self.window, self.min_pulls, self.ema_decay = list(arms), coef, window, min_pulls, ema_decay
        self.counts = [0] * len(self.arms)
        self.rewards = [deque(maxlen=window) for _ in self.arms]
        self.mean, self.var, self.n = None, 0.0, 0

    def index(self) -> list[float]:
        n = max(self.n, 1)
        return [(sum(r) / len(r) if r else 0.0) + self.coef * math.sqrt(math.log(n) / max(c, 1)) for r, c in zip(self.rewards, self.counts)]

    def select(self) -> int:
        least = min(range(len(self.arms)), key=lambda i: self.counts[i])
        if self.counts[least] < self.min_pulls:
            return least
        idx = self.index()
        return max(range(len(self.arms)), key=lambda i: idx[i])

    def update(self, arm: int, reward: float) -> dict[str, float]:
        """Record a raw reward (loss under the arm minus the clean loss); returns what to log."""
        reward = float(reward)
        if self.mean is None:
            self.mean = reward
        else:
            d = reward - self.mean
            self.mean += (1 - self.ema_decay) * d
            self.var = self.ema_decay * (self.var + (1 - self.ema_decay) * d * d)
        z = (reward - self.mean) / math.sqrt(self.var + 1e-8) if self.var > 0 else 0.0
        self.rewards[arm].append(z)
        self.counts[arm] += 1
        self.n += 1
        return {"reward_raw": reward, "reward_z": z}

    def state_dict(self) -> dict:
        return {"counts": list(self.counts), "rewards": [list(r) for r in self.rewards], "mean": self.mean, "var": self.var, "n": self.n}

    def load_state_dict(self, s: dict) -> None:
        self.counts, self.mean, self.var, self.n = list(s["counts"]), s["mean"], s["var"], s["n"]
        self.rewards = [deque(r, maxlen=self.window) for r in s["rewards"]]


# ----------------------------------------------------------------------------- action PGD
def detach_prefix(prefix):
    """The same prefix with its keys/values cut from the graph (for PGD steps: grads go to delta only)."""
    from transformers import DynamicCache

    from robustvla.policies.pi0.modeling import PrefixCache

    pkv = DynamicCache(tuple((k.detach(), v.detach(), *rest) for k, v, *rest in prefix.past_key_values))
    return PrefixCache(pkv, prefix.pad_masks)


def action_mask(policy, batch: dict) -> Tensor:
    """(B, H, max_action_dim) float mask: 1 on real action dims of non-padded chunk steps."""
    b, h, d = batch[ACTION].shape
    m = torch.zeros(b, h, policy.config.max_action_dim, device=batch[ACTION].device)
    m[..., :d] = 1.0
    if batch.get("action_is_pad") is not None:
        m = m * (~batch["action_is_pad"].bool()).to(m.dtype)[..., None]
    return m


def action_fm_loss(policy, batch, prefix, state, actions, delta, noise, time) -> Tensor:
    """(B,) flow-matching loss on ``actions + delta`` (delta in x_t and in the target, eq. 4)."""
    x_t, u_t = interpolate(actions + delta, noise, time)
    v_t = policy.model.velocity(prefix, state, x_t, time)
    return masked_flow_error(v_t, u_t, batch[ACTION].shape[-1], batch.get("action_is_pad"))


def action_pgd(policy, batch, prefix, noise, time, eps=0.03, alpha=0.01, steps=3, generator=None):
    """The worst-case delta (detached, masked) and the per-step batch losses [start, ..., last]."""
    actions, state = policy.prepare_action(batch), policy.prepare_state(batch)
    mask = action_mask(policy, batch)
    fixed = detach_prefix(prefix)
    delta = ((torch.rand(actions.shape, generator=generator) * 2 - 1) * eps).to(actions.device) * mask
    trace = []
    for _ in range(steps):
        delta.requires_grad_(True)
        loss = action_fm_loss(policy, batch, fixed, state, actions, delta, noise, time).mean()
        (g,) = torch.autograd.grad(loss, [delta])
        trace.append(float(loss.detach()))
        delta = ((delta.detach() + alpha * g.sign()).clamp(-eps, eps)) * mask
    return delta.detach(), trace


# ----------------------------------------------------------------------------- input arms
def image_keys(batch: dict) -> list[str]:
    return sorted(k for k in batch if k.startswith("observation.images.") and isinstance(batch[k], Tensor))


class InputArms:
    """Apply an arm (by index) to a batch, its random parameters drawn per sample from ``generator``."""

    def __init__(self, names=DEFAULT_ARMS):
        from robustvla.perturbations import make

        self.names = list(names)
        self.perts = [make(n) for n in self.names]

    def is_image(self, i: int) -> bool:
        return self.names[i].startswith("observation/")

    def available(self, batch: dict) -> list[int]:
        has_text = isinstance(batch.get("task"), (list, tuple)) and LANG_KEY in batch
        return [i for i in range(len(self.names)) if self.is_image(i) or has_text]

    def apply(self, i: int, batch: dict, generator: torch.Generator) -> dict:
        out = dict(batch)
        p = self.perts[i]
        if self.is_image(i):
            for k in image_keys(batch):
                out[k] = p.torch(batch[k], generator=generator).clamp(0, 1)
            return out
        from robustvla.policies.text_encoder import get_text_encoder

        texts = []
        for text in batch["task"]:
            p.reset(int(torch.randint(0, 2**62, (1,), generator=generator)))
            texts.append(p(text))
        out["task"] = texts
        out[LANG_KEY] = get_text_encoder().encode(texts).to(batch[LANG_KEY].device, batch[LANG_KEY].dtype)
        return out


def input_pgd(policy, batch, noise, time, eps=8 / 255, alpha=2 / 255, steps=3, generator=None):
    """Per-camera pixel perturbations eta (detached) maximising the loss on ``batch`` (already under
    its arm), random start per sample, images kept in [0, 1]; and the per-step losses."""
    keys = image_keys(batch)
    etas = {k: ((torch.rand(batch[k].shape, generator=generator) * 2 - 1) * eps).to(batch[k].device) for k in keys}
    trace = []
    for _ in range(steps):
        for e in etas.values():
            e.requires_grad_(True)
        adv = {**batch, **{k: (batch[k].detach() + etas[k]).clamp(0, 1) for k in keys}}
        loss = per_sample_flow_matching_loss(policy, adv, noise, time).mean()
        grads = torch.autograd.grad(loss, [etas[k] for k in keys])
        trace.append(float(loss.detach()))
        etas = {k: (etas[k].detach() + alpha * g.sign()).clamp(-eps, eps) for k, g in zip(keys, grads)}
    return etas, trace


def with_eta(batch, etas):
    return {**batch, **{k: (batch[k] + e).clamp(0, 1) for k, e in etas.items()}}


# ----------------------------------------------------------------------------- the objective
@dataclass
class RobustObjective:
    """clean + lambda_out * out + lambda_in * in (see the module docstring); ``use_out``/``use_in``
    switch the terms, ``arm_selection`` is "ucb" or "uniform"."""

    lambda_out: float = 1.0
    lambda_in: float = 1.0
    eps_out: float = 0.03
    alpha_out: float = 0.01
    steps_out: int = 3
    eps_in: float = 8 / 255
    alpha_in: float = 2 / 255
    steps_in: int = 3
    ucb_coef: float = 1.0
    ucb_window: int = 100
    ucb_min_pulls: int = 10
    ucb_ema_decay: float = 0.9
    arms: tuple = DEFAULT_ARMS
    seed: int = 0
    use_out: bool = True
    use_in: bool = True
    arm_selection: str = "ucb"
    generator: torch.Generator = field(init=False, repr=False)

    def __post_init__(self):
        self.generator = torch.Generator().manual_seed(self.seed)
        self.input_arms = InputArms(self.arms)
        self.balancer = UCBBalancer(self.arms, self.ucb_coef, self.ucb_window, self.ucb_min_pulls, self.ucb_ema_decay)
        self.last: dict = {}  # the last step's delta, etas and perturbed batch (detached; for tests)

    # trainer hooks
    def params(self) -> dict:
        """The method's hyperparameters (logged as MLflow params; part of the run's identity)."""
        import dataclasses

        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in dataclasses.fields(self) if f.init and f.name != "seed"}

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(int(seed))

    def state_dict(self) -> dict:
        return {"balancer": self.balancer.state_dict(), "generator": self.generator.get_state()}

    def load_state_dict(self, s: dict) -> None:
        self.balancer.load_state_dict(s["balancer"])
        self.generator.set_state(s["generator"])

    def choose_arm(self, batch) -> int:
        avail = self.input_arms.available(batch)
        if self.arm_selection == "uniform":
            return avail[int(torch.randint(0, len(avail), (1,), generator=self.generator))]
        if len(avail) == len(self.arms):
            return self.balancer.select()
        sub = [self.balancer.counts[i] for i in avail]  # no text: UCB restricted to image arms
        least = avail[sub.index(min(sub))]
        if min(sub) < self.balancer.min_pulls:
            return least
        idx = self.balancer.index()
        return max(avail, key=lambda i: idx[i])

    def objective(self, policy, batch: dict, noise: Tensor, time: Tensor) -> dict[str, Tensor]:
        prefix = policy.encode_prefix(batch)  # once: clean loss, action PGD and the output loss share it
        actions, state = policy.prepare_action(batch), policy.prepare_state(batch)
        clean = action_fm_loss(policy, batch, prefix, state, actions, torch.zeros_like(actions), noise, time).mean()
        loss, out = clean, {"clean": clean.detach()}
        if self.use_out:
            delta, trace = action_pgd(policy, batch, prefix, noise, time, self.eps_out, self.alpha_out, self.steps_out, self.generator)
            l_out = action_fm_loss(policy, batch, prefix, state, actions, delta, noise, time).mean()
            loss = loss + self.lambda_out * l_out
            out.update({"out": l_out.detach(), "out_pgd_rise": torch.tensor(float(l_out.detach()) - trace[0] if trace else 0.0), "out_rise": l_out.detach() - clean.detach()})
        if self.use_in:
            arm = self.choose_arm(batch)
            pert = self.input_arms.apply(arm, batch, self.generator)
            etas, trace = input_pgd(policy, pert, noise, time, self.eps_in, self.alpha_in, self.steps_in, self.generator)
            l_in = per_sample_flow_matching_loss(policy, with_eta(pert, etas), noise, time).mean()
            loss = loss + self.lambda_in * l_in
            under_arm = trace[0] if trace else float(l_in.detach())  # the arm's loss before the pixel ascent (eq. 7)
            reward = self.balancer.update(arm, under_arm - float(clean.detach()))
            out.update({"in": l_in.detach(), "in_pgd_rise": torch.tensor(float(l_in.detach()) - trace[0] if trace else 0.0), "arm": torch.tensor(float(arm)),
                        "reward_raw": torch.tensor(reward["reward_raw"]), "reward_z": torch.tensor(reward["reward_z"]),
                        f"arm_{arm_short(self.arms[arm])}_reward": torch.tensor(reward["reward_z"])})
            out.update({f"pulls_{arm_short(a)}": torch.tensor(float(c)) for a, c in zip(self.arms, self.balancer.counts)})
        self.last = {"delta": delta if self.use_out else None, "etas": etas if self.use_in else None, "batch_in": pert if self.use_in else None}
        out = {k: v.to(clean.device) for k, v in out.items()}  # metrics on the loss's device (accelerate reduces them)
        out["loss"] = loss
        return out


@dataclass
class DomainRandomisation:
    """``dr``: the clean flow-matching loss on a uniformly random input perturbation of the batch."""

    arms: tuple = DEFAULT_ARMS
    seed: int = 0
    generator: torch.Generator = field(init=False, repr=False)

    def __post_init__(self):
        self.generator = torch.Generator().manual_seed(self.seed)
        self.input_arms = InputArms(self.arms)
        self.counts = [0] * len(self.arms)

    def params(self) -> dict:
        """The method's hyperparameters (logged as MLflow params; part of the run's identity)."""
        import dataclasses

        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in dataclasses.fields(self) if f.init and f.name != "seed"}

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(int(seed))

    def state_dict(self) -> dict:
        return {"counts": list(self.counts), "generator": self.generator.get_state()}

    def load_state_dict(self, s: dict) -> None:
        self.counts = list(s["counts"])
        self.generator.set_state(s["generator"])

    def objective(self, policy, batch: dict, noise: Tensor, time: Tensor) -> dict[str, Tensor]:
        avail = self.input_arms.available(batch)
        arm = avail[int(torch.randint(0, len(avail), (1,), generator=self.generator))]
        self.counts[arm] += 1
        fm = per_sample_flow_matching_loss(policy, self.input_arms.apply(arm, batch, self.generator), noise, time).mean()
        out = {"loss": fm, "flow_matching": fm.detach(), "arm": torch.tensor(float(arm))}
        out.update({f"pulls_{arm_short(a)}": torch.tensor(float(c)) for a, c in zip(self.arms, self.counts)})
        return {k: v.to(fm.device) for k, v in out.items()}
