"""Observation uncertainties (paper appendix A.2, Table "Summarization of Observation
Uncertainties").

Two paths compute the same corruption:

* ``p(image, step=t, camera="agentview")``: one camera frame, uint8 (H, W, C) on the
  0..255 scale, returns uint8 of the same shape. Draws come from a generator keyed by
  (episode seed, step, camera), so every camera gets its own corruption and step t's
  draw does not depend on which steps were asked for before.
* ``p.torch(images, generator=g)``: a float batch (B, C, H, W) in [0, 1] (or (C, H, W)),
  pure torch ops (gradients flow to the images), with per-sample draws from the torch
  Generator ``g``: for training augmentation and UCB arms. Same distributions as the
  uint8 path on the 0..1 scale; rounding to uint8 is the only difference.

Both are ``sample_params`` (or ``sample_params_torch``) then ``apply`` (``apply_torch``):
the drawn parameters can be logged or replayed.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from .base import Perturbation, _require, register


def _as_image(image: Any, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.dtype != np.uint8:
        raise ValueError(f"{name}: expected a uint8 image of shape (H, W, C), "
                         f"got dtype {img.dtype} shape {img.shape}")
    return img


def _to_uint8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def _torch():
    import torch

    return torch


class ObservationPerturbation(Perturbation):
    """Base of the observation perturbations (uint8 path and batched torch path)."""

    per: ClassVar[str] = "step"

    # ---- uint8 path -------------------------------------------------------------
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
        raise NotImplementedError

    def __call__(self, image: Any, step: int = 0, camera: str = "agentview") -> np.ndarray:
        img = _as_image(image, self.name)
        return self.apply(img, self.sample_params(step, img.shape, camera))

    # ---- batched torch path -----------------------------------------------------
    def sample_params_torch(self, batch: int, height: int, width: int, channels: int = 3,
                            generator=None, device=None) -> dict[str, Any]:
        """Per-sample draws for a (batch, channels, height, width) batch."""
        return {}

    def apply_torch(self, images, params: dict[str, Any]):
        """Apply drawn ``params`` to float images (B, C, H, W) in [0, 1]."""
        raise NotImplementedError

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

    def _check(self):
        _require(self.sigma >= 0, f"{self.name}: sigma must be >= 0, got {self.sigma}")

    def _sample(self, rng, shape):
        return {"noise": rng.normal(0.0, self.sigma, size=shape).astype(np.float32)}

    def apply(self, image, params):
        return _to_uint8(image.astype(np.float32) + params["noise"])

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        noise = _trandn((batch, channels, height, width), generator, device)
        return {"noise": noise * (self.sigma / 255.0)}

    def apply_torch(self, images, params):
        return (images + params["noise"].to(images.dtype)).clamp(0.0, 1.0)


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

    def apply(self, image, params):
        out = image.copy()
        value = np.where(params["white"], 255, 0).astype(np.uint8)
        out[params["mask"]] = value[params["mask"]][:, None]
        return out

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        xi = _trand((batch, 1, height, width), generator, device)
        zeta = _trand((batch, 1, height, width), generator, device)
        return {"mask": xi < self.p, "white": zeta < 0.5}

    def apply_torch(self, images, params):
        torch = _torch()
        value = params["white"].to(images.dtype)
        return torch.where(params["mask"], value, images)


def gaussian_kernel1d(sigma: float, kernel_size: int) -> np.ndarray:
    """The normalised 1-d Gaussian ``exp(-u^2 / 2 sigma^2)``, u in [-k, k]."""
    k = (kernel_size - 1) // 2
    if sigma <= 0 or k == 0:
        return np.ones(1)
    u = np.arange(-k, k + 1, dtype=np.float64)
    g = np.exp(-(u ** 2) / (2.0 * sigma ** 2))
    return g / g.sum()


@register("observation/motion_blur")
class GaussianBlur(ObservationPerturbation):
    r"""Motion blur, implemented as the paper defines it, a Gaussian blur:
    ``\hat o_t[i,j] = sum_{u,v=-k..k} G_sigma(u,v) o_t[i-u, j-v]``,
    ``G_sigma(u,v) = exp(-(u^2+v^2) / 2 sigma^2) / (2 pi sigma^2)``, K = 5 (k = 2), sigma = 1.

    Deterministic (nothing is drawn). Two choices the paper leaves open: the truncated
    kernel is renormalised to sum to 1 (the 5x5 truncation of G_1 sums to 0.975, which
    would darken the image by 2.5%; cv2/torchvision normalise too), and borders are
    reflected (torchvision's ``gaussian_blur`` padding).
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

    def kernel1d(self) -> np.ndarray:
        return gaussian_kernel1d(self.sigma, int(self.kernel_size))

    def apply(self, image, params):
        g = self.kernel1d()
        k = len(g) // 2
        if k == 0:
            return image.copy()
        h, w = image.shape[:2]
        _require(h > k and w > k, f"{self.name}: image {h}x{w} too small for kernel {len(g)}")
        x = np.pad(image.astype(np.float64), ((k, k), (k, k), (0, 0)), mode="reflect")
        rows = sum(g[u] * x[u:u + h] for u in range(len(g)))  # along H
        out = sum(g[v] * rows[:, v:v + w] for v in range(len(g)))  # along W
        return _to_uint8(out)

    def apply_torch(self, images, params):
        torch = _torch()
        g = self.kernel1d()
        k = len(g) // 2
        if k == 0:
            return images.clone()
        c = images.shape[1]
        g1 = torch.as_tensor(g, dtype=images.dtype, device=images.device)
        kernel = (g1[:, None] * g1[None, :]).expand(c, 1, len(g), len(g))
        x = torch.nn.functional.pad(images, (k, k, k, k), mode="reflect")
        return torch.nn.functional.conv2d(x, kernel, groups=c)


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
    self) as ``degenerate + f (image - degenerate)``, clipped. Both paths re-implement
    PIL's blends (the uint8 path rounds where PIL truncates, which would bias each stage
    by -0.5; the torch path is torchvision's ``adjust_*``). The paper's formula names
    three maps and its text four adjustments; DESIGN.md lists four: all four are applied.
    Drawn afresh every step (``per_episode=True``: once per episode and camera).
    """

    max_factor: float = 0.4  # appendix A.2: "maximum perturbation factor was set to 0.4"
    per_episode: bool = False  # the paper is silent; per step like torchvision's jitter
    level_param: ClassVar[str] = "max_factor"

    FACTORS: ClassVar[tuple[str, ...]] = ("brightness", "contrast", "saturation", "sharpness")

    @classmethod
    def level_to_params(cls, level):
        return {"max_factor": level}

    def _check(self):
        _require(0 <= self.max_factor <= 1,
                 f"{self.name}: max_factor must be in [0, 1], got {self.max_factor}")

    def _sample(self, rng, shape):
        f = rng.uniform(1.0 - self.max_factor, 1.0 + self.max_factor, size=4)
        return dict(zip(self.FACTORS, (float(v) for v in f), strict=True))

    def apply(self, image, params):
        _require(image.shape[2] == 3, f"{self.name}: needs an RGB image, got {image.shape}")
        x = image.astype(np.float64)

        def gray(v):  # PIL's convert("L"): ITU-R 601-2 luma, rounded to uint8
            return np.rint(v @ np.array([0.299, 0.587, 0.114]))[..., None]

        def blend(degenerate, v, f):  # PIL's Image.blend(degenerate, v, f), rounded
            return np.clip(np.rint(degenerate + f * (v - degenerate)), 0, 255)

        x = blend(0.0, x, params["brightness"])
        x = blend(np.floor(gray(x).mean() + 0.5), x, params["contrast"])
        x = blend(gray(x), x, params["saturation"])
        smooth = x.copy()  # PIL's ImageFilter.SMOOTH; the one-pixel border is kept
        h, w = x.shape[:2]
        if h > 2 and w > 2:
            smooth[1:-1, 1:-1] = np.rint(sum(_SMOOTH[u, v] * x[u:h - 2 + u, v:w - 2 + v]
                                             for u in range(3) for v in range(3)))
        x = blend(smooth, x, params["sharpness"])
        return x.astype(np.uint8)

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        u = _trand((batch, 4), generator, device)
        f = 1.0 - self.max_factor + 2.0 * self.max_factor * u
        return dict(zip(self.FACTORS, f.unbind(1), strict=True))

    def apply_torch(self, images, params):
        torch = _torch()
        _require(images.shape[1] == 3, f"{self.name}: needs RGB images, got {images.shape}")

        def fac(name):
            return torch.as_tensor(params[name], dtype=images.dtype,
                                   device=images.device).reshape(-1, 1, 1, 1)

        def gray(x):  # ITU-R 601-2 luma, as PIL's convert("L")
            return (0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3])

        def blend(degenerate, x, f):
            return (degenerate + f * (x - degenerate)).clamp(0.0, 1.0)

        x = (images * fac("brightness")).clamp(0.0, 1.0)
        x = blend(gray(x).mean(dim=(2, 3), keepdim=True), x, fac("contrast"))
        x = blend(gray(x), x, fac("saturation"))
        # sharpness: blend with PIL's SMOOTH-filtered image; borders stay as they are
        c = x.shape[1]
        kernel = torch.as_tensor(_SMOOTH, dtype=x.dtype, device=x.device).expand(c, 1, 3, 3)
        smooth = torch.nn.functional.conv2d(x, kernel, groups=c)
        degenerate = x.clone()
        degenerate[:, :, 1:-1, 1:-1] = smooth
        return blend(degenerate, x, fac("sharpness"))


# ---------------------------------------------------------------------------------------
def _sample_bilinear(image: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Bilinear sampling of ``image`` (H, W, C) at pixel coords (xs, ys); zeros outside.

    Pixel (i, j) has its centre at (x=j, y=i): the convention of torch's
    ``grid_sample(align_corners=False, padding_mode="zeros")``.
    """
    h, w = image.shape[:2]
    img = image.astype(np.float64)
    x0, y0 = np.floor(xs).astype(np.int64), np.floor(ys).astype(np.int64)
    wx, wy = xs - x0, ys - y0
    out = np.zeros(xs.shape + image.shape[2:], dtype=np.float64)
    for dy, fy in ((0, 1.0 - wy), (1, wy)):
        for dx, fx in ((0, 1.0 - wx), (1, wx)):
            xi, yi = x0 + dx, y0 + dy
            valid = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            vals = img[np.clip(yi, 0, h - 1), np.clip(xi, 0, w - 1)]
            out += (fx * fy * valid)[..., None] * vals
    return out


def _rotate_np(image: np.ndarray, angle_deg: float) -> np.ndarray:
    h, w = image.shape[:2]
    th = math.radians(angle_deg)
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    yo, xo = np.meshgrid(np.arange(h) - cy, np.arange(w) - cx, indexing="ij")
    xs = math.cos(th) * xo - math.sin(th) * yo + cx
    ys = math.sin(th) * xo + math.cos(th) * yo + cy
    return _to_uint8(_sample_bilinear(image, xs, ys))


def _affine_torch(images, cos, sin, tx, ty):
    """Warp a batch: source(x) = R x - t about the centre, in pixels; zeros outside.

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

    def apply(self, image, params):
        if params["angle_deg"] == 0.0:
            return image.copy()
        return _rotate_np(image, params["angle_deg"])

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        u = _trand((batch,), generator, device)
        return {"angle_deg": (2.0 * u - 1.0) * self.max_deg}

    def apply_torch(self, images, params):
        torch = _torch()
        th = torch.as_tensor(params["angle_deg"], dtype=images.dtype,
                             device=images.device).reshape(-1) * (math.pi / 180.0)
        zero = torch.zeros_like(th)
        return _affine_torch(images, torch.cos(th), torch.sin(th), zero, zero)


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

    def apply(self, image, params):
        h, w = image.shape[:2]
        di, dj = params["di"], params["dj"]
        out = np.zeros_like(image)
        if abs(di) >= h or abs(dj) >= w:
            return out
        out[max(di, 0):h + min(di, 0), max(dj, 0):w + min(dj, 0)] = \
            image[max(-di, 0):h + min(-di, 0), max(-dj, 0):w + min(-dj, 0)]
        return out

    def sample_params_torch(self, batch, height, width, channels=3, generator=None,
                            device=None):
        u = _trand((batch, 2), generator, device)
        di = _torch().round((2.0 * u[:, 0] - 1.0) * self.max_frac * height)
        dj = _torch().round((2.0 * u[:, 1] - 1.0) * self.max_frac * width)
        return {"di": di, "dj": dj}

    def apply_torch(self, images, params):
        torch = _torch()
        kw = dict(dtype=images.dtype, device=images.device)
        di = torch.as_tensor(params["di"], **kw).reshape(-1)
        dj = torch.as_tensor(params["dj"], **kw).reshape(-1)
        one, zero = torch.ones_like(di), torch.zeros_like(di)
        return _affine_torch(images, one, zero, dj, di)
