"""One ``robustvla`` training step against one ``baseline`` step, side by side, cost broken down by term.

    .venv/bin/python benchmarks/robust_step.py                       # tiny + small, batch 8 and 32
    .venv/bin/python benchmarks/robust_step.py --sizes tiny --batches 8 --repeats 3

Timing: per (size, batch) one subprocess (one torch thread) runs full steps (objective forward,
backward, AdamW) of ``baseline``, ``no_in`` (clean + output term) and ``robustvla`` (clean + output +
input term) interleaved, the median of ``--repeats`` after 2 warm-ups, on random inputs with real
instructions (all arms available). Memory: one subprocess per (size, batch, method). The output term's cost is
``no_in - baseline`` (3 action-PGD steps against the cached prefix + the adversarial suffix pass
+ its share of the backward); the input term's is ``robustvla - no_in`` (3 pixel-PGD full passes +
the adversarial full pass + its backward). The PGD sections are also timed on their own. Peak
memory: the process's peak RSS minus its RSS before its first step (activations, grads, optimiser
state). Goal: output term <= 0.5x a baseline step.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import torch

TASKS = ["pick up the black bowl and place it on the plate", "put the cream cheese in the bowl"]


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _setup(size: str, b: int):
    torch.set_num_threads(1)
    from robustvla.policies.pi0.configuration import make_pi0_config
    from robustvla.policies.pi0.modeling import RobustPI0Policy
    from robustvla.policies.text_encoder import get_text_encoder

    torch.manual_seed(0)
    policy = RobustPI0Policy(make_pi0_config(size, chunk_size=10, n_action_steps=5)).train()
    cfg = policy.config
    r = cfg.image_resolution[0]
    g = torch.Generator().manual_seed(0)
    tasks = [TASKS[i % 2] for i in range(b)]
    batch = {"observation.images.image": torch.rand(b, 3, r, r, generator=g), "observation.images.image2": torch.rand(b, 3, r, r, generator=g),
             "observation.state": torch.randn(b, 8, generator=g), "observation.language.embedding": get_text_encoder().encode(tasks),
             "action": torch.randn(b, cfg.chunk_size, 7, generator=g), "action_is_pad": torch.zeros(b, cfg.chunk_size, dtype=torch.bool), "task": tasks}
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-5)
    return policy, batch, opt, g


def _step(policy, batch, opt, method, g, b):
    from robustvla.policies.pi0.flow_matching import sample_flow_noise_time

    noise, t = sample_flow_noise_time(policy, b, generator=g)
    opt.zero_grad(set_to_none=True)
    method.objective(policy, batch, noise, t)["loss"].backward()
    opt.step()


def _timing(size: str, b: int, repeats: int) -> dict:
    """The three methods' steps interleaved in one process (same machine state), medians."""
    from robustvla.robust import robust_methods as rm
    from robustvla.robust.methods import get_method

    policy, batch, opt, g = _setup(size, b)
    sections = {"pgd_out": 0.0, "pgd_in": 0.0}
    orig_a, orig_i = rm.action_pgd, rm.input_pgd

    def timed(fn, key):
        def wrap(*a, **k):
            t0 = time.perf_counter()
            out = fn(*a, **k)
            sections[key] += time.perf_counter() - t0
            return out
        return wrap

    rm.action_pgd, rm.input_pgd = timed(orig_a, "pgd_out"), timed(orig_i, "pgd_in")
    methods = {name: get_method(name) for name in ("baseline", "no_in", "robustvla")}
    times = {name: [] for name in methods}
    pgd_out, pgd_in = [], []
    for i in range(repeats + 2):  # 2 warm-ups (also fill the text-embedding cache)
        for name, m in methods.items():
            sections.update(pgd_out=0.0, pgd_in=0.0)
            t0 = time.perf_counter()
            _step(policy, batch, opt, m, g, b)
            if i >= 2:
                times[name].append(time.perf_counter() - t0)
                if name == "robustvla":
                    pgd_out.append(sections["pgd_out"])
                    pgd_in.append(sections["pgd_in"])
    return {**{f"{k}_s": statistics.median(v) for k, v in times.items()}, "pgd_out_s": statistics.median(pgd_out), "pgd_in_s": statistics.median(pgd_in)}


def _memory(size: str, b: int, method: str) -> dict:
    """Peak RSS over two steps of ``method`` minus the RSS before them (this process alone)."""
    from robustvla.robust.methods import get_method

    policy, batch, opt, g = _setup(size, b)
    m = get_method(method)
    rss0 = _rss_mb()
    for _ in range(2):
        _step(policy, batch, opt, m, g, b)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"peak_mb": max(peak - rss0, 0.0)}


def _sub(*args) -> dict:
    out = subprocess.run([sys.executable, __file__, *map(str, args)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", nargs="+", default=["tiny", "small"])
    ap.add_argument("--batches", nargs="+", type=int, default=[8, 32])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--timing", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--memory", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.timing:
        print(json.dumps(_timing(args.timing[0], int(args.timing[1]), args.repeats)))
        return
    if args.memory:
        print(json.dumps(_memory(args.memory[0], int(args.memory[1]), args.memory[2])))
        return
    rows = []
    for size in args.sizes:
        for b in args.batches:
            tm = _sub("--timing", size, b, "--repeats", args.repeats)
            mem = {m: _sub("--memory", size, b, m)["peak_mb"] for m in ("baseline", "robustvla")}
            base, noin, rob = tm["baseline_s"], tm["no_in_s"], tm["robustvla_s"]
            out_term, in_term = noin - base, rob - noin
            rows.append((size, b, base, out_term, tm["pgd_out_s"], in_term, tm["pgd_in_s"], rob,
                         out_term / base, in_term / base, rob / base, mem["baseline"], mem["robustvla"], mem["robustvla"] / max(mem["baseline"], 1e-9)))
            print(json.dumps({"size": size, "batch": b, **tm, **{f"peak_{k}_mb": v for k, v in mem.items()}}), file=sys.stderr)
    print("| size | batch | baseline step = clean term (s) | out term (s) | of which 3 PGD (s) | in term (s) | of which 3 PGD (s) | robustvla step (s) "
          "| out / baseline | in / baseline | robustvla / baseline | baseline peak (MB) | robustvla peak (MB) | peak ratio |")
    print("|" + "---|" * 14)
    for r in rows:
        print("| {} | {} | {:.3f} | {:.3f} | {:.3f} | {:.3f} | {:.3f} | {:.3f} | {:.2f}x | {:.2f}x | {:.2f}x | {:.0f} | {:.0f} | {:.2f}x |".format(*r))
    print("\nSteps = objective forward + backward + AdamW, medians, the three methods interleaved in one process, one torch thread. "
          "out term = no_in step - baseline step (3 action-PGD steps on the cached prefix + the adversarial suffix pass + its backward); "
          "in term = robustvla step - no_in step (arm + 3 pixel-PGD full passes + the adversarial full pass + its backward). "
          "Peak = peak RSS - RSS before the first step, one process per method.")


if __name__ == "__main__":
    main()
