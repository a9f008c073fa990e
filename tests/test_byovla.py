"""BYOVLA around a policy: the probe finds what the policy looks at, the edit removes it, the
probe's noise is shared, blind policies pass through, and it runs through the harness."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from robustvla.baselines.byovla import BYOVLA, BYOVLA_VERSION, BYOVLAConfig, action_delta, noise_floor, with_image
from robustvla.envs.segmentation import instance_labels, task_regions
from robustvla.eval import harness
from robustvla.eval.rollout import RandomPolicy
from robustvla.eval.specs import Cell, EnvSettings

PROJECT = Path(__file__).resolve().parent.parent

torch.set_num_threads(1)
RES = 64
DISTRACTOR = "cookies_1"  # not an object of interest of libero_spatial task 0 (bowl_1 onto plate_1)


class CentreMeanPolicy:
    """A stub whose translation reads the agent view's mean pixel value in the frame's centre
    (so anything drawn there moves it), plus a little of the sampling noise."""

    needs_images, noise_shape, n_action_steps = True, (4, 7), 4

    def __init__(self):
        self.seen: list[np.ndarray] = []

    def reset(self, seed=None):
        self.seen = []

    def sample_chunks(self, obs, noise):
        centre = obs["pixels"]["image"][16:48, 16:48].astype(np.float64) / 255.0
        out = np.zeros((noise.shape[0], 4, 7))
        out[..., :3] = centre.mean() + 0.01 * noise[..., :3].numpy()
        return out

    def select_chunk(self, obs):
        self.seen.append(obs["pixels"]["image"])
        return self.sample_chunks(obs, torch.zeros(1, *self.noise_shape))[0]


class ConstantPolicy(CentreMeanPolicy):
    """Needs images but never looks at them."""

    def sample_chunks(self, obs, noise):
        return np.zeros((noise.shape[0], 4, 7)) + 0.01 * noise[..., :7].numpy()[:, :4]


def _scene_with_distractor_in_front(env):
    """The env reset, ``DISTRACTOR`` moved 30 cm in front of the agent-view camera; its observation."""
    obs, _ = env.reset(seed=0, options={"init_state": 0})
    sim = env.sim
    cid = sim.model.camera_name2id("agentview")
    forward = -sim.data.cam_xmat[cid].reshape(3, 3)[:, 2]  # MuJoCo cameras look along -z
    env.teleport_object(DISTRACTOR, sim.data.cam_xpos[cid] + 0.3 * forward)
    return {**obs, "pixels": env.render_cameras()}


def _mask(env, name):
    labels, names = instance_labels(env)
    return labels == names.index(name)


def test_a_distractor_in_front_of_the_camera_is_found_sensitive_and_removed(spatial_env):
    obs = _scene_with_distractor_in_front(spatial_env)
    mask = _mask(spatial_env, DISTRACTOR)
    assert mask.sum() > 200  # it fills a good part of the 64 px frame
    inner = CentreMeanPolicy()
    byovla = BYOVLA(inner, spatial_env, seed=0)
    byovla.select_chunk(obs)
    q = byovla.last_query
    probe = {p.name: p for p in q.probes}
    assert DISTRACTOR in q.sensitive and probe[DISTRACTOR].delta >= byovla.config.threshold
    assert not any(name in probe for name in ("akita_black_bowl_1", "plate_1", "MountedPanda0"))  # of interest / the robot: never probed
    assert q.forward_passes == 1 + len(q.probes) + 2 * sum(p.recolours for p in q.probes) + 1
    # the policy's final image: the distractor's pixels now look like their surroundings
    seen, original = inner.seen[-1].astype(np.float64), obs["pixels"]["image"].astype(np.float64)
    assert q.edited is not None and np.array_equal(seen, q.edited)
    import cv2

    ring = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~mask
    contrast = lambda img: np.abs(img[mask].mean(0) - img[ring].mean(0)).max()  # noqa: E731
    assert contrast(original) > 20 and contrast(seen) < 0.35 * contrast(original)
    assert np.abs(seen[mask] - original[mask]).mean() > 20
    assert (q.sensitive_mask[mask] == 1 + [p.name for p in q.probes].index(DISTRACTOR)).all()


def test_identical_seeds_give_identical_edits(spatial_env):
    obs = _scene_with_distractor_in_front(spatial_env)
    runs = []
    for _ in range(2):
        byovla = BYOVLA(CentreMeanPolicy(), spatial_env)
        byovla.reset(seed=7)
        chunk = byovla.select_chunk(obs)
        runs.append((chunk, byovla.last_query))
    (c1, q1), (c2, q2) = runs
    assert np.array_equal(c1, c2) and np.array_equal(q1.edited, q2.edited) and np.array_equal(q1.sensitive_mask, q2.sensitive_mask)
    assert [(p.name, p.delta, p.recolours) for p in q1.probes] == [(p.name, p.delta, p.recolours) for p in q2.probes]
    other = BYOVLA(CentreMeanPolicy(), spatial_env, seed=8)
    other.select_chunk(obs)
    assert [p.delta for p in other.last_query.probes] != [p.delta for p in q1.probes]  # the draws follow the seed


def test_policies_blind_to_images_pass_through_unedited(spatial_env):
    random = RandomPolicy(spatial_env.action_space, chunk_size=10, seed=0)
    random.needs_images = False
    byovla = BYOVLA(random, None)
    byovla.reset(seed=3)
    obs = {"agent_pos": np.zeros(8, np.float32), "task": "x"}  # no pixels: nothing is rendered for it
    got = byovla.select_chunk(obs)
    random.reset(seed=3)
    assert np.array_equal(got, random.select_chunk(obs)) and byovla.last_query is None and byovla.counters["byovla_forward_passes"] == 0
    for spec in ("byovla:expert", "byovla:random"):
        pol = harness.make_policy(spec, spatial_env)
        assert isinstance(pol, BYOVLA) and pol.blind and pol.sampler is None
        assert pol.needs_images == getattr(pol.policy, "needs_images", True)  # the env renders for it as for the policy alone


def test_a_policy_that_ignores_the_image_triggers_no_edit(spatial_env):
    obs = _scene_with_distractor_in_front(spatial_env)
    inner = ConstantPolicy()
    byovla = BYOVLA(inner, spatial_env, seed=0)
    byovla.select_chunk(obs)
    q = byovla.last_query
    assert q.probes and all(p.delta == 0.0 and not p.sensitive for p in q.probes)
    assert q.edited is None and inner.seen[-1] is obs["pixels"]["image"] and byovla.counters["byovla_edits"] == 0


def test_bad_wrapped_policy_names_are_clear_errors(spatial_env):
    with pytest.raises(ValueError, match="names no policy to wrap"):
        harness.policy_version("byovla:")
    with pytest.raises(ValueError, match="wraps BYOVLA in BYOVLA"):
        harness.policy_version("byovla:byovla:random")
    with pytest.raises(harness.PolicyLoadError, match="valid policies: expert, random"):
        harness.policy_version("byovla:/no/such/checkpoint")
    with pytest.raises(ValueError, match="sampling it with given noise"):
        BYOVLA(object(), spatial_env)
    with pytest.raises(ValueError, match="n_samples"):
        BYOVLAConfig(n_samples=0)
    assert harness.policy_version("byovla:random").startswith(f"byovla-{BYOVLA_VERSION}-opencv") and harness.policy_version("byovla:random").endswith("+random-1")


def test_action_delta_is_the_weighted_translation_distance():
    a, b = np.zeros((5, 4, 7)), np.zeros((5, 4, 7))
    b[..., 3:] = 1.0  # rotation and gripper: weight 0
    assert action_delta(a, b, BYOVLAConfig().weights) == 0.0
    b[..., 0], b[..., 1] = 0.3, 0.4
    assert action_delta(a, b, BYOVLAConfig().weights) == pytest.approx(0.5)


# ------------------------------------------------------------------ the real small pi0 (conftest's small_pi0)
def test_with_identical_noise_two_clean_probes_agree_exactly(small_pi0, spatial_env):
    runner, _ = small_pi0
    obs, _ = spatial_env.reset(seed=0, options={"init_state": 0})
    byovla = BYOVLA(runner, spatial_env, seed=0)
    image = obs["pixels"]["image"]
    noise = byovla.draw_noise()
    first, second = byovla.sample(obs, image, noise), byovla.sample(obs, image, noise.clone())
    assert first.shape == (5, runner.n_action_steps, 7)
    assert action_delta(first, second, byovla.config.weights) == 0.0
    floor = noise_floor(byovla, obs, pairs=2)  # different noise: the probe's noise floor
    assert all(d > 0 for d in floor)
    # a batch of N rows from N noises: row i is the policy's chunk for noise i
    runner.reset(seed=0)
    single = runner.select_chunk(with_image(obs, "image", image))
    runner.reset(seed=0)
    own = torch.randn((1, runner.chunk_size, runner.policy.config.max_action_dim), generator=runner.generator)
    assert np.allclose(byovla.sampler(obs, own.expand(3, -1, -1).contiguous())[1], single, atol=1e-4)


@pytest.fixture(scope="module")
def tiny_openvla(tmp_path_factory):
    """A ``tiny`` OpenVLA-style policy (random weights, greedy decoding) saved as a checkpoint."""
    from robustvla.policies import PolicyRunner
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.robust.data import InMemoryDemos
    from robustvla.robust.trainer import TrainArgs, build_policy

    folder = tmp_path_factory.mktemp("openvla")
    demos = InMemoryDemos(make_fake_dataset(folder / "fake", episodes=2, length=12, resolution=RES), chunk_size=1, resolution=RES)
    torch.manual_seed(0)
    policy, pre, post = build_policy(TrainArgs(dataset="-", policy="openvla", size="tiny"), demos)
    for part in (policy, pre, post):
        part.save_pretrained(folder / "pretrained_model")
    return PolicyRunner(policy, pre, post), folder / "pretrained_model"


def test_a_greedy_policy_is_probed_once_per_image_with_the_deltas_of_its_n_samples(tiny_openvla, small_pi0, spatial_env, monkeypatch):
    """Greedy decoding ignores the noise: the probe computes one row per image (not N), repeated
    N times, as the N rows would have been; a flow policy is still sampled N times."""
    runner, _ = tiny_openvla
    obs, _ = spatial_env.reset(seed=0, options={"init_state": 0})
    byovla = BYOVLA(runner, spatial_env, seed=0)
    assert byovla.sampler.greedy and not BYOVLA(small_pi0[0], spatial_env, seed=0).sampler.greedy
    rows, predict = [], runner.policy.predict_action_chunk

    def counted(batch, **kwargs):
        rows.append(next(v for v in batch.values() if isinstance(v, torch.Tensor)).shape[0])
        return predict(batch, **kwargs)

    monkeypatch.setattr(runner.policy, "predict_action_chunk", counted)
    image = obs["pixels"]["image"]
    images = [image, np.ascontiguousarray(image[::-1])]
    noise = byovla.draw_noise()
    once = byovla.sample_images(obs, images, noise)
    byovla.sampler.greedy = False  # N rows per image, as a flow policy is sampled
    n_times = byovla.sample_images(obs, images, noise)
    n = byovla.config.n_samples
    assert rows == [len(images), n * len(images)]
    for a, b in zip(once, n_times, strict=True):
        assert a.shape == b.shape == (n, 1, 7) and np.array_equal(a, np.repeat(a[:1], n, axis=0))
        assert np.allclose(a, b, atol=1e-6)
    assert action_delta(*once, byovla.config.weights) == pytest.approx(action_delta(*n_times, byovla.config.weights), abs=1e-6)


def test_byovlas_key_carries_the_greedy_probe_and_around_pi0_stays_as_table1_computed_it(tiny_openvla, small_pi0):
    import cv2

    for (_, ckpt), tag in ((tiny_openvla, "-greedy1"), (small_pi0, "")):
        inner = harness.policy_version(str(ckpt))
        assert harness.policy_version(f"byovla:{ckpt}") == f"byovla-2{tag}-opencv{cv2.__version__}+{inner}"  # pi0's: the key of Table 1's BYOVLA cells
    assert harness.policy_version("byovla:expert") == f"byovla-2-opencv{cv2.__version__}+{harness.policy_version('expert')}"


def test_byovla_around_a_small_pi0_runs_through_the_harness_and_records_its_edits(small_pi0, tmp_path):
    from robustvla.track.rerun_rec import verify_rrd

    _, ckpt = small_pi0
    spec = f"byovla:{ckpt}"
    cell = Cell(spec, harness.policy_version(spec), "libero_spatial", 0, "clean", episodes=1, env=EnvSettings(resolution=RES, n_action_steps=5, max_steps=5))
    path = tmp_path / "ep.rrd"
    try:
        harness.preflight_policies([cell])
        ep = harness.run_episode(cell.to_params(), 0, str(path))
    finally:
        harness._close_cached_envs()
    assert ep["outcome"] == "failure" and ep["length"] == 5 and ep["n_queries"] == 1, ep.get("traceback")
    assert ep["byovla_queries"] == 1 and ep["byovla_forward_passes"] >= 2 and {"byovla_edits", "byovla_sensitive_regions"} <= set(ep)
    # in lockstep (the sweeps' path: envs_per_worker above 1) each episode keeps its own counts too
    block = Cell(spec, harness.policy_version(spec), "libero_spatial", 0, "clean", episodes=2, env=EnvSettings(resolution=RES, n_action_steps=5, max_steps=5, envs_per_worker=2))
    try:
        eps = harness.run_episode_block(block.to_params(), (0, 1), (None, None))
    finally:
        harness._close_cached_envs()
    assert [e["byovla_queries"] for e in eps] == [1, 1] and all(e["byovla_forward_passes"] >= 2 and "byovla_edits" in e for e in eps), [e.get("traceback") for e in eps]
    verify_rrd(path)
    printed = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "print", str(path)], capture_output=True, text=True, check=True).stdout
    assert all(f" - {e} - " in printed for e in ("/cameras/image/sensitive", "/intervention/forward_passes", "/intervention/log"))


def test_one_opencv_build_is_installed_the_pinned_headless_one():
    """BYOVLA's inpainting (and its cells' key) is OpenCV's: exactly one build provides cv2."""
    from importlib.metadata import PackageNotFoundError, version

    import cv2

    pinned = next(line.split("==")[1].strip() for line in (PROJECT / "environment.txt").read_text().splitlines() if line.startswith("opencv-python-headless=="))
    assert version("opencv-python-headless") == pinned and cv2.__version__ == ".".join(pinned.split(".")[:3])
    for other in ("opencv-python", "opencv-contrib-python", "opencv-contrib-python-headless"):
        with pytest.raises(PackageNotFoundError):
            version(other)


def test_the_batched_probe_decides_as_one_pass_per_image_does(small_pi0, spatial_env):
    """BYOVLA's probe images in one forward pass (the default) against one pass per image (as
    published): the same regions, the same Deltas up to the batch's rounding, the same edit, in
    fewer passes."""
    import dataclasses

    runner, _ = small_pi0
    obs = _scene_with_distractor_in_front(spatial_env)
    queries = {}
    for batched in (True, False):
        byovla = BYOVLA(runner, spatial_env, config=dataclasses.replace(BYOVLAConfig(), batched_probe=batched), seed=3)
        byovla.select_chunk(obs)
        queries[batched] = byovla.last_query
    fast, slow = queries[True], queries[False]
    assert [(p.name, p.kind, p.sensitive) for p in fast.probes] == [(p.name, p.kind, p.sensitive) for p in slow.probes]
    assert np.allclose([p.delta for p in fast.probes], [p.delta for p in slow.probes], rtol=1e-4, atol=1e-6)
    recoloured = [p for p in slow.probes if p.recolours]
    assert fast.forward_passes == 2 + len(recoloured) < slow.forward_passes  # probe, one per sensitive background, final
    if all(p.recolours == BYOVLAConfig().max_recolours for p in recoloured):  # no loop stopped early: the same colours were drawn
        assert (fast.edited is None) == (slow.edited is None) and (fast.edited is None or np.array_equal(fast.edited, slow.edited))
