"""The output distribution of each image perturbation, for two checkouts of the code.

Draws ``--seeds`` episodes of each of the 6 observation perturbations on one fixed frame
(a rendered LIBERO agent-view frame, ``benchmarks/frames/``), with the code of two
checkouts, and compares them: the distribution of the pixel difference to the clean
frame, the drawn parameters (angle, shift, color factors, dead-pixel rate, noise spread),
on the uint8 path (episodes) and on the batched torch path (training). Writes a figure
(before/after histograms) and a markdown table with two-sample Kolmogorov-Smirnov
p-values, the largest CDF gap and, since seeded draws should agree, how many outputs are
identical and the largest absolute pixel difference.

Run from the repository root::

    .venv/bin/python benchmarks/perturbation_stats.py --old-root OLD_CHECKOUT \\
        [--old-python OLD_CHECKOUT/.venv/bin/python] [--seeds 200] [--out reports/cpu]

Each checkout draws in its own process (``draw`` sub-command, importing ``robustvla``
from ``--root``), so the two versions never share an interpreter.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FRAME = HERE / "frames" / "libero_spatial_t0_agentview128.npy"
NAMES = ("observation/gaussian", "observation/dead_pixel", "observation/motion_blur",
         "observation/color_jitter", "observation/rotation", "observation/shift")
TORCH_SAMPLES = 50  # torch-path outputs kept whole (float32) for the pixel comparison


def _scalar_params(name: str, params: dict) -> dict[str, float]:
    """The drawn parameters of one uint8-path draw, as numbers."""
    if name == "observation/gaussian":
        return {"noise std": float(np.std(params["noise"]))}
    if name == "observation/dead_pixel":
        return {"dead rate": float(np.mean(params["mask"])),
                "white share": float(np.mean(params["white"][params["mask"]]))}
    return {k: float(v) for k, v in params.items() if np.ndim(v) == 0}


def _torch_scalar_params(name: str, params: dict) -> dict[str, np.ndarray]:
    import torch

    if name == "observation/gaussian":
        return {"noise std": (params["noise"] * 255).flatten(1).std(1).numpy()}
    if name == "observation/dead_pixel":
        mask, white = params["mask"].flatten(1), params["white"].flatten(1)
        return {"dead rate": mask.float().mean(1).numpy(),
                "white share": ((mask & white).float().sum(1) / mask.float().sum(1)).numpy()}
    return {k: torch.as_tensor(v).double().numpy() for k, v in params.items()}


def draw(root: str, seeds: int, out: str) -> None:
    """Draw with the ``robustvla`` found under ``root``; save outputs and parameters."""
    sys.path.insert(0, root)
    import torch

    from robustvla import perturbations as P

    if not Path(P.__file__).resolve().is_relative_to(Path(root).resolve()):
        raise SystemExit(f"imported {P.__file__}, not the code under {root}")
    torch.set_num_threads(1)  # as evaluation workers run; numpy's old path is one thread too
    frame = np.load(FRAME)
    x = torch.tensor(frame).permute(2, 0, 1)[None].float().div(255.0)
    data: dict[str, np.ndarray] = {}
    meta: dict[str, dict] = {}
    for name in NAMES:
        p = P.make(name)
        p.reset(0)(frame)  # warm-up: lazy imports and first-call allocations are not timed
        p.torch(x, generator=torch.Generator().manual_seed(0))
        outs, params, t0 = [], [], time.perf_counter()
        for seed in range(seeds):
            p.reset(seed)
            drawn = p.sample_params(0, frame.shape, "agentview")
            outs.append(p.apply(frame, drawn))
            params.append(_scalar_params(name, drawn))
        uint8_s = time.perf_counter() - t0
        key = name.split("/")[1]
        data[f"{key}/uint8"] = np.stack(outs)
        for k in params[0]:
            data[f"{key}/param/{k}"] = np.array([d[k] for d in params])
        # batched torch path: one generator, per-sample draws
        g = torch.Generator().manual_seed(0)
        drawn_t = p.sample_params_torch(seeds, *frame.shape[:2], 3, generator=g)
        for k, v in _torch_scalar_params(name, drawn_t).items():
            data[f"{key}/torch_param/{k}"] = v
        batch = x.expand(TORCH_SAMPLES, -1, -1, -1).contiguous()
        t0 = time.perf_counter()
        out_t = p.torch(batch, generator=torch.Generator().manual_seed(1))
        torch_s = time.perf_counter() - t0
        data[f"{key}/torch"] = out_t.permute(0, 2, 3, 1).numpy().astype(np.float32)
        meta[name] = {"uint8_ms_per_frame": 1e3 * uint8_s / seeds,
                      "torch_ms_per_frame": 1e3 * torch_s / TORCH_SAMPLES}
    np.savez_compressed(out, **data)
    Path(out).with_suffix(".json").write_text(json.dumps(meta))


def _ks(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(statistic, p-value) of the two-sample Kolmogorov-Smirnov test; (0, 1) if equal."""
    from scipy.stats import ks_2samp

    if np.array_equal(np.sort(a), np.sort(b)):
        return 0.0, 1.0
    res = ks_2samp(a, b)
    return float(res.statistic), float(res.pvalue)


def _hist_gap(a: np.ndarray, b: np.ndarray, bins: np.ndarray) -> float:
    """Largest gap between the CDFs of two large samples, on fixed bins."""
    ca = np.cumsum(np.histogram(a, bins)[0]) / a.size
    cb = np.cumsum(np.histogram(b, bins)[0]) / b.size
    return float(np.abs(ca - cb).max())


def compare(old: Path, new: Path, out_dir: Path, labels: tuple[str, str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a, b = np.load(old), np.load(new)
    meta_a = json.loads(old.with_suffix(".json").read_text())
    meta_b = json.loads(new.with_suffix(".json").read_text())
    frame = np.load(FRAME).astype(np.int16)
    bins = np.arange(-255.5, 256.5, 1.0)
    fig, axes = plt.subplots(len(NAMES), 3, figsize=(14, 3.0 * len(NAMES)))
    rows = []
    for r, name in enumerate(NAMES):
        key = name.split("/")[1]
        ua, ub = a[f"{key}/uint8"], b[f"{key}/uint8"]
        da, db = ua.astype(np.int16) - frame, ub.astype(np.int16) - frame
        identical = int(sum(np.array_equal(x, y) for x, y in zip(ua, ub, strict=True)))
        max_px = int(np.abs(ua.astype(np.int16) - ub).max())
        changed = float((ua != ub).mean())
        ks_mad = _ks(np.abs(da).mean(axis=(1, 2, 3)), np.abs(db).mean(axis=(1, 2, 3)))
        ax = axes[r, 0]
        ax.hist(da.ravel(), bins, histtype="step", color="C0", label=labels[0], lw=1.5)
        ax.hist(db.ravel(), bins, histtype="step", color="C3", ls="--", label=labels[1], lw=1.2)
        ax.set_yscale("log")
        ax.set_title(f"{name}: uint8 output - clean", fontsize=9)
        ax.legend(fontsize=7)
        # drawn parameters (uint8 path and torch path)
        pkeys = sorted(k.split("/", 2)[2] for k in a.files if k.startswith(f"{key}/param/"))
        param_rows = []
        ax = axes[r, 1]
        for i, pk in enumerate(pkeys):
            pa, pb = a[f"{key}/param/{pk}"], b[f"{key}/param/{pk}"]
            ta, tb = a[f"{key}/torch_param/{pk}"], b[f"{key}/torch_param/{pk}"]
            param_rows.append((pk, _ks(pa, pb), _ks(ta, tb), float(np.abs(pa - pb).max()),
                               float(np.abs(ta - tb).max())))
            edges = np.histogram_bin_edges(np.concatenate([pa, pb, ta, tb]), 20)
            ax.hist(pa, edges, histtype="step", color=f"C{i}", lw=1.5, label=f"{pk} {labels[0]}")
            ax.hist(pb, edges, histtype="step", color=f"C{i}", ls="--", lw=1.2,
                    label=f"{pk} {labels[1]}")
        if pkeys:
            ax.set_title(f"{name}: drawn parameters (uint8 path)", fontsize=9)
            ax.legend(fontsize=6)
        else:
            ax.text(0.5, 0.5, "deterministic: nothing drawn", ha="center", va="center")
            ax.set_axis_off()
        # torch path: pixel difference on the 0..255 scale
        clean = frame.astype(np.float32) / 255.0
        ta, tb = a[f"{key}/torch"], b[f"{key}/torch"]
        tda, tdb = (ta - clean) * 255.0, (tb - clean) * 255.0
        ax = axes[r, 2]
        ax.hist(tda.ravel(), bins, histtype="step", color="C0", label=labels[0], lw=1.5)
        ax.hist(tdb.ravel(), bins, histtype="step", color="C3", ls="--", label=labels[1], lw=1.2)
        ax.set_yscale("log")
        ax.set_title(f"{name}: torch path output - clean (x255)", fontsize=9)
        ax.legend(fontsize=7)
        rows.append({
            "name": name, "identical": identical, "n": len(ua), "max_px": max_px,
            "changed": changed, "cdf_gap": _hist_gap(da, db, bins), "ks_mad": ks_mad,
            "params": param_rows,
            "torch_max": float(np.abs(ta - tb).max() * 255.0),
            "torch_cdf_gap": _hist_gap(tda, tdb, bins),
            "speed": (meta_b[name]["uint8_ms_per_frame"] / meta_a[name]["uint8_ms_per_frame"],
                      meta_b[name]["torch_ms_per_frame"] / meta_a[name]["torch_ms_per_frame"]),
        })
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / "perturbation_stats.png"
    fig.savefig(png, dpi=80)
    md = _markdown(rows, labels, a[f"{NAMES[0].split('/')[1]}/uint8"].shape[0], png.name)
    (out_dir / "perturbation_stats.md").write_text(md)
    print(md)


def _markdown(rows: list[dict], labels: tuple[str, str], seeds: int, png: str) -> str:
    lines = [
        f"# Image perturbations: {labels[0]} against {labels[1]}",
        "",
        f"{seeds} seeds (episode seeds 0..{seeds - 1}, step 0, agentview) of each observation "
        "perturbation at the paper's defaults on one rendered LIBERO frame "
        "(`benchmarks/frames/libero_spatial_t0_agentview128.npy`, 128x128), by "
        f"`benchmarks/perturbation_stats.py`; the torch path draws {seeds} parameter sets and "
        f"{TORCH_SAMPLES} outputs from `torch.Generator().manual_seed(...)`. Figure: `{png}`.",
        "",
        "## uint8 path (episodes)",
        "",
        "| perturbation | identical outputs | max abs pixel diff | pixels changed | max CDF gap, "
        "output - clean | KS p, mean abs diff per seed | drawn parameters: KS p (max abs diff) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        params = "; ".join(f"{k}: p = {u[1]:.3g} ({du:.2g})" for k, u, _, du, _ in r["params"])
        lines.append(f"| {r['name']} | {r['identical']}/{r['n']} | {r['max_px']} | "
                     f"{100 * r['changed']:.4f}% | {r['cdf_gap']:.2g} | {r['ks_mad'][1]:.3g} | "
                     f"{params or 'nothing drawn'} |")
    lines += [
        "",
        "## torch path (training)",
        "",
        "| perturbation | max abs diff (x255) | max CDF gap, output - clean | drawn parameters: "
        "KS p (max abs diff) |",
        "|---|---|---|---|",
    ]
    for r in rows:
        params = "; ".join(f"{k}: p = {t[1]:.3g} ({dt:.2g})" for k, _, t, _, dt in r["params"])
        lines.append(f"| {r['name']} | {r['torch_max']:.2g} | {r['torch_cdf_gap']:.2g} | "
                     f"{params or 'nothing drawn'} |")
    lines += [
        "",
        f"## Time per frame, {labels[1]} / {labels[0]}",
        "",
        "Same machine, same run, one torch thread (as evaluation workers run); on a shared "
        "CPU these ratios are noisy. The uint8 path includes the numpy draws.",
        "",
        "| perturbation | uint8 path | torch path |",
        "|---|---|---|",
    ]
    lines += [f"| {r['name']} | {r['speed'][0]:.2f} | {r['speed'][1]:.2f} |" for r in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd")
    d = sub.add_parser("draw", help="draw with one checkout (used by the comparison)")
    d.add_argument("--root", required=True)
    d.add_argument("--seeds", type=int, default=200)
    d.add_argument("--out", required=True)
    ap.add_argument("--old-root", help="checkout of the code to compare against")
    ap.add_argument("--old-python", default=sys.executable)
    ap.add_argument("--new-root", default=str(HERE.parent))
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--out", default=str(HERE.parent / "reports" / "cpu"))
    ap.add_argument("--labels", nargs=2, default=("before", "after"))
    args = ap.parse_args()
    if args.cmd == "draw":
        draw(args.root, args.seeds, args.out)
        return
    if not args.old_root:
        ap.error("--old-root is required")
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for py, root, tag in ((args.old_python, args.old_root, "old"),
                              (sys.executable, args.new_root, "new")):
            f = Path(tmp) / f"{tag}.npz"
            subprocess.run([py, __file__, "draw", "--root", root, "--seeds", str(args.seeds),
                            "--out", str(f)], check=True, cwd=root)
            files.append(f)
        compare(files[0], files[1], Path(args.out), tuple(args.labels))


if __name__ == "__main__":
    main()
