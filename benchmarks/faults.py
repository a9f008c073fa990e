"""Fault campaign: kill -9, full and unwritable disks, damaged files, bad input, determinism and
simulator blow-ups, each case counted; writes ``reports/<profile>/reliability.md``.

    nice -n 15 .venv/bin/python benchmarks/faults.py --work /tmp/faults            # every case
    .venv/bin/python benchmarks/faults.py --work /tmp/faults --cases fuzz forces  # some of them
    .venv/bin/python benchmarks/faults.py --work /tmp/faults --report-only        # rewrite the report

Each case saves its counts to ``<work>/<case>.json``; the report is written from those files.

Kills: ``robustvla demos``, ``train`` and ``sweep`` run at smoke size in a child process
(``faults.py child``) whose hooks widen and announce the dangerous windows: the child sleeps
``--window`` seconds inside each atomic replace (an episode record, a staged dataset shard, a
checkpoint folder, the finished dataset) and marks the windows "inside an episode", "writing the
LeRobot dataset", "writing a checkpoint" with marker files. The parent kills the child's whole
process group with SIGKILL while the aimed window is open (the markers left behind say where it
landed), then runs the command again; a run that finishes before its window opens counts as a
miss and its result is checked like any other. Every finished run is compared with an
uninterrupted one: episode records (all but timings), the dataset's content hash and episodes,
the final weights and the loss curve.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
CASES = ("kills", "disk", "corrupt", "fuzz", "determinism", "forces")
TIMING_KEYS = {"policy_seconds", "env_seconds", "physics_seconds", "render_seconds"}
SWEEP_CFG = {
    "policies": ["expert", "random"], "suite": "libero_spatial", "tasks": [0], "perturbations": ["clean", "action/gaussian"],
    "episodes": 2, "env": {"resolution": 64, "max_steps": 60, "n_action_steps": 5}, "workers": 1, "record_episodes": 0, "profile": "smoke",
}
DEMOS_ARGS = ["demos", "--suite", "libero_spatial", "--tasks", "0", "--episodes", "2", "--resolution", "64", "--profile", "smoke"]
TRAIN_ARGS = ["train", "--profile", "smoke", "--size", "tiny", "--steps", "40", "--batch-size", "8", "--checkpoint-every", "5", "--no-progress", "--num-threads", "1"]


# ============================================================================ the child
def child_main(marker_dir: Path, window_s: float, argv: list[str]) -> int:
    """Run ``robustvla <argv>`` with the window hooks installed (see module docstring)."""
    marker_dir.mkdir(parents=True, exist_ok=True)
    log = open(marker_dir / "log", "a", buffering=1)

    @contextlib.contextmanager
    def window(kind: str, sleep: float = 0.0):
        flag = marker_dir / f"{kind.replace(' ', '_')}.open"
        flag.touch()
        log.write(f"open {kind}\n")
        try:
            if sleep:
                time.sleep(sleep)
            yield
        finally:
            flag.unlink(missing_ok=True)
            log.write(f"close {kind}\n")

    real_replace = os.replace

    def classify(src: str, dst: str) -> str | None:
        dst, src = str(dst), str(src)
        if "/episodes/" in dst and dst.endswith(".json"):
            return "episode file"
        if dst.endswith(".npz") and ("/trajectories/" in dst or "/frames/" in dst):
            return "dataset shard"
        if src.endswith(".building"):
            return "dataset finalize"
        if dst.endswith("/last") and src.endswith("last.tmp"):
            return "checkpoint"
        return None

    def slow_replace(src, dst, *a, **k):
        kind = classify(src, dst)
        if kind is None:
            return real_replace(src, dst, *a, **k)
        with window(kind + " replace" if kind == "checkpoint" else kind, sleep=window_s):
            return real_replace(src, dst, *a, **k)

    os.replace = slow_replace

    def wrap(module, name: str, kind: str, sleep: float = 0.0):
        real = getattr(module, name, None)
        if real is None:
            return

        def wrapped(*a, **k):
            with window(kind, sleep=sleep):
                return real(*a, **k)

        setattr(module, name, wrapped)

    if argv[0] in ("sweep", "eval"):
        from robustvla.eval import harness

        wrap(harness, "run_episode", "episode")
    if argv[0] == "demos":
        from robustvla.data import demos

        wrap(demos, "run_expert_episode", "episode")
        wrap(demos, "write_lerobot_dataset", "dataset write", sleep=window_s)
    if argv[0] == "train":
        from robustvla.robust import trainer

        wrap(trainer, "_save_checkpoint", "checkpoint", sleep=window_s / 2)
    from robustvla.cli import main

    return main(argv)


# ============================================================================ helpers
def child_env(work: Path) -> dict:
    env = dict(os.environ)
    env.update(
        MLFLOW_TRACKING_URI=f"sqlite:///{work / 'mlflow.db'}", ROBUSTVLA_DATA=str(work / "data"), ROBUSTVLA_RESULTS=str(work / "results"),
        MUJOCO_GL="egl", RERUN_ANALYTICS="0", HF_HUB_OFFLINE="1", TQDM_DISABLE="1", PYTHONPATH=str(ROOT),
    )
    return env


def run_cli(argv: list[str], work: Path, markers: Path | None = None, window_s: float = 0.4, aim: tuple | None = None, timeout: float = 900) -> dict:
    """Run ``robustvla argv`` in a child (hooked when ``markers`` is given); with ``aim``
    ``(kind, nth, extra_delay)``, kill it with SIGKILL while the nth ``kind`` window is open
    (``kind="after checkpoint"``: ``extra_delay`` s after the nth checkpoint closed, in a training
    step). Returns rc, where the kill landed (the windows still open) and seconds."""
    work.mkdir(parents=True, exist_ok=True)
    cmd = [PY, str(Path(__file__).resolve()), "child", str(markers), str(window_s), "--", *argv] if markers else [PY, "-m", "robustvla.cli", *argv]
    if markers is not None:
        shutil.rmtree(markers, ignore_errors=True)
        markers.mkdir(parents=True)
    t0 = time.time()
    out = open(work / "child.log", "a")
    out.write(f"\n$ {' '.join(argv)}  aim={aim}\n")
    out.flush()
    proc = subprocess.Popen(cmd, cwd=work, env=child_env(work), stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    landed = None
    try:
        if aim is not None:
            kind, nth, delay = aim
            after = kind.startswith("after ")
            base = kind.removeprefix("after ")
            seen_at = None
            while proc.poll() is None and time.time() - t0 < timeout:
                lines = (markers / "log").read_text().splitlines() if (markers / "log").exists() else []
                n = sum(1 for ln in lines if ln == (f"close {base}" if after else f"open {base}"))
                if n >= nth:
                    if seen_at is None:
                        seen_at = time.time()
                    if time.time() - seen_at >= delay:
                        os.killpg(proc.pid, signal.SIGKILL)
                        proc.wait()
                        landed = sorted(p.name.removesuffix(".open").replace("_", " ") for p in markers.glob("*.open"))
                        landed = ", ".join(landed) if landed else ("training step" if after else "between windows")
                        break
                time.sleep(0.01)
        proc.wait(timeout=max(1.0, timeout - (time.time() - t0)))
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    return {"rc": proc.returncode, "landed": landed, "seconds": round(time.time() - t0, 1)}


def sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


RECORD_KEYS = ("index", "seed", "init_state", "outcome", "success", "length", "failure_reason", "error", "n_queries", "perturbations", "actions_digest")


def episode_records(results: Path) -> dict:
    """{"policy task perturbation index": the record's outcome fields (no timings)} of every
    episode under ``results`` (keyed by what the episode is, not by the cell folder's name)."""
    out = {}
    for f in sorted(Path(results).glob("**/episodes/*.json")):
        rec = json.loads(f.read_text())
        cell = json.loads((f.parent.parent / "cell.json").read_text())
        out[f"{cell['policy']} t{cell['task']} {rec.get('perturbations', cell['perturbation'])} #{rec['index']}"] = {k: rec.get(k) for k in RECORD_KEYS}
    return out


def tmp_litter(root: Path) -> int:
    return sum(1 for p in Path(root).rglob("*") if ".tmp" in p.name or p.name.endswith((".building", ".staging")))


def mlflow_runs(work: Path, experiment: str) -> list:
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{work / 'mlflow.db'}")
    exp = client.get_experiment_by_name(experiment)
    return [] if exp is None else client.search_runs([exp.experiment_id], max_results=1000)


# ============================================================================ kills
def write_sweep_config(path: Path, **changes) -> Path:
    import yaml

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({**SWEEP_CFG, **changes}))
    return path


def sweep_state(work: Path) -> dict:
    recs = episode_records(work / "results")
    expected = len(SWEEP_CFG["policies"]) * len(SWEEP_CFG["perturbations"]) * SWEEP_CFG["episodes"]
    runs = mlflow_runs(work, "robustvla/smoke/eval")
    keys = [r.data.tags.get("robustvla.cell_key") for r in runs]
    return {"records": recs, "episodes": len(recs), "expected": expected, "mlflow_cell_runs": len(runs), "mlflow_duplicate_cells": len(keys) - len(set(keys)), "litter": tmp_litter(work / "results")}


def dataset_digest(root: Path) -> str:
    """Digest of what a dataset holds, not of how its files were serialised: parquet tables by
    value, JSON by parsed value (two builds of the same episodes differ in parquet metadata
    and JSON key order); the manifest (timings, the byte hash) is left out."""
    import pandas as pd

    h = hashlib.sha256()
    for p in sorted(Path(root).rglob("*")):
        if not p.is_file() or p.name == "robustvla_manifest.json":
            continue
        h.update(str(p.relative_to(root)).encode())
        if p.suffix == ".parquet":
            h.update(pd.util.hash_pandas_object(pd.read_parquet(p).astype(str), index=True).values.tobytes())
        elif p.suffix == ".json":
            h.update(json.dumps(json.loads(p.read_text()), sort_keys=True).encode())
        elif p.suffix == ".jsonl":
            h.update("".join(json.dumps(json.loads(ln), sort_keys=True) for ln in p.read_text().splitlines() if ln.strip()).encode())
        else:
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def demos_state(work: Path) -> dict:
    from robustvla.data.demos import verify_dataset

    from robustvla.data.demos import MANIFEST

    found = [p.parent for p in (work / "data").rglob(MANIFEST) if not p.parent.name.endswith((".building", ".staging"))]
    if len(found) != 1:
        return {"error": f"{len(found)} datasets"}
    m = verify_dataset(found[0])
    return {"content_hash": m["content_hash"][:16], "data_digest": dataset_digest(found[0]), "episodes": m["episodes"], "frames": m["frames"], "litter": tmp_litter(work / "data"), "mlflow_demo_runs": len(mlflow_runs(work, "robustvla/smoke/demos")), "path": str(found[0])}


def train_state(work: Path) -> dict:
    runs = mlflow_runs(work, "robustvla/smoke/train")
    finished = [r for r in runs if r.info.status == "FINISHED"]
    if len(finished) != 1:
        return {"error": f"{len(finished)} finished runs of {len(runs)}"}
    import mlflow

    run = finished[0]
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{work / 'mlflow.db'}")
    steps = sorted(a.path.split("/")[-1] for a in client.list_artifacts(run.info.run_id, "checkpoints") if "step_" in a.path)
    hist = client.get_metric_history(run.info.run_id, "train/loss")
    by_step: dict[int, set] = {}
    for m in hist:
        by_step.setdefault(m.step, set()).add(round(m.value, 10))
    art = Path(run.info.artifact_uri.removeprefix("file://")) / "checkpoints"
    weights = {s: sha(art / s / "pretrained_model" / "model.safetensors") for s in steps}
    return {
        "runs": len(runs), "checkpoints": steps, "weights": weights, "last_weights": sha(art / "last" / "pretrained_model" / "model.safetensors"),
        "loss_curve": [sorted(by_step[k]) for k in sorted(by_step)], "steps_logged": len(by_step), "inconsistent_steps": sum(len(v) > 1 for v in by_step.values()),
        "litter": tmp_litter(work / "out"),
    }


def compare(kind: str, base: dict, got: dict) -> dict:
    if "error" in got:
        return {"identical": False, "lost": None, "duplicated": None, "corrupted": None, "note": got["error"]}
    if kind == "sweep":
        lost = sorted(set(base["records"]) - set(got["records"]))
        diff = [k for k in base["records"] if k in got["records"] and base["records"][k] != got["records"][k]]
        return {"identical": not lost and not diff and set(got["records"]) == set(base["records"]), "lost": len(lost), "duplicated": got["mlflow_duplicate_cells"], "corrupted": len(diff), "litter": got["litter"]}
    if kind == "demos":
        lost = sorted(set(base["episodes"]) - set(got["episodes"]))
        dup = len(got["episodes"]) - len(set(got["episodes"]))
        return {"identical": got["data_digest"] == base["data_digest"] and got["episodes"] == base["episodes"], "lost": len(lost), "duplicated": dup, "corrupted": int(got["data_digest"] != base["data_digest"]),
                "byte_identical": got["content_hash"] == base["content_hash"], "litter": got["litter"], "mlflow_demo_runs": got["mlflow_demo_runs"]}
    lost = sorted(set(base["checkpoints"]) - set(got["checkpoints"]))
    corrupted = sum(got["weights"].get(s) != w for s, w in base["weights"].items() if s in got["weights"])
    return {
        "identical": got["last_weights"] == base["last_weights"] and got["loss_curve"] == base["loss_curve"] and not lost and not corrupted,
        "lost": len(lost), "duplicated": got["runs"] - 1, "corrupted": corrupted, "inconsistent_loss_steps": got["inconsistent_steps"], "litter": got["litter"],
    }


def kill_campaign(kind: str, work: Path, kills: int, window_s: float, dataset: Path | None = None) -> dict:
    """``kills`` SIGKILLs aimed in turn at the command's windows, each followed by a re-run."""
    aims = {
        "demos": [("episode", 1), ("dataset shard", 1), ("dataset write", 1), ("dataset finalize", 1), ("episode", 2), ("dataset shard", 2)],
        "train": [("checkpoint", 1), ("after checkpoint", 2), ("checkpoint replace", 3), ("checkpoint", 4), ("after checkpoint", 5)],
        "sweep": [("episode", 1), ("episode file", 1), ("episode", 3), ("episode file", 2)],
    }[kind]

    def argv(w: Path) -> list[str]:
        if kind == "demos":
            return [*DEMOS_ARGS, "--data-dir", str(w / "data")]
        if kind == "train":
            return [*TRAIN_ARGS, "--dataset", str(dataset), "--out-dir", str(w / "out")]
        return ["sweep", str(write_sweep_config(w / "sweep.yaml")), "--results-dir", str(w / "results")]

    state = {"demos": demos_state, "train": train_state, "sweep": sweep_state}[kind]
    base_dir = work / f"{kind}_uninterrupted"
    shutil.rmtree(base_dir, ignore_errors=True)
    r = run_cli(argv(base_dir), base_dir)
    if r["rc"] != 0:
        raise RuntimeError(f"the uninterrupted {kind} failed (rc {r['rc']}); see {base_dir / 'child.log'}")
    base = state(base_dir)
    rng = random.Random(0)
    landed, runs, checks, fresh = [], [], [], 0
    cur = work / f"{kind}_killed_{fresh}"
    shutil.rmtree(cur, ignore_errors=True)
    attempts = 0
    while len(landed) < kills and attempts < 4 * kills:
        attempts += 1
        win, nth = aims[len(landed) % len(aims)]
        delay = rng.uniform(0.05, 0.5) if win.startswith("after ") else rng.uniform(0.0, window_s / 3)
        r = run_cli(argv(cur), cur, markers=cur / "markers", window_s=window_s, aim=(win, nth, delay))
        runs.append({"aim": f"{win} #{nth}", **r})
        if r["landed"] is not None:
            landed.append(r["landed"])
            continue
        if r["rc"] != 0:  # a re-run after a kill that fails is a finding
            checks.append({"identical": False, "note": f"re-run failed rc {r['rc']}, see {cur / 'child.log'}"})
        else:
            checks.append(compare(kind, base, state(cur)))
        fresh += 1
        cur = work / f"{kind}_killed_{fresh}"
        shutil.rmtree(cur, ignore_errors=True)
    r = run_cli(argv(cur), cur)  # the last kill's re-run, unhooked
    runs.append({"aim": "final re-run", **r})
    checks.append(compare(kind, base, state(cur)) if r["rc"] == 0 else {"identical": False, "note": f"final re-run failed rc {r['rc']}, see {cur / 'child.log'}"})
    by_window: dict[str, int] = {}
    for w in landed:
        by_window[w] = by_window.get(w, 0) + 1
    total = lambda key: sum(c.get(key) or 0 for c in checks)  # noqa: E731
    return {
        "command": " ".join(argv(work / "x")).replace(str(work / "x"), "<work>").replace(str(dataset), "<the uninterrupted demos dataset>"), "kills": len(landed), "attempts": attempts, "by_window": by_window, "runs": runs, "checks": checks,
        "finished_runs_compared": len(checks), "identical": sum(bool(c.get("identical")) for c in checks),
        "lost": total("lost"), "duplicated": total("duplicated"), "corrupted": total("corrupted"), "litter": total("litter"),
        "uninterrupted": {k: v for k, v in base.items() if k != "records"},
    }


def case_kills(work: Path, kills: int, window_s: float, commands: list[str]) -> dict:
    out = json.loads((work / "kills.json").read_text()) if (work / "kills.json").exists() else {}
    out.pop("seconds", None)
    for name in commands:
        dataset = Path(demos_state(work / "kills" / "demos_uninterrupted")["path"]) if name == "train" else None
        out[name] = kill_campaign(name, work / "kills", kills, window_s, dataset=dataset)
        (work / "kills.json").write_text(json.dumps(out, indent=1, default=str))
    return out


# ============================================================================ disks
def last_output(log: Path) -> list[str]:
    """Lines printed by the last command of a child log."""
    lines = Path(log).read_text().splitlines()
    starts = [i for i, ln in enumerate(lines) if ln.startswith("$ ")]
    return lines[starts[-1] + 1 :] if starts else lines


def printed_traceback(lines: list[str]) -> bool:
    """A traceback of the command itself (not the renderer's "Exception ignored in __del__" at exit)."""
    return any(ln.startswith("Traceback") and not (i and lines[i - 1].startswith("Exception ignored")) for i, ln in enumerate(lines))


def error_line(log: Path) -> str:
    """The last command's error message (its ``error:`` line, else the last line printed before
    any renderer noise at exit), with "(traceback)" when it printed one."""
    out = last_output(log)
    keep = out[: next((i for i, ln in enumerate(out) if ln.startswith("Exception ignored")), len(out))]
    line = next((ln for ln in reversed(keep) if "error" in ln.lower()), keep[-1] if keep else "")
    return line + (" (after a traceback)" if printed_traceback(out) else "")


def tree_digest(root: Path) -> dict:
    return {str(p.relative_to(root)): sha(p) for p in sorted(Path(root).rglob("*")) if p.is_file()}


@contextlib.contextmanager
def tmpfs(path: Path, size: str, readonly: bool = False):
    path.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True)
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def case_disk(work: Path) -> dict:
    """Sweep results and a demos dataset on a full tmpfs, sweep results on a read-only mount."""
    base = work / "kills" / "sweep_uninterrupted" / "results"
    if not base.exists():
        raise RuntimeError("run the kills case first (its uninterrupted sweep is the starting point)")
    rows = []
    d = work / "disk"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    for name, readonly in (("full disk", False), ("read-only results folder", True)):
        mnt = d / name.replace(" ", "_")
        with tmpfs(mnt, "16m"):
            shutil.copytree(base, mnt / "results")
            before = tree_digest(mnt / "results")
            if readonly:
                subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
            else:  # fill what is left
                with open(mnt / "filler", "wb") as f, contextlib.suppress(OSError):
                    while True:
                        f.write(b"\0" * 65536)
                        f.flush()
            cfg = write_sweep_config(d / f"{name.replace(' ', '_')}.yaml", episodes=3)  # one more episode per cell to write
            r = run_cli(["sweep", str(cfg), "--results-dir", str(mnt / "results")], d / "logs")
            out = last_output(d / "logs" / "child.log")
            after = tree_digest(mnt / "results")
            changed = [k for k in before if after.get(k) != before[k]]
            rows.append({"case": f"sweep results on a {name}", "rc": r["rc"], "message": next((ln for ln in out if "error" in ln.lower()), out[-1] if out else ""), "traceback": printed_traceback(out),
                         "files_before": len(before), "damaged": len(changed), "new_files": len(set(after) - set(before))})
    # demos on a full disk
    mnt = d / "demos_full"
    with tmpfs(mnt, "4m"):
        with open(mnt / "filler", "wb") as f, contextlib.suppress(OSError):
            while True:
                f.write(b"\0" * 65536)
        os.remove(mnt / "filler")
        with open(mnt / "filler", "wb") as f:
            f.write(b"\0" * (4 * 2**20 - 256 * 1024))
        r = run_cli([*DEMOS_ARGS, "--data-dir", str(mnt / "demos")], d / "logs")
        out = last_output(d / "logs" / "child.log")
        rows.append({"case": "demos on a nearly full disk (256 KiB free)", "rc": r["rc"], "message": next((ln for ln in reversed(out) if "rror" in ln), out[-1] if out else ""), "traceback": printed_traceback(out),
                     "files_before": 0, "damaged": 0, "new_files": sum(1 for p in (mnt / "demos").rglob("*") if p.is_file()) if (mnt / "demos").exists() else 0})
    return {"rows": rows}


# ============================================================================ damaged files
def case_corrupt(work: Path) -> dict:
    rows = []
    d = work / "corrupt"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    k = work / "kills"
    # an episode record
    res = d / "results"
    cfg = write_sweep_config(d / "sweep.yaml")
    r = run_cli(["sweep", str(cfg), "--results-dir", str(res)], d)
    if r["rc"] != 0:
        raise RuntimeError(f"the sweep to damage failed (rc {r['rc']}); see {d / 'child.log'}")
    reference = episode_records(res)
    victim = sorted(res.glob("**/episodes/00001.json"))[0]
    victim.write_text(victim.read_text()[: len(victim.read_text()) // 2])
    r = run_cli(["results", "--results-dir", str(res)], d)
    msg = error_line(d / "child.log")
    rows.append({"file": "episode record (truncated)", "command": "robustvla results", "rc": r["rc"], "named": victim.name in msg and victim.parent.parent.name in msg, "message": msg})
    r = run_cli(["sweep", str(cfg), "--results-dir", str(res)], d)
    same = episode_records(res) == reference
    rows.append({"file": "episode record (truncated)", "command": "robustvla sweep (re-run)", "rc": r["rc"], "named": victim.name in (d / "child.log").read_text(), "message": f"re-ran the damaged episode; records identical to the uninterrupted run: {same}"})
    # a checkpoint
    t = train_state(k / "train_uninterrupted")
    runs = mlflow_runs(k / "train_uninterrupted", "robustvla/smoke/train")
    art = Path([r for r in runs if r.info.status == "FINISHED"][0].info.artifact_uri.removeprefix("file://"))
    ck = d / "checkpoint"
    shutil.copytree(art / "checkpoints" / "last" / "pretrained_model", ck)
    w = ck / "model.safetensors"
    w.write_bytes(w.read_bytes()[: w.stat().st_size // 2])
    r = run_cli(["eval", "--policy", str(ck), "--tasks", "0", "--episodes", "1", "--resolution", "64", "--max-steps", "10", "--profile", "smoke", "--results-dir", str(d / "ck_results")], d)
    msg = error_line(d / "child.log")
    episodes = len(list((d / "ck_results").glob("**/episodes/*.json"))) if (d / "ck_results").exists() else 0
    rows.append({"file": "checkpoint weights (truncated)", "command": "robustvla eval", "rc": r["rc"], "named": str(ck) in msg, "message": msg, "episodes_written": episodes})
    ds = Path(demos_state(k / "demos_uninterrupted")["path"])
    r = run_cli([*TRAIN_ARGS, "--init-from", str(ck), "--dataset", str(ds), "--out-dir", str(d / "ft")], d)
    msg = error_line(d / "child.log")
    rows.append({"file": "checkpoint weights (truncated)", "command": "robustvla train --init-from", "rc": r["rc"], "named": str(ck) in msg, "message": msg})
    # a dataset shard
    dcopy = d / "dataset"
    shutil.copytree(ds, dcopy)
    shard = sorted(dcopy.glob("data/**/*.parquet"))[0]
    b = bytearray(shard.read_bytes())
    b[len(b) // 2] ^= 0xFF
    shard.write_bytes(bytes(b))
    r = run_cli([*TRAIN_ARGS, "--dataset", str(dcopy), "--out-dir", str(d / "ds_out")], d)
    msg = error_line(d / "child.log")
    trained = len(mlflow_runs(d, "robustvla/smoke/train"))
    rows.append({"file": "dataset shard (one byte flipped in a parquet file)", "command": "robustvla train", "rc": r["rc"], "named": str(dcopy) in msg or shard.name in msg, "message": msg, "train_runs_started": trained})
    return {"rows": rows, "checkpoints_in_run": len(t.get("checkpoints", []))}


# ============================================================================ bad input
def case_fuzz(work: Path, examples: int) -> dict:
    """Hypothesis over perturbation specs, CLI arguments, sweep config files and notebook
    parameters: each case must be accepted, or refused with a ValueError-style message (argparse's
    usage error included) before any work starts; anything else is a finding."""
    try:
        from hypothesis import HealthCheck, given, settings
        from hypothesis import strategies as st
    except ImportError:
        return {"skipped": "hypothesis is not installed (pip install hypothesis)"}
    import io

    import yaml

    from robustvla import perturbations as P
    from robustvla.cli import main
    from robustvla.eval import sweep as sweep_mod
    from robustvla.eval.specs import PerturbationSpec
    from robustvla.eval.sweep import build_cells, load_sweep_config
    from robustvla import notebooks

    class WorkStarted(Exception):
        pass

    def no_work(*a, **k):
        raise WorkStarted

    sweep_mod.run_cells = no_work
    notebooks.run_notebook = no_work
    names = P.names()
    counts: dict[str, dict] = {}
    findings: dict[str, list] = {}

    def record(target: str, fn):
        c = counts.setdefault(target, {"cases": 0, "accepted": 0, "refused": 0, "other": 0})
        c["cases"] += 1
        err_out = io.StringIO()
        try:
            with contextlib.redirect_stderr(err_out), contextlib.redirect_stdout(io.StringIO()):
                rc = fn()
            if rc not in (0, None):
                c["refused"] += 1
                return
            c["accepted"] += 1
        except WorkStarted:
            c["accepted"] += 1
        except SystemExit as e:  # argparse: usage + "error: ..." naming the valid choices
            (c.__setitem__("refused", c["refused"] + 1) if e.code == 2 else c.__setitem__("other", c["other"] + 1))
        except ValueError:
            c["refused"] += 1
        except Exception as e:  # noqa: BLE001  a finding
            c["other"] += 1
            fl = findings.setdefault(target, [])
            if len(fl) < 8:
                fl.append(f"{type(e).__name__}: {str(e)[:160]} <- {traceback.format_exc().strip().splitlines()[-3].strip()[:120]}")

    values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.text(max_size=6), st.booleans(), st.none(), st.lists(st.floats(-5, 5), max_size=4))
    param_names = st.sampled_from(["sigma", "scale", "magnitude", "direction", "duration", "p", "max_shift", "bias", "x", "interval_min", "interval_max", "intensity"])
    cfg = settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck), database=None)

    @cfg
    @given(st.sampled_from(names + ["action/nope", "clean", ""]), st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)), st.dictionaries(param_names, values, max_size=2))
    def fuzz_perturbation(name, level, params):
        record("perturbation parameters (P.make)", lambda: P.make(name, level=level, **params) and None)

    spec_texts = st.one_of(
        st.text(alphabet="abcdefghijklmnopqrstuvwxyz/_@:=,+.0123456789-", max_size=40),
        st.builds(  # name[@level][:key=value,...], from valid and invalid parts
            lambda n, lvl, kv: n + (f"@{lvl}" if lvl else "") + (":" + ",".join(f"{k}={v}" for k, v in kv.items()) if kv else ""),
            st.sampled_from(names + ["action/nope", "clean+action/gaussian"]), st.sampled_from([None, "0.5", "-1", "nan", "inf", "x"]),
            st.dictionaries(st.sampled_from(["sigma", "magnitude", "max_shift", "duration", "level", "bogus"]), st.sampled_from(["0.1", "-3", "nan", "[1,2]", "x", "null"]), max_size=2),
        ),
    )

    @cfg
    @given(spec_texts)
    def fuzz_spec(text):
        record("perturbation spec strings", lambda: PerturbationSpec(text) and None)

    flag_values = {
        "--policy": st.sampled_from(["expert", "random", "/nonexistent", "mlflow:abc", "", str(work)]),
        "--tasks": st.sampled_from(["0", "0-3", "9", "-1", "a", "0,,1", "3-1", "1e3", ""]),
        "--perturbation": st.sampled_from(["clean", "action/gaussian@0.5", "action/nope", "all", "mixed", "@", "observation/shift:max_shift=-3", "action/gaussian:sigma=nan"]),
        "--episodes": st.sampled_from(["1", "0", "-3", "x", "1e9"]), "--resolution": st.sampled_from(["64", "0", "-1", "100000", "abc"]),
        "--n-action-steps": st.sampled_from(["5", "0", "-2", "x"]), "--max-steps": st.sampled_from(["10", "0", "-5", "y"]),
        "--workers": st.sampled_from(["1", "0", "-4", "z"]), "--executor": st.sampled_from(["process", "ray", "slurm", ""]),
        "--seed": st.sampled_from(["0", "-1", "x", str(2**70)]), "--suite": st.sampled_from(["libero_spatial", "libero_object", "nope", ""]),
        "--profile": st.sampled_from(["smoke", "cpu", "paper", "huge"]), "--levels": st.sampled_from(["0.1", "-1", "nan", "x"]),
    }

    @cfg
    @given(st.dictionaries(st.sampled_from(sorted(flag_values)), st.none(), min_size=1, max_size=5).flatmap(lambda d: st.fixed_dictionaries({k: flag_values[k] for k in d})))
    def fuzz_cli(flags):
        argv = ["eval", "--results-dir", str(work / "fuzz_results")]
        for k, v in flags.items():
            argv += [k, v]
        record("CLI arguments (robustvla eval)", lambda: main(argv))

    cfg_values = {
        "policies": st.one_of(st.lists(st.sampled_from(["expert", "random", "/nope"]), max_size=2), st.just("expert"), st.none(), st.integers()),
        "suite": st.sampled_from(["libero_spatial", "nope", 3]), "tasks": st.one_of(st.lists(st.integers(-2, 12), max_size=3), st.just("0"), st.just([["x"]])),
        "perturbations": st.one_of(st.lists(st.sampled_from(["clean", "all", "action/gaussian@0.3", "x/y", "mixed"]), max_size=3), st.just("clean"), st.just(5)),
        "levels": st.one_of(st.none(), st.lists(st.floats(allow_nan=True), max_size=2), st.just("0.1")),
        "episodes": st.one_of(st.integers(-3, 5), st.just("ten"), st.floats(allow_nan=True), st.none()),
        "base_seed": st.one_of(st.integers(-5, 5), st.just("s")), "env": st.one_of(st.just({}), st.just({"resolution": -4}), st.just({"resolution": "x"}), st.just({"bogus": 1}), st.just([1]), st.just({"max_steps": 0})),
        "workers": st.one_of(st.integers(-2, 4), st.just("two")), "executor": st.sampled_from(["process", "ray", "slurm", 1]),
        "record_episodes": st.one_of(st.integers(-2, 3), st.just("x")), "profile": st.sampled_from(["smoke", "cpu", "nope"]), "bogus_key": st.just(1),
    }

    @cfg
    @given(st.dictionaries(st.sampled_from(sorted(cfg_values)), st.none(), max_size=6).flatmap(lambda d: st.fixed_dictionaries({k: cfg_values[k] for k in d})))
    def fuzz_sweep_file(d):
        path = work / "fuzz_sweep.yaml"
        path.write_text(yaml.safe_dump(d))
        record("sweep grid files (sweep --config)", lambda: build_cells(load_sweep_config(path)) and None)

    nb_names = ["00_quickstart", "01_demos", "nope", ""]

    @cfg
    @given(st.lists(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_=0123456789.[] ,'", max_size=14), max_size=3), st.lists(st.sampled_from(nb_names), max_size=2), st.sampled_from(["smoke", "cpu", "nope"]))
    def fuzz_notebook(items, nbs, profile):
        record("notebook parameters (reproduce -p)", lambda: notebooks.reproduce(profile, notebooks=nbs or None, parameters=notebooks.parse_parameters(items)) and None)

    for fn in (fuzz_perturbation, fuzz_spec, fuzz_cli, fuzz_sweep_file, fuzz_notebook):
        fn()
    return {"examples_per_target": examples, "counts": counts, "findings": findings}


# ============================================================================ determinism
def case_determinism(work: Path) -> dict:
    base = work / "kills" / "sweep_uninterrupted" / "results"
    d = work / "determinism"
    shutil.rmtree(d, ignore_errors=True)
    variants = [("process", 1), ("process", 1), ("process", 2), ("ray", 2)]
    rows = []
    ref = episode_records(base) if base.exists() else None
    for i, (executor, workers) in enumerate(variants):
        w = d / f"{i}_{executor}_{workers}"
        cfg = write_sweep_config(w / "sweep.yaml", executor=executor, workers=workers)
        r = run_cli(["sweep", str(cfg), "--results-dir", str(w / "results")], w)
        recs = episode_records(w / "results")
        ref = ref if ref is not None else recs
        diff = [k for k in ref if recs.get(k) != ref[k]]
        rows.append({"executor": executor, "workers": workers, "rc": r["rc"], "episodes": len(recs), "differing_from_reference": len(diff) + len(set(recs) - set(ref))})
    return {"reference": "the uninterrupted sweep of the kill case (process, 1 worker)", "rows": rows}


# ============================================================================ sim blow-ups
def case_forces(work: Path, episodes: int, max_steps: int) -> dict:
    d = work / "forces"
    shutil.rmtree(d, ignore_errors=True)
    perts = [f"environment/external_force:magnitude={m}" for m in (200, 600, 2000)]
    cfg = write_sweep_config(d / "sweep.yaml", policies=["expert"], perturbations=perts, episodes=episodes, env={"resolution": 64, "max_steps": max_steps, "n_action_steps": 5}, workers=1)
    r = run_cli(["sweep", str(cfg), "--results-dir", str(d / "results")], d, timeout=3600)
    rows = []
    for f in sorted((d / "results").glob("*/cell.json")):
        cell = json.loads(f.read_text())
        eps = [json.loads(p.read_text()) for p in sorted((f.parent / "episodes").glob("*.json"))]
        reasons: dict[str, int] = {}
        for e in eps:
            if e.get("outcome") == "failure":
                reasons[e.get("failure_reason")] = reasons.get(e.get("failure_reason"), 0) + 1
        rows.append({"force": cell["perturbation"].split("=")[-1] + " N", "episodes": len(eps), "success": sum(e.get("outcome") == "success" for e in eps),
                     "failure": sum(e.get("outcome") == "failure" for e in eps), "failure_reasons": reasons, "error": sum(e.get("outcome") == "error" for e in eps),
                     "instability": sorted({e.get("instability") for e in eps if e.get("instability")})[:3]})
    return {"rc": r["rc"], "max_steps": max_steps, "policy": "expert", "rows": sorted(rows, key=lambda r: float(r["force"].split()[0]))}


# ============================================================================ report
def write_report(work: Path, out: Path, argv: list[str]) -> None:
    load = lambda n: json.loads((work / f"{n}.json").read_text()) if (work / f"{n}.json").exists() else None  # noqa: E731
    L = ["# Reliability: a measured fault campaign", "", f"Produced by `{' '.join(argv)}` (every number below is read from its output files).", ""]
    if (work / "notes.md").exists():  # how this campaign was run, when it deviates from one plain invocation
        L += [(work / "notes.md").read_text().strip(), ""]
    try:
        from robustvla.track.versions import machine_description as md

        L += [f"Machine: {md()}.", ""]
    except ImportError:
        pass
    k = load("kills")
    if k:
        L += ["## kill -9 and re-run", "", "Each kill sends SIGKILL to the command's whole process group while the aimed window is open; the next run of the same command resumes. "
              "Every finished run is compared with an uninterrupted one (episode records without timings; the dataset's tables and metadata by value and its episode list; "
              "the final weights, every checkpoint's weights and the loss curve).", "",
              "| command | kills | landed in (window: kills) | finished runs compared | identical | lost | duplicated | corrupted | temp files left |", "|---|---|---|---|---|---|---|---|---|"]
        k = {name: c for name, c in k.items() if isinstance(c, dict)}
        for name, c in k.items():
            wins = "; ".join(f"{w}: {n}" for w, n in sorted(c["by_window"].items()))
            L.append(f"| `robustvla {name}` | {c['kills']} (of {c['attempts']} runs aimed) | {wins} | {c['finished_runs_compared']} | {c['identical']} | {c['lost']} | {c['duplicated']} | {c['corrupted']} | {c['litter']} |")
        L += ["", "Commands (small settings; `<work>` is the campaign folder):", ""] + [f"- `robustvla {c['command']}`" for c in k.values()]
        notes = [f"- {name}: {ch['note']}" for name, c in k.items() for ch in c["checks"] if ch.get("note")]
        L += (["", "Notes:", ""] + notes) if notes else []
        L += ["", "Lost: episodes / dataset episodes / checkpoints of the uninterrupted run missing from the finished one. Duplicated: an eval cell logged as two MLflow runs, a dataset episode twice, or a training run split over two MLflow runs. "
              "Corrupted: a record, dataset hash or checkpoint's weights that differ from the uninterrupted run. Temp files: leftovers of interrupted atomic writes (hidden `.tmp` files, never read).", ""]
        byte_same = [ch.get("byte_identical") for ch in k.get("demos", {}).get("checks", []) if "byte_identical" in ch]
        if byte_same:
            L += [f"Datasets compare by value (parquet tables, parsed JSON): {sum(byte_same)} of {len(byte_same)} finished datasets are also byte-identical to the uninterrupted one "
                  "(lerobot writes a fresh schema fingerprint into the parquet metadata and JSON in its own key order at each build, so the manifest's byte hash names a build, not its data).", ""]
        demo_runs = [ch.get("mlflow_demo_runs") for ch in k.get("demos", {}).get("checks", []) if ch.get("mlflow_demo_runs") is not None]
        if demo_runs:
            L += [f"MLflow runs of `robustvla demos` per finished dataset (a killed run stays RUNNING; the re-run opens a new one): {demo_runs}.", ""]
    d = load("disk")
    if d:
        L += ["## Full disk and unwritable folder", "", "| case | exit code | traceback | last line printed | files before | damaged | new files |", "|---|---|---|---|---|---|---|"]
        for r in d["rows"]:
            L.append(f"| {r['case']} | {r['rc']} | {'yes' if r['traceback'] else 'no'} | `{r['message'][:160]}` | {r['files_before']} | {r['damaged']} | {r['new_files']} |")
        L.append("")
    c = load("corrupt")
    if c:
        L += ["## Damaged files", "", "| damaged | command | exit code | named | last line printed |", "|---|---|---|---|---|"]
        for r in c["rows"]:
            extra = f" (episodes written: {r['episodes_written']})" if "episodes_written" in r else (f" (training runs started: {r['train_runs_started']})" if "train_runs_started" in r else "")
            L.append(f"| {r['file']} | {r['command']} | {r['rc']} | {'yes' if r['named'] else 'no'} | `{r['message'][:200]}`{extra} |")
        L.append("")
    f = load("fuzz")
    if f:
        L += ["## Bad input (hypothesis)", ""]
        if "skipped" in f:
            L += [f"Skipped: {f['skipped']}.", ""]
        else:
            L += [f"{f['examples_per_target']} examples per target. Refused: a `ValueError`-style message (or argparse's usage error) before any work; accepted: valid input (work would start); other: any other exception (a finding).", "",
                  "| target | cases | accepted | refused | other |", "|---|---|---|---|---|"]
            for t, n in f["counts"].items():
                L.append(f"| {t} | {n['cases']} | {n['accepted']} | {n['refused']} | {n['other']} |")
            for t, fl in f["findings"].items():
                L += ["", f"Findings, {t}:", ""] + [f"- `{x}`" for x in fl]
            L.append("")
    dt = load("determinism")
    if dt:
        L += ["## Determinism", "", f"The kill case's sweep run again in fresh processes; reference: {dt['reference']}.", "", "| executor | workers | exit code | episodes | records differing from the reference |", "|---|---|---|---|---|"]
        for r in dt["rows"]:
            L.append(f"| {r['executor']} | {r['workers']} | {r['rc']} | {r['episodes']} | {r['differing_from_reference']} |")
        L += ["", "Compared: index, seed, init state, outcome, success, length, failure reason, error, queries, perturbations and the digest of the executed actions.", ""]
    fo = load("forces")
    if fo:
        L += ["## Simulator blow-ups: external force at 1x, 3x and 10x the paper's 200 N", "", f"Policy {fo['policy']}, episodes of at most {fo['max_steps']} steps (pushes start at step 40-50), sweep exit code {fo['rc']}.", "",
              "| force | episodes | success | failure (reasons) | error |", "|---|---|---|---|---|"]
        for r in fo["rows"]:
            L.append(f"| {r['force']} | {r['episodes']} | {r['success']} | {r['failure']} ({', '.join(f'{k}: {v}' for k, v in r['failure_reasons'].items()) or '-'}) | {r['error']} |")
        L.append("")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(L))
    print(out)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["child"]:
        sep = argv.index("--")
        return child_main(Path(argv[1]), float(argv[2]), argv[sep + 1 :])
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="scratch folder (never the project's data/results)")
    ap.add_argument("--cases", nargs="*", choices=CASES, default=list(CASES))
    ap.add_argument("--kills", type=int, default=10, help="kills per command")
    ap.add_argument("--commands", nargs="*", choices=("sweep", "demos", "train"), default=["sweep", "demos", "train"], help="commands of the kills case (train needs demos' dataset)")
    ap.add_argument("--window", type=float, default=0.4, help="seconds each hooked write window is held open")
    ap.add_argument("--fuzz-examples", type=int, default=200)
    ap.add_argument("--force-episodes", type=int, default=30)
    ap.add_argument("--force-max-steps", type=int, default=100)
    ap.add_argument("--report", type=Path, default=ROOT / "reports" / "cpu" / "reliability.md")
    ap.add_argument("--report-only", action="store_true", help="rewrite the report from <work>/*.json (and <work>/notes.md, if any)")
    args = ap.parse_args(argv)
    os.nice(10)
    args.work.mkdir(parents=True, exist_ok=True)
    os.environ.update(MLFLOW_TRACKING_URI=f"sqlite:///{args.work / 'mlflow.db'}", ROBUSTVLA_DATA=str(args.work / "data"), ROBUSTVLA_RESULTS=str(args.work / "results"), MUJOCO_GL="egl", RERUN_ANALYTICS="0", HF_HUB_OFFLINE="1")
    if not args.report_only:
        for case in args.cases:
            t0 = time.time()
            print(f"case {case} ...", flush=True)
            result = {
                "kills": lambda: case_kills(args.work, args.kills, args.window, args.commands),
                "disk": lambda: case_disk(args.work),
                "corrupt": lambda: case_corrupt(args.work),
                "fuzz": lambda: case_fuzz(args.work, args.fuzz_examples),
                "determinism": lambda: case_determinism(args.work),
                "forces": lambda: case_forces(args.work, args.force_episodes, args.force_max_steps),
            }[case]()
            result["seconds"] = round(time.time() - t0)
            (args.work / f"{case}.json").write_text(json.dumps(result, indent=1, default=str))
            print(f"case {case} done in {result['seconds']} s", flush=True)
    write_report(args.work, args.report, ["nice -n 15 .venv/bin/python benchmarks/faults.py", *[a for a in argv if a != "--report-only"]])
    return 0


if __name__ == "__main__":
    sys.exit(main())
