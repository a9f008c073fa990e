"""The real-world noise analogues (paper Sec. 5.3): registry and API as the 17's (describe, the
unified level, seeding), each one's definition, and their application to an FR5 env."""

from __future__ import annotations

import json

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from robustvla import perturbations as P
from robustvla.envs.fr5 import FR5Env
from robustvla.envs.fr5.perturbed import FR5PerturbedEnv, as_fr5_perturbations
from robustvla.envs.wrappers import PerturbAction
from robustvla.perturbations.real_world import DIALECT, FILLERS, HOMOPHONES, NEON_COLORS
from conftest import edit_distance

NAMES = P.REAL_WORLD_NAMES
TEXT = "pick up the blue bowl on the blue plate"
TEXTS = (TEXT, "place the bread on the plate", "place the green cup next to the green plate",
         "pick up the bowl on the plate")
CLUTTER = ["can", "juice_box", "ball", "banana", "block"]


@pytest.fixture(scope="module")
def fr5():
    env = FR5Env(0, resolution=32)
    yield env
    env.close()


# ---------------------------------------------------------------------------------- registry
def test_registered_but_not_among_the_papers_17():
    assert NAMES == ("action/motor_calibration", "action/serial_interference", "instruction/speech_recognition",
                     "environment/neon_light", "environment/clutter")
    assert len(P.names()) == 17 and not set(NAMES) & set(P.names())
    assert set(NAMES) <= set(P.registry()) and not set(NAMES) & (set(P.INPUT_SIDE) | set(P.OUTPUT_SIDE))
    with pytest.raises(ValueError, match="valid parameters"):
        P.make("action/serial_interference", sigma=1)


@pytest.mark.parametrize("name", NAMES)
def test_describe_is_json_and_reports_parameters(name):
    p = P.make(name, level=0.5).reset(3)
    d = json.loads(json.dumps(p.describe()))
    assert d["name"] == name and d["level"] == 0.5 and d["seed"] == 3
    assert d["version"] == P.registry()[name].version
    assert set(d["params"]) == set(p.params)
    assert P.make(name).resolved() == P.make(name).resolved()


LEVEL_HALF = {"action/motor_calibration": ("sigma_deg", 2.5), "action/serial_interference": ("p", 0.5),
              "instruction/speech_recognition": ("n_errors", 2), "environment/neon_light": ("intensity", 2.0),
              "environment/clutter": ("n", 2)}
DEFAULTS = {"action/motor_calibration": {"sigma_deg": 1.0}, "action/serial_interference": {"p": 0.15},
            "instruction/speech_recognition": {"n_errors": 2}, "environment/neon_light": {"intensity": 2.0},
            "environment/clutter": {"n": 3}}


@pytest.mark.parametrize("name", NAMES)
def test_level_sets_the_main_parameter_and_defaults(name):
    key, value = LEVEL_HALF[name]
    p = P.make(name, level=0.5)
    assert p.level_param == key and p.params[key] == pytest.approx(value)
    for k, v in DEFAULTS[name].items():
        assert P.make(name).params[k] == v


def _distance(name, level, seeds=range(8)):
    """Mean distance of the perturbed output from the clean one at ``level``."""
    p = P.make(name, level=level)
    d = []
    for s in seeds:
        p.reset(s)
        if name == "action/motor_calibration":
            d.append(np.abs(p.bias()).mean())
        elif name == "action/serial_interference":
            a = [np.r_[np.full(6, 0.1 * (t % 5)), 1.0 if t % 7 < 3 else -1.0] for t in range(300)]
            d += [np.abs(p(x, step=t) - x).mean() for t, x in enumerate(a)]
        elif name == "instruction/speech_recognition":
            for text in TEXTS:
                d.append(edit_distance(text.split(), p(text).split()) / len(text.split()))
        elif name == "environment/neon_light":
            d.append(float(np.linalg.norm(p.light_at(0)[0])))
        else:
            d.append(len(p.choose(CLUTTER)))
    return float(np.mean(d))


@pytest.mark.parametrize("name", NAMES)
def test_distance_from_clean_rises_with_level(name):
    d = [_distance(name, x) for x in (0.0, 0.25, 0.5, 1.0)]
    assert d[0] == 0.0, f"level 0 must be the identity, got distances {d}"
    assert all(a < b for a, b in zip(d, d[1:], strict=False)), d


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_draws_other_seed_other_draws(name):
    def draws(seed):
        p = P.make(name).reset(seed)
        if name == "action/motor_calibration":
            return p.bias().tolist()
        if name == "action/serial_interference":
            return [p.sample_params(t)["event"] for t in range(60)]
        if name == "instruction/speech_recognition":
            return [p(t) for t in TEXTS]
        if name == "environment/neon_light":
            rgb, pos = p.light_at(0)
            return rgb.tolist() + pos.tolist()
        return [p.choose(CLUTTER), p.placements(0)]

    assert draws(5) == draws(5)
    assert draws(5) != draws(6)
    with pytest.raises(RuntimeError, match="reset"):
        p = P.make(name)
        p.bias() if name == "action/motor_calibration" else p.sample_params(0) if name in (
            "action/serial_interference", "environment/neon_light") else p.choose(CLUTTER) if name == "environment/clutter" else p(TEXT)


def test_bad_parameters_raise_value_errors():
    for name, params in (("action/motor_calibration", {"sigma_deg": -1}), ("action/serial_interference", {"p": 1.5}),
                         ("action/serial_interference", {"max_delay": 0}), ("instruction/speech_recognition", {"kinds": ("nope",)}),
                         ("environment/neon_light", {"colors": ("beige",)}), ("environment/clutter", {"n": -1})):
        with pytest.raises(ValueError):
            P.make(name, **params)


# ---------------------------------------------------------------------------------- definitions
def test_motor_calibration_bias_has_the_stated_spread_and_is_constant_per_episode():
    p = P.make("action/motor_calibration", sigma_deg=2.0)
    biases = np.array([p.reset(s).bias() for s in range(2000)])
    assert np.degrees(biases).std() == pytest.approx(2.0, rel=0.05)
    assert abs(np.degrees(biases).mean()) < 0.1
    p.reset(1)
    np.testing.assert_array_equal(p.bias(), p.bias())
    with pytest.raises(TypeError, match="joint readings"):
        p(np.zeros(7), step=0)


def test_serial_interference_events_have_the_stated_rates():
    p = P.make("action/serial_interference", p=0.3).reset(0)
    events = [p.sample_params(t)["event"] for t in range(9000)]
    for e in ("drop", "repeat", "delay"):
        assert events.count(e) / 9000 == pytest.approx(0.1, abs=0.012)
    delays = [p.sample_params(t)["delay"] for t in range(9000) if events[t] == "delay"]
    assert set(delays) == {1, 2, 3}


def test_serial_interference_drops_repeats_and_delays_commands():
    p = P.make("action/serial_interference", p=1.0, max_delay=2).reset(3)
    sent = [np.r_[np.full(6, 0.1 * (t + 1)), (-1.0) ** t] for t in range(40)]
    executed = [p(a, step=t) for t, a in enumerate(sent)]
    for t in range(1, 40):
        ev = p.sample_params(t)
        if ev["event"] == "drop":
            np.testing.assert_array_equal(executed[t][:6], 0.0)
            assert executed[t][6] == executed[t - 1][6]
        elif ev["event"] == "repeat":
            np.testing.assert_array_equal(executed[t], executed[t - 1])
        elif t - ev["delay"] >= 0:
            np.testing.assert_array_equal(executed[t], sent[t - ev["delay"]])
    clean = P.make("action/serial_interference", p=0.0).reset(3)
    np.testing.assert_array_equal(clean(sent[4], step=4), sent[4])
    chunk = P.make("action/serial_interference", p=1.0, max_delay=2).reset(3)(np.stack(sent[:5]), step=0)
    np.testing.assert_array_equal(chunk, np.stack(executed[:5]))  # a chunk is its steps in order


@pytest.mark.parametrize("kind", ["homophone", "drop", "repeat", "dialect", "swap", "filler"])
def test_speech_errors_of_each_kind_follow_the_rule_table(kind):
    p = P.make("instruction/speech_recognition", n_errors=1, kinds=(kind,))
    words = TEXT.split()
    for s in range(20):
        out = p.reset(s)(TEXT).split()
        if kind == "homophone":
            diff = [(a, b) for a, b in zip(words, out, strict=True) if a != b]
            assert len(diff) == 1 and diff[0][1] in HOMOPHONES[diff[0][0]]
        elif kind == "drop":
            assert len(out) == len(words) - 1 and edit_distance(words, out) == 1
        elif kind == "repeat":
            assert len(out) == len(words) + 1 and any(out[i] == out[i + 1] for i in range(len(out) - 1))
        elif kind == "dialect":
            swapped = " ".join(out)
            assert any(r in swapped.split() or r in swapped for options in DIALECT.values() for r in options) and out != words
        elif kind == "swap":
            assert sorted(out) == sorted(words) and out != words
        else:
            fillers = [f.split() for f in FILLERS]
            assert any(out[i:i + len(f)] == f and out[:i] + out[i + len(f):] == words
                       for f in fillers for i in range(len(out)))
    assert P.make("instruction/speech_recognition", n_errors=0).reset(0)(TEXT) == TEXT


def test_neon_light_colour_and_place_come_from_their_tables():
    p = P.make("environment/neon_light")
    colours = set()
    for s in range(60):
        d = p.reset(s).sample_params()
        colours.add(d["color"])
        np.testing.assert_allclose(d["rgb"], 2.0 * np.asarray(NEON_COLORS[d["color"]]))
        assert all(lo <= x <= hi for x, (lo, hi) in zip(d["position"], p.region, strict=True))
        assert np.array_equal(p.light_at(0)[1], p.light_at(99)[1])  # one place per episode
    assert colours == set(NEON_COLORS)


def test_clutter_chooses_distinct_objects_and_spots_in_the_unit_square():
    p = P.make("environment/clutter").reset(2)
    assert len(set(p.choose(CLUTTER))) == 3 and p.choose(CLUTTER) == p.choose(sorted(CLUTTER, reverse=True))
    for attempt in range(5):
        for spot in p.placements(attempt):
            assert all(0 <= u <= 1 for u in spot["uv"]) and len(spot["rgb"]) == 3
    assert p.placements(0) != p.placements(1)
    with pytest.raises(ValueError, match="candidates"):
        p.choose(["can"])


# ---------------------------------------------------------------------------------- on the FR5
def test_motor_calibration_biases_the_readings_and_the_state(fr5):
    clean, _ = fr5.reset(seed=0)
    env = FR5PerturbedEnv(fr5, ["action/motor_calibration"], level=0.6)
    try:
        obs, info = env.reset(seed=0)
        bias = info["joint_bias"]
        assert np.abs(bias).max() > 0
        np.testing.assert_allclose(fr5.controller.readings(fr5.data) - fr5.data.qpos[fr5.controller.qpos_adr], bias, atol=1e-12)
        # the state is what the readings say, not where the grip site is
        assert np.linalg.norm(obs["agent_pos"][:3] - fr5.eef_pose()[0]) > 1e-3
    finally:
        env.detach()
    np.testing.assert_array_equal(fr5.controller.bias, 0.0)
    with pytest.raises(TypeError, match="joint readings"):
        PerturbAction(fr5, [P.make("action/motor_calibration").reset(0)]).step(np.zeros(7))


def test_neon_light_and_clutter_change_the_scene_and_are_restored(fr5):
    fr5.reset(seed=1)
    clean = fr5.render()
    env = FR5PerturbedEnv(fr5, ["environment/neon_light", "environment/clutter"])
    try:
        obs, info = env.reset(seed=1)
        assert len(info["clutter"]) == 3 and info["neon"]["color"] in NEON_COLORS
        assert float(fr5.model.light("neon").diffuse.max()) > 0
        placed = [fr5.body_pose(f"clutter_{c['object']}")[0] for c in info["clutter"]]
        for pos in placed:  # on the table, clear of the task's objects
            assert abs(pos[2]) < 0.01
            for name in fr5.object_names:
                assert np.linalg.norm(pos[:2] - fr5.body_pose(name)[0][:2]) > 0.05
        assert np.abs(obs["pixels"]["image"].astype(int) - clean.astype(int)).mean() > 1.0
        again, info2 = env.reset(seed=1)
        assert info2["clutter"] == info["clutter"]
        np.testing.assert_array_equal(again["pixels"]["image"], obs["pixels"]["image"])
    finally:
        env.detach()
    fr5.reset(seed=1)
    assert float(fr5.model.light("neon").diffuse.max()) == 0.0 and not fr5.reset_hooks
    np.testing.assert_array_equal(fr5.render(), clean)


def test_speech_and_serial_and_the_17s_observation_noise_compose_on_the_fr5(fr5):
    env = FR5PerturbedEnv(fr5, ["instruction/speech_recognition", "action/serial_interference", "observation/gaussian"])
    try:
        obs, info = env.reset(seed=4)
        assert obs["task"] != info["instruction_original"] == fr5.instruction
        assert obs in env.observation_space
        for _ in range(3):
            obs, *_ , info = env.step(np.full(7, 0.2))
            assert "executed_action" in info and obs in env.observation_space
        check_env(env)
    finally:
        env.detach()


def test_libero_scene_perturbations_are_refused_on_the_fr5():
    for name in ("environment/external_force", "environment/lighting", "environment/irrelevant_objects"):
        with pytest.raises(ValueError, match="LIBERO-scene"):
            as_fr5_perturbations([name])
    with pytest.raises(ValueError, match="more than once"):
        as_fr5_perturbations(["environment/neon_light", "environment/neon_light"])


def test_the_generic_stack_hands_an_fr5_env_to_its_own_wrappers():
    from robustvla.envs.perturbed import wrap_perturbations
    from robustvla.envs.toy import ToyCameraEnv

    env = wrap_perturbations(FR5Env(task=0, resolution=64), ["environment/neon_light", "observation/gaussian"])
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    # the FR5's simulator-side perturbations have no LIBERO wrapper: refused, never ignored
    with pytest.raises(ValueError, match="valid on LIBERO"):
        wrap_perturbations(ToyCameraEnv(), ["environment/neon_light"])
