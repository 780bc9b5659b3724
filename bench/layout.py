"""The neighbour-table layouts against each other (issue #17): CSR and the padded "hyb" table.

    python bench/layout.py [--quick] [--out bench/results] [--only cuda]

For each device backend here (Warp on the CPU, and on cuda:0 where Warp sees one; OpenCL on its
first device), each mesh and each layout of ``kernels/layout.py``: the time of one APG iteration
(prox_cols + apg_step_cols), one primal-dual iteration (pd_dual + pd_primal), W_high and
W_highᵀ, float32, and the bytes of the neighbour tables on the device. The two layouts of one
backend are timed in alternation, three rounds of five-run medians, so that a slow spell of this
shared machine hits both; the ratio is "hyb" over CSR (below 1: the padded table is faster).
Writes layout.{md,json}.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from common import MESHES, RESULTS, load_mesh, md_table, write_json, write_report
from warpframe import backends
from warpframe.benchmark import BENCH_MODEL, machine
from warpframe.kernels.layout import LAYOUTS
from warpframe.meshes import icosphere, subdivide, torus
from warpframe.options import fidelity_weights
from warpframe.solver import pd_steps
from warpframe.topology import build_topology

ROUNDS, REPEATS, INNER = 3, 5, 10


def meshes(quick: bool):
    out = [("torus_100k", *torus(400, 250))]
    if quick:
        return out
    out += [("icosphere_655k", *icosphere(8)), ("torus_1000k", *torus(1250, 800))]
    if (MESHES / "clean/armadillo_43k.ply").exists():
        V, F = subdivide(*load_mesh("clean/armadillo_43k.ply"), 2)
        out.append((f"armadillo_x16_{len(V) // 1000}k", V, F))
    return out


def devices() -> list[tuple[str, object]]:
    out = [("warp", "cpu")]
    from warpframe.backends import warp as wb

    if wb.cuda_available():
        out.append(("warp", "cuda:0"))
    from warpframe.backends import opencl as ob

    if ob.available():
        out.append(("opencl", None))
    return out


def median_ms(fn, st, per: int) -> float:
    ts = []
    for _ in range(REPEATS):
        t = time.perf_counter()
        fn()
        st.synchronize()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts)) / per


def measure(backend, device, topo, V) -> list[dict]:
    be = backends.get(backend)
    w1, lam = fidelity_weights(BENCH_MODEL["fidelity"], BENCH_MODEL["lam"])
    states = {}
    for layout in LAYOUTS:
        mesh = be.mesh(topo, device=device, dtype=np.float32, layout=layout)
        st = be.solver(mesh, V, lam=lam, nu=BENCH_MODEL["nu"], w1=w1, group=BENCH_MODEL["group"],
                       odd_weight=BENCH_MODEL["odd_weight"])
        st.apg(1.0, 0.2, 2)  # warm: graphs captured, pages touched
        st.pd_iterations(pd_steps(0.5, 1.1, lam, 2))
        states[layout] = (mesh, st)
    steps = pd_steps(0.5, 1.1, lam, INNER)
    times = {layout: [] for layout in LAYOUTS}
    for _ in range(ROUNDS):
        for layout, (_, st) in states.items():
            times[layout].append((median_ms(lambda: st.apg(1.0, 0.2, INNER), st, INNER),
                                  median_ms(lambda: st.pd_iterations(steps), st, INNER),
                                  median_ms(st.high_pass, st, 1), median_ms(st.high_pass_adjoint, st, 1)))
    out = []
    for layout, (mesh, _) in states.items():
        apg, pd, w, wt = np.median(times[layout], axis=0)
        tables = sum(mesh.dev.nbytes(h) for h in (mesh.offsets, mesh.nbrs, mesh.rcode))
        out.append({"backend": backend, "device": str(device or mesh.dev.name), "layout": layout, "apg_ms": apg,
                    "pd_ms": pd, "w_ms": w, "wt_ms": wt, "table_bytes_per_vertex": tables / topo.n_vertices})
    return out


def report(result: dict) -> list[str]:
    rows = []
    for r in result["records"]:
        base = next(b for b in result["records"] if b["mesh"] == r["mesh"] and b["backend"] == r["backend"]
                    and b["device"] == r["device"] and b["layout"] == "csr")
        rows.append([r["mesh"], r["n"], f"{r['backend']}/{r['device']}", r["layout"], f"{r['apg_ms']:.2f}",
                     f"{r['apg_ms'] / base['apg_ms']:.2f}", f"{r['pd_ms']:.2f}", f"{r['pd_ms'] / base['pd_ms']:.2f}",
                     f"{r['w_ms']:.2f}", f"{r['wt_ms']:.2f}", f"{r['table_bytes_per_vertex']:.1f}"])
    head = ["mesh", "n", "backend/device", "layout", "APG iter (ms)", "vs CSR", "PD iter (ms)", "vs CSR", "W_high (ms)",
            "W_highᵀ (ms)", "table B/vertex"]
    return [
        "float32, the surface defaults' model. Medians of three alternating rounds of five-run medians (10 "
        "iterations per run); \"vs CSR\": the layout's time over CSR's on the same backend, mesh and run. The "
        "tables: offsets, neighbours and reverse codes on the device.", "",
        md_table(head, rows)]


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--only", default="", help="only the backends/devices whose name contains this (e.g. cuda)")
    a = ap.parse_args()
    records = []
    for name, V, F in meshes(a.quick):
        topo = build_topology(F, len(V))
        for backend, device in (d for d in devices() if a.only in f"{d[0]}/{d[1]}"):
            for r in measure(backend, device, topo, V):
                records.append({"mesh": name, "n": len(V), **r})
                print(records[-1], flush=True)
    result = {"machine": machine(), "records": records}
    write_json("layout.json", result, Path(a.out))
    write_report("layout.md", 'Neighbour-table layouts: CSR against the padded "hyb" table', report(result), Path(a.out))


if __name__ == "__main__":
    main()
