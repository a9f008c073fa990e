"""What a MuJoCo camera sees: the pinhole projection of world points and a segmentation render.

Image conventions: an *upright* image is the camera's view with row 0 at the top (MuJoCo's
frame buffer flipped vertically); the env's frames (:class:`~robustvla.envs.LiberoEnv`,
lerobot's orientation) are MuJoCo's frame buffer rotated by 180 degrees, i.e. the upright
image mirrored left-right (``mirrored=True`` in :func:`project`).
"""

from __future__ import annotations

import contextlib

import mujoco
import numpy as np


def project(sim, points: np.ndarray, camera: str = "agentview", resolution: int = 128,
            mirrored: bool = False) -> np.ndarray:
    """(row, col) of world points in ``camera``'s square image of ``resolution`` pixels
    (pinhole model of the MuJoCo camera): the upright image, or the env's frames with
    ``mirrored=True``."""
    m, d = sim.model, sim.data
    cid = m.camera_name2id(camera)
    f = 0.5 * resolution / np.tan(np.radians(float(m.cam_fovy[cid])) / 2)
    p = (np.atleast_2d(points) - d.cam_xpos[cid]) @ d.cam_xmat[cid].reshape(3, 3)
    depth = -p[:, 2]  # MuJoCo cameras look along -z, y up
    row, col = resolution / 2 - f * p[:, 1] / depth, resolution / 2 + f * p[:, 0] / depth
    return np.stack([row, resolution - col if mirrored else col], axis=1)


def segmentation(sim, camera: str = "agentview", width: int = 128, height: int = 128) -> np.ndarray:
    """Geom id per pixel (-1: no geom) of ``camera``, in MuJoCo's (bottom-up) row order.

    robosuite's own ``render(segmentation=True)`` overflows under numpy 2; this decodes the
    id-colour frame with int32."""
    ctx = sim._render_context_offscreen
    if ctx is None:
        raise RuntimeError("segmentation needs the env's offscreen render context")
    from robosuite.utils import binding_utils  # robosuite is slow to import; LIBERO has loaded it by now

    lock = getattr(binding_utils, "_MjSim_render_lock", contextlib.nullcontext())
    with lock:
        ctx.gl_ctx.make_current()  # another env may have rendered since (robosuite does not switch)
        ctx.render(width=width, height=height, camera_id=sim.model.camera_name2id(camera), segmentation=True)
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb=rgb, depth=None, viewport=mujoco.MjrRect(0, 0, width, height), con=ctx.con)
    seg = rgb[..., 0].astype(np.int64) + (rgb[..., 1].astype(np.int64) << 8) + (rgb[..., 2].astype(np.int64) << 16)
    lut = np.full(ctx.scn.ngeom + 1, -1, dtype=np.int64)
    for i in range(ctx.scn.ngeom):
        g = ctx.scn.geoms[i]
        if g.segid != -1 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
            lut[g.segid + 1] = g.objid
    seg[(seg < 0) | (seg > ctx.scn.ngeom)] = 0
    return lut[seg]


def visible_pixels(sim, body_ids: dict[str, int], camera: str = "agentview", resolution: int = 128) -> dict[str, int]:
    """Pixels of each named body's subtree (its root body id) seen by ``camera``."""
    m = sim.model._model
    geom_root = m.body_rootid[m.geom_bodyid]
    seg = segmentation(sim, camera, resolution, resolution).ravel()
    seg = seg[seg >= 0]
    roots = geom_root[seg]
    return {name: int((roots == m.body_rootid[b]).sum()) for name, b in body_ids.items()}


__all__ = ["project", "segmentation", "visible_pixels"]
