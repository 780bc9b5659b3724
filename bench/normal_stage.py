"""Fit the normal filtering after the solve (warpframe.refine.filter_normals) on the training split.

    python bench/normal_stage.py collect   # every training cell: the automatic denoise, then 0-12 iterations
    python bench/normal_stage.py peers     # every peer's defaults on the same cells (the wins counted)
    python bench/normal_stage.py fit       # the rule's level and iterations, from the stored cells

The cells are those of ``auto_params.SPLITS["train"]`` (six models, 21 noise families, seed 11).
Each is denoised with the automatic parameters and the normal filtering off (``normal_filter=0``:
the fitted λ, ν, polish, displacement and the whiteness guard as they are), and the result then
filtered with 1-4, 6, 8 and 12 iterations (and with 2 over the reference's vertex neighbourhood) and scored
against the clean model (``auto_params.cell_score``: SNR gain plus θ gain in dB, losses against
the input counted three times). ``fit`` tries the rule
"``k`` iterations when the estimate's level times the strength the guard kept reaches ``σ_f``,
or when it takes the outlier branch" (``AutoRule.normal_filtering``) for every ``k`` and ``σ_f``.
It keeps a ``k`` only when none of its levels leaves a training cell worse than its input (a
margin for noise the training split does not have: more iterations start to lose at the lower
levels first), and among the rules of those ``k`` the best mean score, a tie going to the higher
level, which filters fewer inputs. On top of that rule, ``fit`` then tries "``k`` iterations
instead where the result's ``crease_share`` reaches ``t`` and ``s`` the level ``l``"
(``AutoRule.crease_share``, read off the result of the solve, which ``collect`` stores) for
every ``k``, every ``t`` between two crease shares of the filtered cells and every ``l`` of
``CREASE_LEVELS``, and keeps, among the rules with no training cell worse than the input that
score within ``SCORE_TIE`` of the best, the one of the fewest iterations. The held-out cells of
``bench/matrix.py`` report the result against the peers.
Writes bench/results/normal_stage.{json,md} (``peers``: normal_stage_peers.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

import warpframe as wf
from auto_params import cell_score, split_cells
from common import RESULTS, md_table, model_name, write_json, write_report
from normal_filters import bilateral_normal_filtering
from warpframe.estimate import AUTO_RULE, crease_share
from warpframe.refine import filter_normals

ITERATIONS = (0, 1, 2, 3, 4, 6, 8, 12)
LEVELS = (0.05, 0.08, 0.1, 0.15, 0.2, 0.3, np.inf)  # σ_f; inf: only with outliers
VERTEX_ITERATIONS = 2  # compared over the reference's vertex neighbourhood, on every cell
CREASE_LEVELS = (0.0, 0.02, 0.05, 0.08, 0.1, 0.15, 0.2)  # s from which the crease iterations run
SCORE_TIE = 0.01  # mean scores this close are a tie (0.01 of mean score: 1.3 dB on one of 126 cells)


def collect() -> None:
    rows, t0 = [], time.time()
    for rel, V, F, dn, fam, amp, noisy in split_cells("train"):
        res = dn.denoise(noisy, normal_filter=0)
        cell = {"model": model_name(rel), "direction": fam[0], "sigma": fam[1], "ratio": fam[2],
                "snr0": wf.snr(noisy, V), "theta0": wf.normal_error(noisy, F, V), "estimate": res.noise,
                "strength": res.params["strength"], "crease_share": crease_share(res.vertices, dn.topology),
                "results": []}
        for k in ITERATIONS:
            out = filter_normals(res.vertices, dn.topology, k)
            cell["results"].append([k, wf.snr(out, V), wf.normal_error(out, F, V)])
        # the same 2 iterations over the reference's neighbourhood (faces that share a vertex)
        out = bilateral_normal_filtering(res.vertices, F, normal_iterations=VERTEX_ITERATIONS)
        cell["vertex_neighbourhood"] = [VERTEX_ITERATIONS, wf.snr(out, V), wf.normal_error(out, F, V)]
        rows.append(cell)
        print(f"{rel} {fam}: {time.time() - t0:.0f} s", flush=True)
    write_json("normal_stage.json", {"cells": rows})


def collect_peers() -> None:
    """Every peer of ``peers.PEERS`` that loads here, with its defaults, on the same training
    cells (the same noisy inputs): what :func:`fit` counts the rule's wins against."""
    from matrix import evaluate as run_peer
    from peers import PEERS, available

    names = [p for p in PEERS if available(p)]
    rows, t0 = [], time.time()
    for rel, V, F, _, fam, _, noisy in split_cells("train"):
        rows.append({"model": model_name(rel), "direction": fam[0], "sigma": fam[1], "ratio": fam[2],
                     "peers": {p: run_peer(PEERS[p][0], V, F, noisy, PEERS[p][1]) for p in names}})
        print(f"{rel} {fam}: {time.time() - t0:.0f} s", flush=True)
    write_json("normal_stage_peers.json", {"cells": rows})


def result(cell, k) -> list:
    """[k, SNR, θ] of ``cell`` filtered with ``k`` iterations."""
    return next(r for r in cell["results"] if r[0] == k)


def chosen(cells, rule) -> list[int]:
    """The iterations ``rule`` picks for each stored cell, its crease iterations included."""
    out = []
    for c in cells:
        e = {k: np.asarray(v) for k, v in c["estimate"].items()} if c["estimate"] else None
        k = 0 if e is None else int(rule.normal_filtering(e, c["strength"] or 1.0))
        level = 0.0 if e is None else rule.level(e["sigma"], c["strength"] or 1.0)
        out.append(int(rule.normal_filter_iterations_for(k, c["crease_share"], level)))
    return out


def fit_creases(cells, rule):
    """The crease rule on top of ``rule``'s level and iterations: for every iteration count, every
    threshold between two distinct crease shares of the filtered cells and every level of
    ``CREASE_LEVELS``, the mean score. Kept: among the rules with no cell worse than the input
    that score within ``SCORE_TIE`` of the best of them, the fewest iterations (more of them
    round more of what the training split does not have), and for those the best score, a tie
    going to the lower threshold and then, as for the level rule, to the higher level, which
    filters fewer inputs; the level rule itself (threshold inf) where no crease rule beats it by
    more than ``SCORE_TIE``. Returns ((score, iterations, threshold, level, evaluation) of the
    rule kept, every row)."""
    filtered = [c for c, k in zip(cells, chosen(cells, rule)) if k > 0]
    shares = np.unique([c["crease_share"] for c in filtered])
    thresholds = np.concatenate([[np.inf], 0.5 * (shares[1:] + shares[:-1])])
    rows = []
    for k in ITERATIONS[1:]:
        for t in thresholds:
            for level in CREASE_LEVELS:
                cand = dataclasses.replace(rule, crease_share=t, crease_iterations=k, crease_sigma=level)
                ev = evaluate(cells, chosen(cells, cand))
                rows.append((ev["score"] / len(cells), k, t, level, ev))
    # the rows of threshold inf are the level rule itself, whatever their k: the crease rules are
    # the others, and one is kept only where it beats the level rule by more than a tie
    plain = rows[0]
    safe = [r for r in rows if r[4]["worse_than_input"] == 0 and np.isfinite(r[2])]
    top = max((r[0] for r in safe), default=-np.inf)
    if top <= plain[0] + SCORE_TIE:
        return plain, rows
    fewest = min(r[1] for r in safe if r[0] >= top - SCORE_TIE)
    best = max((r for r in safe if r[1] == fewest), key=lambda r: (round(r[0], 9), -r[2], r[3]))
    return best, rows


def evaluate(cells, picks) -> dict:
    """Total score, cells better on both SNR and θ than without the stage, worse on both,
    worse than the input, and ahead of every peer on both (where :func:`with_peers` found them)."""
    base = {"score": 0.0, "better": 0, "worse": 0, "worse_than_input": 0, "ahead": 0}
    for c, k in zip(cells, picks):
        _, snr, theta = result(c, k)
        _, s0, t0 = result(c, 0)
        base["score"] += cell_score(c, snr, theta)
        base["better"] += int(k > 0 and snr > s0 and theta < t0)
        base["worse"] += int(k > 0 and snr < s0 and theta > t0)
        base["worse_than_input"] += int(snr < c["snr0"] or theta > c["theta0"])
        base["ahead"] += int(bool(c.get("peers")) and all(snr > p["snr"] and theta < p["theta"] for p in c["peers"]))
    return base


def with_peers(cells) -> bool:
    """Attach to each stored cell the peers' results of ``normal_stage_peers.json`` (those that
    ran), matched by model and noise; False, leaving the cells as they are, when it is absent."""
    path = RESULTS / "normal_stage_peers.json"
    if not path.exists():
        return False
    key = lambda c: (c["model"], c["direction"], c["sigma"], c["ratio"])  # noqa: E731
    peers = {key(c): [r for r in c["peers"].values() if "snr" in r] for c in json.loads(path.read_text())["cells"]}
    for c in cells:
        c["peers"] = peers[key(c)]
    return True


def neighbourhoods(cells) -> str:
    """On every cell, the same iterations over edge and over vertex neighbours, each against no filtering."""
    rows = []
    for name, res in (("edge (the stage)", [result(c, VERTEX_ITERATIONS) for c in cells]),
                      ("vertex (the reference's)", [c["vertex_neighbourhood"] for c in cells])):
        base = [result(c, 0) for c in cells]
        better = sum(r[1] > b[1] and r[2] < b[2] for r, b in zip(res, base))
        worse = sum(r[1] < b[1] and r[2] > b[2] for r, b in zip(res, base))
        below = sum(r[1] < c["snr0"] or r[2] > c["theta0"] for r, c in zip(res, cells))
        rows.append([name, VERTEX_ITERATIONS, better, worse, below,
                     f"{np.mean([cell_score(c, r[1], r[2]) for r, c in zip(res, cells)]):.3f}"])
    return md_table(["neighbours", "iterations", "better on both", "worse on both", "worse than input",
                     "mean score"], rows)


def fit() -> None:
    cells = json.loads((RESULTS / "normal_stage.json").read_text())["cells"]
    peers = with_peers(cells)
    rows, best, top = [], None, None
    for k in ITERATIONS[1:]:
        row = []
        for level in LEVELS:
            rule = dataclasses.replace(AUTO_RULE, normal_filter_sigma=level, normal_filter_iterations=k,
                                       crease_share=np.inf)
            ev = evaluate(cells, chosen(cells, rule))
            rows.append([k, f"{level:g}", f"{ev['score'] / len(cells):.3f}", ev["better"], ev["worse"],
                         ev["worse_than_input"]] + ([ev["ahead"]] if peers else []))
            row.append((ev, k, level))
            if top is None or ev["score"] > top[0]["score"]:
                top = (ev, k, level)
        if all(ev["worse_than_input"] == 0 for ev, _, _ in row):
            for cand in row:  # levels ascending: >= hands a tie to the higher level
                if best is None or cand[0]["score"] >= best[0]["score"]:
                    best = cand
    off = evaluate(cells, [0] * len(cells))
    ev, k, level = best
    plain = dataclasses.replace(AUTO_RULE, normal_filter_sigma=level, normal_filter_iterations=k,
                                crease_share=np.inf)
    creased, crease_rows = fit_creases(cells, plain)
    if peers:  # (ahead, iterations, level, worse than input) of the rules tried
        tried = [(r[6], r[0], float(r[1]), r[5]) for r in rows]
        most = max(tried, key=lambda t: (t[0], -t[3]))
        safest = max(t for t in tried if t[3] == 0)
    shipped = evaluate(cells, chosen(cells, AUTO_RULE))
    lines = [
        __doc__.split("\n\n", 2)[2].strip(), "",
        f"Training cells: {len(cells)}. Without the stage: mean score {off['score'] / len(cells):.3f}, "
        f"{off['worse_than_input']} cells worse than the input.", "",
        f"**Fitted:** {k} iterations from σ_f = {level:g} (or with outliers): mean score "
        f"{ev['score'] / len(cells):.3f}, better on both SNR and θ than without the stage in {ev['better']} "
        f"cells, worse on both in {ev['worse']}, worse than the input in {ev['worse_than_input']}. (The best "
        f"score of all, without the margin: {top[1]} iterations from σ_f = {top[2]:g}, "
        f"{top[0]['score'] / len(cells):.3f}, worse on both in {top[0]['worse']} cells.)", "",
        f"**Fitted on creased results** (``crease_share``, with the level and iterations above): "
        f"{creased[1]} iterations where the solve's result has a crease share of at least {creased[2]:.4f} and "
        f"s ≥ {creased[3]:g}: mean score {creased[0]:.3f}, worse than the input in "
        f"{creased[4]['worse_than_input']} cells, better on both SNR and θ than without the stage in "
        f"{creased[4]['better']}, worse on both in {creased[4]['worse']}.", "",
        f"**Shipped** (`AUTO_RULE`: {AUTO_RULE.normal_filter_iterations} iterations from σ_f = "
        f"{AUTO_RULE.normal_filter_sigma:g}, {AUTO_RULE.crease_iterations} from a crease share of "
        f"{AUTO_RULE.crease_share:g} and s ≥ {AUTO_RULE.crease_sigma:g}): mean score {shipped['score'] / len(cells):.3f}, better in "
        f"{shipped['better']}, worse in {shipped['worse']}, worse than the input in {shipped['worse_than_input']}.",
        "", (f"Against every peer's defaults on the same cells (`normal_stage.py peers`, "
             f"bench/results/normal_stage_peers.json), ahead on both SNR and θ: {shipped['ahead']} cells with the "
             f"shipped rule, {off['ahead']} without the stage. The mean score, not this count, picks the rule; the "
             f"most of any rule tried is {most[0]} ({most[1]} iterations from σ_f = {most[2]:g}, with "
             f"{most[3]} training cell(s) worse than the input), the most of those with none {safest[0]} "
             f"({safest[1]} iterations from σ_f = {safest[2]:g})." if peers else
             "(No peers' results: `python bench/normal_stage.py peers` adds the cells ahead of every peer.)"),
        "", "## Crease rules tried (the best ten without a cell worse than the input)", "",
        md_table(["iterations on creased results", "crease share from", "s from", "mean score", "better on both",
                  "worse on both", "worse than input"],
                 [[k, f"{t:.4f}", f"{lv:g}", f"{sc:.3f}", e["better"], e["worse"], e["worse_than_input"]]
                  for sc, k, t, lv, e in sorted((r for r in crease_rows if r[4]["worse_than_input"] == 0),
                                                key=lambda r: -r[0])[:10]]),
        "", "## Edge against vertex neighbours", "",
        neighbourhoods(cells), "", "## Every rule tried", "",
        md_table(["iterations", "σ_f", "mean score", "better on both", "worse on both", "worse than input"]
                 + (["ahead of every peer"] if peers else []), rows),
        "", "## Per model, the shipped rule", "",
    ]
    picks = chosen(cells, AUTO_RULE)
    per = []
    for m in dict.fromkeys(c["model"] for c in cells):
        sel = [(c, p) for c, p in zip(cells, picks) if c["model"] == m]
        d_snr = np.mean([result(c, p)[1] - result(c, 0)[1] for c, p in sel])
        d_theta = np.mean([result(c, p)[2] - result(c, 0)[2] for c, p in sel])
        e = evaluate([c for c, _ in sel], [p for _, p in sel])
        per.append([m, len(sel), sum(p > 0 for _, p in sel), f"{d_snr:+.2f}", f"{d_theta:+.2f}", e["better"],
                    e["worse"]])
    lines.append(md_table(["model", "cells", "filtered", "mean ΔSNR (dB)", "mean Δθ (°)", "better on both",
                           "worse on both"], per))
    write_report("normal_stage.md", "Normal filtering after the solve: the rule fitted on the training split", lines)
    print("\n".join(lines))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("step", choices=("collect", "peers", "fit"))
    a = ap.parse_args()
    {"collect": collect, "peers": collect_peers, "fit": fit}[a.step]()


if __name__ == "__main__":
    main()
