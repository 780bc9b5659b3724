"""Where the time of one default denoise goes: each host stage next to the solve.

    python bench/host_stages.py [--baseline PKGDIR] [--sizes 163842,655362,1000000] [--repeat K]

One `wf.denoise(noisy, faces)` per mesh with the defaults (backend "auto", float32), kernels
warm, under the quality protocol's mixed noise. The stages are timed by wrapping the functions
that run them (whichever of them the package in use has):

- topology: `build_topology`, the neighbour tables from the faces;
- tables: the backend's `mesh`, the device tables and their upload;
- estimate: `automatic_estimate`, the noise estimate that the automatic parameters read;
- operator norm: `op_norm_sq`, ‖W_high‖² for the step sizes (Lanczos, or before it the
  power iteration);
- solver setup: the backend's `solver`, the device state and ``Ht = W_high S̃`` (float64 on
  the host below float64);
- initial energy: E(S̃), on the device (`SolverState.energy`) or, before that, on the host
  (`energy_terms` with its `FrameOps`);
- solve: `iterate`, the primal-dual or ALM loop;
- refine: `refine`, the normals, polish and displacement stages (on the host), or
  `DeviceSolver.refined` (their kernels on the backend);
- whiteness: the whiteness guard's test after each solve, `Denoiser._residual_correlation` (its
  kernels on the fast backends) or, before it, `residual_correlation` on the host;
- normal filter: the normal filtering after the guard, `Denoiser._filter_normals` (its kernels,
  and their tables on first use) or, before it, `filter_normals` on the host, and the
  `crease_share` of the kept solve that chooses its iterations;
- other: the rest of the wall time (normalisation, validation, downloads).

``--baseline PKGDIR`` runs the same measurement, in the same run and mesh by mesh before this
tree's (so that a slow spell of the shared machine falls on both), on a package installed in
PKGDIR (for example an earlier commit, `pip install --no-deps --target
PKGDIR <checkout>`), and the table gives both. ``--repeat K`` makes K runs of each, alternating,
and the table their medians. Every run has a fresh interpreter of its own: on this machine a
large array's first touch costs as much as the work on it, so a process that has already
mapped the memory would be timed faster. Writes bench/results/host_stages.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
STAGES = ("topology", "estimate", "tables", "operator norm", "solver setup", "initial energy", "solve", "refine",
          "whiteness", "normal filter")
#: (stage, module, attribute) wrapped when present; nested calls of one stage count once
WRAPPED = (
    ("topology", "warpframe.solver", "build_topology"),
    ("estimate", "warpframe.solver", "automatic_estimate"),
    ("tables", "warpframe.backends.core", "DeviceBackend.mesh"),
    ("operator norm", "warpframe.backends.core", "DeviceMesh.op_norm_sq"),
    ("solver setup", "warpframe.backends.core", "DeviceBackend.solver"),
    ("initial energy", "warpframe.backends.core", "DeviceSolver.energy"),
    ("initial energy", "warpframe.solver", "energy_terms"),
    ("initial energy", "warpframe.solver", "FrameOps"),
    ("solve", "warpframe.solver", "iterate"),
    ("refine", "warpframe.solver", "refine"),
    ("refine", "warpframe.backends.core", "DeviceSolver.refined"),
    ("whiteness", "warpframe.solver", "Denoiser._residual_correlation"),
    ("whiteness", "warpframe.solver", "residual_correlation"),
    ("normal filter", "warpframe.solver", "Denoiser._filter_normals"),
    ("normal filter", "warpframe.solver", "filter_normals"),
    ("normal filter", "warpframe.solver", "crease_share"),
)


#: The stage clock of this process (main installs its timers once).
CLOCK: dict = {}


def install_timers(clock: dict):
    import importlib

    def wrap(stage, fn):
        def timed(*a, **kw):
            if clock.get("_in") == stage:
                return fn(*a, **kw)
            outer, clock["_in"] = clock.get("_in"), stage
            t = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                clock[stage] = clock.get(stage, 0.0) + time.perf_counter() - t
                clock["_in"] = outer
        return timed

    for stage, module, attr in WRAPPED:
        mod = importlib.import_module(module)
        owner, name = (getattr(mod, attr.split(".")[0], None), attr.split(".")[1]) if "." in attr else (mod, attr)
        if owner is not None and hasattr(owner, name):
            setattr(owner, name, wrap(stage, getattr(owner, name)))


def measure(sizes: list[int], mesh_dir: str | None = None) -> list[dict]:
    """One timed denoise per size; the meshes come from ``mesh_dir`` when given (so that a
    baseline package solves the very meshes this tree builds)."""
    import warpframe as wf

    clock = CLOCK
    wf.denoise(np.eye(3), np.array([[0, 1, 2]]))  # load the kernel modules before timing
    out = []
    for n in sizes:
        if mesh_dir:
            with np.load(Path(mesh_dir) / f"{n}.npz") as z:
                V, F = z["V"], z["F"]
        else:
            from common import mesh_of_size

            V, F = mesh_of_size(n)
        noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=0)
        clock.clear()
        t = time.perf_counter()
        res = wf.denoise(noisy, F)
        total = time.perf_counter() - t
        rec = {"n": len(V), "total": total, "backend": res.backend, "converged": bool(res.converged),
               "operator_applications": getattr(res, "operator_applications", None),
               "snr": wf.snr(res.vertices, V)}
        rec.update({s: clock.get(s, 0.0) for s in STAGES})
        rec["other"] = total - sum(clock.get(s, 0.0) for s in STAGES)
        print(json.dumps(rec), flush=True)
        out.append(rec)
    return out


def run_elsewhere(pkgdir: str, n: int, arrays: dict) -> dict:
    """The same measurement in a fresh interpreter with the package in ``pkgdir``, on the mesh
    ``arrays`` ({"V": …, "F": …}) that this tree builds."""
    from common import run_in_package

    return run_in_package(__file__, pkgdir, {str(n): arrays}, ["--sizes", str(n)])[0]


def medians(recs: list[dict]) -> dict:
    """One record of the median of each stage (and of the total) over repeated runs."""
    out = dict(recs[0])
    for key in STAGES + ("other", "total"):
        out[key] = float(np.median([r[key] for r in recs]))
    out["runs"] = len(recs)
    return out


def report(new: list[dict], base: list[dict] | None, base_label: str = "baseline") -> None:
    sys.path.insert(0, str(HERE))
    from common import md_table, write_json, write_report

    cols = STAGES + ("other",)
    rows = []
    for label, recs in (("baseline", base or []), ("this tree", new)):
        for r in recs:
            host = sum(r[s] for s in cols if s != "solve")
            rows.append([label, r["n"], f"{r['total']:.2f}"] + [f"{r[s]:.2f}" for s in cols]
                        + [f"{100 * host / r['total']:.0f} %",
                           f"{r['operator_applications'] or ''}{'' if r['converged'] else ' (not converged)'}",
                           f"{r['snr']:.2f}"])
    table = md_table(["code", "n", "total (s)"] + [f"{s} (s)" for s in cols]
                     + ["host share", "W/Wᵀ pairs", "SNR (dB)"], rows)
    runs = (new or base or [{}])[0].get("runs", 1)
    lines = [f"One default `wf.denoise` per mesh and run (backend auto, float32, kernels warm), {runs} run(s) per "
             "mesh and code, alternating, each in a fresh interpreter; every time is the median over the runs. "
             "Mixed noise "
             "(20 % impulses within ±1 edge, Gaussian 0.2 edges, seed 0). Host share: every stage "
             "but the solve, as a share of the total. Meshes: icospheres at 10·4^k + 2 vertices, torus lattices "
             "otherwise." + (f" Baseline: {base_label}." if base else ""), "", table]
    write_report("host_stages.md", "Host stages of one denoise", lines)
    write_json("host_stages.json", {"this_tree": new, "baseline": base})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="163842,655362,1000000")
    ap.add_argument("--baseline", help="a directory holding an installed earlier warpframe")
    ap.add_argument("--baseline-label", default="baseline", help="how the table names the baseline")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs per mesh and code, alternating, each in a fresh interpreter; the table gives medians")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--mesh-dir", help=argparse.SUPPRESS)
    a = ap.parse_args()
    sizes = [int(s) for s in a.sizes.split(",")]
    install_timers(CLOCK)  # before the first measure(), which runs once per mesh
    if a.child:
        measure(sizes, a.mesh_dir)
        return
    # mesh by mesh and run by run, the baseline first, each run in a fresh interpreter (so that
    # neither code finds the other's memory mapped): a slow spell of the shared machine then
    # falls on both
    from common import mesh_of_size

    base, new = ([] if a.baseline else None), []
    for n in sizes:
        V, F = mesh_of_size(n)
        runs = {"baseline": [], "tree": []}
        for _ in range(max(a.repeat, 1)):
            if a.baseline:
                runs["baseline"].append(run_elsewhere(a.baseline, n, {"V": V, "F": F}))
            runs["tree"].append(run_elsewhere(str(HERE.parent), n, {"V": V, "F": F}))
        if a.baseline:
            base.append(medians(runs["baseline"]))
        new.append(medians(runs["tree"]))
    report(new, base, a.baseline_label)


if __name__ == "__main__":
    main()
