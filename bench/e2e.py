"""End-to-end wall time against peers, and a default-tolerance denoise at 4M vertices.

    python bench/e2e.py

Shared bunny (35k) and armadillo (43k) under the quality protocol's noise (20 % impulses within
±1 mean edge, Gaussian σ = 0.2 edges, seed 0): warpframe with its defaults (backend "auto",
timed warm: the kernel modules are loaded before the clock starts, and the table build, upload,
solve and download are all inside it) against MeshLib's meshDenoiseViaNormals and PyMeshLab's
two-step smoothing with their defaults. Then a 4M-vertex torus denoised to the default
tolerance on the CPU. Writes bench/results/e2e.{md,json}.
"""

from __future__ import annotations

import time

import numpy as np

import warpframe as wf
from common import load_mesh, md_table, mixed_noise, write_json, write_report
from peers import meshlib_normals, pymeshlab_two_step
from warpframe.benchmark import peak_rss_mb
from warpframe.meshes import torus

MODELS = ["clean/bunny_stanford_35k.ply", "clean/armadillo_43k.ply"]


def timed(fn, *a, **kw):
    t = time.perf_counter()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t


def main():
    rows, recs = [], []
    wf.denoise(np.eye(3), np.array([[0, 1, 2]]))  # load the kernel modules before timing
    for rel in MODELS:
        V, F = load_mesh(rel)
        noisy = mixed_noise(V, F, 0.2, seed=0)
        runs = [("noisy", noisy, 0.0)]
        res, t = timed(wf.denoise, noisy, F)
        runs.append((f"warpframe ({res.backend})", res.vertices, t))
        out, t = timed(meshlib_normals, noisy, F)
        runs.append(("MeshLib meshDenoiseViaNormals", out, t))
        out, t = timed(pymeshlab_two_step, noisy, F)
        runs.append(("PyMeshLab two-step", out, t))
        for name, out, t in runs:
            r = {"model": rel, "n": len(V), "method": name, "seconds": t, "snr": wf.snr(out, V), "theta": wf.normal_error(out, F, V)}
            recs.append(r)
            rows.append([rel.split("/")[-1], len(V), name, f"{t:.2f}", f"{r['snr']:.2f}", f"{r['theta']:.2f}"])
        print(rows[-4:], flush=True)
    # 4M vertices to the default tolerance
    V, F = torus(2500, 1600)
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=0)
    res, t = timed(wf.denoise, noisy, F)
    big = {"n": len(V), "seconds_total": t, "solver_seconds": res.seconds, "backend": res.backend,
           "outer": res.outer_iterations, "inner": res.inner_iterations, "converged": res.converged,
           "snr_before": wf.snr(noisy, V), "snr_after": wf.snr(res.vertices, V), "peak_rss_mb": peak_rss_mb()}
    print(big, flush=True)
    write_json("e2e.json", {"peers": recs, "large": big})
    md = ["Defaults everywhere; warpframe timed warm (kernel modules loaded), including its table build.", "",
          md_table(["model", "n", "method", "wall time (s)", "SNR (dB)", "θ (°)"], rows), "",
          f"4M vertices (torus lattice, {big['n']} vertices, same noise), default parameters and tolerance: "
          f"{big['seconds_total']:.1f} s in all ({big['backend']}; {big['outer']} outer / {big['inner']} APG iterations, "
          f"converged: {big['converged']}), SNR {big['snr_before']:.2f} → {big['snr_after']:.2f} dB, "
          f"peak host RSS {big['peak_rss_mb']:.0f} MB."]
    write_report("e2e.md", "End to end", md)


if __name__ == "__main__":
    main()
