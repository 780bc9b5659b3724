"""End-to-end wall time against MeshLib and PyMeshLab, from 35k to 2.8M vertices, with
warpframe's stages.

    python bench/e2e.py [--sizes small|all]

Meshes: the shared bunny (35k), a 163k icosphere, and the shared armadillo subdivided twice
(692k) and three times (2.8M), under the quality protocol's noise (20 % impulses within ±1
mean edge, Gaussian σ = 0.2 edges, seed 0). Each method runs with its defaults, one after the
other in one process: warpframe (backend "auto", timed warm: the kernel modules are loaded
before the clock starts; the neighbour tables, estimate, upload, solve, refine stages and
download are all inside it), MeshLib's meshDenoiseViaNormals and PyMeshLab's two-step
smoothing, each peer in a child process stopped after ``PEER_LIMIT_S``. warpframe's stages
are timed as in bench/host_stages.py. Writes
bench/results/e2e.{md,json}.
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import time
from pathlib import Path

import numpy as np

import warpframe as wf
from common import MESHES, load_mesh, md_table, mixed_noise, write_json, write_report
from host_stages import STAGES, install_timers
from peers import meshlib_normals, pymeshlab_two_step
from warpframe.benchmark import peak_rss_mb
from warpframe.meshes import icosphere, subdivide

PEERS = {"MeshLib meshDenoiseViaNormals": meshlib_normals, "PyMeshLab two-step": pymeshlab_two_step}
#: a peer still running after this many seconds is stopped and recorded as such
PEER_LIMIT_S = 600.0


def cases(sizes: str):
    yield "bunny_stanford_35k", load_mesh("clean/bunny_stanford_35k.ply")
    yield "icosphere_163k", icosphere(7)
    if sizes == "all" and (MESHES / "clean/armadillo_43k.ply").exists():
        V, F = load_mesh("clean/armadillo_43k.ply")
        for levels in (2, 3):
            Vs, Fs = subdivide(V, F, levels)
            yield f"armadillo_x{4 ** levels}_{len(Vs) / 1e6:.2f}M", (Vs, Fs)


def timed(fn, *a, **kw):
    t = time.perf_counter()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t


def _peer_child(fn, V, F, path):
    np.save(path, fn(V, F))


def timed_peer(fn, V, F, limit: float):
    """(output or None, seconds): ``fn`` in a forked child, stopped after ``limit`` seconds."""
    ctx = multiprocessing.get_context("fork")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "out.npy"
        t = time.perf_counter()
        proc = ctx.Process(target=_peer_child, args=(fn, V, F, str(path)))
        proc.start()
        proc.join(limit)
        if proc.is_alive():
            proc.terminate()
            proc.join()
            return None, time.perf_counter() - t
        seconds = time.perf_counter() - t
        return (np.load(path) if proc.exitcode == 0 and path.exists() else None), seconds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", choices=("small", "all"), default="all")
    a = ap.parse_args()
    clock: dict = {}
    install_timers(clock)
    wf.denoise(np.eye(3), np.array([[0, 1, 2]]))  # load the kernel modules before timing
    recs, rows, stage_rows = [], [], []
    for name, (V, F) in cases(a.sizes):
        noisy = mixed_noise(V, F, 0.2, seed=0)
        clock.clear()
        res, t_wf = timed(wf.denoise, noisy, F)
        stages = {s: clock.get(s, 0.0) for s in STAGES}
        stages["other"] = t_wf - sum(stages.values())
        runs = [("noisy", noisy, 0.0), (f"warpframe ({res.backend})", res.vertices, t_wf)]
        for peer, fn in PEERS.items():
            out, t = timed_peer(fn, noisy, F, PEER_LIMIT_S)
            runs.append((peer, out, t))
        t_meshlib = runs[2][2]
        for method, out, t in runs:
            r = {"mesh": name, "n": len(V), "method": method, "seconds": t, "finished": out is not None}
            if out is None:
                recs.append(r)
                rows.append([name, len(V), method, f"> {t:.0f} (stopped)", f"> {t / t_meshlib:.2f}", "–", "–"])
                continue
            r.update(snr=wf.snr(out, V), theta=wf.normal_error(out, F, V))
            if method.startswith("warpframe"):
                r.update(stages=stages, operator_applications=res.operator_applications, solves=res.solves,
                         converged=bool(res.converged))
            recs.append(r)
            ratio = "" if method == "noisy" else f"{'' if runs[2][1] is not None else '< '}{t / t_meshlib:.2f}"
            rows.append([name, len(V), method, f"{t:.2f}", ratio,
                         f"{r['snr']:.2f}", f"{r['theta']:.2f}"])
        host = sum(v for k, v in stages.items() if k != "solve")
        stage_rows.append([name, len(V), f"{t_wf:.2f}"] + [f"{stages[s]:.2f}" for s in STAGES + ("other",)]
                          + [f"{100 * host / t_wf:.0f} %", res.operator_applications])
        print(rows[-4:], stage_rows[-1], flush=True)
    write_json("e2e.json", {"records": recs, "peak_rss_mb": peak_rss_mb()})
    md = ["Defaults everywhere, one run each, one after the other; warpframe timed warm (kernel "
          "modules loaded), its neighbour tables and noise estimate included. \"× MeshLib\": the wall time over "
          f"MeshLib's on the same mesh. Each peer ran in a child process; one still running after {PEER_LIMIT_S:.0f} s "
          "was stopped.", "",
          md_table(["mesh", "n", "method", "wall time (s)", "× MeshLib", "SNR (dB)", "θ (°)"], rows), "",
          "## warpframe's stages (s)", "",
          md_table(["mesh", "n", "total"] + list(STAGES) + ["other", "host share", "W/Wᵀ pairs"], stage_rows), "",
          f"Peak host RSS of the whole run: {peak_rss_mb():.0f} MB."]
    write_report("e2e.md", "End to end against MeshLib and PyMeshLab", md)


if __name__ == "__main__":
    main()
