"""‖W_high‖² on real meshes: the power-iteration estimate the solver uses, in float64 (NumPy).

    python bench/opnorm.py

On a periodic lattice the frame is tight and ‖W_high‖² ≤ 1; irregular and boundary vertices
break tightness, which is why the solver estimates the norm per mesh (docs/design.md §1, §3).
Writes bench/results/opnorm.md.
"""

from common import MESHES, load_mesh, md_table, write_report

from warpframe.backends import numpy_ref
from warpframe.model import FrameOps
from warpframe.topology import build_topology

CASES = ["pairs/fandisk/original.ply", "pairs/bunny/original.ply", "pairs/twelve/original.ply",
         "clean/armadillo_43k.ply", "real/angel_scan.ply", "real/rabbit_scan.ply"]

if __name__ == "__main__":
    rows = []
    for rel in CASES:
        if not (MESHES / rel).exists():
            continue
        V, F = load_mesh(rel)
        topo = build_topology(F, len(V))
        c = topo.counts()
        norm = numpy_ref._power_iteration(FrameOps(topo), 100, 0)
        rows.append([rel, len(V), f"{100 * c['regular'] / len(V):.0f} %", f"{norm:.3f}"])
    write_report("opnorm.md", "Operator norm ‖W_high‖² (100 power iterations, float64)",
                 [md_table(["mesh", "n", "regular vertices", "‖W_high‖²"], rows)])
