"""PerturbedEnv on the real LIBERO simulator (64 px, a few steps): every modality at its
site, the simulator side of the environment perturbations, paired seeds, instability, and
episodes equal to digests recorded before the wrapper stack was split by concern."""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import robustvla.envs as envs
from robustvla import perturbations as P
from robustvla.envs.distractor_bddl import distractor_candidates, scene_categories
from robustvla.envs.distractors import DistractorLiberoEnv
from robustvla.envs.external_force import EndEffectorForce
from robustvla.envs.geometry import distance_to_box
from robustvla.envs.lighting import SceneLighting
from robustvla.envs.perturbed import FORCE, LIGHTING, OBJECTS
from robustvla.eval.rollout import RandomPolicy, rollout

pytestmark = pytest.mark.slow
NOOP = np.array([0, 0, 0, 0, 0, 0, -1.0])
INIT = {"init_state": 0}


@contextlib.contextmanager
def wrapped(env, perturbations, **kwargs):
    """A PerturbedEnv over ``env`` that is detached afterwards (the fixture stays clean)."""
    penv = envs.PerturbedEnv(env, perturbations, **kwargs)
    try:
        yield penv
    finally:
        penv.detach()


@contextlib.contextmanager
def render_every(env, every):
    """Render only every ``every`` steps for a while (physics-only tests run faster)."""
    before = env.render_every
    env.render_every = every
    try:
        yield env
    finally:
        env.render_every = before


@contextlib.contextmanager
def robosuite_loop(env):
    """Step with robosuite's own control loop (its ``sim.step`` is one physics substep)."""
    before = getattr(env, "physics", None)
    if before is not None:
        env.physics = "robosuite"
    try:
        yield env
    finally:
        if before is not None:
            env.physics = before


def actions(n, seed=0):
    a = np.random.default_rng(seed).uniform(-0.5, 0.5, size=(n, 7))
    a[:, 6] = -1.0
    return a


def early_force(**kw):
    """The paper's push (200 N along +x), the first one starting at step 3."""
    return P.make(FORCE, interval_min=3, interval_max=3, **kw)


def episode(env, seed, acts):
    obs, info = env.reset(seed=seed, options=INIT)
    frames, executed, pos = [obs["pixels"]["image"]], [], [obs["agent_pos"]]
    for a in acts:
        obs, _, _, _, info = env.step(a)
        assert obs in env.observation_space
        if info["rendered"]:
            frames.append(obs["pixels"]["image"])
        executed.append(info.get("executed_action", a))
        pos.append(obs["agent_pos"])
    return np.array(frames), np.array(executed), np.array(pos)


# ---------------------------------------------------------------------------------------
def test_instruction_perturbation_changes_the_task(spatial_env):
    original = envs.task_instruction("libero_spatial", 0)
    with wrapped(spatial_env, ["instruction/lexical"]) as env:
        obs, info = env.reset(seed=0, options=INIT)
        assert info["instruction_original"] == original
        assert obs["task"] != original and obs["task"] == P.make("instruction/lexical").reset(0)(original)
        obs, *_ = env.step(NOOP)
        assert obs["task"] == P.make("instruction/lexical").reset(0)(original)
        again, _ = env.reset(seed=0, options=INIT)
        assert again["task"] == obs["task"]
    assert spatial_env.reset(seed=0, options=INIT)[0]["task"] == original


def test_observation_perturbation_changes_pixels_clean_ones_kept(spatial_env):
    with wrapped(spatial_env, ["observation/gaussian"]) as env:
        obs, info = env.reset(seed=0, options=INIT)
        for _ in range(2):
            p = P.make("observation/gaussian").reset(0)
            step = env.unwrapped.step_count
            clean = spatial_env.render_cameras()
            for key, cam in envs.CAMERAS.items():
                np.testing.assert_array_equal(info["pixels_clean"][key], clean[key])
                assert np.abs(obs["pixels"][key].astype(int) - clean[key].astype(int)).mean() > 10
                np.testing.assert_array_equal(obs["pixels"][key], p(clean[key], step=step, camera=cam))
            obs, _, _, _, info = env.step(NOOP)


def test_action_perturbation_shows_in_executed_action(spatial_env):
    acts = actions(5)
    with render_every(spatial_env, 10**6), wrapped(spatial_env, ["action/gaussian"]) as env:
        _, _, pos = episode(env, 3, acts)
        env.reset(seed=3, options=INIT)
        p = P.make("action/gaussian").reset(3)
        for t, a in enumerate(acts):
            _, _, _, _, info = env.step(a)
            expected = np.clip(p(a, step=t), -1, 1)
            np.testing.assert_allclose(info["executed_action"], expected)
            np.testing.assert_array_equal(info["policy_action"], a)
            assert np.abs(info["executed_action"] - a).max() > 0.05
    # the env executed exactly those actions: a bare replay gives the same trajectory
    p = P.make("action/gaussian").reset(3)
    with render_every(spatial_env, 10**6):
        spatial_env.reset(seed=3, options=INIT)
        replay = [spatial_env.step(np.clip(p(a, step=t), -1, 1))[0]["agent_pos"] for t, a in enumerate(acts)]
    np.testing.assert_allclose(np.array(replay), pos[1:], atol=1e-6)


def test_external_force_moves_the_end_effector_for_its_steps_only(spatial_env, monkeypatch):
    env0 = spatial_env
    force = P.make(FORCE, interval_min=3, interval_max=3, duration=2, duration_jitter=0)  # pushes 3-4, 6-7, ...
    n = 10
    windows = force.reset(0).windows(n)
    push_steps = {s for start, length in windows for s in range(start, start + length)}
    assert push_steps & set(range(n)) == {3, 4, 6, 7, 9}
    with render_every(env0, 10**6):
        _, _, clean_pos = episode(env0, 0, [NOOP] * n)
    with render_every(env0, 10**6), robosuite_loop(env0), wrapped(env0, [force]) as env:
        env.reset(seed=0, options=INIT)
        sim = env.unwrapped.sim
        body = EndEffectorForce(env.unwrapped).body_id
        substeps: list[np.ndarray] = []
        real_step = sim.step

        def recording_step(*a, **k):
            substeps.append(np.array(sim.data.xfrc_applied[body]))
            return real_step(*a, **k)

        monkeypatch.setattr(sim, "step", recording_step)
        pushed_pos = [None]
        for t in range(n):
            substeps.clear()
            obs, _, terminated, _, info = env.step(NOOP)
            pushed_pos.append(obs["agent_pos"])
            assert not terminated
            assert len(substeps) == 25  # control step 0.05 s / physics step 0.002 s
            expected = [200.0, 0, 0] if t in push_steps else [0.0, 0, 0]
            np.testing.assert_array_equal(info["external_force"], expected)
            for xfrc in substeps:  # the force acts on every substep of its control step
                np.testing.assert_array_equal(xfrc, expected + [0.0, 0, 0])
            assert not sim.data.xfrc_applied.any()  # cleared after the step
        monkeypatch.undo()
    assert pushed_pos[n][0] - clean_pos[n][0] > 0.02  # pushed along +x
    np.testing.assert_allclose(pushed_pos[3], clean_pos[3], atol=1e-6)  # not before the first push


def test_lighting_changes_pixels_and_is_reapplied_after_reset(spatial_env):
    clean_obs, _ = spatial_env.reset(seed=0, options=INIT)
    clean_lights = SceneLighting(spatial_env).current()
    light = P.make(LIGHTING)
    with wrapped(spatial_env, [light]) as env:
        model = env.unwrapped.sim.model
        frames = {}
        for seed in (0, 1):
            obs, _ = env.reset(seed=seed, options=INIT)
            frames[seed] = obs["pixels"]["image"]
            intensity, direction = light.light_at(0)
            np.testing.assert_allclose(model.light_dir[0], -direction)
            np.testing.assert_allclose(model.light_diffuse[0], clean_lights["light_diffuse"][0] * intensity)
            assert np.abs(frames[seed].astype(int) - clean_obs["pixels"]["image"].astype(int)).mean() > 1
            for t in range(3):
                env.step(NOOP)
            np.testing.assert_allclose(model.light_dir[0], -light.light_at(3)[1])  # redrawn every 3 steps
            assert not np.allclose(light.light_at(3)[1], direction)
        assert not np.array_equal(frames[0], frames[1])
        # a wrapper without lighting resets to the clean lights (even if left lit)
        with wrapped(spatial_env, ["action/bias"]) as other:
            other.reset(seed=0, options=INIT)
            assert SceneLighting(spatial_env).is_clean()
    for f, v in clean_lights.items():
        np.testing.assert_array_equal(getattr(spatial_env.sim.model, f), v)
    np.testing.assert_array_equal(spatial_env.reset(seed=0, options=INIT)[0]["pixels"]["image"],
                                  clean_obs["pixels"]["image"])


def test_same_seed_same_perturbed_episode_other_seed_differs(spatial_env):
    perts = lambda: [P.make("action/gaussian"), P.make("observation/dead_pixel"), P.make(LIGHTING),
                     early_force()]
    acts = actions(6, seed=1)
    with render_every(spatial_env, 2), wrapped(spatial_env, perts()) as env:
        a = episode(env, 5, acts)
        b = episode(env, 5, acts)
        c = episode(env, 6, acts)
    with render_every(spatial_env, 2), wrapped(spatial_env, perts()) as env:  # a fresh wrapper: same draws
        d = episode(env, 5, acts)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(a, d):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[1], c[1])


def test_sim_instability_is_a_recorded_failure(spatial_env, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo would write MUJOCO_LOG.TXT here
    huge = P.make(FORCE, magnitude=1e9, interval_min=2, interval_max=2)
    with render_every(spatial_env, 10**6), wrapped(spatial_env, [huge]) as env:
        env.reset(seed=0, options=INIT)
        for t in range(6):
            obs, reward, terminated, truncated, info = env.step(NOOP)
            if terminated:
                break
        assert terminated and t == 2 and reward == 0.0
        assert info["failure_reason"] == "sim_instability" and info["success"] is False
        assert info["instability"] in ("mjWARN_BADQACC", "non-finite state", "mujoco auto-reset")
        res = rollout(env, RandomPolicy(env.action_space, chunk_size=5, seed=0, scale=0.0), seed=0,
                      init_state=0, max_steps=10)
        assert res.failure_reason == "sim_instability" and not res.success and res.length == 3
    assert not list(Path(tmp_path).glob("MUJOCO_LOG*"))
    # the env is fine afterwards
    spatial_env.reset(seed=0, options=INIT)
    obs, _, terminated, _, _ = spatial_env.step(NOOP)
    assert np.isfinite(obs["agent_pos"]).all() and not terminated
    assert not spatial_env.sim.data.xfrc_applied.any()


def test_mixed_builds_from_the_sampler(spatial_env):
    seed = next(s for s in range(100) if OBJECTS not in P.sample_mixed(s))
    env = envs.PerturbedEnv.mixed(spatial_env, seed)
    try:
        assert [p.name for p in env.perturbations] == list(P.sample_mixed(seed))
        assert env.mixed_seed == seed
        obs, info = env.reset(seed=0, options=INIT)
        assert [d["name"] for d in info["perturbations"]] == list(P.sample_mixed(seed))
        env.step(NOOP)
    finally:
        env.detach()


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown perturbation"):
        envs.PerturbedEnv(gym.make("Pendulum-v1"), ["action/nope"])
    with pytest.raises(ValueError, match="more than once"):
        envs.PerturbedEnv(gym.make("Pendulum-v1"), [LIGHTING, LIGHTING])
    with pytest.raises(TypeError, match="need a LIBERO env"):
        envs.PerturbedEnv(gym.make("Pendulum-v1"), [LIGHTING])
    with pytest.raises(TypeError, match="bare LiberoEnv"):
        envs.PerturbedEnv(gym.make("Pendulum-v1"), [OBJECTS])
    # action perturbations work on any env: clipped to its action space
    env = envs.PerturbedEnv(gym.make("Pendulum-v1"), [P.make("action/bias", sigma=5.0)])
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0], dtype=np.float32))
    assert info["executed_action"].tolist() == [2.0]


# ---------------------------------------------------------------------------------------
# irrelevant objects: one scene with distractors, built once for these tests
@pytest.fixture(scope="module")
def distractor_env(spatial_env):
    env = envs.PerturbedEnv(spatial_env, [OBJECTS])
    yield env
    env.detach()


def test_distractors_are_near_visible_and_from_other_tasks(distractor_env, spatial_env):
    env = distractor_env
    scene = env.unwrapped
    assert isinstance(scene, DistractorLiberoEnv) and scene is not spatial_env
    obs, info = env.reset(seed=0, options=INIT)
    placed = info["distractors"]
    assert len(placed) == 3 and not scene.last_placement["failed"]
    here = scene_categories(spatial_env.bddl_file)
    candidates = distractor_candidates(spatial_env.bddl_file)
    positions = scene.object_positions()
    anchors = scene.anchors()  # footprints of the bowl (target) and the plate (goal)
    assert scene.anchor_names() == {"target": "akita_black_bowl_1", "goal": "plate_1"}
    for d in placed:
        assert d["category"] not in here and d["category"] in candidates
        assert d["name"] in scene.robosuite_env.objects_dict
        near = min(distance_to_box(positions[d["name"]], anchors[k]) for k in ("target", "goal"))
        assert near <= 0.15 + 0.01, d  # (1 cm: the settle steps)
    pixels = scene.distractor_pixels()
    assert all(pixels[d["name"]] >= scene.min_pixels for d in placed), pixels
    # collision-free: after the settle steps no distractor touches anything but the table
    m, data = scene.sim.model._model, scene.sim.data._data
    roots = {m.body_rootid[scene.robosuite_env.obj_body_id[d["name"]]] for d in placed}
    table = m.body("table").id
    for c in data.contact[:data.ncon]:
        b1, b2 = m.body_rootid[m.geom_bodyid[c.geom1]], m.body_rootid[m.geom_bodyid[c.geom2]]
        if b1 in roots or b2 in roots:
            assert table in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]), (b1, b2)
    # the task's own objects start where the stored init state puts them
    spatial_env.reset(seed=0, options=INIT)
    for name, pos in spatial_env.object_positions().items():
        np.testing.assert_allclose(positions[name], pos, atol=2e-3)
    # the env given is untouched
    assert set(spatial_env.robosuite_env.objects_dict) == set(spatial_env.object_positions())
    assert not any(n.endswith("_distractor") for n in spatial_env.robosuite_env.objects_dict)


def test_distractor_positions_are_seeded(distractor_env, spatial_env):
    env = distractor_env
    a = env.reset(seed=0, options=INIT)[1]["distractors"]
    b = env.reset(seed=0, options=INIT)[1]["distractors"]
    c = env.reset(seed=1, options=INIT)[1]["distractors"]
    assert a == b and a != c
    # a new wrapper over the same env (one per episode, as a sweep makes them) reuses the scene
    with render_every(spatial_env, 10**6), wrapped(spatial_env, [OBJECTS]) as again:
        assert again.unwrapped is env.unwrapped
        obs, info = again.reset(seed=0, options=INIT)
        assert info["distractors"] == a and info["rendered"]
        obs, _, _, _, info = again.step(NOOP)
        assert not info["rendered"]  # follows the env given's render_every
        assert obs in again.observation_space  # the last frame, repeated


def test_success_check_works_with_distractors(distractor_env):
    env = distractor_env
    scene = env.unwrapped
    env.reset(seed=0, options=INIT)
    (pred, obj, target), = scene.goal_predicates()
    _, _, _, _, info = env.step(NOOP)
    assert info["success"] is False
    scene.teleport_object(obj, scene.object_positions()[target] + np.array([0, 0, 0.05]))
    successes = []
    for _ in range(20):
        _, reward, terminated, _, info = env.step(NOOP)
        successes.append(info["success"])
        if terminated:
            break
    assert any(successes) and terminated and reward == 1.0


# ---------------------------------------------------------------------------------------
# the same episodes as before the split into one wrapper per concern
GOLDEN_SPECS = {
    "clean": [],
    "action/gaussian": ["action/gaussian"],
    "observation/shift": ["observation/shift"],
    "instruction/lexical": ["instruction/lexical"],
    "environment/external_force": [("environment/external_force", {"interval_min": 3, "interval_max": 3})],
    "environment/lighting": ["environment/lighting"],
    "environment/irrelevant_objects": ["environment/irrelevant_objects"],
    "mixed": ["action/gaussian", "observation/dead_pixel", "instruction/syntactic", "environment/lighting",
              ("environment/external_force", {"interval_min": 3, "interval_max": 3})],
    "instability": [("environment/external_force", {"magnitude": 1e9, "interval_min": 2, "interval_max": 2})],
}


def golden_digests(env, spec: str, steps: int = 12, every: int = 2) -> tuple[str, str]:
    """(state digest, pixel digest) of a seeded perturbed episode: libero_spatial task 0,
    init state 0, seed 7, a fixed action sequence, rendering every ``every`` steps."""
    perts = [P.make(p) if isinstance(p, str) else P.make(p[0], **p[1]) for p in GOLDEN_SPECS[spec]]
    acts = np.random.default_rng(123).uniform(-0.6, 0.6, size=(steps, 7))
    acts[:, 6] = np.where(np.arange(steps) < steps // 2, -1.0, 1.0)
    state, pixels = hashlib.sha256(), hashlib.sha256()

    def arr(h, x):
        x = np.ascontiguousarray(x)
        h.update(f"{x.dtype}{x.shape}".encode())
        h.update(x.tobytes())

    def record(obs, info, reward=0.0, terminated=False, truncated=False):
        arr(state, obs["agent_pos"])
        state.update(repr((obs["task"], float(reward), bool(terminated), bool(truncated), bool(info["success"]),
                           info.get("failure_reason"), info.get("instruction_original"),
                           info.get("perturbation_seed"), bool(info.get("rendered", True)))).encode())
        for k in ("executed_action", "policy_action", "external_force"):
            if k in info:
                arr(state, np.asarray(info[k], dtype=np.float64))
        for d in info.get("distractors", []):
            state.update(repr((d["name"], d["anchor"], d["attempt"])).encode())
            arr(state, np.asarray(d["position"], dtype=np.float64))
        if info.get("rendered", True):
            for key in sorted(obs["pixels"]):
                arr(pixels, obs["pixels"][key])
                arr(pixels, info["pixels_clean"][key])

    before = env.render_every
    penv = envs.PerturbedEnv(env, perts)
    try:
        env.render_every = every
        obs, info = penv.reset(seed=7, options={"init_state": 0})
        record(obs, info)
        for a in acts:
            obs, reward, terminated, truncated, info = penv.step(a)
            record(obs, info, reward, terminated, truncated)
            if terminated or truncated:
                break
    finally:
        env.render_every = before
        penv.detach()
    return state.hexdigest()[:16], pixels.hexdigest()[:16]


#: (state, pixels) digests of golden_digests, recorded with the single-class PerturbedEnv the
#: stack replaced; pixels are compared where the renderer draws the recorded clean frame
GOLDEN_RENDERER = 'e799b244f367001b'
GOLDEN = {
    'clean': ('e14c45d57f510231', '421d25761a456973'),
    'action/gaussian': ('c0e0989439543a0c', '45cc7daa838d82ad'),
    'observation/shift': ('e14c45d57f510231', '7e897d3a21b51faa'),
    'instruction/lexical': ('002205fd00507256', '421d25761a456973'),
    'environment/external_force': ('c9d322c91ea31c6b', 'd9f0a70d0f105d57'),
    'environment/lighting': ('e14c45d57f510231', 'a194984b4f39ed64'),
    'environment/irrelevant_objects': ('e197b94ca45a0b82', 'fc1719423af45cc3'),
    'mixed': ('b6b0f4995a1eb178', 'c387f699276a9288'),
    'instability': ('62336013465d3152', '31a046069d6ed0c7'),
}


@pytest.mark.parametrize("spec", list(GOLDEN))
def test_episodes_match_the_recorded_digests(spatial_env, distractor_env, spec, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the instability case: MuJoCo would write MUJOCO_LOG.TXT here
    state, pixels = golden_digests(spatial_env, spec)
    assert state == GOLDEN[spec][0]
    frame = spatial_env.reset(seed=7, options=INIT)[0]["pixels"]["image"]
    if hashlib.sha256(frame.tobytes()).hexdigest()[:16] != GOLDEN_RENDERER:
        pytest.skip("this renderer draws other pixels than the one the digests were recorded with")
    assert pixels == GOLDEN[spec][1]
