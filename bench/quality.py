"""Quality against the denoisers users would pick instead (issue: quality).

    python bench/quality.py [--quick]

Protocol: shared models (``../shared/meshes``), mixed noise along the normals with impulse
ratios 10 %, 20 % and 40 %, Gaussian σ = 0.2 mean edge lengths, impulses uniform in ±1 mean
edge length, seed 0. Every method runs twice: with its defaults, and tuned on a small grid
against the ground truth (the grid point of best SNR; its θ is reported). Metrics: SNR (the
paper's), θ (mean face-normal angle, degrees), vertex RMS error (of the bbox diagonal), time.
Writes bench/results/quality.{md,json} and quality_fandisk.png (fandisk at r = 20 %, zoomed, defaults).
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

import warpframe as wf
from common import RESULTS, load_mesh, md_table, mixed_noise, model_name, write_json, write_report
from peers import PEERS, available

MODELS = ["pairs/fandisk/original.ply", "pairs/twelve/original.ply", "pairs/sharp_sphere/original.ply",
          "pairs/block/original.ply", "pairs/trim_star/original.ply", "clean/bunny_small_3k.ply",
          "clean/rockerarm_10k.ply", "clean/joint_21k.ply"]
RATIOS = [0.1, 0.2, 0.4]
#: warpframe with its defaults (bench/results/defaults.md), tuned on this grid
WF_GRID = [{"lam": l, "nu": n, "polish": p, "sharpness": h}
           for l, n, p, h in itertools.product((30.0, 100.0), (4.0, 6.0), (4, 8), (0.0, 8.0))]
#: the paper's plain model (ω = 1, no refine stages), with its old defaults λ = 11, ν = 2, tuned on its old grid
PAPER = {"odd_weight": 1.0, "lam": 11.0, "nu": 2.0, "polish": 0, "displacement": "free"}
PAPER_GRID = [{**PAPER, "lam": l, "nu": n, "group": g}
              for l, n, g in itertools.product((100.0, 1000.0), (1.0, 2.0, 4.0), ("coordinate", "vertex"))]
#: ablations: the paper's model with the refine stages, and ω = 0 without them
WF_VARIANTS = {
    "warpframe": ({}, WF_GRID),
    "paper model": (PAPER, PAPER_GRID),
    "paper + refine stages": ({"odd_weight": 1.0, "lam": 11.0, "nu": 2.0}, []),
    "ω = 0 alone": ({"odd_weight": 0.0, "polish": 0, "displacement": "free"}, []),
    "ω = 0 + normal displacement": ({"odd_weight": 0.0, "polish": 0, "displacement": "normal"}, []),
    "warpframe vertex group": ({"group": "vertex"}, []),
}


def score(V, F, out, secs):
    return {"snr": wf.snr(out, V), "theta": wf.normal_error(out, F, V), "rms": wf.vertex_error(out, V), "seconds": secs}


def run_method(fn, V, F, noisy, kw):
    t = time.perf_counter()
    out = fn(noisy, F, **kw)
    return out, time.perf_counter() - t


def warpframe_fn(noisy, F, **kw):
    return wf.denoise(noisy, F, **kw).vertices


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    models = MODELS[:2] if args.quick else MODELS
    ratios = [0.2] if args.quick else RATIOS
    peers = [p for p in PEERS if available(p)]
    missing = [p for p in PEERS if p not in peers]
    methods = {name: (warpframe_fn, kw, grid) for name, (kw, grid) in WF_VARIANTS.items()}
    methods.update({p: PEERS[p] for p in peers})
    rows = []
    figure = {}
    t0 = time.time()
    for rel in models:
        V, F = load_mesh(rel)
        wf.denoise(V[:3] * 0 + np.eye(3), np.array([[0, 1, 2]]))  # warm the kernels before timing
        for r in ratios:
            noisy = mixed_noise(V, F, r, sigma=0.2, amplitude=1.0, seed=0)
            rows.append({"model": rel, "ratio": r, "method": "noisy", "setting": "-", **score(V, F, noisy, 0.0)})
            for name, (fn, defaults, grid) in methods.items():
                try:
                    out, secs = run_method(fn, V, F, noisy, defaults)
                    rec = {"model": rel, "ratio": r, "method": name, "setting": "default", **score(V, F, out, secs)}
                    rows.append(rec)
                    if rel.endswith("fandisk/original.ply") and r == 0.2:
                        figure[name] = out
                    best = None
                    for kw in grid:
                        o, s = run_method(fn, V, F, noisy, kw)
                        sc = score(V, F, o, s)
                        if best is None or sc["snr"] > best[1]["snr"]:
                            best = (kw, sc)
                    if best:
                        rows.append({"model": rel, "ratio": r, "method": name, "setting": "tuned", "params": best[0], **best[1]})
                except Exception as exc:  # noqa: BLE001 - a peer failing on a model is recorded, not fatal
                    rows.append({"model": rel, "ratio": r, "method": name, "setting": "failed", "error": str(exc)[:200],
                                 "snr": float("nan"), "theta": float("nan"), "rms": float("nan"), "seconds": float("nan")})
            if rel.endswith("fandisk/original.ply") and r == 0.2:
                figure["noisy"] = noisy
                figure["clean"] = V
                figure["_F"] = F
            print(f"{rel} r={r}: {time.time() - t0:.0f}s", flush=True)
    write_json("quality.json", rows)
    report(rows, models, ratios, peers, missing)
    if figure:
        render_figure(figure)


def _cell(rows, model, r, method, setting):
    for x in rows:
        if x["model"] == model and x["ratio"] == r and x["method"] == method and x["setting"] == setting:
            return x
    return None


def report(rows, models, ratios, peers, missing):
    lines = ["Noise: impulse ratio r, impulses uniform in ±1 mean edge length along the normal, Gaussian σ = 0.2 mean edge "
             "lengths, seed 0. SNR in dB (higher is better), θ in degrees (lower is better). Tuned = best SNR on the grid in "
             "`bench/quality.py`/`bench/peers.py`.", ""]
    if missing:
        lines += [f"Unavailable here (not run): {', '.join(missing)}.", ""]
    ours = list(WF_VARIANTS)
    beats = {(m, st): 0 for m in ours for st in ("default", "tuned")}
    cells = 0
    detail = []
    lost = []
    for model in models:
        for r in ratios:
            cells += 1
            for m, st in beats:
                w = _cell(rows, model, r, m, st)
                if w is None:
                    continue
                others = [_cell(rows, model, r, p, st) for p in peers]
                losers = [p for p, x in zip(peers, others) if x is not None and not np.isnan(x["snr"])
                          and not (w["snr"] > x["snr"] and w["theta"] < x["theta"])]
                beats[m, st] += not losers
                if m == "warpframe" and losers:
                    lost.append(f"{model_name(model)} {int(r * 100)} % ({st}): not ahead of {', '.join(losers)}")
            noisy = _cell(rows, model, r, "noisy", "-")
            row = [model_name(model), f"{int(r * 100)} %",
                   f"{noisy['snr']:.1f} / {noisy['theta']:.1f}"]
            for m in ours + peers:
                d, t = _cell(rows, model, r, m, "default"), _cell(rows, model, r, m, "tuned")
                txt = "–" if d is None or np.isnan(d["snr"]) else f"{d['snr']:.1f} / {d['theta']:.1f}"
                if t is not None:
                    txt += f" ({t['snr']:.1f} / {t['theta']:.1f})"
                row.append(txt)
            detail.append(row)
    lines += [f"**warpframe defaults beat every peer's defaults on both SNR and θ in {beats['warpframe', 'default']} of "
              f"{cells} cells; tuned against tuned, in {beats['warpframe', 'tuned']} of {cells} cells.**", "",
              "The same count for each variant (defaults against the peers' defaults; tuned against tuned where tuned):", "",
              md_table(["variant", "settings", "cells won (default)", "cells won (tuned)"],
                       [[m, ", ".join(f"{k}={v}" for k, v in WF_VARIANTS[m][0].items()) or "defaults",
                         beats[m, "default"], beats[m, "tuned"] if WF_VARIANTS[m][1] else "-"] for m in ours]), "",
              "Each entry: default SNR / θ (tuned SNR / θ).", "",
              md_table(["model", "r", "noisy"] + ours + peers, detail), ""]
    if lost:
        lines += ["Cells where warpframe is not ahead of every peer on both metrics:", ""] + [f"- {x}" for x in lost] + [""]
    # per-method mean over cells
    summ = []
    for m in ["noisy"] + ours + peers:
        for setting in (["-"] if m == "noisy" else ["default", "tuned"]):
            sel = [x for x in rows if x["method"] == m and x["setting"] == setting and not np.isnan(x["snr"])]
            if sel:
                summ.append([m, setting, f"{np.mean([x['snr'] for x in sel]):.2f}", f"{np.mean([x['theta'] for x in sel]):.2f}",
                             f"{np.mean([x['rms'] for x in sel]):.2e}", f"{np.mean([x['seconds'] for x in sel]):.2f}"])
    lines += ["## Means over all cells", "", md_table(["method", "setting", "SNR (dB)", "θ (°)", "vertex RMS", "time (s)"], summ), ""]
    write_report("quality.md", "Quality against peer denoisers", lines)


def render_figure(fig):
    from warpframe.render import render_grid

    F = fig.pop("_F")
    V = fig["clean"]
    names = ["clean", "noisy"] + [k for k in fig if k not in ("clean", "noisy")]
    cells = [(fig[k], F) for k in names]
    labels = [k if k == "clean" else f"{k}\n{wf.snr(fig[k], V):.1f} dB, θ {wf.normal_error(fig[k], F, V):.1f}°" for k in names]
    rows = [cells[i:i + 5] for i in range(0, len(cells), 5)]
    titles = [labels[i:i + 5] for i in range(0, len(labels), 5)]
    # zoomed on the two arches and the creases beside them
    render_grid(rows, RESULTS / "quality_fandisk.png", titles=titles, elev=25.0, azim=-50.0, size=3.2,
                zoom=((-0.35, 0.1), (-0.21, 0.12)))


if __name__ == "__main__":
    main()
