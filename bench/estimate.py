"""The noise estimate against the known noise (docs/design.md §8).

    python bench/estimate.py

Every shared clean model, every noise family of the quality matrix (bench/auto_params.py
FAMILIES, outlier amplitudes 1 and 3 in turn), seed 21; plus the literature's noisy inputs and
the real scans, whose noise is not known. For outliers the target is the distinguishable part,
``ratio · (1 − 3σ/amplitude)``: an impulse within 3σ of zero is Gaussian-sized. Writes
bench/results/estimate.{md,json}.
"""

from __future__ import annotations

import time

import numpy as np

import warpframe as wf
from warpframe.estimate import AUTO_RULE, NoiseEstimate
from auto_params import FAMILIES, noisy_input
from common import MESHES, load_mesh, md_table, model_name, write_json, write_report

SEED = 21
AMPLITUDES = (1.0, 3.0)


def synthetic_rows():
    rows = []
    for path in sorted((MESHES / "clean").glob("*.ply")):
        rel = f"clean/{path.name}"
        V, F = load_mesh(rel)
        for i, fam in enumerate(FAMILIES):
            amp = AMPLITUDES[i % 2]
            X = noisy_input(V, F, fam, SEED, amp)
            t = time.perf_counter()
            e = wf.estimate_noise(X, F)
            rows.append({"model": model_name(rel), "n": len(V), "direction": fam[0], "true_sigma": fam[1],
                         "true_ratio": fam[2], "amplitude": amp if fam[2] else 0.0, "seconds": time.perf_counter() - t,
                         **e.as_dict()})
    return rows


def family_table(rows):
    out = []
    for fam in FAMILIES:
        sel = [r for r in rows if (r["direction"], r["true_sigma"], r["true_ratio"]) == fam]
        d, s, p = fam
        sig = np.array([r["sigma"] for r in sel])
        tan = np.array([r["tangential"] for r in sel])
        target = np.array([p * max(0.0, 1.0 - 3.0 * s / r["amplitude"]) if p else 0.0 for r in sel])
        ratio = np.array([r["outlier_ratio"] for r in sel])
        share = np.array([r["tangential_share"] for r in sel])
        iso = np.array([r["isolated_outliers"] for r in sel])
        across = np.array([r["outlier_tangent"] for r in sel])
        free = sum(AUTO_RULE.parameters(NoiseEstimate.from_dict(r))["displacement"] == "free" for r in sel)
        out.append((f"{d} σ={s:g} r={p:g}", len(sel), f"{np.median(sig):.3f} [{sig.min():.3f}, {sig.max():.3f}]",
                    f"{s if d == 'isotropic' else 0:g}", f"{np.median(tan):.3f} [{tan.min():.3f}, {tan.max():.3f}]",
                    f"{np.median(share):.2f}", f"{np.mean(target):.3f}",
                    f"{np.median(ratio):.3f} [{ratio.min():.3f}, {ratio.max():.3f}]", f"{np.median(iso):.3f}",
                    f"{np.median(across):.2f} [{across.min():.2f}, {across.max():.2f}]", free))
    return out


def unknown_rows():
    rows = []
    for path in sorted((MESHES / "pairs").glob("*/noisy_*.ply")) + sorted((MESHES / "real").glob("*.ply")):
        rel = str(path.relative_to(MESHES))
        V, F = load_mesh(rel)
        e = wf.estimate_noise(V, F)
        rows.append({"input": rel, "n": len(V), **e.as_dict()})
    return rows


def main():
    rows = synthetic_rows()
    clean = []
    for path in sorted((MESHES / "clean").glob("*.ply")):
        V, F = load_mesh(f"clean/{path.name}")
        e = wf.estimate_noise(V, F)
        clean.append((path.stem, len(V), f"{e.sigma:.3f}", f"{e.tangential:.3f}", f"{e.outlier_ratio:.3f}"))
    other = unknown_rows()
    write_json("estimate.json", {"synthetic": rows, "inputs": other})
    per_s = np.median([r["seconds"] / r["n"] * 1e6 for r in rows])
    md = [f"Seed {SEED}; outlier amplitudes {AMPLITUDES} in turn over the families; levels in mean edge lengths of "
          "the clean model. Each cell: the median over the 12 shared clean models, [min, max]. Outlier target: "
          "ratio · (1 − 3σ/amplitude), the impulses larger than 3σ.", "",
          md_table(["family", "models", "σ̂ along the normal", "true tangential σ", "tangential σ̂", "tangential share",
                    "outlier target", "outlier ratio estimate", "isolated outliers", "their offset across / along",
                    "free displacement chosen"], family_table(rows)), "",
          "## The clean models (the estimate's floor)", "",
          md_table(["model", "n", "σ̂", "tangential σ̂", "outlier ratio"], clean), "",
          "## Inputs of unknown noise: the literature's pairs and the real scans", "",
          md_table(["input", "n", "σ̂", "tangential σ̂", "share", "outlier ratio", "amplitude"],
                   [(r["input"], r["n"], f"{r['sigma']:.3f}", f"{r['tangential']:.3f}",
                     f"{r['tangential_share']:.2f}", f"{r['outlier_ratio']:.3f}", f"{r['outlier_amplitude']:.2f}")
                    for r in other]), "",
          f"Cost: {per_s:.1f} µs per vertex (median), on the host."]
    write_report("estimate.md", "The noise estimate against the known noise", md)


if __name__ == "__main__":
    main()
