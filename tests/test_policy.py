"""The pi0 policy at tiny sizes: lerobot compatibility, flow matching, processors, save/load, rollout."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustvla.policies import PolicyRunner, load_policy, make_policy
from robustvla.policies.fake_data import make_fake_dataset
from robustvla.policies.pi0 import SHARED_MODULES, RobustPI0Config, RobustPI0Policy, get_size, make_pi0_config
from robustvla.policies.pi0.compat import build_lerobot_pi0
from robustvla.policies.pi0.modeling import LEROBOT_LANGUAGE_MODULES, LEROBOT_VISION_MODULES
from robustvla.robust.data import InMemoryDemos
from robustvla.policies.pi0.flow_matching import per_sample_flow_matching_loss, sample_flow_noise_time
from robustvla.robust.trainer import TrainArgs, build_policy

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def fake_dataset(tmp_path_factory):
    return make_fake_dataset(tmp_path_factory.mktemp("data") / "fake", episodes=4, length=24, resolution=64)


@pytest.fixture(scope="module")
def demos(fake_dataset):
    return InMemoryDemos(fake_dataset, chunk_size=10, resolution=32)


def _random_batch(cfg, b=3, seed=0, tokens=False):
    g = torch.Generator().manual_seed(seed)
    r = cfg.image_resolution[0]
    batch = {
        "observation.images.image": torch.rand(b, 3, r, r, generator=g),
        "observation.images.image2": torch.rand(b, 3, r, r, generator=g),
        "observation.state": torch.randn(b, 8, generator=g),
        "action": torch.randn(b, cfg.chunk_size, 7, generator=g),
    }
    if tokens:
        batch["observation.language.tokens"] = torch.randint(0, 512, (b, 6), generator=g)
        batch["observation.language.attention_mask"] = torch.arange(6)[None] < torch.tensor([[6], [4], [3]])[:b]
    else:
        batch["observation.language.embedding"] = torch.nn.functional.normalize(torch.randn(b, 384, generator=g), dim=-1)
    return batch


# --------------------------------------------------------------------------- sizes and config
def test_bad_size_fails_clearly():
    with pytest.raises(ValueError, match="unknown pi0 size 'huge'; valid sizes: tiny, "):
        make_pi0_config("huge")
    with pytest.raises(ValueError, match="valid sizes"):
        RobustPI0Config(size="medium")
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("tiny", policy="octo")  # openvla and pi0_fast exist (tests/test_backbones.py)


def test_size_constraints_are_checked():
    import dataclasses

    from robustvla.policies.pi0.sizes import GemmaSpec

    bad = dataclasses.replace(get_size("tiny"), name="bad", vlm=GemmaSpec(width=64, depth=3, mlp_dim=128, head_dim=8))
    with pytest.raises(ValueError, match="share head_dim, num_kv_heads and depth"):
        bad.check()
    bad = dataclasses.replace(get_size("tiny"), name="bad", expert=GemmaSpec(width=32, depth=2, mlp_dim=64, head_dim=8, num_heads=4))
    with pytest.raises(ValueError, match="8 heads"):
        bad.check()


def test_param_counts_grow_with_size():
    counts = {s: make_policy(s).num_parameters()["total"] for s in ("tiny", "small")}
    assert counts["tiny"] < 200_000 < counts["small"] < 3_000_000


# --------------------------------------------------------------------------- lerobot compatibility
def test_lerobot_pi0_at_tiny_loads_strict_and_gives_identical_actions():
    """Every path lerobot's (SigLIP, PaliGemma tokens): a genuine lerobot PI0Policy at tiny widths
    loads with strict=True and gives the same actions (same noise) and the same loss."""
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy, PI0Pytorch

    torch.manual_seed(0)
    cfg = make_pi0_config("tiny-lerobot", chunk_size=10, n_action_steps=5)
    ref = build_lerobot_pi0(cfg).eval()
    assert type(ref) is PI0Policy and type(ref.model) is PI0Pytorch
    mine = RobustPI0Policy(cfg).eval()
    assert set(mine.state_dict()) == set(ref.state_dict())
    mine.load_state_dict(ref.state_dict(), strict=True)
    batch = _random_batch(cfg, tokens=True)
    noise = torch.randn(3, cfg.chunk_size, cfg.max_action_dim, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(mine.predict_action_chunk(batch, noise=noise), ref.predict_action_chunk(batch, noise=noise), rtol=0, atol=1e-6)
    # our split prefix/suffix loss equals lerobot's joint forward (no padded steps)
    time = torch.tensor([0.1, 0.5, 0.95])
    images, img_masks = ref._preprocess_images(batch)
    joint = PI0Pytorch.forward(ref.model, images, img_masks, batch["observation.language.tokens"], batch["observation.language.attention_mask"],
                               ref.prepare_state(batch), ref.prepare_action(batch), noise, time)[:, :, :7].mean((1, 2))
    torch.testing.assert_close(per_sample_flow_matching_loss(mine, batch, noise, time), joint, rtol=1e-5, atol=1e-6)


def test_a_saved_lerobot_pi0_checkpoint_loads_through_from_lerobot_pi0(tmp_path):
    """The path a real checkpoint takes (lerobot's config.json type "pi0", its key fixes), here with
    a lerobot PI0Policy at tiny widths saved by lerobot's own save_pretrained."""
    torch.manual_seed(0)
    cfg = make_pi0_config("tiny-lerobot", chunk_size=10, n_action_steps=5)
    ref = build_lerobot_pi0(cfg).eval()
    ref.save_pretrained(tmp_path / "lerobot_pi0")
    assert '"type": "pi0"' in (tmp_path / "lerobot_pi0" / "config.json").read_text()
    mine = RobustPI0Policy.from_lerobot_pi0(tmp_path / "lerobot_pi0", size="tiny-lerobot")  # size "full" for the released checkpoints
    batch = _random_batch(cfg, tokens=True)
    noise = torch.randn(3, cfg.chunk_size, cfg.max_action_dim, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(mine.predict_action_chunk(batch, noise=noise), ref.predict_action_chunk(batch, noise=noise), rtol=0, atol=1e-6)


def test_cpu_tiny_shares_lerobot_module_names_and_loads_them_strictly():
    """The CPU paths (CNN, MiniLM) are extra modules; the shared ones have lerobot's keys and shapes."""
    cfg = make_pi0_config("tiny", chunk_size=10, n_action_steps=5)
    ref, mine = build_lerobot_pi0(cfg).eval(), RobustPI0Policy(cfg).eval()
    shared = lambda sd: {k: v.shape for k, v in sd.items() if k.startswith(SHARED_MODULES)}  # noqa: E731
    assert shared(mine.state_dict()) == shared(ref.state_dict()) and len(shared(ref.state_dict())) > 20
    pwe_m, pwe_r = mine.model.paligemma_with_expert, ref.model.paligemma_with_expert
    pairs = [(pwe_m.gemma_expert.model, pwe_r.gemma_expert.model), (pwe_m.paligemma.model.language_model.layers, pwe_r.paligemma.model.language_model.layers)]
    pairs += [(getattr(mine.model, n), getattr(ref.model, n)) for n in ("action_in_proj", "action_out_proj", "state_proj", "action_time_mlp_in", "action_time_mlp_out")]
    for m, r in pairs:
        m.load_state_dict(r.state_dict(), strict=True)
    missing, unexpected = mine.load_state_dict(ref.state_dict(), strict=False)
    assert all(k.startswith(("model.paligemma_with_expert.cnn_towers.", "model.language_proj.")) for k in missing)
    assert all(k.startswith(LEROBOT_VISION_MODULES + LEROBOT_LANGUAGE_MODULES) for k in unexpected)
    # same prefix (lerobot's, from its vision/language paths) -> identical actions from the suffix
    batch = _random_batch(cfg, tokens=True)
    images, img_masks = ref._preprocess_images(batch)
    prefix = mine.model.encode_prefix.__func__(ref.model, images, img_masks, batch["observation.language.tokens"], batch["observation.language.attention_mask"])
    noise = torch.randn(3, cfg.chunk_size, cfg.max_action_dim, generator=torch.Generator().manual_seed(2))
    state = ref.prepare_state(batch)
    with torch.no_grad():
        ours = mine.model.sample_actions_from_prefix(prefix, state, noise)
        theirs = ref.model.sample_actions(images, img_masks, batch["observation.language.tokens"], batch["observation.language.attention_mask"], state, noise=noise)
    torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-6)


def test_full_size_has_exactly_lerobot_pi0_state_dict():
    """At size "full" the model is lerobot's pi0 as released (built on the meta device: no memory)."""
    from lerobot.policies.pi0.configuration_pi0 import PI0Config
    from lerobot.policies.pi0.modeling_pi0 import PI0Pytorch

    from robustvla.policies.pi0 import RobustPI0Pytorch

    with torch.device("meta"):
        theirs = PI0Pytorch(PI0Config(device="cpu")).state_dict()
        ours = RobustPI0Pytorch(make_pi0_config("full")).state_dict()
    assert {k: v.shape for k, v in ours.items()} == {k: v.shape for k, v in theirs.items()}
    assert sum(v.numel() for v in theirs.values()) > 3e9


# --------------------------------------------------------------------------- flow matching
def test_prefix_is_computed_once_and_reused():
    torch.manual_seed(0)
    policy = make_policy("tiny", chunk_size=10, n_action_steps=5).train()
    batch = _random_batch(policy.config)
    batch["action_is_pad"] = torch.tensor([[False] * 10, [False] * 6 + [True] * 4, [False] * 10])
    g = torch.Generator().manual_seed(0)
    prefix = policy.encode_prefix(batch)
    losses = []
    for _ in range(3):  # e.g. PGD steps on the action noise, one prefix
        noise, t = sample_flow_noise_time(policy, 3, generator=g)
        losses.append(per_sample_flow_matching_loss(policy, batch, noise, t, prefix=prefix))
        torch.testing.assert_close(losses[-1], per_sample_flow_matching_loss(policy, batch, noise, t), rtol=1e-5, atol=1e-6)
    twice = prefix.expand(2)  # the same prefix for two noise draws per sample
    rep = {k: v.repeat_interleave(2, 0) for k, v in batch.items()}
    noise, t = sample_flow_noise_time(policy, 6, generator=g)
    torch.testing.assert_close(per_sample_flow_matching_loss(policy, rep, noise, t, prefix=twice), per_sample_flow_matching_loss(policy, rep, noise, t), rtol=1e-5, atol=1e-6)
    torch.stack(losses).sum().backward()
    assert policy.model.paligemma_with_expert.cnn_towers[0].convs[0].weight.grad.abs().sum() > 0  # through the cached KV
    assert policy.model.language_proj.weight.grad.abs().sum() > 0


def test_loss_averages_real_dims_over_non_padded_steps():
    from robustvla.policies.pi0.flow_matching import interpolate

    torch.manual_seed(0)
    policy = make_policy("tiny-lerobot", chunk_size=10, n_action_steps=5)  # 7-d actions padded to 32
    batch = _random_batch(policy.config, b=2, tokens=True)
    batch["action_is_pad"] = torch.tensor([[False] * 10, [False] * 4 + [True] * 6])
    noise, t = sample_flow_noise_time(policy, 2, generator=torch.Generator().manual_seed(0))
    loss = per_sample_flow_matching_loss(policy, batch, noise, t)
    x_t, u_t = interpolate(policy.prepare_action(batch), noise, t)
    v_t = policy.model.velocity(policy.encode_prefix(batch), policy.prepare_state(batch), x_t, t)
    err = (v_t - u_t)[..., :7].pow(2).mean(-1)
    torch.testing.assert_close(loss, torch.stack([err[0].mean(), err[1, :4].mean()]))


def test_time_sampler_is_lerobots_and_seeded():
    cfg = make_pi0_config("tiny")
    from robustvla.policies.pi0.flow_matching import sample_time

    a = sample_time(cfg, 20000, torch.Generator().manual_seed(3))
    b = sample_time(cfg, 20000, torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and a.min() >= 0.001 and a.max() <= 1.0
    assert abs(a.mean().item() - (1.5 / 2.5 * 0.999 + 0.001)) < 0.01  # Beta(1.5, 1) mean 0.6: leans noisy


def test_tiny_policy_overfits_one_batch(demos):
    """Loss falls at least 10x within 300 steps on one fixed batch (fixed noise and times)."""
    torch.manual_seed(0)
    policy, pre, _ = build_policy(TrainArgs(dataset="-", size="tiny"), demos)
    batch = pre(demos.batch(torch.arange(0, len(demos), len(demos) // 8)[:8]))
    noise, t = sample_flow_noise_time(policy, 8, generator=torch.Generator().manual_seed(0))
    opt = torch.optim.AdamW(policy.parameters(), lr=2e-3, weight_decay=0.0)
    first = None
    for step in range(300):
        loss = per_sample_flow_matching_loss(policy, batch, noise, t).mean()
        first = first or loss.item()
        if loss.item() < first / 10:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first / 10, f"loss {first:.4f} -> {loss.item():.4f} after 300 steps"


# --------------------------------------------------------------------------- processors, save/load
def test_minilm_language_path_paraphrase_and_cache():
    from robustvla.policies.text_encoder import get_text_encoder

    enc = get_text_encoder()
    e = enc.encode(["pick up the black bowl and place it on the plate", "put the black bowl onto the plate", "open the top drawer of the cabinet"])
    assert e[0] @ e[1] > e[0] @ e[2] + 0.1
    assert enc.encode("put the black bowl onto the plate").data_ptr() != e[1].data_ptr()
    assert torch.equal(enc.encode("put the black bowl onto the plate")[0], e[1])


@pytest.mark.parametrize("mode", ["MEAN_STD", "QUANTILES"])
def test_processors_normalise_with_dataset_stats(demos, mode):
    policy, pre, post = build_policy(TrainArgs(dataset="-", size="tiny", normalization=mode), demos)
    raw = demos.batch(torch.arange(16))
    batch = pre(raw)
    st = demos.stats["action"]
    if mode == "MEAN_STD":
        expect = (raw["action"] - torch.as_tensor(st["mean"])) / (torch.as_tensor(st["std"]) + 1e-8)
    else:
        q01, q99 = torch.as_tensor(st["q01"]).float(), torch.as_tensor(st["q99"]).float()
        denom = torch.where(q99 == q01, torch.tensor(1e-8), q99 - q01)
        expect = 2 * (raw["action"] - q01) / denom - 1
    torch.testing.assert_close(batch["action"], expect.float(), rtol=1e-4, atol=1e-4)
    assert batch["observation.language.embedding"].shape == (16, 384)
    torch.testing.assert_close(post(batch["action"]), raw["action"], rtol=1e-4, atol=1e-4)


def _obs(seed=0, res=64):
    rng = np.random.default_rng(seed)
    return {"pixels": {"image": rng.integers(0, 255, (res, res, 3), dtype=np.uint8), "image2": rng.integers(0, 255, (res, res, 3), dtype=np.uint8)},
            "agent_pos": rng.normal(size=8).astype(np.float32), "task": "put the cream cheese in the bowl"}


def test_save_load_gives_identical_actions(demos, tmp_path):
    torch.manual_seed(0)
    policy, pre, post = build_policy(TrainArgs(dataset="-", size="tiny"), demos)
    runner = PolicyRunner(policy, pre, post, seed=7)
    policy.save_pretrained(tmp_path / "pretrained_model")
    pre.save_pretrained(tmp_path / "pretrained_model")
    post.save_pretrained(tmp_path / "pretrained_model")
    loaded = load_policy(tmp_path, seed=7)  # finds pretrained_model/ inside
    for k, v in policy.state_dict().items():
        assert torch.equal(v, loaded.policy.state_dict()[k]), k
    a, b = runner.select_chunk(_obs()), loaded.select_chunk(_obs())
    assert a.shape == (10, 7) and np.array_equal(a, b)
    assert not np.array_equal(loaded.select_chunk(_obs()), b)  # the next query draws new noise
    loaded.reset()
    assert np.array_equal(loaded.select_chunk(_obs()), b)  # reset restores the seed
    with pytest.raises(FileNotFoundError, match="neither a checkpoint folder nor an MLflow run id"):
        load_policy("no-such-run-or-folder")


def test_dataset_missing_a_feature_fails_clearly(tmp_path):
    from robustvla.data import open_dataset

    ds = make_fake_dataset(tmp_path / "nowrist", episodes=1, length=4, resolution=32, drop_features=("observation.images.image2",))
    with pytest.raises(ValueError, match=r"dataset lacks features \['observation.images.image2'\]"):
        InMemoryDemos(ds, chunk_size=4)
    ds = make_fake_dataset(tmp_path / "nostate", episodes=1, length=4, resolution=32, drop_features=("observation.state",))
    with pytest.raises(ValueError, match="dataset lacks features"):
        open_dataset(tmp_path / "nostate")


# --------------------------------------------------------------------------- the real env
def test_rollout_of_tiny_policy_completes_in_libero(demos):
    import robustvla.envs as envs
    from robustvla.eval.rollout import rollout

    torch.manual_seed(0)
    policy, pre, post = build_policy(TrainArgs(dataset="-", size="tiny", chunk_size=10, n_action_steps=5), demos)
    runner = PolicyRunner(policy, pre, post, seed=0)
    env = envs.make("libero_spatial", 0, resolution=64, render_every=5)
    try:
        res = rollout(env, runner, seed=0, init_state=0, max_steps=20, n_action_steps=runner.n_action_steps)
    finally:
        env.close()
    assert res.length == 20 and res.n_queries == 4 and len(res.actions) == 20
    assert all(np.all(np.abs(a) <= 1) for a in res.actions)


def test_demos_decode_frames_only_when_used_and_fingerprint_does_not_depend_on_it(fake_dataset):
    """Finding a finished training run needs the data fingerprint, not the ~1 min full decode."""
    lazy = InMemoryDemos(fake_dataset, chunk_size=10, resolution=32)
    fp = lazy.fingerprint()
    assert lazy._images is None and lazy.resolution == 32
    full = InMemoryDemos(fake_dataset, chunk_size=10, resolution=32)
    assert full.images["observation.images.image"].shape == (len(full), 3, 32, 32)
    assert full.fingerprint() == fp
    other = InMemoryDemos(fake_dataset, chunk_size=10, resolution=16)
    assert other.fingerprint() != fp and InMemoryDemos(fake_dataset, chunk_size=10).resolution == 64
