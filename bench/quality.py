"""Quality against the denoisers users would pick instead (issue: quality).

    python bench/quality.py [--quick]

Protocol: shared models (``../shared/meshes``), mixed noise along the normals with impulse
ratios 10 %, 20 % and 40 %, Gaussian σ = 0.2 mean edge lengths, impulses uniform in ±1 mean
edge length, seed 0. Every method runs twice: with its defaults, and tuned on a small grid
against the ground truth (the grid point of best SNR; its θ is reported). Metrics: SNR (the
paper's), θ (mean face-normal angle, degrees), vertex RMS error (of the bbox diagonal), time.
Writes bench/results/quality.{md,json} and quality_fandisk.png.
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

import warpframe as wf
from common import RESULTS, load_mesh, machine_line, md_table, mixed_noise, write_json
from peers import PEERS, available

MODELS = ["pairs/fandisk/original.ply", "pairs/twelve/original.ply", "pairs/sharp_sphere/original.ply",
          "pairs/block/original.ply", "pairs/trim_star/original.ply", "clean/bunny_small_3k.ply",
          "clean/rockerarm_10k.ply", "clean/joint_21k.ply"]
RATIOS = [0.1, 0.2, 0.4]
WF_GRID = [{"lam": l, "nu": n, "group": g} for l, n, g in itertools.product((100.0, 1000.0), (1.0, 2.0, 4.0), ("coordinate", "vertex"))]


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
    methods = {"warpframe": (warpframe_fn, {}, WF_GRID), "warpframe (vertex group)": (warpframe_fn, {"group": "vertex"}, [])}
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
    lines = ["# Quality against peer denoisers", "", f"Machine: {machine_line()}", "",
             "Noise: impulse ratio r, impulses uniform in ±1 mean edge length along the normal, Gaussian σ = 0.2 mean edge "
             "lengths, seed 0. SNR in dB (higher is better), θ in degrees (lower is better). Tuned = best SNR on the grid in "
             "`bench/quality.py`/`bench/peers.py`.", ""]
    if missing:
        lines += [f"Unavailable here (not run): {', '.join(missing)}.", ""]
    beat_def = beat_tuned = cells = 0
    detail = []
    for model in models:
        for r in ratios:
            cells += 1
            wd = _cell(rows, model, r, "warpframe", "default")
            wt = _cell(rows, model, r, "warpframe", "tuned")
            pd = [_cell(rows, model, r, p, "default") for p in peers]
            pt = [_cell(rows, model, r, p, "tuned") for p in peers]
            ok_d = all(x is None or np.isnan(x["snr"]) or (wd["snr"] > x["snr"] and wd["theta"] < x["theta"]) for x in pd)
            ok_t = all(x is None or np.isnan(x["snr"]) or (wt["snr"] > x["snr"] and wt["theta"] < x["theta"]) for x in pt)
            beat_def += ok_d
            beat_tuned += ok_t
            noisy = _cell(rows, model, r, "noisy", "-")
            row = [model.split("/")[-2] if model.startswith("pairs") else model.split("/")[-1][:-4], f"{int(r * 100)} %",
                   f"{noisy['snr']:.1f} / {noisy['theta']:.1f}"]
            for m in ["warpframe", "warpframe (vertex group)"] + peers:
                d, t = _cell(rows, model, r, m, "default"), _cell(rows, model, r, m, "tuned")
                txt = "–" if d is None or np.isnan(d["snr"]) else f"{d['snr']:.1f} / {d['theta']:.1f}"
                if t is not None:
                    txt += f" ({t['snr']:.1f} / {t['theta']:.1f})"
                row.append(txt)
            detail.append(row)
    lines += [f"**warpframe defaults beat every peer's defaults on both SNR and θ in {beat_def} of {cells} cells; "
              f"tuned against tuned, in {beat_tuned} of {cells} cells.**", "",
              "Each entry: default SNR / θ (tuned SNR / θ).", "",
              md_table(["model", "r", "noisy", "warpframe", "warpframe vertex group"] + peers, detail), ""]
    # per-method mean over cells
    summ = []
    for m in ["noisy", "warpframe", "warpframe (vertex group)"] + peers:
        for setting in (["-"] if m == "noisy" else ["default", "tuned"]):
            sel = [x for x in rows if x["method"] == m and x["setting"] == setting and not np.isnan(x["snr"])]
            if sel:
                summ.append([m, setting, f"{np.mean([x['snr'] for x in sel]):.2f}", f"{np.mean([x['theta'] for x in sel]):.2f}",
                             f"{np.mean([x['rms'] for x in sel]):.2e}", f"{np.mean([x['seconds'] for x in sel]):.2f}"])
    lines += ["## Means over all cells", "", md_table(["method", "setting", "SNR (dB)", "θ (°)", "vertex RMS", "time (s)"], summ), ""]
    (RESULTS / "quality.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def render_figure(fig):
    from warpframe.render import render_grid

    F = fig.pop("_F")
    names = ["clean", "noisy"] + [k for k in fig if k not in ("clean", "noisy")]
    cells = [(fig[k], F) for k in names]
    rows = [cells[i:i + 5] for i in range(0, len(cells), 5)]
    titles = [names[i:i + 5] for i in range(0, len(names), 5)]
    render_grid(rows, RESULTS / "quality_fandisk.png", titles=titles, elev=25.0, azim=-50.0, size=3.2)


if __name__ == "__main__":
    main()
