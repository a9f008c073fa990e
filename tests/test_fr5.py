"""The FR5 twin: the MJCF's kinematics equal the published standard-DH chain, joint limits hold,
each task's success predicate, seeded resets, the gymnasium contract, and the scripted expert."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import robustvla.envs as envs
from robustvla.data.demos import DemoConfig, generate_demos, open_dataset, verify_dataset
from robustvla.envs.fr5 import FR5Env, TASKS
from robustvla.envs.fr5 import model as M
from robustvla.envs.fr5.kinematics import JOINT_LIMITS, LINK_MASS, MAX_JOINT_SPEED, dh_forward
from robustvla.envs.fr5.objects import OBJECTS
from robustvla.envs.fr5.tasks import PALETTE
from robustvla.experts.fr5 import make_expert, perturb_start

LO, HI = np.array(JOINT_LIMITS).T


@pytest.fixture(scope="module")
def bare():
    m = mujoco.MjModel.from_xml_string(M.scene_xml(0))
    return m, mujoco.MjData(m)


@pytest.fixture(scope="module")
def env():
    e = FR5Env(0, resolution=32)
    yield e
    e.close()


def flange_in_base(m, d, q):
    adr = [m.joint(f"j{i + 1}").qposadr[0] for i in range(6)]
    d.qpos[adr] = q
    mujoco.mj_kinematics(m, d)
    Rb, pb = d.body("base").xmat.reshape(3, 3), d.body("base").xpos
    s = d.site("flange")
    T = np.eye(4)
    T[:3, :3] = Rb.T @ s.xmat.reshape(3, 3)
    T[:3, 3] = Rb.T @ (s.xpos - pb)
    return T


# ------------------------------------------------------------------------------ the model
def test_flange_pose_equals_standard_dh_at_zero_and_random_joints(bare):
    m, d = bare
    rng = np.random.default_rng(0)
    qs = [np.zeros(6)] + [rng.uniform(LO, HI) for _ in range(25)]
    for q in qs:
        np.testing.assert_allclose(flange_in_base(m, d, q), dh_forward(q), atol=1e-9, rtol=0)
    # the DH chain itself: at zero the arm lies along the base's -x, a2 + a3 = -0.82 m out
    T0 = dh_forward(np.zeros(6))
    np.testing.assert_allclose(T0[:3, 3], [-0.820, -0.202, 0.050], atol=1e-12)


def test_published_masses_limits_and_speeds_are_in_the_model(bare):
    m, _ = bare
    for i in range(6):
        assert m.body(f"link{i + 1}").mass[0] == pytest.approx(LINK_MASS[i])
        np.testing.assert_allclose(m.joint(f"j{i + 1}").range, JOINT_LIMITS[i])
        np.testing.assert_allclose(m.actuator(f"a{i + 1}").ctrlrange, JOINT_LIMITS[i])
        assert m.jnt_limited[m.joint(f"j{i + 1}").id]
        dof = m.joint(f"j{i + 1}").dofadr[0]
        assert m.dof_armature[dof] == pytest.approx(M.ARMATURE[i]) and M.ARMATURE[i] > 0
        assert m.dof_damping[dof] == pytest.approx(M.DAMPING[i]) and M.DAMPING[i] > 0
    assert math.radians(175) == pytest.approx(JOINT_LIMITS[0][1]) and JOINT_LIMITS[1] == pytest.approx((math.radians(-265), math.radians(85)))
    assert MAX_JOINT_SPEED == (3.15, 3.15, 3.15, 3.2, 3.2, 3.2)
    stroke = 2 * m.joint("finger_left").range[1]
    assert stroke == pytest.approx(0.05) and m.joint("finger_right").range[1] == pytest.approx(0.025)
    assert m.ngeom > 0 and m.nmesh == 0  # primitives only


def test_joint_limits_and_speeds_are_enforced(env):
    env.reset(seed=0)
    ctrl = env.controller
    # the IK never commands beyond the limits, nor a step beyond the maximum speed
    far = ctrl.clip(np.full(6, 100.0), np.full(6, 100.0))
    assert np.all(far <= HI) and np.all(ctrl.clip(-far, -far) >= LO)
    step = ctrl.joint_step(ctrl.q_ref, np.array([0.5, 0.5, 0.5, 3.0, 3.0, 3.0]))
    assert np.all(np.abs(step) <= ctrl.max_step + 1e-12) and np.allclose(ctrl.max_step, np.array(MAX_JOINT_SPEED) * 0.05)
    # in the simulation: the wrist J6 started near a limit and yawed on towards it stops at it
    adr = ctrl.qpos_adr
    for start, yaw in ((HI[5] - math.radians(5), -1.0), (LO[5] + math.radians(5), 1.0)):  # tool down: +yaw turns J6 down
        env.reset(seed=0)
        env.data.qpos[adr[5]] = start
        env.restart_controller()
        seen = []
        for _ in range(30):
            env.step(np.array([0, 0, 0, 0, 0, yaw, -1.0]))
            seen.append(env.data.qpos[adr].copy())
        seen = np.array(seen)
        assert np.all(seen <= HI + 2e-3) and np.all(seen >= LO - 2e-3)
        bound = HI[5] if yaw < 0 else LO[5]
        assert abs(seen[-1, 5] - bound) < math.radians(1)  # it got there


# ------------------------------------------------------------------------------ tasks
def goal_position(e: FR5Env) -> np.ndarray:
    spec = e.spec_task
    plate = e.body_pose(spec.target)[0]
    if spec.relation == "on":
        return plate + [0.0, 0.0, OBJECTS["plate"].height]
    away = np.array([0.45, 0.0]) - plate[:2]
    away = away / np.linalg.norm(away) if np.linalg.norm(away) > 0.05 else np.array([0.0, 1.0])
    return np.r_[plate[:2] + (OBJECTS["plate"].radius + OBJECTS["cup"].radius + 0.03) * away, M.TABLE_TOP]


@pytest.mark.parametrize("task", range(4))
def test_success_predicate_true_after_placing_the_object_by_state_false_before(task):
    e = FR5Env(task, resolution=32, render_every=10**6)
    try:
        for seed in (0, 1):
            e.reset(seed=seed)
            assert not e.check_success()
            moved = e.spec_task.moved
            goal = goal_position(e)
            e.place_object(moved, goal + [0.12, 0.0, 0.0] if e.spec_task.relation == "on" else goal + [0.0, 0.0, 0.05])
            assert not e.check_success()  # beside the plate / in the air
            e.place_object(moved, goal)
            assert e.check_success()
            for _ in range(3):  # and it stays true at rest
                _, reward, terminated, _, info = e.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
            assert info["success"] and terminated and reward == 1.0
    finally:
        e.close()


def test_next_to_needs_the_cup_off_the_plate_and_close():
    e = FR5Env(3, resolution=32, render_every=10**6)
    try:
        e.reset(seed=2)
        plate = e.body_pose("plate")[0]
        e.place_object("cup", plate + [0, 0, OBJECTS["plate"].height])  # on the plate: not next to it
        assert not e.check_success()
        e.place_object("cup", plate + [0.13 + 0.09, 0.0, 0.0])  # 9 cm from the rim: too far
        assert not e.check_success()
    finally:
        e.close()


def test_seeded_reset_is_reproducible_and_seeds_differ(env):
    a, _ = env.reset(seed=11)
    sa = env.get_sim_state()
    b, _ = env.reset(seed=11)
    np.testing.assert_array_equal(sa, env.get_sim_state())
    for key in a["pixels"]:
        np.testing.assert_array_equal(a["pixels"][key], b["pixels"][key])
    np.testing.assert_array_equal(a["agent_pos"], b["agent_pos"])
    env.reset(seed=12)
    assert not np.array_equal(sa, env.get_sim_state())
    # evaluation placements: fixed per index, whatever the seed
    env.reset(seed=1, options={"init_state": 3})
    s3 = env.get_sim_state()
    env.reset(seed=2, options={"init_state": 3})
    np.testing.assert_array_equal(s3, env.get_sim_state())
    with pytest.raises(ValueError, match="init_state"):
        env.reset(options={"init_state": 50})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"bogus": 1})


def test_random_colors_are_seeded_and_restored_by_the_layout():
    e = FR5Env(1, resolution=32, render_every=10**6)
    try:
        e.reset(seed=0)
        first, layout = dict(e.colors), e.get_scene_layout()
        e.reset(seed=0)
        assert e.colors == first and len(set(first.values())) == 2
        seen = set()
        for s in range(1, 8):
            e.reset(seed=s)
            seen.add(tuple(sorted(e.colors.items())))
        assert len(seen) > 3
        e.set_scene_layout(layout)
        bowl = e.model.geom_rgba[e.model.geom_bodyid == e.model.body("bowl").id][0]
        np.testing.assert_allclose(bowl, PALETTE[first["bowl"]], atol=1e-6)
    finally:
        e.close()


# ------------------------------------------------------------------------------ the contract
def test_make_builds_fr5_by_name_or_suite_and_rejects_others():
    e = envs.make("fr5_bread_on_plate", resolution=32)
    assert isinstance(e, FR5Env) and e.task_id == 2 and e.instruction == "place the bread on the plate"
    e.close()
    e = envs.make("fr5", task=3, resolution=32)
    assert e.task_id == 3
    e.close()
    assert envs.num_tasks("fr5") == 4 and envs.task_instruction("fr5", 0) == TASKS[0].instruction
    with pytest.raises(ValueError, match="fr5_bowl_on_plate"):
        envs.make("fr5_nope")
    with pytest.raises(ValueError, match="valid"):
        envs.check_task("fr5", 4)


def test_check_env_passes(env):
    check_env(env, skip_render_check=False)


def test_observations_match_the_space_when_not_rendering():
    e = FR5Env(2, resolution=32, render_every=3)
    try:
        obs, info = e.reset(seed=0)
        assert obs in e.observation_space and info["rendered"]
        last = obs["pixels"]
        rng = np.random.default_rng(0)
        for t in range(1, 8):
            obs, _, _, _, info = e.step(rng.uniform(-0.5, 0.5, 7))
            assert obs in e.observation_space
            assert info["rendered"] == (t % 3 == 0)
            if info["rendered"]:
                last = obs["pixels"]
            else:
                for key, img in obs["pixels"].items():
                    np.testing.assert_array_equal(img, last[key])
                    assert not np.shares_memory(img, last[key])
        with pytest.raises(ValueError, match="7-d"):
            e.step(np.zeros(6))
    finally:
        e.close()


def test_agent_pos_is_the_grip_site_and_carries_a_reading_bias(env):
    obs, _ = env.reset(seed=0)
    pos, _ = env.eef_pose()
    np.testing.assert_allclose(obs["agent_pos"][:3], pos, atol=1e-6)
    np.testing.assert_allclose(obs["agent_pos"][6:], [0.025, -0.025], atol=1e-3)
    assert np.linalg.norm(obs["agent_pos"][3:6]) == pytest.approx(math.pi, abs=0.05)  # tool pointing down
    env.controller.set_bias(np.radians([1.0, -1.0, 1.0, 0.0, 0.0, 0.0]))
    try:
        biased = env.agent_pos()
        assert np.linalg.norm(biased[:3] - pos) > 0.005
    finally:
        env.controller.set_bias(np.zeros(6))


def test_a_downward_action_moves_the_grip_site_down(env):
    env.reset(seed=0)
    z0 = env.eef_pose()[0][2]
    for _ in range(5):
        env.step(np.array([0, 0, -0.4, 0, 0, 0, -1.0]))
    dz = env.eef_pose()[0][2] - z0
    assert -0.12 < dz < -0.04  # 5 steps of 2 cm commanded (a little lag)


# ------------------------------------------------------------------------------ the expert
@pytest.mark.parametrize("task", range(4))
def test_expert_succeeds_on_seed_0(task):
    e = envs.make("fr5", task=task, resolution=32, render_every=10**6, cameras=("image",))
    try:
        e.reset(seed=0)
        expert = make_expert(e)
        success = False
        for _ in range(e.max_episode_steps):
            _, _, success, truncated, _ = e.step(expert.act())
            if success or truncated:
                break
        assert success, f"task {task}: expert ended in phase {expert.phase} after {expert.attempts} failed attempts"
    finally:
        e.close()


def test_the_harness_evaluates_the_fr5_expert_as_policy_expert():
    """``robustvla eval --policies expert --suite fr5``: the twin's own expert, not LIBERO's."""
    from robustvla.eval import harness
    from robustvla.eval.specs import Cell, EnvSettings

    cell = Cell("expert", harness.policy_version("expert"), "fr5", 1, "clean", episodes=1, env=EnvSettings(resolution=32, n_action_steps=5))
    try:
        record = harness.run_episode(cell.to_params(), 0)
    finally:
        harness._close_cached_envs()
    assert record["outcome"] == "success", record.get("error")


def test_demos_of_the_fr5_suite_round_trip_with_their_colours(tmp_path):
    cfg = DemoConfig(suite="fr5", tasks=(1,), episodes=1, resolution=32)
    path = generate_demos(cfg, root=tmp_path, progress=False)
    manifest = verify_dataset(path)
    assert manifest["episodes"] == ["task01_seed100000"] and manifest["expert_stats"]["1"]["successes"] == 1
    ds = open_dataset(path)
    assert ds.meta.robot_type == "fr5" and ds[0]["task"] == TASKS[1].instruction
    # the first frame is the start of the expert's episode, in the seed's random colours
    e = FR5Env(1, resolution=32, lite=True)
    try:
        e.reset(seed=cfg.episode_seed(1, 0))
        perturb_start(e, np.random.default_rng(cfg.episode_seed(1, 0)))
        live = e.render_cameras()["image"]
    finally:
        e.close()
    stored = (ds[0]["observation.images.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(stored, live)


def test_byovla_segmentation_on_the_twin_finds_clutter_and_never_the_task_objects_or_the_robot():
    from robustvla import envs
    from robustvla.envs.fr5.perturbed import wrap_fr5_perturbations
    from robustvla.envs.segmentation import instance_labels, task_regions

    env = wrap_fr5_perturbations(envs.make("fr5", task=0, resolution=64), ["environment/clutter"])
    try:
        env.reset(seed=3)
        base = env.unwrapped
        labels, names = instance_labels(env, "image")
        assert labels.shape == (64, 64) and {"base", "bowl", "plate", "background/world"} <= set(names)
        regions = {r.name: r for r in task_regions(env, "image")}
        assert not {"base", "bowl", "plate"} & set(regions)  # the robot and the task's objects are never edited
        on_table = [n for n in base.clutter_names if base.body_pose(n)[0][2] > M.FLOOR_Z + 0.05]  # placed, not parked on the floor
        visible = [n for n in on_table if n in names]
        assert visible and set(visible) <= {n for n, r in regions.items() if r.kind == "object"}  # clutter in view is an object region
        assert regions["background/world"].kind == "background"
    finally:
        env.close()


def test_the_scaling_statistics_pair_each_column_with_the_control_at_its_demo_count():
    import pandas as pd

    from robustvla.eval.fr5_scaling import scaling_markdown, scaling_statistics

    rows = []
    for n, wins in ((25, (1, 0, 0, 0)), (50, (1, 1, 0, 0))):  # pi0's perturbed successes per trial; RobustVLA wins every trial
        for i, w in enumerate(wins):
            for col, ok in (("pi0", w), ("RobustVLA", 1)):
                rows.append({"demos": n, "column": col, "task": 0, "perturbation": "action/motor_calibration", "index": i, "success": bool(ok), "outcome": "success" if ok else "failure"})
        for col in ("pi0", "RobustVLA"):
            rows.append({"demos": n, "column": col, "task": 0, "perturbation": "clean", "index": 0, "success": True, "outcome": "success"})
    rows.append({"demos": 25, "column": "RobustVLA", "task": 0, "perturbation": "clean", "index": 1, "success": False, "outcome": "error"})  # counts for no one
    stats = scaling_statistics(pd.DataFrame(rows))
    pert = stats[(stats.kind == "perturbed")].set_index(["demos", "column"])
    assert pert.loc[(25, "pi0"), "rate"] == 0.25 and pert.loc[(50, "pi0"), "rate"] == 0.5 and pert.loc[(25, "RobustVLA"), "diff"] == pytest.approx(0.75)
    assert pert.loc[(50, "RobustVLA"), "pairs"] == 4 and stats[(stats.kind == "clean") & (stats.demos == 25) & (stats.column == "RobustVLA")].trials.item() == 1
    text = scaling_markdown(stats, {"task": 0, "profile": "smoke"})
    assert "| 25 | pi0 | 25% [5, 70] (4) | 37.5% |" in text and "| 50 | RobustVLA | 100% [51, 100] (4) | 92.5% |" in text
    assert "A floor" not in text  # pi0 succeeds in every clean trial at both counts


def test_the_fr5_page_reads_each_policys_drop_and_warns_of_a_floor():
    import pandas as pd

    from robustvla.eval.fr5_eval import fr5_markdown, fr5_statistics

    def page(clean_wins: int) -> str:
        rows = []
        for i in range(10):
            for policy, row, ok in [("pi0", "clean", i < clean_wins), ("RobustVLA", "clean", i < clean_wins),
                                    ("pi0", "action/motor_calibration", i < 1), ("RobustVLA", "action/motor_calibration", i < 2)]:
                modality = "clean" if row == "clean" else row.split("/")[0]
                rows.append({"policy": policy, "task": 0, "perturbation": row, "modality": modality, "index": i, "success": ok, "outcome": "success" if ok else "failure"})
        return fr5_markdown(fr5_statistics(pd.DataFrame(rows)), {"profile": "smoke"})

    low, high = page(2), page(9)
    assert "| action | pi0 | 10% [2, 40] | -10 |" in low and "| action | RobustVLA | 20% [6, 51] | +0 |" in low  # drops from each one's own clean rate
    assert "**A floor**: pi0 succeeds in 20% of its clean trials, below 50%" in low
    assert "A floor" not in high and "| action | pi0 | 10% [2, 40] | -80 |" in high
    assert "change from its own clean, points" in low and "The pooled rows stand on 10 pairs each;" in low


def test_the_fr5_page_draws_robustvlas_training_losses_from_its_bundle_or_says_why_not(tmp_path):
    import json
    import shutil
    from pathlib import Path

    import pandas as pd

    from robustvla.reports import write_fr5_report

    rows = [{"policy": policy, "suite": "fr5", "task": 0, "perturbation": "clean", "modality": "clean", "index": i, "success": i < 5, "outcome": "success" if i < 5 else "failure"}
            for policy in ("pi0", "RobustVLA") for i in range(10)]
    made = {"policies": {"pi0": "mlflow:aaaa", "RobustVLA": "mlflow:no-such-run"}}
    text = write_fr5_report(pd.DataFrame(rows), tmp_path, "smoke", made)[0].read_text()
    assert "## Training losses of the twin's RobustVLA" in text and "Not drawn: neither a bundle under `runs/` nor this machine's MLflow store holds the metrics of `mlflow:no-such-run`" in text
    assert not (tmp_path / "fig_fr5_training_loss.png").exists()
    # the committed FR5 RobustVLA bundle: its run id in run.json finds it, the figure and the last block come from its metrics
    bundle = next((Path(__file__).parents[1] / "reports" / "cpu" / "runs").glob("pi0-small-robustvla-fr5-*"))
    (tmp_path / "runs" / bundle.name).mkdir(parents=True)
    for name in ("run.json", "metrics.csv.gz"):  # what the page reads (not the weights)
        shutil.copy(bundle / name, tmp_path / "runs" / bundle.name / name)
    run_id = json.loads((bundle / "run.json").read_text())["run_id"]
    paths = write_fr5_report(pd.DataFrame(rows), tmp_path, "smoke", {"policies": {"pi0": "mlflow:aaaa", "RobustVLA": f"mlflow:{run_id}"}})
    text = paths[0].read_text()
    assert paths[-1].name == "fig_fr5_training_loss.png" and paths[-1].stat().st_size > 1000
    assert "5,000 steps; over the last 1,000: L_clean 0.268" in text and "UCB's most-pulled arms: gaussian" in text
