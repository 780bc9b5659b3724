"""Fit the rule that chooses warpframe's parameters from the noise estimate (docs/design.md §8).

    python bench/auto_params.py collect --split train     # grid scores of the training cells
    python bench/auto_params.py estimates --split train   # re-estimate the stored cells' inputs
    python bench/auto_params.py cv                        # which fitting procedure generalises (leave one model out)
    python bench/auto_params.py fit                       # the rule, fitted on them
    python bench/auto_params.py collect --split report    # the same grid on the report cells
    python bench/auto_params.py report                    # the rule against the grid's best, on both

A cell is one clean model, one noise family and one seed. The training and report splits share
no model and no seed (``SPLITS``), and the outlier amplitudes of the two differ. Each cell is
solved on the (λ, ν) grid, each minimiser refined with every (polish, displacement) variant, and
every result scored against the clean model; the estimate of the noisy input is stored with it.
``fit`` searches the rule family of :func:`warpframe.estimate.auto_parameters` for the constants
of the best mean score on the training cells, where a cell's score is its SNR gain in dB plus
its θ gain ``10·log10(θ_noisy/θ)`` in the same unit, with the losses against the input counted
``LOSS_WEIGHT`` times. Writes bench/results/auto_params_<split>.json and auto_params.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time

import numpy as np

import warpframe as wf
from warpframe.estimate import AUTO_RULE, AutoRule, estimate_noise
from warpframe.refine import refine
from common import RESULTS, load_mesh, md_table, model_name, write_json, write_report

SPLITS = {
    "train": {"seed": 11, "amplitudes": (1.0, 2.0), "models": [
        "pairs/fandisk/original.ply", "pairs/sharp_sphere/original.ply", "clean/bunny_small_3k.ply",
        "clean/rockerarm_10k.ply", "clean/elephant_6k.ply", "pairs/trim_star/original.ply"]},
    "report": {"seed": 12, "amplitudes": (1.5, 3.0), "models": [
        "pairs/twelve/original.ply", "pairs/block/original.ply", "clean/fertility_4k.ply",
        "clean/elephant_cgal_3k.ply", "clean/dragon_12k.ply", "clean/octaflower_18k.ply",
        "clean/joint_21k.ply", "pairs/nicolo/original.ply",
        # the shared clean models in neither list above (fandisk_7k: the training fandisk's shape, tessellated anew)
        "clean/armadillo_43k.ply", "clean/bunny_stanford_35k.ply", "clean/fandisk_7k.ply", "clean/rockerarm_2500.ply"]},
}
#: (direction, Gaussian σ in edge lengths, outlier ratio): every family of issue #15's matrix
FAMILIES = [(d, s, r) for d, sigmas in (("normal", (0.05, 0.1, 0.2, 0.4)), ("isotropic", (0.1, 0.3, 0.5)))
            for s in sigmas for r in (0.0, 0.1, 0.3)]
LAMS = (30.0, 100.0, 300.0, 1e3, 3e3, 1e4, 3e4)
NUS = (2.0, 4.0, 6.0)
POLISHES = (0, 2, 8)
DISPLACEMENTS = ("normal", "free")
SHARPNESS = 8.0
#: a loss against the noisy input (dB of SNR or of θ) counts this many times its size
LOSS_WEIGHT = 3.0


def noisy_input(V, F, family, seed, amplitude):
    d, s, r = family
    return wf.add_mixed_noise(V, F, impulse_ratio=r, sigma=s, amplitude=amplitude if r else 0.0, direction=d,
                              scale="edge", seed=seed)[0]


def split_cells(split: str):
    """(model path, clean V, F, Denoiser, family, outlier amplitude, noisy V) of every cell of
    ``split``, model by model."""
    cfg = SPLITS[split]
    for rel in cfg["models"]:
        V, F = load_mesh(rel)
        dn = wf.Denoiser(F, len(V))
        for i, fam in enumerate(FAMILIES):
            amp = cfg["amplitudes"][i % 2]
            yield rel, V, F, dn, fam, amp, noisy_input(V, F, fam, cfg["seed"], amp)


def collect(split: str) -> None:
    rows, t0 = [], time.time()
    for rel, V, F, dn, fam, amp, noisy in split_cells(split):
        cell = {"model": model_name(rel), "direction": fam[0], "sigma": fam[1], "ratio": fam[2],
                "amplitude": amp if fam[2] else 0.0, "snr0": wf.snr(noisy, V), "theta0": wf.normal_error(noisy, F, V),
                "estimate": estimate_noise(noisy, topology=dn.topology).as_dict(), "grid": []}
        for lam, nu in itertools.product(LAMS, NUS):
            res = dn.denoise(noisy, lam=lam, nu=nu, polish=0, displacement="free", unfold=False)
            for p, disp in itertools.product(POLISHES, DISPLACEMENTS):
                out = refine(noisy, res.vertices, dn.topology, polish=p, sharpness=SHARPNESS, displacement=disp)
                cell["grid"].append([lam, nu, p, disp, wf.snr(out, V), wf.normal_error(out, F, V)])
        rows.append(cell)
        print(f"{rel} {fam}: {time.time() - t0:.0f} s", flush=True)
    write_json(f"auto_params_{split}.json", rows)


def refresh_estimates(split: str) -> None:
    """Re-estimate the noise of every stored cell of ``split`` with today's estimator (the same
    noisy inputs: same models, families, seed and amplitudes); the grid results are kept."""
    path = RESULTS / f"auto_params_{split}.json"
    cells = {(c["model"], c["direction"], c["sigma"], c["ratio"]): c for c in json.loads(path.read_text())}
    for rel, _, F, _, fam, _, noisy in split_cells(split):
        cells[(model_name(rel), *fam)]["estimate"] = estimate_noise(noisy, F).as_dict()
    write_json(path.name, list(cells.values()))


def cell_score(cell, snr, theta):
    """The score of one result: SNR gain plus θ gain, in dB, losses weighted."""
    g = np.array([snr - cell["snr0"], 10.0 * np.log10(cell["theta0"] / theta)])
    return float(np.sum(np.where(g < 0, LOSS_WEIGHT * g, g)))


def lam_index(lam) -> np.ndarray:
    """The index in ``LAMS`` of the grid λ nearest to each of ``lam`` (on a log scale)."""
    return np.argmin(np.abs(np.log(np.asarray(LAMS))[None, :] - np.log(np.atleast_1d(lam))[:, None]), axis=1)


def lookup(cell, params):
    """(SNR, θ) of the grid point nearest to ``params``."""
    if "index" not in cell:
        cell["index"] = {tuple(g[:4]): (g[4], g[5]) for g in cell["grid"]}
    lam = LAMS[int(lam_index(params["lam"])[0])]
    return cell["index"][(lam, params["nu"], params["polish"], params["displacement"])]


class ScoreTable:
    """The cells' scores on the whole grid, as one array, and their estimates as arrays: a rule
    is scored on every cell at once (:meth:`AutoRule.choices`)."""

    def __init__(self, cells):
        self.models = np.array([c["model"] for c in cells])
        keys = cells[0]["estimate"].keys()
        self.estimates = {k: np.array([c["estimate"][k] for c in cells]) for k in keys}
        self.scores = np.full((len(cells), len(LAMS), len(NUS), len(POLISHES), len(DISPLACEMENTS)), np.nan)
        for i, c in enumerate(cells):
            for lam, nu, p, disp, snr, theta in c["grid"]:
                self.scores[i, LAMS.index(lam), NUS.index(nu), POLISHES.index(p), DISPLACEMENTS.index(disp)] = (
                    cell_score(c, snr, theta))
        if np.isnan(self.scores).any():
            raise ValueError("a stored cell lacks grid points: collect it again")

    def subset(self, mask: np.ndarray) -> "ScoreTable":
        out = object.__new__(ScoreTable)
        out.models, out.scores = self.models[mask], self.scores[mask]
        out.estimates = {k: v[mask] for k, v in self.estimates.items()}
        return out

    def rule_scores(self, rule: AutoRule) -> np.ndarray:
        lam, nu, polish, free = rule.choices(self.estimates)
        if not (np.isin(nu, NUS).all() and np.isin(polish, POLISHES).all()):
            raise ValueError(f"{rule} chooses a ν or a polish off the grid {NUS} × {POLISHES}")
        li = lam_index(lam)
        ni = np.searchsorted(NUS, nu)
        pi = np.searchsorted(POLISHES, polish)
        di = np.where(free, DISPLACEMENTS.index("free"), DISPLACEMENTS.index("normal"))
        return self.scores[np.arange(len(li)), li, ni, pi, di]


#: the fitting procedure that leave-one-model-out cross-validation prefers (``cross_validate``):
#: True: the coordinate search to convergence; False: one pass
FIT_REFITS = True
#: rounds of the coordinate search at most (it settles in two on the training split)
FIT_ROUNDS = 10
#: the outlier-direction constants searched (free_isolated, free_outlier_tangent); (1, ∞) is off
OUTLIER_DIRECTION = [(1.0, np.inf)] + list(itertools.product((0.01, 0.015, 0.02, 0.03), (0.35, 0.45, 0.55, 0.7)))


def candidate_rules(free_isolated=1.0, free_outlier_tangent=np.inf):
    for a0, a1, p0, lam_out, nu_lo, nu_hi, (s0, s1), t0, t1 in itertools.product(
            np.arange(0.5, 2.51, 0.25), (-1.0, -1.5, -2.0, -2.5), (0.04, 0.06, 0.1), (30.0, 100.0), (4.0, 6.0),
            (4.0, 6.0), ((0.0, 0.0), (0.0, 0.1), (0.0, 0.2), (0.1, 0.2), (0.05, 0.15)), (0.45, 0.6), (0.15, 0.2, 0.25)):
        yield AutoRule(lam_log10_at_unit=float(a0), lam_slope=a1, outlier_ratio=p0, lam_outliers=lam_out,
                       nu_inliers=nu_lo, nu_outliers=nu_hi, light_polish_sigma=s0, full_polish_sigma=s1,
                       free_share=t0, free_tangential=t1, free_isolated=free_isolated,
                       free_outlier_tangent=free_outlier_tangent)


def best_rule(table: ScoreTable, rules):
    scored = ((float(np.mean(table.rule_scores(r))), i, r) for i, r in enumerate(rules))
    score, _, rule = max(scored, key=lambda x: (x[0], -x[1]))  # the first of equal scores
    return rule, score


def fit_rule(table: ScoreTable, refit: bool = True, log=print) -> tuple[AutoRule, float]:
    """The main constants (``candidate_rules``, the impulse-direction test off), then the
    impulse-direction pair with those fixed (``OUTLIER_DIRECTION``); with ``refit``, alternately
    again until neither changes (a coordinate search)."""
    rule, score = best_rule(table, candidate_rules(*OUTLIER_DIRECTION[0]))
    pair = OUTLIER_DIRECTION[0]
    for _ in range(FIT_ROUNDS):
        rule, score = best_rule(table, [dataclasses.replace(rule, free_isolated=a, free_outlier_tangent=b)
                                        for a, b in OUTLIER_DIRECTION])
        new_pair = (rule.free_isolated, rule.free_outlier_tangent)
        log(f"  impulse direction {new_pair}: mean score {score:.3f}")
        if not refit or new_pair == pair:
            return rule, score
        pair = new_pair
        again, score = best_rule(table, candidate_rules(*pair))
        log(f"  main constants refitted: mean score {score:.3f}")
        if again == rule:
            return rule, score
        rule = again
    raise RuntimeError(f"the coordinate search did not settle in {FIT_ROUNDS} rounds")


def fit() -> AutoRule:
    table = ScoreTable(json.loads((RESULTS / "auto_params_train.json").read_text()))
    rule, score = fit_rule(table, refit=FIT_REFITS)
    print(f"best mean training score {score:.3f}: {rule}")
    return rule


def cross_validate() -> list:
    """Leave one training model out: each fitting procedure (one pass, or the coordinate search
    to convergence) fitted on the other models and scored on the one left out. Rows for the
    report; the procedure with the higher mean is the one ``FIT_REFITS`` names."""
    table = ScoreTable(json.loads((RESULTS / "auto_params_train.json").read_text()))
    rows = []
    for refit in (False, True):
        held = []
        for m in dict.fromkeys(table.models):
            rule, _ = fit_rule(table.subset(table.models != m), refit=refit, log=lambda *_: None)
            held.append(float(np.mean(table.subset(table.models == m).rule_scores(rule))))
            print(f"refit={refit} without {m}: {held[-1]:.3f}", flush=True)
        rows.append(["coordinate search" if refit else "one pass", f"{np.mean(held):.3f}"]
                    + [f"{h:.2f}" for h in held])
    return rows


def summary(cells, rule: AutoRule):
    """Per family: the rule's mean score, the best grid point's, the old defaults', and the
    cells where the rule loses against the input on SNR or θ."""
    from warpframe.estimate import NoiseEstimate

    fixed = {"lam": 100.0, "nu": 6.0, "polish": 8, "displacement": "normal"}
    table = []
    for fam in FAMILIES:
        sel = [c for c in cells if (c["direction"], c["sigma"], c["ratio"]) == fam]
        if not sel:
            continue
        auto = [lookup(c, rule.parameters(NoiseEstimate.from_dict(c["estimate"]))) for c in sel]
        worse = sum(a[0] < c["snr0"] or a[1] > c["theta0"] for a, c in zip(auto, sel))
        old = [lookup(c, fixed) for c in sel]
        best = [max(cell_score(c, g[4], g[5]) for g in c["grid"]) for c in sel]
        table.append((f"{fam[0]} σ={fam[1]:g} r={fam[2]:g}", len(sel),
                      f"{np.mean([a[0] - c['snr0'] for a, c in zip(auto, sel)]):+.2f}",
                      f"{np.mean([c['theta0'] - a[1] for a, c in zip(auto, sel)]):+.2f}",
                      f"{np.mean([o[0] - c['snr0'] for o, c in zip(old, sel)]):+.2f}",
                      f"{np.mean([c['theta0'] - o[1] for o, c in zip(old, sel)]):+.2f}",
                      f"{np.mean([cell_score(c, *a) for a, c in zip(auto, sel)]):+.2f}", f"{np.mean(best):+.2f}",
                      worse))
    return table


def report() -> None:
    rule = AUTO_RULE
    md = [f"Rule (warpframe.estimate.AUTO_RULE): `{rule}`", "",
          f"Families: {len(FAMILIES)} (direction, σ, outlier ratio); grid λ {LAMS}, ν {NUS}, polish {POLISHES}, "
          f"displacement {DISPLACEMENTS}, sharpness {SHARPNESS:g}. Score = SNR gain + 10·log10(θ0/θ), "
          f"losses ×{LOSS_WEIGHT:g}.", ""]
    cv = RESULTS / "auto_params_cv.json"
    if cv.exists():
        models = [model_name(m) for m in SPLITS["train"]["models"]]
        md += ["## Which fitting procedure: leave one training model out", "",
               "Each procedure fitted on five training models and scored on the sixth (mean score per cell); "
               f"the fit uses the better one (`FIT_REFITS = {FIT_REFITS}`).", "",
               md_table(["procedure", "mean"] + [f"scored on {m}" for m in models], json.loads(cv.read_text())), ""]
    for split in ("train", "report"):
        p = RESULTS / f"auto_params_{split}.json"
        if not p.exists():
            continue
        cells = json.loads(p.read_text())
        cfg = SPLITS[split]
        md += [f"## {split} split: seed {cfg['seed']}, outlier amplitudes {cfg['amplitudes']}, models "
               f"{', '.join(model_name(m) for m in cfg['models'])}", "",
               md_table(["family", "cells", "auto ΔSNR (dB)", "auto Δθ (° gained)", "old defaults ΔSNR",
                         "old defaults Δθ", "auto score", "best grid score", "auto worse than input"],
                        summary(cells, rule)), ""]
    write_report("auto_params.md", "Automatic parameters from the noise estimate", md)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("phase", choices=("collect", "estimates", "fit", "cv", "report"))
    ap.add_argument("--split", choices=tuple(SPLITS), default="train")
    args = ap.parse_args()
    if args.phase == "collect":
        collect(args.split)
    elif args.phase == "estimates":
        refresh_estimates(args.split)
    elif args.phase == "cv":
        rows = cross_validate()
        write_json("auto_params_cv.json", rows)
    elif args.phase == "fit":
        fit()
    else:
        report()


if __name__ == "__main__":
    main()
