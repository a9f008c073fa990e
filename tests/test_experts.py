"""The scripted expert on the real simulator: solves a task from a seeded random reset, with and
without DART action noise, through the rollout loop; start perturbations are reproducible and
collision-free; unsupported goals say why."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fast_env():
    """libero_spatial task 0 without rendering (the expert needs no images)."""
    import robustvla.envs as envs

    env = envs.make("libero_spatial", task=0, render_every=10**6, cameras=("image",), resolution=64)
    yield env
    env.close()


def _episode(env, seed: int, sigma: float = 0.0) -> tuple[bool, int]:
    from robustvla.experts import make_expert, perturb_start, reset_random

    reset_random(env, seed)
    perturb_start(env, np.random.default_rng(seed))
    expert = make_expert(env)
    expert.reset()
    rng = np.random.default_rng(seed + 1)
    for t in range(env.max_episode_steps):
        clean = expert.act()
        assert clean.shape == (7,) and np.all(np.abs(clean) <= 1.0)
        executed = clean.copy()
        executed[:3] += rng.normal(0.0, sigma, 3) if sigma else 0.0
        _, _, success, _, _ = env.step(np.clip(executed, -1.0, 1.0))
        if success:
            return True, t + 1
    return False, env.max_episode_steps


# the expert's first 60 actions from a seeded start, recorded with EXPERT_VERSION 2. Compared to
# 1e-5, not bit for bit: MuJoCo's floating point differs in the last bits between CPUs (the
# bit-exact digest recorded on an Intel Xeon failed on an AMD EPYC), while a change of the expert's
# behaviour moves its actions by far more
GOLDEN_ACTIONS = Path(__file__).resolve().parent / "data" / "expert_golden_actions_60.npy"


def test_expert_actions_match_the_golden_actions(fast_env):
    from robustvla.experts import make_expert, perturb_start, reset_random

    reset_random(fast_env, 3)
    perturb_start(fast_env, np.random.default_rng(3), joint_noise=0.05, object_shift=0.02)
    expert = make_expert(fast_env)
    expert.reset()
    actions = []
    for _ in range(60):
        actions.append(np.asarray(expert.act(), dtype=np.float64))
        fast_env.step(actions[-1])
    np.testing.assert_allclose(np.array(actions), np.load(GOLDEN_ACTIONS), rtol=0, atol=1e-5)


def test_expert_config_sets_the_gains(fast_env):
    from robustvla.experts import ExpertConfig, make_expert, reset_random

    reset_random(fast_env, 0)
    low = make_expert(fast_env, ExpertConfig(kp_rot=0.15)).act()
    half = make_expert(fast_env, ExpertConfig(kp_rot=0.075)).act()  # same sim state: act() does not step
    assert np.all(np.abs(low[3:6]) < 1.0) and np.abs(low[3:6]).max() > 0.01  # turning, unclipped: proportional
    np.testing.assert_array_equal(half[3:6], low[3:6] / 2)
    np.testing.assert_array_equal(half[[0, 1, 2, 6]], low[[0, 1, 2, 6]])
    with pytest.raises(ValueError, match="lost_steps"):
        ExpertConfig(lost_steps=0)


def test_expert_solves_spatial_task0_from_random_reset(fast_env):
    success, steps = _episode(fast_env, seed=3)
    assert success, f"no success in {steps} steps"
    assert steps < 200


def test_expert_succeeds_under_dart_noise(fast_env):
    success, steps = _episode(fast_env, seed=4, sigma=0.1)
    assert success, f"no success in {steps} steps with sigma 0.1"


def test_perturb_start_is_seeded_and_collision_free(fast_env):
    from robustvla.experts import geometry as G
    from robustvla.experts import perturb_start, reset_random

    env = fast_env
    robot = env.robosuite_env.robots[0]
    qidx = robot._ref_joint_pos_indexes
    reset_random(env, 0)
    q0, p0 = env.sim.data.qpos[qidx].copy(), env.object_positions()
    info = perturb_start(env, np.random.default_rng(7), joint_noise=0.05, object_shift=0.03)
    q1, p1, state1 = env.sim.data.qpos[qidx].copy(), env.object_positions(), env.get_sim_state()
    assert env.step_count == 0
    assert np.abs(q1 - q0).max() > 0.01  # the arm moved
    moved = [n for n in p0 if np.linalg.norm(p1[n][:2] - p0[n][:2]) > 0.002]
    assert moved, "no object was shifted"
    assert all(np.linalg.norm(np.asarray(d)) <= 0.03 + 1e-9 for d in info["object_shift"].values())
    # no object interpenetrates another object, a fixture or the robot
    names = list(env.robosuite_env.objects_dict)
    for n in names:
        assert G.penetration(env, G.collision_geoms(env, n)) < 0.005, n
    # the same seed gives the same start
    reset_random(env, 0)
    perturb_start(env, np.random.default_rng(7), joint_noise=0.05, object_shift=0.03)
    np.testing.assert_allclose(env.get_sim_state()[1:], state1[1:], atol=1e-9)
    # another seed gives another start
    reset_random(env, 0)
    perturb_start(env, np.random.default_rng(8), joint_noise=0.05, object_shift=0.03)
    assert np.abs(env.get_sim_state()[1:] - state1[1:]).max() > 1e-3


def test_unsupported_task_says_why():
    import robustvla.envs as envs
    from robustvla.experts import UnsupportedTask, make_expert, supported_tasks

    table = supported_tasks("libero_goal")
    assert table[1] is None  # put the bowl on the stove
    assert "drawer" in table[0] or "articulated" in table[0]  # open the middle drawer
    env = envs.make("libero_goal", task=7, render_every=10**6, cameras=("image",), resolution=64)  # turn on the stove
    try:
        with pytest.raises(UnsupportedTask) as err:
            make_expert(env)
        assert "turnon" in err.value.reason and err.value.reason == table[7]
    finally:
        env.close()


def test_expert_policy_in_rollout(fast_env):
    from robustvla.eval.rollout import rollout
    from robustvla.experts import ExpertPolicy, make_expert

    fast_env.reset(seed=5)
    policy = ExpertPolicy(fast_env, make_expert(fast_env))
    result = rollout(fast_env, policy, seed=5, n_action_steps=1)
    assert result.success, result.summary()
    assert result.n_queries == result.length


def _axis_angle_reference(R):
    """The hand-written conversion the expert used before (kept here as the reference)."""
    cos = float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    ang = math.acos(cos)
    if ang < 1e-8:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if math.pi - ang < 1e-4:
        w, V = np.linalg.eigh((R + R.T) / 2.0)
        return V[:, np.argmax(w)] * ang
    return v / (2.0 * math.sin(ang)) * ang


def test_scipy_rotvec_matches_the_hand_written_conversion():
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(3000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([
        rng.uniform(0, math.pi, 1000),  # anywhere
        10.0 ** rng.uniform(-12, -2, 1000),  # near identity
        math.pi - 10.0 ** rng.uniform(-12, -2, 1000),  # near a half turn
    ])
    worst = {"generic": 0.0, "identity": 0.0, "pi": 0.0}
    for axis, ang in zip(axes, angles):
        M = Rotation.from_rotvec(axis * ang).as_matrix()
        new, old = Rotation.from_matrix(M).as_rotvec(), _axis_angle_reference(M)
        if math.pi - ang < 1e-4:
            # a half turn about +axis or -axis: the reference picks the eigenvector's sign
            # arbitrarily, so it may be off by up to 2 (pi - angle); the angle agrees
            assert abs(np.linalg.norm(new) - np.linalg.norm(old)) < 1e-7
            rel = (Rotation.from_rotvec(new) * Rotation.from_rotvec(old).inv()).magnitude()
            assert rel <= 2 * (math.pi - ang) + 1e-7
            worst["pi"] = max(worst["pi"], abs(np.linalg.norm(new) - np.linalg.norm(old)))
        else:
            # the reference's angle comes from acos of the trace, which resolves ~1.5e-8 rad near
            # identity (and it returns 0 below 1e-8 rad): scipy's is the exact one there
            np.testing.assert_allclose(new, old, rtol=1e-7, atol=3e-8)
            key = "identity" if ang < 1e-2 else "generic"
            worst[key] = max(worst[key], float(np.abs(new - old).max()))
