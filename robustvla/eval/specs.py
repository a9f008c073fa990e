"""What an evaluation cell is: a policy, a perturbation, a task, episodes and seeds.

Perturbation spec strings (CLI, sweep configs):

- ``clean``: no perturbation;
- ``action/gaussian``: the paper's defaults; ``action/gaussian@0.3``: unified level 0.3;
  ``action/gaussian:sigma=0.2``: explicit parameters (``name@level:k=v,k=v`` combines both);
- ``observation/gaussian+action/uniform``: a mixed pair applied together;
- ``mixed``: one input-side and one output-side perturbation drawn per episode from the
  episode seed (paper section 5.2).

Paired design: episode ``i`` of a task uses LIBERO init state ``i % 50`` and the episode seed
:func:`episode_seed` (from the base seed, suite, task and ``i`` only), so every policy and every
re-run meets the same start and the same perturbation draws.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

from robustvla import perturbations as P

N_INIT_STATES = 50


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


@dataclass(frozen=True)
class PerturbationSpec:
    """A parsed perturbation spec string (see module docstring)."""

    text: str

    def __post_init__(self):
        self.parts()  # validate early: bad names fail before any episode runs

    def parts(self) -> list[tuple[str, float | None, dict]]:
        if self.text in ("clean", "mixed"):
            return []
        out = []
        for item in self.text.split("+"):
            name, _, kv = item.partition(":")
            name, _, level = name.partition("@")
            params = {}
            for pair in filter(None, kv.split(",")):
                k, eq, v = pair.partition("=")
                if not eq:
                    raise ValueError(f"bad parameter {pair!r} in {self.text!r}; write name:key=value")
                if k.strip() == "level":
                    raise ValueError(f"bad parameter {pair!r} in {self.text!r}: a level is written name@level (e.g. action/gaussian@0.3)")
                params[k.strip()] = _parse_value(v.strip())
            lvl = float(level) if level else None
            P.make(name.strip(), level=lvl, **params)  # raises ValueError listing valid choices
            out.append((name.strip(), lvl, params))
        return out

    def build(self, episode_seed: int) -> list:
        """The perturbation objects for one episode (not yet reset)."""
        if self.text == "mixed":
            return [P.make(n) for n in P.sample_mixed(episode_seed)]
        return [P.make(n, level=lvl, **params) for n, lvl, params in self.parts()]

    @property
    def modality(self) -> str:
        if self.text in ("clean", "mixed") or "+" in self.text:
            return self.text if self.text in ("clean", "mixed") else "mixed"
        return self.text.split("/")[0]

    @property
    def name(self) -> str:
        return self.text.split("@")[0].split(":")[0]

    @property
    def level(self) -> float | None:
        parts = self.parts()
        return parts[0][1] if len(parts) == 1 else None

    def resolved(self) -> str | dict | list[dict]:
        """What the episodes' perturbations are, besides the episode seed: ``"clean"``; for
        ``mixed``, the input- and output-side pools it draws from; else each perturbation in
        the order written, as its name, implementation version and full parameters after the
        level and the explicit ones (``Perturbation.resolved``)."""
        if self.text == "clean":
            return "clean"
        if self.text == "mixed":
            return {"mixed": {side: [P.make(n).resolved() for n in names]
                              for side, names in (("input", P.INPUT_SIDE),
                                                  ("output", P.OUTPUT_SIDE))}}
        return [P.make(n, level=lvl, **params).resolved() for n, lvl, params in self.parts()]

    @property
    def slug(self) -> str:
        """A readable, file-name-safe label: each name with its main parameter's value
        (``action-gaussian-sigma0.3``); the same for every spelling of the same perturbation."""
        if self.text in ("clean", "mixed"):
            return self.text
        labels = []
        for item in self.resolved():
            main = P.registry()[item["name"]].level_param
            labels.append(f"{item['name'].replace('/', '-')}-{main}{item['params'][main]:g}")
        return "_plus_".join(labels)


def episode_seed(base_seed: int, suite: str, task: int, index: int) -> int:
    """Seed of episode ``index`` of a task: independent of the policy and the perturbation."""
    digest = hashlib.sha256(f"{base_seed}/{suite}/{task}/{index}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


@dataclass(frozen=True)
class EnvSettings:
    """How the env is built and run for an evaluation (a recorded part of every cell)."""

    resolution: int = 128  # camera height = width the policy sees, pixels
    lite: bool = True  # shadows and reflections off
    fast_visuals: bool = True  # decimated visual meshes (physics untouched)
    n_action_steps: int = 5  # actions executed per policy query (the chunk's first k)
    max_steps: int | None = None  # episode step limit; None: the suite's LIBERO limit
    physics: str = "lean"  # control loop, "lean" or "robosuite" (the same states, bit for bit)
    msaa: bool = True  # the offscreen buffer's 4x multisampling (off: other frames, another cell)
    # episodes a worker steps in lockstep, the policy queried once for all of them on a batch of
    # this many rows: batched products round otherwise than batch 1, so > 1 is another cell
    envs_per_worker: int = 1

    def __post_init__(self):
        from robustvla.envs.libero_env import check_physics  # heavy: mujoco (robustvla.envs)

        check_physics(self.physics)
        if self.envs_per_worker < 1:
            raise ValueError(f"envs_per_worker must be >= 1, got {self.envs_per_worker}")


@dataclass(frozen=True)
class Cell:
    """One grid cell: ``episodes`` paired episodes of ``policy`` on (suite, task) under ``perturbation``."""

    policy: str  # policy spec: "expert", "random", a checkpoint folder, or "mlflow:<run_id>"
    policy_version: str  # content hash / run id+step: results of different versions never mix
    suite: str
    task: int
    perturbation: str = "clean"
    episodes: int = 50
    base_seed: int = 0
    env: EnvSettings = field(default_factory=EnvSettings)

    def __post_init__(self):
        from robustvla import envs  # heavy: mujoco

        envs.check_task(self.suite, self.task)
        PerturbationSpec(self.perturbation)
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")

    def to_params(self) -> dict:
        d = asdict(self)
        d["env"] = asdict(self.env)
        if self.env.envs_per_worker == 1:  # one env per worker: the params (and key) cells had before lockstep runs
            d["env"].pop("envs_per_worker")
        return d

    @property
    def key(self) -> str:
        """Folder name of the cell's results: ``<suite>_t<task>_<perturbation slug>_<hash>``.

        The hash covers what the episodes depend on: policy and policy version, suite, task,
        base seed, env settings, the simulation's version (``envs.ENV_VERSION``) and the
        perturbation as resolved (names, implementation versions, full parameters), not as
        written: ``action/gaussian``, ``action/gaussian@0.15`` and
        ``action/gaussian:sigma=0.3`` are one cell, and a new implementation version is a
        new cell. ``episodes`` is left out: episode ``i`` is the same episode whatever the
        count, so a cell can grow. So is ``env.physics``: the lean and robosuite control loops
        give the same states bit for bit (``tests/test_lean_physics.py``), so their episodes
        are one cell."""
        from robustvla import envs  # heavy: mujoco

        spec = PerturbationSpec(self.perturbation)
        params = self.to_params()
        params.pop("episodes")
        params["env"].pop("physics")
        params["perturbation"] = spec.resolved()
        params["env_version"] = envs.ENV_VERSION
        blob = json.dumps(params, sort_keys=True)
        h = hashlib.sha256(blob.encode()).hexdigest()[:12]
        return f"{self.suite}_t{self.task}_{spec.slug}_{h}"

    def episode(self, index: int) -> tuple[int, int]:
        """(init state, episode seed) of episode ``index``."""
        return index % N_INIT_STATES, episode_seed(self.base_seed, self.suite, self.task, index)
