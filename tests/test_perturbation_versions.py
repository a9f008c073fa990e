"""Each perturbation's output is pinned to its implementation version.

A cell key hashes ``(name, version, resolved parameters)`` of its perturbations, so cached
episodes are reused only while a perturbation does exactly what it did when they were
run. These tests recompute a small digest of every perturbation's output on fixed inputs
(actions on a fixed action chunk, images on a fixed frame, instructions on fixed strings,
environment perturbations on their drawn schedules, no simulator) and compare it with the
digest recorded for its ``(name, version)``. A change of output without a version bump
fails here; after a deliberate change, bump the class's ``version`` and record the new
digest (``python tests/test_perturbation_versions.py`` prints them).
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from robustvla import perturbations as P

SEEDS = (0, 5)
INSTRUCTIONS = (
    "pick up the black bowl between the plate and the ramekin and place it on the plate",
    "put both the alphabet soup and the tomato sauce in the basket",
    "turn on the stove and put the moka pot on it",
)
DISTRACTOR_POOL = [f"object_{i}" for i in range(8)]


def frame(h: int = 48, w: int = 64) -> np.ndarray:
    """A fixed uint8 frame with smooth regions, edges and fine texture."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.stack([200 * x / (w - 1) + 20, 180 * y / (h - 1) + 30,
                    120 + 60 * np.sin(x / 5.0) * np.cos(y / 7.0)], -1)
    img[h // 4:h // 2, w // 3:w // 2] = (230, 40, 40)
    img += np.random.default_rng(0).normal(0.0, 6.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _sha(parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else json.dumps(part, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _floats(x) -> list:
    return np.round(np.asarray(x, dtype=np.float64), 10).tolist()


def output_digest(name: str, **params) -> str:
    """A digest of what the perturbation ``name`` (with ``params``) does on fixed inputs."""
    p = P.make(name, **params)
    modality = name.split("/")[0]
    parts: list = []
    for seed in SEEDS:
        p.reset(seed)
        if modality == "action":
            chunk = np.random.default_rng(1).uniform(-1.0, 1.0, (12, 7))
            parts.append(_floats(p(chunk, step=3)))
        elif modality == "observation":
            img = frame()
            for step in (0, 7):
                for camera in ("agentview", "wrist"):
                    parts.append(p(img, step=step, camera=camera).tobytes())
        elif modality == "instruction":
            parts.extend(p(text) for text in INSTRUCTIONS)
        elif name == "environment/external_force":
            parts.append(p.windows(600))
            parts.append([_floats(p.force_at(t)) for t in range(0, 600, 7)])
        elif name == "environment/irrelevant_objects":
            parts.append(p.choose(DISTRACTOR_POOL))
            parts.append([[d["anchor"], _floats(d["offset"])]
                          for attempt in (0, 1) for d in p.placements(attempt=attempt)])
        elif name == "environment/lighting":
            for t in range(0, 30):
                d = p.sample_params(t)
                parts.append([_floats(d["intensity"]), _floats(d["azimuth"]),
                              _floats(d["direction"])])
        else:
            raise ValueError(f"no digest recipe for {name!r}")
    return _sha(parts)


def torch_projection(name: str, **params) -> float:
    """The batched torch (training) path on a fixed batch, projected onto fixed weights:
    a number robust to last-bit float differences, sensitive to any real change."""
    img = torch.tensor(frame()).permute(2, 0, 1).double() / 255.0
    x = torch.stack([img, img.flip(-1), img.flip(-2)]).float()
    out = P.make(name, **params).torch(x, generator=torch.Generator().manual_seed(0))
    weights = torch.rand(out.shape, generator=torch.Generator().manual_seed(1),
                         dtype=torch.float64)
    return float((out.double() * weights).sum())


def variants(name: str) -> dict[str, dict]:
    """The parameter sets pinned per perturbation: the paper's defaults and level 0.3."""
    return {"default": {}, "level0.3": P.make(name, level=0.3).params}


def record() -> dict:
    """Digests of every perturbation under the installed code (prints a GOLDEN table)."""
    out = {}
    for name in P.names():
        version = getattr(P.registry()[name], "version", 1)
        entry = {v: output_digest(name, **kw) for v, kw in variants(name).items()}
        if name.startswith("observation/"):
            entry |= {f"torch_{v}": torch_projection(name, **kw)
                      for v, kw in variants(name).items()}
        out[f"{name}@v{version}"] = entry
    return out


# Version 1 entries were recorded with the code as it was before the observation
# perturbations were rewritten on one torch path; the rewrite reproduces them (the torch
# path to float rounding). Color jitter's version 2 rounds its grey level exactly.
GOLDEN: dict[str, dict] = {
    "action/uniform@v1": {
        "default": "d03b9b4255901a93",
        "level0.3": "4a59285ee257c9f8",
    },
    "action/gaussian@v1": {
        "default": "f430b61ecb7e489b",
        "level0.3": "b02d8cc67dd30f72",
    },
    "action/bias@v1": {
        "default": "693a36ee2c86d21c",
        "level0.3": "a8bf723131aeccd1",
    },
    "action/flip@v1": {
        "default": "ef83178ab4e32e9a",
        "level0.3": "90ed8ffbe248e58c",
    },
    "action/spike@v1": {
        "default": "51fa19037b4851d9",
        "level0.3": "b150afa126d6d138",
    },
    "observation/gaussian@v1": {
        "default": "8ea7d3a0518814b5",
        "level0.3": "1c0d0fb570dc1da9",
        "torch_default": 6535.358375471229,
        "torch_level0.3": 6543.662260120566,
    },
    "observation/dead_pixel@v1": {
        "default": "b17b6f81801e2e5a",
        "level0.3": "0222dd526df19ab2",
        "torch_default": 6549.397832713011,
        "torch_level0.3": 6618.86639475242,
    },
    "observation/motion_blur@v1": {
        "default": "9475694245711bce",
        "level0.3": "c88c696a36249243",
        "torch_default": 6506.484219261175,
        "torch_level0.3": 6506.133832667172,
    },
    "observation/color_jitter@v2": {
        "default": "5d11be253ebc4b78",
        "level0.3": "44f8eb8e7bcc87d7",
        "torch_default": 6091.325149540235,
        "torch_level0.3": 6195.473351273513,
    },
    "observation/rotation@v1": {
        "default": "9d7bb393fec79d14",
        "level0.3": "606654292995968f",
        "torch_default": 6076.8155577120815,
        "torch_level0.3": 5722.102801199467,
    },
    "observation/shift@v1": {
        "default": "2c8d93e0fa484be9",
        "level0.3": "908b981ce789cf5b",
        "torch_default": 5525.599883476043,
        "torch_level0.3": 4669.873167890545,
    },
    "environment/external_force@v1": {
        "default": "33f6f1175af81187",
        "level0.3": "9cf7950f4f038fe1",
    },
    "environment/irrelevant_objects@v1": {
        "default": "7066e74a9720fa99",
        "level0.3": "1c5ed1215610d0a8",
    },
    "environment/lighting@v1": {
        "default": "6b02ff699e8c82c9",
        "level0.3": "04bea5b1e4aeb6c9",
    },
    "instruction/lexical@v1": {
        "default": "7cc5119795af353a",
        "level0.3": "dd84be7ba35d2c9f",
    },
    "instruction/syntactic@v1": {
        "default": "a0e6de3e5f0a0332",
        "level0.3": "f60ad9310e404248",
    },
    "instruction/adversarial@v1": {
        "default": "4cc297e0b29b650f",
        "level0.3": "2323620c4853a61e",
    },
}


@pytest.mark.parametrize("name", P.names())
def test_every_perturbation_has_a_version(name):
    cls = P.registry()[name]
    assert isinstance(cls.version, int) and cls.version >= 1


@pytest.mark.parametrize("name", P.names())
def test_output_matches_the_digest_of_its_version(name):
    key = f"{name}@v{P.registry()[name].version}"
    assert key in GOLDEN, (f"no digest recorded for {key}: after bumping the version, add "
                           f"the new digest (python tests/test_perturbation_versions.py)")
    for v, kw in variants(name).items():
        assert output_digest(name, **kw) == GOLDEN[key][v], (
            f"{name} ({v}) changed its output without a version bump: bump "
            f"{P.registry()[name].__name__}.version and record the new digest")


@pytest.mark.parametrize("name", P.names("observation"))
def test_torch_path_matches_its_version(name):
    key = f"{name}@v{P.registry()[name].version}"
    for v, kw in variants(name).items():
        assert torch_projection(name, **kw) == pytest.approx(GOLDEN[key][f"torch_{v}"],
                                                             rel=1e-6), (name, v)


def test_the_digest_sees_small_changes():
    """The digest is sensitive: a slightly different parameter changes it."""
    assert output_digest("observation/shift") != output_digest("observation/shift",
                                                               max_frac=0.14)
    assert output_digest("action/gaussian") != output_digest("action/gaussian", sigma=0.3001)


def format_golden(golden: dict) -> str:
    """``golden`` as the Python literal of ``GOLDEN`` above."""
    lines = ["GOLDEN: dict[str, dict] = {"]
    for key, entry in golden.items():
        lines.append(f"    {json.dumps(key)}: {{")
        lines += [f"        {json.dumps(k)}: {json.dumps(v)}," for k, v in entry.items()]
        lines.append("    },")
    return "\n".join([*lines, "}"])


if __name__ == "__main__":
    print(format_golden(record()))
