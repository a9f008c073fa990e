"""The autoregressive backbones (pi0-FAST, OpenVLA-style): FAST tokenizer, bins, undecodable
outputs, training with the trainer, acting in LIBERO, RobustVLA's bin search (tiny sizes)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from robustvla.policies import PolicyRunner, load_policy
from robustvla.policies.fake_data import make_fake_dataset
from robustvla.policies.openvla import ActionBins, MiniLMPromptEmbeddingStep, RobustOpenVLAPolicy, make_openvla_config
from robustvla.policies.pi0_fast import TOKENIZER_DIR, FastActionTokenizer, RobustPI0FastPolicy, make_pi0_fast_config
from robustvla.policies.text_encoder import get_text_encoder
from robustvla.robust.data import InMemoryDemos
from robustvla.robust.methods import get_method
from robustvla.robust.robust_methods import InputArms
from robustvla.robust.trainer import TrainArgs, build_policy, train

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def fake_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "fake"
    make_fake_dataset(path, episodes=3, length=20, resolution=64)
    return path


@pytest.fixture(scope="module")
def demos(fake_path):
    from robustvla.data import open_dataset

    return InMemoryDemos(open_dataset(str(fake_path)), chunk_size=10, resolution=32)


def _batch(pre, demos, n=4):
    return pre(demos.batch(torch.arange(n) * 3, shift_px=2, generator=torch.Generator().manual_seed(0)))


def _expert_actions(env, steps: int, seed: int = 3) -> np.ndarray:
    """(steps, 7) actions of the scripted expert the demonstrations are recorded with."""
    from robustvla.experts import make_expert, reset_random

    reset_random(env, seed)
    expert = make_expert(env)
    expert.reset()
    actions = []
    render_every, env.render_every = env.render_every, 10**9  # the expert reads no image (rendering was 57 of 60 s)
    try:
        for _ in range(steps):
            actions.append(expert.act())
            env.step(actions[-1])
    finally:
        env.render_every = render_every  # the session's shared env
    return np.stack(actions)


# --------------------------------------------------------------------------- FAST tokenizer
def test_fast_tokenizer_round_trip_on_expert_chunks(spatial_env, tmp_path):
    """Real expert chunks (10 x 7), normalised by their 1st-99th percentiles: BPE is lossless, the
    round trip is off by at most 0.5 * sqrt(H) / scale = 0.158 per entry (rounding of the DCT
    coefficients, spread by the orthonormal inverse DCT), and a saved tokenizer loads identically."""
    from scipy.fft import dct

    actions = _expert_actions(spatial_env, 120)
    q01, q99 = np.quantile(actions, 0.01, 0), np.quantile(actions, 0.99, 0)
    norm = 2 * (actions - q01) / np.where(q99 - q01 == 0, 1e-8, q99 - q01) - 1
    chunks = np.stack([norm[i : i + 10] for i in range(len(norm) - 9)])
    tok = FastActionTokenizer.fit(list(chunks), scale=10, vocab_size=1024)
    ids = tok.encode(chunks)
    assert max(map(len, ids)) < 70  # BPE compresses the 70 coefficients
    decoded, counters = tok.decode(ids, 10, 7)
    assert not counters["decode_failed"].any() and not counters["decode_relaxed"].any()
    rounded = np.around(dct(chunks, axis=1, norm="ortho") * 10)
    assert np.array_equal(np.around(dct(decoded, axis=1, norm="ortho") * 10), rounded)  # coefficients exact
    err = np.abs(decoded - chunks)
    assert tok.error_bound(10) == pytest.approx(0.5 * np.sqrt(10) / 10)
    assert err.max() <= tok.error_bound(10) and err.std() < 0.05
    tok.save(tmp_path / "fast")
    again = FastActionTokenizer.load(tmp_path / "fast")
    assert again.encode(chunks) == ids and np.array_equal(again.decode(ids, 10, 7)[0], decoded)


def test_an_undecodable_sequence_is_counted_not_raised(demos):
    """lerobot's fallbacks: a wrong coefficient count is zero-padded or cut ("relaxed"), a
    sequence that cannot decode (BOS, PAD, an id the tokenizer lacks) gives zero actions ("failed");
    the runner counts them per episode and returns a chunk."""
    torch.manual_seed(0)
    policy, pre, post = build_policy(TrainArgs(dataset="-", policy="pi0_fast", size="tiny"), demos)
    cfg, tok = policy.config, policy.action_tokenizer
    good = tok.encode(np.zeros((1, 10, 7)))[0]
    rows = [good + [cfg.eos_id], good[:1] + [cfg.eos_id], [cfg.bos_id, cfg.eos_id], [cfg.eos_id], [cfg.pad_id] * 3]
    width = max(map(len, rows))
    tokens = torch.tensor([r + [cfg.eos_id] * (width - len(r)) for r in rows])
    actions, counters = policy.decode_tokens(tokens)
    assert actions.shape == (5, 10, 7) and torch.isfinite(actions).all()
    assert counters["decode_failed"].tolist() == [False, False, True, True, True]
    assert counters["decode_relaxed"].tolist() == [False, True, False, False, False]
    assert torch.equal(actions[2:], torch.zeros(3, 10, 7))

    runner = PolicyRunner(policy, pre, post, seed=0)
    policy.model.greedy = lambda prefix, bos, steps, allowed, eos: torch.full((prefix.pad_masks.shape[0], 4), bos)  # always BOS: never decodes
    chunk = runner.select_chunk(_obs())
    assert chunk.shape == (10, 7) and np.all(np.isfinite(chunk))
    assert runner.episode_counters == {"decode_failed": 1, "decode_relaxed": 0}
    runner.select_chunk(_obs())
    assert runner.episode_counters["decode_failed"] == 2
    runner.reset(seed=1)
    assert runner.episode_counters == {}


def _obs():
    rng = np.random.default_rng(0)
    return {"pixels": {c: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for c in ("image", "image2")}, "agent_pos": np.zeros(8, np.float32), "task": "put the bowl on the plate"}


# --------------------------------------------------------------------------- OpenVLA bins
def test_bins_and_their_decode_inverse():
    bins = ActionBins(256)
    ids = torch.arange(256)
    centres = bins.decode(ids)
    assert torch.equal(bins.encode(centres), ids)  # each centre is in its own bin
    assert centres[0] == pytest.approx(-1 + 1 / 256) and centres[-1] == pytest.approx(1 - 1 / 256)
    x = torch.rand(10_000, generator=torch.Generator().manual_seed(0)) * 2 - 1
    assert (bins.decode(bins.encode(x)) - x).abs().max() <= bins.half_width == 1 / 256
    assert bins.encode(torch.tensor([-1.0, 1.0, -7.0, 7.0])).tolist() == [0, 255, 0, 255]  # ends and clipping
    assert torch.all(torch.diff(bins.encode(torch.linspace(-1, 1, 1000))) >= 0)


def test_openvla_prompt_and_gripper_normalisation(demos):
    policy, pre, post = build_policy(TrainArgs(dataset="-", policy="openvla", size="tiny"), demos)
    assert isinstance(policy, RobustOpenVLAPolicy) and (policy.config.chunk_size, policy.config.n_action_steps) == (1, 1)
    raw = demos.batch(torch.arange(4))
    batch = pre(raw)
    enc = get_text_encoder()
    expected = enc.encode([f"What action should the robot take to {t}?" for t in raw["task"]])
    assert torch.allclose(batch["observation.language.embedding"], expected)
    assert batch["task"] == raw["task"]  # the instruction itself is kept (the arms perturb it)
    assert torch.equal(batch["action"][..., 6], raw["action"][..., 6])  # the gripper is not normalised
    assert any(isinstance(s, MiniLMPromptEmbeddingStep) for s in pre.steps)
    arms = InputArms(["instruction/lexical"])
    out = arms.apply(0, batch, torch.Generator().manual_seed(0), policy.config.prompt_template)
    assert torch.allclose(out["observation.language.embedding"], enc.encode([policy.config.prompt_template.format(instruction=t) for t in out["task"]]))


# --------------------------------------------------------------------------- RobustVLA on OpenVLA
def test_bin_search_raises_the_cross_entropy_and_stays_within_one_bin(demos):
    torch.manual_seed(0)
    policy, pre, _ = build_policy(TrainArgs(dataset="-", policy="openvla", size="tiny"), demos)
    batch = _batch(pre, demos, n=6)
    prefix = policy.encode_prefix(batch)
    targets, pads = policy.target_tokens(batch)
    shifted, trace = policy.worst_bin_shift(prefix, targets)
    assert (shifted - targets).abs().max() <= 1 and (shifted != targets).any()
    assert shifted.min() >= 0 and shifted.max() < policy.config.n_bins
    with torch.no_grad():
        clean, out = policy.per_sample_ce(prefix, targets), policy.per_sample_ce(prefix, shifted)
    assert torch.all(out >= clean - 1e-5) and out.mean() > clean.mean()
    assert all(b >= a - 1e-6 for a, b in zip(trace, trace[1:])) and len(trace) == 8

    terms = get_method("robustvla").objective(policy, batch, None, None)
    assert float(terms["out_rise"]) > 0 and torch.isfinite(terms["loss"])
    terms["loss"].backward()
    fast, _, _ = build_policy(TrainArgs(dataset="-", policy="pi0_fast", size="tiny"), demos)
    with pytest.raises(ValueError, match="output term is not defined"):
        get_method("robustvla").check_policy(fast)
    get_method("no_out").check_policy(fast)  # the input term applies to any head


# --------------------------------------------------------------------------- train, save, act
@pytest.mark.parametrize("policy,n_action_steps", [("pi0_fast", 5), ("openvla", 1)])
def test_each_backbone_trains_and_acts_in_a_libero_episode(policy, n_action_steps, fake_path, spatial_env, mlflow_store, tmp_path):
    from safetensors.torch import load_file

    from robustvla.eval.rollout import rollout

    args = TrainArgs(dataset=str(fake_path), policy=policy, size="tiny", steps=3, batch_size=4, checkpoint_every=3, log_every=1, warmup_steps=1, profile="smoke")
    res = train(args, progress=False, out_dir=tmp_path / "out")
    assert len(res.losses) == 3 and all(np.isfinite(res.losses))
    assert (res.checkpoint_dir / TOKENIZER_DIR).exists() == (policy == "pi0_fast")
    runner = load_policy(res.checkpoint_dir)
    assert type(runner.policy) is {"pi0_fast": RobustPI0FastPolicy, "openvla": RobustOpenVLAPolicy}[policy]
    saved = load_file(str(res.checkpoint_dir / "model.safetensors"))
    assert all(torch.equal(v, saved[k]) for k, v in runner.policy.state_dict().items())
    assert runner.n_action_steps == (5 if policy == "pi0_fast" else 1)

    base = spatial_env.unwrapped
    old = base.render_every
    base.render_every = n_action_steps  # images at the queries
    try:
        first = rollout(spatial_env, runner, seed=0, init_state=0, max_steps=10, n_action_steps=n_action_steps)
        counts = dict(runner.episode_counters)
        again = rollout(spatial_env, runner, seed=0, init_state=0, max_steps=10, n_action_steps=n_action_steps)
    finally:
        base.render_every = old
    assert first.length == 10 and first.n_queries == 10 // n_action_steps
    assert all(np.all(np.abs(a) <= 1) for a in first.actions)
    assert set(counts) == {"decode_failed", "decode_relaxed"}
    assert np.array_equal(np.stack(first.policy_actions), np.stack(again.policy_actions))  # greedy: deterministic
    assert runner.episode_counters == counts  # counted per episode (reset), not accumulated

    # through the harness, as the sweeps run it: the cell executes what the policy returns per query
    # (the OpenVLA-style head: 1, so every query sees a freshly rendered frame) and says so in its key
    from robustvla.eval import harness
    from robustvla.eval.specs import EnvSettings
    from robustvla.eval.sweep import SweepConfig, build_cells

    env = EnvSettings(resolution=64, n_action_steps=5, max_steps=10)
    cell, wrapped = build_cells(SweepConfig(policies=[str(res.checkpoint_dir), harness.BYOVLA_PREFIX + str(res.checkpoint_dir)], env=env, episodes=1))
    assert cell.env.n_action_steps == wrapped.env.n_action_steps == n_action_steps
    try:
        record = harness.run_episode(cell.to_params(), 0)
    finally:
        harness._close_cached_envs()
    assert record["outcome"] != "error", record.get("error")
    assert record["length"] == 10 and record["n_queries"] == 10 // n_action_steps


def test_full_pi0_fast_has_exactly_lerobots_state_dict():
    """At "full" the model is lerobot's PI0FastPytorch (meta device: no memory, no hub)."""
    from lerobot.policies.pi0_fast.configuration_pi0_fast import PI0FastConfig
    from lerobot.policies.pi0_fast.modeling_pi0_fast import PI0FastPytorch

    cfg = make_pi0_fast_config("full")
    cfg.device = "meta"  # the policy moves its model to config.device (lerobot's configs accept no "meta")
    with torch.device("meta"):
        theirs = PI0FastPytorch(PI0FastConfig(device="cpu")).state_dict()
        ours = RobustPI0FastPolicy(cfg).state_dict()
    assert {k: v.shape for k, v in ours.items()} == {f"model.{k}": v.shape for k, v in theirs.items()}
    assert sum(v.numel() for v in theirs.values()) > 2e9
    with pytest.raises(ValueError, match="valid sizes: tiny, small, full"):
        make_pi0_fast_config("tiny-vit")
    with pytest.raises(ValueError, match="valid sizes: tiny, small"):
        make_openvla_config("full")


def test_undecodable_sequences_are_counted_per_cell_and_reported():
    from robustvla.eval.backbones import decode_counts, decode_markdown

    eps = pd.DataFrame({"policy": ["pi0-FAST"] * 3 + ["pi0"], "task": [0, 0, 1, 0], "perturbation": ["clean", "clean", "clean", "clean"], "index": [0, 1, 0, 0],
                        "outcome": ["success", "failure", "error", "success"], "queries": [20, 30, 5, 20], "decode_failed": [0, 2, 5, None], "decode_relaxed": [1, 0, 0, None]})
    counts = decode_counts(eps)
    assert counts.to_dict("records") == [{"policy": "pi0-FAST", "task": 0, "perturbation": "clean", "episodes": 2, "queries": 50, "decode_failed": 2, "decode_relaxed": 1}]
    text = "\n".join(decode_markdown(counts))
    assert "| pi0-FAST | 1 | 50 | 2 (4.0%) | 1 (2.0%) |" in text and "| pi0-FAST | 0 | clean | 2 | 50 | 2 | 1 |" in text
    assert decode_markdown(decode_counts(eps[eps.policy == "pi0"])) == []  # no token head: no section


def test_the_report_tests_whether_pi0s_lead_over_pi0_fast_widens_with_the_level():
    """The appendix claims the gap widens with severity: the report fits the policy x level
    interaction (07's logistic model), and reads a widening and a flat gap apart."""
    from robustvla.eval.backbones import backbones_markdown, fast_trend_tests
    from robustvla.eval.robust_sweep import paired_gains

    rng = np.random.default_rng(0)
    n, levels = 200, (0.0, 0.5, 1.0)
    rows = []
    for name, fast_drop in (("action/gaussian", 0.6), ("observation/gaussian", 0.1)):
        for level in levels:
            spec = "clean" if level == 0 else name
            if level == 0 and name != "action/gaussian":
                continue  # one clean cell serves both perturbations
            for who, drop in (("pi0", 0.1), ("pi0-FAST", fast_drop)):
                rows.append(pd.DataFrame({"policy": who, "task": 0, "perturbation": spec, "level": level, "index": np.arange(n), "outcome": "done",
                                          "success": rng.random(n) < 0.8 - drop * level}))
    sweep = pd.concat(rows, ignore_index=True)
    trend = fast_trend_tests(sweep).set_index("perturbation")
    assert list(trend.index) == ["action/gaussian", "observation/gaussian"] and (trend.pairs == 3 * n).all()
    assert trend.loc["action/gaussian", "coef"] > 0 and trend.loc["action/gaussian", "p_value"] < 1e-3
    assert trend.loc["observation/gaussian", "p_value"] > 0.01
    summary = pd.DataFrame(columns=["policy", "comparable"])
    text = backbones_markdown(summary, {}, paired_gains(sweep, "pi0-FAST", "pi0", paper=None), None, {}, None, trend.reset_index())
    assert "| action/gaussian | 600 | 3 |" in text and "the gap widens with the level, as in the paper" in text
    assert "no trend these 600 pairs can tell from zero" in text


def test_a_level_sweeps_decodes_are_counted_per_level_cell():
    """The pi0/pi0-FAST level sweep's rows name a cell by perturbation and level: each level is
    its own cell, and its clean cell (level 0) keeps the name the 17-row set gives it."""
    from robustvla.eval.backbones import decode_counts

    sweep = pd.DataFrame({"policy": "pi0-FAST", "task": 0, "perturbation": ["clean", "action/gaussian", "action/gaussian", "action/gaussian"],
                          "level": [0.0, 0.025, 0.5, 0.5], "index": [0, 0, 0, 1], "outcome": "failure", "queries": 10, "decode_failed": [0, 1, 2, 3], "decode_relaxed": 0})
    counts = decode_counts(sweep)
    assert counts.perturbation.tolist() == ["clean", "action/gaussian@0.025", "action/gaussian@0.5"]
    assert counts.decode_failed.tolist() == [0, 1, 5] and counts.episodes.tolist() == [1, 1, 2]
