"""Batch throughput on Dask: meshes per second with 1 and 2 workers (issue: batch on Dask).

    python bench/batch.py

Denoises 20 shared models (../shared/meshes: clean/ and pairs/*/original.ply, read in place,
outputs to a temporary folder) with the default parameters, on a LocalCluster of 1 and of 2
single-threaded worker processes. Cluster start-up is timed separately. Writes
bench/results/batch.md.
"""

from __future__ import annotations

import tempfile
import time

from common import MESHES, md_table, write_report
from warpframe.batch import denoise_many


def main():
    files = sorted((MESHES / "clean").glob("*.ply")) + sorted((MESHES / "pairs").glob("*/original.ply"))
    files = files[:20]
    if len(files) < 20:
        raise SystemExit(f"expected 20 shared models under {MESHES}, found {len(files)}")
    from distributed import Client

    from warpframe.batch import local_cluster

    rows = []
    nverts = None
    for backend, workers in (("auto", 1), ("auto", 2), ("warp", 1), ("warp", 2)):
        t = time.perf_counter()
        with local_cluster(workers) as cl, Client(cl) as client:
            startup = time.perf_counter() - t
            # warm every worker's kernel modules, so the timing is the steady state
            client.run(lambda: __import__("warpframe").denoise(__import__("numpy").eye(3), __import__("numpy").array([[0, 1, 2]])))
            with tempfile.TemporaryDirectory() as out:
                t = time.perf_counter()
                recs = denoise_many(files, out, client, input_root=MESHES, backend=backend)
                wall = time.perf_counter() - t
        ok = sum(r["status"] == "ok" for r in recs)
        nverts = sum(r.get("vertices", 0) for r in recs)
        be = recs[0].get("stats", {}).get("backend", backend)
        rows.append([f"{backend} ({be})", workers, len(files), ok, f"{startup:.1f}", f"{wall:.1f}", f"{len(files) / wall:.2f}", f"{nverts / wall / 1e3:.0f}"])
        print(rows[-1], flush=True)
    speed_auto = float(rows[1][6]) / float(rows[0][6])
    speed_warp = float(rows[3][6]) / float(rows[2][6])
    md = [f"20 shared models ({nverts} vertices in all), default parameters, LocalCluster of single-threaded "
          "worker processes; the kernel modules are loaded on every worker before the clock starts.", "",
          md_table(["backend", "workers", "meshes", "ok", "cluster start (s)", "wall time (s)", "meshes/s", "k vertices/s"], rows), "",
          f"2 workers vs 1: {speed_auto:.2f}× the throughput with the default backend (OpenCL on PoCL, which already "
          f"uses both cores inside one task), {speed_warp:.2f}× with the single-threaded Warp CPU backend."]
    write_report("batch.md", "Batch denoising on Dask", md)


if __name__ == "__main__":
    main()
