"""The env contract: every observation of LiberoEnv and of the perturbed stack matches
``observation_space`` on every step, rendered or not; gymnasium's ``check_env`` passes."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import robustvla.envs as envs
from robustvla import perturbations as P
from robustvla.envs.perturbed import FORCE, LIGHTING

pytestmark = pytest.mark.slow
INIT = {"init_state": 0}
#: a bit of every modality that needs no scene rebuild
PERTURBATIONS = ("action/gaussian", "observation/gaussian", "instruction/lexical", LIGHTING, FORCE)


@contextlib.contextmanager
def render_every(env, every):
    before = env.render_every
    env.render_every = every
    try:
        yield env
    finally:
        env.render_every = before


def actions(n, seed=0):
    a = np.random.default_rng(seed).uniform(-0.5, 0.5, size=(n, 7))
    a[:, 6] = -1.0
    return a


def test_check_env_passes_on_libero(spatial_env):
    check_env(spatial_env)


def test_check_env_passes_on_the_perturbed_stack(spatial_env):
    env = envs.PerturbedEnv(spatial_env, list(PERTURBATIONS))
    try:
        check_env(env)
    finally:
        env.detach()


def test_libero_observations_match_the_space_when_not_rendering(spatial_env):
    with render_every(spatial_env, 3):
        obs, info = spatial_env.reset(seed=0, options=INIT)
        last = obs["pixels"]
        for t, a in enumerate(actions(7), start=1):
            obs, _, _, _, info = spatial_env.step(a)
            assert obs in spatial_env.observation_space, t
            assert info["rendered"] == (t % 3 == 0)
            if info["rendered"]:
                last = obs["pixels"]
            else:  # the last frame again, as a copy of its own
                for key, img in obs["pixels"].items():
                    np.testing.assert_array_equal(img, last[key])
                    assert not np.shares_memory(img, last[key])


def test_perturbed_observations_match_the_space_and_repeat_the_last_perturbed_frame(spatial_env):
    env = envs.PerturbedEnv(spatial_env, list(PERTURBATIONS))
    try:
        with render_every(spatial_env, 3):
            obs, info = env.reset(seed=1, options=INIT)
            last = obs["pixels"]
            for t, a in enumerate(actions(7), start=1):
                obs, _, terminated, _, info = env.step(a)
                assert obs in env.observation_space, t
                assert not terminated
                if info["rendered"]:
                    assert "pixels_clean" in info
                    last = obs["pixels"]
                else:  # no new draw on an old frame: the frame the policy saw last
                    assert "pixels_clean" not in info
                    for key, img in obs["pixels"].items():
                        np.testing.assert_array_equal(img, last[key])
                        assert not np.shares_memory(img, last[key])
    finally:
        env.detach()


def test_a_failed_step_keeps_the_contract(spatial_env, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo would write MUJOCO_LOG.TXT here
    huge = P.make(FORCE, magnitude=1e9, interval_min=2, interval_max=2)
    env = envs.PerturbedEnv(spatial_env, [huge, "observation/gaussian"])
    try:
        with render_every(spatial_env, 10**6):
            obs, _ = env.reset(seed=0, options=INIT)
            first = obs["pixels"]
            for _ in range(6):
                obs, _, terminated, _, info = env.step(np.zeros(7))
                assert obs in env.observation_space
                if terminated:
                    break
        assert info["failure_reason"] == "sim_instability" and not info["rendered"]
        np.testing.assert_array_equal(obs["pixels"]["image"], first["image"])
    finally:
        env.detach()
