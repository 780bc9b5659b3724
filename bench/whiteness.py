"""Fit the whiteness guard's threshold (warpframe.estimate.AutoRule.max_residual_correlation).

    python bench/whiteness.py collect   # the training cells at strengths 1, 1/2, 1/4, 1/8
    python bench/whiteness.py fit       # the threshold of the best mean score on them
    python bench/whiteness.py report    # bench/results/whiteness.md from the stored cells

The cells are those of ``auto_params.SPLITS["train"]`` (models, seed, amplitudes, every family
of ``auto_params.FAMILIES``). Each is denoised with the automatic parameters at every strength
the guard can reach, and the SNR, θ and :func:`warpframe.estimate.residual_correlation` of each
result are stored. The guard is then replayed for each candidate threshold (start at strength 1,
halve while the correlation is above it) and scored with ``auto_params.cell_score``, the score
the rule itself was fitted with. Writes bench/results/whiteness_train.json and whiteness.md.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import warpframe as wf
from warpframe.estimate import AUTO_RULE, residual_correlation
from auto_params import FAMILIES, SPLITS, cell_score, split_cells
from common import RESULTS, md_table, model_name, write_json, write_report

STRENGTHS = AUTO_RULE.guard_strengths()
#: the thresholds tried; ∞ is no guard
THRESHOLDS = [float(t) + 0.0 for t in np.round(np.arange(-0.10, 0.101, 0.01), 2)] + [float("inf")]
OUT = "whiteness_train.json"


def collect() -> None:
    rows, t0 = [], time.time()
    for rel, V, F, dn, fam, _, noisy in split_cells("train"):
        cell = {"model": model_name(rel), "family": list(fam), "snr0": wf.snr(noisy, V),
                "theta0": wf.normal_error(noisy, F, V), "runs": []}
        for s in STRENGTHS:
            out = dn.denoise(noisy, strength=s).vertices
            cell["runs"].append([s, wf.snr(out, V), wf.normal_error(out, F, V),
                                 residual_correlation(noisy, out, dn.topology)])
        rows.append(cell)
        print(f"{rel} {fam}: {time.time() - t0:.0f} s", flush=True)
    write_json(OUT, rows)


def guarded(cell, threshold: float):
    """The (strength, SNR, θ, correlation) run that the guard returns at ``threshold``."""
    for run in cell["runs"]:
        if run[3] <= threshold:
            return run
    return cell["runs"][-1]


def scores(cells, threshold: float) -> np.ndarray:
    return np.array([cell_score(c, *guarded(c, threshold)[1:3]) for c in cells])


def fit(cells) -> float:
    """The threshold of the best mean score (the largest of equal ones: the least intervention)."""
    return max(THRESHOLDS, key=lambda t: (round(float(np.mean(scores(cells, t))), 6), t))


def report() -> None:
    cells = json.loads((RESULTS / OUT).read_text())
    best = fit(cells)
    rows = []
    for t in THRESHOLDS:
        sc = scores(cells, t)
        base = scores(cells, float("inf"))
        picked = [guarded(c, t) for c in cells]
        rows.append([f"{t:+.2f}" if np.isfinite(t) else "∞ (no guard)", f"{np.mean(sc):.3f}",
                     sum(p[0] != 1.0 for p in picked), int(np.sum(sc < base - 0.3)), int(np.sum(sc > base + 0.3)),
                     sum(p[1] < c["snr0"] or p[2] > c["theta0"] for p, c in zip(picked, cells))])
    fams = []
    for fam in FAMILIES:
        sel = [c for c in cells if tuple(c["family"]) == tuple(fam)]
        g = [guarded(c, best) for c in sel]
        u = [guarded(c, float("inf")) for c in sel]
        fams.append([f"{fam[0]} σ={fam[1]:g} r={fam[2]:g}", len(sel), sum(x[0] != 1.0 for x in g),
                     f"{np.mean([x[1] for x in u]):.2f} / {np.mean([x[2] for x in u]):.2f}",
                     f"{np.mean([x[1] for x in g]):.2f} / {np.mean([x[2] for x in g]):.2f}"])
    cfg = SPLITS["train"]
    md = [f"Training cells: {len(cells)} ({', '.join(model_name(m) for m in cfg['models'])}; seed {cfg['seed']}, "
          f"every family of auto_params.FAMILIES). Strengths tried by the guard: {STRENGTHS}. Score: "
          "auto_params.cell_score (SNR gain + 10·log10(θ0/θ), losses against the input ×3), mean over the cells.",
          "", f"**Fitted threshold: {best:+.2f}** (warpframe.estimate.AUTO_RULE.max_residual_correlation = "
          f"{AUTO_RULE.max_residual_correlation:+.2f}).", "",
          md_table(["threshold", "mean score", "cells weakened", "cells 0.3 worse than no guard",
                    "cells 0.3 better", "cells worse than the input"], rows), "",
          "## Per family at the fitted threshold (SNR dB / θ°, means)", "",
          md_table(["family", "cells", "weakened", "no guard", "guard"], fams)]
    write_report("whiteness.md", "The whiteness guard's threshold, fitted on the training split", md)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("phase", choices=("collect", "fit", "report"))
    args = ap.parse_args()
    if args.phase == "collect":
        collect()
    elif args.phase == "fit":
        print(f"fitted threshold: {fit(json.loads((RESULTS / OUT).read_text())):+.2f}")
    else:
        report()


if __name__ == "__main__":
    main()
