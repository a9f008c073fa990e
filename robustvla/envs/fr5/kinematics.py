"""The Fairino FR5's published kinematics (standard DH, the FR5 manual) and its DH chain in numpy.

============ ======== ======= ========= ===============
joint        a (mm)   d (mm)  alpha     link mass (kg)
============ ======== ======= ========= ===============
J1           0        152     pi/2      4.64
J2           -425     0       0         10.08
J3           -395     0       0         2.71
J4           0        102     pi/2      1.56
J5           0        102     -pi/2     1.56
J6           0        100     0         0.36
============ ======== ======= ========= ===============

Joint limits (deg): J1 +-175, J2 -265..+85, J3 +-162, J4 -265..+85, J5 and J6 +-175; maximum
joint speeds 3.15 rad/s (J1-J3) and 3.2 rad/s (J4-J6); payload 5 kg, reach 922 mm. The joint
variable of the DH table is the joint angle itself (no offsets).

Standard DH: ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, flange ``= T_1 ... T_6`` in the
base frame.

Example:
    >>> import numpy as np
    >>> T = dh_forward(np.zeros(6))
    >>> np.round(T[:3, 3], 3).tolist()   # at zero the arm lies stretched along the base's -x
    [-0.82, -0.202, 0.05]
"""

from __future__ import annotations

import math

import numpy as np

#: standard DH table, metres and radians, J1..J6
DH_A = (0.0, -0.425, -0.395, 0.0, 0.0, 0.0)
DH_D = (0.152, 0.0, 0.0, 0.102, 0.102, 0.100)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
#: link masses (kg), J1..J6
LINK_MASS = (4.64, 10.08, 2.71, 1.56, 1.56, 0.36)
#: joint limits (rad), J1..J6
JOINT_LIMITS = tuple((math.radians(lo), math.radians(hi)) for lo, hi in
                     ((-175, 175), (-265, 85), (-162, 162), (-265, 85), (-175, 175), (-175, 175)))
#: maximum joint speeds (rad/s), J1..J6
MAX_JOINT_SPEED = (3.15, 3.15, 3.15, 3.2, 3.2, 3.2)
REACH = 0.922  # m, published
PAYLOAD = 5.0  # kg, published
N_JOINTS = 6


def _rz(q: float) -> np.ndarray:
    c, s = math.cos(q), math.sin(q)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _trans(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def dh_link(i: int, q: float) -> np.ndarray:
    """``T_i(q) = Rz(q) Tz(d_i) Tx(a_i) Rx(alpha_i)`` of joint ``i`` (0-based)."""
    return _rz(q) @ _trans(DH_A[i], 0.0, DH_D[i]) @ _rx(DH_ALPHA[i])


def dh_forward(q) -> np.ndarray:
    """The flange pose (4 x 4, base frame, metres) at joint angles ``q`` (6,)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (N_JOINTS,):
        raise ValueError(f"expected {N_JOINTS} joint angles, got shape {q.shape}")
    T = np.eye(4)
    for i in range(N_JOINTS):
        T = T @ dh_link(i, float(q[i]))
    return T


def within_limits(q, tol: float = 0.0) -> bool:
    """Whether every joint angle of ``q`` is inside its published range (widened by ``tol`` rad)."""
    q = np.asarray(q, dtype=np.float64)
    lo, hi = np.array(JOINT_LIMITS).T
    return bool(np.all(q >= lo - tol) and np.all(q <= hi + tol))


__all__ = ["DH_A", "DH_ALPHA", "DH_D", "JOINT_LIMITS", "LINK_MASS", "MAX_JOINT_SPEED", "N_JOINTS", "PAYLOAD",
           "REACH", "dh_forward", "dh_link", "within_limits"]
