"""Scene geometry read from a MuJoCo model and its data: body trees, collision geoms, boxes.

Plain functions of ``(model, data)`` (raw ``mujoco.MjModel`` / ``mujoco.MjData``, as
``env.sim.model._model`` / ``env.sim.data._data``), world frame, metres. The distractor
scene (:mod:`robustvla.envs.distractors`) and the scripted experts
(:mod:`robustvla.experts.geometry`) share them.

Example:
    >>> import mujoco
    >>> m = mujoco.MjModel.from_xml_string(
    ...     "<mujoco><worldbody><body name='a'><geom size='.1'/><body name='b'>"
    ...     "<geom size='.1' contype='0' conaffinity='0'/></body></body></worldbody></mujoco>")
    >>> root_body(m, 2), subtree_bodies(m, 1).tolist(), collision_geoms(m, [1, 2]).tolist()
    (1, [1, 2], [0])
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: the 8 corners of the unit cube [-1, 1]^3
_CUBE = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3)


def root_body(model, body: int) -> int:
    """The top-level body (a child of the world) that ``body`` belongs to (0 for the world)."""
    return int(model.body_rootid[body])


def subtree_bodies(model, root: int) -> np.ndarray:
    """Ids of ``root`` and all bodies below it (MuJoCo numbers a parent before its children)."""
    ids = [int(root)]
    inside = {int(root)}
    for b in range(int(root) + 1, model.nbody):
        if int(model.body_parentid[b]) in inside:
            ids.append(b)
            inside.add(b)
    return np.array(ids)


def collision_geoms(model, bodies: Sequence[int] | np.ndarray) -> np.ndarray:
    """Ids of the collision geoms (non-zero ``contype`` or ``conaffinity``) attached to ``bodies``."""
    mask = np.isin(model.geom_bodyid, np.asarray(bodies)) & ((model.geom_contype != 0) | (model.geom_conaffinity != 0))
    return np.flatnonzero(mask)


def geom_box_corners(model, data, geoms: Sequence[int] | np.ndarray) -> np.ndarray:
    """World corners of the geoms' local bounding boxes (``geom_aabb``), (8 * len, 3)."""
    pts = []
    for g in geoms:
        c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        R = data.geom_xmat[g].reshape(3, 3)
        pts.append(data.geom_xpos[g] + (c + _CUBE * h) @ R.T)
    return np.concatenate(pts) if pts else np.zeros((1, 3))


def rect_distance(xy: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distances (n, k) from points ``xy`` (n, 2) to axis-aligned rectangles ``[lo, hi]`` (k, 2)
    (0 inside)."""
    d = np.maximum(np.maximum(lo[None] - xy[:, None], xy[:, None] - hi[None]), 0.0)
    return np.linalg.norm(d, axis=-1)


def distance_to_box(xy: np.ndarray, box: np.ndarray) -> float:
    """Distance (m) from one point (its x, y) to one xy box ``[[x0, y0], [x1, y1]]`` (0 inside)."""
    return float(rect_distance(np.asarray(xy)[None, :2], box[:1], box[1:])[0, 0])


__all__ = ["collision_geoms", "distance_to_box", "geom_box_corners", "rect_distance", "root_body", "subtree_bodies"]
