"""RobustVLA's objective: action PGD, pixel PGD, the UCB balancer, the methods through the trainer."""

from __future__ import annotations

import random
import shutil

import pytest
import torch

from robustvla.policies.fake_data import make_fake_dataset
from robustvla.robust.flow_matching import per_sample_flow_matching_loss, sample_flow_noise_time
from robustvla.robust.methods import get_method
from robustvla.robust.robust_methods import (
    InputArms, UCBBalancer, action_fm_loss, action_mask, action_pgd, input_pgd, with_eta,
)
from robustvla.robust.trainer import TrainArgs, train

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
    m = get_method("robustvla", ucb_min_pulls=1)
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


def test_same_seed_same_curve_for_robustvla(fake_path, store, tmp_path):
    args = _args(fake_path, method="robustvla")
    r1 = train(args, progress=False, out_dir=tmp_path / "a")
    r2 = train(args, progress=False, force=True, out_dir=tmp_path / "b")
    assert r1.losses == r2.losses and r1.run_id != r2.run_id


def test_robustvla_kill_and_resume_reproduces_the_run(fake_path, store, tmp_path):
    """The balancer and the method's generator are checkpointed with the model (trainer hook)."""
    args = _args(fake_path, method="robustvla", steps=4, checkpoint_every=2)
    kw = {"ucb_min_pulls": 1}
    full = train(args, progress=False, method_kwargs=kw, out_dir=tmp_path / "full")

    def crash(step, metrics):
        if step == 3:
            raise KeyboardInterrupt("simulated kill")

    with pytest.raises(KeyboardInterrupt):
        train(args, progress=False, force=True, method_kwargs=kw, callback=crash, out_dir=tmp_path / "crashed")
    resumed = train(args, progress=False, force=True, method_kwargs=kw, out_dir=tmp_path / "crashed")
    assert resumed.resumed_from == 2 and resumed.losses == full.losses
