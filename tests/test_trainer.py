"""The trainer: reproducible, resumable, stops on NaN, data-parallel under accelerate (tiny sizes)."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from robustvla.policies.fake_data import make_fake_dataset
from robustvla.robust.data import InMemoryDemos, normalized_per_raw, random_shift
from robustvla.robust.methods import METHODS, register_method
from robustvla.robust.trainer import NonFiniteLossError, TrainArgs, TrainState, train
from conftest import train_killed_at

torch.set_num_threads(1)
PROJECT = Path(__file__).resolve().parent.parent
# checkpoints/last of a run written by the trainer before TrainState (tiny, 4 steps, stopped after
# its step-2 checkpoint), and that run's uninterrupted loss curve
LEGACY_CHECKPOINT = Path(__file__).resolve().parent / "data" / "legacy_checkpoint_tiny"
LEGACY_LOSSES = [3.4107396602630615, 2.081810474395752, 2.3055951595306396, 1.7828526496887207]


@pytest.fixture(scope="module")
def fake_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "fake"
    make_fake_dataset(path, episodes=4, length=24, resolution=64)
    return path


@pytest.fixture(scope="session")
def mlflow_template(tmp_path_factory):
    """An initialised sqlite store (creating one runs MLflow's migrations: ~10 s), copied per test."""
    import mlflow

    path = tmp_path_factory.mktemp("mlflow-template") / "mlflow.db"
    mlflow.set_tracking_uri(f"sqlite:///{path}")
    mlflow.search_experiments()
    return path


@pytest.fixture()
def store(tmp_path, monkeypatch, mlflow_template):
    import mlflow

    db = tmp_path / "mlflow.db"
    shutil.copy(mlflow_template, db)
    uri = f"sqlite:///{db}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    mlflow.set_tracking_uri(uri)
    return uri


def _args(fake_path, **kw) -> TrainArgs:
    base = dict(dataset=str(fake_path), size="tiny", steps=12, batch_size=8, checkpoint_every=4, log_every=2, warmup_steps=2, profile="smoke")
    return TrainArgs(**{**base, **kw})


def _weights(pretrained: Path) -> dict:
    from safetensors.torch import load_file

    return load_file(str(pretrained / "model.safetensors"))


def test_chunks_pad_at_episode_ends_and_shift_is_seeded(fake_path):
    from robustvla.data import open_dataset

    demos = InMemoryDemos(open_dataset(fake_path), chunk_size=10, resolution=32)
    assert len(demos) == 96 and demos.num_episodes == 4 and demos.images["observation.images.image"].shape == (96, 3, 32, 32)
    b = demos.batch(torch.tensor([0, 20, 23, 24]))
    assert b["action_is_pad"].sum(1).tolist() == [0, 6, 9, 0]  # episode 0 ends at frame 23
    assert torch.equal(b["action"][1, 4:], b["action"][1, 3:4].expand(6, 7))  # padded steps repeat the last action
    assert torch.equal(b["action"][3], demos.action[24:34])
    imgs = demos.images["observation.images.image"][:4]
    g1, g2 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    assert torch.equal(random_shift(imgs, 2, g1), random_shift(imgs, 2, g2)) and random_shift(imgs, 2, g1).shape == imgs.shape


def test_same_seed_gives_same_loss_curve(fake_path, store, tmp_path):
    import mlflow

    args = _args(fake_path)
    r1 = train(args, progress=False, out_dir=tmp_path / "a")
    r2 = train(args, progress=False, force=True, out_dir=tmp_path / "b")
    assert len(r1.losses) == 12 and r1.losses == r2.losses and r1.run_id != r2.run_id
    w1, w2 = _weights(r1.checkpoint_dir), _weights(r2.checkpoint_dir)
    assert all(torch.equal(w1[k], w2[k]) for k in w1)
    assert train(dataclasses.replace(args, seed=1), progress=False, out_dir=tmp_path / "c").losses != r1.losses
    again = train(args, progress=False)  # a finished run with these params: reused, nothing trained
    assert again.reused and again.run_id == r2.run_id and again.losses == pytest.approx(r1.losses, rel=1e-6)
    # the MLflow run: params, per-step loss curve, throughput, checkpoints every N steps and at the end
    run = mlflow.get_run(r1.run_id)
    assert run.info.status == "FINISHED" and run.data.params["train.size"] == "tiny" and run.info.experiment_id == mlflow.get_experiment_by_name("robustvla/smoke/train").experiment_id
    assert "train/steps_per_s" in run.data.metrics and int(run.data.params["policy.total"]) > 0
    hist = mlflow.MlflowClient().get_metric_history(r1.run_id, "train/loss")
    assert sorted(m.step for m in hist) == list(range(1, 13))
    arts = [a.path for a in mlflow.MlflowClient().list_artifacts(r1.run_id, "checkpoints")]
    assert arts == ["checkpoints/last", "checkpoints/step_0000004", "checkpoints/step_0000008", "checkpoints/step_0000012"]


def test_kill_and_resume_reproduces_the_uninterrupted_run(fake_path, store, tmp_path):
    import mlflow

    args = _args(fake_path)
    full = train(args, progress=False, out_dir=tmp_path / "full")
    train_killed_at(args, 6, tmp_path / "crashed")
    crashed = [r for r in mlflow.search_runs(search_all_experiments=True, output_format="list") if r.info.run_id != full.run_id]
    assert len(crashed) == 1 and crashed[0].info.status in ("FAILED", "KILLED")
    resumed = train(args, progress=False, force=True, out_dir=tmp_path / "crashed")
    assert resumed.run_id == crashed[0].info.run_id and resumed.resumed_from == 4
    assert resumed.losses == full.losses
    w1, w2 = _weights(full.checkpoint_dir), _weights(resumed.checkpoint_dir)
    assert all(torch.equal(w1[k], w2[k]) for k in w1)
    assert mlflow.get_run(resumed.run_id).info.status == "FINISHED"


def test_a_run_killed_between_checkpoints_resumes_from_its_last_resume_point(fake_path, store, tmp_path):
    import mlflow

    full = train(_args(fake_path, checkpoint_every=8), progress=False, out_dir=tmp_path / "full")
    args = _args(fake_path, checkpoint_every=8, resume_every=3)
    assert args.identity() == _args(fake_path, checkpoint_every=8).identity()  # where it resumes from keys nothing
    train_killed_at(args, 7, tmp_path / "crashed")  # resume points at steps 3 and 6, no checkpoint yet
    resumed = train(args, progress=False, force=True, out_dir=tmp_path / "crashed")
    assert resumed.run_id != full.run_id and resumed.resumed_from == 6
    assert resumed.losses == full.losses
    w1, w2 = _weights(full.checkpoint_dir), _weights(resumed.checkpoint_dir)
    assert all(torch.equal(w1[k], w2[k]) for k in w1)
    arts = [a.path for a in mlflow.MlflowClient().list_artifacts(resumed.run_id, "checkpoints")]
    assert arts == ["checkpoints/last", "checkpoints/step_0000008", "checkpoints/step_0000012"]  # resume points are not kept
    again = train(args, progress=False, out_dir=tmp_path / "again")
    assert again.reused and again.run_id in (full.run_id, resumed.run_id)  # the same run: reused, not retrained


@dataclasses.dataclass
class _NaNAtStep6:
    calls: int = 0

    def objective(self, policy, batch, noise, time):
        self.calls += 1
        loss = METHODS["baseline"]().objective(policy, batch, noise, time)["loss"]
        return {"loss": loss * float("nan") if self.calls >= 6 else loss}


@pytest.fixture
def nan_method():
    """The method registered for this test only (the registry is shared by every test and doctest)."""
    register_method("nan_at_step_6")(_NaNAtStep6)
    yield "nan_at_step_6"
    METHODS.pop("nan_at_step_6")


def test_nan_loss_stops_cleanly_keeping_the_last_good_checkpoint(fake_path, store, tmp_path, nan_method):
    import mlflow

    from robustvla.policies import load_policy

    with pytest.raises(NonFiniteLossError, match=r"loss is nan at step 6: training stopped before applying it; the last good checkpoint is step 4"):
        train(_args(fake_path, method="nan_at_step_6"), progress=False, out_dir=tmp_path / "nan")
    (run,) = mlflow.search_runs(search_all_experiments=True, output_format="list")
    assert run.info.status == "FAILED"
    runner = load_policy(run.info.run_id)
    assert torch.isfinite(torch.cat([p.flatten() for p in runner.policy.parameters()])).all()
    cfg = (Path(mlflow.artifacts.download_artifacts(run_id=run.info.run_id, artifact_path="checkpoints/last/pretrained_model")) / "train_config.json").read_text()
    assert '"step": 4' in cfg


def test_bad_method_size_or_dataset_fail_clearly(fake_path, store, tmp_path):
    from robustvla.cli import main

    with pytest.raises(ValueError, match="unknown training method 'robust'; valid methods: baseline"):
        train(_args(fake_path, method="robust"), progress=False)
    with pytest.raises(ValueError, match="unknown pi0 size 'huge'"):
        train(_args(fake_path, size="huge"), progress=False)
    bad = tmp_path / "noaction"
    make_fake_dataset(bad, episodes=1, length=4, resolution=32, drop_features=("action",))
    assert main(["train", "--profile", "smoke", "--dataset", str(bad), "--steps", "2"]) == 2


def test_two_processes_under_accelerate_take_the_same_step_as_one(fake_path, store, tmp_path):
    """``accelerate launch --multi_gpu --num_processes 2`` of the CLI on this CPU-only machine (a
    MULTI_CPU gloo job; note ``--cpu`` would silently run a single process) vs one process on the
    whole batch: the same loss curve and weights to 1e-6 (gradients all-reduced in another order)."""
    import mlflow

    two = tmp_path / "two.db"
    shutil.copy(Path(store[len("sqlite:///") :]), two)
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{two}", "OMP_NUM_THREADS": "1", "TQDM_DISABLE": "1"}
    if torch.cuda.is_available():
        pytest.skip("the CPU data-parallel check; on a GPU machine --multi_gpu would use the GPUs")
    cmd = [str(Path(sys.executable).with_name("accelerate")), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1", "--mixed_precision", "no",
           "--dynamo_backend", "no", "-m", "robustvla.cli", "train", "--profile", "smoke", "--size", "tiny", "--dataset", str(fake_path),
           "--steps", "3", "--batch-size", "8", "--checkpoint-every", "3", "--num-threads", "1", "--no-progress", "--out-dir", str(tmp_path / "two")]
    proc = subprocess.run(cmd, env=env, cwd=PROJECT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    one = train(TrainArgs(dataset=str(fake_path), size="tiny", steps=3, batch_size=8, checkpoint_every=3, profile="smoke"), progress=False, out_dir=tmp_path / "one")

    mlflow.set_tracking_uri(f"sqlite:///{two}")
    (run,) = mlflow.search_runs(search_all_experiments=True, output_format="list")
    assert run.info.status == "FINISHED" and run.data.tags["robustvla.world_size"] == "2"
    losses = [m.value for m in sorted(mlflow.MlflowClient().get_metric_history(run.info.run_id, "train/loss"), key=lambda m: m.step)]
    pretrained = Path(mlflow.artifacts.download_artifacts(run_id=run.info.run_id, artifact_path="checkpoints/last/pretrained_model", dst_path=str(tmp_path / "dl")))
    mlflow.set_tracking_uri(store)
    assert losses == pytest.approx(one.losses, abs=1e-6)
    w2, w1 = _weights(pretrained), _weights(one.checkpoint_dir)
    # AdamW divides by sqrt(v): where a gradient is near zero, the all-reduce's other summation
    # order moves the step by a few ulps more than the loss (seen: 1.5e-6); a broken DDP is ~1e-3
    assert max((w2[k] - w1[k]).abs().max().item() for k in w1) < 1e-5


def test_init_from_starts_a_fine_tune_from_the_checkpoint(fake_path, store, tmp_path):
    import mlflow

    base = train(_args(fake_path, steps=4), progress=False, out_dir=tmp_path / "base")
    # lr 1e-12: the fine-tune cannot move measurably, so its weights are the checkpoint's
    tuned = train(_args(fake_path, steps=2, lr=1e-12, min_lr=1e-13, init_from=f"mlflow:{base.run_id}"), progress=False, out_dir=tmp_path / "ft")
    w0, w1 = _weights(base.checkpoint_dir), _weights(tuned.checkpoint_dir)
    assert all(torch.allclose(w0[k], w1[k], rtol=0, atol=1e-9) for k in w0)
    fresh = train(_args(fake_path, steps=2, lr=1e-12, min_lr=1e-13, seed=1), progress=False, out_dir=tmp_path / "fresh")  # seed 0 would share base's init
    assert not all(torch.allclose(w0[k], v, rtol=0, atol=1e-3) for k, v in _weights(fresh.checkpoint_dir).items())
    params = mlflow.get_run(tuned.run_id).data.params
    assert params["train.init_from"] == f"mlflow:{base.run_id}" and len(params["init.version"]) == 16
    assert "train.init_from" not in mlflow.get_run(base.run_id).data.params
    with pytest.raises(ValueError, match="does not fit this policy"):
        train(_args(fake_path, steps=2, size="tiny-vit", init_from=str(base.checkpoint_dir)), progress=False, out_dir=tmp_path / "bad")


def test_baseline_run_identity_is_unchanged():
    """The cpu baseline is looked up by this hash: new TrainArgs fields must leave it as it was."""
    from robustvla import pipeline
    from robustvla.track.mlflow_runs import params_hash

    args = pipeline.train_args("cpu", "/data/demos/some_dataset")
    assert args.identity() == {
        "dataset": "/data/demos/some_dataset", "policy": "pi0", "size": "small", "method": "baseline", "steps": 20000, "batch_size": 64, "seed": 0,
        "profile": "cpu", "chunk_size": 10, "n_action_steps": 5, "num_inference_steps": 10, "normalization": "MEAN_STD", "lr": 0.0003, "min_lr": 3e-05,
        "warmup_steps": 500, "betas": (0.9, 0.95), "eps": 1e-08, "weight_decay": 0.01, "grad_clip": 1.0, "ema_decay": 0.999, "shift_px": None,
        "checkpoint_every": 1000, "log_every": 10,
    }
    assert params_hash(args.identity()) == "c3c3a0ec126d6325"
    tune = pipeline.train_args("cpu", "/data/demos/some_dataset", method="robustvla", steps=2000, init_from="mlflow:abc", lr=1e-4, min_lr=1e-5, warmup_steps=200)
    assert params_hash(tune.identity()) == "623e3b793586089a"
    assert dataclasses.replace(args, arm_gap_every=50).identity()["arm_gap_every"] == 50  # a non-default setting keys the run


def test_checkpoints_written_before_train_state_still_resume_and_initialise(store, tmp_path):
    import mlflow
    from safetensors.torch import load_file

    legacy = torch.load(LEGACY_CHECKPOINT / "training_state.pt", weights_only=False)
    fake = tmp_path / "fake"
    make_fake_dataset(fake, episodes=2, length=16, resolution=32)  # the data that run trained on
    args = TrainArgs(dataset=str(fake), size="tiny", steps=4, batch_size=4, checkpoint_every=2, log_every=1, warmup_steps=1, profile="smoke")

    def stop(step, metrics):
        raise KeyboardInterrupt("simulated kill before the first checkpoint")

    with pytest.raises(KeyboardInterrupt):
        train(args, progress=False, callback=stop, out_dir=tmp_path / "run")
    (run,) = mlflow.search_runs(search_all_experiments=True, output_format="list")
    mlflow.MlflowClient().log_artifacts(run.info.run_id, str(LEGACY_CHECKPOINT), artifact_path="checkpoints/last")  # the old run's last checkpoint
    seen = []
    resumed = train(args, progress=False, out_dir=tmp_path / "run", callback=lambda s, m: seen.append(s))
    assert resumed.run_id == run.info.run_id and resumed.resumed_from == 2 and seen == [3, 4]
    if not torch.cuda.is_available():  # the recorded curve is the CPU's
        assert resumed.losses == pytest.approx(LEGACY_LOSSES, rel=1e-6)
    # what TrainState writes has the old checkpoint's keys
    written = torch.load(tmp_path / "run" / "last" / "training_state.pt", weights_only=False)
    assert set(written) == set(legacy) and written["step"] == 4 and written["losses"][:2] == legacy["losses"]
    # init_from the old pretrained_model: lr 1e-12 cannot move the weights measurably
    tuned = train(dataclasses.replace(args, steps=2, lr=1e-12, min_lr=1e-13, init_from=str(LEGACY_CHECKPOINT / "pretrained_model")), progress=False, out_dir=tmp_path / "ft")
    w0, w1 = load_file(str(LEGACY_CHECKPOINT / "pretrained_model" / "model.safetensors")), _weights(tuned.checkpoint_dir)
    assert w0.keys() == w1.keys() and all(torch.allclose(w0[k], w1[k], rtol=0, atol=1e-9) for k in w0)


def test_train_state_round_trips_every_part(fake_path):
    from robustvla.data import open_dataset
    from robustvla.robust.methods import get_method
    from robustvla.robust.trainer import build_policy

    args = _args(fake_path, method="robustvla")
    demos = InMemoryDemos(open_dataset(fake_path), chunk_size=args.chunk_size, resolution=32)
    policy, _, _ = build_policy(args, demos)
    method = get_method("robustvla", arms=("observation/gaussian",))
    a = TrainState.create(args, policy, len(demos), method)
    a.sampler.next(), a.noise_gen.seed(), method.balancer.update(0, 0.5), method.generator.manual_seed(9)
    a.step, a.losses = 7, [1.0, 0.5]
    policy2, _, _ = build_policy(dataclasses.replace(args, seed=1), demos)
    b = TrainState.create(dataclasses.replace(args, seed=1), policy2, len(demos), get_method("robustvla", arms=("observation/gaussian",)))
    b.load_state_dict(a.state_dict())
    assert b.step == 7 and b.losses == [1.0, 0.5] and b.sampler.pos == a.sampler.pos and torch.equal(b.sampler.perm, a.sampler.perm)
    assert torch.equal(b.noise_gen.get_state(), a.noise_gen.get_state()) and torch.equal(b.data_gen.get_state(), a.data_gen.get_state())
    assert torch.equal(b.method.generator.get_state(), method.generator.get_state()) and b.method.balancer.counts == [1]
    assert all(torch.equal(v, policy.state_dict()[k]) for k, v in policy2.state_dict().items())
    assert set(a.state_dict()) == {"step", "losses", "torch_rng", "model", "optimizer", "scheduler", "ema", "data_gen", "noise_gen", "sampler", "method"}


def test_action_units_follow_the_normalisation():
    stats = {"std": [0.5, 0.1], "q01": [-1.0, 0.0], "q99": [1.0, 0.5]}
    assert normalized_per_raw(stats, "MEAN_STD").tolist() == pytest.approx([2.0, 10.0])
    assert normalized_per_raw(stats, "QUANTILES").tolist() == pytest.approx([1.0, 4.0])
    with pytest.raises(ValueError, match="MEAN_STD or QUANTILES"):
        normalized_per_raw(stats, "MINMAX")


def _word_tokenizer(folder: Path, texts) -> Path:
    """A word-level stand-in for PaliGemma's tokenizer, which is hub-only (the tests run offline)."""
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    split = pre_tokenizers.Whitespace()
    words = sorted({w for t in texts for w, _ in split.pre_tokenize_str(t)})
    tok = Tokenizer(models.WordLevel({w: i for i, w in enumerate(["<pad>", "<bos>", "<eos>", "<unk>", *words])}, unk_token="<unk>"))
    tok.pre_tokenizer = split
    PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", bos_token="<bos>", eos_token="<eos>", unk_token="<unk>").save_pretrained(folder)
    return folder


def _save_lerobot_pi0(folder: Path, fake_path: Path, monkeypatch) -> tuple[Path, dict]:
    """A tiny lerobot ``PI0Policy`` saved by lerobot's own ``save_pretrained`` with lerobot's pi0
    pipelines (its tokenizer step pointed at a local tokenizer), normalising with stats that are
    not the demos' (mean 5, std 2)."""
    import lerobot.policies.pi0.processor_pi0 as lerobot_pi0_processor
    from lerobot.processor import TokenizerProcessorStep

    from robustvla.policies.pi0 import make_pi0_config
    from robustvla.policies.pi0.compat import build_lerobot_pi0
    from robustvla.policies.pi0.configuration import libero_policy_features

    demos = InMemoryDemos(__import__("robustvla.data", fromlist=["open_dataset"]).open_dataset(str(fake_path)), chunk_size=10)
    tokenizer = _word_tokenizer(folder.parent / "tokenizer", demos.tasks)
    inputs, outputs = libero_policy_features(demos.resolution, demos.image_keys)
    torch.manual_seed(0)
    ref = build_lerobot_pi0(make_pi0_config("tiny-lerobot", input_features=inputs, output_features=outputs, chunk_size=10, n_action_steps=5))
    ref.save_pretrained(folder)
    monkeypatch.setattr(lerobot_pi0_processor, "TokenizerProcessorStep", lambda **kw: TokenizerProcessorStep(**{**kw, "tokenizer_name": str(tokenizer)}))
    stats = {k: {"mean": torch.full((n,), 5.0), "std": torch.full((n,), 2.0)} for k, n in (("observation.state", 8), ("action", 7))}
    for proc in lerobot_pi0_processor.make_pi0_pre_post_processors(ref.config, stats):
        proc.save_pretrained(folder)
    return folder, {k: v.detach().clone() for k, v in ref.state_dict().items()}


def test_init_from_a_lerobot_pi0_fine_tunes_it_with_its_own_pipelines_and_the_demos_stats(fake_path, store, tmp_path, monkeypatch):
    """``train --init-from lerobot:<folder> --method robustvla``: the weights are lerobot's (lr
    1e-12 keeps them), the processors the checkpoint's own, the normaliser the demos'."""
    import mlflow

    from robustvla.cli import main
    from robustvla.policies.pi0.processor import load_pre_post_processors

    folder, ref_weights = _save_lerobot_pi0(tmp_path / "lerobot_pi0", fake_path, monkeypatch)
    out = tmp_path / "ft"
    rc = main(["train", "--dataset", str(fake_path), "--size", "tiny-lerobot", "--method", "robustvla", "--init_from", f"lerobot:{folder}",
               "--steps", "2", "--batch_size", "4", "--lr", "1e-12", "--min_lr", "1e-13", "--warmup_steps", "1", "--profile", "smoke",
               "--no-progress", "--out_dir", str(out)])
    assert rc == 0
    run = mlflow.search_runs(experiment_names=["robustvla/smoke/train"], output_format="list")[0]
    assert run.info.status == "FINISHED" and run.data.params["train.init_from"] == f"lerobot:{folder}"
    assert "train/in" in run.data.metrics and "train/out" in run.data.metrics  # the robust objective ran
    ckpt = next(out.rglob("model.safetensors")).parent
    weights = _weights(ckpt)
    assert set(weights) == set(ref_weights) and all(torch.allclose(ref_weights[k], weights[k], rtol=0, atol=1e-9) for k in weights)
    pre, _ = load_pre_post_processors(ckpt)
    names = [type(s).__name__ for s in pre.steps]
    assert "TokenizerProcessorStep" in names and "Pi0NewLineProcessor" in names  # the checkpoint's own pipeline
    norm = next(s for s in pre.steps if type(s).__name__ == "NormalizerProcessorStep")
    demos = InMemoryDemos(__import__("robustvla.data", fromlist=["open_dataset"]).open_dataset(str(fake_path)), chunk_size=10)
    torch.testing.assert_close(torch.as_tensor(norm.stats["action"]["mean"]).float(), torch.as_tensor(demos.stats["action"]["mean"]).float())


def test_init_from_a_lerobot_policy_that_is_not_pi0_fails_naming_the_valid_type(fake_path, store, tmp_path):
    from lerobot.policies.act.configuration_act import ACTConfig

    from robustvla.policies.loading import CheckpointError
    from robustvla.policies.pi0.configuration import libero_policy_features

    inputs, outputs = libero_policy_features(64, ("observation.images.image", "observation.images.image2"))
    ACTConfig(input_features=inputs, output_features=outputs, pretrained_backbone_weights=None, device="cpu").save_pretrained(tmp_path / "act")
    with pytest.raises(CheckpointError, match="is a lerobot 'act' policy; RobustVLA fine-tuning starts from lerobot pi0"):
        train(_args(fake_path, steps=2, size="tiny-lerobot", method="robustvla", init_from=f"lerobot:{tmp_path / 'act'}"), progress=False, out_dir=tmp_path / "bad")
    with pytest.raises(ValueError, match="fine-tunes policy 'pi0'; got policy 'openvla'"):
        train(_args(fake_path, steps=2, policy="openvla", init_from=f"lerobot:{tmp_path / 'act'}"), progress=False, out_dir=tmp_path / "bad2")


def test_a_run_on_other_demonstrations_says_why_it_trains_anew(fake_path, store, tmp_path, capsys):
    """Demonstrations made with the same config on another machine can differ by a frame; a
    bundle trained on them is not reused, and the new run names it and both datasets' content."""
    first = train(_args(fake_path, steps=2), progress=False, out_dir=tmp_path / "first")
    other = tmp_path / "other_machine"
    make_fake_dataset(other, episodes=4, length=23, resolution=64)  # one frame shorter per episode
    capsys.readouterr()
    second = train(_args(other, steps=2), progress=False, out_dir=tmp_path / "second")
    said = capsys.readouterr().out
    assert second.run_id != first.run_id
    assert f"training anew: finished run {first.run_id}" in said and "frames 96 there, 92 here" in said
    capsys.readouterr()
    train(_args(fake_path, steps=2, seed=1), progress=False, out_dir=tmp_path / "seed1")  # another parameter: nothing to explain
    assert "training anew" not in capsys.readouterr().out


def test_a_run_is_keyed_by_content_not_by_where_its_data_and_start_live(fake_path, store, tmp_path):
    """The same demonstrations at another path, and the same start weights named by folder
    instead of run id, are the same run (reused); the paths are logged, not keyed."""
    import mlflow

    base = train(_args(fake_path, steps=2), progress=False, out_dir=tmp_path / "base")
    moved = tmp_path / "moved_dataset"
    shutil.copytree(fake_path, moved)
    again = train(_args(moved, steps=2), progress=False, out_dir=tmp_path / "again")
    assert again.reused and again.run_id == base.run_id
    tune = train(_args(fake_path, steps=2, init_from=f"mlflow:{base.run_id}"), progress=False, out_dir=tmp_path / "ft")
    same_start = train(_args(moved, steps=2, init_from=str(base.checkpoint_dir)), progress=False, out_dir=tmp_path / "ft2")
    assert same_start.reused and same_start.run_id == tune.run_id
    params = mlflow.get_run(tune.run_id).data.params
    assert params["train.dataset"] == str(fake_path) and params["init.source"] == f"mlflow:{base.run_id}"
    assert train(_args(fake_path, steps=2, seed=1), progress=False, out_dir=tmp_path / "other").run_id != base.run_id  # what it computes still keys it


def test_a_finished_run_asked_for_again_skips_the_demos_until_their_files_change(fake_path, store, tmp_path, monkeypatch):
    """Every notebook asks train() for the runs it evaluates: a call that an earlier call of the
    process answered returns that run (the newest finished one with its params) without opening
    the demos again, unless the demos' files changed or the run is gone from the store."""
    import mlflow

    import robustvla.robust.trainer as trainer_module

    data = tmp_path / "data"
    shutil.copytree(fake_path, data)
    opened = []
    real_open = trainer_module.open_dataset
    monkeypatch.setattr(trainer_module, "open_dataset", lambda path: opened.append(path) or real_open(path))
    args = _args(data, steps=2)
    first = train(args, progress=False, out_dir=tmp_path / "a")
    again = train(args, progress=False)
    assert (again.run_id, again.reused, len(opened)) == (first.run_id, True, 1) and again.losses == pytest.approx(first.losses, rel=1e-6)
    forced = train(args, progress=False, force=True, out_dir=tmp_path / "b")  # a newer finished run with the same params
    assert (train(args, progress=False).run_id, len(opened)) == (forced.run_id, 2)
    some_file = next(p for p in data.rglob("*.parquet"))
    os.utime(some_file, ns=(some_file.stat().st_atime_ns, some_file.stat().st_mtime_ns + 10**9))
    assert (train(args, progress=False).run_id, len(opened)) == (forced.run_id, 3)  # looked up the full way: same content, same run
    mlflow.delete_run(forced.run_id)
    assert (train(args, progress=False).run_id, len(opened)) == (first.run_id, 3)  # the newest finished run left
    assert train(dataclasses.replace(args, seed=1), progress=False, out_dir=tmp_path / "c").run_id not in (first.run_id, forced.run_id)
