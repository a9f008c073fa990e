"""LIBERO as a gymnasium env: real simulator, tiny sizes."""

from __future__ import annotations

import numpy as np
import pytest

import robustvla.envs as envs

pytestmark = pytest.mark.slow
NOOP = np.array([0, 0, 0, 0, 0, 0, -1.0])


def test_builds_resets_and_steps(spatial_env):
    env = spatial_env
    obs, info = env.reset(seed=0, options={"init_state": 0})
    assert set(obs["pixels"]) == {"image", "image2"}
    for img in obs["pixels"].values():
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8 and img.std() > 5
    assert obs["agent_pos"].shape == (8,) and obs["agent_pos"].dtype == np.float32
    assert obs["task"] == envs.task_instruction("libero_spatial", 0) and "black bowl" in obs["task"]
    assert env.observation_space["pixels"]["image"].shape == (64, 64, 3)
    assert env.action_space.shape == (7,) and env.action_space.low.min() == -1
    obs2, reward, terminated, truncated, info = env.step(NOOP)
    assert info["success"] is False and not terminated and not truncated and reward == 0.0
    assert info["step"] == 1
    # the gripper closes when commanded: fingers move together
    for _ in range(10):
        obs3, *_ = env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    assert obs3["agent_pos"][6] < obs2["agent_pos"][6] - 0.005


def test_same_seed_and_init_state_same_first_observation(spatial_env):
    env = spatial_env
    a, _ = env.reset(seed=3, options={"init_state": 1})
    b, _ = env.reset(seed=3, options={"init_state": 1})
    np.testing.assert_array_equal(a["pixels"]["image"], b["pixels"]["image"])
    np.testing.assert_array_equal(a["agent_pos"], b["agent_pos"])


def test_different_init_states_different_object_poses(spatial_env):
    env = spatial_env
    env.reset(seed=0, options={"init_state": 0})
    p0 = env.object_positions()
    env.reset(seed=0, options={"init_state": 7})
    p7 = env.object_positions()
    moved = max(np.linalg.norm(p0[k] - p7[k]) for k in p0)
    assert moved > 0.005


def test_random_reset_from_seed_is_reproducible(spatial_env):
    env = spatial_env
    env.reset(seed=11)
    a = env.object_positions()
    env.reset(seed=11)
    b = env.object_positions()
    env.reset(seed=12)
    c = env.object_positions()
    assert all(np.allclose(a[k], b[k]) for k in a)
    assert any(not np.allclose(a[k], c[k]) for k in a)


def test_moving_object_onto_goal_gives_success(spatial_env):
    env = spatial_env
    env.reset(seed=0, options={"init_state": 0})
    (pred, obj, target), = env.goal_predicates()
    assert pred == "on"
    _, _, _, _, info = env.step(NOOP)
    assert info["success"] is False
    env.teleport_object(obj, env.object_positions()[target] + np.array([0, 0, 0.05]))
    successes = []
    for _ in range(20):
        _, reward, terminated, _, info = env.step(NOOP)
        successes.append(info["success"])
    assert any(successes) and terminated and reward == 1.0


def test_render_only_every_k_steps_and_rerender_from_state(spatial_env):
    env = spatial_env
    env.render_every = 3
    try:
        env.reset(seed=0, options={"init_state": 2})
        seen = []
        for _ in range(6):
            obs, *_, info = env.step(NOOP)
            assert obs in env.observation_space  # steps that do not render repeat the last frame
            seen.append(info["rendered"])
        assert seen == [False, False, True] * 2
        state = env.get_sim_state()
        live = obs["pixels"]["image"]
        env.step(np.array([0.5, 0.5, 0, 0, 0, 0, 1.0]))
        env.set_sim_state(state)
        np.testing.assert_array_equal(env.render_cameras()["image"], live)
    finally:
        env.render_every = 1


def test_images_are_rotated_like_lerobot(spatial_env):
    env = spatial_env
    obs, _ = env.reset(seed=0, options={"init_state": 0})
    raw = env.sim.render(width=64, height=64, camera_name="agentview")
    np.testing.assert_array_equal(obs["pixels"]["image"], raw[::-1, ::-1])


def test_lite_flags_change_the_frame_not_the_state(spatial_env):
    env = spatial_env
    env.reset(seed=0, options={"init_state": 0})
    full = env.render_cameras()["image"]
    env.lite = True
    try:
        lite = env.render_cameras()["image"]
    finally:
        env.lite = False
    assert not np.array_equal(full, lite)
    assert np.abs(full.astype(int) - lite.astype(int)).mean() < 40


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(suite="libero_nope"), "valid suites: libero_10"),
        (dict(suite="libero_spatial", task=10), "valid task ids: 0..9"),
        (dict(suite="libero_spatial", task=0, cameras=("front",)), "valid cameras"),
        (dict(suite="libero_spatial", task=0, resolution=4), "resolution"),
    ],
)
def test_bad_arguments_raise_clear_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        envs.make(**kwargs)


def test_bad_init_state_and_options(spatial_env):
    with pytest.raises(ValueError, match="init_state must be in 0..49"):
        spatial_env.reset(seed=0, options={"init_state": 50})
    with pytest.raises(ValueError, match="valid: \\['init_state'\\]"):
        spatial_env.reset(seed=0, options={"state": 1})


def test_rendering_does_not_change_the_physics(spatial_env):
    env = spatial_env
    actions = np.random.default_rng(0).uniform(-1, 1, size=(8, 7))
    trajectories = []
    for every in (1, 10**6):
        env.render_every = every
        env.reset(seed=0, options={"init_state": 4})
        trajectories.append([env.step(a)[0]["agent_pos"] for a in actions])
    env.render_every = 1
    np.testing.assert_array_equal(np.array(trajectories[0]), np.array(trajectories[1]))


def test_closing_one_env_leaves_another_envs_frames_unchanged():
    """Closing an env frees its GL objects in its own context, not in the context current at
    garbage collection (another live env's, whose frames would then change)."""
    import gc

    import robustvla.envs as envs

    a = envs.make("libero_spatial", task=0, resolution=64)
    try:
        obs, _ = a.reset(seed=0, options={"init_state": 0})
        state = a.get_sim_state()
        b = envs.make("libero_spatial", task=1, resolution=64)
        b.reset(seed=0, options={"init_state": 0})
        before = a.render_cameras()  # a's context is current
        b.close()
        del b
        gc.collect()
        a.set_sim_state(state)
        after = a.render_cameras()
        assert all(np.array_equal(before[k], after[k]) for k in before)
    finally:
        a.close()


def test_a_build_makes_one_render_context_on_the_sim_it_keeps(monkeypatch):
    """Making a render context uploads every texture to GL (1.3 s of a 3.7 s build on the
    software renderer): a fast-visuals build makes one, on its final simulator, not a second one
    for the sim it throws away (benchmarks/env_build.py: the time and the frames against LIBERO's
    own construction)."""
    from robosuite.utils import binding_utils

    made = []
    init = binding_utils.MjRenderContext.__init__

    def counting(self, sim, *a, **k):
        made.append(sim)
        init(self, sim, *a, **k)

    monkeypatch.setattr(binding_utils.MjRenderContext, "__init__", counting)
    env = envs.make("libero_spatial", task=0, resolution=64, lite=True, fast_visuals=True)
    try:
        obs, _ = env.reset(seed=0, options={"init_state": 0})
        sim = env.unwrapped.sim
        assert made == [sim] and sim._render_context_offscreen is not None
        assert all(img.std() > 5 for img in obs["pixels"].values())
    finally:
        env.close()
