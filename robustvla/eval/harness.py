"""Fill a grid of evaluation cells: paired episodes, resumable, parallel, tracked.

Results of episode ``i`` of a cell are written atomically to
``<results>/<cell.key>/episodes/<i>.json`` as soon as it finishes: a killed or crashed run
resumes without losing or repeating episodes, and the cell key hashes the policy version, so
results of different policy versions are never mixed. A finished cell is an MLflow run
(``robustvla/<profile>/eval``) with its params, metrics and per-episode table; a few episodes
per cell are recorded to Rerun and attached to it.

Executors: ``process`` (one env per worker process, torch threads set per worker) and ``ray``
(Ray tasks on an existing or local Ray cluster) — the same episodes, the same results. With
``env.envs_per_worker`` above 1, a worker runs a cell's episodes in blocks of that many, in
lockstep, one batched policy query for the block (:mod:`robustvla.eval.lockstep`); the setting
is part of the cell key.

Every episode ends in one of three outcomes (the record's ``outcome``):

- ``success``;
- ``failure``: the episode ran to its end without success: ``failure_reason`` is
  ``max_steps``, the env's truncation, or ``sim_instability`` (the simulator guard of
  :class:`robustvla.envs.PerturbedEnv`, ``instability`` says why);
- ``error``: any other exception (a policy bug, a missing key, ...): ``error`` holds the
  message and ``traceback`` the full traceback. An error is never counted in a success rate:
  a cell with one is incomplete (:func:`check_complete` lists such cells), and a re-run runs
  its errored episodes again while keeping the finished ones.

Before the first episode, every policy of the sweep is loaded once and queried once on a real
observation of its first cell (:func:`preflight_policies`): a policy that cannot load or that
answers with a wrongly shaped chunk stops the sweep at once, named.
"""

from __future__ import annotations

import contextlib
import gc
import hashlib
import itertools
import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from tqdm.auto import tqdm

from robustvla.eval.archive import archive_dir, restore_cell
from robustvla.eval.rollout import RandomPolicy, _reset_policy, check_chunk, rollout
from robustvla.eval.specs import Cell, EnvSettings, PerturbationSpec
from robustvla.eval.stats import wilson_interval
from robustvla.procs import exit_with_parent
from robustvla.profiles import PROJECT_ROOT

EXECUTORS = ("process", "ray")
OUTCOMES = ("success", "failure", "error")
EPISODE_FIELDS = ("index", "init_state", "seed", "outcome", "success", "length", "failure_reason", "error", "policy_seconds", "env_seconds", "n_queries", "perturbations")
BYOVLA_PREFIX = "byovla:"  # a policy spec byovla:<policy>: BYOVLA (robustvla.baselines.byovla) around <policy>


class PolicyLoadError(ValueError):
    """A policy of a sweep cannot be loaded or answers with a wrongly shaped action chunk."""


class CorruptEpisodeError(ValueError):
    """An episode record on disk cannot be read (damaged outside the harness)."""


class IncompleteCellsError(ValueError):
    """Cells with errored or missing episodes; ``cells`` lists them, one line each."""

    def __init__(self, cells: list[str]):
        self.cells = cells
        super().__init__(f"{len(cells)} cell(s) incomplete (errored episodes are never counted; re-run the same command to retry them):\n  " + "\n  ".join(cells))


def episode_outcome(ep: dict) -> str:
    """``success``, ``failure`` or ``error`` of an episode record (records written before
    outcomes were recorded said ``failure_reason="error: ..."`` for an error)."""
    if ep.get("outcome") in OUTCOMES:
        return ep["outcome"]
    if str(ep.get("failure_reason") or "").startswith("error"):
        return "error"
    return "success" if ep.get("success") else "failure"


def results_dir(profile: str) -> Path:
    return Path(os.environ.get("ROBUSTVLA_RESULTS", PROJECT_ROOT / "results")) / profile


# ------------------------------------------------------------------ policies
def policy_version(spec: str) -> str:
    """A version string for a policy spec: results are keyed by it."""
    if spec.startswith(BYOVLA_PREFIX):  # BYOVLA around a policy: its version and the wrapped one's
        from robustvla.baselines import byovla  # heavy: torch and cv2

        inner = byovla.inner_spec(spec)
        inner_version = policy_version(inner)  # a bad spec fails here, named
        if inner in ("expert", "random"):
            return byovla.version(inner_version)
        from robustvla.policies import decodes_tokens  # heavy: torch and lerobot

        return byovla.version(inner_version, greedy=decodes_tokens(inner))
    if spec in ("expert", "random"):
        if spec == "expert":
            from robustvla import experts  # heavy: mujoco

            return f"expert-{getattr(experts, 'EXPERT_VERSION', '1')}"
        return "random-1"
    from robustvla.policies import policy_version as learned_version  # heavy: torch and lerobot

    try:
        return learned_version(spec)
    except (OSError, ValueError) as err:
        raise PolicyLoadError(f"policy {spec!r} cannot be loaded: {err}; valid policies: expert, random, a checkpoint folder, mlflow:<run id>, models:/<name>/<version>, lerobot:<folder or hub id>") from None


def steps_per_query(spec: str, n_action_steps: int) -> int:
    """Env steps between two queries of policy ``spec`` run with ``n_action_steps``: fewer when its
    checkpoint returns fewer actions per query (the OpenVLA-style head: one), so that every query
    sees a freshly rendered frame. The expert, random and ``lerobot:`` policies return as many as
    asked; BYOVLA queries as the policy it wraps. The one rule the sweeps' env settings
    (:func:`robustvla.eval.sweep.policy_env`), the inference timing and the backbone benchmark
    render by."""
    inner = spec.removeprefix(BYOVLA_PREFIX)
    if inner in ("expert", "random") or inner.startswith("lerobot:"):
        return int(n_action_steps)
    from robustvla.policies import actions_per_query  # heavy: torch and lerobot

    return min(int(n_action_steps), actions_per_query(inner))


def make_policy(spec: str, env, chunk_size: int = 10):
    """Build the policy for one episode (the expert is privileged: it reads ``env``'s simulator;
    so does BYOVLA's segmentation stand-in, ``byovla:<policy>``)."""
    if spec.startswith(BYOVLA_PREFIX):
        from robustvla.baselines import byovla  # heavy: torch and cv2

        inner = byovla.inner_spec(spec)
        return byovla.BYOVLA(make_policy(inner, env, chunk_size), env, blind=inner in ("expert", "random"))
    if spec == "expert":
        from robustvla import experts  # heavy: mujoco
        from robustvla.envs import FR5Env  # heavy: mujoco

        base = env.unwrapped
        if isinstance(base, FR5Env):  # the twin's own scripted expert
            from robustvla.experts import fr5 as fr5_experts  # heavy: mujoco

            return experts.ExpertPolicy(base, fr5_experts.make_expert(base))
        return experts.ExpertPolicy(base, experts.make_expert(base))
    if spec == "random":
        policy = RandomPolicy(env.action_space, chunk_size=chunk_size, seed=0, scale=0.5)
        policy.needs_images = False
        return policy
    from robustvla.policies import load_policy  # heavy: torch and lerobot

    return _cached(("policy", spec), lambda: load_policy(spec))


# ------------------------------------------------------------------ worker side
_CACHE: dict = {}
#: env groups a worker keeps built: a group is one (suite, task, env settings), its lockstep slot
#: envs among it. Building an env of another group first closes the least recently used groups.
#: A LIBERO env holds about 0.7 GB (4096 px textures, in the model and again in the software
#: renderer), and 4 tasks x 4 slots per worker filled the cpu machine's 24 GiB (an OOM kill of an
#: eval worker, 2026-12-20). ``run_cells`` orders its jobs by group, so a worker switches rarely.
MAX_ENV_GROUPS = 1
_GROUP_USE: dict = {}  # env group -> when it was last asked for (a tick of _GROUP_TICK)
_GROUP_TICK = itertools.count(1)


def _cached(key, build: Callable):
    if key not in _CACHE:
        _CACHE[key] = build()
    return _CACHE[key]


def _close(key) -> None:
    """Drop a cached object; an env is closed with the distractor scenes built on it (each one a
    LIBERO env of its own, about as large)."""
    obj = _CACHE.pop(key, None)
    if obj is not None and key[0] == "env":
        from robustvla.envs.distractors import close_scenes  # heavy: mujoco (loaded: the env exists)

        try:
            close_scenes(obj)
            obj.close()
        except Exception:  # noqa: BLE001  closing is best effort
            pass


def _trim_heap() -> None:
    """Give freed heap back to the OS (glibc keeps it otherwise: closed envs stayed resident)."""
    import ctypes

    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


def _group_env(suite: str, task: int, env: EnvSettings, slot: int = 0):
    """The env of ``(suite, task, env)`` for lockstep slot ``slot`` (slot 0: the worker's usual
    env), built when missing after closing the least recently used other groups beyond
    :data:`MAX_ENV_GROUPS`."""
    group = (suite, task, env)
    key = ("env", *group) + ((slot,) if slot else ())
    _GROUP_USE[group] = next(_GROUP_TICK)
    if key not in _CACHE:
        built = {k[1:4] for k in _CACHE if k[0] == "env"} - {group}
        stale = sorted(built, key=lambda g: _GROUP_USE.get(g, 0))[: max(0, len(built) + 1 - MAX_ENV_GROUPS)]
        for k in [k for k in _CACHE if k[0] == "env" and k[1:4] in stale]:
            _close(k)
        if stale:
            gc.collect()
            _trim_heap()
    from robustvla import envs  # heavy: mujoco

    return _cached(key, lambda: envs.make(suite, task=task, resolution=env.resolution, lite=env.lite, fast_visuals=env.fast_visuals,
                                          physics=env.physics, msaa=env.msaa))


def _close_cached_envs() -> None:
    """Free what a preflight built in this process (envs closed, policies dropped)."""
    for key in list(_CACHE):
        _close(key)
    _GROUP_USE.clear()
    gc.collect()
    _trim_heap()


def _init_worker(threads: int) -> None:
    import torch  # heavy: torch

    torch.set_num_threads(max(1, threads))


def _init_pool_worker(threads: int, parent: int) -> None:
    exit_with_parent(parent)
    _init_worker(threads)


def run_episode(cell_params: dict, index: int, record_path: str | None = None) -> dict:
    """Run episode ``index`` of a cell (in whatever process); never raises: an exception is
    recorded as the episode's ``error`` outcome with its traceback."""
    from robustvla.envs import PerturbedEnv  # heavy: mujoco

    cell = cell_from_params(cell_params)
    init_state, seed = cell.episode(index)
    spec = PerturbationSpec(cell.perturbation)
    out = {"index": index, "init_state": init_state, "seed": seed}
    t0 = time.perf_counter()
    try:
        base = _group_env(cell.suite, cell.task, cell.env)
        perts = spec.build(seed)
        out["perturbations"] = "+".join(p.name for p in perts) or "clean"
        env = PerturbedEnv(base, perts)
        policy = make_policy(cell.policy, env)
        # render at policy queries only (never for policies blind to images), every step when recording
        needs_images = getattr(policy, "needs_images", True)
        base.render_every = 1 if record_path else (cell.env.n_action_steps if needs_images else 10**9)
        recording = None
        if record_path:
            from robustvla.track import Recording  # heavy: rerun and mlflow

            recording = Recording(record_path, application_id="robustvla_eval")
        try:
            res = rollout(env, policy, seed=seed, init_state=init_state, max_steps=cell.env.max_steps, n_action_steps=cell.env.n_action_steps, recording=recording)
        finally:
            if recording is not None:
                recording.close()
        out.update(res.summary())
        out["outcome"] = "success" if res.success else "failure"
        out.update(getattr(env.unwrapped, "timers", {}))
        out.update(getattr(policy, "episode_counters", {}))  # e.g. undecodable action tokens of the AR backbones
        out["actions_digest"] = hashlib.sha256(np.round(np.asarray(res.actions, np.float64), 6).tobytes()).hexdigest()[:16]
    except Exception as err:  # not a policy failure (the env turns sim instability into one): an error
        _CACHE.pop(("env", cell.suite, cell.task, cell.env), None)
        out.update(outcome="error", success=False, length=0, failure_reason=None, error=f"{type(err).__name__}: {err}", policy_seconds=0.0, env_seconds=time.perf_counter() - t0, n_queries=0)
        out["traceback"] = traceback.format_exc()
    out.setdefault("perturbations", cell.perturbation)
    return out


def run_job(cell_params: dict, indices: tuple[int, ...], record_paths: tuple[str | None, ...]) -> list[dict]:
    """The episodes ``indices`` of a cell: one at a time (``run_episode``), or in lockstep when
    the cell's ``env.envs_per_worker`` is above 1 (``run_episode_block``)."""
    if cell_params["env"].get("envs_per_worker", 1) == 1 or not _steps_in_lockstep(cell_params["policy"]):
        return [run_episode(cell_params, i, r) for i, r in zip(indices, record_paths, strict=True)]
    return run_episode_block(cell_params, indices, record_paths)


def _steps_in_lockstep(spec: str) -> bool:
    """Whether a block of ``spec``'s episodes runs in lockstep: the expert, the random policy,
    BYOVLA and flow-matching pi0 checkpoints do. Token heads (pi0-FAST, OpenVLA-style: their
    per-episode decode counters) and ``lerobot:`` policies (their own action queues) run their
    block one episode at a time, as with one env per worker; so does a policy that fails to load
    (its episodes record the error)."""
    if spec in ("expert", "random") or spec.startswith(BYOVLA_PREFIX):
        return True
    from robustvla.policies.loading import PolicyRunner  # heavy: torch and lerobot

    try:
        runner = make_policy(spec, None)
    except Exception:  # noqa: BLE001  run_episode records the load error per episode
        return False
    return type(runner) is PolicyRunner and not hasattr(runner.policy, "last_query_counters")


def grouped_by_env(cells: list[Cell]) -> list[Cell]:
    """``cells`` grouped by env (suite, task, settings), the groups in order of first appearance
    and each group's cells in their order: a worker then keeps one group's envs built at a time
    (:data:`MAX_ENV_GROUPS`). A cell's episodes do not depend on the order cells run in."""
    first: dict = {}
    for cell in cells:
        first.setdefault((cell.suite, cell.task, cell.env), len(first))
    return sorted(cells, key=lambda c: first[(c.suite, c.task, c.env)])


def _episode_blocks(indices: list[int], size: int) -> list[tuple[int, ...]]:
    """``indices`` in order, in blocks of ``size`` (the last one may be shorter)."""
    return [tuple(indices[i : i + size]) for i in range(0, len(indices), size)]


def _lockstep_policy(spec: str, envs: list, batch_size: int):
    """A learned policy batched over the episodes (:class:`~robustvla.eval.lockstep.BatchedRunner`);
    the expert and the random policy, one per episode."""
    from robustvla.eval.lockstep import BatchedRunner, PerEpisodePolicies  # heavy: torch

    if spec in ("expert", "random") or spec.startswith(BYOVLA_PREFIX):  # BYOVLA reads its episode's env
        return PerEpisodePolicies([make_policy(spec, env) for env in envs])
    return BatchedRunner(make_policy(spec, envs[0]), batch_size)


def run_episode_block(cell_params: dict, indices: tuple[int, ...], record_paths: tuple[str | None, ...]) -> list[dict]:
    """Episodes ``indices`` of a cell (at most ``env.envs_per_worker``) in lockstep, one env
    each, the policy queried once for all of them (:mod:`robustvla.eval.lockstep`). Each
    episode keeps its init state, seed, perturbations and noise, and gets the record
    ``run_episode`` writes; never raises: an exception is its episode's ``error`` outcome (a
    failed batched query, that of every episode in it)."""
    from robustvla.envs import PerturbedEnv  # heavy: mujoco
    from robustvla.eval.lockstep import rollout_lockstep  # heavy: torch

    cell = cell_from_params(cell_params)
    if not 1 <= len(indices) <= cell.env.envs_per_worker:
        raise ValueError(f"a block holds 1 to envs_per_worker={cell.env.envs_per_worker} episodes, got {len(indices)}")
    spec = PerturbationSpec(cell.perturbation)
    outs, bases, envs, recordings, t0 = [], [], [], [], time.perf_counter()
    results: list = [None] * len(indices)
    try:
        for slot, index in enumerate(indices):
            init_state, seed = cell.episode(index)
            outs.append({"index": index, "init_state": init_state, "seed": seed})
            perts = spec.build(seed)
            outs[-1]["perturbations"] = "+".join(p.name for p in perts) or "clean"
            bases.append(_group_env(cell.suite, cell.task, cell.env, slot))
            envs.append(PerturbedEnv(bases[-1], perts))
        policy = _lockstep_policy(cell.policy, envs, cell.env.envs_per_worker)
        for base, path in zip(bases, record_paths, strict=True):
            # render at policy queries only (never for policies blind to images), every step when recording;
            # set on the env given, which a distractor scene copies at each reset
            base.render_every = 1 if path else (cell.env.n_action_steps if policy.needs_images else 10**9)
            if path:
                from robustvla.track import Recording  # heavy: rerun and mlflow

                recordings.append(Recording(path, application_id="robustvla_eval"))
            else:
                recordings.append(None)
        try:
            results = rollout_lockstep(envs, policy, [o["seed"] for o in outs], [o["init_state"] for o in outs],
                                       max_steps=cell.env.max_steps, n_action_steps=cell.env.n_action_steps, recordings=recordings)
        finally:
            for rec in recordings:
                if rec is not None:
                    rec.close()
    except Exception as err:  # noqa: BLE001  building the block failed: every episode of it errs
        results = [err] * len(indices)
    while len(outs) < len(indices):  # episodes not reached when building failed
        init_state, seed = cell.episode(indices[len(outs)])
        outs.append({"index": indices[len(outs)], "init_state": init_state, "seed": seed})
    for slot, (out, res) in enumerate(zip(outs, results, strict=True)):
        if isinstance(res, Exception):
            key = ("env", cell.suite, cell.task, cell.env) + ((slot,) if slot else ())
            _CACHE.pop(key, None)
            out.update(outcome="error", success=False, length=0, failure_reason=None, error=f"{type(res).__name__}: {res}", policy_seconds=0.0,
                       env_seconds=time.perf_counter() - t0, n_queries=0, traceback="".join(traceback.format_exception(res)))
        else:
            out.update(res.summary())
            out["outcome"] = "success" if res.success else "failure"
            out.update(getattr(envs[slot].unwrapped, "timers", {}))
            counters = getattr(policy, "episode_counters", None)  # per-episode policies (BYOVLA's edits); a batched runner keeps none
            if callable(counters):
                out.update(counters(slot))
            out["actions_digest"] = hashlib.sha256(np.round(np.asarray(res.actions, np.float64), 6).tobytes()).hexdigest()[:16]
        out.setdefault("perturbations", cell.perturbation)
    return outs


def preflight_policies(cells: list[Cell]) -> None:
    """Load each policy of ``cells`` once and query it once on the reset observation of its
    first cell; raises :class:`PolicyLoadError` naming the policy before any episode runs."""
    from robustvla.envs import PerturbedEnv  # heavy: mujoco

    first: dict[str, Cell] = {}
    for cell in cells:
        first.setdefault(cell.policy, cell)
    for spec, cell in first.items():
        try:
            learned = spec not in ("expert", "random") and not spec.startswith(BYOVLA_PREFIX)
            policy = make_policy(spec, None) if learned else None  # a load failure before any env is built
            base = _group_env(cell.suite, cell.task, cell.env)
            env = PerturbedEnv(base, [])
            policy = policy or make_policy(spec, env)
            base.render_every = cell.env.n_action_steps if getattr(policy, "needs_images", True) else 10**9
            init_state, seed = cell.episode(0)
            obs, _ = env.reset(seed=seed, options={"init_state": init_state})
            _reset_policy(policy, seed)
            check_chunk(policy.select_chunk(obs), env.action_space.shape[0])
        except Exception as err:
            raise PolicyLoadError(f"policy {spec!r} failed its check before any episode ran ({cell.suite} task {cell.task}): {type(err).__name__}: {err}") from err


def cell_from_params(p: dict) -> Cell:
    p = dict(p)
    p["env"] = EnvSettings(**p["env"])
    return Cell(**p)


# ------------------------------------------------------------------ executors
# Each map takes every job of a whole sweep and yields ``(position of the job, episode)`` as
# episodes finish:
# one pool of workers lives for the whole sweep, so each worker builds its envs and loads its
# policies once (``_CACHE``) instead of once per cell, and no worker idles at a cell's tail.
def _process_map(jobs: list[tuple], workers: int, threads: int) -> Iterable[tuple[int, dict]]:
    if workers <= 1:
        _init_worker(threads)
        for i, job in enumerate(jobs):
            for ep in run_job(*job):
                yield i, ep
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_pool_worker, initargs=(threads, os.getpid())) as pool:
        futures = {pool.submit(run_job, *job): i for i, job in enumerate(jobs)}
        try:
            for fut in as_completed(futures):
                for ep in fut.result():
                    yield futures[fut], ep
        finally:  # stopped early (Ctrl-C, a failed write): drop the episodes not started yet
            for fut in futures:
                fut.cancel()


def _ray_map(jobs: list[tuple], workers: int, threads: int) -> Iterable[tuple[int, dict]]:
    import ray  # optional: ray

    if not ray.is_initialized():
        ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)

    @ray.remote(num_cpus=1)
    def remote_episode(*job):
        _init_worker(threads)
        return run_job(*job)

    pending = {remote_episode.remote(*job): i for i, job in enumerate(jobs)}
    while pending:
        (ref,), _ = ray.wait(list(pending), num_returns=1)
        position = pending.pop(ref)
        for ep in ray.get(ref):
            yield position, ep


# ------------------------------------------------------------------ cells
class ResultsWriteError(ValueError):
    """The results folder cannot be written (full disk, read-only or unwritable folder)."""


def _machine() -> str:
    """:func:`robustvla.track.versions.machine_description`, written into every episode record."""
    from robustvla.track.versions import machine_description  # robustvla.track imports mlflow and rerun

    return machine_description()


def _write_json_atomic(path: Path, obj) -> None:
    """Write ``obj`` to ``path`` atomically (a temp file, then a rename): a crash or a full
    disk leaves the previous file (or none), never a partial one; :class:`ResultsWriteError`
    (naming the file) for any OS error, with the temp file removed."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str))
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise ResultsWriteError(f"cannot write results file {path}: {err.strerror or err} (results already written are untouched; free space or fix the folder's permissions, then re-run)") from None


def cell_dir(cell: Cell, root: Path) -> Path:
    return Path(root) / cell.key


def read_episode(path: Path, index: int) -> dict:
    """One episode record; :class:`CorruptEpisodeError` naming the file if it is damaged."""
    try:
        ep = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CorruptEpisodeError(f"episode record {path} is unreadable ({type(err).__name__}: {err})") from None
    if not isinstance(ep, dict) or ep.get("index") != index or not {"success", "length"} <= set(ep):
        raise CorruptEpisodeError(f"episode record {path} is not episode {index}'s record (damaged or foreign)")
    return ep


def scan_episodes(cell: Cell, root: Path) -> tuple[dict[int, dict], list[Path]]:
    """Records on disk of the cell's first ``cell.episodes`` indices, and the damaged files."""
    folder = cell_dir(cell, root) / "episodes"
    found, corrupt = {}, []
    for i in range(cell.episodes):
        p = folder / f"{i:05d}.json"
        if p.exists():
            try:
                found[i] = read_episode(p, i)
            except CorruptEpisodeError:
                corrupt.append(p)
    return found, corrupt


def load_episodes(cell: Cell, root: Path) -> list[dict]:
    """Recorded episodes of a cell (first ``cell.episodes`` indices only, errors included),
    sorted by index; raises :class:`CorruptEpisodeError` naming a damaged record (never
    reported on: a re-run of the sweep runs that episode again)."""
    found, corrupt = scan_episodes(cell, root)
    if corrupt:
        raise CorruptEpisodeError(f"{len(corrupt)} damaged episode record(s), not reported on (re-run the sweep to run them again): " + ", ".join(map(str, corrupt)))
    return [found[i] for i in sorted(found)]


def summarize(episodes: list[dict], expected: int | None = None) -> dict:
    """Success rate with its Wilson 95% interval, mean length and timing of a cell.

    Only successes and failures count (``episodes_done``); errored episodes are counted apart
    (``errors``, the first one's message in ``first_error``). ``complete``: no error and (when
    ``expected`` is given) ``expected`` episodes done."""
    errored = [e for e in episodes if episode_outcome(e) == "error"]
    done = [e for e in episodes if episode_outcome(e) != "error"]
    n = len(done)
    k = sum(episode_outcome(e) == "success" for e in done)
    lo, hi = wilson_interval(k, n)
    queries = sum(e.get("n_queries", 0) for e in done)
    return {
        "episodes_done": n,
        "successes": k,
        "success_rate": k / n if n else float("nan"),
        "ci_low": lo,
        "ci_high": hi,
        "mean_length": float(np.mean([e["length"] for e in done])) if n else float("nan"),
        "seconds_per_episode": float(np.mean([e["policy_seconds"] + e["env_seconds"] for e in done])) if n else float("nan"),
        "inference_ms_per_query": 1000 * sum(e["policy_seconds"] for e in done) / max(queries, 1),
        "errors": len(errored),
        "first_error": (errored[0].get("error") or errored[0].get("failure_reason")) if errored else None,
        "complete": not errored and n > 0 and (expected is None or n >= expected),
    }


def check_complete(table) -> None:
    """Raise :class:`IncompleteCellsError` listing the rows of a results table (one row per
    cell: ``policy``, ``suite``, ``task``, ``perturbation``, ``episodes``, and the
    :func:`summarize` columns) that have errors or missing episodes."""
    bad = []
    for r in table.to_dict("records"):
        if not r.get("complete", False):
            what = f"{r['errors']} errored, {r['episodes_done']}/{r.get('episodes', '?')} done"
            first = f"; first error: {r['first_error']}" if r.get("first_error") else ""
            bad.append(f"{r['policy']} {r.get('suite', '')}/{r['task']} {r['perturbation']}: {what}{first}")
    if bad:
        raise IncompleteCellsError(bad)


def run_cell(cell: Cell, root: Path, **kwargs) -> dict:
    """Run the missing episodes of one cell (see :func:`run_cells` for the arguments)."""
    return run_cells([cell], root, **kwargs)[0]


def run_cells(
    cells: list[Cell],
    root: Path,
    workers: int = 1,
    executor: str = "process",
    record_episodes: int = 0,
    profile: str = "cpu",
    log_mlflow: bool = True,
    progress: bool = True,
    threads_per_worker: int = 1,
    archive: str | Path | bool = True,
) -> list[dict]:
    """Run the missing episodes of ``cells`` through one pool of workers.

    Episodes are queued in cell order (so a sweep stopped part-way leaves whole cells, in
    order), each is written as it finishes, and a cell is logged to MLflow as soon as its last
    episode is in. Episodes committed in the episode archive (``archive``: True for the
    profile's, ``reports/<profile>/episodes``; a folder; False for none) are restored first and
    not run again (:mod:`robustvla.eval.archive`). Returns one summary per cell, in the order given."""
    if executor not in EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}; valid: {', '.join(EXECUTORS)}")
    root = Path(root)
    archived = archive_dir(profile) if archive is True else (Path(archive) if archive else None)
    by_key = {cell.key: cell for cell in grouped_by_env(cells)}  # a cell given twice runs once
    jobs, job_cells, remaining = [], [], {}
    for cell in by_key.values():
        folder = cell_dir(cell, root)
        _write_json_atomic(folder / "cell.json", cell.to_params())
        if archived is not None:
            restore_cell(cell, root, archived)
        found, corrupt = scan_episodes(cell, root)
        for tmp in (folder / "episodes").glob(".*.tmp"):  # left by a write that was killed: never read
            tmp.unlink(missing_ok=True)
        for p in corrupt:
            print(f"robustvla: damaged episode record {p}: running that episode again", file=sys.stderr)
        # errored and damaged records are not done: run again; successes and failures are kept
        todo = [i for i in range(cell.episodes) if i not in found or episode_outcome(found[i]) == "error"]
        remaining[cell.key] = len(todo)
        blocks = _episode_blocks(todo, cell.env.envs_per_worker)
        jobs += [(cell.to_params(), b, tuple(str(folder / "recordings" / f"episode_{i:05d}.rrd") if i < record_episodes else None for i in b)) for b in blocks]
        job_cells += [cell] * len(blocks)
    summaries: dict[str, dict] = {}

    def finish(cell: Cell) -> None:
        episodes = load_episodes(cell, root)
        summary = summarize(episodes, cell.episodes)
        if log_mlflow and summary["complete"]:
            summary["mlflow_run_id"] = _log_cell(cell, episodes, summary, cell_dir(cell, root), profile, record_episodes)
        summaries[cell.key] = summary

    for cell in by_key.values():  # cells already complete: (re)logged at once, nothing to run
        if remaining[cell.key] == 0:
            finish(cell)
    if jobs:  # a policy that cannot load or answers wrongly stops the sweep here, named
        preflight_policies(list(dict.fromkeys(job_cells)))
        if workers > 1 or executor != "process":  # the workers build their own envs
            _close_cached_envs()
    run_map = _process_map if executor == "process" else _ray_map
    machine = _machine()
    total = sum(c.episodes for c in by_key.values())
    desc = f"{cells[0].policy} {cells[0].suite}/{cells[0].task} {cells[0].perturbation}" if len(cells) == 1 else f"{len(by_key)} cells"
    # episodes, not jobs: a lockstep job is a block of up to envs_per_worker episodes
    with tqdm(total=total, initial=total - sum(remaining.values()), desc=desc, unit="ep", disable=not progress) as bar:
        for position, ep in run_map(jobs, workers, threads_per_worker):
            cell = job_cells[position]
            ep.setdefault("machine", machine)  # which machine computed it: an archive gathers episodes from several
            ep.setdefault("finished_at", round(time.time(), 3))  # when (UNIX s): a report tells its run's new episodes from reused ones
            _write_json_atomic(cell_dir(cell, root) / "episodes" / f"{ep['index']:05d}.json", ep)
            bar.update(1)
            remaining[cell.key] -= 1
            if remaining[cell.key] == 0:
                finish(cell)
                bar.set_postfix_str(f"done {cell.policy} t{cell.task} {cell.perturbation}", refresh=False)
    return [summaries[cell.key] for cell in cells]


def _log_cell(cell: Cell, episodes: list[dict], summary: dict, folder: Path, profile: str, record_episodes: int) -> str:
    import mlflow  # heavy: mlflow, only to log a finished cell
    import pandas as pd  # heavy: pandas

    from robustvla.track import experiment_name, find_run, log_dataframe, start_run  # heavy: mlflow
    from robustvla.track.versions import package_versions  # heavy: mlflow (robustvla.track)

    # the cell key: the run follows the resolved perturbation and the implementation versions
    params = {**cell.to_params(), "cell_key": cell.key, "profile": profile, **package_versions()}
    exp = experiment_name("eval", profile)
    found = find_run(exp, params)
    if found is not None:
        return found.info.run_id
    spec = PerturbationSpec(cell.perturbation)
    with start_run(exp, params, kind="eval", run_name=f"{cell.policy}|{cell.suite}/{cell.task}|{cell.perturbation}", tags={"robustvla.cell_key": cell.key, "robustvla.modality": spec.modality}) as run:
        mlflow.log_metrics({k: float(v) for k, v in summary.items() if isinstance(v, (int, float))})
        log_dataframe(pd.DataFrame(episodes).drop(columns=["traceback"], errors="ignore"), "episodes.csv")
        for rrd in sorted((folder / "recordings").glob("*.rrd"))[:record_episodes]:
            mlflow.log_artifact(str(rrd), artifact_path="rerun")
        return run.info.run_id
