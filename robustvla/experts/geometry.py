"""Privileged scene geometry read from the MuJoCo model and data (never from images).

Everything is in the world frame, metres. An object is a body subtree (a LIBERO object's root
body and its descendants); its shape is the union of its *collision* geoms (those with a
non-zero ``contype`` or ``conaffinity``), whose surface points are taken from mesh vertices,
box corners, or sampled rims of cylinders/capsules/spheres.

The body-tree and geom look-ups are :mod:`robustvla.envs.geometry`'s, on the env's model.

Example (needs the LIBERO simulator):
    >>> import robustvla.envs as envs
    >>> env = envs.make("libero_spatial", task=0, render_every=10**6, cameras=("image",))  # doctest: +SKIP
    >>> _ = env.reset(seed=0)  # doctest: +SKIP
    >>> lo, hi = object_aabb(env, "plate_1")  # doctest: +SKIP
    >>> bool(hi[2] > lo[2])  # doctest: +SKIP
    True
"""

from __future__ import annotations

import mujoco
import numpy as np

from robustvla.envs import geometry as EG

_CIRCLE = np.stack([np.cos(np.linspace(0, 2 * np.pi, 16, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 16, endpoint=False))], 1)


def _m(env):
    return env.sim.model._model


def _d(env):
    return env.sim.data._data


def body_id(env, name: str) -> int:
    """MuJoCo body id of a LIBERO object/fixture (by LIBERO name) or of a body (by MuJoCo name)."""
    rs = env.robosuite_env
    if name in rs.obj_body_id:
        return int(rs.obj_body_id[name])
    bid = mujoco.mj_name2id(_m(env), mujoco.mjtObj.mjOBJ_BODY, name)
    if bid < 0:
        raise ValueError(f"unknown body {name!r}")
    return int(bid)


def root_body(env, body: int) -> int:
    """The top-level body (a child of the world) that ``body`` belongs to."""
    return EG.root_body(_m(env), body)


def subtree_bodies(env, root: int) -> np.ndarray:
    """Ids of ``root`` and all bodies below it."""
    return EG.subtree_bodies(_m(env), root)


def collision_geoms(env, name: str) -> np.ndarray:
    """Collision geom ids of object ``name`` (its whole body subtree)."""
    return EG.collision_geoms(_m(env), subtree_bodies(env, body_id(env, name)))


def _geom_pose(env, gid: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """One geom's type, size, world rotation (3, 3) and world position at the current state."""
    m, d = _m(env), _d(env)
    return int(m.geom_type[gid]), m.geom_size[gid], d.geom_xmat[gid].reshape(3, 3), d.geom_xpos[gid]


def _mesh_vertices(env, gid: int) -> np.ndarray:
    """The local vertices (n, 3) of a mesh geom."""
    m = _m(env)
    mid = int(m.geom_dataid[gid])
    a, n = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
    return m.mesh_vert[a : a + n]


def geom_points(env, gid: int) -> np.ndarray:
    """Surface points (N, 3), world frame, of one geom at the current state."""
    t, size, R, p = _geom_pose(env, gid)
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        local = _mesh_vertices(env, gid)
    elif t == mujoco.mjtGeom.mjGEOM_BOX:
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size
    elif t in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
        r, h = size[0], size[1]
        ring = np.concatenate([_CIRCLE * r, np.zeros((16, 1))], 1)
        local = np.concatenate([ring + [0, 0, h], ring - [0, 0, h]])
        if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            local = np.concatenate([local, [[0, 0, h + r], [0, 0, -h - r]]])
    elif t in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        s = size if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID else np.full(3, size[0])
        local = np.concatenate([np.eye(3) * s, -np.eye(3) * s])
    else:  # planes and height fields: no finite extent worth using
        return np.empty((0, 3))
    return np.asarray(local) @ R.T + p


def object_points(env, name: str) -> np.ndarray:
    """Surface points (N, 3) of all of object ``name``'s collision geoms, world frame."""
    pts = [geom_points(env, g) for g in collision_geoms(env, name)]
    pts = [p for p in pts if len(p)]
    if not pts:
        raise ValueError(f"object {name!r} has no collision geoms")
    return np.concatenate(pts)


def object_aabb(env, name: str) -> tuple[np.ndarray, np.ndarray]:
    """World axis-aligned bounding box ``(lo, hi)`` of object ``name``'s collision geoms."""
    pts = object_points(env, name)
    return pts.min(0), pts.max(0)


def geom_boxes(env, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Per collision geom of object ``name``, its world AABB: ``(lo, hi)``, each (k, 3)."""
    boxes = [geom_points(env, g) for g in collision_geoms(env, name)]
    boxes = [b for b in boxes if len(b)]
    if not boxes:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.stack([b.min(0) for b in boxes]), np.stack([b.max(0) for b in boxes])


def geom_obb(env, gid: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Oriented bounding box of one geom at the current state: ``(centre (3,), rotation (3, 3),
    half sizes (3,))`` in the world frame (None for planes and height fields)."""
    t, size, R, p = _geom_pose(env, gid)
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        v = _mesh_vertices(env, gid)
        lo, hi = v.min(0), v.max(0)
        return p + R @ ((lo + hi) / 2), R, (hi - lo) / 2
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return np.array(p), R, np.array(size[:3])
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return np.array(p), R, np.array([size[0], size[0], size[1]])
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return np.array(p), R, np.array([size[0], size[0], size[1] + size[0]])
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.array(p), R, np.full(3, size[0])
    if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return np.array(p), R, np.array(size[:3])
    return None


def object_obbs(env, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Oriented boxes of object ``name``'s collision geoms: centres (k, 3), rotations (k, 3, 3),
    half sizes (k, 3)."""
    boxes = [b for b in (geom_obb(env, g) for g in collision_geoms(env, name)) if b is not None]
    if not boxes:
        return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3))
    c, R, h = zip(*boxes)
    return np.stack(c), np.stack(R), np.stack(h)


def obb_distance(points: np.ndarray, obbs) -> np.ndarray:
    """Euclidean distances (n, k) from points (n, 3) to oriented boxes ``(centres, rotations,
    halves)`` (0 inside a box)."""
    c, R, h = obbs
    if not len(c):
        return np.full((len(points), 0), np.inf)
    local = np.einsum("kji,nkj->nki", R, points[:, None, :] - c[None])  # R^T (p - c)
    return np.linalg.norm(np.maximum(np.abs(local) - h[None], 0.0), axis=-1)


def obb_xy_distance(xy: np.ndarray, obbs) -> np.ndarray:
    """Horizontal distances (n, k) from points ``xy`` (n, 2) to oriented boxes: each point is
    taken at the height of each box's centre (exact for boxes that stand upright)."""
    c, R, h = obbs
    if not len(c):
        return np.full((len(xy), 0), np.inf)
    diff = np.zeros((len(xy), len(c), 3))
    diff[..., :2] = xy[:, None, :] - c[None, :, :2]
    local = np.einsum("kji,nkj->nki", R, diff)
    return np.linalg.norm(np.maximum(np.abs(local) - h[None], 0.0), axis=-1)


def footprint(points: np.ndarray, step_deg: float = 3.0) -> tuple[float, float, float]:
    """Narrowest horizontal width of a point set: ``(yaw, width, length)``.

    ``yaw`` (rad, in [0, pi)) is the world-xy direction across which the set is narrowest
    (where a parallel gripper should close), ``width`` the extent along it and ``length``
    the extent along the perpendicular."""
    xy = points[:, :2] - points[:, :2].mean(0)
    best = (0.0, np.inf, 0.0)
    for a in np.deg2rad(np.arange(0.0, 180.0, step_deg)):
        u = np.array([np.cos(a), np.sin(a)])
        v = np.array([-u[1], u[0]])
        w = float(np.ptp(xy @ u))
        if w < best[1]:
            best = (float(a), w, float(np.ptp(xy @ v)))
    return best


def contacts_between(env, geoms_a: np.ndarray, geoms_b: np.ndarray) -> int:
    """Number of active contacts between two geom sets."""
    d = _d(env)
    if d.ncon == 0:
        return 0
    g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]
    a, b = np.isin(g1, geoms_a), np.isin(g2, geoms_b)
    a2, b2 = np.isin(g2, geoms_a), np.isin(g1, geoms_b)
    return int(np.sum((a & b) | (a2 & b2)))


def penetration(env, geoms_a: np.ndarray, geoms_b: np.ndarray | None = None) -> float:
    """Deepest penetration (m, >= 0) among contacts of ``geoms_a`` with ``geoms_b`` (any geom
    when None); contacts report ``dist < 0`` when geoms overlap."""
    d = _d(env)
    worst = 0.0
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if g1 in geoms_a:
            other = g2
        elif g2 in geoms_a:
            other = g1
        else:
            continue
        if geoms_b is not None and other not in geoms_b:
            continue
        worst = max(worst, -float(c.dist))
    return worst
