"""Observation uncertainties (paper appendix A.2, Table "Summarization of Observation
Uncertainties").

Each perturbation is written once, as a batched torch function ``apply_torch(images,
params)`` on float images (B, C, H, W) whose white is ``peak``. It is used two ways:

* ``p.torch(images, generator=g)``: a float batch in [0, 1] (or one (C, H, W) image),
  with per-sample draws from the torch Generator ``g`` (``sample_params_torch``);
  gradients flow to the images. For training augmentation and UCB arms.
* ``p(image, step=t, camera="agentview")``: one uint8 (H, W, C) camera frame, returns
  uint8 of the same shape. A thin adapter: the draws come from a numpy generator keyed by
  (episode seed, step, camera) (``sample_params``), so every camera gets its own
  corruption and step t's draw does not depend on which steps were asked for before;
  ``apply`` runs ``apply_torch`` on the 0..255 scale with ``quantize=True`` (intermediate
  images held at whole levels, as a uint8 image is) and rounds the result.

The two samplers draw from the same distributions (one on the 0..255 scale, one on
0..1); the drawn parameters can be logged or replayed.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from .base import Perturbation, _require, register


def _torch():
    """torch, imported on first use: the registry and the other modalities do not need it
    (importing torch takes seconds)."""
    import torch

    return torch


def _as_image(image: Any, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.dtype != np.uint8:
        raise ValueError(f"{name}: expected a uint8 image of shape (H, W, C), "
                         f"got dtype {img.dtype} shape {img.shape}")
    return img


def _batch_of_one(params: dict[str, Any]) -> dict[str, Any]:
    """Draws for one uint8 frame as a batch of one: (H, W, C) arrays become (1, C, H, W),
    (H, W) masks (1, 1, H, W), numbers shape (1,)."""
    torch = _torch()
    out = {}
    for key, value in params.items():
        v = np.asarray(value)
        if v.ndim == 0:
            out[key] = torch.tensor([v.item()], dtype=torch.float64)
        elif v.ndim == 2:
            out[key] = torch.from_numpy(np.array(v))[None, None]
        elif v.ndim == 3:
            out[key] = torch.from_numpy(np.array(v)).permute(2, 0, 1)[None]
        else:
            raise ValueError(f"cannot batch parameter {key!r} of shape {v.shape}")
    return out


class ObservationPerturbation(Perturbation):
    """Base of the observation perturbations: one torch implementation, two entry points."""

    per: ClassVar[str] = "step"
    #: float type the uint8 path computes in (the drawn pixel noise is float32)
    uint8_dtype: ClassVar[str] = "float64"

    # ---- the implementation -----------------------------------------------------
    def apply_torch(self, images, params: dict[str, Any], peak: float = 1.0,
                    quantize: bool = False):
        """Apply drawn ``params`` to float images (B, C, H, W) on the 0..``peak`` scale.

        ``quantize``: round every intermediate image to whole levels, as a stored uint8
        image is (only color jitter has intermediate images).
        """
        raise NotImplementedError

    # ---- uint8 frames (episodes) ------------------------------------------------
    def _draw_rng(self, step: int, camera: str) -> np.random.Generator:
        if getattr(self, "per_episode", False):
            return self.rng("episode", "camera", camera)
        return self.rng("step", step, "camera", camera)

    def sample_params(self, step: int, shape: tuple[int, ...], camera: str = "agentview"
                      ) -> dict[str, Any]:
        """The draws for frame ``step`` of ``camera``, an image of ``shape`` (H, W, C)."""
        return self._sample(self._draw_rng(step, camera), tuple(shape))

    def _sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> dict[str, Any]:
        return {}

    def apply(self, image: np.ndarray, params: dict[str, Any]) -> np.ndarray:
        """Apply drawn ``params`` to a uint8 (H, W, C) image; returns a new uint8 image."""
        torch = _torch()
        img = _as_image(image, self.name)
        # a copy: frames may be read-only or flipped (negative strides), which torch refuses
        x = torch.from_numpy(np.array(img)).permute(2, 0, 1)[None]
        out = self.apply_torch(x.to(getattr(torch, self.uint8_dtype)), _batch_of_one(params),
                               peak=255.0, quantize=True)
        out = out[0].round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0)
        return np.ascontiguousarray(out.numpy())

    def __call__(self, image: Any, step: int = 0, camera: str = "agentview") -> np.ndarray:
        img = _as_image(image, self.name)
        return self.apply(img, self.sample_params(step, img.shape, camera))

    # ---- float batches (training) -----------------------------------------------
    def sample_params_torch(self, batch: int, height: int, width: int, channels: int = 3,
                            generator=None, device=None) -> dict[str, Any]:
        """Per-sample draws for a (batch, channels, height, width) batch in [0, 1]."""
        return {}

    def torch(self, images, generator=None):
        """Corrupt a float batch (B, C, H, W) (or one (C, H, W) image) in [0, 1].

        Every sample gets its own draw from ``generator`` (torch's default generator when
        None). Pure torch ops: gradients flow to ``images``.
        """
        squeeze = images.dim() == 3
        x = images.unsqueeze(0) if squeeze else images
        if x.dim() != 4 or not x.is_floating_point():
            raise ValueError(f"{self.name}: expected float images (B, C, H, W), "
                             f"got {tuple(images.shape)} {images.dtype}")
        b, c, h, w = x.shape
        params = self.sample_params_torch(b, h, w, c, generator=generator, device=x.device)
        out = self.apply_torch(x, params)
        return out.squeeze(0) if squeeze else out


def _trand(shape, generator, device):
    """torch.rand on the generator's device, moved to ``device``."""
    torch = _torch()
    gdev = generator.device if generator is not None else device
    return torch.rand(shape, generator=generator, device=gdev).to(device)


def _trandn(shape, generator, device):
    torch = _torch()
    gdev = generator.device if generator is not None else device
    return torch.randn(shape, generator=generator, device=gdev).to(device)


def _per_sample(images, value):
    """A per-sample number (B,) (or one for all) as (B, 1, 1, 1) in the images' type."""
    return _torch().as_tensor(value, dtype=images.dtype, device=images.device).reshape(-1, 1, 1, 1)


# ---------------------------------------------------------------------------------------
@register("observation/gaussian")
class GaussianPixelNoise(ObservationPerturbation):
    r"""Gaussian noise: ``\hat o_t = clip(o_t + eps, 0, 255),  eps ~ N(0, sigma^2 I_HWC)``,
    sigma = 70 (on the 0..255 scale; 70/255 on the torch path's 0..1 scale).

    Drawn afresh every step, independently per pixel and channel.

    Example:
        >>> import numpy as np
        >>> from robustvla import perturbations as P
        >>> p = P.make("observation/gaussian").reset(seed=0)
        >>> img = np.full((64, 64, 3), 128, np.uint8)
        >>> out = p(img, step=0, camera="agentview")
        >>> out.dtype, out.shape, bool(60 < out.astype(float).std() < 75)
        (dtype('uint8'), (64, 64, 3), True)
    """

    sigma: float = 70.0  # appendix A.2: "the noise standard deviation sigma was set to 70"
    level_param: ClassVar[str] = "sigma"
    level_scale: ClassVar[float] = 255.0
    uint8_dtype: ClassVar[str] = "float32"

    def _check(self):
        _require(self.sigma >= 0, f"{self.name}: sigma must be >= 0, got {self.sigma}")

    def _sample(self, rng, shape):
        return {"noise": rng.normal(0.0, self.sigma, size=shape).astype(np.float32)}

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        noise = _trandn((batch, channels, height, width), generator, device)
        return {"noise": noise * (self.sigma / 255.0)}

    def apply_torch(self, images, params, peak=1.0, quantize=False):
        return (images + params["noise"].to(images.dtype)).clamp(0.0, peak)


@register("observation/dead_pixel")
class DeadPixels(ObservationPerturbation):
    r"""Dead pixels: pixel (i, j) becomes 255 if ``xi_ij < p and zeta_ij < 0.5``, 0 if
    ``xi_ij < p and zeta_ij >= 0.5``, else stays; ``xi, zeta ~ U(0, 1)``, p = 0.1.

    Whole pixels (all channels together) die, as the formula indexes pixels (i, j).
    Drawn afresh every step.
    """

    p: float = 0.1  # appendix A.2: "the corruption probability p was set to 0.1"
    level_param: ClassVar[str] = "p"

    def _check(self):
        _require(0 <= self.p <= 1, f"{self.name}: p must be in [0, 1], got {self.p}")

    def _sample(self, rng, shape):
        h, w = shape[:2]
        xi, zeta = rng.random((h, w)), rng.random((h, w))
        return {"mask": xi < self.p, "white": zeta < 0.5}

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        xi = _trand((batch, 1, height, width), generator, device)
        zeta = _trand((batch, 1, height, width), generator, device)
        return {"mask": xi < self.p, "white": zeta < 0.5}

    def apply_torch(self, images, params, peak=1.0, quantize=False):
        value = params["white"].to(images.dtype) * peak
        return _torch().where(params["mask"], value, images)


@register("observation/motion_blur")
class GaussianBlur(ObservationPerturbation):
    r"""Motion blur, implemented as the paper defines it, a Gaussian blur:
    ``\hat o_t[i,j] = sum_{u,v=-k..k} G_sigma(u,v) o_t[i-u, j-v]``,
    ``G_sigma(u,v) = exp(-(u^2+v^2) / 2 sigma^2) / (2 pi sigma^2)``, K = 5 (k = 2), sigma = 1.

    Deterministic (nothing is drawn). torchvision's ``gaussian_blur``, which makes the
    two choices the paper leaves open: the truncated kernel is renormalised to sum to 1
    (the 5x5 truncation of G_1 sums to 0.975, which would darken the image by 2.5%), and
    borders are reflected.
    """

    sigma: float = 1.0  # appendix A.2: "we set sigma = 1"
    kernel_size: int = 5  # appendix A.2: "and K = 5"
    level_param: ClassVar[str] = "sigma"
    per: ClassVar[str] = "none"

    @classmethod
    def level_to_params(cls, level):
        sigma = 5.0 * level
        return {"sigma": sigma, "kernel_size": 2 * math.ceil(2.0 * sigma) + 1}

    def _check(self):
        _require(self.sigma >= 0, f"{self.name}: sigma must be >= 0, got {self.sigma}")
        _require(int(self.kernel_size) == self.kernel_size and self.kernel_size >= 1
                 and self.kernel_size % 2 == 1,
                 f"{self.name}: kernel_size must be a positive odd integer, "
                 f"got {self.kernel_size}")

    def sample_params(self, step=0, shape=(), camera="agentview"):
        return {}  # deterministic: nothing to draw, no seed needed

    def apply_torch(self, images, params, peak=1.0, quantize=False):
        # torchvision costs seconds to import; only the blur uses it
        from torchvision.transforms.v2.functional import gaussian_blur

        size = int(self.kernel_size)
        k = size // 2
        if self.sigma <= 0 or k == 0:
            return images.clone()
        h, w = images.shape[-2:]
        _require(h > k and w > k, f"{self.name}: image {h}x{w} too small for kernel {size}")
        return gaussian_blur(images, [size, size], [float(self.sigma)] * 2)


# ---------------------------------------------------------------------------------------
_SMOOTH = np.array([[1, 1, 1], [1, 5, 1], [1, 1, 1]], dtype=np.float64) / 13.0  # PIL SMOOTH


@register("observation/color_jitter")
class ColorJitter(ObservationPerturbation):
    r"""Color jitter: ``\hat o_t = S_alpha o C_beta o B_delta(o_t)`` with brightness,
    contrast, saturation and sharpness factors each ``~ U(1 - m, 1 + m)``, max factor
    m = 0.4.

    The factors are the ``PIL.ImageEnhance`` ones (Brightness, Contrast, Color,
    Sharpness; factor 1 is the identity), applied in that order: each blends the image
    with a degenerate one (black; its mean grey; its grey-scale; its SMOOTH-filtered
    self, one-pixel border kept) as ``degenerate + f (image - degenerate)``, clipped, as
    torchvision's ``adjust_*`` do, with a factor per sample. On uint8 frames every stage
    is rounded to whole levels (PIL truncates, which would bias each stage by -0.5). The
    paper's formula names three maps and its text four adjustments: all four are applied.
    Drawn afresh every step (``per_episode=True``: once per episode and camera).
    """

    max_factor: float = 0.4  # appendix A.2: "maximum perturbation factor was set to 0.4"
    per_episode: bool = False  # the paper is silent; per step like torchvision's jitter
    level_param: ClassVar[str] = "max_factor"
    # 2: the grey level is exact on whole levels, so a luma of exactly k + 0.5 rounds to
    # even on every machine (version 1's float weights left it to the BLAS kernel)
    version: ClassVar[int] = 2

    FACTORS: ClassVar[tuple[str, ...]] = ("brightness", "contrast", "saturation", "sharpness")

    def _check(self):
        _require(0 <= self.max_factor <= 1,
                 f"{self.name}: max_factor must be in [0, 1], got {self.max_factor}")

    def _sample(self, rng, shape):
        f = rng.uniform(1.0 - self.max_factor, 1.0 + self.max_factor, size=4)
        return dict(zip(self.FACTORS, (float(v) for v in f), strict=True))

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        u = _trand((batch, 4), generator, device)
        f = 1.0 - self.max_factor + 2.0 * self.max_factor * u
        return dict(zip(self.FACTORS, f.unbind(1), strict=True))

    def apply_torch(self, images, params, peak=1.0, quantize=False):
        torch = _torch()
        _require(images.shape[1] == 3, f"{self.name}: needs RGB images, got {images.shape}")

        def level(x):  # a stored uint8 image holds whole levels
            return torch.round(x) if quantize else x

        def gray(x):  # ITU-R 601-2 luma, PIL's convert("L"); integer weights: exact on levels
            return level((299 * x[:, 0:1] + 587 * x[:, 1:2] + 114 * x[:, 2:3]) / 1000)

        def blend(degenerate, x, factor):
            f = _per_sample(x, params[factor])
            return level(degenerate + f * (x - degenerate)).clamp(0.0, peak)

        x = blend(0.0, images, "brightness")
        mean = gray(x).mean(dim=(2, 3), keepdim=True)
        x = blend(torch.floor(mean + 0.5) if quantize else mean, x, "contrast")  # PIL: int(m + .5)
        x = blend(gray(x), x, "saturation")
        degenerate = x.clone()
        if x.shape[2] > 2 and x.shape[3] > 2:
            kernel = torch.as_tensor(_SMOOTH, dtype=x.dtype, device=x.device).expand(3, 1, 3, 3)
            degenerate[:, :, 1:-1, 1:-1] = level(torch.nn.functional.conv2d(x, kernel, groups=3))
        return blend(degenerate, x, "sharpness")


# ---------------------------------------------------------------------------------------
def _affine(images, cos, sin, tx, ty):
    """Warp a batch: source(x) = R x - t about the centre, in pixels; bilinear, zeros
    outside (``grid_sample``; pixel (i, j) has its centre at (x=j, y=i)).

    ``cos``, ``sin`` (B,) define R = [[cos, -sin], [sin, cos]] acting on (x right, y
    down) pixel offsets from the centre; ``tx``, ``ty`` (B,) are shifts in pixels.
    """
    torch = _torch()
    b, _, h, w = images.shape
    theta = torch.zeros(b, 2, 3, dtype=images.dtype, device=images.device)
    theta[:, 0, 0] = cos
    theta[:, 0, 1] = -sin * (h / w)
    theta[:, 0, 2] = -2.0 * tx / w
    theta[:, 1, 0] = sin * (w / h)
    theta[:, 1, 1] = cos
    theta[:, 1, 2] = -2.0 * ty / h
    grid = torch.nn.functional.affine_grid(theta, list(images.shape), align_corners=False)
    return torch.nn.functional.grid_sample(images, grid, mode="bilinear",
                                           padding_mode="zeros", align_corners=False)


@register("observation/rotation")
class ImageRotation(ObservationPerturbation):
    r"""Image rotation about the centre: ``\hat o_t[i,j] = o_t[R_theta^{-1}(i,j)]``,
    ``theta ~ U(-sigma_theta, sigma_theta)``, sigma_theta = 20 degrees.

    Positive angles turn the picture counter-clockwise on screen; bilinear interpolation;
    uncovered corners are black. Drawn afresh every step (``per_episode=True``: once per
    episode and camera); the paper does not say which.
    """

    max_deg: float = 20.0  # appendix A.2: "sigma_theta was set to 20 degrees"
    per_episode: bool = False
    level_param: ClassVar[str] = "max_deg"
    level_scale: ClassVar[float] = 180.0

    def _check(self):
        _require(0 <= self.max_deg <= 180,
                 f"{self.name}: max_deg must be in [0, 180], got {self.max_deg}")

    def _sample(self, rng, shape):
        return {"angle_deg": float(rng.uniform(-self.max_deg, self.max_deg))}

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        u = _trand((batch,), generator, device)
        return {"angle_deg": (2.0 * u - 1.0) * self.max_deg}

    def apply_torch(self, images, params, peak=1.0, quantize=False):
        torch = _torch()
        th = _per_sample(images, params["angle_deg"]).reshape(-1) * (math.pi / 180.0)
        zero = torch.zeros_like(th)
        return _affine(images, torch.cos(th), torch.sin(th), zero, zero)


@register("observation/shift")
class ImageShift(ObservationPerturbation):
    r"""Image shift: ``\hat o_t[i,j] = o_t[i - di, j - dj]``,
    ``di ~ U(-D H, D H)``, ``dj ~ U(-D W, D W)``, D = 0.15.

    The offsets are rounded to whole pixels (the formula indexes pixels); the uncovered
    border is black. Drawn afresh every step (``per_episode=True``: once per episode and
    camera); the paper does not say which.
    """

    max_frac: float = 0.15  # appendix A.2: "Delta_shift was set to 0.15"
    per_episode: bool = False
    level_param: ClassVar[str] = "max_frac"

    def _check(self):
        _require(0 <= self.max_frac <= 1,
                 f"{self.name}: max_frac must be in [0, 1], got {self.max_frac}")

    def _sample(self, rng, shape):
        h, w = shape[:2]
        di = rng.uniform(-self.max_frac * h, self.max_frac * h)
        dj = rng.uniform(-self.max_frac * w, self.max_frac * w)
        return {"di": int(np.rint(di)), "dj": int(np.rint(dj))}

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        u = _trand((batch, 2), generator, device)
        di = _torch().round((2.0 * u[:, 0] - 1.0) * self.max_frac * height)
        dj = _torch().round((2.0 * u[:, 1] - 1.0) * self.max_frac * width)
        return {"di": di, "dj": dj}

    def apply_torch(self, images, params, peak=1.0, quantize=False):
        torch = _torch()
        di = _per_sample(images, params["di"]).reshape(-1)
        dj = _per_sample(images, params["dj"]).reshape(-1)
        return _affine(images, torch.ones_like(di), torch.zeros_like(di), dj, di)
