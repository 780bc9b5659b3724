"""The default solver's work at every size: W/Wᵀ pairs and time to the default stopping rule.

    python bench/bounded_work.py [--baseline PKGDIR] [--baseline-max-n N] [--sizes ...] [--quick]

One default ``wf.denoise(noisy, faces)`` per case (backend auto, float32, the refine stages,
kernels warm): icospheres at 10·4^k + 2 vertices and a torus lattice otherwise (up to 4M), the
shared models and the real scans, under the four noise families of bench/first_step.py (mixed,
low, light impulses, tangential; seed 2, a seed neither the first step nor the defaults were
fitted on), and the real scans and the literature pair also as they are. The issue's bound:
400 pairs (iterations plus certificate checks) to the certified relative gap 1e-4.

``--baseline PKGDIR`` runs the same cases, one after the other in the same run, with the
package installed in PKGDIR, on the very same noisy inputs (cases up to ``--baseline-max-n``
vertices). Writes bench/results/bounded_work.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from common import (MESHES, RESULTS, load_mesh, md_table, mesh_of_size, model_name, run_in_package, write_json,
                    write_report)
from first_step import FAMILIES, noisy

SIZES = (10242, 40962, 163842, 655362, 2621442, 4000000)
SHARED = ["pairs/bunny/original.ply", "clean/armadillo_43k.ply", "pairs/fandisk/original.ply",
          "real/rabbit_scan.ply", "real/angel_scan.ply", "real/iron_scan.ply"]
AS_IS = ["pairs/bunny/noisy_gauss0.2.ply", "real/rabbit_scan.ply", "real/angel_scan.ply", "real/iron_scan.ply"]
BOUND = 400
SEED = 2


def cases(sizes, quick: bool):
    """(name, n, family, noisy vertices, faces) of every case."""
    for n in sizes:
        V, F = mesh_of_size(n)
        kind = "icosphere" if any(10 * 4**k + 2 == n for k in range(12)) else "torus"
        for fam in FAMILIES if not quick else FAMILIES[:2]:
            yield f"{kind} {len(V):,}", len(V), fam, noisy(V, F, fam, SEED), F
    for rel in SHARED:
        if (MESHES / rel).exists():
            V, F = load_mesh(rel)
            for fam in FAMILIES if not quick else FAMILIES[:1]:
                yield model_name(rel), len(V), fam, noisy(V, F, fam, SEED), F
    for rel in AS_IS:
        if (MESHES / rel).exists():
            V, F = load_mesh(rel)
            name = model_name(rel) + (" (literature noisy)" if rel.startswith("pairs/") else "")
            yield name, len(V), "as it is", V, F


def measure(items) -> list[dict]:
    """One default denoise per (key, noisy, faces)."""
    import warpframe as wf

    wf.denoise(np.eye(3), np.array([[0, 1, 2]]))  # load the kernel modules before timing
    out = []
    for key, Vn, F in items:
        t = time.perf_counter()
        r = wf.denoise(Vn, F)
        rec = {"key": key, "seconds": time.perf_counter() - t, "pairs": r.operator_applications,
               "converged": bool(r.converged), "gap": r.gap[-1] if r.gap else None, "backend": r.backend,
               "solves": getattr(r, "solves", 1)}
        print(json.dumps(rec), flush=True)
        out.append(rec)
    return out


def fmt(r) -> str:
    if r is None:
        return "—"
    solves = f" in {r['solves']} solves" if r.get("solves", 1) > 1 else ""
    return f"{r['pairs']}{solves}{'' if r['converged'] else ' (not converged)'} / {r['seconds']:.2f} s"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--quick", action="store_true", help="two noise families on the sizes, one on the models")
    ap.add_argument("--baseline", help="a directory holding an installed earlier warpframe")
    ap.add_argument("--baseline-label", default="baseline")
    ap.add_argument("--baseline-max-n", type=int, default=700_000)
    ap.add_argument("--reuse-baseline", action="store_true",
                    help="take the baseline column from the bounded_work.json of an earlier run of the same cases")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--mesh-dir", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        keys = sorted(p.stem for p in Path(a.mesh_dir).glob("*.npz"))
        items = []
        for k in keys:
            with np.load(Path(a.mesh_dir) / f"{k}.npz") as z:
                items.append((k, z["V"], z["F"]))
        measure(items)
        return
    meta, items = [], []
    for i, (name, n, fam, Vn, F) in enumerate(cases([int(s) for s in a.sizes.split(",")], a.quick)):
        meta.append({"key": f"{i:03d}", "case": name, "n": n, "family": fam})
        items.append((f"{i:03d}", Vn, F))
    base = {}
    if a.reuse_baseline:
        old = json.loads((RESULTS / "bounded_work.json").read_text())
        if [(r["case"], r["n"], r["family"]) for r in old] != [(m["case"], m["n"], m["family"]) for m in meta]:
            raise SystemExit("--reuse-baseline: bounded_work.json holds other cases; run --baseline instead")
        base = {m["key"]: r["baseline"] for m, r in zip(meta, old) if r["baseline"]}
    elif a.baseline:
        arrays = {k: {"V": Vn, "F": F} for (k, Vn, F), m in zip(items, meta) if m["n"] <= a.baseline_max_n}
        base = {r["key"]: r for r in run_in_package(__file__, a.baseline, arrays, [])}
    new = {r["key"]: r for r in measure(items)}
    rows, recs = [], []
    for m in meta:
        b, r = base.get(m["key"]), new[m["key"]]
        recs.append({**m, "this_tree": r, "baseline": b})
        rows.append([m["case"], f"{m['n']:,}", m["family"], fmt(b), fmt(r), f"{r['gap']:.1e}" if r["gap"] else ""])
    worst = max(r["this_tree"]["pairs"] for r in recs)
    unconverged = [f"{r['case']} ({r['family']})" for r in recs if not r["this_tree"]["converged"]]
    over = [f"{r['case']} ({r['family']}): {r['this_tree']['pairs']}" for r in recs if r["this_tree"]["pairs"] > BOUND]
    write_report("bounded_work.md", "The default solver's work at every size", [
        f"Command: `python bench/bounded_work.py{' --quick' if a.quick else ''}"
        f"{' --baseline PKGDIR' if a.baseline else ''}{' --reuse-baseline' if a.reuse_baseline else ''}`. "
        "One default `wf.denoise` per case (backend "
        f"{next(iter(new.values()))['backend']}, float32, refine stages included, kernels warm); noise seed {SEED}. "
        "Each cell: W/Wᵀ pairs (iterations and certificate checks) to the default stopping rule, the certified "
        "relative gap 1e-4, and the wall time of the whole denoise." + (
            f" Baseline: {a.baseline_label}, on the same inputs, cases up to {a.baseline_max_n:,} vertices"
            + (" (measured in an earlier run of this script, on this machine)." if a.reuse_baseline else ".")
            if base else ""), "",
        md_table(["case", "n", "noise", a.baseline_label if base else "baseline", "this tree",
                  "certified gap at stop"], rows), "",
        f"This tree: at most **{worst}** pairs over {len(recs)} cases (bound {BOUND}); "
        + (f"over the bound: {'; '.join(over)}. " if over else "every case within the bound. ")
        + (f"Not converged: {', '.join(unconverged)}." if unconverged else "Every case converged.")])
    write_json("bounded_work.json", recs)


if __name__ == "__main__":
    main()
