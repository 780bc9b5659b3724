"""What a reusable Denoiser saves on a parameter sweep: the same grid of settings solved by
one-shot ``wf.denoise`` calls (topology, renumbering, device tables and power iteration for
every call) and by one ``wf.Denoiser`` for the mesh, back to back in one run, per backend.

    python bench/reuse.py [--quick]

Writes bench/results/reuse.{md,json}.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import warpframe as wf
from common import MESHES, load_mesh, md_table, mixed_noise, write_json, write_report
from warpframe.meshes import icosphere

GRID = [{"lam": lam, "nu": nu} for lam in (30.0, 100.0) for nu in (4.0, 6.0, 8.0)]


def sweep_one_shot(noisy, F, backend, **common):
    return [wf.denoise(noisy, F, backend=backend, **kw, **common) for kw in GRID]


def sweep_reused(noisy, F, backend, **common):
    dn = wf.Denoiser(F, len(noisy), backend=backend, **common)
    return [dn.denoise(noisy, **kw) for kw in GRID]


def timed(fn, *args, **kw):
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    cases = [("icosphere_41k", *icosphere(6))]
    if not args.quick and (MESHES / "pairs/bunny/original.ply").exists():
        cases.append(("bunny_35k", *load_mesh("pairs/bunny/original.ply")))
    rows, recs = [], []
    wf.denoise(np.eye(3), np.array([[0, 1, 2]]), backend="warp")  # load the kernel modules before timing
    wf.denoise(np.eye(3), np.array([[0, 1, 2]]), backend="opencl")
    for name, V, F in cases:
        noisy = mixed_noise(V, F, 0.2, seed=3)
        for backend in ("opencl", "warp"):
            a, t_once = timed(sweep_one_shot, noisy, F, backend)
            b, t_reuse = timed(sweep_reused, noisy, F, backend)
            same = all(np.array_equal(x.vertices, y.vertices) for x, y in zip(a, b))
            apg = sum(x.inner_iterations for x in a)
            # the per-call overhead alone: one outer iteration (5 APG steps) per setting
            _, s_once = timed(sweep_one_shot, noisy, F, backend, max_outer=1)
            _, s_reuse = timed(sweep_reused, noisy, F, backend, max_outer=1)
            recs.append({"mesh": name, "n": len(V), "backend": backend, "settings": len(GRID), "apg_iterations": apg,
                         "one_shot_s": t_once, "denoiser_s": t_reuse, "identical": same,
                         "one_outer_one_shot_s": s_once, "one_outer_denoiser_s": s_reuse})
            rows.append([name, len(V), backend, len(GRID), apg, f"{t_once:.2f}", f"{t_reuse:.2f}",
                         f"{t_once / t_reuse:.2f}×", "yes" if same else "NO", f"{s_once:.2f}", f"{s_reuse:.2f}",
                         f"{s_once / s_reuse:.1f}×", f"{(s_once - s_reuse) / (len(GRID) - 1):.3f}"])
            print(rows[-1], flush=True)
    write_json("reuse.json", recs)
    write_report("reuse.md", "A reusable Denoiser on a parameter sweep", [
        "Grid: λ ∈ {30, 100} × ν ∈ {4, 6, 8} (other options at their defaults), mixed noise (20 % impulses), "
        "each setting solved to convergence. One-shot: `wf.denoise` per setting; Denoiser: one `wf.Denoiser` for the "
        "mesh, `.denoise` per setting. Measured back to back in one process with warm kernel modules.", "",
        md_table(["mesh", "n", "backend", "settings", "APG iterations", "one-shot (s)", "Denoiser (s)", "speed-up",
                  "identical results", "1 outer: one-shot (s)", "1 outer: Denoiser (s)", "speed-up",
                  "setup saved per call (s)"], rows), "",
        "The last four columns stop every setting after one outer iteration, so that the set-up each one-shot call "
        "repeats (topology, renumbering, device tables, 30 power iterations) stands out; a converged solve on these "
        "meshes takes 500-800 APG iterations, which is why the full sweep gains only a few per cent.", ""])


if __name__ == "__main__":
    main()
