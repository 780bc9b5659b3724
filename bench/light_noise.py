"""Light noise, below the range the automatic rule was fitted on: a stricter first guard test.

    python bench/light_noise.py            # fit on the training split, report on the held-out one
    python bench/light_noise.py --report   # the tables again from bench/results/light_noise.json

``AUTO_RULE`` was fitted on σ ≥ 0.05 edge lengths (``auto_params.FAMILIES``). Below that range
the estimate reads a mesh's own fine detail as noise (σ̂ ≈ 0.03–0.05 on clean-ish organic models
under σ = 0.01–0.02), the first solve removes that detail, and where what it removed still looks
white (a residual correlation at or below ``max_residual_correlation``, 0) the whiteness guard
keeps it: the result is worse than its input (``bench/results/off_model.md``: nicolo and
fertility under σ = 0.02, 3 dB below). Where the estimated σ is below ``AutoRule.light_sigma``,
the estimate finds no outliers and the rule keeps the normal displacement (no tangential noise
to repair: ``AutoRule.light``), the first solve must reach the guard's settling level too, as
every later one must. This script fits ``light_sigma`` with the whole default pipeline
(estimate, whiteness guard, refine stages, normal filtering) run for each candidate:

- training: the models of ``auto_params.SPLITS["train"]``, seed 21;
- held out: the models of ``auto_params.SPLITS["report"]``, seed 22;
- noise: Gaussian along the normals σ ∈ {0.01, 0.02, 0.03, 0.05} and isotropic σ ∈ {0.02, 0.05}
  edge lengths, no outliers (the 0.05 families: the bottom of the fitted range, whose estimates
  a threshold near 0.05 reaches too).

The score of a cell is ``auto_params.cell_score`` (SNR gain plus θ gain in dB, losses against
the input weighted 3 times); the fit keeps the candidate of the best mean training score, a tie
to the smaller threshold. The broad matrix (``bench/matrix.py``) and the noise models outside the
fit (``bench/off_model.py``) check the rest. Writes bench/results/light_noise.{md,json}.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

import warpframe as wf
import warpframe.solver as solver
from auto_params import SPLITS, cell_score
from common import RESULTS, load_mesh, md_table, model_name, write_json, write_report
from warpframe.estimate import AUTO_RULE

FAMILIES = [("normal", 0.01), ("normal", 0.02), ("normal", 0.03), ("normal", 0.05), ("isotropic", 0.02),
            ("isotropic", 0.05)]
SEEDS = {"train": 21, "report": 22}
#: light_sigma candidates (edge lengths); 0: no light regime
CANDIDATES = (0.0, 0.03, 0.04, 0.05, 0.06)


def run_cells(split: str, candidates) -> list[dict]:
    """Every cell of ``split`` denoised with defaults under each candidate threshold."""
    rows = []
    for rel in SPLITS[split]["models"]:
        V, F = load_mesh(rel)
        for d, s in FAMILIES:
            X = wf.add_mixed_noise(V, F, impulse_ratio=0.0, sigma=s, amplitude=0.0, seed=SEEDS[split], direction=d)[0]
            cell = {"split": split, "model": model_name(rel), "direction": d, "sigma": s,
                    "snr0": wf.snr(X, V), "theta0": wf.normal_error(X, F, V), "results": {}}
            for c in candidates:
                solver.AUTO_RULE = dataclasses.replace(AUTO_RULE, light_sigma=c)
                try:
                    res = wf.denoise(X, F)
                finally:
                    solver.AUTO_RULE = AUTO_RULE
                cell["results"][repr(c)] = {"snr": wf.snr(res.vertices, V), "theta": wf.normal_error(res.vertices, F, V),
                                            "sigma_hat": res.noise["sigma"], "strength": res.params["strength"]}
            rows.append(cell)
            print(cell["model"], d, s, {k: f"{v['snr']:.2f}/{v['theta']:.2f}" for k, v in cell["results"].items()},
                  flush=True)
    return rows


def evaluate(cells, key: str) -> dict:
    res = [c["results"][key] for c in cells]
    return {"score": float(np.mean([cell_score(c, r["snr"], r["theta"]) for c, r in zip(cells, res)])),
            "worse": sum(r["snr"] < c["snr0"] or r["theta"] > c["theta0"] for c, r in zip(cells, res)),
            "snr": float(np.mean([r["snr"] for r in res])), "theta": float(np.mean([r["theta"] for r in res]))}


def fit(train: list[dict]) -> float:
    scores = {c: evaluate(train, repr(c))["score"] for c in CANDIDATES}
    best = max(scores.values())
    return next(c for c in CANDIDATES if scores[c] == best)  # in order: a tie keeps the smaller


def _cell(c, r) -> str:
    worse = r["snr"] < c["snr0"] or r["theta"] > c["theta0"]
    return f"{r['snr']:.2f} / {r['theta']:.2f} ({r['strength']:g})" + (" **worse**" if worse else "")


def report(d: dict) -> None:
    train, held, chosen = d["train"], d["report"], d["chosen"]
    off, fitted = repr(CANDIDATES[0]), repr(chosen)
    lines = [__doc__.split("\n\n", 2)[2].strip(), "", f"**Fitted:** `light_sigma` = {chosen:g} (shipped: `AUTO_RULE.light_sigma` = {AUTO_RULE.light_sigma:g}).", "",
             "## Training cells, every candidate", "",
             md_table(["light_sigma", "mean score", "cells worse than the input", "mean SNR / θ"],
                      [[f"{c:g}", f"{e['score']:.3f}", e["worse"], f"{e['snr']:.2f} / {e['theta']:.2f}"]
                       for c in CANDIDATES for e in [evaluate(train, repr(c))]]), ""]
    rows = []
    for fam in FAMILIES:
        sel = [c for c in held if (c["direction"], c["sigma"]) == fam]
        a, b = evaluate(sel, off), evaluate(sel, fitted)
        rows.append([f"{fam[0]} σ={fam[1]:g}", len(sel),
                     f"{np.mean([c['snr0'] for c in sel]):.2f} / {np.mean([c['theta0'] for c in sel]):.2f}",
                     f"{a['snr']:.2f} / {a['theta']:.2f} ({a['worse']})", f"{b['snr']:.2f} / {b['theta']:.2f} ({b['worse']})",
                     f"{a['score']:.3f}", f"{b['score']:.3f}"])
    a, b = evaluate(held, off), evaluate(held, fitted)
    rows.append(["all", len(held), "", f"({a['worse']})", f"({b['worse']})", f"{a['score']:.3f}", f"{b['score']:.3f}"])
    lines += ["## Held-out cells: without the light regime and with the fitted threshold", "",
              "Mean SNR dB / θ° per family, the cells worse than the input in brackets, and the mean score.", "",
              md_table(["noise", "cells", "input", "without", "fitted", "score without", "score fitted"], rows), "",
              "## Every held-out cell", "", "SNR dB / θ° (the strength the guard kept).", "",
              md_table(["model", "noise", "input", "σ̂", "without", "fitted"],
                       [[c["model"], f"{c['direction']} σ={c['sigma']:g}", f"{c['snr0']:.2f} / {c['theta0']:.2f}",
                         f"{c['results'][off]['sigma_hat']:.3f}", _cell(c, c["results"][off]),
                         _cell(c, c["results"][fitted])] for c in held])]
    write_report("light_noise.md", "Light noise: a stricter first guard test", lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", action="store_true", help="only rewrite the tables from light_noise.json")
    a = ap.parse_args()
    if a.report:
        report(json.loads((RESULTS / "light_noise.json").read_text()))
        return
    train = run_cells("train", CANDIDATES)
    chosen = fit(train)
    held = run_cells("report", sorted({CANDIDATES[0], chosen}))
    d = {"train": train, "report": held, "chosen": chosen}
    write_json("light_noise.json", d)
    report(d)


if __name__ == "__main__":
    main()
