"""Folded faces with and without the fold guard, on the literature pairs and the real scans.

    python bench/folds.py

A fold is a face whose normal points against the surface around it (`metrics.folded_faces`).
Each input is denoised with the defaults (no guard) and with `unfold=True`, from the same solve.
For the literature pairs and the demo's CAD part the SNR and θ against the clean original are
given too. Writes bench/results/folds.{md,json}.
"""

from __future__ import annotations

import time

import numpy as np

import warpframe as wf
from common import MESHES, load_mesh, md_table, write_json, write_report
from warpframe.demo import NOISE
from warpframe.meshes import cad_part
from warpframe.metrics import folded_faces
from warpframe.refine import unfold

#: (noisy input, clean original or None)
INPUTS = [("pairs/bunny/noisy_gauss0.2.ply", "pairs/bunny/original.ply"),
          ("pairs/fandisk/noisy_gauss0.7.ply", "pairs/fandisk/original.ply"),
          ("pairs/nicolo/noisy_gauss0.2.ply", "pairs/nicolo/original.ply"),
          ("pairs/julius/noisy_gauss0.2.ply", "pairs/julius/original.ply"),
          ("pairs/trim_star/noisy_0.5.ply", "pairs/trim_star/original.ply"),
          ("pairs/twelve/noisy_impulsive0.5.ply", "pairs/twelve/original.ply"),
          ("real/iron_scan.ply", None), ("real/angel_scan.ply", None), ("real/rabbit_scan.ply", None)]


def inputs():
    """(name, noisy vertices, faces, clean vertices or None): the demo's CAD part, then the shared files."""
    C, F = cad_part(28)
    yield "demo CAD part (seed 0)", wf.add_mixed_noise(C, F, seed=0, **NOISE)[0], F, C
    for noisy_rel, clean_rel in INPUTS:
        if (MESHES / noisy_rel).exists():
            V, F = load_mesh(noisy_rel)
            yield noisy_rel, V, F, (load_mesh(clean_rel)[0] if clean_rel else None)


def main():
    recs, rows = [], []
    for noisy_rel, V, F, C in inputs():
        dn = wf.Denoiser(F, len(V))
        raw = dn.denoise(V).vertices
        t = time.perf_counter()
        guarded = unfold(V, raw, dn.topology)  # what unfold=True runs after the same stages
        seconds = time.perf_counter() - t
        assert np.array_equal(guarded, dn.denoise(V, unfold=True).vertices)
        before = folded_faces(V, F)
        r = {"input": noisy_rel, "n": len(V), "input_folds": int(before.sum()),
             "folds_without_guard": int(folded_faces(raw, F).sum()),
             "new_folds_without_guard": int((folded_faces(raw, F) & ~before).sum()),
             "folds_with_guard": int(folded_faces(guarded, F).sum()),
             "vertices_moved_by_guard": int(np.any(guarded != raw, axis=1).sum()), "guard_seconds": seconds}
        if C is not None:
            r.update(snr=[wf.snr(raw, C), wf.snr(guarded, C)],
                     theta=[wf.normal_error(raw, F, C), wf.normal_error(guarded, F, C)])
        print(r, flush=True)
        recs.append(r)
        q = (lambda k: f"{r[k][0]:.2f} → {r[k][1]:.2f}") if C is not None else (lambda k: "—")
        rows.append([noisy_rel, r["n"], r["input_folds"], f"{r['folds_without_guard']} ({r['new_folds_without_guard']} new)",
                     r["folds_with_guard"], r["vertices_moved_by_guard"], f"{seconds:.2f}", q("snr"), q("theta")])
    table = md_table(["input", "n", "folds in the input", "folds, no guard", "folds, guard", "vertices moved",
                      "guard (s)", "SNR dB: no guard → guard", "θ °: no guard → guard"], rows)
    write_report("folds.md", "Folded faces and the fold guard", [
        "Defaults otherwise (backend auto, float32). A fold is a face whose normal points against the sum of "
        "its corners' vertex normals; \"new\": not folded in the input. The guard moves the vertices of new "
        "folds to the mean of their neighbours (at most 10 rounds), then gives any still folded neighbourhood "
        "the input's positions; the input's own folds are left as they are.", "", table])
    write_json("folds.json", recs)


if __name__ == "__main__":
    main()
