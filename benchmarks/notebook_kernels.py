"""What running the smoke notebooks costs with a fresh kernel each (``reproduce``) against one
shared kernel (the notebook tests: ``robustvla.notebooks.shared_kernel``), side by side.

    .venv/bin/python benchmarks/notebook_kernels.py                          # 00, 01, 03, 11 at smoke
    .venv/bin/python benchmarks/notebook_kernels.py --notebooks 00_quickstart 04_table1

Each mode runs the same notebooks in order from an empty MLflow store and results folder of its
own (the demos folder is shared: both find it built after the first), in a child process, so that
its CPU time is that process's and its kernels' (``RUSAGE_CHILDREN``). A fresh kernel pays the
imports (torch, lerobot, transformers) once per notebook; the shared one once.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import contextlib, json, resource, sys, time
from pathlib import Path
from robustvla.notebooks import NOTEBOOK_DIR, run_notebook, shared_kernel
mode, out, names = sys.argv[1], Path(sys.argv[2]), sys.argv[3:]
if mode == "warmup":  # the smoke demos, outside both timings
    from robustvla import pipeline
    pipeline.demos("smoke")
    print(json.dumps({}))
    raise SystemExit
t = time.perf_counter()
with (shared_kernel() if mode == "shared" else contextlib.nullcontext()) as kernel:
    for name in names:
        run_notebook(NOTEBOOK_DIR / f"{name}.ipynb", "smoke", reports_dir=out / "reports", out_dir=out / "executed", kernel=kernel)
wall = time.perf_counter() - t
me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"wall_s": wall, "cpu_s": me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime}))
"""


def run_mode(mode: str, names: list[str], scratch: Path) -> dict:
    out = scratch / mode
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{out / 'mlflow.db'}", "ROBUSTVLA_RESULTS": str(out / "results"),
           "ROBUSTVLA_DATA": str(scratch / "data"), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "RERUN_ANALYTICS": "0", "OMP_NUM_THREADS": "1"}
    out.mkdir(parents=True)
    done = subprocess.run([sys.executable, "-c", CHILD, mode, str(out), *names], env=env, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{mode} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--notebooks", nargs="+", default=["00_quickstart", "01_perturbations", "03_training_dynamics", "11_inference_speed"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="nb-kernels-") as tmp:
        scratch = Path(tmp)
        run_mode("warmup", [], scratch)  # the demos first: the first mode would otherwise pay for them
        results = {mode: run_mode(mode, args.notebooks, scratch) for mode in ("fresh", "shared")}
    print(f"{len(args.notebooks)} notebooks at smoke ({', '.join(args.notebooks)}), in order, each mode from an empty store:")
    print("| kernels | wall | CPU (process + kernels) |\n|---|---|---|")
    for mode, r in results.items():
        print(f"| {mode} | {r['wall_s']:.0f} s | {r['cpu_s']:.0f} s |")
    f, s = results["fresh"], results["shared"]
    print(f"\nshared / fresh: wall {s['wall_s'] / f['wall_s']:.2f}x, CPU {s['cpu_s'] / f['cpu_s']:.2f}x")


if __name__ == "__main__":
    main()
