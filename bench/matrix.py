"""The broad quality matrix (issue #15): warpframe's automatic parameters against every peer.

    python bench/matrix.py            # resumes: cells already in matrix*.jsonl are kept
    python bench/matrix.py --group "literature pairs" --out matrix_pairs.jsonl   # one group, beside
    python bench/matrix.py --report   # the tables from matrix*.jsonl only
    python bench/matrix.py --refresh warpframe   # re-run one method on every stored cell (the others kept)

Cells, three groups:

- **held out** (``auto_params.SPLITS["report"]``): models, seed and outlier amplitudes that the
  automatic rule was not fitted on, under every noise family of ``auto_params.FAMILIES``:
  Gaussian along the normals σ ∈ {0.05, 0.1, 0.2, 0.4} and isotropic σ ∈ {0.1, 0.3, 0.5}
  edge lengths, each alone and with 10 % and 30 % outliers;
- **literature pairs**: every noisy input of ``../shared/meshes/pairs`` as it is;
- **mixed protocol**: the earlier quality protocol (bench/quality.py: σ = 0.2 along the
  normals, 10/20/40 % impulses of ±1 edge, seed 0), where the fixed defaults were chosen.

Methods: warpframe with automatic parameters, warpframe with its fixed defaults (``auto=False``),
and every peer of ``peers.PEERS`` (library smoothers and the literature's BNF, GNF and L0), each
with its defaults; on the cells of ``TUNED_MODELS`` also tuned, the grid point of best SNR.
A method *wins* a cell against a peer when both its SNR is higher and its θ lower. Times are
wall seconds on a shared 2-core machine, not a benchmark. Writes bench/results/matrix*.jsonl (one
line per cell) and matrix.md.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import warpframe as wf
from auto_params import FAMILIES, SPLITS, noisy_input
from common import MESHES, RESULTS, load_mesh, md_table, mixed_noise, model_name, write_report
from peers import PEERS, available
from quality import MODELS as MIXED_MODELS, RATIOS as MIXED_RATIOS

#: warpframe's tuning grid: its defaults (whiteness guard on), the one intuitive knob, and the displacement mode
WF_GRID = ([{}] + [{"strength": s} for s in (0.5, 0.7, 1.4, 2.0)]
           + [{"strength": s, "displacement": d} for s in (0.7, 1.0, 1.4) for d in ("normal", "free")])
METHODS = {"warpframe": ({}, WF_GRID), "warpframe fixed": ({"auto": False}, [])}
#: held-out models that are also run tuned
TUNED_MODELS = ("twelve", "fertility_4k")
OUT = RESULTS / "matrix.jsonl"


def records():
    """Every cell recorded so far, from every matrix*.jsonl (the first record of a key)."""
    out = {}
    for p in sorted(RESULTS.glob("matrix*.jsonl")):
        for line in p.read_text().splitlines():
            if line.strip():
                rec = json.loads(line)
                out.setdefault(rec["key"], rec)
    return list(out.values())


def family_label(direction, sigma, ratio):
    return f"{direction} σ={sigma:g}" + (f" + {ratio:.0%} outliers" if ratio else "")


def group_of(direction, ratio):
    return f"{'along the normals' if direction == 'normal' else 'isotropic'}{', outliers' if ratio else ''}"


def cells():
    """(key, group, family, model, clean V, F, noisy V, tuned?) of every cell, in order."""
    cfg = SPLITS["report"]
    for rel in cfg["models"]:
        V, F = load_mesh(rel)
        for i, fam in enumerate(FAMILIES):
            amp = cfg["amplitudes"][i % 2]
            yield (f"{model_name(rel)}|{fam}", group_of(fam[0], fam[2]), family_label(*fam), model_name(rel), V, F,
                   noisy_input(V, F, fam, cfg["seed"], amp), model_name(rel) in TUNED_MODELS)
    for path in sorted((MESHES / "pairs").glob("*/noisy_*.ply")):
        rel = str(path.relative_to(MESHES))
        V, F = load_mesh(str(path.parent.relative_to(MESHES) / "original.ply"))
        yield rel, "literature pairs", path.stem, path.parent.name, V, F, load_mesh(rel)[0], False
    for rel in MIXED_MODELS:
        V, F = load_mesh(rel)
        for r in MIXED_RATIOS:
            yield (f"mixed|{model_name(rel)}|{r}", "mixed protocol", f"σ=0.2 + {r:.0%} impulses ±1", model_name(rel),
                   V, F, mixed_noise(V, F, r, sigma=0.2, amplitude=1.0, seed=0), False)


def evaluate(fn, V, F, noisy, kw):
    t = time.perf_counter()
    try:
        out = fn(noisy, F, **kw)
    except Exception as exc:  # noqa: BLE001 - a peer failing on a cell is recorded, not fatal
        return {"error": str(exc)[:200]}
    return {"snr": wf.snr(out, V), "theta": wf.normal_error(out, F, V), "seconds": time.perf_counter() - t}


def best_of(fn, V, F, noisy, grid):
    runs = [(kw, evaluate(fn, V, F, noisy, kw)) for kw in grid]
    runs = [(kw, r) for kw, r in runs if "snr" in r]
    if not runs:
        return None
    kw, r = max(runs, key=lambda x: x[1]["snr"])
    return {**r, "params": kw}


def warpframe_fn(noisy, F, **kw):
    return wf.denoise(noisy, F, **kw).vertices


def run_cell(methods, V, F, noisy, tuned):
    rec = {"noisy": {"snr": wf.snr(noisy, V), "theta": wf.normal_error(noisy, F, V)}, "default": {}, "tuned": {}}
    for name, (fn, defaults, grid) in methods.items():
        rec["default"][name] = evaluate(fn, V, F, noisy, defaults)
        if tuned and grid:
            rec["tuned"][name] = best_of(fn, V, F, noisy, [{**defaults, **g} for g in grid])
    return rec


def all_methods() -> dict:
    """name -> (function, default keywords, tuning grid) of warpframe's settings and every peer
    whose library loads here."""
    methods = {name: (warpframe_fn, kw, grid) for name, (kw, grid) in METHODS.items()}
    methods.update({p: PEERS[p] for p in PEERS if available(p)})
    return methods


def collect(group=None, out=OUT, models=None):
    methods = all_methods()
    done = {r["key"] for r in records()}
    t0 = time.time()
    for key, grp, family, model, V, F, noisy, tuned in cells():
        part = grp if grp in ("literature pairs", "mixed protocol") else "held out"
        if key in done or (group is not None and group not in (grp, part)) or (models and model not in models):
            continue
        rec = {"key": key, "group": grp, "family": family, "model": model, "n": len(V),
               **run_cell(methods, V, F, noisy, tuned)}
        with out.open("a") as f:
            f.write(json.dumps(rec, default=float) + "\n")
        print(f"{key}: {time.time() - t0:.0f} s", flush=True)


def refresh(name: str) -> None:
    """Re-run method ``name`` (defaults, and tuned where the cell is) on every cell already stored,
    keeping every other method's results; each matrix*.jsonl is rewritten in place, atomically."""
    fn, defaults, grid = all_methods()[name]
    files = {p: [json.loads(line) for line in p.read_text().splitlines() if line.strip()]
             for p in sorted(RESULTS.glob("matrix*.jsonl"))}
    where = {rec["key"]: (p, rec) for p, recs in files.items() for rec in recs}
    t0 = time.time()
    for key, _, _, _, V, F, noisy, tuned in cells():
        if key not in where:
            continue
        p, rec = where[key]
        rec["default"][name] = evaluate(fn, V, F, noisy, defaults)
        if tuned and grid:
            rec["tuned"][name] = best_of(fn, V, F, noisy, [{**defaults, **g} for g in grid])
        tmp = p.with_suffix(".tmp")  # after every cell: an interrupted refresh keeps what it did
        tmp.write_text("".join(json.dumps(r, default=float) + "\n" for r in files[p]))
        tmp.replace(p)
        print(f"{key}: {time.time() - t0:.0f} s", flush=True)


def wins(a, b):
    return "snr" in a and "snr" in b and a["snr"] > b["snr"] and a["theta"] < b["theta"]


def worse_than_input(r, noisy):
    return "snr" in r and (r["snr"] < noisy["snr"] or r["theta"] > noisy["theta"])


def win_table(recs, setting, ours, peers):
    """Per group: the cells ``ours`` wins against each peer, against all, and its losses to the input."""
    rows = []
    for group in dict.fromkeys(r["group"] for r in recs):
        sel = [r for r in recs if r["group"] == group and ours in r[setting] and r[setting][ours]]
        if not sel:
            continue
        row = [group, len(sel)]
        for p in peers:
            row.append(sum(wins(r[setting][ours], r[setting].get(p) or {}) for r in sel))
        row.append(sum(all(wins(r[setting][ours], r[setting].get(p) or {}) for p in peers) for r in sel))
        row.append(sum(worse_than_input(r[setting][ours], r["noisy"]) for r in sel))
        rows.append(row)
    return rows


def cell_lines(recs, ours, peers):
    """The held-out and pair cells that ``ours`` (defaults) does not win against every peer."""
    out = []
    for r in recs:
        me = r["default"].get(ours, {})
        lost = [p for p in peers if not wins(me, r["default"].get(p) or {})]
        bad = worse_than_input(me, r["noisy"])
        if lost or bad:
            out.append(f"- {r['model']}, {r['family']}: {me.get('snr', float('nan')):.2f} dB / "
                       f"{me.get('theta', float('nan')):.2f}° (input {r['noisy']['snr']:.2f} / "
                       f"{r['noisy']['theta']:.2f})" + (f"; not ahead of {', '.join(lost)}" if lost else "")
                       + ("; **worse than the input**" if bad else ""))
    return out


def family_table(recs, peers):
    """Per held-out noise family: warpframe's (defaults) wins against every peer at once, the
    peer it beats in the fewest cells, and its cells worse than the input."""
    rows = []
    held = [r for r in recs if r["group"] not in ("literature pairs", "mixed protocol")]
    for family in dict.fromkeys(r["family"] for r in held):
        sel = [r for r in held if r["family"] == family]
        me = [r["default"]["warpframe"] for r in sel]
        per_peer = {p: sum(wins(m, r["default"].get(p) or {}) for m, r in zip(me, sel)) for p in peers}
        least = min(per_peer, key=per_peer.get)
        rows.append((family, len(sel), sum(all(wins(m, r["default"].get(p) or {}) for p in peers)
                                           for m, r in zip(me, sel)),
                     f"{least} ({per_peer[least]})", sum(worse_than_input(m, r["noisy"]) for m, r in zip(me, sel))))
    return rows


def mean_pair(results):
    return f"{np.mean([x['snr'] for x in results]):.2f} / {np.mean([x['theta'] for x in results]):.2f}"


#: Where the stored cells were run (the records do not say): SNR and θ do not depend on the machine
#: (a refresh on another machine reproduced warpframe's cells to 0.0044 dB or degrees)
PROVENANCE = ("Every method's cells but warpframe's (automatic parameters) were run on a 2-core AMD EPYC "
              "(family 25); warpframe's were last re-run (`--refresh warpframe`) on the machine above.")


def report():
    recs = records()
    peers = [p for p in PEERS if any(p in r["default"] for r in recs)]
    head = ["group", "cells"] + peers + ["all peers", "worse than input"]
    missing = [p for p in PEERS if p not in peers]
    md = [PROVENANCE, ""] + ([f"Not run (library unavailable on this machine): {', '.join(missing)}.", ""]
                             if missing else []) + [
          "Each entry: the cells where warpframe (automatic parameters) has both the higher SNR and the lower θ "
          "than the peer; \"all peers\": against every peer at once; \"worse than input\": the cells where its SNR is "
          "lower or its θ higher than the noisy input's.", ""]
    for ours in METHODS:
        md += [f"## {ours}, defaults against defaults", "", md_table(head, win_table(recs, "default", ours, peers)), ""]
    md += ["## warpframe tuned against tuned (held-out models " + ", ".join(TUNED_MODELS) + ")", "",
           md_table(head, win_table(recs, "tuned", "warpframe", peers)), ""]
    md += ["## Per noise family, held-out cells (defaults against defaults)", "",
           md_table(["family", "cells", "ahead of every peer", "the peer it beats least (cells)", "worse than input"],
                    family_table(recs, peers)), ""]
    md += ["## Means per group (defaults): SNR dB / θ°", ""]
    names = list(METHODS) + peers
    rows = []
    for group in dict.fromkeys(r["group"] for r in recs):
        sel = [r for r in recs if r["group"] == group]
        row = [group, mean_pair([r["noisy"] for r in sel])]
        for m in names:
            ok = [r["default"][m] for r in sel if "snr" in r["default"].get(m, {})]
            row.append(mean_pair(ok) if ok else "–")
        rows.append(row)
    md += [md_table(["group", "noisy"] + names, rows), "",
           "## Cells not won against every peer, or worse than the input (warpframe, defaults)", ""]
    md += cell_lines(recs, "warpframe", peers)
    md += ["", "## Against the published outputs of GCN-Denoiser (Shen et al. 2022), on its own inputs", "",
           "`reference_gcn_denoiser.ply` beside the noisy input in ../shared/meshes/pairs, scored here as every "
           "other result (SNR dB / θ°); warpframe's defaults from the literature-pairs cells above.", "",
           md_table(["input", "noisy", "GCN-Denoiser (published)", "warpframe", "GNF"], gcn_rows(recs))]
    write_report("matrix.md", "Quality matrix: automatic parameters against every peer", md)


def gcn_rows(recs):
    """(input, noisy, GCN-Denoiser, warpframe, GNF) of every pair with a published GCN-Denoiser output."""
    by_key = {r["key"]: r for r in recs}
    rows = []
    for ref in sorted((MESHES / "pairs").glob("*/reference_gcn_denoiser.ply")):
        V, F = load_mesh(str(ref.parent.relative_to(MESHES) / "original.ply"))
        out = load_mesh(str(ref.relative_to(MESHES)))[0]
        for noisy in sorted(ref.parent.glob("noisy_*.ply")):
            rec = by_key.get(str(noisy.relative_to(MESHES)))
            if rec is not None:
                pair = lambda r: f"{r['snr']:.2f} / {r['theta']:.2f}"  # noqa: E731
                rows.append([f"{ref.parent.name}/{noisy.name}", pair(rec["noisy"]),
                             pair({"snr": wf.snr(out, V), "theta": wf.normal_error(out, F, V)}),
                             pair(rec["default"]["warpframe"]), pair(rec["default"]["GNF"])])
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--report", action="store_true", help="only the tables, from matrix*.jsonl")
    ap.add_argument("--group", default=None,
                    help="collect only this group of cells (or 'held out': every group of the held-out split)")
    ap.add_argument("--out", default=OUT.name, help="the file (in bench/results) that this run appends to")
    ap.add_argument("--models", default="", help="comma-separated model names: collect only their cells")
    ap.add_argument("--refresh", default=None, metavar="METHOD",
                    help="re-run this method on every stored cell, keeping the others' results")
    args = ap.parse_args()
    if args.refresh:
        refresh(args.refresh)
    elif not args.report:
        collect(args.group, RESULTS / args.out, [m for m in args.models.split(",") if m])
    report()


if __name__ == "__main__":
    main()
