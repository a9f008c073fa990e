"""Decimated visual meshes: physics untouched, fewer faces, cached once, frames still alike."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from robustvla.envs import fast_visuals as fv

# ---------------------------------------------------------------------------- helpers


def _sphere(subdivisions: int = 4) -> fv.Mesh:
    """Icosphere (5120 faces at 4 subdivisions) with spherical texture coordinates and normals."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.05)
    v = np.asarray(s.vertices, dtype=np.float64)
    uv = np.stack([np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi) + 0.5, np.arccos(np.clip(v[:, 2] / 0.05, -1, 1)) / np.pi], 1)
    return fv.Mesh(v, np.asarray(s.faces, dtype=np.int64), uv, v / np.linalg.norm(v, axis=1, keepdims=True))


@pytest.fixture()
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("ROBUSTVLA_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture()
def mesh_files(tmp_path) -> dict[str, Path]:
    m = _sphere()
    out = {}
    for ext in ("msh", "obj", "stl"):
        out[ext] = tmp_path / f"sphere.{ext}"
        fv.write_mesh(out[ext], m)
    out["small"] = tmp_path / "small.msh"
    fv.write_mesh(out["small"], _sphere(2))  # 320 faces: under MIN_FACES
    return out


def _toy_xml(files: dict[str, Path]) -> str:
    """A falling body with visual and collision meshes, visual classes set through defaults."""
    return f"""
<mujoco model="toy">
  <compiler angle="radian" inertiagrouprange="0 0"/>
  <default>
    <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>
  </default>
  <asset>
    <texture name="tex" type="2d" builtin="checker" width="32" height="32" rgb1="1 0 0" rgb2="0 0 1"/>
    <material name="textured" texture="tex"/>
    <mesh name="vis_textured" file="{files['msh']}"/>
    <mesh name="vis_childclass" file="{files['obj']}"/>
    <mesh name="collision" file="{files['stl']}"/>
    <mesh name="shared" file="{files['obj']}" scale="1.1 1.1 1.1"/>
    <mesh name="massive_visual" file="{files['msh']}" scale="0.9 0.9 0.9"/>
    <mesh name="small" file="{files['small']}"/>
  </asset>
  <worldbody>
    <geom type="plane" size="1 1 0.1"/>
    <body name="ball" pos="0 0 0.3">
      <freejoint/>
      <geom type="mesh" mesh="vis_textured" class="visual" material="textured"/>
      <geom type="mesh" mesh="collision"/>
      <geom type="mesh" mesh="shared" class="visual"/>
      <geom type="mesh" mesh="shared" density="500"/>
      <geom type="mesh" mesh="massive_visual" contype="0" conaffinity="0" group="0"/>
      <geom type="mesh" mesh="small" class="visual"/>
      <body name="child" pos="0.1 0 0" childclass="visual">
        <joint type="hinge" axis="0 1 0"/>
        <geom type="box" size="0.02 0.02 0.02" contype="1" conaffinity="1" group="0"/>
        <geom type="mesh" mesh="vis_childclass"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def _trajectory(model, steps: int = 200, state: np.ndarray | None = None) -> np.ndarray:
    """qpos after each of ``steps`` mj_steps (zero controls) from ``state`` = [time, qpos, qvel]."""
    import mujoco

    data = mujoco.MjData(model)
    if state is not None:
        data.time = state[0]
        data.qpos[:] = state[1 : 1 + model.nq]
        data.qvel[:] = state[1 + model.nq : 1 + model.nq + model.nv]
    out = []
    for _ in range(steps):
        mujoco.mj_step(model, data)
        out.append(data.qpos.copy())
    return np.array(out)


def _assert_same_physics(xml_a: str, xml_b: str, steps: int = 200, state: np.ndarray | None = None):
    """Compile both, compare everything physics reads, and step both: identical qpos."""
    import mujoco

    a, b = mujoco.MjModel.from_xml_string(xml_a), mujoco.MjModel.from_xml_string(xml_b)
    assert (a.nbody, a.ngeom, a.njnt, a.nq, a.nv, a.nu, a.nmesh) == (b.nbody, b.ngeom, b.njnt, b.nq, b.nv, b.nu, b.nmesh)
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos", "body_quat", "geom_type", "geom_contype", "geom_conaffinity", "geom_group"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    collide = (a.geom_contype != 0) | (a.geom_conaffinity != 0)
    for field in ("geom_size", "geom_pos", "geom_quat", "geom_dataid", "geom_friction", "geom_margin"):
        np.testing.assert_array_equal(getattr(a, field)[collide], getattr(b, field)[collide], err_msg=field)
    col_mesh = np.unique(a.geom_dataid[collide & (a.geom_type == mujoco.mjtGeom.mjGEOM_MESH)])
    np.testing.assert_array_equal(a.mesh_facenum[col_mesh], b.mesh_facenum[col_mesh])
    traj = _trajectory(a, steps, state)
    assert np.isfinite(traj).all()
    np.testing.assert_array_equal(traj, _trajectory(b, steps, state))
    return a, b


def _visual_faces(model) -> int:
    import mujoco

    vis = (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH) & (model.geom_contype == 0) & (model.geom_conaffinity == 0)
    return int(model.mesh_facenum[model.geom_dataid[vis]].sum())


# ---------------------------------------------------------------------------- unit tests


def test_a_mesh_files_digest_is_hashed_once_per_machine_and_again_when_it_changes(cache, tmp_path, monkeypatch):
    src = tmp_path / "mesh.obj"
    src.write_bytes(b"v 0 0 0\n" * 1000)
    first = fv._digest_cached(src)
    assert first == fv._file_digest(src)
    file_digest = fv._file_digest
    monkeypatch.setattr(fv, "_DIGESTS", {})  # a fresh process: only the on-disk index remembers
    monkeypatch.setattr(fv, "_file_digest", lambda p: pytest.fail("hashed again"))
    assert fv._digest_cached(src) == first
    monkeypatch.setattr(fv, "_file_digest", file_digest)
    monkeypatch.setattr(fv, "_DIGESTS", {})
    src.write_bytes(b"v 1 1 1\n" * 1001)  # new content, size and mtime: a new key
    assert fv._digest_cached(src) == fv._file_digest(src) != first
    (entry,) = [p for p in fv._digest_index().iterdir() if fv._digest_cached(src) in p.read_text()]
    entry.write_text("torn")  # a damaged entry is hashed again, not trusted
    monkeypatch.setattr(fv, "_DIGESTS", {})
    assert fv._digest_cached(src) == fv._file_digest(src)


def test_cache_is_keyed_by_the_version():
    # decimated meshes of another version are never read back
    assert fv.FAST_VISUALS_VERSION in str(fv.cache_dir())


@pytest.mark.parametrize("ext", ["msh", "obj", "stl"])
def test_mesh_files_round_trip(tmp_path, ext):
    m = _sphere(2)
    path = tmp_path / f"m.{ext}"
    fv.write_mesh(path, m)
    back = fv.read_mesh(path)
    tri_a = m.vertices[m.faces]
    tri_b = back.vertices[back.faces]
    np.testing.assert_allclose(tri_b, tri_a, atol=1e-6)
    if ext != "stl":
        np.testing.assert_allclose(back.uv[back.faces], m.uv[m.faces], atol=1e-6)


def test_decimation_keeps_original_vertices_and_texture_coordinates():
    m = _sphere()
    small = fv.decimate(m, ratio=0.2, keep_uv=True, min_keep=100)
    assert 0.15 * len(m.faces) <= len(small.faces) <= 0.3 * len(m.faces)
    f = small.faces
    assert f.min() >= 0 and f.max() < len(small.vertices)
    assert ((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])).all()
    # every kept vertex is an original one, with its own texture coordinate
    original = {tuple(r) for r in np.round(np.hstack([m.vertices, m.uv]), 9)}
    assert all(tuple(r) in original for r in np.round(np.hstack([small.vertices, small.uv]), 9))
    # and the shape is still a sphere of radius 5 cm
    np.testing.assert_allclose(np.linalg.norm(small.vertices, axis=1), 0.05, rtol=1e-6)
    assert small.normals is not None and np.allclose(np.linalg.norm(small.normals, axis=1), 1.0)


def test_only_visual_only_meshes_are_replaced_and_physics_is_identical(cache, mesh_files):
    import xml.etree.ElementTree as ET

    xml = _toy_xml(mesh_files)
    plan = fv.visual_only_meshes(ET.fromstring(xml))
    # collision / shared-with-collision / inertia-contributing meshes stay; 'small' is a plan
    # candidate but is left alone for its face count
    assert set(plan) == {"vis_textured", "vis_childclass", "small"}
    assert plan["vis_textured"] is True and plan["vis_childclass"] is False  # uv kept only when textured
    out = fv.simplify_visual_meshes(xml)
    files = {m.get("name"): m.get("file") for m in ET.fromstring(out).iter("mesh")}
    replaced = {n for n, f in files.items() if str(cache) in f}
    assert replaced == {"vis_textured", "vis_childclass"}
    a, b = _assert_same_physics(xml, out, steps=300)
    import mujoco

    for name in ("vis_textured", "vis_childclass"):
        i = mujoco.mj_name2id(a, mujoco.mjtObj.mjOBJ_MESH, name)
        assert a.mesh_facenum[i] == 5120 and b.mesh_facenum[i] <= 1.1 * max(fv.MIN_KEEP, fv.TARGET_RATIO * 5120)
    assert _visual_faces(b) < _visual_faces(a) - 8000
    # the body fell and landed: the trajectory compared above is not trivial
    assert _trajectory(a, 300)[-1][2] < 0.2


def test_cache_is_written_once_and_reused(cache, mesh_files, monkeypatch):
    first = fv.decimated_copy(mesh_files["msh"], keep_uv=True)
    assert first is not None and first.is_file() and first.parent == fv.cache_dir()
    stamp = first.stat().st_mtime_ns
    listing = sorted(p.name for p in first.parent.iterdir())
    assert not [n for n in listing if n.startswith(".")], "temporary files left behind"

    def boom(*args, **kwargs):
        raise AssertionError("decimated again")

    monkeypatch.setattr(fv, "decimate", boom)
    assert fv.decimated_copy(mesh_files["msh"], keep_uv=True) == first
    assert first.stat().st_mtime_ns == stamp
    assert sorted(p.name for p in first.parent.iterdir()) == listing
    # same content elsewhere: same cached copy (keyed by content, not by path)
    twin = mesh_files["msh"].with_name("twin.msh")
    twin.write_bytes(mesh_files["msh"].read_bytes())
    assert fv.decimated_copy(twin, keep_uv=True) == first
    # a mesh under the face threshold is left alone
    monkeypatch.undo()
    assert fv.decimated_copy(mesh_files["small"], keep_uv=True) is None


def test_scene_with_rangefinder_is_left_alone(cache, mesh_files):
    xml = _toy_xml(mesh_files).replace(
        "</worldbody>", '<site name="s" pos="0 0 1"/></worldbody><sensor><rangefinder site="s"/></sensor>'
    )
    assert fv.simplify_visual_meshes(xml) == xml


# ---------------------------------------------------------------------------- LIBERO (real sim)


@pytest.fixture(scope="module")
def fast_env(spatial_env, tmp_path_factory):
    """libero_spatial task 0 at 64 px with fast visuals (cache in a fresh folder)."""
    import robustvla.envs as envs

    old = os.environ.get("ROBUSTVLA_CACHE")
    os.environ["ROBUSTVLA_CACHE"] = str(tmp_path_factory.mktemp("fv_cache"))
    try:
        env = envs.make("libero_spatial", task=0, resolution=64, fast_visuals=True)
        yield env
        env.close()
    finally:
        if old is None:
            os.environ.pop("ROBUSTVLA_CACHE", None)
        else:
            os.environ["ROBUSTVLA_CACHE"] = old
        # robosuite makes a GL context current only when it creates it: hand it back
        spatial_env.sim._render_context_offscreen.gl_ctx.make_current()


def _agentview(env) -> np.ndarray:
    env.sim._render_context_offscreen.gl_ctx.make_current()  # one GL context per env
    return env.render()


@pytest.mark.slow
def test_libero_scene_physics_identical_and_5x_fewer_faces(spatial_env, fast_env):
    xml = spatial_env.robosuite_env.model.get_xml()
    out = fv.simplify_visual_meshes(xml)  # cached by the fast_env build: no decimation here
    import robustvla.envs as envs

    start = envs.init_states("libero_spatial", 0)[0]  # LIBERO's stored init state: a sane scene
    a, b = _assert_same_physics(xml, out, steps=50, state=start)
    assert _visual_faces(a) > 250_000
    assert _visual_faces(b) < _visual_faces(a) / 4.5
    assert _visual_faces(fast_env.sim.model._model) == _visual_faces(b)


@pytest.mark.slow
def test_libero_fast_visuals_same_states_similar_frames(spatial_env, fast_env):
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, size=(10, 7))
    for env in (spatial_env, fast_env):
        env.reset(seed=0, options={"init_state": 0})
        for act in actions:
            env.step(act)
    np.testing.assert_array_equal(spatial_env.get_sim_state(), fast_env.get_sim_state())
    full, fast = _agentview(spatial_env), _agentview(fast_env)
    diff = np.abs(full.astype(int) - fast.astype(int))
    assert not np.array_equal(full, fast)  # the decimated meshes are really drawn
    # measured 1.8 (libero_spatial) and 2.8 (libero_object) at 128 px; textures keep their place
    assert diff.mean() < 6.0, diff.mean()
    assert (diff.max(axis=2) > 64).mean() < 0.05
