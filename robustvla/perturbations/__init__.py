"""The paper's 17 uncertainties (appendix A) as one registry of seeded perturbations.

>>> from robustvla import perturbations as P
>>> P.names()[:3]
['action/uniform', 'action/gaussian', 'action/bias']
>>> p = P.make("action/gaussian", level=0.05).reset(seed=7)   # sigma = 2 * 0.05 = 0.1
>>> p.params
{'sigma': 0.1}
>>> a = p([0.0] * 7, step=0)
>>> bool((a == P.make("action/gaussian", sigma=0.1).reset(seed=7)([0.0] * 7, step=0)).all())
True

Every perturbation is a registered dataclass (``@register("action/uniform")``) whose
fields are its parameters, defaulting to the paper's values. ``make(name, level=None,
**params)`` builds one; ``reset(seed)`` starts an episode; draws come from numpy
generators keyed by (seed, name, step, camera, ...) so they do not depend on call order;
``sample_params`` gives what was drawn, ``apply`` applies it, ``describe()`` is what to log.
Each class has an implementation ``version``, bumped by any change to its output;
``resolved()`` (name, version and every parameter) is what an evaluation cell's key hashes.

Call signatures by modality:

* action: ``p(action, step=t)`` on a float array (d,) or a chunk (k, d) -> new array
  (no clipping: the environment clips);
* observation: ``p(image_uint8_HxWxC, step=t, camera="agentview")`` -> uint8 image, and
  ``p.torch(images_BCHW_float01, generator=torch.Generator)`` with per-sample draws;
* environment (applied by the simulator): ``force_at(step)``, ``choose(candidates,
  seed)`` / ``placements(...)``, ``light_at(step)``;
* instruction: ``p(text)`` -> str.

Unified level
-------------
``make(name, level=x)``, x in [0, 1], sets each perturbation's main parameter to a share
x of its modality's largest allowable value (paper Sec. 3, Fig. 3a: "noise level ... as
the percentage of the maximum allowable value in each modality"; for actions, whose range
is [-1, 1], noise 0.05 is 2.5%). Level 0 is always the identity. The paper's default is
the level in the last column.

=============================== ======================================= ===============
perturbation                    parameter(s) set by level x             paper default
=============================== ======================================= ===============
action/uniform                  sigma = 2 x                             0.04  (x=0.02)
action/gaussian                 sigma = 2 x                             0.3   (x=0.15)
action/bias                     sigma = 2 x                             0.03  (x=0.015)
action/flip                     p = x                                   0.05  (x=0.05)
action/spike                    p = x (magnitude sigma stays 1)         0.05  (x=0.05)
observation/gaussian            sigma = 255 x (0..255 scale)            70    (x=0.275)
observation/dead_pixel          p = x                                   0.1   (x=0.1)
observation/motion_blur         sigma = 5 x px, K = 2 ceil(2 sigma) + 1 1, K=5 (x=0.2)
observation/color_jitter        max_factor = x                          0.4   (x=0.4)
observation/rotation            max_deg = 180 x                         20    (x=0.111)
observation/shift               max_frac = x                            0.15  (x=0.15)
environment/external_force      magnitude = 400 N x                     200 N (x=0.5)
environment/irrelevant_objects  n = round(3 x)                          3     (x=1)
environment/lighting            Gamma(k=1/v, theta=v), v = 2 x (mean 1,
                                variance v); azimuth span
                                2 pi min(1, 2 x)                        (1, 1), 2 pi (x=0.5)
instruction/lexical             fraction of phrases replaced = x        1.0   (x=1)
instruction/syntactic           n_ops = ceil(6 x) of 6 operations       4     (x~0.67)
instruction/adversarial         n_ops = ceil(5 x) of 5 operations       3     (x=0.6)
=============================== ======================================= ===============

Explicit parameters override those the level sets: ``make(name, level=x, **params)``.

Mixed perturbations (paper Sec. 5.2): ``sample_mixed(seed)`` draws one input-side and one
output-side perturbation name. Following the paper's split (Sec. 3.1: "external force in
VLA output, irrelevant objects and lighting variations in VLA input"), the output side is
the 5 action perturbations plus ``environment/external_force``; the input side is the 6
observation ones, the 3 instruction ones, ``irrelevant_objects`` and ``lighting``.
"""

from __future__ import annotations

from . import action, environment, instruction, observation, real_world  # noqa: F401  (registers)
from .base import MODALITIES, Perturbation, keyed_rng, make, register, registry
from .instruction import find_entities, synonyms
from .libero_instructions import LIBERO_INSTRUCTIONS

NAMES: tuple[str, ...] = (
    "action/uniform", "action/gaussian", "action/bias", "action/flip", "action/spike",
    "observation/gaussian", "observation/dead_pixel", "observation/motion_blur",
    "observation/color_jitter", "observation/rotation", "observation/shift",
    "environment/external_force", "environment/irrelevant_objects", "environment/lighting",
    "instruction/lexical", "instruction/syntactic", "instruction/adversarial",
)
#: the real-world noise analogues of the FR5 experiments (Sec. 5.3; :mod:`.real_world`): registered
#: like the 17, not among them (Table 1 and the LIBERO sweeps use NAMES)
REAL_WORLD_NAMES: tuple[str, ...] = real_world.NAMES
assert set(NAMES) | set(REAL_WORLD_NAMES) == set(registry()), "registry and NAMES disagree"

#: perturbations of what the VLA outputs (actions and their execution)
OUTPUT_SIDE: tuple[str, ...] = tuple(n for n in NAMES if n.startswith("action/")) + (
    "environment/external_force",)
#: perturbations of what the VLA takes in (images, scene appearance, instruction)
INPUT_SIDE: tuple[str, ...] = tuple(n for n in NAMES if n not in OUTPUT_SIDE)


def names(modality: str | None = None) -> list[str]:
    """The perturbation names in the paper's order, optionally of one modality."""
    if modality is None:
        return list(NAMES)
    if modality not in MODALITIES:
        raise ValueError(f"unknown modality {modality!r}; valid choices: {', '.join(MODALITIES)}")
    return [n for n in NAMES if n.startswith(modality + "/")]


def sample_mixed(seed: int) -> tuple[str, str]:
    """One (input-side, output-side) pair of perturbation names, drawn from ``seed``.

    >>> sample_mixed(0) == sample_mixed(0)
    True
    """
    rng = keyed_rng(int(seed), "mixed")
    return (INPUT_SIDE[int(rng.integers(len(INPUT_SIDE)))],
            OUTPUT_SIDE[int(rng.integers(len(OUTPUT_SIDE)))])


__all__ = [
    "INPUT_SIDE", "LIBERO_INSTRUCTIONS", "MODALITIES", "NAMES", "OUTPUT_SIDE", "Perturbation", "REAL_WORLD_NAMES",
    "find_entities", "keyed_rng", "make", "names", "register", "registry", "sample_mixed",
    "synonyms",
]
