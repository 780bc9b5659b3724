"""An idea measured, not built: keep the strength-1 tangential moves when the guard weakens a free displacement.

    python bench/tangential_split.py

When the whiteness guard weakens a denoise with ``displacement="free"``, the halvings weaken the
tangential repair together with the detail across the surface. The alternative measured here
keeps the kept (weaker) result's heights and takes its tangential moves from the strength-1
result: ``S_kept + T(S_1 − S_kept)``, with T the projection onto the tangent planes of the kept
result's vertex normals. It is scored on the cells where the guard weakens a free displacement:
tangential jitter alone (``off_model.NOISES[1]``, seed ``off_model.SEED``) and isotropic
σ = 0.1 (the quality matrix's report seed and amplitude), on eight shared models. Writes
bench/results/tangential_split.md (docs/design.md §8 says why it is not built).
"""

from __future__ import annotations

import numpy as np

import warpframe as wf
from warpframe.metrics import vertex_normals
from auto_params import SPLITS, noisy_input
from common import load_mesh, md_table, model_name, write_report
from off_model import NOISES, noisy_inputs

MODELS = ("clean/dragon_12k.ply", "clean/armadillo_43k.ply", "clean/bunny_stanford_35k.ply", "clean/fandisk_7k.ply",
          "clean/elephant_cgal_3k.ply", "clean/octaflower_18k.ply", "clean/joint_21k.ply", "pairs/block/original.ply")


def split_tangential(kept: np.ndarray, full: np.ndarray, faces) -> np.ndarray:
    """``kept`` with the tangential part of ``full − kept`` added (the tangent planes of ``kept``)."""
    n = vertex_normals(kept, faces)
    d = full - kept
    return kept + d - np.sum(d * n, axis=1, keepdims=True) * n


def main() -> None:
    cfg = SPLITS["report"]
    rows = []
    for rel in MODELS:
        V, F = load_mesh(rel)
        inputs = {"tangential σ=0.2": noisy_inputs(V, F)[NOISES[1]],
                  "isotropic σ=0.1": noisy_input(V, F, ("isotropic", 0.1, 0.0), cfg["seed"], cfg["amplitudes"][0])}
        for name, X in inputs.items():
            guarded = wf.denoise(X, F)
            if guarded.solves == 1 or guarded.params["displacement"] != "free":
                continue
            full = wf.denoise(X, F, strength=1.0).vertices.astype(np.float64)
            kept = guarded.vertices.astype(np.float64)
            results = [X, full, kept, split_tangential(kept, full, F)]
            rows.append([model_name(rel), name, f"{guarded.params['strength']:g}"]
                        + [f"{wf.snr(y, V):.2f} / {wf.normal_error(y, F, V):.2f}" for y in results])
            print(rows[-1], flush=True)
    md = ["Defaults, backend auto; SNR dB / θ° of the input, of strength 1, of the guard's result, and of the guard's "
          "result with the strength-1 tangential moves. Only the cells where the guard weakens a free displacement.",
          "", md_table(["model", "noise", "strength kept", "input", "strength 1", "guard", "guard + strength-1 "
                        "tangential moves"], rows)]
    write_report("tangential_split.md", "Keeping the strength-1 tangential moves under the guard (not built)", md)


if __name__ == "__main__":
    main()
