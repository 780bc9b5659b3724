"""The whiteness guard's warm, screened repeats against cold, converged ones.

    python bench/guard.py [--split train|report|both] [--models N]

The guard (warpframe.estimate.AutoRule) repeats a denoise at half the strength while the part
removed is not white (above its first threshold at strength 1, then above the settling one).
Before, each repeat was a cold solve to the certified gap ``tol``. Now each repeat starts from
the solve before it (its iterate and dual), and every solve but the last possible one stops at
the gap ``GUARD_SCREEN_TOL``; the one the guard keeps is then finished to ``tol``. This script
runs both on the cells of ``auto_params.SPLITS`` (every family of ``auto_params.FAMILIES``): the
cold guard replayed solve by solve with ``strength`` given, the warm one as ``wf.denoise``'s
default. It reports the W/Wᵀ pairs of each, whether the guard kept the same strength, the
difference in SNR and θ, and how far the screening solves' residual correlations are from the
converged ones (the quantity the guard decides on).
Writes bench/results/guard.{md,json}.
"""

from __future__ import annotations

import argparse

import numpy as np

import warpframe as wf
from warpframe.estimate import AUTO_RULE
from warpframe.solver import GUARD_SCREEN_TOL
from auto_params import split_cells
from common import md_table, model_name, write_json, write_report

CHOSEN = ("lam", "nu", "polish", "displacement")


def cold_guard(dn, noisy) -> dict:
    """The guard as before: a cold solve to ``tol`` per strength, the same stopping rules."""
    pairs, last, runs, kept = 0, None, [], None
    for i, s in enumerate(AUTO_RULE.guard_strengths()):
        r = dn.denoise(noisy, strength=s)
        params = tuple(r.params[k] for k in CHOSEN)
        if params == last:
            break
        pairs, last, kept = pairs + r.operator_applications, params, r
        runs.append((s, r.residual_correlation))
        outliers = bool(AUTO_RULE.has_outliers(r.noise["outlier_ratio"]))  # the same estimate at every strength
        if r.residual_correlation <= AUTO_RULE.keep_threshold(i, outliers, dn._rough_correlation):
            break
    return {"pairs": pairs, "runs": runs, "strength": runs[-1][0], "vertices": kept.vertices}


def screened_correlations(dn, noisy, strengths) -> list[float]:
    """The residual correlation of a solve stopped at GUARD_SCREEN_TOL, per strength (cold)."""
    return [dn.denoise(noisy, strength=s, tol=GUARD_SCREEN_TOL).residual_correlation for s in strengths]


def measure(splits, max_models: int | None) -> list[dict]:
    rows, seen = [], {}
    for split in splits:
        for rel, V, F, dn, fam, _, noisy in split_cells(split):
            seen.setdefault(split, set()).add(rel)
            if max_models is not None and len(seen[split]) > max_models:
                break
            old = cold_guard(dn, noisy)
            new = dn.denoise(noisy)
            screened = screened_correlations(dn, noisy, [s for s, _ in old["runs"]])
            row = {"split": split, "model": model_name(rel), "family": list(fam),
                   "cold_pairs": old["pairs"], "cold_strength": old["strength"],
                   "warm_pairs": new.operator_applications, "warm_strength": new.params["strength"],
                   "warm_solves": new.solves, "converged": bool(new.converged),
                   "snr": [wf.snr(old["vertices"], V), wf.snr(new.vertices, V)],
                   "theta": [wf.normal_error(old["vertices"], F, V), wf.normal_error(new.vertices, F, V)],
                   "corr_gap": max(abs(a - c) for a, (_, c) in zip(screened, old["runs"]))}
            print(row, flush=True)
            rows.append(row)
    return rows


def report(rows) -> list[str]:
    lines = ["Command: `python bench/guard.py --split both`. Backend auto (OpenCL here), float32, automatic "
             f"parameters; screening gap {GUARD_SCREEN_TOL:g}, final gap 1e-4.", ""]
    for split in sorted({r["split"] for r in rows}):
        rs = [r for r in rows if r["split"] == split]
        g = [r for r in rs if r["cold_strength"] < 1.0 or r["warm_strength"] < 1.0]
        same = sum(r["cold_strength"] == r["warm_strength"] for r in rs)
        cp, wp = np.array([r["cold_pairs"] for r in rs]), np.array([r["warm_pairs"] for r in rs])
        lines += [f"## {split} split: {len(rs)} cells, {len(g)} weakened by either guard", "",
                  md_table(["", "cold, converged repeats", "warm, screened repeats"], [
                      ["pairs, most", int(cp.max()), int(wp.max())],
                      ["pairs, total", int(cp.sum()), int(wp.sum())],
                      ["pairs, total over the weakened cells", int(sum(r["cold_pairs"] for r in g)),
                       int(sum(r["warm_pairs"] for r in g))],
                      ["cells over 400 pairs", int((cp > 400).sum()), int((wp > 400).sum())],
                  ]), "",
                  f"Same strength kept in {same} of {len(rs)} cells; every warm result converged: "
                  f"{all(r['converged'] for r in rs)}. Largest change of the residual correlation from a "
                  f"screening solve to the converged one: {max(r['corr_gap'] for r in rs):.4f}.", ""]
        lines += [md_table(["model", "family", "strength cold → warm", "pairs cold → warm", "SNR dB cold → warm",
                            "θ° cold → warm"],
                           [[r["model"], "/".join(str(x) for x in r["family"]),
                             f"{r['cold_strength']:g} → {r['warm_strength']:g}",
                             f"{r['cold_pairs']} → {r['warm_pairs']} ({r['warm_solves']} solves)",
                             f"{r['snr'][0]:.2f} → {r['snr'][1]:.2f}", f"{r['theta'][0]:.2f} → {r['theta'][1]:.2f}"]
                            for r in g]), ""]
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=("train", "report", "both"), default="both")
    ap.add_argument("--models", type=int, default=None, help="at most this many models per split")
    a = ap.parse_args()
    rows = measure(["train", "report"] if a.split == "both" else [a.split], a.models)
    write_json("guard.json", rows)
    write_report("guard.md", "The whiteness guard: warm, screened repeats against cold, converged ones", report(rows))


if __name__ == "__main__":
    main()
