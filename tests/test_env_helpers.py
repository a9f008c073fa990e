"""Small env helpers without the LIBERO simulator: the state's axis-angle convention, the
body-tree and geom look-ups, and the one pinhole projection."""

from __future__ import annotations

import math
from types import SimpleNamespace

import mujoco
import numpy as np

from robustvla.envs import geometry as G
from robustvla.envs.camera import project
from robustvla.envs.libero_env import quat_to_axis_angle


def hand_written_axis_angle(q):
    """The conversion LiberoEnv used before it called robosuite's ``quat2axisangle``."""
    q = np.asarray(q, dtype=np.float64)
    w = float(np.clip(q[3], -1.0, 1.0))
    den = math.sqrt(max(1.0 - w * w, 0.0))
    if den < 1e-10:
        return np.zeros(3)
    return q[:3] * 2.0 * math.acos(w) / den


def test_axis_angle_keeps_the_libero_state_convention():
    rng = np.random.default_rng(0)
    random = rng.normal(size=(500, 4))
    random /= np.linalg.norm(random, axis=1, keepdims=True)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    tiny = np.geomspace(1e-12, 1e-3, 200)[:, None]
    near_identity = np.concatenate([axes * np.sin(tiny / 2), np.cos(tiny / 2)], axis=1)
    near_pi = np.concatenate([axes * np.cos(tiny / 2), np.sin(tiny / 2) * rng.choice([-1, 1], (200, 1))], axis=1)
    exact = np.array([[0, 0, 0, 1.0], [0, 0, 0, -1.0], [1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1e-17, 1.0]])
    quats = np.concatenate([random, -random, near_identity, -near_identity, near_pi, exact])
    for q in quats:
        got = quat_to_axis_angle(q)
        np.testing.assert_allclose(got, hand_written_axis_angle(q), rtol=0, atol=1e-12)
        assert np.array_equal(got, hand_written_axis_angle(q))  # and bit for bit
    q = np.array([0.0, 0.0, 0.0, 1.5])
    quat_to_axis_angle(q)
    assert q[3] == 1.5  # robosuite clips w in place: the caller's array is left alone
    # w < 0 keeps its angle in (pi, 2 pi] (no sign flip to the short rotation)
    assert np.linalg.norm(quat_to_axis_angle([1.0, 0, 0, -0.1])) > math.pi


TREE = """<mujoco><worldbody>
  <body name="a"><geom size=".1"/>
    <body name="a1"><geom size=".05" contype="0" conaffinity="0"/><body name="a11"><geom type="box" size=".1 .2 .3"/></body></body>
  </body>
  <body name="b" pos="1 0 0"><geom size=".1"/></body>
  <camera name="cam" pos="0 -1 1" xyaxes="1 0 0 0 0.7071 0.7071" fovy="60"/>
</worldbody></mujoco>"""


def hand_walk_up(m, body):
    while int(m.body_parentid[body]) != 0:
        body = int(m.body_parentid[body])
    return body


def test_body_tree_and_collision_geoms():
    m = mujoco.MjModel.from_xml_string(TREE)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    a, a1, a11, b = (m.body(n).id for n in ("a", "a1", "a11", "b"))
    assert [G.root_body(m, x) for x in range(m.nbody)] == [hand_walk_up(m, x) for x in range(m.nbody)]
    assert G.root_body(m, a11) == a and G.root_body(m, b) == b
    assert G.subtree_bodies(m, a).tolist() == [a, a1, a11] and G.subtree_bodies(m, a1).tolist() == [a1, a11]
    assert G.collision_geoms(m, G.subtree_bodies(m, a)).tolist() == [0, 2]  # a1's geom does not collide
    corners = G.geom_box_corners(m, d, [2])
    np.testing.assert_allclose(corners.min(0), d.geom_xpos[2] - [0.1, 0.2, 0.3])
    np.testing.assert_allclose(corners.max(0), d.geom_xpos[2] + [0.1, 0.2, 0.3])
    box = np.array([[0.0, 0.0], [1.0, 2.0]])
    assert G.distance_to_box(np.array([0.5, 1.0, 9.0]), box) == 0.0
    assert math.isclose(G.distance_to_box(np.array([4.0, 6.0]), box), 5.0)
    np.testing.assert_allclose(G.rect_distance(np.array([[4.0, 6.0], [-1.0, 1.0]]), box[:1], box[1:]), [[5.0], [1.0]])


def test_one_projection_for_upright_and_env_frames():
    m = mujoco.MjModel.from_xml_string(TREE)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    sim = SimpleNamespace(model=SimpleNamespace(camera_name2id=lambda n: m.camera(n).id, cam_fovy=m.cam_fovy), data=d)
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.3, 0.1]])
    upright = project(sim, points, "cam", 64)
    mirrored = project(sim, points, "cam", 64, mirrored=True)
    np.testing.assert_allclose(upright[0], [32.0, 32.0], atol=1e-9)  # it looks at the origin from (0, -1, 1)
    assert upright[2, 0] < 32.0  # a point higher up (and further away) is higher in the image
    assert upright[1, 1] > 32.0 > mirrored[1, 1]  # +x is to the right upright, to the left in env frames
    np.testing.assert_array_equal(mirrored[:, 0], upright[:, 0])
    np.testing.assert_allclose(mirrored[:, 1], 64 - upright[:, 1])
    # the hand-written copy that Fig. 2's arrow used
    f = 0.5 * 64 / math.tan(math.radians(60.0) / 2)
    p = (points - d.cam_xpos[0]) @ d.cam_xmat[0].reshape(3, 3)
    old = np.stack([32 - f * p[:, 1] / -p[:, 2], 64 - (32 + f * p[:, 0] / -p[:, 2])], axis=1)
    np.testing.assert_allclose(mirrored, old, rtol=0, atol=1e-9)
