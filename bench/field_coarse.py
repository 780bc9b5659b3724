"""Functions on coarse meshes: the least count of isolated outliers for the outlier branch
(`estimate.FieldRule.min_isolated`).

    python bench/field_coarse.py            # solve the cells, fit the count, write the report
    python bench/field_coarse.py --from-json

`FIELD_RULE` was fitted on meshes of 10k vertices (bench/field_params.py), where the fraction of
isolated outliers alone tells impulses from the values along a jump. On a coarse mesh a few of
those values stand alone and their fraction passes the threshold: the outlier branch then trusts
the data so little (λ = 0.001 in units of σ̂) that a piecewise-constant function loses its shape.
This script solves each cell with both branches' parameters and fits the least count of
isolated outliers that the outlier branch needs, on a training split of coarse meshes, and
reports it on another:

- training: icospheres of 162 and 642 vertices and a 21 × 21 grid (open), the training
  functions of bench/field_params.py ("smooth", "cartoon", "vector"), seed 0;
- report: an icosphere of 2562 vertices, a torus of about 1000 and a 41 × 41 grid, all five
  functions, seed 1.

Noise as in bench/field_params.py (Gaussian σ ∈ {0, 0.01, 0.03, 0.1} of the range, 0/10/30 %
random-valued impulses, every pair but the clean one). Fit: the count of the best mean SNR gain
over the training cells, a tie to the smaller count. Writes bench/results/field_coarse.{json,md}.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys

import numpy as np

import warpframe as wf
from common import RESULTS, machine_line, md_table, torus_of_size, write_json, write_report
from field_params import RATIOS, REPORT_FUNCTIONS, SIGMAS, TRAIN_FUNCTIONS, add_noise, functions, snr
from warpframe.estimate import FIELD_RULE, estimate_field_noise
from warpframe.meshes import icosphere, tri_grid

COUNTS = (0, 4, 8, 12, 16, 24, 32)
SPLITS = {
    "train": (0, TRAIN_FUNCTIONS, (("icosphere 162", lambda: icosphere(2)), ("icosphere 642", lambda: icosphere(3)),
                                   ("grid 21 × 21", lambda: tri_grid(20, 20)))),
    "report": (1, REPORT_FUNCTIONS, (("icosphere 2562", lambda: icosphere(4)), ("torus 1k", lambda: torus_of_size(1000)),
                                     ("grid 41 × 41", lambda: tri_grid(40, 40)))),
}


def collect() -> list[dict]:
    """Every cell: its estimate, the noisy SNR and the SNR of each branch's (λ, ν)."""
    out = []
    for split, (seed, names, meshes) in SPLITS.items():
        for mesh, make in meshes:
            V, F = make()
            dn = wf.Denoiser(F, len(V))
            fs = functions(np.asarray(V, dtype=np.float64))
            for name, (sigma, ratio) in itertools.product(names, itertools.product(SIGMAS, RATIOS)):
                if not (sigma or ratio):
                    continue
                noisy = add_noise(fs[name], sigma, ratio, seed)
                est = estimate_field_noise(noisy, topology=dn.topology).as_dict()
                rec = {"split": split, "mesh": mesh, "function": name, "sigma": sigma, "ratio": ratio,
                       "estimate": est, "noisy": snr(noisy, fs[name])}
                for branch, on in (("inliers", False), ("outliers", True)):
                    rule = dataclasses.replace(FIELD_RULE, isolated_outliers=-1.0 if on else np.inf, min_isolated=0)
                    r = dn.denoise_field(noisy, **rule.parameters(wf.FieldNoiseEstimate.from_dict(est)))
                    rec[branch] = snr(r.vertices, fs[name])
                out.append(rec)
                print(split, mesh, name, sigma, ratio, f"isolated {est['isolated_count']}: noisy {rec['noisy']:.2f} "
                      f"inliers {rec['inliers']:.2f} outliers {rec['outliers']:.2f}", flush=True)
    return out


def chosen(rec: dict, count: int) -> float:
    """The SNR of the rule with the least count ``count`` on ``rec``."""
    rule = dataclasses.replace(FIELD_RULE, min_isolated=count)
    return rec["outliers"] if rule.has_outliers(rec["estimate"]) else rec["inliers"]


def summary(recs: list[dict], count: int) -> dict:
    got = [chosen(r, count) for r in recs]
    return {"gain": float(np.mean([g - r["noisy"] for g, r in zip(got, recs)])),
            "worse": int(sum(g < r["noisy"] for g, r in zip(got, recs)))}


def fit(recs: list[dict]) -> int:
    """The least count of the best mean training gain, a tie to the smaller."""
    train = [r for r in recs if r["split"] == "train"]
    return max(COUNTS, key=lambda k: (round(summary(train, k)["gain"], 9), -k))


def report(recs: list[dict]) -> None:
    train = [r for r in recs if r["split"] == "train"]
    test = [r for r in recs if r["split"] == "report"]
    fits = {k: summary(train, k) for k in COUNTS}
    reports = {k: summary(test, k) for k in COUNTS}
    best = fit(recs)
    rows = [[k, f"{fits[k]['gain']:+.2f}", fits[k]["worse"], f"{reports[k]['gain']:+.2f}", reports[k]["worse"]]
            for k in COUNTS]
    oracle = {s: float(np.mean([max(r["inliers"], r["outliers"]) - r["noisy"] for r in sel]))
              for s, sel in (("train", train), ("report", test))}
    lost = [[r["split"], r["mesh"], r["function"], r["sigma"], r["ratio"], r["estimate"]["isolated_count"],
             f"{r['noisy']:.2f}", f"{chosen(r, FIELD_RULE.min_isolated):.2f}", f"{r['inliers']:.2f}",
             f"{r['outliers']:.2f}"] for r in recs if chosen(r, FIELD_RULE.min_isolated) < r["noisy"]]
    lines = [
        machine_line(), "", __doc__.split("\n\n", 2)[2].strip(), "",
        f"Cells: {len(train)} training, {len(test)} report. **Fitted:** at least {best} isolated outliers "
        f"(shipped: `FIELD_RULE.min_isolated` = {FIELD_RULE.min_isolated}). The better branch of each cell "
        f"(an oracle no rule can beat) gains {oracle['train']:+.2f} dB on the training cells and "
        f"{oracle['report']:+.2f} on the report cells.", "",
        "Mean SNR gain over the noisy input (dB) and the cells below it, per least count:", "",
        md_table(["least count", "training gain", "training worse", "report gain", "report worse"], rows), "",
        "Cells below their noisy input with the shipped count (SNR dB): the rule, and each branch. What is left "
        "is the 162-vertex sphere, where neither branch keeps the input's SNR on most cells, and the inlier "
        "branch's ν = 8 on a piecewise-constant function a few edges across its regions: ν in units of σ̂ does "
        "not see how few vertices a region has.", "",
        md_table(["split", "mesh", "function", "σ", "impulses", "isolated", "noisy", "rule", "inliers",
                  "outliers"], lost),
    ]
    write_report("field_coarse.md", "Functions on coarse meshes: the least count of isolated outliers", lines)
    print("\n".join(lines))


def main():
    recs = json.loads((RESULTS / "field_coarse.json").read_text())["cells"] if "--from-json" in sys.argv else collect()
    write_json("field_coarse.json", {"fitted": fit(recs), "cells": recs})
    report(recs)


if __name__ == "__main__":
    main()
