"""Choose the default (odd_weight, lam, nu, polish, sharpness, displacement) by measurement on the shared meshes (not from the paper).

For each model and impulse ratio, add the quality protocol's mixed noise (Gaussian σ = 0.2 mean
edge lengths, impulses uniform in ±1 edge along the normal), denoise on an (ω, lam, nu) grid, apply
the refine stages (Taubin polish with its sharpness, normal-only displacement) to each minimiser, and record SNR and θ. The default is, among the grid points that lower θ on every cell and whose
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
from warpframe.refine import refine
from common import RESULTS, load_mesh, md_table, mixed_noise, write_json, write_report

MODELS = ["pairs/fandisk/original.ply", "pairs/twelve/original.ply", "pairs/sharp_sphere/original.ply",
          "clean/bunny_small_3k.ply", "pairs/nicolo/original.ply", "clean/rockerarm_10k.ply"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--fidelity", default="l1+l2")
    ap.add_argument("--report-only", action="store_true", help="re-derive the report from the saved JSON")
    args = ap.parse_args()
    lams = [11.0, 30.0, 100.0] if not args.quick else [11.0, 100.0]
    nus = [2.0, 4.0, 6.0] if not args.quick else [2.0, 4.0]
    odds = [0.0, 1.0]
    polishes = [0, 4, 8]
    sharps = [0.0, 2.0, 8.0, 16.0]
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
        polishes = sorted({x["polish"] for x in rows})
        sharps = sorted({x["sharpness"] for x in rows})
        report(rows, models, ratios, odds, lams, nus, polishes, sharps, args.fidelity, suffix)
        return
    for rel in models:
        V, F = load_mesh(rel)
        dn = wf.Denoiser(F, len(V))  # the mesh's tables and operator norm, built once for the grid
        topo = dn.topology
        for r in ratios:
            noisy = mixed_noise(V, F, r, seed=1)
            s0, th0 = wf.snr(noisy, V), wf.normal_error(noisy, F, V)
            for w, lam, nu in itertools.product(odds, lams, nus):
                res = dn.denoise(noisy, lam=lam, nu=nu, odd_weight=w, fidelity=args.fidelity, polish=0,
                                 displacement="free", unfold=False)
                for p, sh, disp in itertools.product(polishes, sharps, ("free", "normal")):
                    if p == 0 and sh != sharps[0]:
                        continue  # sharpness only weighs the polish
                    out = refine(noisy, res.vertices, topo, polish=p, sharpness=sh, displacement=disp)
                    rows.append({"model": rel, "ratio": r, "odd_weight": w, "lam": lam, "nu": nu, "polish": p,
                                 "sharpness": sh, "displacement": disp, "snr0": s0, "theta0": th0,
                                 "snr": wf.snr(out, V), "theta": wf.normal_error(out, F, V),
                                 "outer": res.outer_iterations, "seconds": res.seconds})
            print(f"{rel} r={r}: done ({time.time() - t0:.0f}s)", flush=True)
    write_json(f"defaults{suffix}.json", rows)
    report(rows, models, ratios, odds, lams, nus, polishes, sharps, args.fidelity, suffix)


def report(rows, models, ratios, odds, lams, nus, polishes, sharps, fidelity, suffix):
    table, stats = [], []
    for w, lam, nu, p, sh, disp in itertools.product(odds, lams, nus, polishes, sharps, ("free", "normal")):
        sel = [x for x in rows if x["odd_weight"] == w and x["lam"] == lam and x["nu"] == nu and x["polish"] == p
               and x["sharpness"] == sh and x["displacement"] == disp]
        if not sel:
            continue
        gain = np.mean([x["snr"] - x["snr0"] for x in sel])
        dth = np.mean([x["theta"] - x["theta0"] for x in sel])
        worst_th = max(x["theta"] - x["theta0"] for x in sel)
        worst_snr = min(x["snr"] - x["snr0"] for x in sel)
        stats.append((w, lam, nu, p, sh, disp, gain, dth, worst_th, worst_snr))
    K = 6  # the setting's fields in a stats tuple
    ok = [x for x in stats if x[K + 2] < 0]
    top = max(x[K] for x in ok) if ok else None
    near = [x for x in ok if x[K] >= top - 0.5] if ok else []
    best = min(near, key=lambda x: x[K + 1]) if near else None
    # the table: the 25 points of best mean SNR gain, the 10 of best mean θ, each ω's best, the
    # best without polish, and the paper's setting
    shown = sorted(stats, key=lambda x: -x[K])[:25] + sorted(stats, key=lambda x: x[K + 1])[:10]
    for w in odds:
        shown.append(max((x for x in stats if x[0] == w), key=lambda x: x[K]))
    shown.append(max((x for x in stats if x[3] == 0), key=lambda x: x[K]))
    shown += [x for x in stats if x[:K] == (1.0, 11.0, 2.0, 0, sharps[0], "free")]
    seen = set()
    for x in shown:
        if x[:K] not in seen:
            seen.add(x[:K])
            mark = " **(chosen)**" if best and x[:K] == best[:K] else ""
            table.append((*x[:5], x[5] + mark, *(f"{v:+.2f}" for v in x[K:])))
    md = [f"Models: {', '.join(models)}; impulse ratios {ratios}; Gaussian σ = 0.2 edges, impulses ±1 edge; seed 1.", "",
          f"Grid: odd_weight {odds}, lam {lams}, nu {nus}, polish {polishes}, sharpness {sharps}, displacement free/normal "
          f"({len(stats)} points; all of them in defaults{suffix}.json).", "",
          md_table(["odd_weight", "lam", "nu", "polish", "sharpness", "displacement", "mean SNR gain (dB)", "mean Δθ (°)",
                    "worst Δθ (°)", "worst SNR gain (dB)"], table), ""]
    md.append("Rule: among points that lower θ on every cell and whose mean SNR gain is within 0.5 dB of the best "
              "such point, take the largest mean θ reduction.")
    if best:
        md.append(f"Chosen: odd_weight = {best[0]}, lam = {best[1]}, nu = {best[2]}, polish = {best[3]}, "
                  f"sharpness = {best[4]}, displacement = {best[5]} (mean SNR gain {best[K]:+.2f} dB, "
                  f"mean Δθ {best[K + 1]:+.2f}°).")
    write_report(f"defaults{suffix}.md", f"Default parameters ({fidelity})", md)


if __name__ == "__main__":
    main()
