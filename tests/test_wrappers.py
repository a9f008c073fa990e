"""The perturbation wrappers on a tiny env with LIBERO's interface (no simulator): each one
concern, composed by wrap_perturbations, seeded as PerturbedEnv was, keeping the contract."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from robustvla import perturbations as P
from robustvla.envs.instability import GuardInstability
from robustvla.envs.perturbed import PerturbedEnv, wrap_perturbations
from robustvla.envs.toy import ToyCameraEnv
from robustvla.envs.wrappers import PerturbAction, PerturbImages, PerturbInstruction

INPUT_SIDE = ["action/gaussian", "observation/dead_pixel", "instruction/syntactic"]


def run(env, seed, n=6):
    obs, info = env.reset(seed=seed)
    out = [(obs["pixels"]["image"], obs["task"], None)]
    for t in range(n):
        obs, _, _, _, info = env.step(np.full(7, 0.1 * t))
        out.append((obs["pixels"]["image"], obs["task"], info["executed_action"]))
    return out


def test_the_stack_has_one_wrapper_per_concern():
    env = PerturbedEnv(ToyCameraEnv(), INPUT_SIDE)
    kinds = [type(w) for w in env.wrappers()]
    # no simulator: no lighting, force or scene wrapper; the guard passes steps through
    assert kinds == [PerturbInstruction, PerturbImages, PerturbAction, GuardInstability]
    assert [p.name for p in env.wrappers()[0].perturbations] == ["instruction/syntactic"]
    assert env.unwrapped is env.source_env


def test_each_wrapper_applies_its_perturbation_at_its_step():
    toy = ToyCameraEnv(render_every=1)
    env = PerturbedEnv(toy, INPUT_SIDE)
    obs, info = env.reset(seed=3)
    act, img, ins = (P.make(n).reset(3) for n in INPUT_SIDE)
    assert obs["task"] == ins(toy.instruction) and info["instruction_original"] == toy.instruction
    np.testing.assert_array_equal(obs["pixels"]["image"], img(info["pixels_clean"]["image"], step=0, camera="agentview"))
    for t in range(3):
        a = np.full(7, 0.2)
        obs, _, _, _, info = env.step(a)
        np.testing.assert_array_equal(info["executed_action"], np.clip(act(a, step=t), -1, 1))
        np.testing.assert_array_equal(info["policy_action"], a)
        np.testing.assert_array_equal(obs["pixels"]["image"],
                                      img(info["pixels_clean"]["image"], step=t + 1, camera="agentview"))


def test_same_seed_same_episode_and_unseeded_resets_draw_new_seeds():
    env = PerturbedEnv(ToyCameraEnv(), INPUT_SIDE)
    a, b, c = run(env, 5), run(env, 5), run(env, 6)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1] == y[1]
    assert any(not np.array_equal(x[0], y[0]) for x, y in zip(a, c))
    env.reset(seed=5)
    first = env.reset()[1]["perturbation_seed"]
    second = env.reset()[1]["perturbation_seed"]
    env.reset(seed=5)
    assert env.reset()[1]["perturbation_seed"] == first and first != second != 5
    assert {d["seed"] for d in env.reset()[1]["perturbations"]} == {env.episode_seed}


def test_repeated_frames_are_the_last_perturbed_ones_and_match_the_space():
    env = PerturbedEnv(ToyCameraEnv(render_every=3), ["observation/gaussian"])
    obs, info = env.reset(seed=0)
    last = obs["pixels"]["image"]
    for t in range(1, 8):
        obs, _, _, _, info = env.step(np.full(7, 0.3))
        assert obs in env.observation_space
        assert info["rendered"] == (t % 3 == 0) and ("pixels_clean" in info) == info["rendered"]
        if info["rendered"]:
            last = obs["pixels"]["image"]
        else:
            np.testing.assert_array_equal(obs["pixels"]["image"], last)
            assert not np.shares_memory(obs["pixels"]["image"], last)


def test_check_env_passes_on_the_toy_stack():
    check_env(ToyCameraEnv())
    check_env(PerturbedEnv(ToyCameraEnv(), INPUT_SIDE))


def test_wrappers_take_only_their_modality():
    with pytest.raises(ValueError, match="PerturbAction takes action perturbations"):
        PerturbAction(ToyCameraEnv(), [P.make("observation/gaussian")])
    with pytest.raises(ValueError, match="PerturbImages takes observation perturbations"):
        PerturbImages(ToyCameraEnv(), [P.make("action/gaussian")])
    with pytest.raises(ValueError, match="PerturbInstruction takes instruction perturbations"):
        PerturbInstruction(ToyCameraEnv(), ["instruction/lexical"])
    with pytest.raises(TypeError, match="need a LIBERO env"):
        wrap_perturbations(ToyCameraEnv(), ["environment/lighting"])
    with pytest.raises(TypeError, match="unexpected arguments"):
        wrap_perturbations(ToyCameraEnv(), ["action/bias"], gap=0.01)


def test_a_wrapper_alone_starts_its_perturbation_at_a_seeded_reset():
    p = P.make("action/uniform")
    env = PerturbAction(gym.make("Pendulum-v1"), [p])
    env.reset(seed=4)
    assert p.seed == 4
    env.reset()  # no seed: the episode seed it has
    assert p.seed == 4
    _, _, _, _, info = env.step(np.array([0.0], dtype=np.float32))
    assert -2.0 <= info["executed_action"][0] <= 2.0
