"""Energy gap against operator applications and wall time, for each solver and size.

    python bench/convergence.py            # icospheres 10k-655k, shared models, real scans
    python bench/convergence.py --large    # also the 2.6M icosphere (primal-dual and "fast")

Every case is solved with the defaults (OpenCL, float32, the surface model) by each schedule,
run past convergence with tol = 1e-12, recording the energy after every outer iteration. The
reference E* is the lowest energy any run reached, a float64 primal-dual run to a certified
relative gap of 1e-7 included; the table reports the W/Wᵀ pairs and seconds each schedule took
until (E − E*)/E* ≤ 1e-4 for good (the energy gap the issue asks for), and where its own
stopping rule (the default tol = 1e-4 on the duality gap) stopped it. The machine is shared:
read the times as ratios within one case. Writes bench/results/convergence.{md,json,png}.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common import MESHES, load_mesh, md_table, mixed_noise, write_json, write_report
import warpframe as wf
from warpframe.meshes import icosphere

TARGET = 1e-4
SOLVERS = {"primal-dual": dict(schedule="primal-dual"), "fast": dict(schedule="fast"), "paper": dict(schedule="paper")}
#: (name, loader, noise family); families as in the quality benchmark
SHARED = [("fandisk 7k", "clean/fandisk_7k.ply"), ("armadillo 43k", "clean/armadillo_43k.ply"),
          ("bunny 35k (literature pair)", "pairs/bunny/noisy_gauss0.2.ply"),
          ("rabbit scan", "real/rabbit_scan.ply"), ("angel scan", "real/angel_scan.ply"),
          ("iron scan", "real/iron_scan.ply")]


def noisy_input(V, F, family, seed=0):
    if family == "mixed":  # Gaussian 0.2 L̄ along the normals + 20 % impulses of ±1 L̄
        return mixed_noise(V, F, 0.2, seed=seed)
    if family == "normal 0.05":
        return wf.add_mixed_noise(V, F, impulse_ratio=0.0, sigma=0.05, amplitude=0.0, seed=seed)[0]
    if family == "real":  # a real scan or a literature pair's noisy input, as it is
        return V
    raise ValueError(family)


def trace(V, F, schedule, max_outer, **kw):
    """[(operator applications, seconds, energy, certified gap or None)] after each outer iteration."""
    rows, t0 = [], [time.perf_counter()]

    def cb(info):
        rows.append((info["operator_applications"], time.perf_counter() - t0[0], info["energy"], info["gap"]))

    # strength given: one solve (the whiteness guard would repeat it at another λ)
    dn = wf.Denoiser(F, len(V), backend="opencl", displacement="free", polish=0, unfold=False, strength=1.0)
    dn.denoise(V, max_outer=1, schedule=schedule, **kw)  # tables, operator norm, kernels: not timed
    t0[0] = time.perf_counter()
    res = dn.denoise(V, schedule=schedule, tol=1e-12, max_outer=max_outer, callback=cb, **kw)
    return rows, res


def first_for_good(rows, e_star):
    """(pairs, seconds) from which the relative energy gap stays ≤ TARGET; None if never."""
    ok = [(r[2] - e_star) / e_star <= TARGET for r in rows]
    if not ok[-1]:
        return None
    i = len(ok) - 1
    while i > 0 and ok[i - 1]:
        i -= 1
    return rows[i][0], rows[i][1]


def stop_point(rows):
    for r in rows:
        if r[3] is not None and r[3] <= TARGET:
            return r[0], r[1]
    return None


def run_case(name, V, F, family, solvers, budget):
    Vn = noisy_input(V, F, family)
    ref = wf.Denoiser(F, len(V), backend="opencl", dtype="float64", displacement="free", polish=0, unfold=False,
                      strength=1.0)  # the traces' model: one solve, no whiteness guard
    rres = ref.denoise(Vn, tol=1e-7, max_outer=budget["ref"])
    traces = {s: trace(Vn, F, s, budget[s]) for s in solvers}
    e_star = min([rres.energy[-1]] + [min(r[2] for r in t[0]) for t in traces.values()])
    out = {"case": name, "n": len(V), "family": family, "e_star": e_star,
           "reference_gap": rres.gap[-1], "solvers": {}}
    for s, (rows, res) in traces.items():
        out["solvers"][s] = {"trace": rows, "for_good": first_for_good(rows, e_star), "stop": stop_point(rows)}
    print(name, len(V), family, {s: (v["for_good"], v["stop"]) for s, v in out["solvers"].items()}, flush=True)
    return out


def cases(large: bool):
    for sub in (5, 6, 7, 8) + ((9,) if large else ()):
        V, F = icosphere(sub)
        yield f"icosphere {len(V) // 1000}k", V, F, "mixed"
    V, F = icosphere(6)
    yield "icosphere 41k", V, F, "normal 0.05"
    if MESHES.exists():
        for name, rel in SHARED:
            V, F = load_mesh(rel)
            yield name, V, F, "real" if ("scan" in name or "pair" in name) else "mixed"


def budget_for(n):
    if n > 1_000_000:
        return {"ref": 60, "primal-dual": 60, "fast": 200, "paper": 0}
    if n > 200_000:
        return {"ref": 120, "primal-dual": 80, "fast": 300, "paper": 0}
    return {"ref": 400, "primal-dual": 100, "fast": 400, "paper": 200}


def fmt(p):
    return "not reached" if p is None else f"{p[0]} / {p[1]:.2f} s"


def plot(recs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ic = [r for r in recs if r["case"].startswith("icosphere") and r["family"] == "mixed"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for r in ic:
        for s, v in r["solvers"].items():
            t = np.array([(a, b, e) for a, b, e, _ in v["trace"]])
            gap = np.maximum((t[:, 2] - r["e_star"]) / r["e_star"], 1e-9)
            ls = {"primal-dual": "-", "fast": "--", "paper": ":"}[s]
            axes[0].loglog(t[:, 0], gap, ls, label=f"{s}, n = {r['n']}")
            axes[1].loglog(t[:, 1], gap, ls, label=f"{s}, n = {r['n']}")
    for ax, xl in zip(axes, ("W/Wᵀ pairs", "seconds (OpenCL, 2-core CPU)")):
        ax.axhline(TARGET, color="k", lw=0.5)
        ax.set_xlabel(xl)
        ax.set_ylabel("(E − E*)/E*")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--large", action="store_true", help="also the 2.6M-vertex icosphere")
    args = ap.parse_args()
    recs = []
    for name, V, F, family in cases(args.large):
        b = budget_for(len(V))
        solvers = [s for s in SOLVERS if b[s] > 0]
        recs.append(run_case(name, V, F, family, solvers, b))
        write_json("convergence.json", recs)
    rows = []
    for r in recs:
        sv = r["solvers"]
        rows.append([r["case"], r["n"], r["family"]] + [fmt(sv[s]["for_good"]) if s in sv else "—" for s in SOLVERS]
                    + [fmt(sv["primal-dual"]["stop"])])
    heads = ["case", "n", "noise"] + [f"{s}: pairs / s to 1e-4" for s in SOLVERS] + ["primal-dual stops at (tol 1e-4)"]
    from common import RESULTS
    plot(recs, RESULTS / "convergence.png")
    write_report("convergence.md", "Convergence: energy gap against operator applications", [
        "W/Wᵀ pairs (iterations plus those of the convergence checks) and seconds until the relative energy "
        f"gap (E − E*)/E* stays ≤ {TARGET:g}; E* is the lowest energy reached, a float64 primal-dual run to a "
        "certified 1e-7 included. Defaults (surface model, OpenCL, float32; the automatic parameters at strength 1, "
        "one solve, with free displacement), solved without the refine stages. "
        "Last column: where the default stopping rule (duality gap ≤ 1e-4) stopped the primal-dual run. "
        "\"not reached\": not within the run's budget (primal-dual 100 outer iterations = 1,100 pairs, 80 at 655k; "
        "fast 400 = 2,400, 300 = 1,800 at 655k; paper 200 = 5,200, skipped at 655k; at 2.6M primal-dual 60 = 660 and fast 200 = 1,200).", "",
        md_table(heads, rows), "", "![convergence](convergence.png)"])


if __name__ == "__main__":
    main()
