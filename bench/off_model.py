"""Noise models that no rule or threshold was fitted on: is the result still no worse than the input?

    python bench/off_model.py [--baseline PKGDIR --baseline-label LABEL]
    python bench/off_model.py --report     # the tables again from bench/results/off_model.json

The automatic parameters and the whiteness guard were fitted on Gaussian noise along the normals
and isotropic Gaussian noise, σ ≥ 0.05 edge lengths, with or without outliers
(``auto_params.FAMILIES``). This script denoises the shared models, with defaults, under five
noise models outside that set, each scaled in the model's mean edge length L̄:

- along the normals, Gaussian σ = 0.02 (below the fitted range: a good scan);
- tangential jitter only, Gaussian σ = 0.2 per tangent direction (the surface itself unmoved);
- along the normals, Laplace-distributed, deviation 0.1 (heavier tails than Gaussian);
- along the normals, uniform, deviation 0.15 (lighter tails);
- isotropic Gaussian σ = 0.05 (below the fitted isotropic range).

Normals are the clean mesh's vertex normals; one seed per model. It reports SNR and θ of the
input and of each result, the strength the guard kept and its solves, and counts the cells worse
than the input (lower SNR or higher θ). ``--baseline PKGDIR`` runs an earlier warpframe (``pip
install --no-deps --target PKGDIR <checkout>``) on the very same inputs, in a fresh interpreter.
Writes bench/results/off_model.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from common import RESULTS, load_mesh, md_table, model_name, run_in_package, write_json, write_report

MODELS = ("clean/dragon_12k.ply", "clean/armadillo_43k.ply", "clean/bunny_stanford_35k.ply", "clean/fandisk_7k.ply",
          "clean/elephant_cgal_3k.ply", "pairs/nicolo/original.ply", "clean/octaflower_18k.ply",
          "clean/joint_21k.ply", "clean/fertility_4k.ply", "pairs/block/original.ply")
NOISES = ("normal σ=0.02", "tangential σ=0.2", "Laplace along the normals, 0.1", "uniform along the normals, 0.15",
          "isotropic σ=0.05")
SEED = 77


def noisy_inputs(V, F, seed: int = SEED) -> dict:
    """{noise name: noisy vertices} for one clean model, every noise of ``NOISES`` in order."""
    import warpframe as wf
    from warpframe.metrics import mean_edge_length, vertex_normals

    rng = np.random.default_rng(seed)
    N = vertex_normals(V, F)
    L = mean_edge_length(V, wf.build_topology(F, len(V)))
    n = len(V)
    tangent = rng.standard_normal((n, 3))  # the draws in this order: the committed results' inputs
    tangent -= np.sum(tangent * N, axis=1, keepdims=True) * N
    low, laplace, uniform = (0.02 * rng.standard_normal(n), 0.1 / np.sqrt(2.0) * rng.laplace(size=n),
                             0.15 * np.sqrt(3.0) * rng.uniform(-1.0, 1.0, n))
    isotropic = 0.05 * L * rng.standard_normal((n, 3))

    def along(h):
        return V + (L * h)[:, None] * N

    return dict(zip(NOISES, (along(low), V + 0.2 * L * tangent, along(laplace), along(uniform), V + isotropic)))


def score(mesh_dir: str) -> list[dict]:
    """Denoise every stored input with defaults (the warpframe on the path)."""
    import warpframe as wf

    rows = []
    for path in sorted(Path(mesh_dir).glob("*.npz"), key=lambda p: int(p.stem)):
        with np.load(path) as z:
            V, F, X, meta = z["V"], z["F"], z["X"], json.loads(str(z["meta"]))
        res = wf.denoise(X, F)
        rows.append({**meta, "snr": wf.snr(res.vertices, V), "theta": wf.normal_error(res.vertices, F, V),
                     "strength": res.params["strength"], "solves": res.solves, "pairs": res.operator_applications})
    return rows


def inputs() -> dict:
    """{index: arrays} of every cell: the clean model, its faces, the noisy input and its labels."""
    import warpframe as wf

    cells = {}
    for rel in MODELS:
        V, F = load_mesh(rel)
        for name, X in noisy_inputs(V, F).items():
            meta = {"model": model_name(rel), "noise": name, "snr0": wf.snr(X, V), "theta0": wf.normal_error(X, F, V)}
            cells[str(len(cells))] = {"V": V, "F": F, "X": X, "meta": json.dumps(meta)}
    return cells


def worse(r) -> bool:
    return r["snr"] < r["snr0"] or r["theta"] > r["theta0"]


def report(new: list[dict], base: list[dict] | None, label: str) -> None:
    runs = [("this tree", new)] + ([(label, base)] if base else [])
    head = ["model", "noise", "input SNR / θ"] + [f"{name}: SNR / θ (strength, solves)" for name, _ in runs]
    rows = []
    for i, r in enumerate(new):
        row = [r["model"], r["noise"], f"{r['snr0']:.2f} / {r['theta0']:.2f}"]
        for _, rs in runs:
            x = rs[i]
            row.append(f"{x['snr']:.2f} / {x['theta']:.2f} ({x['strength']:g}, {x['solves']})"
                       + (" **worse**" if worse(x) else ""))
        rows.append(row)
    per = []
    for noise in NOISES:
        sel = [[x for x in rs if x["noise"] == noise] for _, rs in runs]
        per.append([noise, f"{np.mean([x['snr0'] for x in sel[0]]):.2f} / {np.mean([x['theta0'] for x in sel[0]]):.2f}"]
                   + [f"{sum(worse(x) for x in xs)} ({np.mean([x['snr'] for x in xs]):.2f} / "
                      f"{np.mean([x['theta'] for x in xs]):.2f})" for xs in sel])
    per.append(["all", ""] + [sum(worse(x) for x in rs) for _, rs in runs])
    md = [f"Command: `python bench/off_model.py{' --baseline PKGDIR --baseline-label ' + label if base else ''}`. "
          f"Defaults (automatic parameters, whiteness guard), backend auto; {len(MODELS)} shared models, "
          f"seed {SEED}; noise levels in each model's mean edge length.", "",
          "## Cells worse than the input (lower SNR or higher θ), and the mean SNR dB / θ°", "",
          md_table(["noise", "input"] + [name for name, _ in runs], per), "", "## Every cell", "", md_table(head, rows)]
    write_report("off_model.md", "Noise models outside the fit", md)
    write_json("off_model.json", {"this_tree": new, "baseline": base, "baseline_label": label})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="a directory holding an installed earlier warpframe")
    ap.add_argument("--baseline-label", default="baseline", help="how the tables name the baseline")
    ap.add_argument("--report", action="store_true", help="only rewrite the tables from off_model.json")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--mesh-dir", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        for row in score(a.mesh_dir):
            print(json.dumps(row, default=float), flush=True)
        return
    if a.report:
        d = json.loads((RESULTS / "off_model.json").read_text())
        report(d["this_tree"], d["baseline"], d["baseline_label"])
        return
    cells = inputs()
    base = run_in_package(str(Path(__file__).resolve()), a.baseline, cells, []) if a.baseline else None
    new = run_in_package(str(Path(__file__).resolve()), str(Path(__file__).resolve().parents[1]), cells, [])
    for r in new:
        print(r, file=sys.stderr)
    report(new, base, a.baseline_label)


if __name__ == "__main__":
    main()
