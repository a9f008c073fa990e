"""``lerobot:<folder>`` policies: tiny ACT / Diffusion checkpoints saved by lerobot's own classes
(random weights, reduced sizes), loaded by lerobot's factory, evaluated through ``robustvla eval``."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest
import torch

from robustvla.policies.loading import CheckpointError

RES = 64


def libero_features(res: int = RES, state: int = 8, action: int = 7, cameras=("image", "image2")):
    from lerobot.configs.types import FeatureType, PolicyFeature

    inputs = {f"observation.images.{c}": PolicyFeature(type=FeatureType.VISUAL, shape=(3, res, res)) for c in cameras}
    inputs["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(state,))
    return inputs, {"action": PolicyFeature(type=FeatureType.ACTION, shape=(action,))}


def save_tiny(kind: str, folder, res: int = RES, **features):
    """A random-weight lerobot ``kind`` policy (act, act_ensemble, diffusion) with its processors."""
    from lerobot.configs.types import FeatureType
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    inputs, outputs = libero_features(res, **features)
    common = dict(input_features=inputs, output_features=outputs, pretrained_backbone_weights=None, device="cpu")
    if kind.startswith("act"):
        from lerobot.policies.act.configuration_act import ACTConfig

        cfg = ACTConfig(chunk_size=4, n_action_steps=1 if kind == "act_ensemble" else 4, temporal_ensemble_coeff=0.01 if kind == "act_ensemble" else None,
                        dim_model=32, n_heads=2, dim_feedforward=64, n_encoder_layers=1, n_decoder_layers=1, latent_dim=8, **common)
    elif kind == "diffusion":
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

        cfg = DiffusionConfig(n_obs_steps=2, horizon=8, n_action_steps=4, down_dims=(16, 32), crop_shape=None, diffusion_step_embed_dim=16, n_groups=4,
                              num_train_timesteps=10, num_inference_steps=2, spatial_softmax_num_keypoints=8, **common)
    else:
        raise ValueError(kind)
    torch.manual_seed(0)
    get_policy_class(cfg.type)(cfg).save_pretrained(folder)
    stats = {}
    for key, feat in {**inputs, **outputs}.items():
        shape = (3, 1, 1) if feat.type is FeatureType.VISUAL else feat.shape
        stats[key] = {"mean": torch.zeros(shape), "std": torch.ones(shape), "min": -torch.ones(shape), "max": torch.ones(shape)}
    for proc in make_pre_post_processors(cfg, dataset_stats=stats):
        proc.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot_ckpts")
    kinds = ["act", "act_ensemble", "diffusion"]  # diffusion: lerobot's Diffusion policy, diffusers pinned in environment.txt
    return {k: save_tiny(k, root / k) for k in kinds}


def fake_obs(res: int = RES, value: int = 0):
    img = np.full((res, res, 3), value, np.uint8)
    return {"pixels": {"image": img, "image2": img.copy()}, "agent_pos": np.zeros(8, np.float32), "task": "pick up the black bowl"}


def test_chunk_policy_queries_chunks_of_its_n_action_steps_seeded(checkpoints):
    from robustvla.policies import load_policy

    runner = load_policy(f"lerobot:{checkpoints['act']}", seed=3)
    assert runner.chunked and runner.n_action_steps == 4
    a = runner.select_chunk(fake_obs())
    assert a.shape == (4, 7) and np.isfinite(a).all()
    runner.reset(seed=3)
    np.testing.assert_array_equal(runner.select_chunk(fake_obs()), a)
    assert not np.allclose(runner.select_chunk(fake_obs(value=200)), a)  # it reads the images


def test_per_step_policy_uses_select_action_and_its_own_queues(checkpoints):
    from robustvla.policies import load_policy

    runner = load_policy(f"lerobot:{checkpoints['act_ensemble']}")
    assert not runner.chunked and runner.n_action_steps == 1
    first = runner.select_chunk(fake_obs())
    assert first.shape == (1, 7)
    runner.select_chunk(fake_obs(value=255))
    assert runner.policy.temporal_ensembler.ensembled_actions is not None  # the policy's own state is used
    runner.reset()
    assert runner.policy.temporal_ensembler.ensembled_actions is None
    np.testing.assert_allclose(runner.select_chunk(fake_obs()), first, atol=1e-6)


def test_diffusion_is_a_per_step_policy_with_an_observation_history(checkpoints):
    from robustvla.policies import load_policy

    runner = load_policy(f"lerobot:{checkpoints['diffusion']}", seed=1)
    assert not runner.chunked
    chunk = runner.select_chunk(fake_obs())
    assert chunk.shape == (1, 7) and np.isfinite(chunk).all()
    assert len(runner.policy._queues["observation.state"]) == 2  # n_obs_steps


def test_dataset_env_settings_and_a_warned_override(checkpoints, tmp_path):
    from robustvla.eval.specs import EnvSettings
    from robustvla.eval.sweep import policy_env

    big = save_tiny("act", tmp_path / "act96", res=96)
    sweep_env = EnvSettings(resolution=64, lite=True, fast_visuals=True, n_action_steps=5, envs_per_worker=4)
    env = policy_env(f"lerobot:{big}", sweep_env)
    assert (env.resolution, env.lite, env.fast_visuals, env.n_action_steps) == (96, False, False, 4)
    assert env.envs_per_worker == 1  # its own action queues: never stepped in lockstep, so the batch-1 key
    assert policy_env("expert", sweep_env) == sweep_env
    with pytest.warns(UserWarning, match="out of distribution"):
        kept = policy_env(f"lerobot:{big}", sweep_env, "sweep")
    assert (kept.resolution, kept.lite, kept.fast_visuals, kept.envs_per_worker) == (64, True, True, 1)
    runner = __import__("robustvla.policies", fromlist=["load_policy"]).load_policy(f"lerobot:{big}")
    assert runner.select_chunk(fake_obs(64)).shape == (4, 7)  # 64 px frames resized to the 96 px it expects
    with pytest.raises(ValueError, match="valid: dataset, sweep"):
        policy_env(f"lerobot:{big}", sweep_env, "mine")


def test_policy_version_is_the_checkpoints_content_hash(checkpoints, tmp_path):
    from robustvla.policies import policy_version

    spec = f"lerobot:{checkpoints['act']}"
    copy = shutil.copytree(checkpoints["act"], tmp_path / "copy")
    assert policy_version(spec) == policy_version(f"lerobot:{copy}")
    proc = json.loads((copy / "policy_preprocessor.json").read_text())
    proc["name"] = "renamed"
    (copy / "policy_preprocessor.json").write_text(json.dumps(proc))
    assert policy_version(spec) != policy_version(f"lerobot:{copy}")  # the saved processors count
    assert len(policy_version(spec)) == 16


def test_a_folder_that_is_not_a_lerobot_checkpoint(tmp_path):
    from robustvla.eval.harness import PolicyLoadError, policy_version
    from robustvla.policies import load_policy

    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="not a lerobot checkpoint: it holds no config.json"):
        load_policy(f"lerobot:{tmp_path / 'empty'}")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(CheckpointError, match="not a lerobot policy config"):
        load_policy(f"lerobot:{tmp_path / 'other'}")
    with pytest.raises(PolicyLoadError, match="lerobot:<folder or hub id>"):
        policy_version(f"lerobot:{tmp_path / 'other'}")


@pytest.mark.parametrize("features, named", [
    ({"state": 9}, r"observation.state has shape \(9,\); the env's state is \(8,\)"),
    ({"action": 14}, r"action has shape \(14,\); the env's action is \(7,\)"),
    ({"cameras": ("image", "front")}, r"image 'observation.images.front' is not an env camera"),
])
def test_mismatched_features_are_named_before_any_episode(tmp_path, features, named):
    from robustvla.cli import main
    from robustvla.eval.harness import PolicyLoadError, policy_version

    bad = save_tiny("act", tmp_path / "bad", **features)
    with pytest.raises(PolicyLoadError, match=named):
        policy_version(f"lerobot:{bad}")
    assert main(["eval", "--profile", "smoke", "--policy", f"lerobot:{bad}", "--episodes", "1", "--results-dir", str(tmp_path / "res")]) == 2
    assert not (tmp_path / "res").exists() or not any((tmp_path / "res").rglob("episodes/*.json"))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["act", "act_ensemble", "diffusion"])
def test_robustvla_eval_runs_a_lerobot_policy_clean_and_perturbed(checkpoints, tmp_path, mlflow_store, kind, capsys):
    from robustvla.cli import main
    from robustvla.eval.sweep import results_table

    # every modality for ACT; the kinds that query at every step (their own action queues) on the
    # rows that meet those queues, the actions and the frames (CI time: 10 full-visuals renders an episode)
    perts = ["clean", "action/gaussian", "observation/shift"] + (["environment/lighting", "instruction/lexical"] if kind == "act" else [])
    rc = main(["eval", "--profile", "smoke", "--policy", f"lerobot:{checkpoints[kind]}", "--tasks", "0", "--episodes", "1", "--max-steps", "10",
               "--record", "0", "--perturbation", *perts, "--results-dir", str(tmp_path)])
    assert rc == 0, capsys.readouterr()
    table = results_table(tmp_path)
    assert sorted(table["perturbation"]) == sorted(perts)
    assert (table["episodes_done"] == 1).all() and (table["errors"] == 0).all()
    cell = json.loads(next(tmp_path.glob("*/cell.json")).read_text())
    assert cell["env"]["resolution"] == RES and not cell["env"]["lite"] and not cell["env"]["fast_visuals"]  # its dataset's settings
    assert cell["env"]["n_action_steps"] == (4 if kind == "act" else 1)
    ep = json.loads(next(tmp_path.glob("*/episodes/*.json")).read_text())
    assert ep["length"] == 10 and ep["n_queries"] == (3 if kind == "act" else 10)


@pytest.mark.slow
def test_env_matches_lerobots_own_libero_env():
    """Same task and init state: upright images (lerobot flips its raw frames in LiberoProcessorStep),
    the 8-d state layout, and the same action moving the end effector the same way."""
    import robustvla.envs as envs
    from robustvla.envs.libero_setup import ensure_libero

    ensure_libero()  # LIBERO's config and scene assets, before lerobot imports libero
    from libero.libero import benchmark
    from lerobot.envs.libero import LiberoEnv
    from lerobot.envs.utils import preprocess_observation
    from lerobot.processor.env_processor import LiberoProcessorStep

    theirs = LiberoEnv(benchmark.get_benchmark_dict()["libero_spatial"](), 0, "libero_spatial", obs_type="pixels_agent_pos",
                       observation_width=RES, observation_height=RES, init_states=True, episode_index=3)
    ours = envs.make("libero_spatial", task=0, resolution=RES, lite=False, fast_visuals=False)
    try:
        def lerobot_view(o):
            batched = {"pixels": {k: v[None] for k, v in o["pixels"].items()},
                       "robot_state": {g: {k: None if v is None else np.asarray(v)[None] for k, v in d.items()} for g, d in o["robot_state"].items()}}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return LiberoProcessorStep()._process_observation(preprocess_observation(batched))

        t0, _ = theirs.reset(seed=0)
        m0, _ = ours.reset(seed=0, options={"init_state": 3})
        v0 = lerobot_view(t0)
        for cam, key in (("image", "observation.images.image"), ("image2", "observation.images.image2")):
            img = v0[key][0].permute(1, 2, 0).numpy() * 255
            same, flipped = np.abs(img - m0["pixels"][cam]).mean(), np.abs(img[::-1, ::-1] - m0["pixels"][cam]).mean()
            # the wrist camera rides on the arm, which settles a few mm apart in the two resets
            assert same < (5 if cam == "image" else 0.25 * flipped), (cam, same, flipped)
        s_t, s_m = v0["observation.state"][0].numpy(), m0["agent_pos"]
        assert s_t.shape == s_m.shape == (8,)
        np.testing.assert_allclose(s_m[:3], s_t[:3], atol=0.02)  # eef position (m)
        np.testing.assert_allclose(s_m[3:6], s_t[3:6], atol=0.1)  # eef axis-angle (rad)
        np.testing.assert_allclose(s_m[6:], s_t[6:], atol=1e-3)  # gripper finger positions
        action = np.array([0.5, -0.3, 0.2, 0.0, 0.0, 0.0, 1.0])  # +x, -y, +z, close the gripper
        for _ in range(8):
            t1, *_ = theirs.step(action)
            m1, *_ = ours.step(action)
        d_t = lerobot_view(t1)["observation.state"][0].numpy() - s_t
        d_m = m1["agent_pos"] - s_m
        cos = d_t[:3] @ d_m[:3] / np.linalg.norm(d_t[:3]) / np.linalg.norm(d_m[:3])
        assert cos > 0.95 and np.sign(d_m[:3]).tolist() == [1, -1, 1], (d_t, d_m)
        assert np.sign(d_t[6]) == np.sign(d_m[6]) == -1  # the same gripper sign convention (+1 closes)
    finally:
        theirs.close()
        ours.close()


@pytest.mark.slow
def test_lerobot_eval_runs_the_perturbed_env_through_the_installed_plugin(checkpoints, tmp_path):
    """``lerobot-eval --env.type=robustvla_libero --env.perturbation=...`` (the plugin registered by
    lerobot's own third-party discovery of the installed lerobot_env_robustvla)."""
    import subprocess
    import sys
    from pathlib import Path

    from lerobot.envs.configs import EnvConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    cls = EnvConfig.get_choice_class("robustvla_libero")
    with pytest.raises(ValueError, match="valid"):
        cls(perturbation="observation/nope")
    frames = {}
    for pert in ("clean", "observation/shift"):
        vec = cls(perturbation=pert, observation_height=RES, observation_width=RES).create_envs(1)["libero_spatial"][0]
        obs, _ = vec.reset(seed=0)
        assert obs["agent_pos"].shape == (1, 8) and obs["pixels"]["image"].shape == (1, RES, RES, 3)
        frames[pert] = obs["pixels"]["image"][0].astype(float)
        vec.close()
    assert np.abs(frames["clean"] - frames["observation/shift"]).mean() > 1  # the perturbation reaches the policy's input
    out = tmp_path / "eval"
    cmd = [str(Path(sys.executable).parent / "lerobot-eval"), f"--policy.path={checkpoints['act']}", "--policy.device=cpu", "--env.type=robustvla_libero",
           "--env.perturbation=observation/shift", f"--env.observation_height={RES}", f"--env.observation_width={RES}", "--env.episode_length=10",
           "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={out}"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
