"""The lean control loop computes what robosuite's loop computes, bit for bit; MSAA off as an option.

A small version of ``benchmarks/physics_equivalence.py`` (which compares thousands of states
over three suites): states along a scripted-expert episode of libero_spatial task 0, grasps
and an external force included, and a whole expert episode under both loops.
"""

from __future__ import annotations

import numpy as np
import pytest

import robustvla.envs as envs
from robustvla.envs.lean_physics import LeanStepper, capture_state, compare_step, restore_state
from robustvla.envs.external_force import EndEffectorForce
from robustvla.envs.lighting import SceneLighting
from robustvla.experts import make_expert

GRASP_PHASES = ("close", "lift", "carry", "lower", "release")


@pytest.fixture(scope="module")
def lean_env():
    """libero_spatial task 0 at 64 px, agent view only, lean physics, MSAA off."""
    env = envs.make("libero_spatial", task=0, resolution=64, cameras=("image",), render_every=10**6,
                    physics="lean", msaa=False)
    yield env
    env.close()


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="valid: \\['lean', 'robosuite'\\]"):
        envs.make("libero_spatial", task=0, physics="fast")


@pytest.mark.slow
def test_one_step_from_expert_states_is_bit_identical(lean_env):
    """30 states of an expert episode (every 2nd step: approach, grasp, carry), every 3rd with a
    20 N end-effector push through the whole control step."""
    env, rs = lean_env, lean_env.robosuite_env
    env.reset(seed=0, options={"init_state": 0})
    stepper, push = LeanStepper(rs), EndEffectorForce(env)
    expert = make_expert(env)
    expert.reset()
    rng = np.random.default_rng(0)
    rows = []
    for t in range(60):
        action = np.clip(expert.act(), -1, 1)
        if t % 2:
            rs.step(action)
            continue
        forced = len(rows) % 3 == 2
        if forced:
            u = rng.normal(size=3)
            push.set(20.0 * u / np.linalg.norm(u))
        r = compare_step(rs, stepper, action)
        push.clear()
        rows.append((expert.phase, forced, r))
    assert len(rows) == 30
    assert sum(phase in GRASP_PHASES for phase, _, _ in rows) >= 5  # the episode reaches a grasp
    assert sum(forced for _, forced, _ in rows) == 10
    bad = [(phase, forced, r) for phase, forced, r in rows if not r["identical"]]
    assert not bad, bad


@pytest.mark.slow
def test_force_acts_on_every_substep_in_both_loops(lean_env):
    """A force set before the step is still set after it (neither loop clears it) and moves the
    arm as much under both loops; the step without it differs."""
    env, rs = lean_env, lean_env.robosuite_env
    env.reset(seed=0, options={"init_state": 0})
    push = EndEffectorForce(env)
    action = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
    start = capture_state(rs)
    env.step(action)
    free = np.array(env.sim.data.qpos)
    restore_state(rs, start)
    push.set([0.0, 40.0, 0.0])
    pushed = capture_state(rs)
    env.step(action)
    np.testing.assert_array_equal(env.sim.data.xfrc_applied[push.body_id], [0, 40.0, 0, 0, 0, 0])
    lean = np.array(env.sim.data.qpos)
    restore_state(rs, pushed)
    rs.step(action)
    np.testing.assert_array_equal(env.sim.data.qpos, lean)
    push.clear()
    assert np.abs(lean - free).max() > 1e-4


@pytest.mark.slow
def test_whole_expert_episode_and_its_replay_are_identical(lean_env):
    """40 steps of the expert, closed loop, under each loop: the same qpos at every step and the
    same success flags; robosuite's actions replayed under the lean loop (a saved demo) too."""
    env = lean_env
    traces = {}
    for physics in ("robosuite", "lean"):
        env.physics = physics
        env.reset(seed=0, options={"init_state": 0})
        expert = make_expert(env)
        expert.reset()
        qpos, actions, success = [], [], []
        for _ in range(40):
            a = expert.act()
            _, _, s, _, _ = env.step(a)
            actions.append(a)
            qpos.append(np.array(env.sim.data.qpos))
            success.append(s)
        traces[physics] = (np.array(qpos), actions, success)
    env.physics = "lean"
    np.testing.assert_array_equal(traces["lean"][0], traces["robosuite"][0])
    assert traces["lean"][2] == traces["robosuite"][2]
    env.reset(seed=0, options={"init_state": 0})
    replay = []
    for a in traces["robosuite"][1]:
        env.step(a)
        replay.append(np.array(env.sim.data.qpos))
    np.testing.assert_array_equal(np.array(replay), traces["robosuite"][0])


@pytest.mark.slow
def test_lighting_renders_the_same_after_either_loop(lean_env):
    env, rs = lean_env, lean_env.robosuite_env
    env.reset(seed=0, options={"init_state": 0})
    lights = SceneLighting(env)
    lights.set(1.8, np.array([0.3, -0.5, 0.8]))
    action = np.array([0.3, 0.2, -0.1, 0.0, 0.0, 0.1, 1.0])
    start = capture_state(rs)
    LeanStepper(rs).step(action)
    lean = env.render()
    restore_state(rs, start)
    rs.step(action)
    ref = env.render()
    lights.restore()
    np.testing.assert_array_equal(lean, ref)
    assert not np.array_equal(ref, env.render())  # the lighting was really drawn


@pytest.mark.slow
def test_msaa_off_from_the_build_and_close_frames(lean_env):
    env = lean_env
    ctx = env.sim._render_context_offscreen
    assert ctx.con.offSamples == 0  # applied when built, before anything rendered
    env.reset(seed=0, options={"init_state": 0})
    off = env.render()
    env.msaa = True
    try:
        on = env.render()
        assert ctx.con.offSamples == 4
    finally:
        env.msaa = False
    assert env.render() is not None and ctx.con.offSamples == 0
    diff = np.abs(on.astype(int) - off.astype(int))
    assert not np.array_equal(on, off)  # the multisampling really changes edges
    assert diff.mean() < 6.0, diff.mean()  # the bound the fast visuals keep (test_fast_visuals)


def test_env_settings_record_physics_and_msaa():
    from robustvla.eval.specs import Cell, EnvSettings

    with pytest.raises(ValueError, match="valid: \\['lean', 'robosuite'\\]"):
        EnvSettings(physics="fast")
    base = Cell("random", "v0", "libero_spatial", 0)
    assert base.env.physics == "lean" and base.env.msaa is True
    no_msaa = Cell("random", "v0", "libero_spatial", 0, env=EnvSettings(msaa=False))
    assert no_msaa.key != base.key
    assert no_msaa.to_params()["env"]["msaa"] is False
