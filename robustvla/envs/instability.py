"""Simulator instability: detect it in MuJoCo and end the episode as a recorded failure.

Unstable: a NaN/inf state, a MuJoCo instability warning (``mjWARN_BADQACC`` and friends,
counted in ``data.warning``), MuJoCo's automatic reset after one (simulated time going
backwards), or an exception from the controller on such a state.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

import gymnasium as gym
import mujoco
import numpy as np

log = logging.getLogger(__name__)

_WARNINGS = ("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL")


def warning_counts(sim) -> tuple[int, ...]:
    """How often MuJoCo flagged a bad qacc / qpos / qvel (``data.warning[...].number``)."""
    d = sim.data._data
    return tuple(int(d.warning[getattr(mujoco.mjtWarning, w)].number) for w in _WARNINGS)


def sim_instability(sim, counts_before: tuple[int, ...] | None = None, time_before: float | None = None) -> str | None:
    """Why the simulation is unstable, or None.

    Unstable: non-finite qpos/qvel/qacc, a MuJoCo instability warning counted since
    ``counts_before``, or simulated time going backwards (MuJoCo resets the data itself
    after a bad acceleration, so the state then is finite but meaningless)."""
    d = sim.data._data
    if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() and np.isfinite(d.qacc).all()):
        return "non-finite state"
    now = warning_counts(sim)
    before = counts_before or (0, 0, 0)
    for name, a, b in zip(_WARNINGS, now, before):
        if a > b:
            return name
    if time_before is not None and d.time < time_before:
        return "mujoco auto-reset"
    return None


@contextlib.contextmanager
def mujoco_warnings_to_log(sink: list[str] | None = None) -> Iterator[None]:
    """Route MuJoCo's warnings to ``logging`` (and ``sink``) instead of stdout and a
    ``MUJOCO_LOG.TXT`` in the working directory, for the duration of the block."""
    previous = mujoco.get_mju_user_warning()

    def handler(msg: str) -> None:
        log.warning("MuJoCo: %s", msg)
        if sink is not None:
            sink.append(str(msg))

    mujoco.set_mju_user_warning(handler)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


class GuardInstability(gym.Wrapper):
    """End the episode on a simulator instability: ``terminated=True``, reward 0,
    ``info["failure_reason"] = "sim_instability"`` and ``info["instability"]`` (why); no
    exception escapes for it. MuJoCo's warnings of the step are ``info["sim_warnings"]``.

    Works on any env whose ``unwrapped`` has a robosuite ``sim``; on others it passes steps
    through. The observation of a step that raised keeps the last frame (``info["rendered"]``
    False) and the state with non-finite entries zeroed.

    Example (needs the LIBERO simulator):
        >>> import numpy as np, robustvla.envs as envs
        >>> env = GuardInstability(envs.make("libero_spatial", task=0, resolution=64))  # doctest: +SKIP
        >>> _ = env.reset(seed=0, options={"init_state": 0})  # doctest: +SKIP
        >>> env.unwrapped.sim.data.qvel[:] = np.nan  # doctest: +SKIP
        >>> env.step(np.zeros(7))[4]["failure_reason"]  # doctest: +SKIP
        'sim_instability'
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._t = 0
        self._pixels: dict[str, np.ndarray] | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._t = 0
        obs, info = self.env.reset(seed=seed, options=options)
        self._remember(obs)
        return obs, info

    def step(self, action):
        sim = getattr(self.env.unwrapped, "sim", None)
        if sim is None:
            return self.env.step(action)
        counts, time_before = warning_counts(sim), float(sim.data.time)
        messages: list[str] = []
        failure = None
        try:
            with mujoco_warnings_to_log(messages):
                obs, reward, terminated, truncated, info = self.env.step(action)
        except Exception as err:
            if sim_instability(sim, counts, time_before) is None:
                raise  # not the simulator's doing
            failure = f"{type(err).__name__}: {err}"
            obs, reward, terminated, truncated, info = self._failed_step()
        info = dict(info)
        why = sim_instability(sim, counts, time_before) or failure
        if why is not None:
            terminated, reward = True, 0.0
            info.update(success=False, is_success=False, failure_reason="sim_instability", instability=why)
        if messages:
            info["sim_warnings"] = messages
        self._t += 1
        self._remember(obs)
        return obs, reward, terminated, truncated, info

    def _remember(self, obs) -> None:
        if isinstance(obs, dict) and "pixels" in obs:
            self._pixels = obs["pixels"]

    def _failed_step(self):
        base = self.env.unwrapped
        try:
            pos = np.nan_to_num(base.agent_pos())
        except Exception:
            pos = np.zeros(8, dtype=np.float32)
        obs = {"agent_pos": pos.astype(np.float32), "task": getattr(base, "instruction", "")}
        if self._pixels is not None:
            obs["pixels"] = {k: v.copy() for k, v in self._pixels.items()}
        info = {"success": False, "is_success": False, "rendered": False,
                "step": getattr(base, "step_count", self._t + 1), "init_state": getattr(base, "init_state_index", None)}
        return obs, 0.0, True, False, info


__all__ = ["GuardInstability", "mujoco_warnings_to_log", "sim_instability", "warning_counts"]
