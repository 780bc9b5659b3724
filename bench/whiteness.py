"""Fit the whiteness guard's two thresholds (warpframe.estimate.AutoRule.max_residual_correlation
and settle_fraction).

    python bench/whiteness.py collect --split train    # every cell at every strength the guard can reach
    python bench/whiteness.py collect --split report
    python bench/whiteness.py fit                      # the pair of the best mean score on the training cells
    python bench/whiteness.py report                   # bench/results/whiteness.md from the stored cells

The cells are those of ``auto_params.SPLITS[split]`` (models, seed, amplitudes, every family of
``auto_params.FAMILIES``). Each is denoised with the automatic parameters at every strength the
guard can reach (``AUTO_RULE.guard_strengths()``), and the SNR, θ and
:func:`warpframe.estimate.residual_correlation` of each result are stored, with the mesh's
:func:`warpframe.estimate.rough_correlation`. The guard is then replayed for each candidate pair
(keep strength 1 when its correlation is at most the first threshold; else halve until the
correlation is at most the settling fraction times the rough correlation, or, where the estimate
found outliers, the first threshold again) and scored with
``auto_params.cell_score``, the score the rule itself was fitted with. The pair is fitted on the
training split only; the report split is scored with it. Writes
bench/results/whiteness_<split>.json and whiteness.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

import warpframe as wf
from warpframe.estimate import AUTO_RULE, rough_correlation
from auto_params import FAMILIES, SPLITS, cell_score, split_cells
from common import RESULTS, md_table, model_name, write_json, write_report

STRENGTHS = AUTO_RULE.guard_strengths()
#: the first thresholds tried; ∞ is no guard
THRESHOLDS = [float(t) + 0.0 for t in np.round(np.arange(-0.06, 0.061, 0.02), 2)] + [float("inf")]
#: the settling fractions tried (0: halve while the correlation is positive)
FRACTIONS = (0.0, 0.25, 0.5, 0.75)


def out_name(split: str) -> str:
    return f"whiteness_{split}.json"


def collect(split: str) -> None:
    rows, t0, rough = [], time.time(), {}
    for rel, V, F, dn, fam, _, noisy in split_cells(split):
        if rel not in rough:
            rough[rel] = rough_correlation(dn.topology)
        results = [dn.denoise(noisy, strength=s) for s in STRENGTHS]  # each with its estimate and correlation
        rows.append({"model": model_name(rel), "family": list(fam), "snr0": wf.snr(noisy, V),
                     "theta0": wf.normal_error(noisy, F, V), "rough": rough[rel],
                     "outliers": bool(AUTO_RULE.has_outliers(results[0].noise["outlier_ratio"])),
                     "runs": [[s, wf.snr(r.vertices, V), wf.normal_error(r.vertices, F, V), r.residual_correlation]
                              for s, r in zip(STRENGTHS, results)]})
        print(f"{rel} {fam}: {time.time() - t0:.0f} s", flush=True)
    write_json(out_name(split), rows)


def guarded(cell, threshold: float, fraction: float):
    """The (strength, SNR, θ, correlation) run that the guard returns for the pair (the rule's
    own ``keep_threshold``, with the pair's constants)."""
    rule = dataclasses.replace(AUTO_RULE, max_residual_correlation=threshold, settle_fraction=fraction)
    for k, run in enumerate(cell["runs"]):
        if run[3] <= rule.keep_threshold(k, cell["outliers"], lambda: cell["rough"]):
            return run
    return cell["runs"][-1]


def scores(cells, threshold: float, fraction: float) -> np.ndarray:
    return np.array([cell_score(c, *guarded(c, threshold, fraction)[1:3]) for c in cells])


def pairs():
    return [(t, f) for t in THRESHOLDS for f in (FRACTIONS if np.isfinite(t) else (0.0,))]


def fit(cells) -> tuple[float, float]:
    """The pair of the best mean score (of equal ones the least intervention: the largest
    first threshold, then the smallest fraction)."""
    return max(pairs(), key=lambda p: (round(float(np.mean(scores(cells, *p))), 6), p[0], -p[1]))


def load(split: str):
    path = RESULTS / out_name(split)
    return json.loads(path.read_text()) if path.exists() else None


def worse(run, cell) -> bool:
    return run[1] < cell["snr0"] or run[2] > cell["theta0"]


def pair_rows(cells, report_cells):
    rows = []
    for t, f in pairs():
        row = [f"{t:+.2f}" if np.isfinite(t) else "∞ (no guard)", f"{f:g}" if np.isfinite(t) else "–"]
        for cs in (cells, report_cells):
            if cs is None:
                row += ["", "", ""]
                continue
            picked = [guarded(c, t, f) for c in cs]
            row += [f"{np.mean(scores(cs, t, f)):.3f}", sum(p[0] != 1.0 for p in picked),
                    sum(worse(p, c) for p, c in zip(picked, cs))]
        rows.append(row)
    return rows


def family_rows(cells, best):
    rows = []
    for fam in FAMILIES:
        sel = [c for c in cells if tuple(c["family"]) == tuple(fam)]
        g = [guarded(c, *best) for c in sel]
        u = [guarded(c, float("inf"), 0.0) for c in sel]
        rows.append([f"{fam[0]} σ={fam[1]:g} r={fam[2]:g}", len(sel), sum(x[0] != 1.0 for x in g),
                     f"{np.mean([x[1] for x in u]):.2f} / {np.mean([x[2] for x in u]):.2f}",
                     f"{np.mean([x[1] for x in g]):.2f} / {np.mean([x[2] for x in g]):.2f}",
                     sum(worse(x, c) for x, c in zip(g, sel))])
    return rows


def report() -> None:
    cells, report_cells = load("train"), load("report")
    best = fit(cells)
    cfg = SPLITS["train"]
    md = [f"Training cells: {len(cells)} ({', '.join(model_name(m) for m in cfg['models'])}; seed {cfg['seed']}, "
          f"every family of auto_params.FAMILIES); report cells: "
          f"{len(report_cells) if report_cells else 0} (auto_params.SPLITS['report']). Strengths the guard can "
          f"reach: {STRENGTHS}. Score: auto_params.cell_score (SNR gain + 10·log10(θ0/θ), losses against the "
          "input ×3), mean over the cells. Rough correlation of each mesh (rough_correlation): "
          + ", ".join(f"{c['model']} {c['rough']:.3f}" for c in {c["model"]: c for c in cells}.values()) + ".",
          "", f"**Fitted on the training cells: first threshold {best[0]:+.2f}, settling fraction {best[1]:g}** "
          f"(warpframe.estimate.AUTO_RULE: {AUTO_RULE.max_residual_correlation:+.2f}, {AUTO_RULE.settle_fraction:g}).",
          "", md_table(["first threshold", "settling fraction", "train: mean score", "train: weakened",
                        "train: worse than the input", "report: mean score", "report: weakened",
                        "report: worse than the input"], pair_rows(cells, report_cells))]
    for name, cs in (("training", cells), ("report", report_cells)):
        if cs:
            md += ["", f"## Per family, {name} cells, at the fitted pair (SNR dB / θ°, means)", "",
                   md_table(["family", "cells", "weakened", "no guard", "guard", "worse than the input"],
                            family_rows(cs, best))]
    write_report("whiteness.md", "The whiteness guard's thresholds, fitted on the training split", md)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("phase", choices=("collect", "fit", "report"))
    ap.add_argument("--split", choices=tuple(SPLITS), default="train", help="collect: the split's cells")
    args = ap.parse_args()
    if args.phase == "collect":
        collect(args.split)
    elif args.phase == "fit":
        t, f = fit(load("train"))
        print(f"fitted: first threshold {t:+.2f}, settling fraction {f:g}")
    else:
        report()


if __name__ == "__main__":
    main()
