"""Reproduce the paper's experiments (§3, Table 2): ℓ2, ℓ1 and ℓ1+ℓ2 models, each at its best ν.

    python bench/paper.py

Cases (the paper's noise; what it leaves open is fixed here and said in the report):
- surfaces: elephant and Stanford bunny (shared meshes), displaced along the normals, r = 20 %,
  μ = 0, σ = 0.005 of the bounding-box diagonal, impulses uniform in ±0.02 of the diagonal;
- functions on surfaces: Ω1 (unit sphere, S1 = 1 + x⁸ + e^{2y³} + e^{2z²} + 10xyz) and Ω2 (the
  "twelve" model, S2 = [1, 0, 0]), r = 40 %, σ = 0.2, random-valued impulses in [min, max];
- graph data: two generated images ("slope" ramp, piecewise-constant "cartoon") mapped onto a
  sphere-sampled graph, r = 20 %, σ = 0.02.
The three models are the paper's (odd_weight = 1, no refine stages). One more column, "beyond",
is warpframe's ℓ1+ℓ2 without the odd rows (odd_weight = 0), with the normal-only displacement on
surfaces, at its best (λ, ν) on the same grid.
SNR as the paper defines it (surfaces normalised first). Writes bench/results/paper.{md,json}
and paper_figures.png.
"""

from __future__ import annotations

import numpy as np

import warpframe as wf
from common import RESULTS, load_mesh, md_table, write_json, write_report
from warpframe.meshes import icosphere, sphere_function
from warpframe.metrics import vertex_normals

NU_GRID = {"l2": [0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2], "l1": [0.5, 1.0, 2.0, 4.0, 8.0], "l1+l2": [0.5, 1.0, 2.0, 4.0, 8.0]}
#: λ matters only for ℓ1+ℓ2; the grid holds the paper's two values and a larger one.
LAM_GRID = [0.8, 11.0, 100.0]
PAPER = {"elephant": (42.858, 43.064, 45.035), "bunny": (43.027, 43.356, 44.876), "Ω1": (42.024, 42.410, 45.565),
         "Ω2": (40.674, 40.787, 43.035), "Slope": (28.688, 29.647, 31.231), "Cartoon": (29.063, 29.953, 31.087)}


def images(V):
    """Two images on the sphere through longitude/latitude: a ramp and a piecewise-constant cartoon."""
    lon = np.arctan2(V[:, 1], V[:, 0]) / (2 * np.pi) + 0.5
    lat = np.arccos(np.clip(V[:, 2], -1, 1)) / np.pi
    slope = lon.copy()
    cartoon = np.full(len(V), 0.2)
    cartoon[(lat - 0.5) ** 2 + ((lon - 0.5) * 2) ** 2 < 0.09] = 0.9  # a face
    cartoon[((lat - 0.4) ** 2 + ((lon - 0.42) * 2) ** 2 < 0.004) | ((lat - 0.4) ** 2 + ((lon - 0.58) * 2) ** 2 < 0.004)] = 0.0  # eyes
    cartoon[(lat > 0.75)] = 0.5  # a body
    return {"Slope": slope, "Cartoon": cartoon}


def cases():
    out = []
    for name, rel in [("elephant", "clean/elephant_6k.ply"), ("bunny", "clean/bunny_stanford_35k.ply")]:
        V, F = load_mesh(rel)
        noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.005, amplitude=0.02, scale="bbox", seed=0)
        out.append((name, "surface", V, F, V, noisy, 11.0))
    V, F = icosphere(5)
    s1 = sphere_function(V)
    noisy, _ = wf.add_mixed_noise_field(s1, impulse_ratio=0.4, sigma=0.2, seed=0)
    out.append(("Ω1", "field", V, F, s1, noisy, 11.0))
    V, F = load_mesh("pairs/twelve/original.ply")
    s2 = np.tile([1.0, 0.0, 0.0], (len(V), 1))
    noisy, _ = wf.add_mixed_noise_field(s2, impulse_ratio=0.4, sigma=0.2, seed=0)
    out.append(("Ω2", "field", V, F, s2, noisy, 11.0))
    V, F = icosphere(5)
    for name, img in images(V).items():
        noisy, _ = wf.add_mixed_noise_field(img, impulse_ratio=0.2, sigma=0.02, seed=0)
        out.append((name, "field", V, F, img, noisy, 0.8))
    return out


def field_snr(x, t):
    return float(-20 * np.log10(np.linalg.norm(x - t) / np.linalg.norm(t)))


#: the paper's model, and the "beyond" variant, as keywords of denoise / denoise_field
PAPER_MODEL = {"surface": {"odd_weight": 1.0, "polish": 0, "displacement": "free"}, "field": {"odd_weight": 1.0}}
BEYOND = {"surface": {"odd_weight": 0.0, "polish": 0, "displacement": "normal"}, "field": {"odd_weight": 0.0}}


def main():
    rows, recs, figs = [], [], []
    for name, kind, V, F, truth, noisy, lam in cases():
        snr = (lambda x: wf.snr(x, truth)) if kind == "surface" else (lambda x: field_snr(x, truth))
        fn = wf.denoise if kind == "surface" else wf.denoise_field
        best = {}
        for fid in ("l2", "l1", "l1+l2", "beyond"):
            model = BEYOND[kind] if fid == "beyond" else PAPER_MODEL[kind]
            fidelity = "l1+l2" if fid == "beyond" else fid
            for nu in NU_GRID[fidelity]:
                for lm in (LAM_GRID if fidelity == "l1+l2" else [lam]):
                    res = fn(noisy, F, lam=lm, nu=nu, fidelity=fidelity, **model)
                    s = snr(res.vertices)
                    recs.append({"case": name, "fidelity": fid, "nu": nu, "lam": lm, "snr": s, **model})
                    if fid not in best or s > best[fid][0]:
                        best[fid] = (s, nu, res.vertices, lm)
        p = PAPER[name]
        rows.append([name, f"{snr(noisy):.2f}"] + [f"{best[f][0]:.2f} (ν={best[f][1]:g})" for f in ("l2", "l1")]
                    + [f"{best[f][0]:.2f} (ν={best[f][1]:g}, λ={best[f][3]:g})" for f in ("l1+l2", "beyond")]
                    + [f"{p[0]:.2f} / {p[1]:.2f} / {p[2]:.2f}", "yes" if best["l1+l2"][0] > best["l1"][0] > best["l2"][0] else "no"])
        print(rows[-1], flush=True)
        if kind == "surface":
            figs.append((name, [(truth, F), (noisy, F), (best["l1+l2"][2], F), (best["beyond"][2], F)]))
        else:
            off = lambda f: V + (np.atleast_2d(f.T).T if f.ndim == 2 else f[:, None] * 0.3) * vertex_normals(V, F)  # noqa: E731
            figs.append((name, [(off(truth), F), (off(noisy), F), (off(best["l1+l2"][2]), F), (off(best["beyond"][2]), F)]))
    write_json("paper.json", recs)
    md = ["Best SNR (dB) of each model over its ν grid; the paper's Table 2 values (ℓ2 / ℓ1 / ℓ1+ℓ2) beside them. "
          "The paper gives neither the impulse amplitude for surfaces nor its normalisation or image data, so absolute "
          "values are not comparable; the ordering is.", "",
          "Choices made here: surface impulses uniform in ±0.02 of the bbox diagonal (σ = 0.005 of it); fields get "
          "random-valued impulses in [min, max] of each column; ℓ1+ℓ2 takes the best of λ ∈ {0.8, 11, 100} (the paper "
          "uses 11, and 0.8 for the graph data); the ν grids are in `bench/paper.py`. SNR of a function is computed on "
          "its values, as the paper does for Ω1, Ω2 and the graph data.", "",
          "\"beyond\": ℓ1+ℓ2 with odd_weight = 0 (the first-difference rows dropped) and, on surfaces, the normal-only "
          "displacement; same grids.", "",
          md_table(["case", "noisy", "ℓ2", "ℓ1", "ℓ1+ℓ2", "beyond", "paper ℓ2 / ℓ1 / ℓ1+ℓ2", "ℓ1+ℓ2 > ℓ1 > ℓ2"], rows), ""]
    write_report("paper.md", "The paper's experiments (Table 2)", md)
    from warpframe.render import render_grid

    render_grid([m for _, m in figs], RESULTS / "paper_figures.png",
                titles=[[f"{n}: clean", "noisy", "ℓ1+ℓ2", "beyond"] for n, _ in figs], size=2.8)


if __name__ == "__main__":
    main()
