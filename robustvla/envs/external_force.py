"""The external force (paper appendix A.3): a push on the robot's end effector in MuJoCo.

robosuite runs ``control_timestep / model_timestep`` (here 25) physics substeps per control
step and never clears ``data.xfrc_applied``, so a force set before ``env.step`` acts on
every substep of that control step; :class:`PushEndEffector` clears it after.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np

from robustvla import perturbations as P
from robustvla.envs.libero_env import LiberoEnv
from robustvla.envs.wrappers import start_episode

FORCE = "environment/external_force"


class EndEffectorForce:
    """Push the robot's end-effector body with a world-frame force (N) for one control step.

    Example:
        >>> import numpy as np, robustvla.envs as envs
        >>> env = envs.make("libero_spatial", task=0, resolution=64, render_every=10**6)  # doctest: +SKIP
        >>> _ = env.reset(seed=0, options={"init_state": 0})  # doctest: +SKIP
        >>> push = EndEffectorForce(env)  # doctest: +SKIP
        >>> push.set([200.0, 0.0, 0.0]); _ = env.step(np.zeros(7)); push.clear()  # doctest: +SKIP
        >>> env.sim.data.xfrc_applied[push.body_id].tolist()  # doctest: +SKIP
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """

    def __init__(self, env: LiberoEnv):
        self.env = env

    @property
    def body_id(self) -> int:
        robot = self.env.robosuite_env.robots[0]
        return int(self.env.sim.model.body_name2id(robot.robot_model.eef_name))

    def set(self, force: Sequence[float]) -> None:
        """Apply ``force`` (3,) at the end-effector body's centre of mass until :meth:`clear`."""
        xfrc = self.env.sim.data.xfrc_applied
        xfrc[self.body_id, :3] = np.asarray(force, dtype=np.float64)
        xfrc[self.body_id, 3:] = 0.0

    def clear(self) -> None:
        self.env.sim.data.xfrc_applied[self.body_id, :] = 0.0


class PushEndEffector(gym.Wrapper):
    """Apply an ``environment/external_force`` perturbation: the force of step ``t``
    (``force_at(t)``) pushes the end effector during step ``t``, reported as
    ``info["external_force"]`` on every step (zeros between pushes).

    Example (needs the LIBERO simulator):
        >>> import numpy as np, robustvla.envs as envs
        >>> from robustvla import perturbations as P
        >>> push = P.make(FORCE, interval_min=1, interval_max=1)  # the first push at step 1
        >>> env = PushEndEffector(envs.make("libero_spatial", task=0, resolution=64), push)  # doctest: +SKIP
        >>> _ = env.reset(seed=0, options={"init_state": 0})  # doctest: +SKIP
        >>> [env.step(np.zeros(7))[4]["external_force"].tolist() for _ in range(2)]  # doctest: +SKIP
        [[0.0, 0.0, 0.0], [200.0, 0.0, 0.0]]
    """

    def __init__(self, env: gym.Env, perturbation: P.Perturbation):
        if getattr(perturbation, "name", None) != FORCE:
            raise ValueError(f"PushEndEffector takes an {FORCE} perturbation, got {perturbation!r}")
        if not isinstance(env.unwrapped, LiberoEnv):
            raise TypeError(f"environment perturbations need a LIBERO env, got {type(env.unwrapped).__name__}")
        super().__init__(env)
        self.perturbation = perturbation
        self.push = EndEffectorForce(env.unwrapped)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        start_episode([self.perturbation], seed)
        self._t = 0
        self.push.clear()
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        force = np.asarray(self.perturbation.force_at(self._t), dtype=np.float64)
        self.push.set(force)
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        finally:
            self.push.clear()
        self._t += 1
        info = dict(info)
        info["external_force"] = force
        return obs, reward, terminated, truncated, info

    def restore(self) -> None:
        """No force left applied."""
        self.push.clear()


__all__ = ["FORCE", "EndEffectorForce", "PushEndEffector"]
