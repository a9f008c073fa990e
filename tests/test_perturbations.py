"""The perturbation registry: each random perturbation against its appendix-A formula,
seeding (same seed same output, keyed by step and camera), the image perturbations'
torch implementation on uint8 frames and on float batches, the unified level,
instruction variants, and errors."""

from __future__ import annotations

import json
import math
import re
import warnings

import numpy as np
import pytest
import torch

from robustvla import perturbations as P
from robustvla.perturbations import _vocab
from robustvla.perturbations.libero_instructions import LIBERO_INSTRUCTIONS, all_instructions
from conftest import edit_distance

ACTION = P.names("action")
OBSERVATION = P.names("observation")
RANDOM_OBSERVATION = [n for n in OBSERVATION if n != "observation/motion_blur"]
INSTRUCTION = P.names("instruction")
PAPER_INSTRUCTION = ("pick up the black bowl between the plate and the ramekin and place "
                     "it on the plate")


def texture(h=64, w=64, seed=0):
    return (np.random.default_rng(seed).random((h, w, 3)) * 255).astype(np.uint8)


def ramp(h=64, w=64):
    """A smooth image whose pixels differ everywhere: geometric changes show as distance."""
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([255 * x / (w - 1), 255 * y / (h - 1), 255 * (x + y) / (h + w - 2)], -1)
    return np.rint(img).astype(np.uint8)


def to_torch(img):
    return torch.tensor(img).permute(2, 0, 1)[None].float() / 255.0


def to_uint8_float(x):
    return x[0].permute(1, 2, 0).detach().numpy() * 255.0


def action_noise(name, steps=3000, a=0.3, seed=0, **params):
    p = P.make(name, **params).reset(seed)
    base = np.full(7, a)
    return np.stack([p(base, step=t) for t in range(steps)]) - base


# ---------------------------------------------------------------------------------------
# registry
def test_names_are_the_papers_17_in_order():
    assert P.names() == [
        "action/uniform", "action/gaussian", "action/bias", "action/flip", "action/spike",
        "observation/gaussian", "observation/dead_pixel", "observation/motion_blur",
        "observation/color_jitter", "observation/rotation", "observation/shift",
        "environment/external_force", "environment/irrelevant_objects",
        "environment/lighting", "instruction/lexical", "instruction/syntactic",
        "instruction/adversarial"]
    assert len(P.names("environment")) == 3
    assert sorted(P.registry()) == sorted(P.names() + list(P.REAL_WORLD_NAMES))  # the 17 and the FR5 analogues


PAPER_DEFAULTS = {
    "action/uniform": {"sigma": 0.04},
    "action/gaussian": {"sigma": 0.3},
    "action/bias": {"sigma": 0.03},
    "action/flip": {"p": 0.05},
    "action/spike": {"p": 0.05, "sigma": 1.0},
    "observation/gaussian": {"sigma": 70.0},
    "observation/dead_pixel": {"p": 0.1},
    "observation/motion_blur": {"sigma": 1.0, "kernel_size": 5},
    "observation/color_jitter": {"max_factor": 0.4},
    "observation/rotation": {"max_deg": 20.0},
    "observation/shift": {"max_frac": 0.15},
    "environment/external_force": {"magnitude": 200.0, "direction": (1.0, 0.0, 0.0),
                                   "duration": 5, "duration_jitter": 2,
                                   "interval_min": 40, "interval_max": 50},
    "environment/irrelevant_objects": {"n": 3},
    "environment/lighting": {"gamma_k": 1.0, "gamma_theta": 1.0,
                             "azimuth_span": 2 * math.pi, "elevation_deg": 45.0, "every": 3},
}


@pytest.mark.parametrize("name", list(PAPER_DEFAULTS))
def test_defaults_are_the_papers(name):
    p = P.make(name)
    assert p.name == name and p.modality == name.split("/")[0]
    for k, v in PAPER_DEFAULTS[name].items():
        assert p.params[k] == pytest.approx(v), k


def test_unknown_name_lists_valid_choices():
    with pytest.raises(ValueError, match="action/uniform.*instruction/adversarial"):
        P.make("action/unifrom")
    with pytest.raises(ValueError, match="observation"):
        P.names("vision")


def test_unknown_param_lists_valid_parameters():
    with pytest.raises(ValueError, match="sgima.*valid parameters: sigma"):
        P.make("action/uniform", sgima=0.1)
    with pytest.raises(ValueError, match="max_deg"):
        P.make("observation/rotation", angle=3)


@pytest.mark.parametrize("name,params", [
    ("action/gaussian", {"sigma": -1}), ("action/flip", {"p": 1.5}),
    ("observation/dead_pixel", {"p": -0.1}), ("observation/motion_blur", {"kernel_size": 4}),
    ("observation/rotation", {"max_deg": 270}), ("instruction/syntactic", {"n_ops": 9}),
    ("environment/external_force", {"direction": (0, 0, 0)}),
])
def test_bad_values_raise(name, params):
    with pytest.raises(ValueError):
        P.make(name, **params)


@pytest.mark.parametrize("level", [-0.1, 1.1, float("nan")])
def test_level_outside_unit_interval_raises(level):
    with pytest.raises(ValueError, match="level"):
        P.make("action/uniform", level=level)


def test_drawing_needs_reset_and_seed_must_be_non_negative():
    with pytest.raises(RuntimeError, match="reset"):
        P.make("action/uniform")(np.zeros(7), step=0)
    with pytest.raises(ValueError):
        P.make("action/uniform").reset(-1)


@pytest.mark.parametrize("name", P.names())
def test_describe_is_json_and_reports_parameters(name):
    p = P.make(name, level=0.5).reset(3)
    d = json.loads(json.dumps(p.describe()))
    assert d["name"] == name and d["level"] == 0.5 and d["seed"] == 3
    assert d["version"] == P.registry()[name].version
    assert set(d["params"]) == set(p.params)


# ---------------------------------------------------------------------------------------
# unified level
LEVEL_HALF = {  # main parameter at level 0.5, from the table in the package docstring
    "action/uniform": ("sigma", 1.0), "action/gaussian": ("sigma", 1.0),
    "action/bias": ("sigma", 1.0), "action/flip": ("p", 0.5), "action/spike": ("p", 0.5),
    "observation/gaussian": ("sigma", 127.5), "observation/dead_pixel": ("p", 0.5),
    "observation/motion_blur": ("sigma", 2.5), "observation/color_jitter": ("max_factor", 0.5),
    "observation/rotation": ("max_deg", 90.0), "observation/shift": ("max_frac", 0.5),
    "environment/external_force": ("magnitude", 200.0),
    "environment/irrelevant_objects": ("n", 2), "environment/lighting": ("gamma_theta", 1.0),
    "instruction/lexical": ("fraction", 0.5), "instruction/syntactic": ("n_ops", 3),
    "instruction/adversarial": ("n_ops", 3),
}


@pytest.mark.parametrize("name", P.names())
def test_level_sets_the_main_parameter(name):
    key, value = LEVEL_HALF[name]
    p = P.make(name, level=0.5)
    assert p.level_param == key and p.params[key] == pytest.approx(value)


def test_level_examples_from_the_paper():
    # Sec. 3: action noise 0.05 is 2.5% of the range; Fig. 3a observation levels 3.9%..35%
    assert P.make("action/gaussian", level=0.025).params["sigma"] == pytest.approx(0.05)
    assert P.make("observation/gaussian", level=0.039).params["sigma"] == pytest.approx(9.945)
    # the paper's defaults sit at the documented levels
    assert P.make("observation/motion_blur", level=0.2).params == {"sigma": 1.0,
                                                                   "kernel_size": 5}
    lit = P.make("environment/lighting", level=0.5).params
    assert (lit["gamma_k"], lit["gamma_theta"]) == (1.0, 1.0)
    assert lit["azimuth_span"] == pytest.approx(2 * math.pi)


def test_explicit_params_override_level():
    assert P.make("action/uniform", level=0.5, sigma=0.01).params["sigma"] == 0.01


def _distance(name, level, seeds=range(6)):
    """Mean distance of the perturbed output from the clean one at ``level``."""
    p = P.make(name, level=level)
    d = []
    for s in seeds:
        p.reset(s)
        if p.modality == "action":
            a = np.zeros(7)
            d += [np.abs(p(a, step=t) - a).mean() for t in range(200)]
        elif p.modality == "observation":
            img = ramp()
            d += [np.abs(p(img, step=t).astype(float) - img).mean() for t in range(8)]
        elif name == "environment/external_force":
            d += [np.linalg.norm(p.force_at(t)) for t in range(400)]
        elif name == "environment/irrelevant_objects":
            d.append(len(p.choose([f"obj{i}" for i in range(6)])))
        elif name == "environment/lighting":  # see the seeds below: one intensity per episode
            for t in range(0, 30, 3):
                i, direction = p.light_at(t)
                nominal = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4)])
                d.append(abs(i - 1.0) + math.acos(min(1.0, float(direction @ nominal))))
        else:
            for inst in all_instructions()[::4]:
                a, b = inst.lower().split(), p(inst).lower().split()
                d.append(edit_distance(a, b) / len(a))
    return float(np.mean(d))


@pytest.mark.parametrize("name", P.names())
def test_distance_from_clean_rises_with_level(name):
    seeds = range(400) if name == "environment/lighting" else range(6)
    d = [_distance(name, x, seeds) for x in (0.0, 0.25, 0.5, 1.0)]
    assert d[0] == 0.0, f"level 0 must be the identity, got distances {d}"
    assert all(a < b for a, b in zip(d, d[1:], strict=False)), d


@pytest.mark.parametrize("name", OBSERVATION)
def test_level_zero_is_identity_on_the_torch_path(name):
    x = torch.rand(2, 3, 32, 40)
    out = P.make(name, level=0.0).torch(x, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(out, x, atol=1e-5)


# ---------------------------------------------------------------------------------------
# action perturbations
def test_uniform_action_noise_matches_formula():
    eps = action_noise("action/uniform")
    s = 0.04
    assert np.abs(eps).max() <= s + 1e-12 and np.abs(eps).max() > 0.99 * s
    assert abs(eps.mean()) < 4 * s / math.sqrt(3 * eps.size)
    assert eps.var() == pytest.approx(s ** 2 / 3, rel=0.05)
    assert (np.abs(eps) > 0).all(axis=0).all()  # every dimension, gripper included


def test_gaussian_action_noise_matches_formula():
    eps = action_noise("action/gaussian")
    assert eps.std() == pytest.approx(0.3, rel=0.03)
    assert abs(eps.mean()) < 4 * 0.3 / math.sqrt(eps.size)
    assert (np.abs(eps) < 0.3).mean() == pytest.approx(0.6827, abs=0.015)
    assert np.abs(eps[:, 6]).mean() > 0.2  # the gripper too


def test_bias_is_plus_sigma_on_every_dimension():
    eps = action_noise("action/bias", steps=50)
    assert np.allclose(eps, 0.03)


def test_bias_random_sign_is_fixed_per_episode():
    offsets = []
    for seed in range(40):
        eps = action_noise("action/bias", steps=5, seed=seed, random_sign=True)
        assert np.allclose(eps, eps[0]) and np.allclose(np.abs(eps), 0.03)
        offsets.append(eps[0])
    share_positive = (np.array(offsets) > 0).mean()
    assert 0.4 < share_positive < 0.6


def test_flips_match_formula():
    out = action_noise("action/flip", steps=6000) + 0.3
    flipped = ~np.isclose(out, 0.3)
    n = flipped.size
    assert flipped.mean() == pytest.approx(0.05, abs=4 * math.sqrt(0.05 * 0.95 / n))
    assert set(np.unique(out[flipped])) == {-1.0, 1.0}
    assert (out[flipped] > 0).mean() == pytest.approx(0.5, abs=0.05)
    assert flipped[:, 6].mean() > 0.03  # gripper included


def test_spikes_match_formula():
    eps = action_noise("action/spike", steps=6000)
    spiked = eps != 0
    n = spiked.size
    assert spiked.mean() == pytest.approx(0.05, abs=4 * math.sqrt(0.05 * 0.95 / n))
    assert np.allclose(np.abs(eps[spiked]), 1.0)
    assert (eps[spiked] > 0).mean() == pytest.approx(0.5, abs=0.05)  # sign is random


def test_actions_are_not_clipped():
    a = np.full(7, 0.99)
    p = P.make("action/uniform").reset(0)
    assert max(p(a, step=t).max() for t in range(20)) > 1.0
    s = P.make("action/spike", p=1.0).reset(0)(a, step=0)
    assert np.abs(s).max() > 1.5


@pytest.mark.parametrize("name", ACTION)
def test_action_seeding(name):
    kw = {"random_sign": True} if name == "action/bias" else {}  # else bias draws nothing
    p, q = P.make(name, **kw), P.make(name, **kw)
    a = np.linspace(-0.5, 0.5, 7)
    seq = [p.reset(11)(a, step=t) for t in range(6)]
    assert np.array_equal(q.reset(11)(a, step=5), seq[5])  # keyed by step, not call count
    assert np.array_equal(q.reset(11)(a, step=5), seq[5])  # and repeatable
    if name in ("action/uniform", "action/gaussian"):
        assert not np.array_equal(seq[0], seq[1])  # drawn afresh every step
    if name in ("action/flip", "action/spike"):
        steps = [p(a, step=t) for t in range(100)]
        assert len({x.tobytes() for x in steps}) > 2
    many = [P.make(name, **q.params).reset(s)(a, step=t) for s in range(8) for t in range(40)]
    assert len({x.tobytes() for x in many}) > 1  # seeds differ
    chunk = p.reset(11)(np.stack([a] * 6), step=0)
    assert np.array_equal(chunk, np.stack(seq))  # a chunk is its steps one by one


@pytest.mark.parametrize("name", ACTION)
def test_action_shapes_dtypes_and_no_mutation(name):
    a = np.linspace(-0.5, 0.5, 7).astype(np.float32)
    keep = a.copy()
    out = P.make(name).reset(0)(a, step=2)
    assert out.shape == (7,) and out.dtype == np.float32 and out is not a
    assert np.array_equal(a, keep)
    with pytest.raises(ValueError):
        P.make(name).reset(0)(np.zeros((2, 2, 7)))


# ---------------------------------------------------------------------------------------
# observation perturbations: uint8 path
@pytest.mark.parametrize("name", OBSERVATION)
@pytest.mark.parametrize("hw", [(64, 64), (128, 128), (256, 256), (64, 96)])
def test_observation_shapes_dtypes(name, hw):
    img = texture(*hw)
    keep = img.copy()
    out = P.make(name).reset(0)(img, step=1, camera="agentview")
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.array_equal(img, keep)
    assert not np.array_equal(out, img)


@pytest.mark.parametrize("name", OBSERVATION)
def test_observation_takes_read_only_and_flipped_frames(name):
    img = texture(32, 40)
    view = img[::-1, ::-1]  # negative strides, as a frame turned by slicing
    view.flags.writeable = False
    p = P.make(name).reset(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = p(view, step=1)
    assert np.array_equal(out, p(np.ascontiguousarray(view), step=1))


@pytest.mark.parametrize("name", OBSERVATION)
def test_observation_rejects_non_uint8(name):
    with pytest.raises(ValueError, match="uint8"):
        P.make(name).reset(0)(np.zeros((8, 8, 3), np.float32))


def test_pixel_gaussian_noise_matches_formula():
    img = np.full((96, 96, 3), 128, np.uint8)
    p = P.make("observation/gaussian", sigma=20.0).reset(0)
    eps = np.stack([p(img, step=t).astype(float) - 128 for t in range(4)])
    assert eps.std() == pytest.approx(20.0, rel=0.03)
    assert abs(eps.mean()) < 0.3
    # paper sigma = 70: clip(o + eps, 0, 255) piles mass at both ends
    out = np.stack([P.make("observation/gaussian").reset(1)(img, step=t) for t in range(4)])
    phi = 0.5 * (1 + math.erf(-128 / 70 / math.sqrt(2)))
    assert (out == 0).mean() == pytest.approx(phi, abs=0.006)
    assert (out == 255).mean() == pytest.approx(0.5 * (1 - math.erf(127 / 70 / math.sqrt(2))),
                                                 abs=0.006)


def test_dead_pixels_match_formula():
    img = np.full((128, 128, 3), 100, np.uint8)
    p = P.make("observation/dead_pixel").reset(0)
    outs = np.stack([p(img, step=t) for t in range(4)])
    dead = (outs != 100).any(-1)
    assert dead.mean() == pytest.approx(0.1, abs=4 * math.sqrt(0.09 / dead.size))
    values = outs[dead]
    assert ((values == 0).all(-1) | (values == 255).all(-1)).all()  # whole pixels, 0 or 255
    assert (values[:, 0] == 255).mean() == pytest.approx(0.5, abs=0.03)
    assert (outs[~dead] == 100).all()


def test_blur_matches_the_gaussian_kernel():
    g = np.exp(-np.arange(-2, 3) ** 2 / 2.0)
    g2 = np.outer(g, g) / np.outer(g, g).sum()  # K = 5, sigma = 1, normalised
    img = np.zeros((65, 65, 3), np.uint8)
    img[32, 32] = 250
    out = P.make("observation/motion_blur")(img).astype(float)
    assert np.abs(out[30:35, 30:35, 0] - 250 * g2).max() <= 0.5
    assert out[:, :, 0].sum() == pytest.approx(250, abs=13)
    assert (np.delete(np.delete(out, range(30, 35), 0), range(30, 35), 1) == 0).all()
    flat = np.full((64, 64, 3), 77, np.uint8)
    assert np.array_equal(P.make("observation/motion_blur")(flat), flat)
    # deterministic: no seed needed, same result every step and camera
    p = P.make("observation/motion_blur")
    assert np.array_equal(p(img, step=0, camera="a"), p(img, step=9, camera="b"))


def test_color_jitter_factors_match_formula():
    p = P.make("observation/color_jitter").reset(0)
    f = np.array([[p.sample_params(t, (64, 64, 3))[k] for k in p.FACTORS] for t in range(3000)])
    assert f.min() >= 0.6 and f.max() <= 1.4
    assert np.allclose(f.mean(0), 1.0, atol=0.02)
    assert np.allclose(f.std(0), 0.8 / math.sqrt(12), rtol=0.05)
    assert np.abs(np.corrcoef(f.T) - np.eye(4)).max() < 0.08  # independent factors


def test_color_jitter_is_pil_image_enhance():
    from PIL import Image, ImageEnhance

    img = texture(48, 56)
    p = P.make("observation/color_jitter")
    enh = [ImageEnhance.Brightness, ImageEnhance.Contrast, ImageEnhance.Color,
           ImageEnhance.Sharpness]
    for i, key in enumerate(p.FACTORS):
        for f in (0.0, 0.6, 1.4):
            params = dict.fromkeys(p.FACTORS, 1.0) | {key: f}
            ref = np.asarray(enh[i](Image.fromarray(img)).enhance(f)).astype(int)
            diff = p.apply(img, params).astype(int) - ref
            assert np.abs(diff).max() <= 1, (key, f)  # PIL truncates where we round
    assert np.array_equal(p.apply(img, dict.fromkeys(p.FACTORS, 1.0)), img)
    grey = p.apply(img, dict.fromkeys(p.FACTORS, 1.0) | {"saturation": 0.0}).astype(int)
    assert np.abs(grey - grey[..., :1]).max() <= 1


def test_rotation_angles_and_geometry():
    p = P.make("observation/rotation").reset(0)
    ang = np.array([p.sample_params(t, (64, 64, 3))["angle_deg"] for t in range(3000)])
    assert ang.min() >= -20 and ang.max() <= 20
    assert abs(ang.mean()) < 0.6 and ang.std() == pytest.approx(20 / math.sqrt(3), rel=0.05)
    img = np.zeros((65, 65, 3), np.uint8)
    img[30:35, 50:55] = 200  # right of the centre
    up = p.apply(img, {"angle_deg": 90.0})
    assert up[10:15, 30:35].min() >= 199 and up[30:35, 50:55].max() == 0  # -> above
    full = np.full((64, 64, 3), 200, np.uint8)
    out = p.apply(full, {"angle_deg": 20.0})
    assert out[0, 0].max() == 0 and out[-1, -1].max() == 0  # uncovered corners black
    assert (out[24:40, 24:40] == 200).all()


def test_shift_offsets_and_geometry():
    h, w = 64, 96
    p = P.make("observation/shift").reset(0)
    d = np.array([[p.sample_params(t, (h, w, 3))[k] for k in ("di", "dj")] for t in range(3000)])
    assert np.abs(d[:, 0]).max() <= round(0.15 * h) and np.abs(d[:, 1]).max() <= round(0.15 * w)
    assert d[:, 0].std() == pytest.approx(0.15 * h / math.sqrt(3), rel=0.06)
    assert d[:, 1].std() == pytest.approx(0.15 * w / math.sqrt(3), rel=0.06)
    assert abs(d[:, 1].mean()) < 0.5
    img = texture(h, w)
    out = p.apply(img, {"di": 5, "dj": -7})
    assert np.array_equal(out[5:, :w - 7], img[:h - 5, 7:])  # o[i - di, j - dj]
    assert out[:5].max() == 0 and out[:, w - 7:].max() == 0  # uncovered border black


@pytest.mark.parametrize("name", RANDOM_OBSERVATION)
def test_observation_seeding_steps_and_cameras(name):
    img = texture(64, 64)
    p = P.make(name).reset(5)
    seq = [p(img, step=t, camera="agentview") for t in range(6)]
    fresh = P.make(name).reset(5)
    assert np.array_equal(fresh(img, step=5, camera="agentview"), seq[5])  # by step
    assert not np.array_equal(seq[0], seq[1])  # per-step draws
    assert not np.array_equal(p(img, step=5, camera="wrist"), seq[5])  # per camera
    assert not np.array_equal(P.make(name).reset(6)(img, step=5, camera="agentview"), seq[5])


@pytest.mark.parametrize("name", ["observation/color_jitter", "observation/rotation",
                                  "observation/shift"])
def test_per_episode_option_keeps_the_draw(name):
    p = P.make(name, per_episode=True).reset(2)
    img = texture()
    assert np.array_equal(p(img, step=0), p(img, step=17))
    assert not np.array_equal(p(img, step=0), p(img, step=0, camera="wrist"))


# ---------------------------------------------------------------------------------------
# observation perturbations: batched torch path
def _numpy_params_to_torch(params):
    out = {}
    for k, v in params.items():
        if isinstance(v, np.ndarray) and v.ndim == 3:
            out[k] = torch.tensor(v).permute(2, 0, 1)[None] / 255.0  # pixel noise
        elif isinstance(v, np.ndarray):
            out[k] = torch.tensor(v)[None, None]  # masks (H, W)
        else:
            out[k] = torch.tensor([v], dtype=torch.float32)
    return out


@pytest.mark.parametrize("name", OBSERVATION)
def test_float_images_get_the_corruption_of_uint8_frames(name):
    """The same draws on a float image in [0, 1] (training) and on its uint8 frame
    (episodes) give the same image up to uint8 rounding."""
    img = texture(64, 80)
    p = P.make(name).reset(3)
    params = p.sample_params(2, img.shape)
    ref = p.apply(img, params).astype(float)
    out = to_uint8_float(p.apply_torch(to_torch(img), _numpy_params_to_torch(params)))
    tol = 2.0 if name == "observation/color_jitter" else 0.51  # rounding to uint8
    assert np.abs(out - ref).max() <= tol
    assert abs((out - ref).mean()) < 0.1


@pytest.mark.parametrize("name", OBSERVATION)
def test_a_batch_applies_each_samples_own_draws(name):
    """``apply_torch`` on a batch with per-sample draws equals the frames one by one."""
    frames = [texture(40, 48, seed=s) for s in range(3)]
    p = P.make(name).reset(4)
    drawn = [p.sample_params(t, frames[0].shape, "agentview") for t in range(3)]
    batch = torch.stack([torch.tensor(f).permute(2, 0, 1) for f in frames]).double()
    params = {}
    for k in drawn[0]:
        v = [torch.as_tensor(np.asarray(d[k])) for d in drawn]
        v = [x.permute(2, 0, 1) if x.dim() == 3 else x[None] if x.dim() == 2 else x for x in v]
        params[k] = torch.stack(v)
    if name == "observation/gaussian":
        batch = batch.float()
    out = p.apply_torch(batch, params, peak=255.0, quantize=True).round().clamp(0, 255)
    for i, f in enumerate(frames):
        assert np.array_equal(out[i].permute(1, 2, 0).to(torch.uint8).numpy(),
                              p.apply(f, drawn[i])), i


@pytest.mark.parametrize("name", OBSERVATION)
def test_torch_path_shapes_range_and_gradients(name):
    x = torch.rand(4, 3, 64, 64, requires_grad=True)
    out = P.make(name).torch(x, generator=torch.Generator().manual_seed(0))
    assert out.shape == x.shape and out.dtype == x.dtype
    assert out.min() >= 0 and out.max() <= 1
    out.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    single = P.make(name).torch(torch.rand(3, 64, 64), generator=torch.Generator())
    assert single.shape == (3, 64, 64)


@pytest.mark.parametrize("name", RANDOM_OBSERVATION)
def test_torch_path_draws_per_sample_and_follows_the_generator(name):
    x = torch.rand(1, 3, 64, 64).expand(6, 3, 64, 64).contiguous()
    p = P.make(name)
    a = p.torch(x, generator=torch.Generator().manual_seed(1))
    b = p.torch(x, generator=torch.Generator().manual_seed(1))
    c = p.torch(x, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b) and not torch.equal(a, c)
    flat = a.reshape(6, -1)
    distinct = {tuple(flat[i, ::97].tolist()) for i in range(6)}
    assert len(distinct) >= 5  # integer shifts may coincide by chance; nothing else does
    params = p.sample_params_torch(6, 64, 64, generator=torch.Generator().manual_seed(1))
    for v in params.values():
        assert len({tuple(np.atleast_1d(v[i].numpy()).ravel()[:64]) for i in range(6)}) >= 5


def test_torch_noise_statistics_match_uint8_path():
    g = torch.Generator().manual_seed(0)
    x = torch.full((8, 3, 64, 64), 128 / 255.0)
    t_eps = (P.make("observation/gaussian", sigma=20.0).torch(x, generator=g) - x) * 255
    img = np.full((64, 64, 3), 128, np.uint8)
    p = P.make("observation/gaussian", sigma=20.0).reset(0)
    n_eps = np.stack([p(img, step=t).astype(float) - 128 for t in range(8)])
    assert float(t_eps.std()) == pytest.approx(float(n_eps.std()), rel=0.03)
    assert float(t_eps.std()) == pytest.approx(20.0, rel=0.03)
    # clipping at the paper's sigma = 70: the same mass piles at 0 on both paths
    t_out = P.make("observation/gaussian").torch(x, generator=g)
    n_out = np.stack([P.make("observation/gaussian").reset(1)(img, step=t) for t in range(8)])
    assert float((t_out == 0).float().mean()) == pytest.approx((n_out == 0).mean(), abs=0.006)
    # dead pixels: same rate and whole-pixel values
    t_dead = P.make("observation/dead_pixel").torch(x, generator=g)
    rate = float(((t_dead - x).abs() > 1e-6).any(1).float().mean())
    assert rate == pytest.approx(0.1, abs=0.006)
    assert set(torch.unique(t_dead[((t_dead - x).abs() > 1e-6)]).tolist()) == {0.0, 1.0}


@pytest.mark.parametrize("name,key", [("observation/rotation", "angle_deg"),
                                      ("observation/shift", "di"), ("observation/shift", "dj"),
                                      ("observation/color_jitter", "brightness"),
                                      ("observation/color_jitter", "sharpness")])
def test_torch_parameter_distributions_match_uint8_path(name, key):
    p = P.make(name).reset(0)
    n = np.array([p.sample_params(t, (64, 96, 3))[key] for t in range(3000)], dtype=float)
    t = p.sample_params_torch(3000, 64, 96, generator=torch.Generator().manual_seed(0))[key]
    t = np.asarray(t, dtype=float)
    bound = {"angle_deg": (-20, 20), "di": (-10, 10), "dj": (-14, 14)}.get(key, (0.6, 1.4))
    for x in (n, t):
        assert x.min() >= bound[0] - 1e-6 and x.max() <= bound[1] + 1e-6
    spread = n.std()
    assert abs(t.mean() - n.mean()) < 0.1 * spread
    assert t.std() == pytest.approx(spread, rel=0.06)
    # two-sample Kolmogorov-Smirnov statistic
    grid = np.sort(np.concatenate([n, t]))
    ks = np.abs(np.searchsorted(np.sort(n), grid, "right") / len(n)
                - np.searchsorted(np.sort(t), grid, "right") / len(t)).max()
    assert ks < 0.05


# ---------------------------------------------------------------------------------------
# environment perturbations
def test_external_force_schedule_matches_the_paper():
    starts, lengths = [], []
    for seed in range(40):
        p = P.make("environment/external_force").reset(seed)
        w = p.windows(600)
        s = np.array([a for a, _ in w])
        starts.append(s)
        lengths += [b for _, b in w]
        assert 40 <= s[0] <= 50 and ((np.diff(s) >= 40) & (np.diff(s) <= 50)).all()
        active = {t for a, b in w for t in range(a, a + b)}
        for t in range(600):
            f = p.force_at(t)
            assert np.allclose(f, [200.0, 0, 0] if t in active else [0, 0, 0]), t
    lengths = np.array(lengths)
    assert lengths.min() == 3 and lengths.max() == 7
    assert lengths.mean() == pytest.approx(5, abs=0.2)
    gaps = np.concatenate([np.diff(s) for s in starts])
    assert gaps.mean() == pytest.approx(45, abs=0.6) and set(gaps) == set(range(40, 51))


def test_external_force_is_keyed_by_seed_and_step():
    a = P.make("environment/external_force").reset(4)
    b = P.make("environment/external_force").reset(4)
    assert np.array_equal(b.force_at(333), a.force_at(333))
    seq = [a.force_at(t) for t in range(400)]
    assert all(np.array_equal(P.make("environment/external_force").reset(4).force_at(t), seq[t])
               for t in range(0, 400, 37))
    assert a.windows(400) != P.make("environment/external_force").reset(5).windows(400)
    assert np.allclose(P.make("environment/external_force", direction=(0, 3, 4)).force_vector,
                       [0, 120, 160])


def test_irrelevant_objects_choice_and_placement():
    cands = [f"object_{i}" for i in range(10)]
    p = P.make("environment/irrelevant_objects").reset(0)
    pick = p.choose(cands)
    assert len(pick) == 3 and len(set(pick)) == 3 and set(pick) <= set(cands)
    assert pick == p.choose(reversed(cands)) == p.choose(cands, seed=0)
    assert len({tuple(p.choose(cands, seed=s)) for s in range(20)}) > 10
    with pytest.raises(ValueError, match="candidates"):
        p.choose(cands[:2])
    places = [x for s in range(100) for x in p.placements(seed=s)]
    r = np.array([math.hypot(*x["offset"]) for x in places])
    assert r.max() <= 0.15 and np.mean(r ** 2) == pytest.approx(0.15 ** 2 / 2, rel=0.1)
    assert {x["anchor"] for x in places} == {"target", "goal"}
    assert p.placements(attempt=1) != p.placements(attempt=0)


def test_lighting_matches_the_paper():
    intensity, az = [], []
    for seed in range(600):
        p = P.make("environment/lighting").reset(seed)
        i0, d0 = p.light_at(0)
        for t in (1, 2):  # the direction holds for 3 steps
            i, d = p.light_at(t)
            assert i == i0 and np.array_equal(d, d0)
        i3, d3 = p.light_at(3)
        assert i3 == i0 and not np.array_equal(d3, d0)  # intensity per episode
        assert np.linalg.norm(d0) == pytest.approx(1) and d0[2] == pytest.approx(math.sqrt(.5))
        intensity.append(i0)
        az += [p.sample_params(t)["azimuth"] for t in range(0, 30, 3)]
    intensity, az = np.array(intensity), np.array(az)
    assert intensity.min() > 0
    assert intensity.mean() == pytest.approx(1.0, abs=0.12)  # Gamma(1, 1): mean 1, var 1
    assert intensity.var() == pytest.approx(1.0, abs=0.25)
    assert az.min() >= 0 and az.max() < 2 * math.pi
    assert az.mean() == pytest.approx(math.pi, abs=0.1)
    assert az.std() == pytest.approx(2 * math.pi / math.sqrt(12), rel=0.05)


# ---------------------------------------------------------------------------------------
# instructions
def test_libero_instruction_list_matches_the_benchmark():
    from robustvla import envs

    for suite, texts in LIBERO_INSTRUCTIONS.items():
        assert list(texts) == [envs.task_instruction(suite, i) for i in range(envs.num_tasks(suite))], suite
    assert PAPER_INSTRUCTION == envs.task_instruction("libero_spatial", 0)


_LEX = {k: alts for table in _vocab.LEXICAL.values() for k, alts in table.items()}


def _entity_pattern(entity, lexical):
    """Regex that finds ``entity`` (lower case), or a synonym of it for lexical."""
    def esc(phrase):
        return re.escape(phrase).replace(r"\ ", r"\s+")

    alts = [esc(entity)]
    if lexical:  # a synonym of the whole phrase, or of each of its words
        alts += [esc(a) for a in _LEX.get(entity, ())]
        alts.append(r"\s+".join("(?:" + "|".join(esc(a) for a in [w, *_LEX.get(w, ())]) + ")"
                                for w in entity.split()))
    return r"\b(?:" + "|".join(alts) + r")\b"


def _entities(text):
    """Objects and places named, by longest match over the vocabulary (test-side)."""
    words, found, i = text.lower().split(), [], 0
    ents = sorted(_vocab.ENTITIES, key=lambda e: -len(e.split()))
    while i < len(words):
        for e in ents:
            n = len(e.split())
            if words[i:i + n] == e.split():
                found.append(e)
                i += n
                break
        else:
            i += 1
    return found


@pytest.mark.parametrize("name", INSTRUCTION)
def test_instruction_variants_keep_the_task(name):
    lexical = name == "instruction/lexical"
    p = P.make(name)
    for inst in sorted(set(all_instructions())):
        entities = _entities(inst)
        assert entities, inst
        outs = set()
        for seed in range(20):
            res = p.reset(seed).sample_params(inst)
            out = res["text"]
            assert out != inst and out == p(inst)
            assert len(res["ops"]) >= 2 and set(res["ops"]) <= set(p.OPS), res
            for e in entities:
                assert re.search(_entity_pattern(e, lexical), out.lower()), (e, out)
            if not lexical:  # nothing new named (distractors stay irrelevant)
                assert set(_entities(re.sub(r"[^\w\s'-]", " ", out))) <= set(entities), out
            outs.add(out)
        assert len(outs) >= 5, (inst, outs)


def test_lexical_substitutes_synonyms_consistently():
    res = P.make("instruction/lexical").reset(0).sample_params(PAPER_INSTRUCTION)
    subs = res["substitutions"]
    assert subs and all(v in _LEX[k] for k, v in subs.items())
    out = res["text"]
    assert "plate" not in out.split() and out.count(subs["plate"]) == 2  # the same twice
    half = P.make("instruction/lexical", fraction=0.3).reset(0).sample_params(PAPER_INSTRUCTION)
    assert 0 < len(half["substitutions"]) < len(subs)


def test_instruction_draws_are_keyed_by_seed_and_text():
    p = P.make("instruction/adversarial").reset(9)
    a, b = all_instructions()[0], all_instructions()[11]
    first = p(a)
    p(b)
    assert p(a) == first == P.make("instruction/adversarial").reset(9)(a)
    assert len({P.make("instruction/adversarial").reset(s)(a) for s in range(5)}) > 1


def test_syntactic_keeps_words_and_restructures():
    outs = [P.make("instruction/syntactic").reset(s)(PAPER_INSTRUCTION) for s in range(30)]
    assert any(o.endswith("?") for o in outs) and any("that is" in o for o in outs)
    assert any("and then" in o for o in outs) and any(o.startswith("After picking up")
                                                      or o.startswith("after picking up")
                                                      for o in outs)


def test_adversarial_typos_spare_objects_and_places():
    p = P.make("instruction/adversarial", n_ops=1)
    seen_typo = False
    for s in range(60):
        res = p.reset(s).sample_params(PAPER_INSTRUCTION)
        if res["ops"] == ["typo"]:
            seen_typo = True
            for e in ("black bowl", "plate", "ramekin"):
                assert e in res["text"]
    assert seen_typo


def test_variants_file(tmp_path):
    variants = ["grab the soup and drop it in the basket", "soup -> basket please",
                "put the alphabet soup into the basket"]
    path = tmp_path / "variants.json"
    inst = LIBERO_INSTRUCTIONS["libero_object"][0]
    path.write_text(json.dumps({inst: variants}))
    p = P.make("instruction/lexical", variants_file=str(path))
    outs = [p.reset(s)(inst) for s in range(30)]
    assert set(outs) == set(variants)
    assert p.reset(4)(inst) == outs[4]
    other = LIBERO_INSTRUCTIONS["libero_goal"][0]
    assert p.reset(0)(other) == P.make("instruction/lexical").reset(0)(other)  # fallback
    nested = tmp_path / "nested.json"
    nested.write_text(json.dumps({"syntactic": {inst: variants[:1]}}))
    assert P.make("instruction/syntactic", variants_file=str(nested)).reset(0)(inst) == variants[0]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({inst: "not a list"}))
    with pytest.raises(ValueError, match="list"):
        P.make("instruction/lexical", variants_file=str(bad)).reset(0)(inst)


# ---------------------------------------------------------------------------------------
# mixed perturbations
def test_sample_mixed():
    assert set(P.INPUT_SIDE) | set(P.OUTPUT_SIDE) == set(P.names())
    assert not set(P.INPUT_SIDE) & set(P.OUTPUT_SIDE)
    assert "environment/external_force" in P.OUTPUT_SIDE
    draws = [P.sample_mixed(s) for s in range(300)]
    assert P.sample_mixed(17) == draws[17]
    assert {i for i, _ in draws} == set(P.INPUT_SIDE)
    assert {o for _, o in draws} == set(P.OUTPUT_SIDE)
    assert all(i in P.INPUT_SIDE and o in P.OUTPUT_SIDE for i, o in draws)
