"""The primal-dual first step τ₀ = tau_scale · (ḡ/ν) · (λḡ/ν)^tau_power, fitted on a training split.

    python bench/first_step.py [--quick]

The default solver's work to the default tolerance (W/Wᵀ pairs, certificate included, until
the certified relative gap is 1e-4), with the automatic parameters at strength 1, for candidate
values of ``(Schedule.tau_scale, Schedule.tau_power)``: power 0 is the rule before (τ₀ = 3 ḡ/ν),
power 1 scales the step with λḡ/ν; "balanced" is the cap τ₀ = 1/√L alone. Training split:
procedural meshes (icospheres, tori) and three shared models (the bunny, the armadillo, the
angel scan), seed 0. Report split: the other shared models (two scans, a sculpture, a CAD
part), seed 1. Procedural meshes alone are not enough to fit on: they are regular and smooth,
and under mixed noise they prefer a smaller first step than the scans. Noise families: the mixed protocol
(20 % impulses within ±1 edge, Gaussian 0.2 edges), low Gaussian noise (0.05 edges), light
impulses (5 % within ±1 edge, Gaussian 0.02 edges) and tangential jitter (0.3 edges in the
tangent plane, 0.05 edges along the normal). The fitted value minimises the worst ratio, over the
training cases, of a candidate's pairs to the best candidate's. Writes
bench/results/first_step.{md,json}.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

import warpframe as wf
from common import MESHES, load_mesh, md_table, model_name, torus_of_size, write_json, write_report
from warpframe.meshes import icosphere
from warpframe.metrics import mean_edge_length, vertex_normals
from warpframe.options import SCHEDULES

#: (tau_scale, tau_power); (inf, 0) is the balanced step
CANDIDATES = ((3.0, 0.0), (50.0, 1.0), (100.0, 1.0), (150.0, 1.0), (250.0, 1.0), (400.0, 1.0), (math.inf, 0.0))
BEFORE = (3.0, 0.0)
FAMILIES = ("mixed", "low", "light impulses", "tangential")
TRAIN_SHARED = ["pairs/bunny/original.ply", "clean/armadillo_43k.ply", "real/angel_scan.ply"]
REPORT = ["real/iron_scan.ply", "real/rabbit_scan.ply", "pairs/twelve/original.ply", "pairs/fandisk/original.ply"]
MAX_OUTER = 300


def shared(rels: list[str]) -> list:
    return [(model_name(rel), *load_mesh(rel)) for rel in rels if (MESHES / rel).exists()]


def training_meshes(quick: bool) -> list:
    out = [("icosphere 10k", *icosphere(5)), ("torus 10k", *torus_of_size(10_000)),
           ("icosphere 41k", *icosphere(6)), ("torus 40k", *torus_of_size(40_000))]
    if not quick:
        out += [("icosphere 163k", *icosphere(7)), ("torus 160k", *torus_of_size(160_000))]
    return out + shared(TRAIN_SHARED)


def noisy(V, F, family: str, seed: int) -> np.ndarray:
    if family == "mixed":
        return wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=seed)[0]
    if family == "low":
        return wf.add_mixed_noise(V, F, impulse_ratio=0.0, sigma=0.05, amplitude=1.0, seed=seed)[0]
    if family == "light impulses":
        return wf.add_mixed_noise(V, F, impulse_ratio=0.05, sigma=0.02, amplitude=1.0, seed=seed)[0]
    rng = np.random.default_rng(seed)
    N = vertex_normals(V, F)
    g = rng.standard_normal(V.shape)
    tangential = g - N * np.sum(g * N, axis=1, keepdims=True)
    return V + mean_edge_length(V, F) * (0.3 * tangential + 0.05 * rng.standard_normal((len(V), 1)) * N)


def schedule(candidate) -> tuple[str, wf.Schedule]:
    """The label and the default schedule with a candidate (tau_scale, tau_power), at the fixed step
    ratio the first step was fitted with (the rebalancing is fitted on top: bench/step_balance.py)."""
    label = "balanced" if candidate[0] == math.inf else f"{candidate[0]:g}, {candidate[1]:g}"
    return label, dataclasses.replace(SCHEDULES["primal-dual"], tau_scale=candidate[0], tau_power=candidate[1],
                                      balance=None)


def pairs(V_noisy, F, sched) -> tuple[int, bool]:
    r = wf.denoise(V_noisy, F, schedule=sched, max_outer=MAX_OUTER, strength=1.0)  # one solve: no guard
    return r.operator_applications, bool(r.converged)


def sweep(cases, candidates: dict, seed: int) -> list[dict]:
    """The pairs of every candidate schedule ({label: Schedule}) on every case and noise family."""
    recs = []
    for name, V, F in cases:
        for fam in FAMILIES:
            Vn = noisy(V, F, fam, seed)
            row = {"mesh": name, "n": len(V), "family": fam, "pairs": {}, "converged": {}}
            for label, sched in candidates.items():
                row["pairs"][label], row["converged"][label] = pairs(Vn, F, sched)
            print(row, flush=True)
            recs.append(row)
    return recs


def worst_ratio(recs, label: str) -> float:
    return max(r["pairs"][label] / min(r["pairs"].values()) for r in recs)


def table(recs, labels) -> str:
    rows = []
    for r in recs:
        best = min(r["pairs"].values())
        rows.append([r["mesh"], r["n"], r["family"]] + [
            f"{'**' if r['pairs'][c] == best else ''}{r['pairs'][c]}{'' if r['converged'][c] else '+'}"
            f"{'**' if r['pairs'][c] == best else ''}" for c in labels])
    rows.append(["worst ratio to the best", "", ""] + [f"{worst_ratio(recs, c):.2f}" for c in labels])
    rows.append(["most pairs", "", ""] + [str(max(r["pairs"][c] for r in recs)) for c in labels])
    return md_table(["mesh", "n", "noise"] + list(labels), rows)


def fit(description: str, candidates: dict, score, columns) -> tuple:
    """Parse ``--quick``, sweep the candidates ({label: Schedule}) on the training split (seed 0),
    fit the label with the smallest ``score(train, label)``, and sweep the labels
    ``columns(fitted)`` on the report split (seed 1). Returns (quick, train, fitted, shown, report)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help="training meshes up to 41k only")
    quick = ap.parse_args().quick
    train = sweep(training_meshes(quick), candidates, seed=0)
    fitted = min(candidates, key=lambda c: score(train, c))
    shown = list(dict.fromkeys(columns(fitted)))
    return quick, train, fitted, shown, sweep(shared(REPORT), {c: candidates[c] for c in shown}, seed=1)


def main():
    candidates = dict(map(schedule, CANDIDATES))
    before, balanced = schedule(BEFORE)[0], schedule(CANDIDATES[-1])[0]
    quick, train, fitted, shown, report = fit(
        __doc__.splitlines()[0], candidates,
        lambda recs, c: (worst_ratio(recs, c), max(r["pairs"][c] for r in recs)),
        lambda fitted: [before, fitted, balanced])
    lines = [f"Command: `python bench/first_step.py{' --quick' if quick else ''}`"
             f"{' (training meshes up to 41k vertices)' if quick else ''}.", "",
             f"Fitted on the training split: **tau_scale, tau_power = {fitted}** (the smallest worst ratio to "
             f"the best candidate, then the fewest pairs). {before} (τ₀ = 3 ḡ/ν) was the rule before, fitted "
             "the same way under the fixed defaults.", "",
             "Candidates: tau_scale, tau_power.", "",
             "W/Wᵀ pairs to the certified relative gap 1e-4 (bold: the case's best; +: not reached within "
             f"{MAX_OUTER} checks). Backend auto (OpenCL here), float32, automatic parameters at strength 1.", "",
             "## Training split (procedural meshes and three shared models, seed 0)", "",
             table(train, list(candidates)), "",
             "## Report split (the other shared models, seed 1)", "",
             "The ratios here are to the best of the three candidates shown.", "", table(report, shown)]
    write_report("first_step.md", "The primal-dual first step: fitted on a training split", lines)
    write_json("first_step.json", {"fitted": fitted, "train": train, "report": report})


if __name__ == "__main__":
    main()
