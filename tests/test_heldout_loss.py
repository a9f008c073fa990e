"""The held-out adversarial flow-matching loss (eq. 4) that 09_action_eps relates to action success."""

from __future__ import annotations

import pytest
import torch

from robustvla.data.demos import open_dataset
from robustvla.policies.fake_data import make_fake_dataset
from robustvla.policies.loading import load_policy
from robustvla.robust.data import InMemoryDemos, normalized_per_raw
from robustvla.robust.heldout_loss import heldout_adversarial_loss, heldout_frames
from robustvla.robust.trainer import TrainArgs, train


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny pi0 trained 3 steps on one fake dataset, and another fake dataset it never saw."""
    import mlflow

    root = tmp_path_factory.mktemp("heldout")
    mlflow.set_tracking_uri(f"sqlite:///{root / 'mlflow.db'}")
    make_fake_dataset(root / "train", episodes=2, length=16, resolution=32)
    make_fake_dataset(root / "held", episodes=2, length=16, resolution=32, seed=1)
    args = TrainArgs(dataset=str(root / "train"), size="tiny", steps=3, batch_size=4, checkpoint_every=100, log_every=1, warmup_steps=1, profile="smoke", chunk_size=4, n_action_steps=2)
    run = train(args, progress=False, num_threads=1).run_id
    runner = load_policy(f"mlflow:{run}")
    demos = InMemoryDemos(open_dataset(root / "held"), chunk_size=runner.policy.config.chunk_size, resolution=runner.policy.config.image_resolution[0])
    units = normalized_per_raw(open_dataset(root / "train").meta.stats["action"], "MEAN_STD")
    yield runner, demos, units
    mlflow.set_tracking_uri("")


def test_same_frames_and_draws_give_the_same_loss_and_the_ball_raises_it(trained):
    runner, demos, units = trained
    frames = heldout_frames(12, len(demos))
    a = heldout_adversarial_loss(runner, demos, frames, eps=0.03, batch_size=5)
    b = heldout_adversarial_loss(runner, demos, frames, eps=0.03, batch_size=5)
    assert a == b and a["frames"] == 12
    assert a["loss"] > a["clean"] and a["loss_se"] > 0
    zero = heldout_adversarial_loss(runner, demos, frames, eps=0.0, batch_size=5)
    assert zero["loss"] == pytest.approx(zero["clean"], abs=1e-7) and zero["clean"] == pytest.approx(a["clean"], abs=1e-7)  # same draws
    bigger = heldout_adversarial_loss(runner, demos, frames, eps=0.3, batch_size=5)
    assert bigger["loss"] > a["loss"]


def test_the_raw_ball_needs_the_training_data_units(trained):
    runner, demos, units = trained
    frames = heldout_frames(4, len(demos))
    raw = heldout_adversarial_loss(runner, demos, frames, eps=0.03, space="raw", action_units=units)
    assert raw["loss"] > raw["clean"]
    with pytest.raises(ValueError, match="set_action_units"):
        heldout_adversarial_loss(runner, demos, frames, space="raw")
    with pytest.raises(ValueError, match="one of normalized, raw"):
        heldout_adversarial_loss(runner, demos, frames, space="pixels", action_units=units)  # names the valid spaces
