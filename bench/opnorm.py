"""‖W_high‖² on real meshes: the power-iteration estimate after the solver's 30 iterations and
after more, in float64 (NumPy).

    python bench/opnorm.py

On a periodic lattice the frame is tight and ‖W_high‖² ≤ 1; irregular and boundary vertices
break tightness, which is why the solver estimates the norm per mesh (docs/design.md §1, §3).
The estimate only grows with the iterations (it is a lower bound), and the columns show how far
the solver's count (solver.POWER_ITERS, times solver.LIPSCHITZ_SAFETY) stays from the norm.
Writes bench/results/opnorm.md.
"""

from common import MESHES, load_mesh, md_table, write_report

from warpframe.backends import numpy_ref
from warpframe.model import FrameOps
from warpframe.solver import LIPSCHITZ_SAFETY, POWER_ITERS
from warpframe.topology import build_topology

CASES = ["pairs/fandisk/original.ply", "pairs/bunny/original.ply", "pairs/twelve/original.ply",
         "clean/armadillo_43k.ply", "real/angel_scan.ply", "real/rabbit_scan.ply"]
ITERS = (10, 20, POWER_ITERS, 100, 300)

if __name__ == "__main__":
    rows = []
    for rel in CASES:
        if not (MESHES / rel).exists():
            continue
        V, F = load_mesh(rel)
        topo = build_topology(F, len(V))
        c = topo.counts()
        ops = FrameOps(topo)
        est = [numpy_ref._power_iteration(ops, k, 0) for k in ITERS]
        used = est[ITERS.index(POWER_ITERS)] * LIPSCHITZ_SAFETY
        rows.append([rel, len(V), f"{100 * c['regular'] / len(V):.0f} %"] + [f"{e:.3f}" for e in est]
                    + [f"{used:.3f}", f"{used / est[-1]:.3f}"])
    write_report("opnorm.md", "Operator norm ‖W_high‖²: power-iteration estimates (float64)", [
        f"The solver uses the estimate after {POWER_ITERS} iterations times {LIPSCHITZ_SAFETY}; the last column "
        f"is that over the {ITERS[-1]}-iteration estimate (below 1: the step condition στL ≤ 1 is not guaranteed).",
        "", md_table(["mesh", "n", "regular vertices"] + [f"{k} iterations" for k in ITERS]
                     + ["solver's L", "solver's L / last"], rows)])
