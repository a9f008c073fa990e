"""Scripted demonstrations stored as LeRobotDatasets: round trip, resume, integrity, errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from robustvla.data import demos as D
from robustvla.data import DatasetError, DemoConfig, generate_demos, libero_features, open_dataset, verify_dataset

pytestmark = pytest.mark.slow


def tiny_config(**kw) -> DemoConfig:
    base = dict(suite="libero_spatial", tasks=(0,), episodes=2, resolution=64, fast_visuals=True, lite=True)  # the profiles' visuals: a 2-episode dataset took 2.6x as long with full ones
    return DemoConfig(**{**base, **kw})


TWO_TASKS = dict(tasks=(0, 1), episodes=1)  # the module's dataset: one episode of each of two tasks


@pytest.fixture(scope="module")
def two_episode_dataset(tmp_path_factory):
    """One episode of each of two tasks, generated in one process (the two-worker test compares
    its own build against this one)."""
    root = tmp_path_factory.mktemp("demos")
    return generate_demos(tiny_config(**TWO_TASKS), root=root, progress=False, workers=1), root


def test_two_episode_dataset_round_trips_through_lerobot(two_episode_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path, _ = two_episode_dataset
    manifest = verify_dataset(path)
    assert len(manifest["episodes"]) == 2 and manifest["config"]["resolution"] == 64
    ds = LeRobotDataset("robustvla/test", root=path)
    assert ds.num_episodes == 2 and ds.fps == 20 and ds.num_frames == manifest["frames"]
    item = ds[0]
    assert item["observation.images.image"].shape == (3, 64, 64) and item["observation.images.image2"].shape == (3, 64, 64)
    assert item["observation.images.image"].dtype.is_floating_point and 0 <= item["observation.images.image"].min() <= item["observation.images.image"].max() <= 1
    assert item["observation.state"].shape == (8,) and item["action"].shape == (7,)
    assert item["task"] == "pick up the black bowl between the plate and the ramekin and place it on the plate"
    actions = np.stack([ds[i]["action"].numpy() for i in range(ds.num_frames)])
    assert np.abs(actions).max() <= 1.0 and actions[:, 6].min() < 0 < actions[:, 6].max()  # gripper opens and closes
    assert open_dataset(path).num_episodes == 2


def test_complete_dataset_is_reused_never_overwritten(two_episode_dataset):
    path, root = two_episode_dataset
    stamp = (path / D.MANIFEST).stat().st_mtime_ns
    assert generate_demos(tiny_config(**TWO_TASKS), root=root, progress=False) == path
    assert (path / D.MANIFEST).stat().st_mtime_ns == stamp
    other = tiny_config(**TWO_TASKS, dart_sigma=0.3)
    assert other.name == path.name  # same folder name, other settings
    with pytest.raises(DatasetError, match="never overwritten"):
        generate_demos(other, root=root, progress=False)


def test_corrupt_and_partial_datasets_are_reported(two_episode_dataset, tmp_path):
    path, _ = two_episode_dataset
    copy = tmp_path / path.name
    shutil.copytree(path, copy)
    parquet = next((copy / "data").rglob("*.parquet"))
    raw = bytearray(parquet.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    parquet.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="corrupt"):
        open_dataset(copy)
    partial = tmp_path / "x.building"
    shutil.copytree(path, partial)
    with pytest.raises(DatasetError, match="unfinished"):
        open_dataset(partial)
    (copy / D.MANIFEST).unlink()
    shutil.rmtree(copy / "meta")
    with pytest.raises(DatasetError, match="not a LeRobot dataset"):
        open_dataset(copy)


def test_interrupted_generation_resumes_without_duplicates(tmp_path, monkeypatch):
    cfg = tiny_config(seed=5)
    real = D.run_expert_episode
    calls = []

    def crash_on_second(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed")
        return real(*a, **k)

    monkeypatch.setattr(D, "run_expert_episode", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        generate_demos(cfg, root=tmp_path, progress=False)
    staged = sorted((tmp_path / f"{cfg.name}.staging" / "trajectories").glob("*.npz"))
    assert len(staged) == 1 and not (tmp_path / cfg.name).exists()
    monkeypatch.setattr(D, "run_expert_episode", real)
    path = generate_demos(cfg, root=tmp_path, progress=False)
    manifest = verify_dataset(path)
    seeds = [e.split("seed")[1] for e in manifest["episodes"]]
    assert len(seeds) == 2 == len(set(seeds)) and staged[0].stem in manifest["episodes"]
    assert not (tmp_path / f"{cfg.name}.staging").exists()


def test_rerendered_frame_equals_live_frame(spatial_env):
    env = spatial_env
    env.lite = True
    try:
        env.reset(seed=0)
        layout = env.get_scene_layout()
        states, live = [], []
        for a in np.random.default_rng(0).uniform(-1, 1, (4, 7)):
            states.append(env.get_sim_state())
            live.append(env.render_cameras())
            env.step(a)
        env.reset(seed=1)  # another placement of the fixtures, as a fresh env would have
        assert not np.allclose(env.get_scene_layout()["body_pos"], layout["body_pos"])
        frames = D.render_episode_frames(env, np.array(states), layout)
        for t in range(4):
            np.testing.assert_array_equal(frames["image"][t], live[t]["image"])
            np.testing.assert_array_equal(frames["image2"][t], live[t]["image2"])
    finally:
        env.lite = False


def _stage_synthetic_episodes(staging, lengths=(5, 3), resolution=32):
    """Staged trajectories and frames as phases 1 and 2a leave them (random content)."""
    rng = np.random.default_rng(0)
    for seed, n in enumerate(lengths):
        name = f"task00_seed{seed}.npz"
        D._save_npz_atomic(staging / "trajectories" / name, task=0, seed=seed, instruction="put the bowl on the plate",
                           states=rng.normal(size=(n, 8)).astype(np.float32), actions=rng.uniform(-1, 1, (n, 7)).astype(np.float32))
        D._save_npz_atomic(staging / "frames" / name, image=rng.integers(0, 256, (n, resolution, resolution, 3), np.uint8),
                           image2=rng.integers(0, 256, (n, resolution, resolution, 3), np.uint8))


@pytest.mark.parametrize("threads", [0, 4])
def test_writer_stores_the_staged_frames_exactly(tmp_path, threads):
    """Synchronous and async PNG writing both give back every staged pixel, state and action."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cfg = tiny_config(episodes=2, resolution=32)
    _stage_synthetic_episodes(tmp_path / "stage")
    assert D.write_lerobot_dataset(cfg, tmp_path / "stage", tmp_path / "ds", image_writer_threads=threads) == 8
    ds = LeRobotDataset("robustvla/test", root=tmp_path / "ds")
    assert ds.num_episodes == 2 and ds.num_frames == 8
    i = 0
    for seed in (0, 1):
        traj, frames = np.load(tmp_path / "stage/trajectories" / f"task00_seed{seed}.npz"), np.load(tmp_path / "stage/frames" / f"task00_seed{seed}.npz")
        for t in range(len(traj["actions"])):
            item = ds[i]
            for key, cam in zip(D.IMAGE_KEYS, ("image", "image2")):
                np.testing.assert_array_equal((item[key].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8), frames[cam][t])
            np.testing.assert_array_equal(item["observation.state"].numpy(), traj["states"][t])
            np.testing.assert_array_equal(item["action"].numpy(), traj["actions"][t])
            assert int(item["episode_index"]) == seed and item["task"] == "put the bowl on the plate"
            i += 1
    assert not list((tmp_path / "ds").rglob("*.png"))  # every PNG embedded in the parquet, none left behind


def test_async_and_synchronous_writers_write_the_same_files(tmp_path):
    """Byte for byte, except parquet schema metadata (``datasets`` stores a random fingerprint there)."""
    import pyarrow.parquet as pq

    cfg = tiny_config(episodes=2, resolution=32)
    _stage_synthetic_episodes(tmp_path / "stage")
    for threads in (0, 4):
        D.write_lerobot_dataset(cfg, tmp_path / "stage", tmp_path / f"t{threads}", image_writer_threads=threads)
    files = sorted(p.relative_to(tmp_path / "t0") for p in (tmp_path / "t0").rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "t4") for p in (tmp_path / "t4").rglob("*") if p.is_file())
    assert any(f.suffix == ".parquet" for f in files) and any(f.suffix == ".json" for f in files)
    for rel in files:
        if rel.suffix == ".parquet":
            assert pq.read_table(tmp_path / "t0" / rel).equals(pq.read_table(tmp_path / "t4" / rel)), rel
        else:
            assert (tmp_path / "t0" / rel).read_bytes() == (tmp_path / "t4" / rel).read_bytes(), rel


def test_writer_rejects_a_negative_thread_count(tmp_path):
    with pytest.raises(ValueError, match="image_writer_threads must be >= 0"):
        D.write_lerobot_dataset(tiny_config(), tmp_path / "stage", tmp_path / "ds", image_writer_threads=-1)


def test_foreign_lerobot_dataset_of_the_same_schema_loads(tmp_path):
    """The path a real LIBERO dataset in LeRobot format takes (no robustvla manifest)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "hub_like_libero"
    ds = LeRobotDataset.create("someone/libero_like", fps=10, features=libero_features(32), root=root, use_videos=False)
    for t in range(3):
        ds.add_frame({"observation.images.image": np.zeros((32, 32, 3), np.uint8), "observation.images.image2": np.zeros((32, 32, 3), np.uint8),
                      "observation.state": np.zeros(8, np.float32), "action": np.full(7, 0.1 * t, np.float32), "task": "put the bowl on the plate"})
    ds.save_episode()
    ds.finalize()
    loaded = open_dataset(root)
    assert loaded.num_frames == 3 and loaded[2]["task"] == "put the bowl on the plate"


def test_dataset_missing_a_feature_fails_clearly(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = libero_features(32)
    feats.pop("observation.state")
    ds = LeRobotDataset.create("someone/no_state", fps=10, features=feats, root=tmp_path / "ns", use_videos=False)
    ds.add_frame({"observation.images.image": np.zeros((32, 32, 3), np.uint8), "observation.images.image2": np.zeros((32, 32, 3), np.uint8), "action": np.zeros(7, np.float32), "task": "x"})
    ds.save_episode()
    ds.finalize()
    with pytest.raises(ValueError, match="lacks features \\['observation.state'\\]"):
        open_dataset(tmp_path / "ns")


@pytest.mark.parametrize("kw, message", [(dict(tasks=(0, 99)), "valid task ids: 0..9"), (dict(resolution=8), "resolution"), (dict(suite="libero_x"), "valid suites")])
def test_bad_settings_fail_before_work(kw, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**kw)


def test_unwritable_data_dir_fails_clearly(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(DatasetError, match="cannot write datasets"):
        generate_demos(tiny_config(), root=blocker / "demos", progress=False)


def test_two_workers_write_the_same_dataset_as_one(two_episode_dataset, tmp_path):
    """The expert and rendering phases split over processes by task give the same dataset:
    every episode is seeded by its task and attempt, whichever process runs it."""
    one_path, _ = two_episode_dataset  # built by one process
    two_path = generate_demos(tiny_config(**TWO_TASKS), root=tmp_path / "two", progress=False, workers=2)
    one, two = verify_dataset(one_path), verify_dataset(two_path)
    assert two["episodes"] == one["episodes"] == ["task00_seed0", "task01_seed100000"] and two["frames"] == one["frames"]
    assert {t: s["attempts"] for t, s in two["expert_stats"].items()} == {t: s["attempts"] for t, s in one["expert_stats"].items()}
    # every frame (images as PNG bytes, states, actions, indices) and the stats; not the bytes of the
    # files: the parquet schema metadata holds a fingerprint that differs between any two builds
    import pyarrow.parquet as pq

    tables = [pq.read_table(p / "data") for p in (one_path, two_path)]
    assert tables[0].num_rows == one["frames"] and tables[0].equals(tables[1])
    assert json.loads((one_path / "meta" / "stats.json").read_text()) == json.loads((two_path / "meta" / "stats.json").read_text())
    # a task that fails in its worker process stops the run with the same error as in one process
    with pytest.raises(DatasetError, match="successes on libero_spatial task"):
        generate_demos(tiny_config(tasks=(0, 1), episodes=1, max_steps=3, seed=5), root=tmp_path / "short", progress=False, workers=2)


def test_a_rerun_after_a_failed_or_killed_generation_finishes_its_mlflow_run(tmp_path, mlflow_store, monkeypatch):
    """A generation that raised leaves its MLflow run FAILED, one that was killed leaves it
    RUNNING; the re-run, which resumes the dataset, reopens and finishes that run instead of
    opening another beside it. The generation is stubbed: only the run's bookkeeping is under test
    (the fault campaign kills real generations)."""
    import mlflow

    from robustvla.data import cli_demos
    from robustvla.track import experiment_name

    calls = []

    def generate(cfg, root, progress, workers):
        calls.append(cfg.name)
        if len(calls) == 1:
            raise OSError("No space left on device")
        return tmp_path / "dataset"

    manifest = {"expert_stats": {"0": {"successes": 2, "attempts": 3}}, "frames": 10, "episodes": ["a", "b"], "seconds": {"expert": 1.0}, "content_hash": "abc"}
    monkeypatch.setattr(cli_demos, "generate_demos", generate)
    monkeypatch.setattr(cli_demos, "verify_dataset", lambda path: manifest)
    exp = experiment_name("demos", "smoke")

    def runs():
        return [(r.info.run_id, r.info.status) for r in mlflow.search_runs(experiment_names=[exp], output_format="list")]

    with pytest.raises(OSError, match="No space"):
        cli_demos.run_demos(tiny_config(), tmp_path, profile="smoke", progress=False)
    ((first, status),) = runs()
    assert status == "FAILED"
    mlflow.MlflowClient().update_run(first, status="RUNNING")  # what a killed process leaves
    cli_demos.run_demos(tiny_config(), tmp_path, profile="smoke", progress=False)
    assert runs() == [(first, "FINISHED")] and mlflow.get_run(first).data.metrics["frames"] == 10
    cli_demos.run_demos(tiny_config(episodes=3), tmp_path, profile="smoke", progress=False)  # another config: a run of its own
    assert len(runs()) == 2 and {s for _, s in runs()} == {"FINISHED"}
