"""Real-world noise analogues of the paper's FR5 experiments (Sec. 5.3), for the FR5 twin.

The paper perturbs the real robot by modality: *action*: motor calibration and interference in
the serial communication; *instruction*: a speech-recognition model transcribing speech with
dialects, unusual word order or irrelevant content; *environment*: a neon bubble light and
irrelevant objects; *observation*: the simulation's image corruptions (the 17's, unchanged).
External forces are omitted, as in the paper. These five are registered like the 17 but are
not among them (``robustvla.perturbations.REAL_WORLD_NAMES``); the FR5 simulator applies the
simulator-side ones (:mod:`robustvla.envs.fr5.perturbed`).

=================================== =========================================== ===============
perturbation                        parameter(s) set by level x                 default
=================================== =========================================== ===============
action/motor_calibration            sigma_deg = 5 x (per-joint bias std, deg)   1.0  (x=0.2)
action/serial_interference          p = x (share of commands corrupted)         0.15 (x=0.15)
instruction/speech_recognition      n_errors = round(4 x)                       2    (x=0.5)
environment/neon_light              intensity = 4 x                             2.0  (x=0.5)
environment/clutter                 n = round(3 x)                              3    (x=1)
=================================== =========================================== ===============

The magnitudes are this package's choices (the paper gives none): calibration errors of about
a degree, one command in seven lost, repeated or late, two transcription errors per
instruction, a neon light three times as bright as the scene's key light, three objects.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, ClassVar

import numpy as np

from .base import Perturbation, _require, keyed_rng, register
from .environment import EnvironmentPerturbation
from .instruction import InstructionPerturbation

MAX_CALIBRATION_DEG = 5.0  # the bias std the unified level 1 maps to
MAX_CLUTTER = 3
N_JOINTS = 6


# --------------------------------------------------------------------------------- action
@register("action/motor_calibration")
class MotorCalibration(Perturbation):
    """Motor calibration offsets: a constant per-episode bias ``b ~ N(0, sigma_deg^2)`` (deg,
    per joint) in the controller's joint readings, ``q_read = q + b``.

    Applied by the FR5 simulator (its controller plans, and reports the state, from the
    readings; the servos settle where the readings equal the command, off by ``-b``), not
    to the action vector: calling it on an action raises ``TypeError``.

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("action/motor_calibration").reset(seed=0)
        >>> b = p.bias()
        >>> b.shape, bool((b == p.bias()).all()), bool(abs(b).max() < 0.1)
        ((6,), True, True)
    """

    sigma_deg: float = 1.0
    n_joints: int = N_JOINTS
    level_param: ClassVar[str] = "sigma_deg"
    level_scale: ClassVar[float] = MAX_CALIBRATION_DEG
    per: ClassVar[str] = "episode"

    def _check(self):
        _require(self.sigma_deg >= 0, f"{self.name}: sigma_deg must be >= 0")
        _require(int(self.n_joints) == self.n_joints and self.n_joints >= 1, f"{self.name}: n_joints must be an int >= 1")

    def sample_params(self) -> dict[str, Any]:
        """The episode's bias (rad), one per joint."""
        return {"bias": np.radians(self.rng("bias").normal(0.0, 1.0, int(self.n_joints)) * self.sigma_deg)}

    def bias(self) -> np.ndarray:
        """The joint-reading bias (rad, (n_joints,)) of this episode."""
        return self.sample_params()["bias"]

    def __call__(self, action: Any, step: int = 0) -> np.ndarray:
        raise TypeError(f"{self.name} biases the FR5 controller's joint readings, not the action: "
                        "apply it with robustvla.envs.fr5.perturbed.wrap_fr5_perturbations")


@register("action/serial_interference")
class SerialInterference(Perturbation):
    """Serial-communication interference: each step's command is, with probability ``p``,
    dropped, repeated or delayed (equal chances), else delivered.

    - *dropped*: no command arrives: the arm holds (zero delta), the gripper keeps the last
      command executed (-1, open, before any);
    - *repeated*: the last command executed arrives again (at step 0: delivered);
    - *delayed*: the command sent ``k`` steps earlier arrives, ``k`` uniform on
      1..``max_delay`` (before the episode's start or never seen: dropped).

    The event of step t is drawn from (seed, t); what it outputs also depends on the commands
    of the steps before, which this object records as it is called (``reset`` clears them).

    Example:
        >>> import numpy as np
        >>> from robustvla import perturbations as P
        >>> p = P.make("action/serial_interference", p=1.0).reset(seed=0)
        >>> events = [p.sample_params(t)["event"] for t in range(6)]
        >>> sorted(set(events)) <= ["delay", "drop", "repeat"], len(events)
        (True, 6)
    """

    p: float = 0.15
    max_delay: int = 3
    level_param: ClassVar[str] = "p"
    per: ClassVar[str] = "step"
    EVENTS: ClassVar[tuple[str, ...]] = ("drop", "repeat", "delay")

    def _check(self):
        _require(0.0 <= self.p <= 1.0, f"{self.name}: p must be in [0, 1]")
        _require(int(self.max_delay) == self.max_delay and self.max_delay >= 1, f"{self.name}: max_delay must be an int >= 1")

    def _on_reset(self):
        self._sent: dict[int, np.ndarray] = {}
        self._executed: dict[int, np.ndarray] = {}

    def sample_params(self, step: int) -> dict[str, Any]:
        """The event of ``step`` (``ok``, ``drop``, ``repeat`` or ``delay``) and the delay in steps."""
        rng = self.rng("event", int(step))
        u, kind, k = rng.random(), int(rng.integers(len(self.EVENTS))), int(rng.integers(1, int(self.max_delay) + 1))
        if u >= self.p:
            return {"event": "ok", "delay": 0}
        event = self.EVENTS[kind]
        return {"event": event, "delay": k if event == "delay" else 0}

    def _hold(self, action: np.ndarray, step: int) -> np.ndarray:
        out = np.zeros_like(action)
        last = self._executed.get(step - 1)
        out[-1] = last[-1] if last is not None else -1.0
        return out

    def _one(self, action: np.ndarray, step: int) -> np.ndarray:
        self._sent[step] = action.copy()
        params = self.sample_params(step)
        event = params["event"]
        if event == "ok":
            out = action.copy()
        elif event == "drop":
            out = self._hold(action, step)
        elif event == "repeat":
            last = self._executed.get(step - 1)
            out = last.copy() if last is not None else action.copy()
        else:
            late = self._sent.get(step - params["delay"])
            out = late.copy() if late is not None else self._hold(action, step)
        self._executed[step] = out.copy()
        return out

    def __call__(self, action: Any, step: int = 0) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.ndim == 1:
            return self._one(a, int(step))
        if a.ndim == 2:
            return np.stack([self._one(row, int(step) + i) for i, row in enumerate(a)])
        raise ValueError(f"{self.name}: action must have shape (d,) or (k, d), got {a.shape}")


# ---------------------------------------------------------------------------- instruction
#: homophones and near-homophones a recogniser confuses (word -> what it may write)
HOMOPHONES: dict[str, tuple[str, ...]] = {
    "blue": ("blew",), "bowl": ("bole", "bowel"), "plate": ("plait",), "bread": ("bred",), "place": ("plaice",),
    "pick": ("pic",), "to": ("two", "too"), "for": ("four",), "green": ("grin",), "cup": ("cop",),
    "next": ("nest",), "the": ("a",), "on": ("an",), "put": ("putt",), "red": ("read",), "right": ("write",),
}
#: dialect and regional word swaps
DIALECT: dict[str, tuple[str, ...]] = {
    "pick up": ("lift", "take up"), "place": ("pop", "set"), "put": ("pop", "set"), "cup": ("mug",),
    "bowl": ("basin",), "plate": ("dish",), "bread": ("loaf", "bap"), "next to": ("aside", "by"),
    "on": ("onto", "upon"),
}
#: irrelevant content a transcript picks up
FILLERS: tuple[str, ...] = ("um", "uh", "er", "like", "you know", "okay so", "please")


@register("instruction/speech_recognition")
class SpeechRecognition(InstructionPerturbation):
    """Speech-recognition-style instruction errors: ``n_errors`` edits drawn from a seeded rule
    table, each of a kind in ``kinds``: ``homophone`` (:data:`HOMOPHONES`), ``drop`` (a word
    lost), ``repeat`` (a word said twice), ``dialect`` (:data:`DIALECT`), ``swap`` (two
    neighbouring words in unusual order) or ``filler`` (:data:`FILLERS` inserted).

    Each edit picks a kind uniformly among those that apply to the current text, then a place
    uniformly; the draws come from (seed, text), one instruction gives one transcript per episode.

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("instruction/speech_recognition").reset(seed=0)
        >>> out = p("pick up the blue bowl on the blue plate")
        >>> out != "pick up the blue bowl on the blue plate", out == p("pick up the blue bowl on the blue plate")
        (True, True)
    """

    n_errors: int = 2
    kinds: tuple[str, ...] = ("homophone", "drop", "repeat", "dialect", "swap", "filler")
    level_param: ClassVar[str] = "n_errors"
    KINDS: ClassVar[tuple[str, ...]] = ("homophone", "drop", "repeat", "dialect", "swap", "filler")

    @classmethod
    def level_to_params(cls, level):
        return {"n_errors": int(round(4 * level))}

    def _check(self):
        _require(int(self.n_errors) == self.n_errors and self.n_errors >= 0, f"{self.name}: n_errors must be an int >= 0")
        unknown = sorted(set(self.kinds) - set(self.KINDS))
        _require(not unknown and len(self.kinds) > 0, f"{self.name}: unknown kinds {unknown}; valid: {', '.join(self.KINDS)}")

    @staticmethod
    def _sites(words: list[str], kind: str) -> list[tuple[int, int, tuple[str, ...]]]:
        """(start, length, replacements) where ``kind`` applies to ``words``."""
        if kind == "homophone":
            return [(i, 1, HOMOPHONES[w]) for i, w in enumerate(words) if w in HOMOPHONES]
        if kind == "dialect":
            out = []
            for i in range(len(words)):
                for n in (2, 1):
                    phrase = " ".join(words[i:i + n])
                    if len(words[i:i + n]) == n and phrase in DIALECT:
                        out.append((i, n, DIALECT[phrase]))
            return out
        if kind == "drop":
            return [(i, 1, ("",)) for i in range(len(words))] if len(words) > 1 else []
        if kind == "repeat":
            return [(i, 1, (w + " " + w,)) for i, w in enumerate(words)]
        if kind == "swap":
            return [(i, 2, (words[i + 1] + " " + words[i],)) for i in range(len(words) - 1) if words[i] != words[i + 1]]
        return [(i, 0, tuple(f + " " for f in FILLERS)) for i in range(len(words) + 1)]  # filler: insert before word i

    def _transform(self, text: str) -> dict[str, Any]:
        words = text.split()
        rng = self.rng("speech", text)
        ops = []
        for _ in range(int(self.n_errors)):
            kinds = [k for k in self.kinds if self._sites(words, k)]
            if not kinds:
                break
            kind = kinds[int(rng.integers(len(kinds)))]
            sites = self._sites(words, kind)
            start, length, options = sites[int(rng.integers(len(sites)))]
            new = options[int(rng.integers(len(options)))]
            if kind == "filler":
                words = words[:start] + new.split() + words[start:]
            else:
                words = words[:start] + new.split() + words[start + length:]
            ops.append(kind)
        return {"text": " ".join(words), "ops": ops}


# ---------------------------------------------------------------------------- environment
#: neon tube colours (linear RGB)
NEON_COLORS: dict[str, tuple[float, float, float]] = {
    "pink": (1.0, 0.08, 0.58), "magenta": (0.9, 0.0, 1.0), "cyan": (0.0, 0.95, 1.0), "green": (0.22, 1.0, 0.08),
    "orange": (1.0, 0.45, 0.0), "purple": (0.55, 0.1, 1.0), "red": (1.0, 0.05, 0.05),
}


@register("environment/neon_light")
class NeonLight(EnvironmentPerturbation):
    """A neon bubble: a saturated coloured point light (and its glowing bulb) placed near the
    workspace for the episode: colour uniform over :data:`NEON_COLORS`, position uniform in the
    box ``region`` (m, robot base frame: x, y, z ranges), diffuse ``intensity x colour``.

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("environment/neon_light").reset(seed=0)
        >>> rgb, pos = p.light_at(0)
        >>> bool((rgb == p.light_at(50)[0]).all()), rgb.shape, pos.shape
        (True, (3,), (3,))
    """

    intensity: float = 2.0
    region: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = ((0.15, 0.75), (-0.45, 0.45), (0.12, 0.40))
    colors: tuple[str, ...] = tuple(NEON_COLORS)
    level_param: ClassVar[str] = "intensity"
    level_scale: ClassVar[float] = 4.0
    per: ClassVar[str] = "episode"

    def _check(self):
        _require(self.intensity >= 0, f"{self.name}: intensity must be >= 0")
        _require(len(self.region) == 3 and all(lo <= hi for lo, hi in self.region), f"{self.name}: region must be 3 (lo, hi) ranges")
        unknown = sorted(set(self.colors) - set(NEON_COLORS))
        _require(len(self.colors) > 0 and not unknown, f"{self.name}: unknown colors {unknown}; valid: {', '.join(NEON_COLORS)}")

    def sample_params(self, step: int = 0) -> dict[str, Any]:
        """The episode's colour name, diffuse RGB (intensity included) and position."""
        rng = self.rng("neon")
        name = self.colors[int(rng.integers(len(self.colors)))]
        pos = np.array([rng.uniform(lo, hi) for lo, hi in self.region])
        return {"color": name, "rgb": self.intensity * np.asarray(NEON_COLORS[name]), "position": pos}

    def light_at(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(diffuse RGB, position) of the neon light at ``step`` (constant over the episode)."""
        p = self.sample_params(step)
        return p["rgb"], p["position"]


@register("environment/clutter")
class Clutter(EnvironmentPerturbation):
    """Irrelevant household objects put on the table by a person: ``n`` distinct objects of the
    scene's clutter pool, each at a uniform spot of the table's free area (``uv`` in [0, 1]^2,
    mapped by the simulator to its area), yaw uniform, a random colour. The simulator rejects a
    spot that touches the task's objects and asks for ``attempt = 1, 2, ...``.

    Example:
        >>> from robustvla import perturbations as P
        >>> p = P.make("environment/clutter").reset(seed=1)
        >>> names = ["can", "juice_box", "ball", "banana", "block"]
        >>> objs = p.choose(names)
        >>> len(objs), len(set(objs)), objs == p.choose(reversed(names))
        (3, 3, True)
    """

    n: int = 3
    level_param: ClassVar[str] = "n"
    per: ClassVar[str] = "episode"

    @classmethod
    def level_to_params(cls, level):
        return {"n": int(round(MAX_CLUTTER * level))}

    def _check(self):
        _require(int(self.n) == self.n and self.n >= 0, f"{self.name}: n must be an int >= 0")

    def _seed(self) -> int:
        if self.seed is None:
            raise RuntimeError(f"{self.name}: call reset(seed) before drawing")
        return self.seed

    def choose(self, candidates: Iterable[str]) -> list[str]:
        """``n`` distinct names from ``candidates`` (order-independent), seeded."""
        pool = sorted(set(candidates))
        if len(pool) < self.n:
            raise ValueError(f"{self.name}: need at least {self.n} candidates, got {len(pool)}")
        idx = keyed_rng(self._seed(), self.name, "choose").choice(len(pool), size=int(self.n), replace=False)
        return [pool[i] for i in idx]

    def placements(self, attempt: int = 0) -> list[dict[str, Any]]:
        """For each object: ``uv`` (spot in the unit square), ``yaw`` (rad), ``rgb``."""
        rng = keyed_rng(self._seed(), self.name, "place", int(attempt))
        return [{"uv": (float(rng.random()), float(rng.random())), "yaw": float(rng.uniform(-math.pi, math.pi)),
                 "rgb": tuple(float(c) for c in rng.uniform(0.1, 0.95, 3))} for _ in range(int(self.n))]

    def sample_params(self, candidates: Iterable[str], attempt: int = 0) -> dict[str, Any]:
        return {"objects": self.choose(candidates), "placements": self.placements(attempt)}


NAMES: tuple[str, ...] = ("action/motor_calibration", "action/serial_interference", "instruction/speech_recognition",
                          "environment/neon_light", "environment/clutter")

__all__ = ["DIALECT", "FILLERS", "HOMOPHONES", "NAMES", "NEON_COLORS", "Clutter", "MotorCalibration", "NeonLight",
           "SerialInterference", "SpeechRecognition"]
