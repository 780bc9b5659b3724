"""Choose the default (odd_weight, lam, nu) by measurement on the shared meshes (not from the paper).

For each model and impulse ratio, add the quality protocol's mixed noise (Gaussian σ = 0.2 mean
edge lengths, impulses uniform in ±1 edge along the normal), denoise on an (ω, lam, nu) grid and
record SNR and θ. The default is, among the grid points that lower θ on every cell and whose
mean SNR gain is within 0.5 dB of the best such point, the one with the largest mean θ
reduction: near-best SNR first, then the best-kept features. Writes
bench/results/defaults.{md,json}.

    python bench/defaults.py [--quick]
    python bench/defaults.py --report-only     # re-derive the table from defaults.json
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

import warpframe as wf
from common import load_mesh, machine_line, md_table, mixed_noise, write_json, RESULTS

MODELS = ["pairs/fandisk/original.ply", "pairs/twelve/original.ply", "pairs/sharp_sphere/original.ply",
          "clean/bunny_small_3k.ply", "pairs/nicolo/original.ply", "clean/rockerarm_10k.ply"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--fidelity", default="l1+l2")
    ap.add_argument("--report-only", action="store_true", help="re-derive the report from the saved JSON")
    args = ap.parse_args()
    lams = [11.0, 30.0, 100.0] if not args.quick else [11.0, 100.0]
    nus = [1.0, 2.0, 3.0, 4.0, 6.0] if not args.quick else [2.0, 4.0]
    odds = [0.0, 0.25, 0.5, 1.0] if not args.quick else [0.0, 1.0]
    ratios = [0.1, 0.2, 0.4] if not args.quick else [0.2]
    models = MODELS if not args.quick else MODELS[:2]
    rows = []
    t0 = time.time()
    suffix = "" if args.fidelity == "l1+l2" else "_" + args.fidelity.replace("+", "")
    if args.report_only:
        import json

        rows = json.loads((RESULTS / f"defaults{suffix}.json").read_text())
        models = sorted({x["model"] for x in rows}, key=MODELS.index)
        ratios = sorted({x["ratio"] for x in rows})
        lams = sorted({x["lam"] for x in rows})
        nus = sorted({x["nu"] for x in rows})
        odds = sorted({x["odd_weight"] for x in rows})
        report(rows, models, ratios, odds, lams, nus, args.fidelity, suffix)
        return
    for rel in models:
        V, F = load_mesh(rel)
        for r in ratios:
            noisy = mixed_noise(V, F, r, seed=1)
            s0, th0 = wf.snr(noisy, V), wf.normal_error(noisy, F, V)
            for w, lam, nu in itertools.product(odds, lams, nus):
                res = wf.denoise(noisy, F, lam=lam, nu=nu, odd_weight=w, fidelity=args.fidelity)
                rows.append({"model": rel, "ratio": r, "odd_weight": w, "lam": lam, "nu": nu, "snr0": s0, "theta0": th0,
                             "snr": wf.snr(res.vertices, V), "theta": wf.normal_error(res.vertices, F, V),
                             "outer": res.outer_iterations, "seconds": res.seconds})
            print(f"{rel} r={r}: done ({time.time() - t0:.0f}s)", flush=True)
    write_json(f"defaults{suffix}.json", rows)
    report(rows, models, ratios, odds, lams, nus, args.fidelity, suffix)


def report(rows, models, ratios, odds, lams, nus, fidelity, suffix):
    table, stats = [], []
    for w, lam, nu in itertools.product(odds, lams, nus):
        sel = [x for x in rows if x.get("odd_weight", 1.0) == w and x["lam"] == lam and x["nu"] == nu]
        gain = np.mean([x["snr"] - x["snr0"] for x in sel])
        dth = np.mean([x["theta"] - x["theta0"] for x in sel])
        worst_th = max(x["theta"] - x["theta0"] for x in sel)
        table.append((w, lam, nu, f"{gain:+.2f}", f"{dth:+.2f}", f"{worst_th:+.2f}"))
        stats.append((w, lam, nu, gain, dth, worst_th))
    ok = [x for x in stats if x[5] < 0]
    top = max(x[3] for x in ok) if ok else None
    near = [x for x in ok if x[3] >= top - 0.5] if ok else []
    best = min(near, key=lambda x: x[4]) if near else None
    args_fidelity = fidelity
    md = [f"# Default parameters ({args_fidelity})", "", f"Machine: {machine_line()}", "",
          f"Models: {', '.join(models)}; impulse ratios {ratios}; Gaussian σ = 0.2 edges, impulses ±1 edge; seed 1.", "",
          md_table(["odd_weight", "lam", "nu", "mean SNR gain (dB)", "mean Δθ (°)", "worst Δθ (°)"], table), ""]
    md.append("Rule: among points that lower θ on every cell and whose mean SNR gain is within 0.5 dB of the best "
              "such point, take the largest mean θ reduction.")
    if best:
        md.append(f"Chosen: odd_weight = {best[0]}, lam = {best[1]}, nu = {best[2]} (mean SNR gain {best[3]:+.2f} dB, "
                  f"mean Δθ {best[4]:+.2f}°).")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"defaults{suffix}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
