"""The registry and the base class shared by every perturbation.

A perturbation is a small dataclass registered by name (``@register("action/uniform")``).
Its fields are its parameters, with the paper's appendix-A values as defaults. Like a
kornia augmentation it works in two stages: ``sample_params`` draws what is random from a
generator keyed by ``(episode seed, what, step, camera, ...)``, and ``apply`` uses those
draws deterministically. Keying the generator by the step (not by how many calls came
before) means step 5 gives the same draw whether or not steps 0..4 were asked for, which
makes paired evaluation, replay and logging of what was drawn free.
"""

from __future__ import annotations

import dataclasses
import math
import secrets
import zlib
from typing import Any, ClassVar

import numpy as np

#: the four modalities of the paper's uncertainties, in its order (Table 1's row groups)
MODALITIES = ("action", "observation", "environment", "instruction")

_REGISTRY: dict[str, type[Perturbation]] = {}


def _key(part: int | str) -> int:
    """One entry of a generator key: non-negative ints stay, strings become their CRC32."""
    if isinstance(part, str):
        return zlib.crc32(part.encode("utf-8"))
    part = int(part)
    if part < 0:
        raise ValueError(f"generator key parts must be non-negative, got {part}")
    return part


def keyed_rng(*parts: int | str) -> np.random.Generator:
    """A numpy Generator seeded by a tuple of ints/strings (stable across processes)."""
    return np.random.default_rng([_key(p) for p in parts])


class Perturbation:
    """Base class: a named, seeded perturbation of one modality.

    Subclasses are dataclasses whose fields are the parameters. Class attributes:
    ``name`` and ``modality`` (set by :func:`register`), ``level_param`` (the parameter the
    unified level sets), ``per`` ("step", "episode" or "none": when the random draws
    are renewed) and ``version``, the implementation's version: part of every cell key,
    bumped by any change to what the perturbation outputs for given parameters and seed.
    """

    name: ClassVar[str] = ""
    modality: ClassVar[str] = ""
    version: ClassVar[int] = 1
    level_param: ClassVar[str] = ""
    level_scale: ClassVar[float] = 1.0  # main parameter at level 1 (default linear mapping)
    per: ClassVar[str] = "step"

    # set by make(); not parameters
    level: float | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        self.level = None
        self.seed = None
        self._check()
        self._on_reset()

    # ---- parameters -------------------------------------------------------------
    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]

    @property
    def params(self) -> dict[str, Any]:
        """The parameters in force (paper defaults overridden by what was given)."""
        return {n: getattr(self, n) for n in self.param_names()}

    @classmethod
    def level_to_params(cls, level: float) -> dict[str, Any]:
        """Parameters set by the unified severity ``level`` in [0, 1] (see the table); by default
        the main parameter is ``level_scale * level``, overridden where the mapping is not linear."""
        return {cls.level_param: cls.level_scale * level}

    def _check(self) -> None:
        """Validate parameters; raise ValueError on a bad value."""

    def resolved(self) -> dict[str, Any]:
        """What the output depends on besides the seed: name, implementation version and
        every parameter (paper defaults, then the level's, then explicit ones), with
        numbers in their field's type so that ``sigma=1`` and ``sigma=1.0`` agree."""
        defaults = {f.name: f.default for f in dataclasses.fields(self)}  # type: ignore[arg-type]
        params = {k: _as_type_of(defaults[k], v) for k, v in self.params.items()}
        return {"name": self.name, "version": self.version, "params": _jsonable(params)}

    def describe(self) -> dict[str, Any]:
        """What to log for this perturbation: name, version, modality, level, seed, parameters."""
        return {
            "name": self.name,
            "version": self.version,
            "modality": self.modality,
            "level": self.level,
            "seed": self.seed,
            "per": "episode" if getattr(self, "per_episode", False) else self.per,
            "params": _jsonable(self.params),
        }

    # ---- episodes and generators ---------------------------------------------
    def reset(self, seed: int | None = None) -> Perturbation:
        """Start an episode: all later draws derive from ``seed`` (random if None)."""
        if seed is None:
            seed = secrets.randbits(63)
        seed = int(seed)
        if seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed}")
        self.seed = seed
        self._on_reset()
        return self

    def _on_reset(self) -> None:
        """Hook for per-episode caches."""

    def rng(self, *parts: int | str) -> np.random.Generator:
        """Generator keyed by (episode seed, perturbation name, *parts)."""
        if self.seed is None:
            raise RuntimeError(f"{self.name}: call reset(seed) before drawing")
        return keyed_rng(self.seed, self.name, *parts)


def _as_type_of(default: Any, value: Any) -> Any:
    """``value`` as the type of a float or int field's ``default`` where that loses nothing."""
    if isinstance(default, bool) or isinstance(value, bool):
        return value
    if isinstance(default, float) and isinstance(value, (int, np.integer)):
        return float(value)
    if isinstance(default, int) and isinstance(value, (float, np.floating)) \
            and float(value).is_integer():
        return int(value)
    return value


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def register(name: str):
    """Class decorator: make ``cls`` a dataclass and register it under ``name``.

    ``name`` is ``"<modality>/<kind>"``; the modality must be one of MODALITIES.
    """
    modality, _, kind = name.partition("/")
    if modality not in MODALITIES or not kind:
        raise ValueError(f"bad perturbation name {name!r}: expected '<modality>/<kind>' "
                         f"with modality in {MODALITIES}")

    def wrap(cls):
        if name in _REGISTRY:
            raise ValueError(f"perturbation {name!r} registered twice")
        cls = dataclasses.dataclass(eq=False)(cls)
        cls.name = name
        cls.modality = modality
        _REGISTRY[name] = cls
        return cls

    return wrap


def registry() -> dict[str, type[Perturbation]]:
    """A copy of the name -> class registry."""
    return dict(_REGISTRY)


def make(name: str, level: float | None = None, **params: Any) -> Perturbation:
    """Build the perturbation ``name``.

    Parameters are the paper's defaults, then those implied by ``level`` (the unified
    severity in [0, 1]; see the package docstring's table), then ``params``.
    Unknown names, unknown parameters and levels outside [0, 1] raise ValueError.
    """
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown perturbation {name!r}; valid choices: "
                         f"{', '.join(_REGISTRY)}") from None
    valid = cls.param_names()
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} for {name!r}; valid parameters: "
                         f"{', '.join(valid)}")
    _check_param_types(cls, name, params)
    kwargs: dict[str, Any] = {}
    if level is not None:
        level = float(level)
        if not (0.0 <= level <= 1.0) or math.isnan(level):
            raise ValueError(f"level must be in [0, 1], got {level}")
        kwargs.update(cls.level_to_params(level))
    kwargs.update(params)
    obj = cls(**kwargs)
    obj.level = level
    return obj


def _check_param_types(cls: type, name: str, params: dict[str, Any]) -> None:
    """A ``ValueError`` for a parameter whose value is not of its default's kind (a number for a
    number, a bool for a bool, a string for a string), before the perturbation is built."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    for key, value in params.items():
        default = defaults.get(key, dataclasses.MISSING)
        if default is dataclasses.MISSING or default is None:
            continue
        if isinstance(default, bool):
            ok, kind = isinstance(value, bool), "true or false"
        elif isinstance(default, (int, float)):
            ok, kind = isinstance(value, (int, float)) and not isinstance(value, bool), "a number"
        elif isinstance(default, str):
            ok, kind = isinstance(value, str), "a string"
        else:
            continue
        if not ok:
            raise ValueError(f"parameter {key!r} of {name!r} must be {kind} (default {default!r}), got {value!r}")


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)
