"""Differential inverse kinematics for the FR5: a 6-d end-effector delta to joint position targets.

Each control step the controller turns the delta ``(dp, dr)`` of the grip site (world frame;
``dp`` in m, ``dr`` an axis-angle in rad) into a joint step by damped least squares on
MuJoCo's site Jacobian (``mj_jacSite``)::

    dq = J^T (J J^T + lambda^2 I)^-1 [dp; dr],   lambda = 0.02

evaluated at its joint reference ``q_ref`` (the joints it last commanded, in the readings'
coordinates). ``dq`` is scaled down as a whole so that no joint exceeds its maximum speed over
the step (published: 3.15 / 3.2 rad/s), ``q_ref + dq`` is clipped to the joint limits and kept
within ``max_lead`` (0.2 rad) of the joint readings (no wind-up while blocked), and the servos
are driven to it. Joint readings may carry a calibration bias ``b`` (``q_read = q + b``,
:meth:`DiffIKController.set_bias`): the controller plans and reports in reading coordinates,
the servos settle where the readings equal the command, i.e. at ``q_ref - b``.

Example:
    >>> import mujoco, numpy as np
    >>> from robustvla.envs.fr5.model import scene_xml
    >>> m = mujoco.MjModel.from_xml_string(scene_xml(0)); d = mujoco.MjData(m)
    >>> c = DiffIKController(m)
    >>> d.qpos[c.qpos_adr] = HOME
    >>> c.reset(d)
    >>> q = c.step(d, np.array([0.0, 0.0, -0.01, 0.0, 0.0, 0.0]))
    >>> bool(np.abs(q - HOME).max() < 0.05)
    True
"""

from __future__ import annotations

import mujoco
import numpy as np

from robustvla.envs.fr5.kinematics import JOINT_LIMITS, MAX_JOINT_SPEED, N_JOINTS

CONTROL_DT = 0.05  # s: 20 Hz, LIBERO's control rate
DAMPING_LAMBDA = 0.02
MAX_LEAD = 0.2  # rad
#: the start configuration: grip site about (0.42, 0.0, 0.22) m above the table, tool pointing down
HOME = np.array([-0.2453, -1.7147, 2.0977, -1.9538, -1.5708, 0.0])


class DiffIKController:
    """Damped-least-squares differential IK on the grip site ``site`` (see the module)."""

    def __init__(self, model: mujoco.MjModel, site: str = "tcp", dt: float = CONTROL_DT,
                 damping: float = DAMPING_LAMBDA, max_lead: float = MAX_LEAD):
        self.model = model
        self.data = mujoco.MjData(model)  # the controller's own kinematics (of the readings)
        self.site = model.site(site).id
        self.qpos_adr = np.array([model.joint(f"j{i + 1}").qposadr[0] for i in range(N_JOINTS)])
        self.dof_adr = np.array([model.joint(f"j{i + 1}").dofadr[0] for i in range(N_JOINTS)])
        self.lo, self.hi = np.array(JOINT_LIMITS).T
        self.max_step = np.asarray(MAX_JOINT_SPEED) * float(dt)
        self.damping, self.max_lead = float(damping), float(max_lead)
        self.bias = np.zeros(N_JOINTS)
        self.q_ref = np.zeros(N_JOINTS)
        self._jp = np.zeros((3, model.nv))
        self._jr = np.zeros((3, model.nv))

    def set_bias(self, bias) -> None:
        """Joint-reading calibration bias (rad, (6,)): ``q_read = q + bias``."""
        bias = np.asarray(bias, dtype=np.float64)
        if bias.shape != (N_JOINTS,):
            raise ValueError(f"expected a ({N_JOINTS},) bias, got shape {bias.shape}")
        self.bias = bias.copy()

    def readings(self, data: mujoco.MjData) -> np.ndarray:
        """The joint readings: true joint angles plus the calibration bias."""
        return np.array(data.qpos[self.qpos_adr]) + self.bias

    def reset(self, data: mujoco.MjData) -> None:
        """Take the current readings as the reference (after a reset or a state restore)."""
        self.q_ref = self.readings(data)

    def site_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grip-site position (3,) and rotation (3, 3) at joint angles ``q`` (forward kinematics)."""
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)
        return np.array(self.data.site_xpos[self.site]), np.array(self.data.site_xmat[self.site]).reshape(3, 3)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """The grip site's 6 x 6 Jacobian (translation rows, then rotation) at ``q``."""
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_jacSite(self.model, self.data, self._jp, self._jr, self.site)
        return np.concatenate([self._jp[:, self.dof_adr], self._jr[:, self.dof_adr]])

    def joint_step(self, q: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """The damped-least-squares joint step for a 6-d site delta at ``q``, speed-limited."""
        J = self.jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + self.damping ** 2 * np.eye(6), np.asarray(delta, dtype=np.float64))
        scale = np.max(np.abs(dq) / self.max_step)
        return dq / scale if scale > 1.0 else dq

    def clip(self, q_target: np.ndarray, q_read: np.ndarray) -> np.ndarray:
        """``q_target`` inside the joint limits and within ``max_lead`` of the readings."""
        q = np.clip(q_target, q_read - self.max_lead, q_read + self.max_lead)
        return np.clip(q, self.lo, self.hi)

    def step(self, data: mujoco.MjData, delta: np.ndarray) -> np.ndarray:
        """Advance the reference by one control step of ``delta``; the servo targets (true joint
        coordinates: the reference minus the bias)."""
        q_read = self.readings(data)
        self.q_ref = self.clip(self.q_ref + self.joint_step(self.q_ref, delta), q_read)
        return np.clip(self.q_ref - self.bias, self.lo, self.hi)


__all__ = ["CONTROL_DT", "DiffIKController", "HOME", "MAX_LEAD"]
