"""Speed and memory of the pi0 sizes, side by side, as figures and as ratios to ``tiny``.

    .venv/bin/python benchmarks/policy.py                      # train step (batch 8, 32) + inference
    .venv/bin/python benchmarks/policy.py --sizes tiny small --batches 8 32 64
    .venv/bin/python benchmarks/policy.py --vision-probe       # CNN vs small ViT learnability probe
    .venv/bin/python benchmarks/policy.py --queries            # evaluation queries/s at batch 1, 4, 8

Each (size, batch) runs in a fresh subprocess (so its peak RSS is its own), one torch thread,
random inputs at the size's resolution: a full training step (prefix + suffix forward, masked
flow-matching loss, backward, AdamW), the median of ``--repeats`` after 3 warm-up steps; peak
memory is the process's peak RSS minus its RSS after building the policy (activations, grads,
optimiser state). Inference: ``predict_action_chunk`` at batch 1 (10 Euler steps, one prefix).

Queries (``--queries``): the evaluation path of a lockstep worker
(:class:`robustvla.eval.lockstep.BatchedRunner` over a saved-and-loaded ``--query-size`` policy,
random weights, one torch thread): env observations at ``--query-resolution`` px, each
preprocessed alone, one model call on the batch (10 Euler steps), each chunk postprocessed;
queries/s = batch / median seconds per batched call, next to ``PolicyRunner.select_chunk``.

The vision probe trains ``small`` (spatial-softmax CNN) and ``small-vit`` (SigLIP, patch 8) on a
synthetic dataset whose actions depend on where a target square is in the image (the state
does not tell), for the same wall-clock budget, and reports the held-out action error of the
sampled chunks next to a blind policy (images blanked) that can only learn the state's part.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _batch(cfg, b: int, g: torch.Generator) -> dict:
    r = cfg.image_resolution[0]
    batch = {
        "observation.images.image": torch.rand(b, 3, r, r, generator=g),
        "observation.images.image2": torch.rand(b, 3, r, r, generator=g),
        "observation.state": torch.randn(b, 8, generator=g),
        "action": torch.randn(b, cfg.chunk_size, 7, generator=g),
        "action_is_pad": torch.zeros(b, cfg.chunk_size, dtype=torch.bool),
    }
    if cfg.size_spec.language == "minilm":
        batch["observation.language.embedding"] = torch.nn.functional.normalize(torch.randn(b, 384, generator=g), dim=-1)
    else:
        batch["observation.language.tokens"] = torch.randint(0, cfg.size_spec.vocab_size, (b, 16), generator=g)
        batch["observation.language.attention_mask"] = torch.ones(b, 16, dtype=torch.bool)
    return batch


def measure_one(size: str, batch_size: int, repeats: int) -> dict:
    """Train-step time and peak memory of one (size, batch) in this process; inference latency."""
    torch.set_num_threads(1)
    from robustvla.policies import make_policy
    from robustvla.policies.pi0.flow_matching import per_sample_flow_matching_loss, sample_flow_noise_time

    torch.manual_seed(0)
    policy = make_policy(size, chunk_size=10, n_action_steps=5).train()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)
    batch = _batch(policy.config, batch_size, g)
    base_rss = _rss_mb()

    def step():
        noise, t = sample_flow_noise_time(policy, batch_size, generator=g)
        loss = per_sample_flow_matching_loss(policy, batch, noise, t).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(3):
        step()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    policy.eval()
    one = _batch(policy.config, 1, g)
    lat = []
    for i in range(5 + 3 * repeats):
        t0 = time.perf_counter()
        policy.predict_action_chunk(one)
        if i >= 5:
            lat.append(time.perf_counter() - t0)
    return {
        "size": size, "batch": batch_size, "params": policy.num_parameters()["total"],
        "step_ms": 1000 * statistics.median(times), "steps_per_s": 1 / statistics.median(times),
        "peak_rss_mb": peak, "train_mem_mb": max(0.0, peak - base_rss), "chunk_latency_ms": 1000 * statistics.median(lat),
    }


def run_table(sizes, batches, repeats: int) -> list[dict]:
    rows = []
    for size in sizes:
        for b in batches:
            out = subprocess.run([sys.executable, __file__, "--one", size, str(b), "--repeats", str(repeats)], capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
            if out.returncode:
                raise RuntimeError(out.stderr[-2000:])
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(f"  {size:>10} batch {b:>3}: {rows[-1]['step_ms']:.0f} ms/step", file=sys.stderr)
    return rows


def print_table(rows: list[dict]) -> None:
    ref_size = rows[0]["size"]
    ref = {r["batch"]: r for r in rows if r["size"] == ref_size}
    print(f"Training step (one torch thread; ratios to {ref_size} at the same batch)\n")
    print(f"| size | params | batch | train step ms | x {ref_size} | steps/s | train memory MB | x {ref_size} | peak RSS MB |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        b = ref.get(r["batch"], r)
        print(f"| {r['size']} | {r['params']:,} | {r['batch']} | {r['step_ms']:.1f} | {r['step_ms'] / b['step_ms']:.1f} | {r['steps_per_s']:.2f} | "
              f"{r['train_mem_mb']:.0f} | {r['train_mem_mb'] / max(b['train_mem_mb'], 1):.1f} | {r['peak_rss_mb']:.0f} |")
    lat = {}
    for r in rows:  # batch-1 latency, measured in every subprocess of a size: keep the best median
        lat[r["size"]] = min(lat.get(r["size"], float("inf")), r["chunk_latency_ms"])
    print(f"\nAction-chunk inference (batch 1, chunk 10, 10 Euler steps, one prefix pass)\n")
    print(f"| size | latency ms | x {ref_size} |")
    print("|---|---:|---:|")
    for size, ms in lat.items():
        print(f"| {size} | {ms:.1f} | {ms / lat[ref_size]:.1f} |")


# ----------------------------------------------------------------------------- vision probe
def vision_probe(seconds: float, episodes: int, length: int, batch_size: int, sizes=("small", "small-vit"), out_json: Path | None = None) -> list[dict]:
    """Held-out action error after ``seconds`` of training, per vision tower (and a blind policy)."""
    torch.set_num_threads(1)
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.robust.data import InMemoryDemos
    from robustvla.policies.pi0.flow_matching import per_sample_flow_matching_loss, sample_flow_noise_time
    from robustvla.robust.trainer import TrainArgs, build_policy

    root = Path(tempfile.gettempdir()) / f"robustvla-probe-{episodes}x{length}"
    ds = make_fake_dataset(root, episodes=episodes, length=length, resolution=64, seed=0)
    results = []
    for size, blind in [(s, False) for s in sizes] + [(sizes[0], True)]:
        torch.manual_seed(0)
        demos = InMemoryDemos(ds, chunk_size=10, resolution=64)
        n_train = int(len(demos) * 0.8) // length * length  # whole episodes held out
        if blind:
            for k in demos.images:
                demos.images[k].zero_()
        policy, pre, _ = build_policy(TrainArgs(dataset="-", size=size, steps=10**6, warmup_steps=50), demos)
        opt = torch.optim.AdamW(policy.parameters(), lr=3e-4, betas=(0.9, 0.95), weight_decay=0.01)
        g = torch.Generator().manual_seed(0)
        held = torch.arange(n_train, len(demos))[:256]
        hb = pre(demos.batch(held))
        steps, t0 = 0, time.perf_counter()
        policy.train()
        while time.perf_counter() - t0 < seconds:
            idx = torch.randint(0, n_train, (batch_size,), generator=g)
            batch = pre(demos.batch(idx, shift_px=4, generator=g))
            noise, t = sample_flow_noise_time(policy, batch_size, generator=g)
            for grp in opt.param_groups:
                grp["lr"] = 3e-4 * min(1.0, (steps + 1) / 50)
            loss = per_sample_flow_matching_loss(policy, batch, noise, t).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            opt.step()
            steps += 1
        train_s = time.perf_counter() - t0
        policy.eval()
        with torch.no_grad():
            gn = torch.Generator().manual_seed(1)
            noise = torch.randn(len(held), 10, policy.config.max_action_dim, generator=gn)
            pred = policy.predict_action_chunk(hb, noise=noise)
            valid = ~hb["action_is_pad"]
            err = ((pred[..., :2] - hb["action"][..., :2]) ** 2).mean(-1)  # x, y: the image-dependent dims
            mse = float((err * valid).sum() / valid.sum())
            nf, tf = sample_flow_noise_time(policy, len(held), generator=torch.Generator().manual_seed(2))
            held_fm = float(per_sample_flow_matching_loss(policy, hb, nf, tf).mean())
        row = {"size": size + (" (images blanked)" if blind else ""), "params": policy.num_parameters()["total"], "train_s": round(train_s), "steps": steps,
               "steps_per_s": steps / train_s, "heldout_xy_action_mse": mse, "heldout_flow_loss": held_fm}
        print(json.dumps(row), file=sys.stderr)
        results.append(row)
    if out_json:
        out_json.write_text(json.dumps(results, indent=2))
    return results


# ----------------------------------------------------------------------------- evaluation queries
def query_throughput(size: str, batches, resolution: int, repeats: int) -> list[dict]:
    """Queries/s of batched evaluation queries at each batch size (and of ``select_chunk``)."""
    import numpy as np

    torch.set_num_threads(1)
    from robustvla.eval.lockstep import BatchedRunner
    from robustvla.policies import load_policy
    from robustvla.policies.fake_data import make_fake_dataset
    from robustvla.robust.data import InMemoryDemos
    from robustvla.robust.trainer import TrainArgs, build_policy

    with tempfile.TemporaryDirectory() as tmp:
        demos = InMemoryDemos(make_fake_dataset(Path(tmp) / "fake", episodes=2, length=12, resolution=resolution), chunk_size=10, resolution=resolution)
        torch.manual_seed(0)
        for part in build_policy(TrainArgs(dataset="-", size=size), demos):
            part.save_pretrained(Path(tmp) / "pretrained_model")
        runner = load_policy(Path(tmp) / "pretrained_model")
    rng = np.random.default_rng(0)
    obs = [{"pixels": {c: rng.integers(0, 256, (resolution, resolution, 3), dtype=np.uint8) for c in ("image", "image2")},
            "agent_pos": rng.normal(size=8).astype(np.float32), "task": "put the cream cheese in the bowl"} for _ in range(max(batches))]

    def timed(fn) -> float:
        for _ in range(3):
            fn()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    rows = [{"path": "select_chunk", "batch": 1, "s": timed(lambda: runner.select_chunk(obs[0]))}]
    for b in batches:
        batched = BatchedRunner(runner, b)
        for slot in range(b):
            batched.reset_episode(slot, slot)
        rows.append({"path": "BatchedRunner", "batch": b, "s": timed(lambda: batched.select_chunks(dict(enumerate(obs[:b]))))})
    for r in rows:
        r["queries_per_s"] = r["batch"] / r["s"]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", nargs="*", default=["tiny", "small"])
    ap.add_argument("--batches", nargs="*", type=int, default=[8, 32])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--one", nargs=2, metavar=("SIZE", "BATCH"), help=argparse.SUPPRESS)
    ap.add_argument("--vision-probe", action="store_true")
    ap.add_argument("--probe-seconds", type=float, default=150)
    ap.add_argument("--probe-episodes", type=int, default=120)
    ap.add_argument("--probe-length", type=int, default=20)
    ap.add_argument("--probe-batch", type=int, default=64)
    ap.add_argument("--queries", action="store_true")
    ap.add_argument("--query-size", default="small")
    ap.add_argument("--query-batches", nargs="*", type=int, default=[1, 4, 8])
    ap.add_argument("--query-resolution", type=int, default=128)
    args = ap.parse_args()
    if args.queries:
        rows = query_throughput(args.query_size, args.query_batches, args.query_resolution, args.repeats)
        ref = rows[1]["queries_per_s"]
        print(f"Evaluation queries, pi0 {args.query_size}, {args.query_resolution} px observations, one torch thread; median of {args.repeats}\n")
        print(f"| path | batch | ms per call | queries/s | x batch {rows[1]['batch']} |")
        print("|---|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r['path']} | {r['batch']} | {1000 * r['s']:.1f} | {r['queries_per_s']:.1f} | {r['queries_per_s'] / ref:.2f} |")
        return
    if args.one:
        print(json.dumps(measure_one(args.one[0], int(args.one[1]), args.repeats)))
        return
    if args.vision_probe:
        rows = vision_probe(args.probe_seconds, args.probe_episodes, args.probe_length, args.probe_batch)
        print("| vision | params | train s | steps | steps/s | held-out x,y action MSE (normalised) | held-out flow loss |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r['size']} | {r['params']:,} | {r['train_s']} | {r['steps']} | {r['steps_per_s']:.2f} | {r['heldout_xy_action_mse']:.3f} | {r['heldout_flow_loss']:.3f} |")
        return
    print_table(run_table(args.sizes, args.batches, args.repeats))


if __name__ == "__main__":
    main()
