"""Fit and report the automatic parameters of `denoise_field` (`estimate.FieldRule`).

    python bench/field_params.py [--from-json [--re-estimate]]

The rule measures the values in units of the estimated Gaussian level σ̂ and keeps λ and ν
constant there, one pair with outliers and one without (docs/design.md §8). This script picks
the pairs and the outlier threshold on a training split and reports the rule, against the fixed
defaults (the paper's λ = 11, ν = 2 in the field's range frame), on the rest.

Functions (on vertex coordinates scaled to a unit box): "smooth" (Ω1-like sums of powers and
exponentials), "cartoon" (piecewise constant, two levels), "vector" (three smooth columns);
held out for the report only: "slope" (a ramp with a step) and "bumps" (Gaussian bumps on 0).
Noise, in units of the clean field's range R: Gaussian σ ∈ {0, 0.01, 0.03, 0.1} R, with
random-valued impulses (uniform in each column's [min, max], the paper's) at ratios {0, 0.1,
0.3}, every pair but the clean one.

- training split: an icosphere of 10k vertices and a 100 × 100 grid (open), the three training
  functions, seed 0;
- report split: a torus lattice of 10k vertices, the shared bunny and fandisk (skipped when
  ../shared/meshes is absent), all five functions, seed 1.

Fit: for each threshold candidate, each branch (estimated fraction of isolated outliers above
it or not) takes
the grid pair with the best mean SNR gain over its training cases; the threshold with the best
mean over all training cases wins. SNR is the paper's, on the values. Writes
bench/results/field_params.{md,json}.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import sys

import numpy as np

import warpframe as wf
from common import MESHES, load_mesh, machine_line, md_table, torus_of_size, write_json, write_report
from warpframe.estimate import FIELD_RULE, estimate_field_noise
from warpframe.meshes import icosphere, tri_grid

#: λ in units of σ̂ (times range / σ̂ in the range frame the solver works in)
LAM_GRID = [0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0]
NU_GRID = [0.2, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0]
THRESHOLDS = [0.002, 0.005, 0.01, 0.02]  # on the estimated fraction of isolated outliers
SIGMAS = [0.0, 0.01, 0.03, 0.1]
RATIOS = [0.0, 0.1, 0.3]
TRAIN_FUNCTIONS = ("smooth", "cartoon", "vector")
REPORT_FUNCTIONS = ("smooth", "cartoon", "vector", "slope", "bumps")


def functions(V: np.ndarray) -> dict:
    X = (V - V.min(axis=0)) / np.ptp(V, axis=0).max()
    x, y, z = X.T
    centres = np.array([[0.2, 0.3, 0.5], [0.7, 0.6, 0.4], [0.5, 0.8, 0.2]])
    bumps = sum(np.exp(-np.sum((X - c) ** 2, axis=1) / 0.02) for c in centres)
    return {
        "smooth": 1 + x**8 + np.exp(2 * y**3) + np.exp(2 * z**2) + 10 * x * y * z,
        "cartoon": np.where(np.sin(6 * x) * np.cos(5 * y) + 0.3 * z > 0, 1.0, 0.2),
        "vector": np.stack([np.sin(4 * x), np.cos(3 * y) * z, x * y + z], axis=1),
        "slope": x + 0.5 * (y > 0.5),
        "bumps": bumps,
    }


def add_noise(f: np.ndarray, sigma: float, ratio: float, seed: int) -> np.ndarray:
    """The project's field noise (``wf.add_mixed_noise_field``) with σ in units of the range R."""
    R = float(np.max(np.ptp(f.reshape(len(f), -1), axis=0)))
    return wf.add_mixed_noise_field(f, impulse_ratio=ratio, sigma=sigma * R, seed=seed)[0]


def snr(x, t) -> float:
    return float(-20 * np.log10(np.linalg.norm(x - t) / np.linalg.norm(t)))


def meshes(split: str):
    if split == "train":
        yield "icosphere 10k", icosphere(5)
        yield "grid 100x100", tri_grid(100, 100)
        return
    yield "torus 10k", torus_of_size(10_000)
    if MESHES.exists():
        yield "bunny 35k", load_mesh("clean/bunny_stanford_35k.ply")
        yield "fandisk 7k", load_mesh("clean/fandisk_7k.ply")
    else:
        print(f"{MESHES} not found: the report split has the torus only", file=sys.stderr)


def cases(split: str):
    seed = 0 if split == "train" else 1
    names = TRAIN_FUNCTIONS if split == "train" else REPORT_FUNCTIONS
    for mesh, (V, F) in meshes(split):
        dn = wf.Denoiser(F, len(V))
        fs = functions(V)
        for name in names:
            for sigma, ratio in itertools.product(SIGMAS, RATIOS):
                if sigma == 0 and ratio == 0:
                    continue
                noisy = add_noise(fs[name], sigma, ratio, seed)
                yield {"mesh": mesh, "function": name, "sigma": sigma, "ratio": ratio}, dn, fs[name], noisy


def sweep(split: str, pairs=None) -> list[dict]:
    """Per case: the estimate, the noisy SNR, the fixed defaults' SNR and the SNR of each (λ, ν)
    pair of ``pairs`` (default: the whole grid; the grid's solves stop at a certified gap of
    1e-3, which moves the SNR by far less than the grid's steps do)."""
    out = []
    pairs = pairs or [f"{lam},{nu}" for lam, nu in itertools.product(LAM_GRID, NU_GRID)]
    for meta, dn, truth, noisy in cases(split):
        est = estimate_field_noise(noisy, topology=dn.topology).as_dict()
        rel = max(est["sigma"] / est["scale"], FIELD_RULE.sigma_floor)
        fixed = dn.denoise_field(noisy, auto=False)
        rec = {**meta, "estimate": est, "noisy": snr(noisy, truth), "fixed": snr(fixed.vertices, truth), "grid": {}}
        for key in pairs:
            lam, nu = map(float, key.split(","))
            r = dn.denoise_field(noisy, lam=lam / rel, nu=nu, tol=1e-3 if len(pairs) > 2 else 1e-4)
            rec["grid"][key] = snr(r.vertices, truth)
        out.append(rec)
        print(f"{split} {meta} est σ {est['sigma'] / est['scale']:.4f} r {est['outlier_ratio']:.3f}: "
              f"noisy {rec['noisy']:.2f} fixed {rec['fixed']:.2f} best {max(rec['grid'].values()):.2f}", flush=True)
    return out


def fit(train: list[dict]) -> dict:
    """The threshold and the two pairs of the best mean training gain."""
    best = None
    for t in THRESHOLDS:
        pairs, total = {}, 0.0
        for branch in (False, True):
            sel = [r for r in train if branch_of(r, t) == branch]
            if not sel:  # no training case in this branch: it takes the other's pair (below)
                pairs[branch] = None
                continue
            key = max(sel[0]["grid"], key=lambda k: np.mean([r["grid"][k] - r["noisy"] for r in sel]))
            pairs[branch] = key
            total += sum(r["grid"][key] - r["noisy"] for r in sel)
        pairs = {b: pairs[b] or pairs[not b] for b in pairs}
        if best is None or total > best["total"]:
            best = {"threshold": t, "inliers": pairs[False], "outliers": pairs[True], "total": total}
    best["mean_gain"] = best.pop("total") / len(train)
    return best


def branch_of(rec: dict, threshold: float) -> bool:
    """Whether ``rec``'s estimate takes the outlier branch of the rule with this threshold (and
    the shipped rule's least count, ``FIELD_RULE.min_isolated``)."""
    return bool(dataclasses.replace(FIELD_RULE, isolated_outliers=threshold).has_outliers(rec["estimate"]))


def rule_snr(rec: dict, chosen: dict) -> float:
    return rec["grid"][chosen["outliers"] if branch_of(rec, chosen["threshold"]) else chosen["inliers"]]


def re_estimate(data: dict) -> None:
    """The stored records' estimates again, of the same noisy inputs (the cases are seeded), for
    the fields the estimate has gained since they were collected; the others must not change."""
    for split in ("train", "report"):
        recs = {(r["mesh"], r["function"], r["sigma"], r["ratio"]): r for r in data[split]}
        for meta, dn, _, noisy in cases(split):
            rec = recs[(meta["mesh"], meta["function"], meta["sigma"], meta["ratio"])]
            new = estimate_field_noise(noisy, topology=dn.topology).as_dict()
            for k, v in rec["estimate"].items():
                assert np.isclose(new[k], v, rtol=1e-9, atol=1e-12), (meta, k, v, new[k])
            rec["estimate"] = new


def family(rec: dict) -> str:
    if rec["ratio"] == 0:
        return f"Gaussian {rec['sigma']:g}"
    return f"impulses {rec['ratio']:g}" + (f" + Gaussian {rec['sigma']:g}" if rec["sigma"] else "")


def paper_fields() -> list[dict]:
    """The paper's own field experiments (bench/paper.py: Ω1, Ω2 with 40 % impulses, more than
    either split has; the slope and cartoon images): the rule as shipped against the fixed
    defaults."""
    from paper import cases as paper_cases

    out = []
    for name, kind, V, F, truth, noisy, _ in paper_cases():
        if kind != "field":
            continue
        fixed, auto = wf.denoise_field(noisy, F, auto=False), wf.denoise_field(noisy, F)
        out.append({"case": name, "noisy": snr(noisy, truth), "fixed": snr(fixed.vertices, truth),
                    "rule": snr(auto.vertices, truth), "lam": auto.params["lam"], "nu": auto.params["nu"],
                    "pairs": auto.operator_applications, "converged": bool(auto.converged)})
    return out


def report(train: list[dict], test: list[dict], chosen: dict, paper: list[dict]) -> None:
    rows = []
    for name, recs in (("train", train), ("report", test)):
        for fam in sorted({family(r) for r in recs}):
            sel = [r for r in recs if family(r) == fam]
            auto = [rule_snr(r, chosen) for r in sel]
            rows.append([name, fam, len(sel), f"{np.mean([r['noisy'] for r in sel]):.2f}",
                         f"{np.mean([r['fixed'] for r in sel]):.2f}", f"{np.mean(auto):.2f}",
                         f"{np.mean([max(r['grid'].values()) for r in sel]):.2f}" if name == "train" else "",
                         f"{sum(a > r['fixed'] for a, r in zip(auto, sel))}/{len(sel)}",
                         f"{sum(a < r['noisy'] for a, r in zip(auto, sel))}"])
    per_fn = []
    for fn in REPORT_FUNCTIONS:
        sel = [r for r in test if r["function"] == fn]
        if sel:
            auto = [rule_snr(r, chosen) for r in sel]
            per_fn.append([fn, len(sel), f"{np.mean([r['fixed'] - r['noisy'] for r in sel]):+.2f}",
                           f"{np.mean([a - r['noisy'] for a, r in zip(auto, sel)]):+.2f}",
                           f"{sum(a > r['fixed'] for a, r in zip(auto, sel))}/{len(sel)}"])
    est = [[r["mesh"], r["function"], r["sigma"], r["ratio"], f"{r['estimate']['sigma'] / r['estimate']['scale']:.4f}",
            f"{r['estimate']['outlier_ratio']:.3f}", f"{r['estimate']['isolated_outliers']:.4f}"]
           for r in test if r["function"] in ("smooth", "cartoon")]
    lam_i, nu_i = chosen["inliers"].split(",")
    lam_o, nu_o = chosen["outliers"].split(",")
    lines = [
        __doc__.split("\n\n", 2)[2].split("\n\nFit:")[0].strip(), "",
        f"**Fitted** on {len(train)} training cases: outlier threshold {chosen['threshold']}; without outliers "
        f"λ = {lam_i} (in units of σ̂), ν = {nu_i}; with outliers λ = {lam_o}, ν = {nu_o}; mean training gain "
        f"{chosen['mean_gain']:+.2f} dB over the noisy input.", "",
        "Mean SNR (dB) per noise family: the noisy input, the fixed defaults (λ = 11, ν = 2 in the range frame), "
        "the fitted rule, and on the training split the best grid pair of each case (an oracle no rule can beat); "
        "the rule's wins over "
        "the fixed defaults, and its cases below the noisy input.", "",
        md_table(["split", "noise", "cases", "noisy", "fixed defaults", "rule", "best on the grid", "rule > fixed",
                  "rule < noisy"], rows), "",
        "Report split, per function (the last two held out of the fit): mean gain over the noisy input.", "",
        md_table(["function", "cases", "fixed defaults", "rule", "rule > fixed"], per_fn), "",
        "The paper's field experiments (`bench/paper.py`; its noise, 40 % impulses on Ω1 and Ω2, is in neither "
        "split), SNR (dB); `bench/results/paper.md` has each model's best over its ν grid for comparison:", "",
        md_table(["case", "noisy", "fixed defaults", "rule", "rule's λ", "rule's ν", "pairs", "converged"],
                 [[r["case"], f"{r['noisy']:.2f}", f"{r['fixed']:.2f}", f"{r['rule']:.2f}", f"{r['lam']:.3g}",
                   f"{r['nu']:g}", r["pairs"], r["converged"]] for r in paper]), "",
        "The estimate on the report split's smooth and cartoon functions (σ̂ in units of the noisy input's range, "
        "which the "
        "noise widens; random-valued impulses close to the true value are no outliers, so the ratio reads "
        "low):", "",
        md_table(["mesh", "function", "σ", "impulse ratio", "σ̂", "estimated ratio", "isolated outliers"], est),
    ]
    write_report("field_params.md", "Automatic parameters for functions on meshes", lines)


def main():
    if "--from-json" in sys.argv:  # the tables again from the last run's records
        from common import RESULTS

        data = json.loads((RESULTS / "field_params.json").read_text())
        if "--re-estimate" in sys.argv:  # and the fit again, from the same grid scores
            re_estimate(data)
            data["chosen"] = fit(data["train"])
            write_json("field_params.json", data)
        if "paper" not in data:
            data["paper"] = paper_fields()
            write_json("field_params.json", data)
        report(data["train"], data["report"], data["chosen"], data["paper"])
        return
    train = sweep("train")
    chosen = fit(train)
    print("fitted", chosen, flush=True)
    test = sweep("report", sorted({chosen["inliers"], chosen["outliers"]}))  # the rule's two pairs, to tol
    paper = paper_fields()
    write_json("field_params.json", {"chosen": chosen, "train": train, "report": test, "paper": paper})
    report(train, test, chosen, paper)


if __name__ == "__main__":
    main()
