"""3D Rerun recordings of MuJoCo scenes: the generic logger, LIBERO and FR5 recordings, and
``robustvla view --replay`` (an evaluated episode re-simulated into a recording)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import rerun as rr
import rerun.experimental as rrx

from robustvla import envs
from robustvla.cli import main
from robustvla.eval.harness import policy_version, run_cells
from robustvla.eval.rollout import RandomPolicy, rollout
from robustvla.eval.specs import Cell, EnvSettings
from robustvla.track import MujocoScene, Recording
from robustvla.track.mujoco_rerun import TEXTURE_SAMPLES, geom_archetype, geom_colours, model_and_data, visible_geoms
from robustvla.track.replay import replay_episode, replay_verdict
from robustvla.track.rerun_rec import verify_rrd

SHAPES_XML = """
<mujoco>
  <asset><mesh name="tet" vertex="0 0 0  1 0 0  0 1 0  0 0 1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1"/>
    <camera name="top" pos="0 0 3"/>
    <body name="arm" pos="0 0 1">
      <joint name="hinge" type="hinge" axis="0 1 0"/>
      <geom name="box" type="box" size="0.1 0.2 0.3"/>
      <geom name="ball" type="sphere" size="0.1" pos="0 0 0.5"/>
      <geom name="capsule" type="capsule" size="0.05 0.2"/>
      <geom name="cylinder" type="cylinder" size="0.05 0.2"/>
      <geom name="egg" type="ellipsoid" size="0.1 0.2 0.3"/>
      <geom name="tet" type="mesh" mesh="tet" rgba="1 0 0 1"/>
      <geom name="collision" type="box" size="0.1 0.1 0.1" group="3"/>
      <geom name="invisible" type="box" size="0.1 0.1 0.1" rgba="1 1 1 0"/>
    </body>
  </worldbody>
</mujoco>
"""


def entity_paths(rrd) -> set[str]:
    return set(rrx.RrdReader(str(rrd)).store().schema().entity_paths())


def temporal_translations(rrd, entity: str) -> np.ndarray:
    """Every per-step ``Transform3D`` translation logged at ``entity``, in stream order."""
    rows = []
    for chunk in rrx.RrdReader(str(rrd)).store().stream().to_chunks():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            if "Transform3D:translation" in batch.schema.names:
                rows += [np.asarray(v).reshape(3) for v in batch.column("Transform3D:translation").to_pylist() if v is not None]
    return np.array(rows)


TEXTURED_XML = """
<mujoco>
  <asset>
    <texture name="small" type="2d" builtin="checker" rgb1="1 0 0" rgb2="0 0 1" width="{small}" height="{small}"/>
    <texture name="big" type="2d" builtin="checker" rgb1="1 1 0" rgb2="0 0 0" width="{big}" height="{big}"/>
    <material name="small" texture="small" rgba="1 1 1 0.5"/>
    <material name="big" texture="big"/>
  </asset>
  <worldbody>
    <geom name="plain" type="box" size="0.1 0.1 0.1" material="small" rgba="0 1 0 1"/>
    <geom name="small" type="box" size="0.1 0.1 0.1" material="small"/>
    <geom name="big" type="box" size="0.1 0.1 0.1" material="big"/>
  </worldbody>
</mujoco>
"""


def test_a_textured_geom_takes_its_texture_mean_times_its_material_colour():
    big = 4 * int(TEXTURE_SAMPLES ** 0.5)  # 16x the texels averaged: the strided sample
    model = mujoco.MjModel.from_xml_string(TEXTURED_XML.format(small=16, big=big))
    colours = geom_colours(model, range(model.ngeom))
    np.testing.assert_allclose(colours[model.geom("plain").id], [0, 1, 0, 1])  # its own rgba overrides the material
    np.testing.assert_allclose(colours[model.geom("small").id], [0.5, 0, 0.5, 0.5], atol=1e-6)  # every texel averaged
    np.testing.assert_allclose(colours[model.geom("big").id], [0.5, 0.5, 0, 1], atol=0.01)


def test_shapes_of_a_model_and_only_what_the_renderer_draws(tmp_path):
    model = mujoco.MjModel.from_xml_string(SHAPES_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in visible_geoms(model, data)]
    assert names == ["floor", "box", "ball", "capsule", "cylinder", "egg", "tet"]  # group 3 and alpha 0 left out
    kinds = {n: type(geom_archetype(model, model.geom(n).id, [1, 1, 1, 1])).__name__ for n in names}
    assert kinds == {"floor": "Boxes3D", "box": "Boxes3D", "ball": "Ellipsoids3D", "capsule": "Capsules3D",
                     "cylinder": "Cylinders3D", "egg": "Ellipsoids3D", "tet": "Mesh3D"}
    path = tmp_path / "shapes.rrd"
    stream = rr.RecordingStream("robustvla_test")
    stream.save(str(path))
    scene = MujocoScene(stream, model, data)
    for step in range(3):
        data.qpos[0] = 0.5 * step
        mujoco.mj_forward(model, data)
        stream.set_time("step", sequence=step)
        scene.log_state(data)
    stream.flush()
    stream.disconnect()
    verify_rrd(path)
    paths = entity_paths(path)
    assert {"/world/scene/arm/tet", "/world/scene/world/floor"} <= paths and "/world/scene/arm/collision" not in paths
    assert scene.moving == [model.body("arm").id]  # the world body is logged once, static
    assert len(temporal_translations(path, "/world/scene/arm")) == 3
    eye, target = scene.camera_eye(data)  # the world-fixed camera, looking down its -z axis
    np.testing.assert_allclose(eye, [0, 0, 3])
    np.testing.assert_allclose(target, [0, 0, 2])


@pytest.fixture(scope="module")
def libero_replay(tmp_path_factory):
    """One 10-step random-policy LIBERO episode evaluated at 64 px, then re-simulated into a recording."""
    root = tmp_path_factory.mktemp("results")
    cell = Cell(policy="random", policy_version=policy_version("random"), suite="libero_spatial", task=0, episodes=1,
                env=EnvSettings(resolution=64, max_steps=10, n_action_steps=5))
    run_cells([cell], root, log_mlflow=False, progress=False)
    record_file = root / cell.key / "episodes" / "00000.json"
    rrd, record = replay_episode(record_file)
    return record_file, rrd, record


def test_replay_reproduces_the_evaluated_episode(libero_replay):
    record_file, rrd, record = libero_replay
    assert rrd == record_file.parent.parent / "recordings" / "replay_00000.rrd" and rrd.is_file()
    assert record["reproduced"] and record["length"] == 10
    assert record["recorded_on"] == record["machine"] and replay_verdict(record) == "as recorded"


def test_replay_verdict_names_the_machines_when_only_the_actions_differ():
    """Another CPU keeps outcome and length but not the action digest: the verdict says so and
    names both machines; a changed outcome is a mismatch, and an unnamed recorder is said to be."""
    other = {"reproduced": False, "same_outcome": True, "machine": "AMD EPYC, 2 cores, no GPU", "recorded_on": "Intel Xeon, 2 cores, no GPU"}
    assert replay_verdict(other) == ("same outcome and length, other actions (recorded on Intel Xeon, 2 cores, no GPU, re-run on AMD EPYC, 2 cores, no GPU:"
                                     " floating point differs across CPUs and library builds)")
    changed = {**other, "same_outcome": False, "recorded_on": ""}
    assert replay_verdict(changed).startswith("NOT as recorded (recorded on a machine the record does not name, re-run on AMD EPYC")


def test_libero_recording_verifies_and_holds_the_robot(libero_replay):
    _, rrd, _ = libero_replay
    verify_rrd(rrd)
    paths = entity_paths(rrd)
    robot = {f"/world/scene/robot0_link{i}" for i in range(8)} | {"/world/scene/gripper0_leftfinger", "/world/scene/gripper0_rightfinger"}
    assert robot <= paths
    assert any(p.startswith("/world/scene/robot0_link7/") for p in paths)  # its geometry
    assert {"/cameras/image/observed", "/cameras/image/rendered", "/cameras/image2/observed", "/cameras/image2/rendered",
            "/world/eef_path", "/action/executed/x", "/action/policy/gripper"} <= paths
    link7 = temporal_translations(rrd, "/world/scene/robot0_link7")
    assert len(link7) == 11  # every step and the final state
    assert np.ptp(link7, axis=0).max() > 1e-4  # the arm moves
    assert len(temporal_translations(rrd, "/world/scene/table")) == 0  # static, logged once


def test_scene_logging_reads_only_and_can_be_turned_off(tmp_path):
    env = envs.make("fr5", task=0, resolution=64, render_every=1)
    try:
        env.reset(seed=0)
        state = env.unwrapped.get_sim_state().copy()
        with Recording(tmp_path / "off.rrd", scene3d=False) as rec:
            rec.log_scene(env)
        assert not any(p.startswith("/world/scene") for p in entity_paths(tmp_path / "off.rrd"))
        with Recording(tmp_path / "on.rrd") as rec:
            rec.set_step(0)
            rec.log_scene(env)
        assert np.array_equal(env.unwrapped.get_sim_state(), state)
        assert model_and_data(env)[0] is env.unwrapped.model
    finally:
        env.close()


def test_fr5_recording_verifies_and_holds_the_arm(tmp_path):
    env = envs.make("fr5", task=0, resolution=64, render_every=1)
    path = tmp_path / "fr5.rrd"
    try:
        with Recording(path) as rec:
            rollout(env, RandomPolicy(env.action_space, chunk_size=5, seed=0, scale=0.5), seed=0, max_steps=10, n_action_steps=5, recording=rec)
    finally:
        env.close()
    verify_rrd(path)
    paths = entity_paths(path)
    assert {f"/world/scene/link{i}" for i in range(1, 7)} | {"/world/scene/finger_left", "/world/scene/finger_right", "/world/scene/bowl"} <= paths
    assert {"/cameras/image/observed", "/cameras/image2/rendered"} <= paths
    assert len(temporal_translations(path, "/world/scene/link6")) == 11


def test_view_replay_command(libero_replay, tmp_path, capsys):
    record_file, _, _ = libero_replay
    out = tmp_path / "again.rrd"
    assert main(["view", "--replay", str(record_file), "--out", str(out), "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert "as recorded" in printed and "NOT" not in printed and str(out) in printed
    verify_rrd(out)
    assert main(["view", "--replay", str(tmp_path / "nope.json")]) == 2
    assert "is not an episode record" in capsys.readouterr().err
