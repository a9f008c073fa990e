"""Any MuJoCo scene in a Rerun recording, in 3D: its geometry once, its body poses every step.

:class:`MujocoScene` reads a compiled ``mujoco.MjModel``: the geoms the renderer draws (found
with ``mjv_updateScene`` under the renderer's visual options, so collision geoms hidden by
their group and invisible geoms are left out, and decimated visual meshes are logged as the
renderer shows them) are logged once, static, each under its body:

- ``<root>/<body>``: the body's world pose (``rr.Transform3D``), static for bodies welded to
  the world, per step for the others;
- ``<root>/<body>/<geom>``: the geom's pose in its body (static) and its shape: ``rr.Mesh3D``
  from the model's mesh arrays, ``rr.Boxes3D`` (boxes, planes), ``rr.Ellipsoids3D`` (spheres,
  ellipsoids), ``rr.Capsules3D``, ``rr.Cylinders3D``; colour from the geom's rgba, or its
  material's (a textured material: the texture's mean colour);
- ``<root>/cameras/<camera>``: each model camera as a pinhole frustum at its pose.

Works for any env that exposes its model and data (:func:`model_and_data`): LIBERO's robosuite
``sim`` and raw ``model``/``data`` attributes (the FR5 twin).

Example:
    >>> import mujoco, rerun as rr
    >>> xml = '<mujoco><worldbody><body name="ball" pos="0 0 1"><freejoint/><geom size="0.1"/></body></worldbody></mujoco>'
    >>> model = mujoco.MjModel.from_xml_string(xml); data = mujoco.MjData(model)
    >>> mujoco.mj_forward(model, data)
    >>> stream = rr.RecordingStream("robustvla_doctest")
    >>> scene = MujocoScene(stream, model, data)
    >>> scene.log_state(data)
    >>> sorted(scene.body_paths.values())
    ['world/scene/ball']
"""

from __future__ import annotations

import re

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

G = mujoco.mjtGeom
PLANE_HALF_EXTENT = 2.0  # metres: an infinite plane (size 0) is drawn this large
TEXROLE_RGB = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)  # MuJoCo's: a geom rgba that differs overrides its material


def model_and_data(env) -> tuple[mujoco.MjModel, mujoco.MjData] | None:
    """The ``(MjModel, MjData)`` of an env (its ``unwrapped``): raw ``model``/``data``
    attributes, or a robosuite ``sim``; None for an env that is not a MuJoCo scene."""
    base = getattr(env, "unwrapped", env)
    model, data = getattr(base, "model", None), getattr(base, "data", None)
    if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
        return model, data
    sim = getattr(base, "sim", None)
    if sim is not None:
        model, data = getattr(sim.model, "_model", None), getattr(sim.data, "_data", None)
        if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
            return model, data
    return None


def render_option(env) -> mujoco.MjvOption | None:
    """The visual options the env renders with (robosuite's offscreen context), if it has any."""
    base = getattr(env, "unwrapped", env)
    ctx = getattr(getattr(base, "sim", None), "_render_context_offscreen", None)
    return getattr(ctx, "vopt", None)


def scene_blueprint(eye: tuple[np.ndarray, np.ndarray] | None = None, root: str = "world") -> rrb.Blueprint:
    """The default layout of a rollout recording: the 3D scene (seen from ``eye``, a position and
    a look target, e.g. :meth:`MujocoScene.camera_eye`; a room's walls hide it from Rerun's own
    default eye, outside the scene's bounds), the camera streams, and the actions."""
    controls = rrb.EyeControls3D(position=eye[0], look_target=eye[1], eye_up=[0, 0, 1]) if eye is not None else None
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=root, name="scene", eye_controls=controls),
            rrb.Vertical(rrb.Grid(rrb.Spatial2DView(origin="cameras", contents="cameras/**", name="cameras")),
                         rrb.TimeSeriesView(origin="action", name="actions"), row_shares=[3, 2]),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def visible_geoms(model: mujoco.MjModel, data: mujoco.MjData, option: mujoco.MjvOption | None = None) -> list[int]:
    """Ids of the geoms ``mjv_updateScene`` draws under ``option`` (MuJoCo's defaults: groups
    0-2), in id order; geoms with zero alpha are left out."""
    return list(_visible_geom_colours(model, data, option))


def _visible_geom_colours(model: mujoco.MjModel, data: mujoco.MjData, option: mujoco.MjvOption | None) -> dict[int, np.ndarray]:
    """{geom id: rgba} of :func:`visible_geoms`, in id order."""
    opt = option if option is not None else mujoco.MjvOption()
    scn = mujoco.MjvScene(model, maxgeom=max(model.ngeom, 1) + 1000)
    cam = mujoco.MjvCamera()
    mujoco.mjv_updateScene(model, data, opt, None, cam, int(mujoco.mjtCatBit.mjCAT_STATIC | mujoco.mjtCatBit.mjCAT_DYNAMIC), scn)
    ids = {int(g.objid) for g in scn.geoms[: scn.ngeom] if g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM)}
    colours = geom_colours(model, sorted(ids))
    return {g: c for g, c in colours.items() if c[3] > 0}


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int, prefix: str) -> str:
    name = mujoco.mj_id2name(model, obj, i) or f"{prefix}_{i}"
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", name)


def _quat_xyzw(wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, np.float64)
    return np.array([x, y, z, w], np.float32)


TEXTURE_SAMPLES = 1 << 16  # texels averaged per texture: a 2048 x 2048 floor has 4M, and its mean colour needs far fewer


def _texture_mean(model: mujoco.MjModel, tex: int) -> np.ndarray:
    """The mean colour of texture ``tex`` (rgba, alpha 1), over an evenly strided sample of at
    most ``TEXTURE_SAMPLES`` texels."""
    adr, n = int(model.tex_adr[tex]), int(model.tex_nchannel[tex])
    texels = int(model.tex_width[tex]) * int(model.tex_height[tex])
    stride = max(1, texels // TEXTURE_SAMPLES)
    stride += stride % 2 == 0 and stride > 1  # odd: no aliasing with a pattern of even period (checkers, stripes)
    pix = np.asarray(model.tex_data[adr : adr + texels * n]).reshape(-1, n)[::stride]
    rgb = pix[:, :3].mean(axis=0, dtype=np.float64) / 255.0 if n >= 3 else np.repeat(pix.mean(dtype=np.float64) / 255.0, 3)
    return np.concatenate([rgb, [1.0]]).astype(np.float32)


def _rgba(model: mujoco.MjModel, g: int, texture_means: dict[int, np.ndarray]) -> np.ndarray:
    """The geom's colour as the renderer picks it: its own rgba unless it is the default and it
    has a material (whose texture, if any, contributes its mean colour; ``texture_means`` caches
    them by texture id)."""
    rgba = np.array(model.geom_rgba[g], np.float32)
    mat = int(model.geom_matid[g])
    if mat < 0 or not np.allclose(rgba, DEFAULT_GEOM_RGBA):
        return rgba
    rgba = np.array(model.mat_rgba[mat], np.float32)
    texids = np.atleast_1d(model.mat_texid[mat])
    tex = int(texids[TEXROLE_RGB]) if texids.size > TEXROLE_RGB else int(texids[0])
    if tex >= 0:
        if tex not in texture_means:
            texture_means[tex] = _texture_mean(model, tex)
        rgba = rgba * texture_means[tex]
    return rgba


def geom_colours(model: mujoco.MjModel, geoms) -> dict[int, np.ndarray]:
    """{geom id: its rgba as the renderer picks it} for ``geoms``, each texture's mean computed once."""
    texture_means: dict[int, np.ndarray] = {}
    return {int(g): _rgba(model, int(g), texture_means) for g in geoms}


def _vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a triangle mesh."""
    tri = verts[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(verts)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_n)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return (normals / np.where(norm > 0, norm, 1.0)).astype(np.float32)


def geom_archetype(model: mujoco.MjModel, g: int, color) -> object | None:
    """The Rerun archetype of geom ``g`` in its own frame; None for a type not drawn (height
    fields, SDFs)."""
    t, size = int(model.geom_type[g]), np.asarray(model.geom_size[g], np.float32)
    colors = [color]
    if t == G.mjGEOM_MESH:
        m = int(model.geom_dataid[g])
        va, vn, fa, fn = (int(x[m]) for x in (model.mesh_vertadr, model.mesh_vertnum, model.mesh_faceadr, model.mesh_facenum))
        verts = np.asarray(model.mesh_vert[va : va + vn], np.float32)
        faces = np.asarray(model.mesh_face[fa : fa + fn], np.uint32)
        return rr.Mesh3D(vertex_positions=verts, triangle_indices=faces, vertex_normals=_vertex_normals(verts, faces), albedo_factor=color)
    if t == G.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=[size], colors=colors, fill_mode="solid")
    if t == G.mjGEOM_PLANE:
        hx, hy = (float(s) if s > 0 else PLANE_HALF_EXTENT for s in size[:2])
        return rr.Boxes3D(half_sizes=[[hx, hy, 0.001]], centers=[[0, 0, -0.001]], colors=colors, fill_mode="solid")
    if t == G.mjGEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=colors, fill_mode="solid")
    if t == G.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size], colors=colors, fill_mode="solid")
    if t == G.mjGEOM_CAPSULE:  # Rerun's runs from the origin along +z, MuJoCo's is centred
        return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]], colors=colors)
    if t == G.mjGEOM_CYLINDER:
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=colors, fill_mode="solid")
    return None


class MujocoScene:
    """Logs one MuJoCo model to a Rerun stream: :meth:`log_geometry` (static, done at
    construction) and :meth:`log_state` (the moving bodies' and cameras' poses, per step)."""

    def __init__(self, stream: rr.RecordingStream, model: mujoco.MjModel, data: mujoco.MjData, root: str = "world/scene",
                 option: mujoco.MjvOption | None = None, cameras: bool = True):
        self.stream, self.model, self.root, self.cameras = stream, model, root.rstrip("/"), bool(cameras)
        self.colours = _visible_geom_colours(model, data, option)
        self.geoms = list(self.colours)
        bodies = sorted({int(model.geom_bodyid[g]) for g in self.geoms})
        self.body_paths = {b: f"{self.root}/{_name(model, mujoco.mjtObj.mjOBJ_BODY, b, 'body')}" for b in bodies}
        # a body welded to the world and not a mocap body never moves during an episode
        self.moving = [b for b in bodies if b != 0 and (int(model.body_weldid[b]) != 0 or int(model.body_mocapid[b]) >= 0)]
        self.moving_cameras = [c for c in range(model.ncam) if int(model.body_weldid[model.cam_bodyid[c]]) != 0] if self.cameras else []
        self.log_geometry(data)

    def log_geometry(self, data: mujoco.MjData) -> None:
        """Every visible geom's shape and pose in its body, the static bodies' poses and the cameras (all static)."""
        m, log = self.model, self.stream.log
        for g in self.geoms:
            arch = geom_archetype(m, g, self.colours[g])
            if arch is None:
                continue
            path = f"{self.body_paths[int(m.geom_bodyid[g])]}/{_name(m, mujoco.mjtObj.mjOBJ_GEOM, g, 'geom')}"
            log(path, rr.Transform3D(translation=np.asarray(m.geom_pos[g], np.float32), quaternion=_quat_xyzw(m.geom_quat[g])), arch, static=True)
        for b, path in self.body_paths.items():
            if b not in self.moving:
                log(path, self._body_pose(data, b), static=True)
        if self.cameras:
            for c in range(m.ncam):
                fovy = float(m.cam_fovy[c])
                pinhole = rr.Pinhole(fov_y=np.deg2rad(fovy), aspect_ratio=1.0, width=64, height=64, camera_xyz=rr.ViewCoordinates.RUB, image_plane_distance=0.1)
                log(self._camera_path(c), pinhole, static=True)
                if c not in self.moving_cameras:
                    log(self._camera_path(c), self._camera_pose(data, c), static=True)

    def log_state(self, data: mujoco.MjData) -> None:
        """The poses of the moving bodies and cameras at the stream's current time."""
        for b in self.moving:
            self.stream.log(self.body_paths[b], self._body_pose(data, b))
        for c in self.moving_cameras:
            self.stream.log(self._camera_path(c), self._camera_pose(data, c))

    def camera_eye(self, data: mujoco.MjData, name: str | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """(position, a point 1 m ahead) of camera ``name`` (default: the model's first camera
        fixed to the world), to look at the scene as that camera does; None without one."""
        ids = [self.model.camera(name).id] if name is not None else [c for c in range(self.model.ncam) if c not in self.moving_cameras]
        if not ids:
            return None
        pos, mat = np.asarray(data.cam_xpos[ids[0]], np.float64), np.asarray(data.cam_xmat[ids[0]], np.float64).reshape(3, 3)
        return pos, pos - mat[:, 2]  # a MuJoCo camera looks along its -z axis

    def _camera_path(self, c: int) -> str:
        return f"{self.root}/cameras/{_name(self.model, mujoco.mjtObj.mjOBJ_CAMERA, c, 'camera')}"

    @staticmethod
    def _body_pose(data: mujoco.MjData, b: int) -> rr.Transform3D:
        return rr.Transform3D(translation=np.asarray(data.xpos[b], np.float32), quaternion=_quat_xyzw(data.xquat[b]))

    @staticmethod
    def _camera_pose(data: mujoco.MjData, c: int) -> rr.Transform3D:
        return rr.Transform3D(translation=np.asarray(data.cam_xpos[c], np.float32), mat3x3=np.asarray(data.cam_xmat[c], np.float32).reshape(3, 3))
