"""Cell keys hash what the episodes depend on: the resolved perturbation (names,
implementation versions, full parameters), not its spelling, and the simulation's version."""

from __future__ import annotations

import json

import pytest

from robustvla import envs
from robustvla import perturbations as P
from robustvla.eval.specs import Cell, PerturbationSpec


def key(perturbation: str, **kw) -> str:
    return Cell("expert", "v1", "libero_spatial", 0, perturbation, episodes=3, **kw).key


@pytest.mark.parametrize("spellings", [
    # action/gaussian: sigma = 2 x level; the paper's 0.3 is level 0.15
    ("action/gaussian", "action/gaussian@0.15", "action/gaussian:sigma=0.3",
     "action/gaussian@0.5:sigma=0.3"),
    # level 1.0 is the paper's default for these two
    ("environment/irrelevant_objects", "environment/irrelevant_objects@1.0",
     "environment/irrelevant_objects:n=3", "environment/irrelevant_objects:n=3.0"),
    ("instruction/lexical", "instruction/lexical@1.0", "instruction/lexical:fraction=1"),
    ("observation/motion_blur", "observation/motion_blur@0.2",
     "observation/motion_blur:sigma=1,kernel_size=5"),
])
def test_spellings_of_one_perturbation_share_a_key(spellings):
    keys = {key(s) for s in spellings}
    assert len(keys) == 1, keys


def test_different_parameters_give_different_keys():
    base = key("action/gaussian")
    assert key("action/gaussian:sigma=0.2") != base
    assert key("action/gaussian@1.0") != base  # level 1 is sigma = 2.0, not the default 0.3
    assert key("action/uniform:sigma=0.3") != base  # another perturbation, same parameters
    assert key("observation/rotation:per_episode=true") != key("observation/rotation")


def test_clean_mixed_and_pairs_are_distinct():
    keys = [key("clean"), key("mixed"), key("action/gaussian"),
            key("observation/gaussian+action/gaussian"),
            key("action/gaussian+observation/gaussian")]  # applied in the order written
    assert len(set(keys)) == len(keys)


def test_the_prefix_stays_readable():
    assert key("action/gaussian@0.15").startswith("libero_spatial_t0_action-gaussian-sigma0.3_")
    assert key("clean").startswith("libero_spatial_t0_clean_")
    assert key("mixed").startswith("libero_spatial_t0_mixed_")
    pair = key("observation/gaussian+action/uniform")
    assert pair.startswith("libero_spatial_t0_observation-gaussian-sigma70_plus_"
                           "action-uniform-sigma0.04_")


def test_a_version_bump_changes_the_key(monkeypatch):
    before = {p: key(p) for p in ("action/gaussian", "mixed", "clean", "action/uniform")}
    monkeypatch.setattr(P.registry()["action/gaussian"], "version", 2)
    after = {p: key(p) for p in before}
    assert after["action/gaussian"] != before["action/gaussian"]
    assert after["mixed"] != before["mixed"]  # mixed may draw action/gaussian
    assert after["clean"] == before["clean"] and after["action/uniform"] == before["action/uniform"]


def test_the_env_version_is_part_of_every_key(monkeypatch):
    before = [key("clean"), key("action/gaussian")]
    monkeypatch.setattr(envs, "ENV_VERSION", envs.ENV_VERSION + 1)
    after = [key("clean"), key("action/gaussian")]
    assert all(a != b for a, b in zip(before, after, strict=True))


def test_the_episode_count_and_the_spelling_leave_the_key():
    assert key("action/gaussian") == Cell("expert", "v1", "libero_spatial", 0,
                                          "action/gaussian@0.15", episodes=40).key


def test_resolved_lists_name_version_and_every_parameter():
    (item,) = PerturbationSpec("observation/motion_blur@0.4").resolved()
    assert item == {"name": "observation/motion_blur", "version": 1,
                    "params": {"sigma": 2.0, "kernel_size": 9}}
    assert PerturbationSpec("clean").resolved() == "clean"
    mixed = PerturbationSpec("mixed").resolved()["mixed"]
    assert [i["name"] for i in mixed["input"]] == list(P.INPUT_SIDE)
    assert [i["name"] for i in mixed["output"]] == list(P.OUTPUT_SIDE)


def test_editing_a_variants_file_changes_the_key(tmp_path):
    path = tmp_path / "variants.json"
    inst = "pick up the black bowl between the plate and the ramekin and place it on the plate"
    path.write_text(json.dumps({inst: ["take the black bowl to the plate"]}))
    spec = f"instruction/lexical:variants_file={path}"
    first = key(spec)
    path.write_text(json.dumps({inst: ["move the black bowl onto the plate"]}))
    assert key(spec) != first
    path.unlink()
    with pytest.raises(ValueError, match="does not exist"):
        key(spec)


def test_physics_loop_is_not_part_of_the_key_but_msaa_is():
    from robustvla.eval.specs import EnvSettings

    lean, robosuite = (key("clean", env=EnvSettings(physics=p)) for p in ("lean", "robosuite"))
    assert lean == robosuite  # bit-identical loops: one cell
    assert key("clean", env=EnvSettings(msaa=False)) != lean  # other frames: another cell
