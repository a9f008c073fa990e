"""RobustVLA's objective: action PGD, pixel PGD, the UCB balancer, the methods through the trainer."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import random

import pytest
import torch

from robustvla.policies.fake_data import make_fake_dataset
from robustvla.policies.pi0.flow_matching import per_sample_flow_matching_loss, sample_flow_noise_time
from robustvla.robust.methods import get_method
from robustvla.robust.robust_methods import (
    InputArms, UCBBalancer, action_fm_loss, action_mask, action_pgd, input_pgd, mean_abs_per_dim, with_eta,
)
from robustvla.plots.training import training_dynamics_figure
from robustvla.robust.eps_space import compare_action_eps_spaces
from robustvla.robust.history import metric_history
from robustvla.robust.robust_methods import DEFAULT_ARMS
from robustvla.robust.trainer import TrainArgs, train
from conftest import train_killed_at

torch.set_num_threads(1)
TASKS = ["put the bowl on the plate", "open the top drawer of the cabinet", "put the bowl on the plate"]


@pytest.fixture(scope="module")
def policy():
    from robustvla.policies.pi0.configuration import make_pi0_config
    from robustvla.policies.pi0.modeling import RobustPI0Policy

    torch.manual_seed(0)
    return RobustPI0Policy(make_pi0_config("tiny", chunk_size=4, n_action_steps=2)).train()


@pytest.fixture(scope="module")
def batch():
    from robustvla.policies.text_encoder import get_text_encoder

    g = torch.Generator().manual_seed(1)
    img = torch.rand(1, 3, 32, 32, generator=g).expand(3, 3, 32, 32).clone()  # identical images: per-sample draws must differ
    return {"observation.images.image": img, "observation.images.image2": torch.rand(3, 3, 32, 32, generator=g),
            "observation.state": torch.randn(3, 8, generator=g), "observation.language.embedding": get_text_encoder().encode(TASKS),
            "action": torch.randn(3, 4, 7, generator=g), "action_is_pad": torch.tensor([[False] * 4, [False, False, True, True], [False] * 4]), "task": list(TASKS)}


def _noise(policy, n=3, seed=2):
    return sample_flow_noise_time(policy, n, generator=torch.Generator().manual_seed(seed))


def test_action_pgd_raises_the_loss_inside_its_ball_and_only_on_real_steps(policy, batch):
    noise, t = _noise(policy)
    prefix = policy.encode_prefix(batch)
    actions, state = policy.prepare_action(batch), policy.prepare_state(batch)
    delta, trace = action_pgd(policy, batch, prefix, noise, t, eps=0.03, alpha=0.01, steps=3, generator=torch.Generator().manual_seed(0))
    zero = torch.zeros_like(actions)
    clean = action_fm_loss(policy, batch, prefix, state, actions, zero, noise, t).mean()
    adv = action_fm_loss(policy, batch, prefix, state, actions, delta, noise, t).mean()
    assert len(trace) == 3 and float(adv.detach()) > trace[0] and float(adv.detach()) > float(clean.detach())
    assert float(delta.abs().max()) <= 0.03 + 1e-7 and float(delta.abs().max()) > 0.02
    mask = action_mask(policy, batch)
    assert torch.all(delta[mask == 0] == 0)  # padded dims (7..max) and padded chunk steps untouched
    assert torch.all(delta[:, :, 7:] == 0) and torch.all(delta[1, 2:] == 0)
    assert not torch.equal(delta[0], delta[2])  # per-sample random start
    # the prefix was encoded once; PGD left no trace in any parameter's .grad
    assert all(p.grad is None for p in policy.parameters())


def test_delta_and_eta_get_nonzero_gradients(policy, batch):
    noise, t = _noise(policy)
    prefix = policy.encode_prefix(batch)
    actions, state = policy.prepare_action(batch), policy.prepare_state(batch)
    delta = torch.zeros_like(actions, requires_grad=True)
    (g,) = torch.autograd.grad(action_fm_loss(policy, batch, prefix, state, actions, delta, noise, t).mean(), [delta])
    assert float(g[..., :7].abs().sum()) > 0  # (padded steps get gradient through attention; PGD masks it away)
    eta = torch.zeros_like(batch["observation.images.image"], requires_grad=True)
    adv = {**batch, "observation.images.image": batch["observation.images.image"] + eta}
    (ge,) = torch.autograd.grad(per_sample_flow_matching_loss(policy, adv, noise, t).mean(), [eta])
    assert float(ge.abs().sum()) > 0
    etas, trace = input_pgd(policy, batch, noise, t, generator=torch.Generator().manual_seed(0))
    for k, e in etas.items():
        assert float(e.abs().max()) <= 8 / 255 + 1e-7 and not torch.equal(e[0], e[1])
        x = with_eta(batch, etas)[k]
        assert float(x.min()) >= 0 and float(x.max()) <= 1
    final = per_sample_flow_matching_loss(policy, with_eta(batch, etas), noise, t).mean()
    assert float(final.detach()) > trace[0]
    assert all(p.grad is None for p in policy.parameters())


def test_parameter_gradients_come_from_the_final_objective_alone(policy, batch):
    noise, t = _noise(policy)
    m = get_method("robustvla", ucb_min_pulls=1, action_eps_space="normalized")  # no dataset units here
    m.reseed(5)
    policy.zero_grad(set_to_none=True)
    out = m.objective(policy, batch, noise, t)
    out["loss"].backward()
    g1 = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    policy.zero_grad(set_to_none=True)
    # the same objective, recomputed without any PGD step, from the deltas/etas the method found
    last = m.last
    prefix = policy.encode_prefix(batch)
    actions, state = policy.prepare_action(batch), policy.prepare_state(batch)
    loss = (action_fm_loss(policy, batch, prefix, state, actions, torch.zeros_like(actions), noise, t).mean()
            + action_fm_loss(policy, batch, prefix, state, actions, last["delta"], noise, t).mean()
            + per_sample_flow_matching_loss(policy, with_eta(last["batch_in"], last["etas"]), noise, t).mean())
    assert float(loss.detach()) == pytest.approx(float(out["loss"].detach()), rel=1e-5)
    loss.backward()
    g2 = {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}
    policy.zero_grad(set_to_none=True)
    assert g1.keys() == g2.keys() and len(g1) > 0
    for n in g1:
        torch.testing.assert_close(g1[n], g2[n], rtol=1e-4, atol=1e-6, msg=n)
    for k in ("clean", "out", "in", "out_pgd_rise", "in_pgd_rise", "arm", "reward_raw", "reward_z"):
        assert k in out


def test_arms_draw_per_sample_and_instruction_arms_re_embed(batch):
    arms = InputArms(("observation/gaussian", "observation/rotation", "observation/shift", "instruction/lexical"))
    g = torch.Generator().manual_seed(0)
    for i in range(3):
        x = arms.apply(i, batch, g)["observation.images.image"]
        assert x.shape == batch["observation.images.image"].shape and not torch.equal(x[0], x[1]), arms.names[i]
        assert float(x.min()) >= 0 and float(x.max()) <= 1
    out = arms.apply(3, batch, g)
    assert out["task"] != batch["task"] and out["observation.language.embedding"].shape == (3, 384)
    changed = [a != b for a, b in zip(out["task"], batch["task"])]
    assert any(changed)
    assert arms.available({k: v for k, v in batch.items() if k != "task"}) == [0, 1, 2]


def test_ucb_concentrates_on_the_most_harmful_arm_and_pulls_each_the_minimum():
    means = [0.0, 0.2, 0.5, 1.0, 0.1]  # arm 3 raises the loss most
    rng = random.Random(0)
    b = UCBBalancer([f"a{i}" for i in range(5)], coef=1.0, window=100, min_pulls=10, ema_decay=0.9)
    pulls = []
    for _ in range(600):
        arm = b.select()
        pulls.append(arm)
        b.update(arm, means[arm] + rng.gauss(0, 0.3))
    assert pulls[:50].count(0) == 10 and all(c >= 10 for c in b.counts)  # round robin first
    assert max(range(5), key=lambda i: b.counts[i]) == 3 and b.counts[3] > 0.4 * 600
    assert b.counts[3] > 2 * max(c for i, c in enumerate(b.counts) if i != 3)
    s = b.state_dict()
    b2 = UCBBalancer(b.arms)
    b2.load_state_dict(s)
    assert b2.select() == b.select()


def test_legacy_ucb_settings_reproduce_the_first_balancer():
    """``window_over="rewards", zscore="at_update"`` pulls exactly what the first balancer pulled
    (digest of its 400 pulls on this stream, recorded with that code)."""
    rng = random.Random(0)
    b = UCBBalancer([f"a{i}" for i in range(5)], coef=1.0, window=20, min_pulls=3, ema_decay=0.9, window_over="rewards", zscore="at_update")
    pulls = []
    for t in range(400):
        arm = b.select()
        pulls.append(arm)
        means = [0.0, 0.2, 0.5, 1.0, 0.1] if t < 200 else [1.0, 0.2, 0.5, 0.0, 0.1]
        b.update(arm, means[arm] + rng.gauss(0, 0.3))
    assert b.counts == [197, 5, 18, 175, 5]
    assert hashlib.sha256(json.dumps(pulls).encode()).hexdigest()[:16] == "38661c9989780f35"


def _switch_lag(balancer, means_before, means_after, switch=600, steps=1500, seed=0):
    """Steps after ``switch`` (where the arms' gaps change) until the arm best after it is the most
    pulled of the next 50 pulls; None if that never happens."""
    rng = random.Random(seed)
    best = max(range(len(means_after)), key=lambda i: means_after[i])
    pulls = []
    for t in range(steps):
        arm = balancer.select()
        pulls.append(arm)
        balancer.update(arm, (means_before if t < switch else means_after)[arm] + rng.gauss(0, 0.05))
    return next((t - switch for t in range(switch, steps - 50) if max(set(pulls[t : t + 50]), key=pulls[t : t + 50].count) == best), None)


@pytest.mark.parametrize("seed", [0, 1])
def test_ucb_switches_within_a_window_when_the_pulled_arm_stops_being_the_worst(seed):
    arms = ["a", "b", "c", "d"]
    falls = ([0.30, 0.15, 0.05, 0.0], [0.0, 0.15, 0.05, 0.0])  # the pulled arm's gap falls below arm b's
    rises = ([0.30, 0.0, 0.05, 0.1], [0.30, 0.5, 0.05, 0.1])  # an arm left alone since the warm-up becomes the worst
    for before, after in (falls, rises):
        lag = _switch_lag(UCBBalancer(arms, window=100), before, after, seed=seed)
        assert lag is not None and lag <= 100, (before, after, lag)
    # visits never forgotten: the arm that became the worst is not found again in 900 steps
    assert _switch_lag(UCBBalancer(arms, window=100, window_over="rewards", zscore="at_update"), *rises, seed=seed) is None


def test_ucb_z_scores_wait_for_the_warm_up_and_bad_readings_fail():
    b = UCBBalancer(["a", "b"], min_pulls=3)
    assert [b.update(0, r)["reward_z"] for r in (0.1, 0.5)] == [0.0, 0.0]  # no z from one or two samples
    assert b.update(1, 0.9)["reward_z"] > 0
    old = UCBBalancer(["a", "b"], min_pulls=3, window_over="rewards", zscore="at_update")
    assert [old.update(0, r)["reward_z"] for r in (0.1, 0.5)] == pytest.approx([0.0, 3.0], abs=1e-4)  # the first balancer's second z: 3
    with pytest.raises(ValueError, match="ucb_window_over must be one of visits, rewards"):
        UCBBalancer(["a"], window_over="pulls")
    with pytest.raises(ValueError, match="ucb_zscore must be one of at_select, at_update"):
        get_method("robustvla", ucb_zscore="never")
    with pytest.raises(ValueError, match="action_eps_space must be one of normalized, raw"):
        get_method("robustvla", action_eps_space="std")


def test_raw_action_ball_is_eps_in_env_units_per_dim(policy, batch):
    noise, t = _noise(policy)
    prefix = policy.encode_prefix(batch)
    units = torch.tensor([1.0, 2.0, 4.0, 10.0, 1.0, 0.5, 1.0])  # normalised units per raw unit (1 / sigma_d)
    m = get_method("robustvla", action_eps_space="raw", use_in=False)
    with pytest.raises(ValueError, match="needs the dataset's action statistics"):
        m.action_ball(policy.config.max_action_dim)
    m.set_action_units(units)
    eps, alpha = m.action_ball(policy.config.max_action_dim)
    assert eps[:7].tolist() == pytest.approx((0.03 * units).tolist()) and alpha[:7].tolist() == pytest.approx((0.01 * units).tolist()) and float(eps[7:].abs().sum()) == 0
    delta, _ = action_pgd(policy, batch, prefix, noise, t, eps, alpha, steps=3, generator=torch.Generator().manual_seed(0))
    mask = action_mask(policy, batch)
    per_dim = delta[..., :7].abs().amax((0, 1))
    assert torch.all(per_dim <= 0.03 * units + 1e-6) and torch.all(per_dim > 0.5 * 0.03 * units)
    raw = mean_abs_per_dim(delta, mask, 7) / units  # back in env units: at most eps on every dim
    assert float(raw.max()) <= 0.03 + 1e-6 and float(raw.min()) > 0.01
    m.reseed(0)
    out = m.objective(policy, batch, noise, t)
    assert [k for k in out if k.startswith("out_abs_delta_raw_")] == [f"out_abs_delta_raw_{d}" for d in range(7)]
    assert all(0 < float(out[f"out_abs_delta_raw_{d}"]) <= 0.03 + 1e-6 for d in range(7))
    policy.zero_grad(set_to_none=True)
    # the normalised ball: the raw |delta| of a dim is 0.03 / units_d, large where sigma_d is large
    n = get_method("robustvla", use_in=False, action_eps_space="normalized")
    n.set_action_units(units)
    n.reseed(0)
    out_n = n.objective(policy, batch, noise, t)
    assert float(out_n["out_abs_delta_raw_5"]) > 0.03 and float(out_n["out_abs_delta_raw_3"]) < 0.01


def test_arm_gaps_score_every_arm_without_touching_the_training_draws(policy, batch):
    noise, t = _noise(policy)
    m = get_method("robustvla", arms=("observation/gaussian", "observation/shift", "instruction/lexical"))
    before = m.generator.get_state()
    gaps = m.arm_gaps(policy, batch, noise, t, torch.Generator().manual_seed(3))
    assert list(gaps) == ["observation/gaussian", "observation/shift", "instruction/lexical"] and torch.equal(m.generator.get_state(), before)
    clean = per_sample_flow_matching_loss(policy, batch, noise, t).mean()
    under = per_sample_flow_matching_loss(policy, m.input_arms.apply(0, batch, torch.Generator().manual_seed(3)), noise, t).mean()
    assert gaps["observation/gaussian"] == pytest.approx(float((under - clean).detach()), rel=1e-5, abs=1e-7)
    no_text = m.arm_gaps(policy, {k: v for k, v in batch.items() if k != "task"}, noise, t, torch.Generator().manual_seed(3))
    assert list(no_text) == ["observation/gaussian", "observation/shift"]


# ----------------------------------------------------------------------------- through the trainer
@pytest.fixture(scope="module")
def fake_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "fake"
    make_fake_dataset(path, episodes=2, length=16, resolution=32)
    return path


@pytest.fixture()
def store(tmp_path, monkeypatch, tmp_path_factory):
    import mlflow

    db = tmp_path / "mlflow.db"
    uri = f"sqlite:///{db}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    mlflow.set_tracking_uri(uri)
    return uri


def _args(fake_path, **kw) -> TrainArgs:
    base = dict(dataset=str(fake_path), size="tiny", steps=3, batch_size=4, checkpoint_every=100, log_every=1, warmup_steps=1, profile="smoke")
    return TrainArgs(**{**base, **kw})


COMPONENTS = {"robustvla": ("clean", "out", "in", "out_pgd_rise", "arm", "reward_z"), "no_in": ("clean", "out", "out_pgd_rise"),
              "no_out": ("clean", "in", "in_pgd_rise", "reward_z"), "no_ucb": ("clean", "out", "in", "arm"), "dr": ("flow_matching", "arm")}


def test_every_method_trains_and_logs_its_components(fake_path, store, tmp_path):
    import mlflow

    kw = {"arms": ("instruction/lexical", "observation/gaussian")}
    for method, comps in COMPONENTS.items():
        seen = []
        r = train(_args(fake_path, method=method), progress=False, method_kwargs=kw, out_dir=tmp_path / method, callback=lambda s, m: seen.append(m))
        assert len(r.losses) == 3 and all(torch.isfinite(torch.tensor(r.losses)))
        for c in comps:
            assert f"train/{c}" in seen[-1], (method, c)
            hist = mlflow.MlflowClient().get_metric_history(r.run_id, f"train/{c}")
            assert sorted(h.step for h in hist) == [1, 2, 3], (method, c)
        if method in ("robustvla", "no_out"):  # round robin: step 1 pulls the instruction arm (the batch keeps its task strings)
            assert seen[0]["train/arm"] == 0.0 and seen[0]["train/pulls_lexical"] == 1.0 and seen[-1]["train/pulls_gaussian"] == 1.0 and seen[-1]["train/pulls_lexical"] == 2.0


def test_same_seed_same_curve_for_robustvla_and_arm_gaps_leave_it_unchanged(fake_path, store, tmp_path):
    import mlflow

    args = _args(fake_path, method="robustvla")
    r1 = train(args, progress=False, out_dir=tmp_path / "a")
    r2 = train(args, progress=False, force=True, out_dir=tmp_path / "b")
    assert r1.losses == r2.losses and r1.run_id != r2.run_id
    gapped = train(dataclasses.replace(args, arm_gap_every=2), progress=False, out_dir=tmp_path / "c")
    assert gapped.losses == r1.losses and gapped.run_id != r1.run_id  # scored on its own draws: training unchanged
    client = mlflow.MlflowClient()
    gaps = {k for k in client.get_run(gapped.run_id).data.metrics if k.startswith("arm_gap/")}
    assert gaps == {f"arm_gap/{a.split('/')[-1]}" for a in DEFAULT_ARMS}
    assert [m.step for m in client.get_metric_history(gapped.run_id, "arm_gap/shift")] == [2]
    assert not any(k.startswith("arm_gap/") for k in client.get_run(r1.run_id).data.metrics)  # 3 steps < every 100
    history = metric_history(gapped.run_id)
    assert {"loss", "clean", "pulls_shift", "arm_gap/shift"} <= set(history.columns) and history["arm_gap/shift"].dropna().index.tolist() == [2]
    fig = training_dynamics_figure({"robustvla": history})
    gap_axes = fig.axes[2]
    assert sorted(line.get_label() for line in gap_axes.get_lines() if not line.get_label().startswith("_")) == sorted(a.split("/")[-1] for a in DEFAULT_ARMS)
    params = client.get_run(r1.run_id).data.params
    for name, value in {"ucb_window_over": "visits", "ucb_zscore": "at_select", "ucb_std_floor": "0.001", "action_eps_space": "raw"}.items():
        assert params[f"method.{name}"] == value


def test_robustvla_kill_and_resume_reproduces_the_run(fake_path, store, tmp_path):
    """The balancer and the method's generator are checkpointed with the model (trainer hook)."""
    args = _args(fake_path, method="robustvla", steps=4, checkpoint_every=2)
    kw = {"ucb_min_pulls": 1}
    full = train(args, progress=False, method_kwargs=kw, out_dir=tmp_path / "full")
    train_killed_at(args, 3, tmp_path / "crashed", method_kwargs=kw)
    resumed = train(args, progress=False, force=True, method_kwargs=kw, out_dir=tmp_path / "crashed")
    assert resumed.resumed_from == 2 and resumed.losses == full.losses


def test_a_short_run_in_each_action_eps_space_gives_its_loss_rise_and_raw_deltas(fake_path, store, tmp_path):
    from robustvla.data import open_dataset

    with pytest.raises(ValueError, match="has no action ball"):
        compare_action_eps_spaces(_args(fake_path, method="no_out"))
    df = compare_action_eps_spaces(_args(fake_path, method="no_in", steps=2), progress=False, out_dir=tmp_path)
    assert df.index.tolist() == ["normalized", "raw"]
    assert df["out_rise"].tolist() == pytest.approx((df["out"] - df["clean"]).tolist(), rel=1e-5, abs=1e-6) and (df["out_rise"] > 0).all()
    assert (df["out"] < 10 * df["clean"]).all()  # the fake data's constant action dims (3-5) get no raw ball
    raw = df.loc["raw", [f"abs_delta_raw_{d}" for d in range(7)]]
    assert (raw <= 0.03 + 1e-6).all() and (raw.iloc[[0, 1, 2, 6]] > 0.01).all() and (raw.iloc[[3, 4, 5]] == 0).all()  # raw: at most eps in env units
    std = torch.as_tensor(open_dataset(fake_path).meta.stats["action"]["std"], dtype=torch.float32)
    normalized = torch.tensor(df.loc["normalized", [f"abs_delta_raw_{d}" for d in range(7)]].tolist())
    assert torch.all(normalized <= 0.03 * std + 1e-6)  # normalised: eps sigma_d in env units
