"""Scripted-expert demonstrations of LIBERO tasks (and of the FR5 twin's), stored as LeRobotDatasets.

Generation has two phases:

1. **Trajectories, no rendering.** For each task, episodes start from seeded random LIBERO
   placements (never the 50 stored evaluation init states) with seeded start noise
   (:func:`robustvla.experts.perturb_start`: robot joints, object xy); the closed-loop expert
   acts, the env executes the expert action plus DART noise (Gaussian ``dart_sigma`` on the six
   arm dimensions) while the clean expert action is stored as the label. Only successful
   episodes are kept, each as an ``.npz`` of simulator states, states and labels, written
   atomically: an interrupted generation resumes where it stopped.
2. **Images.** Both cameras are re-rendered from the saved simulator states at the requested
   resolution (exactly the frame a live render at that state gives), and the LeRobotDataset is
   written with lerobot's own ``create`` / ``add_frame`` / ``save_episode`` / ``finalize``.

The dataset is built in ``<name>.building/`` and moved to ``<name>/`` only once complete, with
a manifest (settings, episode list, content hash). A complete dataset is never overwritten;
a folder without a valid manifest is reported as partial or corrupt, never trained on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from robustvla import envs, experts
from robustvla.data.features import ACTION_KEY, IMAGE_KEYS, LIBERO_FPS, STATE_KEY, check_schema, libero_features
from robustvla.envs.fr5 import is_fr5
from robustvla.experts import fr5
from robustvla.experts.perturb import DEFAULT_JOINT_NOISE, DEFAULT_OBJECT_SHIFT
from robustvla.profiles import PROJECT_ROOT

MANIFEST = "robustvla_manifest.json"
FORMAT_VERSION = 1


def data_dir() -> Path:
    """Where datasets live: ``$ROBUSTVLA_DATA`` or ``<project>/data`` (ignored by git)."""
    return Path(os.environ.get("ROBUSTVLA_DATA", PROJECT_ROOT / "data"))


@dataclass(frozen=True)
class DemoConfig:
    """Everything that defines a demonstration dataset (all recorded in its manifest)."""

    suite: str = "libero_spatial"  # LIBERO suite (robustvla envs lists them)
    tasks: tuple[int, ...] = (0, 1, 2, 3)  # task ids within the suite
    episodes: int = 50  # successful episodes kept per task
    resolution: int = 128  # camera height = width of the stored images, pixels
    seed: int = 0  # base seed of the placement / noise draws
    dart_sigma: float = 0.1  # std of the noise added to the executed arm action (labels stay clean)
    joint_noise: float = DEFAULT_JOINT_NOISE  # std (rad) of the start-joint noise
    object_shift: float = DEFAULT_OBJECT_SHIFT  # max xy displacement (m) of each movable object at the start
    max_attempts_factor: int = 3  # give up a task after factor * episodes attempts
    fast_visuals: bool = True  # decimated visual meshes when rendering the images (physics untouched)
    lite: bool = True  # shadows and reflections off when rendering the images
    max_steps: int | None = None  # default: the suite's LIBERO episode limit

    def __post_init__(self):
        for t in self.tasks:
            envs.check_task(self.suite, t)
        if not 32 <= self.resolution <= 512:
            raise ValueError(f"resolution must be between 32 and 512 pixels, got {self.resolution}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")

    @property
    def name(self) -> str:
        tasks = "-".join(map(str, self.tasks))
        vis = "fast" if self.fast_visuals else "full"
        return f"{self.suite}_t{tasks}_{self.episodes}ep_{self.resolution}px_{vis}_s{self.seed}"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["tasks"] = list(self.tasks)
        return d

    def episode_seed(self, task: int, attempt: int) -> int:
        """Seed of attempt ``attempt`` on ``task``: disjoint across tasks and base seeds."""
        return (self.seed * 1000 + task) * 100_000 + attempt


class DatasetError(ValueError):
    """A dataset folder that is partial, corrupt, or not what was asked for (bad input: the
    command line reports it as an error, never with a traceback)."""


# ------------------------------------------------------------------------ phase 1
def _episode_path(staging: Path, task: int, seed: int) -> Path:
    return staging / "trajectories" / f"task{task:02d}_seed{seed}.npz"


def _save_npz_atomic(path: Path, **arrays) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def run_expert_episode(env, expert, rng: np.random.Generator, cfg: DemoConfig) -> dict | None:
    """One DART-noised expert episode from the env's current reset; the trajectory if it
    succeeded, else None. Arrays: ``sim_states`` (T,S), ``states`` (T,8), ``actions`` (T,7)."""
    sim_states, states, actions = [], [], []
    expert.reset()
    limit = cfg.max_steps or env.max_episode_steps
    for _ in range(limit):
        clean = np.asarray(expert.act(), dtype=np.float64)
        sim_states.append(env.get_sim_state())
        states.append(env.agent_pos())
        actions.append(clean.astype(np.float32))
        noisy = clean.copy()
        noisy[:6] += rng.normal(0.0, cfg.dart_sigma, size=6)
        _, _, terminated, truncated, info = env.step(np.clip(noisy, -1, 1))
        if info["success"]:
            return {"sim_states": np.array(sim_states), "states": np.array(states, np.float32), "actions": np.array(actions, np.float32)}
        if terminated or truncated:
            return None
    return None


def suite_experts(suite: str):
    """The scripted-expert module of ``suite`` (its ``make_expert`` and ``perturb_start``):
    :mod:`robustvla.experts.fr5` for the FR5 suite, else :mod:`robustvla.experts` (LIBERO)."""
    return fr5 if envs.fr5.is_fr5(suite) else experts


def _task_trajectories(cfg: DemoConfig, staging: Path, task: int, progress=None) -> dict:
    """Phase 1 for one task: successful expert trajectories until ``cfg.episodes`` are kept,
    resumable (each kept episode and the attempt count are on disk). Returns the task's stats."""
    experts = suite_experts(cfg.suite)
    done = sorted(_episode_path(staging, task, 0).parent.glob(f"task{task:02d}_seed*.npz"))
    attempts_file = _attempts_path(staging, task)
    record = json.loads(attempts_file.read_text()) if attempts_file.exists() else {"attempts": 0, "successes": 0}
    successes = len(done)
    if successes >= cfg.episodes:
        return {**record, "successes": successes}
    env = envs.make(cfg.suite, task=task, resolution=cfg.resolution, render_every=10**9)
    try:
        expert = experts.make_expert(env)
        attempt = record["attempts"]
        limit = cfg.max_attempts_factor * cfg.episodes
        t0 = time.perf_counter()
        while successes < cfg.episodes and attempt < limit:
            seed = cfg.episode_seed(task, attempt)
            rng = np.random.default_rng(seed)
            env.reset(seed=seed)
            experts.perturb_start(env, rng, joint_noise=cfg.joint_noise, object_shift=cfg.object_shift)
            layout = env.get_scene_layout()
            traj = run_expert_episode(env, expert, rng, cfg)
            attempt += 1
            if traj is not None:
                traj.update({f"layout_{k}": v for k, v in layout.items()})
                _save_npz_atomic(_episode_path(staging, task, seed), task=task, seed=seed, instruction=env.instruction, **traj)
                successes += 1
            _write_json_atomic(attempts_file, {"attempts": attempt, "successes": successes})
            if progress is not None:
                progress.update(1)
                progress.set_postfix(task=task, kept=successes, tried=attempt)
    finally:
        env.close()
    if successes < cfg.episodes:
        raise DatasetError(
            f"the expert reached only {successes}/{cfg.episodes} successes on {cfg.suite} task {task} "
            f"in {attempt} attempts; lower --episodes or drop the task"
        )
    return {"attempts": attempt, "successes": successes, "seconds": time.perf_counter() - t0}


def _attempts_path(staging: Path, task: int) -> Path:
    return staging / "trajectories" / f"task{task:02d}_attempts.json"


def _attempts_so_far(cfg: DemoConfig, staging: Path) -> int:
    """Expert attempts made so far over every task (from the attempt files): the progress of phase 1."""
    total = 0
    for task in cfg.tasks:
        try:
            total += json.loads(_attempts_path(staging, task).read_text())["attempts"]
        except (OSError, ValueError, KeyError):
            pass
    return total


def _per_task(fn, cfg: DemoConfig, staging: Path, workers: int, progress, done_so_far) -> dict[int, object]:
    """{task: fn(cfg, staging, task, progress)} for every task: in this process, or with
    ``workers`` > 1 in that many spawned processes, one task each at a time. The tasks share
    nothing but their own files in ``staging`` and every episode is seeded by (task, attempt),
    so the result is the same whichever way. In processes, ``progress`` follows the files on
    disk (``done_so_far(cfg, staging)``), polled twice a second, and a worker whose parent is
    killed exits (:func:`robustvla.procs.exit_with_parent`)."""
    tasks = list(cfg.tasks)
    workers = min(workers, len(tasks))
    if workers <= 1:
        return {t: fn(cfg, staging, t, progress) for t in tasks}
    import multiprocessing as mp
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    shown = done_so_far(cfg, staging)
    from robustvla.procs import exit_with_parent

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(fn, cfg, staging, t): t for t in tasks}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
            if progress is not None:
                now = done_so_far(cfg, staging)
                progress.update(now - shown)
                shown = now
            for f in finished:
                if f.exception() is not None:  # the first task to fail stops the others (their files stay: a re-run resumes)
                    for other in pending:
                        other.cancel()
                    raise f.exception()
        return {futures[f]: f.result() for f in futures}


def generate_trajectories(cfg: DemoConfig, staging: Path, progress=None, workers: int = 1) -> dict[int, dict]:
    """Phase 1: successful expert trajectories per task, resumable. Returns per-task stats."""
    return _per_task(_task_trajectories, cfg, staging, workers, progress, _attempts_so_far)


def _write_json_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))
    os.replace(tmp, path)


# ------------------------------------------------------------------------ phase 2
def render_episode_frames(env, sim_states: np.ndarray, layout: dict | None = None) -> dict[str, np.ndarray]:
    """Re-render both cameras at each saved simulator state: {"image": (T,H,W,3), "image2": ...}.

    ``layout`` (:meth:`LiberoEnv.get_scene_layout` of the env that made the states) restores
    the fixture placement first."""
    if layout is not None:
        env.set_scene_layout(layout)
    frames = {c: [] for c in env.cameras}
    for s in sim_states:
        env.set_sim_state(s)
        for c, img in env.render_cameras().items():
            frames[c].append(img)
    return {c: np.stack(v) for c, v in frames.items()}


def _task_episodes(cfg: DemoConfig, staging: Path, task: int) -> list[Path]:
    """The staged episodes of ``task`` that the dataset keeps: its first ``cfg.episodes`` by seed."""
    found = sorted(staging.glob(f"trajectories/task{task:02d}_seed*.npz"), key=lambda p: int(p.stem.split("seed")[1]))
    return found[: cfg.episodes]


def _staged_episodes(cfg: DemoConfig, staging: Path) -> list[Path]:
    return [p for task in cfg.tasks for p in _task_episodes(cfg, staging, task)]


def _render_task(cfg: DemoConfig, staging: Path, task: int, progress=None) -> None:
    """Phase 2a for one task: the rendered frames of its staged episodes (cached ``.npz``, resumable)."""
    todo = [p for p in _task_episodes(cfg, staging, task) if not (staging / "frames" / p.name).exists()]
    if not todo:
        return
    env = envs.make(cfg.suite, task=task, resolution=cfg.resolution, render_every=10**9, lite=cfg.lite, fast_visuals=cfg.fast_visuals)
    try:
        for p in todo:
            traj = np.load(p)
            layout = {k.removeprefix("layout_"): traj[k] for k in traj.files if k.startswith("layout_")}
            frames = render_episode_frames(env, traj["sim_states"], layout)
            _save_npz_atomic(staging / "frames" / p.name, **frames)
            if progress is not None:
                progress.update(1)
    finally:
        env.close()


def _frames_so_far(cfg: DemoConfig, staging: Path) -> int:
    return sum((staging / "frames" / p.name).exists() for p in _staged_episodes(cfg, staging))


def render_frames(cfg: DemoConfig, staging: Path, progress=None, workers: int = 1) -> list[Path]:
    """Phase 2a: rendered frames per staged episode (cached ``.npz``, resumable)."""
    _per_task(_render_task, cfg, staging, workers, progress, _frames_so_far)
    return [staging / "frames" / p.name for p in _staged_episodes(cfg, staging)]


IMAGE_WRITER_THREADS = 4  # lerobot's async PNG writer; the bytes match a synchronous write


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz``, decompressed once (an ``NpzFile`` decompresses an array
    again on each ``[key]`` access: per frame, that was most of the writing time)."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def write_lerobot_dataset(cfg: DemoConfig, staging: Path, building: Path, image_writer_threads: int = IMAGE_WRITER_THREADS) -> int:
    """Phase 2b: a fresh LeRobotDataset in ``building`` from the staged episodes; frame count.

    Frames go through lerobot's :class:`~lerobot.datasets.image_writer.AsyncImageWriter`
    (``image_writer_threads`` threads; 0 writes synchronously), which encodes the PNGs with the
    same call and compression level, so the dataset is byte-identical either way."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy: lerobot and torch

    if image_writer_threads < 0:
        raise ValueError(f"image_writer_threads must be >= 0 (0: synchronous), got {image_writer_threads}")
    if building.exists():
        shutil.rmtree(building)  # a half-written dataset from a crash: rebuilt from the stage
    ds = LeRobotDataset.create(
        repo_id=f"robustvla/{cfg.name}", fps=LIBERO_FPS, features=libero_features(cfg.resolution), root=building,
        robot_type="fr5" if is_fr5(cfg.suite) else "panda", use_videos=False, image_writer_threads=image_writer_threads,
    )
    n = 0
    try:
        for p in _staged_episodes(cfg, staging):
            traj, frames = _load_npz(p), _load_npz(staging / "frames" / p.name)
            task_text = str(traj["instruction"])
            for t in range(len(traj["actions"])):
                ds.add_frame(
                    {
                        IMAGE_KEYS[0]: frames["image"][t],
                        IMAGE_KEYS[1]: frames["image2"][t],
                        STATE_KEY: traj["states"][t],
                        ACTION_KEY: traj["actions"][t],
                        "task": task_text,
                    }
                )
                n += 1
            ds.save_episode()
    except BaseException:
        ds.writer.stop_image_writer()  # no writer threads left behind by a failed build
        raise
    ds.finalize()
    return n


def content_hash(root: Path) -> str:
    """sha256 over the dataset's data and meta files (names and bytes), manifest excluded."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != MANIFEST and "images" not in p.relative_to(root).parts:
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def verify_dataset(root: str | Path) -> dict:
    """The manifest of a complete dataset; raises :class:`DatasetError` for a partial or
    corrupt one (no manifest, hash mismatch, lerobot cannot load it)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"no dataset at {root}")
    mf = root / MANIFEST
    if not mf.exists():
        raise DatasetError(f"{root} has no {MANIFEST}: a partial or foreign dataset (re-run `robustvla demos` to complete it)")
    manifest = json.loads(mf.read_text())
    if content_hash(root) != manifest["content_hash"]:
        raise DatasetError(f"{root} does not match its manifest's content hash: the dataset is corrupt")
    return manifest


def generate_demos(cfg: DemoConfig, root: str | Path | None = None, progress: bool = True, workers: int = 1) -> Path:
    """Generate (or resume, or reuse) the dataset ``cfg`` under ``root``; returns its folder.

    ``workers`` > 1: the expert and rendering phases run that many processes, one task each at
    a time (the same dataset as one process: every episode is seeded by its task and attempt)."""
    root = Path(root) if root is not None else data_dir() / "demos"
    final, building, staging = root / cfg.name, root / f"{cfg.name}.building", root / f"{cfg.name}.staging"
    _check_writable(root)
    if final.exists():
        manifest = verify_dataset(final)
        if manifest["config"] != cfg.to_dict():
            raise DatasetError(f"{final} exists with other settings {manifest['config']}; it is never overwritten")
        return final
    staging.mkdir(parents=True, exist_ok=True)
    _write_json_atomic(staging / "config.json", cfg.to_dict())
    total = cfg.episodes * len(cfg.tasks)
    t0 = time.perf_counter()
    with tqdm(total=cfg.max_attempts_factor * total, desc="expert episodes", unit="ep", disable=not progress) as bar:
        stats = generate_trajectories(cfg, staging, progress=bar, workers=workers)
    t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    with tqdm(total=total, desc="rendering episodes", unit="ep", disable=not progress) as bar:
        render_frames(cfg, staging, progress=bar, workers=workers)
    t_render = time.perf_counter() - t0
    n_frames = write_lerobot_dataset(cfg, staging, building)
    manifest = {
        "format_version": FORMAT_VERSION,
        "config": cfg.to_dict(),
        "episodes": [p.stem for p in _staged_episodes(cfg, staging)],
        "frames": n_frames,
        "expert_stats": {str(k): v for k, v in stats.items()},
        "seconds": {"generation": t_gen, "rendering": t_render},
        "content_hash": content_hash(building),
    }
    _write_json_atomic(building / MANIFEST, manifest)
    os.replace(building, final)
    shutil.rmtree(staging, ignore_errors=True)
    return final


def _check_writable(root: Path) -> None:
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / f".write-test-{os.getpid()}"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        raise DatasetError(f"cannot write datasets under {root}: {err}") from err


def open_dataset(source: str | Path):
    """A LeRobotDataset from a local folder (ours, verified by its manifest; or any dataset in
    lerobot's format) or a hub repo id (needs internet), checked for the LIBERO schema."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # heavy: lerobot and torch

    path = Path(source)
    if path.exists():
        if path.name.endswith((".building", ".staging")):
            raise DatasetError(f"{path} is an unfinished dataset; re-run `robustvla demos` to complete it")
        if (path / MANIFEST).exists():
            verify_dataset(path)
        elif not (path / "meta" / "info.json").exists():
            raise DatasetError(f"{path} is not a LeRobot dataset (no meta/info.json)")
        ds = LeRobotDataset(repo_id=f"local/{path.name}", root=path)
    else:
        ds = LeRobotDataset(str(source))
    check_schema(ds.features)
    return ds
