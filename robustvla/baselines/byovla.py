"""BYOVLA, the paper's run-time intervention baseline, around any chunk policy.

Hancock et al. 2025, "Run-time Observation Interventions Make Vision-Language-Action Models More
Visually Robust" (arXiv 2410.01971). At every query of the wrapped policy:

1. **Regions.** The task-irrelevant regions of the agent-view frame: objects and backgrounds.
2. **Probe.** ``N`` policy samples on the clean frame, and ``N`` more on each region's perturbed
   frame (objects: a Gaussian blur of radius 15-30 px; backgrounds: Gaussian pixel noise of std
   0.075), every image one forward pass of batch ``N`` with *the same* ``N`` noise draws, so
   that flow-matching noise does not count as sensitivity. A region's score is

       Delta = mean over samples i and executed steps t of sqrt(sum_d w_d (a_clean - a_pert)_{i,t,d}^2),

   ``w = (1, 1, 1, 0, 0, 0, 0)`` (translation only), in env action units (the wrapped policy's
   actions after its postprocessor's unnormalisation: the 7-d OSC delta of LIBERO in [-1, 1]).
   A region is sensitive when ``Delta >= 0.002``. The clean and region images go through the
   model together, as one forward pass of batch ``N`` x images (``batched_probe``; ours: the
   published probe runs one pass per image, which ``batched_probe=False`` keeps). A greedy
   policy (pi0-FAST, OpenVLA-style) ignores the noise: its ``N`` samples are one, computed once
   per image (:class:`RunnerSampler`).
3. **Edits.** Each sensitive background is recoloured with a random neutral (grey) colour and
   probed again (its noise probe on the recoloured frame) until its Delta is below the
   threshold, at most ``max_recolours`` times (the lowest-Delta colour is kept). With
   ``batched_probe``, all ``max_recolours`` colours are drawn and probed in one pass and the
   first one under the threshold is kept (the same choice; the probe's draws no longer depend on
   when the loop would have stopped). Then the union
   of the sensitive objects' masks, dilated by 10 px, is inpainted (backgrounds first, so the
   inpainting fills from the recoloured surroundings).
4. **Action.** One final call of the wrapped policy on the edited frame (its own
   ``select_chunk``: the same noise stream as unwrapped, so a query without an edit gives the
   unwrapped policy's chunk); the rollout executes its ``n_action_steps`` as usual.

Offline stand-ins (this reproduction has no network, VLM or large segmenter):

- **Grounded-SAM2** -> the simulator's instance segmentation of the same camera at the same state
  (:func:`robustvla.envs.segmentation.task_regions`, robosuite's raw instance ids). It is exact
  and takes a render, not a segmenter's forward pass; it follows the simulator's camera (the
  camera perturbation) but not image-space warps applied after rendering.
- **GPT-4o-mini's list of irrelevant objects** -> the task definition: every instance that is
  neither the robot nor one of the BDDL ``:obj_of_interest`` is irrelevant; backgrounds are the
  arena parts (walls and floor, the table).
- **LaMa** -> ``cv2.inpaint`` (Telea's method), from the pinned ``opencv-python-headless``, the only
  OpenCV build installed (its version is part of the wrapper's version, so of its cells' key).

Policies blind to images (``needs_images`` False: the expert, the random policy) pass through
unedited, with no probe.

Example:
    >>> import numpy as np
    >>> round(action_delta(np.zeros((5, 4, 7)), np.full((5, 4, 7), 0.1), (1, 1, 1, 0, 0, 0, 0)), 6)  # sqrt(3) * 0.1
    0.173205
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import torch

from robustvla.envs.segmentation import Region, task_regions
from robustvla.eval.rollout import _reset_policy

#: the implementation's version (part of the policy version, so of every cell key); 2: the
#: batched probe (its rows round differently from one pass per image, about 5e-7)
BYOVLA_VERSION = 2
#: around a greedy policy (pi0-FAST, OpenVLA-style, which ignore the noise) the probe computes its
#: one sample once instead of N times (the same Delta; rows of a smaller batch, rounded apart):
#: the tag its cells' key carries (a flow policy's key is unchanged)
GREEDY_PROBE_TAG = "-greedy1"
PREFIX = "byovla:"


@dataclass(frozen=True)
class BYOVLAConfig:
    """BYOVLA's parameters; published values unless marked as ours."""

    n_samples: int = 5  # policy samples per probe image (BYOVLA: N = 5)
    blur_radius: tuple[int, int] = (15, 30)  # object probe: Gaussian blur radius in px, drawn per probe (BYOVLA)
    noise_std: float = 0.075  # background probe: Gaussian pixel noise, pixels on [0, 1] (BYOVLA)
    weights: tuple[float, ...] = (1, 1, 1, 0, 0, 0, 0)  # Delta's weight per action dimension: translation (BYOVLA)
    threshold: float = 0.002  # sensitive when Delta >= threshold, env action units (BYOVLA)
    dilate_px: int = 10  # dilation of the sensitive objects' union mask before inpainting (BYOVLA)
    inpaint_radius: int = 3  # cv2.inpaint's neighbourhood in px (ours: LaMa has none)
    max_recolours: int = 5  # cap of a sensitive background's recolour + re-probe loop (ours: BYOVLA loops until insensitive)
    grey_range: tuple[float, float] = (0.3, 0.7)  # neutral recolour: a grey level drawn from this range, [0, 1] (ours)
    camera: str = "image"  # the camera edited: the third-person agent view (BYOVLA edits the primary camera only)
    # frame width the pixel sizes above (blur radius, dilation) are meant for: they are scaled by
    # width / reference_resolution (ours); None: the published pixel sizes as given, at any width
    reference_resolution: int | None = None
    # the probe's images through the model in one batched pass (ours; an implementation choice,
    # about 3x cheaper at cpu); False: one pass per image and a stopping recolour loop, as published
    batched_probe: bool = True

    def __post_init__(self):
        if self.n_samples < 1:
            raise ValueError(f"n_samples must be >= 1, got {self.n_samples}")
        lo, hi = self.blur_radius
        if not 1 <= lo <= hi:
            raise ValueError(f"blur_radius must be (low, high) with 1 <= low <= high, got {self.blur_radius}")
        if self.reference_resolution is not None and self.reference_resolution < 1:
            raise ValueError(f"reference_resolution must be a width in pixels or None, got {self.reference_resolution}")
        if self.max_recolours < 1:
            raise ValueError(f"max_recolours must be >= 1, got {self.max_recolours}")


def inner_spec(spec: str) -> str:
    """The wrapped policy's spec of ``byovla:<policy>``; ``ValueError`` for an empty or nested one."""
    if not spec.startswith(PREFIX):
        raise ValueError(f"not a BYOVLA policy spec: {spec!r}; expected {PREFIX}<policy>")
    inner = spec[len(PREFIX):]
    if not inner:
        raise ValueError(f"{spec!r} names no policy to wrap; expected {PREFIX}<policy> with <policy>: expert, random, a checkpoint folder, mlflow:<run id>")
    if inner.startswith(PREFIX):
        raise ValueError(f"{spec!r} wraps BYOVLA in BYOVLA; expected {PREFIX}<policy> with <policy> not a BYOVLA spec")
    return inner


def version(inner_version: str, greedy: bool = False) -> str:
    """The policy version of BYOVLA around a policy of version ``inner_version``; ``greedy``: one
    that decodes greedily (:data:`GREEDY_PROBE_TAG`)."""
    return f"byovla-{BYOVLA_VERSION}{GREEDY_PROBE_TAG if greedy else ''}-opencv{cv2.__version__}+{inner_version}"


def action_delta(clean: np.ndarray, perturbed: np.ndarray, weights) -> float:
    """BYOVLA's Delta between two sets of chunks ``(N, T, A)``: the mean over samples and steps
    of ``sqrt(sum_d w_d (clean - perturbed)^2)``."""
    diff = np.asarray(clean, np.float64) - np.asarray(perturbed, np.float64)
    return float(np.sqrt((diff**2) @ np.asarray(weights, np.float64)).mean())


# ------------------------------------------------------------------ sampling with given noise
def _repeat_row(row: dict, n: int) -> dict:
    """A preprocessed batch of one row as ``n`` identical rows."""
    return _stack_rows([row], n)


def _stack_rows(rows: list[dict], n: int) -> dict:
    """Preprocessed batches of one row each as one batch: every row ``n`` times, in order."""
    out = {}
    for k, v in rows[0].items():
        if isinstance(v, torch.Tensor):
            out[k] = torch.cat([r[k].expand(n, *r[k].shape[1:]) for r in rows]).contiguous()
        elif isinstance(v, list):
            out[k] = [x for r in rows for x in r[k] * n]
        else:
            out[k] = v
    return out


class RunnerSampler:
    """``N`` chunks of a :class:`~robustvla.policies.PolicyRunner` on one observation, from
    ``N`` given noise draws, in one forward pass of batch ``N`` (env action units); several
    observations in one pass (:meth:`many`). A greedy policy (``greedy``: pi0-FAST,
    OpenVLA-style) ignores the noise, so its ``N`` samples are one sample ``N`` times: it is
    computed once per observation and repeated."""

    batched = True

    def __init__(self, runner):
        from robustvla.policies.autoregressive import is_token_policy

        self.runner = runner
        cfg = runner.policy.config
        self.noise_shape = (cfg.chunk_size, cfg.max_action_dim)
        self.greedy = is_token_policy(runner.policy)

    def __call__(self, obs: dict, noise: torch.Tensor) -> np.ndarray:
        return self.many([obs], noise)[0]

    @torch.inference_mode()  # bit-identical to no_grad, with less per-op bookkeeping (benchmarks/query_grad_mode.py)
    def many(self, observations: list[dict], noise: torch.Tensor) -> list[np.ndarray]:
        """The ``N`` chunks of each observation, the same ``N`` noise draws for each, all in one
        forward pass of batch ``N * len(observations)``."""
        r, n = self.runner, noise.shape[0]
        rows = 1 if self.greedy else n  # a greedy policy's N samples are one
        batch = _stack_rows([r.preprocessor(r.observation_to_batch(o)) for o in observations], rows)
        kwargs = {"num_steps": r.num_inference_steps} if getattr(r, "num_inference_steps", None) else {}
        noise = noise[:rows].repeat(len(observations), *([1] * (noise.dim() - 1)))
        actions = r.policy.predict_action_chunk(batch, noise=noise.to(next(r.policy.parameters()).device), **kwargs)
        out = r.postprocessor(actions).cpu().numpy().astype(np.float32)
        return [np.repeat(out[i * rows:(i + 1) * rows], n // rows, axis=0) for i in range(len(observations))]


def sampler_for(policy):
    """How BYOVLA samples ``policy`` with given noise: its own ``sample_chunks(obs, noise)`` (with
    a ``noise_shape``), or :class:`RunnerSampler` for a loaded policy."""
    if hasattr(policy, "sample_chunks") and hasattr(policy, "noise_shape"):
        return _MethodSampler(policy)
    if all(hasattr(policy, a) for a in ("policy", "preprocessor", "postprocessor", "observation_to_batch")):
        return RunnerSampler(policy)
    raise ValueError(f"BYOVLA probes a policy by sampling it with given noise: {type(policy).__name__} has neither "
                     "sample_chunks(obs, noise) with noise_shape nor a loaded policy's preprocessor/policy/postprocessor")


class _MethodSampler:
    batched = False  # a policy's own sampler: one call per observation

    def __init__(self, policy):
        self.policy, self.noise_shape = policy, tuple(policy.noise_shape)

    def __call__(self, obs: dict, noise: torch.Tensor) -> np.ndarray:
        return np.asarray(self.policy.sample_chunks(obs, noise), np.float32)


# ------------------------------------------------------------------ what one query did
@dataclass
class RegionProbe:
    """One probed region: its Delta and whether it is sensitive; a background's recolours."""

    name: str
    kind: str
    pixels: int
    delta: float
    sensitive: bool
    recolours: int = 0  # re-probes of a sensitive background (each one a recolour; batched: all max_recolours at once)
    final_delta: float | None = None  # Delta of the kept recolour


@dataclass
class Intervention:
    """What BYOVLA did at one query (``BYOVLA.last_query``)."""

    probes: list[RegionProbe]
    forward_passes: int  # model forward passes of the query, the final call included (a batched probe pass counts once)
    edited: np.ndarray | None  # the frame the policy received (None: unedited)
    sensitive_mask: np.ndarray  # int (H, W): 1 + index into probes of a sensitive region's pixel, 0 elsewhere
    seconds: dict[str, float] = field(default_factory=dict)  # segmentation, probe, inpainting, final

    @property
    def sensitive(self) -> list[str]:
        return [p.name for p in self.probes if p.sensitive]

    def summary(self) -> dict:
        d = asdict(self)
        d.pop("edited"), d.pop("sensitive_mask")
        return d


class BYOVLA:
    """BYOVLA around ``policy`` in ``env`` (see the module docstring); a chunk policy itself
    (``reset(seed)``, ``select_chunk(obs)``). ``env`` is the episode's env: the segmentation
    stand-in reads its simulator (``env.unwrapped``) at each query. ``blind``: the policy does
    not look at images (default: it says so, ``needs_images`` False; the expert reads the
    simulator, so the harness says it for it), and passes through unedited."""

    def __init__(self, policy, env, config: BYOVLAConfig | None = None, seed: int = 0, blind: bool | None = None):
        self.policy, self.env = policy, env
        self.config = config or BYOVLAConfig()
        self.needs_images = getattr(policy, "needs_images", True)  # what the env renders for: as unwrapped
        self.blind = (not self.needs_images) if blind is None else bool(blind)
        self.n_action_steps = getattr(policy, "n_action_steps", None)
        self.sampler = None if self.blind else sampler_for(policy)
        # the probe's images in one pass: asked for, and the sampler can (a policy's own sample_chunks cannot)
        self.batched = bool(self.config.batched_probe and getattr(self.sampler, "batched", False))
        if not self.blind and env is None:
            raise ValueError("BYOVLA needs the episode's env: its segmentation stand-in reads the simulator")
        self.seed = int(seed)
        self.last_query: Intervention | None = None
        self._forwards = 0
        self.reset()

    # ------------------------------------------------------------- episode
    def reset(self, seed: int | None = None) -> None:
        """Reset the wrapped policy (with ``seed``) and BYOVLA's own draws (probe noise, blur
        radii, pixel noise, recolours), seeded apart from the wrapped policy's noise."""
        if seed is not None:
            self.seed = int(seed)
        _reset_policy(self.policy, seed)
        ss = np.random.SeedSequence([self.seed, 0xB7E])
        self.rng = np.random.default_rng(ss)
        self.noise_generator = torch.Generator().manual_seed(int(ss.generate_state(1, np.uint64)[0] >> 1))
        self.last_query = None
        self.counters = {"byovla_queries": 0, "byovla_forward_passes": 0, "byovla_edits": 0, "byovla_sensitive_regions": 0, "byovla_recolours": 0}

    @property
    def episode_counters(self) -> dict[str, int]:
        """This episode's counts: the wrapped policy's, and BYOVLA's queries, forward passes,
        edited queries, sensitive regions and background recolours."""
        return {**getattr(self.policy, "episode_counters", {}), **self.counters}

    # ------------------------------------------------------------- probe
    def draw_noise(self) -> torch.Tensor:
        """``N`` noise draws for one probe (shared by its clean and perturbed images)."""
        return torch.randn((self.config.n_samples, *self.sampler.noise_shape), generator=self.noise_generator)

    def sample(self, obs: dict, image: np.ndarray, noise: torch.Tensor) -> np.ndarray:
        """The ``(N, T, A)`` executed steps of the wrapped policy's chunks for ``obs`` with the
        edited camera showing ``image`` (one forward pass of batch ``N``)."""
        return self.sample_images(obs, [image], noise)[0]

    def sample_images(self, obs: dict, images: list[np.ndarray], noise: torch.Tensor) -> list[np.ndarray]:
        """:meth:`sample` of each image, the same noise for each: one forward pass for all of
        them (``batched``), else one per image."""
        observations = [with_image(obs, self.config.camera, im) for im in images]
        if self.batched:
            chunks = self.sampler.many(observations, noise)
            self._forwards += 1
        else:
            chunks = [self.sampler(o, noise) for o in observations]
            self._forwards += len(observations)
        return [c[:, : self.n_action_steps] if self.n_action_steps else c for c in chunks]

    def _scale(self, image: np.ndarray) -> float:
        ref = self.config.reference_resolution
        return 1.0 if ref is None else image.shape[1] / ref

    def perturb(self, image: np.ndarray, region: Region) -> np.ndarray:
        """The probe's perturbation of one region: a blur for an object, pixel noise for a background."""
        cfg, m = self.config, region.mask
        out = image.copy()
        if region.kind == "object":
            r = max(1, round(int(self.rng.integers(cfg.blur_radius[0], cfg.blur_radius[1] + 1)) * self._scale(image)))
            out[m] = cv2.GaussianBlur(image, (2 * r + 1, 2 * r + 1), 0)[m]
        else:
            noisy = image[m].astype(np.float64) / 255.0 + self.rng.normal(0.0, cfg.noise_std, size=image[m].shape)
            out[m] = np.round(np.clip(noisy, 0.0, 1.0) * 255.0).astype(np.uint8)
        return out

    def _recolour(self, obs: dict, image: np.ndarray, region: Region, noise: torch.Tensor) -> tuple[np.ndarray, int, float]:
        """Recolour a sensitive background and probe it again until insensitive (capped):
        ``(image, recolours, Delta of the kept colour)``."""
        cfg, best = self.config, None
        if self.batched:  # every colour drawn and probed at once; the first under the threshold is kept
            cands, perturbed = [], []
            for _ in range(cfg.max_recolours):
                grey = int(round(self.rng.uniform(*cfg.grey_range) * 255))
                cand = image.copy()
                cand[region.mask] = grey
                cands.append(cand)
                perturbed.append(self.perturb(cand, region))
            out = self.sample_images(obs, cands + perturbed, noise)
            deltas = [action_delta(a, b, cfg.weights) for a, b in zip(out[: len(cands)], out[len(cands):], strict=True)]
            under = [k for k, d in enumerate(deltas) if d < cfg.threshold]
            k = under[0] if under else int(np.argmin(deltas))
            return cands[k], cfg.max_recolours, deltas[k]  # recolours: the colours probed, all of them
        for k in range(1, cfg.max_recolours + 1):
            grey = int(round(self.rng.uniform(*cfg.grey_range) * 255))
            cand = image.copy()
            cand[region.mask] = grey
            d = action_delta(self.sample(obs, cand, noise), self.sample(obs, self.perturb(cand, region), noise), cfg.weights)
            if best is None or d < best[2]:
                best = (cand, k, d)
            if d < cfg.threshold:
                return cand, k, d
        return best[0], cfg.max_recolours, best[2]

    # ------------------------------------------------------------- query
    def select_chunk(self, obs: dict) -> np.ndarray:
        if self.blind:
            return self.policy.select_chunk(obs)
        cfg, self._forwards, seconds = self.config, 0, {}
        t0 = time.perf_counter()
        regions = task_regions(self.env, cfg.camera)
        t1 = time.perf_counter()
        seconds["segmentation"] = t1 - t0
        image = np.asarray(obs["pixels"][cfg.camera])
        noise = self.draw_noise()
        clean, *perturbed = self.sample_images(obs, [image, *(self.perturb(image, r) for r in regions)], noise)
        probes = [RegionProbe(r.name, r.kind, r.pixels, d, d >= cfg.threshold)
                  for r, out in zip(regions, perturbed, strict=True) for d in [action_delta(clean, out, cfg.weights)]]
        seconds["probe"] = time.perf_counter() - t1
        edited, sensitive_mask, edit_s = image, np.zeros(image.shape[:2], np.int32), 0.0
        for i, (r, p) in enumerate(zip(regions, probes, strict=True)):
            if not p.sensitive:
                continue
            sensitive_mask[r.mask] = i + 1
            if r.kind == "background":
                t2 = time.perf_counter()
                edited, p.recolours, p.final_delta = self._recolour(obs, edited, r, noise)
                seconds["probe"] += time.perf_counter() - t2  # the re-probes are probes (the recolour itself costs nothing)
        objects = [r.mask for r, p in zip(regions, probes, strict=True) if p.sensitive and r.kind == "object"]
        if objects:
            t2 = time.perf_counter()
            edited = inpaint(edited, np.logical_or.reduce(objects), round(cfg.dilate_px * self._scale(image)), cfg.inpaint_radius)
            edit_s = time.perf_counter() - t2
        seconds["inpainting"] = edit_s
        t3 = time.perf_counter()
        chunk = self.policy.select_chunk(with_image(obs, cfg.camera, edited) if edited is not image else obs)
        seconds["final"] = time.perf_counter() - t3
        self._forwards += 1
        self.last_query = Intervention(probes, self._forwards, edited if edited is not image else None, sensitive_mask, seconds)
        c = self.counters
        c["byovla_queries"] += 1
        c["byovla_forward_passes"] += self._forwards
        c["byovla_edits"] += int(edited is not image)
        c["byovla_sensitive_regions"] += sum(p.sensitive for p in probes)
        c["byovla_recolours"] += sum(p.recolours for p in probes)
        return chunk

    def record_query(self, recording) -> None:
        """Log the last query's sensitive regions and the frame the policy received."""
        if self.last_query is not None:
            recording.log_intervention(self.config.camera, self.last_query)


def inpaint(image: np.ndarray, mask: np.ndarray, dilate_px: int, radius: int) -> np.ndarray:
    """``image`` with ``mask`` (dilated by ``dilate_px``) filled by ``cv2.inpaint`` (Telea), the
    stand-in for LaMa."""
    m = mask.astype(np.uint8)
    if dilate_px > 0:
        m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1)))
    return cv2.inpaint(np.ascontiguousarray(image), m, radius, cv2.INPAINT_TELEA)


def with_image(obs: dict, camera: str, image: np.ndarray) -> dict:
    """``obs`` with camera ``camera`` showing ``image`` (the other entries shared)."""
    return {**obs, "pixels": {**obs["pixels"], camera: image}}


def noise_floor(policy: BYOVLA, obs: dict, pairs: int = 5) -> list[float]:
    """The probe's noise floor: Delta between two clean probes of ``obs`` with different noise,
    ``pairs`` times (env action units); draws from ``policy``'s probe generator."""
    image = np.asarray(obs["pixels"][policy.config.camera])
    return [action_delta(policy.sample(obs, image, policy.draw_noise()), policy.sample(obs, image, policy.draw_noise()), policy.config.weights) for _ in range(pairs)]
