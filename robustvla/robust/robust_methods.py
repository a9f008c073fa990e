"""RobustVLA's objective (paper section 4, Algorithm 1) and its ablations, on a normalised batch.

    loss   = L_clean + lambda_out * L_out + lambda_in * L_in                               (eqs. 4, 8, 9)
    L_out  = max_{|delta|_inf <= eps_out} || v(tau (A + delta) + (1 - tau) A^0, o) - (u - delta) ||^2  (eqs. 3-4)
    L_in   = max_{|eta|_inf <= eps_in}    || v(A^tau, omega*(o) + eta) - u ||^2                   (eqs. 5, 8)
    omega* = argmax_i z(r_i) + alpha sqrt(log n / n_i),  r_i = L(omega_i(o)) - L_clean           (eqs. 6-7)

delta and eta are found by sign-gradient PGD from a random start (``action_pgd``, ``input_pgd``;
their gradients never reach the parameters); the arms (``DEFAULT_ARMS``) are the benchmark's image
and instruction perturbations that apply to a recorded batch; ``UCBBalancer`` gives omega*. The
conventions, the arms and the reading of the UCB are explained in docs/architecture.md
("Objectives").

On an autoregressive head (section 4, "Generalizing to Other VLAs") every flow-matching loss is
the head's cross-entropy on its action tokens (:func:`policy_loss`); the input term is unchanged
(arms and pixel PGD on the observations, their effect mapped to action tokens by the model), and
the output term, defined for OpenVLA's bins only, is an exact search over target shifts of at
most one bin per dim that raises the cross-entropy (``RobustObjective._token_clean_and_out``).

Example:
    >>> b = UCBBalancer(["a", "b"], min_pulls=1)
    >>> [b.select() for _ in range(1)], b.update(0, 1.0)["reward_z"]
    ([0], 0.0)
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import torch
from torch import Tensor

from lerobot.utils.constants import ACTION

from robustvla.perturbations import make
from robustvla.policies.autoregressive import is_token_policy
from robustvla.policies.pi0.flow_matching import interpolate, masked_flow_error, per_sample_flow_matching_loss
from robustvla.policies.text_encoder import get_text_encoder

IMAGE_ARMS = ("observation/gaussian", "observation/dead_pixel", "observation/motion_blur", "observation/color_jitter", "observation/rotation", "observation/shift")
INSTRUCTION_ARMS = ("instruction/lexical", "instruction/syntactic", "instruction/adversarial")
DEFAULT_ARMS = IMAGE_ARMS + INSTRUCTION_ARMS
LANG_KEY = "observation.language.embedding"
UCB_WINDOW_OVER = ("visits", "rewards")
UCB_ZSCORE = ("at_select", "at_update")
ACTION_EPS_SPACES = ("normalized", "raw")
ARM_SELECTIONS = ("ucb", "uniform")
CONSTANT_DIM_UNITS = 1e6  # normalised units per raw unit above which an action dim counts as constant (sigma < 1e-6)


def arm_short(name: str) -> str:
    return name.split("/")[-1]


def _check_choice(name: str, value, valid) -> None:
    if value not in valid:
        raise ValueError(f"{name} must be one of {', '.join(map(str, valid))}; got {value!r}")


# ----------------------------------------------------------------------------- UCB
class UCBBalancer:
    """UCB over the input-perturbation arms (eq. 6; reward eq. 7; parameters: the appendix's
    ``tab:ucb_params``, coef 1.0, window 100, EMA decay 0.9, min samples 10).

    The paper's text and its appendix disagree; each reading is a parameter:

    - ``window_over="visits"`` (the appendix: "the sliding window used to calculate recent visit
      counts", i.e. sliding-window UCB): ``n_i`` and arm i's mean reward count only the last
      ``window`` pulls of all arms, ``n = min(pulls, window)``; an arm absent from the window has
      an infinite bonus, so every arm is retried at least once per window and an arm whose gap
      changed is found again. ``"rewards"``: each arm's mean is over its own last ``window``
      rewards and ``n_i`` counts every pull ever made.
    - ``zscore="at_select"``: rewards are kept raw; the EMA of decay ``ema_decay`` (section 3.2;
      the appendix's "EMA of the visit counts" is not used: the window already forgets visits)
      keeps their mean and variance, and an arm's mean reward is z-scored with the statistics
      current when the arm is chosen, the std floored at ``std_floor``. A z-score needs
      ``min_pulls`` rewards (0 before), and the index only applies after the warm-up, so no
      z-score comes from one or two samples. ``"at_update"``: each reward is z-scored once, on
      arrival, with a variance that starts at zero (its first z is 0, its second +-3).
    - ``min_pulls`` (the appendix's ``ucb_min_samples``, "before the UCB bonus is applied"):
      every arm is first pulled this many times in all, least-pulled first. Cumulative rather
      than windowed: a windowed minimum would force ``min_pulls * arms`` (90) of every 100 pulls.

    ``window_over="rewards", zscore="at_update"`` is the balancer the first RobustVLA runs used.
    """

    def __init__(self, arms, coef: float = 1.0, window: int = 100, min_pulls: int = 10, ema_decay: float = 0.9,
                 window_over: str = "visits", zscore: str = "at_select", std_floor: float = 1e-3):
        _check_choice("ucb_window_over", window_over, UCB_WINDOW_OVER)
        _check_choice("ucb_zscore", zscore, UCB_ZSCORE)
        self.arms, self.coef, self.window, self.min_pulls, self.ema_decay = list(arms), coef, window, min_pulls, ema_decay
        self.window_over, self.zscore, self.std_floor = window_over, zscore, std_floor
        self.counts = [0] * len(self.arms)  # every pull ever made (warm-up, logs)
        self.rewards = [deque(maxlen=window) for _ in self.arms]  # window_over="rewards": each arm's last rewards
        self.recent: deque = deque(maxlen=window)  # window_over="visits": (arm, reward) of the last pulls
        self.mean, self.var, self.n = None, 0.0, 0

    # -- the normaliser
    def z(self, reward: float) -> float:
        """``reward`` z-scored with the current EMA statistics (0 before ``min_pulls`` rewards)."""
        if self.n < max(1, self.min_pulls) or self.mean is None:
            return 0.0
        return (reward - self.mean) / max(math.sqrt(self.var), self.std_floor)

    def _stored(self, i: int) -> list[float]:
        return list(self.rewards[i]) if self.window_over == "rewards" else [r for a, r in self.recent if a == i]

    def index(self) -> list[float]:
        """Each arm's UCB index: its (z-scored) mean reward + ``coef * sqrt(log n / n_i)``."""
        if self.window_over == "rewards":
            n, visits = max(self.n, 1), [max(c, 1) for c in self.counts]
        else:
            n, visits = max(len(self.recent), 1), [sum(1 for a, _ in self.recent if a == i) for i in range(len(self.arms))]
        out = []
        for i, v in enumerate(visits):
            r = self._stored(i)
            mean = sum(r) / len(r) if r else 0.0
            value = self.z(mean) if self.zscore == "at_select" and r else mean
            out.append(value + self.coef * math.sqrt(math.log(n) / v) if v else math.inf)
        return out

    def select(self, available=None) -> int:
        """The arm to pull (among ``available`` indices, default all): the least-pulled one while
        any has fewer than ``min_pulls`` pulls, then the largest index."""
        avail = list(range(len(self.arms))) if available is None else list(available)
        pulls = [self.counts[i] for i in avail]
        if min(pulls) < self.min_pulls:
            return avail[pulls.index(min(pulls))]
        idx = self.index()
        return max(avail, key=lambda i: idx[i])

    def update(self, arm: int, reward: float) -> dict[str, float]:
        """Record a raw reward (loss under the arm minus the clean loss); returns what to log."""
        reward = float(reward)
        if self.mean is None:
            self.mean = reward
        else:
            d = reward - self.mean
            self.mean += (1 - self.ema_decay) * d
            self.var = self.ema_decay * (self.var + (1 - self.ema_decay) * d * d)
        self.counts[arm] += 1
        self.n += 1
        if self.zscore == "at_update":
            z = (reward - self.mean) / math.sqrt(self.var + 1e-8) if self.var > 0 else 0.0
            stored = z
        else:
            z, stored = self.z(reward), reward
        self.rewards[arm].append(stored)
        self.recent.append((arm, stored))
        return {"reward_raw": reward, "reward_z": z}

    def state_dict(self) -> dict:
        return {"counts": list(self.counts), "rewards": [list(r) for r in self.rewards], "recent": [list(p) for p in self.recent],
                "mean": self.mean, "var": self.var, "n": self.n}

    def load_state_dict(self, s: dict) -> None:
        """Also reads the state of the first balancer (no ``recent``: its window was on rewards)."""
        self.counts, self.mean, self.var, self.n = list(s["counts"]), s["mean"], s["var"], s["n"]
        self.rewards = [deque(r, maxlen=self.window) for r in s["rewards"]]
        self.recent = deque((tuple(p) for p in s.get("recent", [])), maxlen=self.window)


# ----------------------------------------------------------------------------- action PGD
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
    """The worst-case delta (detached, masked) and the per-step batch losses [start, ..., last].

    ``eps``/``alpha``: one number for every action dim, or a (max_action_dim,) tensor per dim."""
    actions, state = policy.prepare_action(batch), policy.prepare_state(batch)
    mask = action_mask(policy, batch)
    fixed = prefix.detach()
    per_dim = isinstance(eps, Tensor)
    start_eps = eps.cpu() if per_dim else eps
    if per_dim:
        eps, alpha = eps.to(actions.device), torch.as_tensor(alpha).to(actions.device)
    delta = ((torch.rand(actions.shape, generator=generator) * 2 - 1) * start_eps).to(actions.device) * mask
    trace = []
    for _ in range(steps):
        delta.requires_grad_(True)
        loss = action_fm_loss(policy, batch, fixed, state, actions, delta, noise, time).mean()
        (g,) = torch.autograd.grad(loss, [delta])
        trace.append(float(loss.detach()))
        step = delta.detach() + alpha * g.sign()
        delta = (torch.minimum(torch.maximum(step, -eps), eps) if per_dim else step.clamp(-eps, eps)) * mask
    return delta.detach(), trace


def mean_abs_per_dim(delta: Tensor, mask: Tensor, action_dim: int) -> Tensor:
    """(action_dim,) mean |delta| of each action dim over the real (unmasked) chunk steps."""
    d, m = delta[..., :action_dim].abs(), mask[..., :action_dim]
    return (d * m).sum((0, 1)) / m.sum((0, 1)).clamp(min=1.0)


# ----------------------------------------------------------------------------- the policy's loss
def policy_loss(policy, batch: dict, noise: Tensor | None, time: Tensor | None) -> Tensor:
    """The policy's training loss on ``batch`` (scalar): pi0's flow matching averaged over the
    samples, or a token head's cross-entropy over its action tokens (``noise``/``time`` unused)."""
    if is_token_policy(policy):
        return policy.token_loss(batch)
    return per_sample_flow_matching_loss(policy, batch, noise, time).mean()


def prompt_template(policy) -> str | None:
    """The prompt the policy embeds its instruction in (OpenVLA-style), or None (the text alone)."""
    return getattr(policy.config, "prompt_template", None)


# ----------------------------------------------------------------------------- input arms
def image_keys(batch: dict) -> list[str]:
    return sorted(k for k in batch if k.startswith("observation.images.") and isinstance(batch[k], Tensor))


class InputArms:
    """Apply an arm (by index) to a batch, its random parameters drawn per sample from ``generator``."""

    def __init__(self, names=DEFAULT_ARMS):
        self.names = list(names)
        self.perts = [make(n) for n in self.names]

    def is_image(self, i: int) -> bool:
        return self.names[i].startswith("observation/")

    def available(self, batch: dict) -> list[int]:
        has_text = isinstance(batch.get("task"), (list, tuple)) and LANG_KEY in batch
        return [i for i in range(len(self.names)) if self.is_image(i) or has_text]

    def apply(self, i: int, batch: dict, generator: torch.Generator, template: str | None = None) -> dict:
        """``template`` (e.g. OpenVLA's prompt, ``{instruction}`` in it): what the perturbed
        instruction is embedded inside, as the policy's preprocessor does; None: the text alone."""
        out = dict(batch)
        p = self.perts[i]
        if self.is_image(i):
            for k in image_keys(batch):
                out[k] = p.torch(batch[k], generator=generator).clamp(0, 1)
            return out
        texts = []
        for text in batch["task"]:
            p.reset(int(torch.randint(0, 2**62, (1,), generator=generator)))
            texts.append(p(text))
        out["task"] = texts
        embedded = texts if template is None else [template.format(instruction=t) for t in texts]
        out[LANG_KEY] = get_text_encoder().encode(embedded).to(batch[LANG_KEY].device, batch[LANG_KEY].dtype)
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
        loss = policy_loss(policy, adv, noise, time)
        grads = torch.autograd.grad(loss, [etas[k] for k in keys])
        trace.append(float(loss.detach()))
        etas = {k: (etas[k].detach() + alpha * g.sign()).clamp(-eps, eps) for k, g in zip(keys, grads)}
    return etas, trace


def with_eta(batch, etas):
    return {**batch, **{k: (batch[k] + e).clamp(0, 1) for k, e in etas.items()}}


# ----------------------------------------------------------------------------- the methods
@dataclass
class ArmMethod:
    """What every method over input arms shares: the arms, a generator for its random draws
    (reseeded by the trainer each step), its hyperparameters as run params, its checkpoint
    state, and the per-arm loss gaps on a batch."""

    arms: tuple = DEFAULT_ARMS
    seed: int = 0
    generator: torch.Generator = field(init=False, repr=False)

    def __post_init__(self):
        self.generator = torch.Generator().manual_seed(self.seed)
        self.input_arms = InputArms(self.arms)

    def params(self) -> dict:
        """The method's hyperparameters (logged as MLflow params; part of the run's identity)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in dataclasses.fields(self) if f.init and f.name != "seed"}

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(int(seed))

    def state_dict(self) -> dict:
        return {**self._state(), "generator": self.generator.get_state()}

    def load_state_dict(self, s: dict) -> None:
        self._load_state(s)
        self.generator.set_state(s["generator"])

    def _state(self) -> dict:
        return {}

    def _load_state(self, s: dict) -> None:
        pass

    @torch.no_grad()
    def arm_gaps(self, policy, batch: dict, noise: Tensor, time: Tensor, generator: torch.Generator) -> dict[str, float]:
        """Every available arm's raw reward on ``batch`` (eq. 7, no pixel PGD): the flow-matching
        loss under the arm minus the clean loss, with the same noise and times."""
        clean = policy_loss(policy, batch, noise, time)
        return {self.arms[i]: float(policy_loss(policy, self.input_arms.apply(i, batch, generator, prompt_template(policy)), noise, time) - clean)
                for i in self.input_arms.available(batch)}


@dataclass
class RobustObjective(ArmMethod):
    """clean + lambda_out * out + lambda_in * in (see the module docstring); ``use_out``/``use_in``
    switch the terms, ``arm_selection`` is "ucb" or "uniform". ``action_eps_space``: the units of
    ``eps_out``/``alpha_out``: "normalized" (the policy's normalised action space, the same ball on
    every dim) or "raw" (the env's action units per dim, i.e. ``eps / sigma_d`` in the normalised
    space under MEAN_STD; needs :meth:`set_action_units`; a dim constant in the data gets no ball).

    The default is "raw", decided before any evaluation (``reports/cpu/action_eps_space.md``): the
    paper's eps 0.03 is its action-bias magnitude in env units, its image eps (8/255) is in raw
    pixel units, and in a 500-step run the normalised ball moved the arm by 0.0014-0.012 env units
    (L_out 15% above L_clean) where the raw one moved every dim by about 0.025 (L_out twice L_clean).
    "normalized" is the eps ablation's other model."""

    lambda_out: float = 1.0
    lambda_in: float = 1.0
    eps_out: float = 0.03
    alpha_out: float = 0.01
    steps_out: int = 3
    action_eps_space: str = "raw"
    eps_in: float = 8 / 255
    alpha_in: float = 2 / 255
    steps_in: int = 3
    ucb_coef: float = 1.0
    ucb_window: int = 100
    ucb_min_pulls: int = 10
    ucb_ema_decay: float = 0.9
    ucb_window_over: str = "visits"
    ucb_zscore: str = "at_select"
    ucb_std_floor: float = 1e-3
    use_out: bool = True
    use_in: bool = True
    arm_selection: str = "ucb"

    def __post_init__(self):
        _check_choice("action_eps_space", self.action_eps_space, ACTION_EPS_SPACES)
        _check_choice("arm_selection", self.arm_selection, ARM_SELECTIONS)
        super().__post_init__()
        self.balancer = UCBBalancer(self.arms, self.ucb_coef, self.ucb_window, self.ucb_min_pulls, self.ucb_ema_decay,
                                    window_over=self.ucb_window_over, zscore=self.ucb_zscore, std_floor=self.ucb_std_floor)
        self.action_units: Tensor | None = None  # normalised units per raw unit, per action dim
        self.last: dict = {}  # the last step's delta, etas and perturbed batch (detached; for tests)

    def set_action_units(self, per_raw: Tensor) -> None:
        """The dataset's normalised units per raw (env) unit of each action dim (1 / sigma_d under
        MEAN_STD): sets the ball of ``action_eps_space="raw"`` and the raw |delta| metrics."""
        self.action_units = torch.as_tensor(per_raw, dtype=torch.float32).flatten()

    def _state(self) -> dict:
        return {"balancer": self.balancer.state_dict()}

    def _load_state(self, s: dict) -> None:
        self.balancer.load_state_dict(s["balancer"])

    def action_ball(self, max_action_dim: int):
        """(eps, alpha) of the action PGD: floats in the normalised space, or per-dim tensors."""
        if self.action_eps_space == "normalized":
            return self.eps_out, self.alpha_out
        if self.action_units is None:
            raise ValueError('action_eps_space="raw" needs the dataset\'s action statistics: call set_action_units (the trainer does)')
        units = torch.zeros(max_action_dim)
        units[: len(self.action_units)] = self.action_units
        units[units > CONSTANT_DIM_UNITS] = 0.0  # a dim constant in the data: eps / sigma is unbounded, no ball
        return self.eps_out * units, self.alpha_out * units

    def choose_arm(self, batch) -> int:
        avail = self.input_arms.available(batch)
        if self.arm_selection == "uniform":
            return avail[int(torch.randint(0, len(avail), (1,), generator=self.generator))]
        return self.balancer.select(avail)  # without task strings: UCB over the image arms

    def check_policy(self, policy) -> None:
        """The output term needs an action space it is defined on: pi0's flow or OpenVLA's bins."""
        if self.use_out and is_token_policy(policy) and not hasattr(policy, "worst_bin_shift"):
            raise ValueError(f"the output term is not defined for {type(policy).__name__} (the paper's token version searches OpenVLA's bins); "
                             "valid here: methods without it (baseline, dr, no_out), or the openvla policy")

    def _token_clean_and_out(self, policy, batch: dict):
        """(loss, metrics, clean) of a token head (sec. 4, "Generalizing to Other VLAs"): the clean
        cross-entropy, plus ``lambda_out`` x the cross-entropy of the bin targets shifted by at
        most one bin per dim to raise it (:meth:`RobustOpenVLAPolicy.worst_bin_shift`)."""
        self.check_policy(policy)
        prefix = policy.encode_prefix(batch)  # once: clean loss, bin search and the output loss share it
        targets, pads = policy.target_tokens(batch)
        clean = policy.token_loss(batch, prefix, targets, pads)
        loss, out = clean, {"clean": clean.detach()}
        if self.use_out:
            shifted, trace = policy.worst_bin_shift(prefix, targets)
            l_out = policy.token_loss(batch, prefix, shifted, pads)
            loss = loss + self.lambda_out * l_out
            moved = (shifted != targets).float()
            out.update({"out": l_out.detach(), "out_rise": l_out.detach() - clean.detach(), "out_search_rise": torch.tensor(trace[-1] - trace[0]),
                        "out_shifted_frac": moved.mean()})
        return loss, out, clean

    def objective(self, policy, batch: dict, noise: Tensor, time: Tensor) -> dict[str, Tensor]:
        delta = etas = pert = None
        if is_token_policy(policy):
            loss, out, clean = self._token_clean_and_out(policy, batch)
        else:
            prefix = policy.encode_prefix(batch)  # once: clean loss, action PGD and the output loss share it
            actions, state = policy.prepare_action(batch), policy.prepare_state(batch)
            clean = action_fm_loss(policy, batch, prefix, state, actions, torch.zeros_like(actions), noise, time).mean()
            loss, out = clean, {"clean": clean.detach()}
        if self.use_out and not is_token_policy(policy):
            eps, alpha = self.action_ball(policy.config.max_action_dim)
            delta, trace = action_pgd(policy, batch, prefix, noise, time, eps, alpha, self.steps_out, self.generator)
            l_out = action_fm_loss(policy, batch, prefix, state, actions, delta, noise, time).mean()
            loss = loss + self.lambda_out * l_out
            out.update({"out": l_out.detach(), "out_pgd_rise": torch.tensor(float(l_out.detach()) - trace[0] if trace else 0.0), "out_rise": l_out.detach() - clean.detach()})
            if self.action_units is not None:  # the achieved |delta| per dim, in the env's action units
                d = batch[ACTION].shape[-1]
                raw = mean_abs_per_dim(delta, action_mask(policy, batch), d) / self.action_units[:d].to(delta.device)
                out.update({f"out_abs_delta_raw_{j}": raw[j] for j in range(d)})
        if self.use_in:
            arm = self.choose_arm(batch)
            pert = self.input_arms.apply(arm, batch, self.generator, prompt_template(policy))
            etas, trace = input_pgd(policy, pert, noise, time, self.eps_in, self.alpha_in, self.steps_in, self.generator)
            l_in = policy_loss(policy, with_eta(pert, etas), noise, time)
            loss = loss + self.lambda_in * l_in
            under_arm = trace[0] if trace else float(l_in.detach())  # the arm's loss before the pixel ascent (eq. 7)
            reward = self.balancer.update(arm, under_arm - float(clean.detach()))
            out.update({"in": l_in.detach(), "in_pgd_rise": torch.tensor(float(l_in.detach()) - trace[0] if trace else 0.0), "arm": torch.tensor(float(arm)),
                        "reward_raw": torch.tensor(reward["reward_raw"]), "reward_z": torch.tensor(reward["reward_z"]),
                        f"arm_{arm_short(self.arms[arm])}_reward": torch.tensor(reward["reward_z"])})
            out.update({f"pulls_{arm_short(a)}": torch.tensor(float(c)) for a, c in zip(self.arms, self.balancer.counts)})
        self.last = {"delta": delta, "etas": etas, "batch_in": pert}
        out = {k: v.to(clean.device) for k, v in out.items()}  # metrics on the loss's device (accelerate reduces them)
        out["loss"] = loss
        return out


@dataclass
class DomainRandomisation(ArmMethod):
    """``dr``: the clean flow-matching loss on a uniformly random input perturbation of the batch."""

    def __post_init__(self):
        super().__post_init__()
        self.counts = [0] * len(self.arms)

    def _state(self) -> dict:
        return {"counts": list(self.counts)}

    def _load_state(self, s: dict) -> None:
        self.counts = list(s["counts"])

    def objective(self, policy, batch: dict, noise: Tensor, time: Tensor) -> dict[str, Tensor]:
        avail = self.input_arms.available(batch)
        arm = avail[int(torch.randint(0, len(avail), (1,), generator=self.generator))]
        self.counts[arm] += 1
        fm = policy_loss(policy, self.input_arms.apply(arm, batch, self.generator, prompt_template(policy)), noise, time)
        out = {"loss": fm, "flow_matching": fm.detach(), "arm": torch.tensor(float(arm))}
        out.update({f"pulls_{arm_short(a)}": torch.tensor(float(c)) for a, c in zip(self.arms, self.counts)})
        return {k: v.to(fm.device) for k, v in out.items()}
