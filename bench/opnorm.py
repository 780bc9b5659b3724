"""‖W_high‖² on real meshes: the solver's Lanczos estimate against the power iteration it
replaced and against ARPACK's eigenvalue, all in float64 (NumPy).

    python bench/opnorm.py

On a periodic lattice the frame is tight and ‖W_high‖² ≤ 1; irregular and boundary vertices
break tightness, which is why the solver estimates the norm per mesh (docs/design.md §1, §3).
Both estimates approach the norm from below. The reference is SciPy's ARPACK (``eigsh``, the
largest eigenvalue of W_highᵀ W_high to 1e-6). The last column is what the solver uses
(``LANCZOS_STEPS`` steps, times ``LIPSCHITZ_SAFETY``) over the reference: at least 1 means the
step condition στL ≤ 1 holds. Writes bench/results/opnorm.md.
"""

import numpy as np
import scipy.sparse.linalg as sla

from common import MESHES, load_mesh, md_table, write_report
from warpframe.backends import numpy_ref
from warpframe.model import FrameOps
from warpframe.solver import LANCZOS_STEPS, LIPSCHITZ_SAFETY
from warpframe.topology import build_topology

CASES = ["pairs/fandisk/original.ply", "pairs/bunny/original.ply", "pairs/twelve/original.ply",
         "clean/armadillo_43k.ply", "real/angel_scan.ply", "real/rabbit_scan.ply", "real/iron_scan.ply"]
POWER = (30, 100)
LANCZOS = (10, LANCZOS_STEPS, 20)


def power_iteration(ops: FrameOps, iters: int, seed: int = 0) -> float:
    """The estimate the solver used before (30 iterations), from one random column."""
    x = np.random.default_rng(seed).standard_normal((ops.n, 1))
    val = 0.0
    for _ in range(iters):
        x = ops.high_adjoint(ops.high(x / np.linalg.norm(x)))
        val = float(np.linalg.norm(x))
    return val


def reference(ops: FrameOps) -> tuple[float, bool]:
    """(ARPACK's largest eigenvalue, converged?); unconverged (a cluster at the top of the
    spectrum), the largest Ritz value it reached, a lower bound like the others."""
    n = ops.n
    op = sla.LinearOperator((n, n), matvec=lambda x: ops.high_adjoint(ops.high(x.reshape(n, 1))).ravel(), dtype=float)
    v0 = np.random.default_rng(1).standard_normal(n)
    try:
        return float(sla.eigsh(op, k=1, which="LA", tol=1e-6, ncv=64, v0=v0, maxiter=60)[0][0]), True
    except sla.ArpackNoConvergence as exc:
        return float(np.max(exc.eigenvalues)) if len(exc.eigenvalues) else float("nan"), False


if __name__ == "__main__":
    rows = []
    for rel in CASES:
        if not (MESHES / rel).exists():
            continue
        V, F = load_mesh(rel)
        topo = build_topology(F, len(V))
        ops = FrameOps(topo)
        ref, converged = reference(ops)
        power = [power_iteration(ops, k) for k in POWER]
        lanczos = [numpy_ref.op_norm_sq(ops, k, 0) for k in LANCZOS]
        used = numpy_ref.op_norm_sq(ops, LANCZOS_STEPS, 0) * LIPSCHITZ_SAFETY
        ref = ref if converged else float(np.nanmax([ref] + power + lanczos))
        print(rel, ref, power, lanczos, flush=True)
        rows.append([rel, len(V), f"{100 * topo.counts()['regular'] / len(V):.0f} %", f"{ref:.4f}" + ("" if converged else " (ARPACK unconverged: the largest estimate)")]
                    + [f"{e:.4f} ({e / ref:.3f})" for e in power + lanczos] + [f"{used / ref:.3f}"])
    write_report("opnorm.md", "Operator norm ‖W_high‖²: Lanczos and power-iteration estimates (float64)", [
        f"Each estimate with its ratio to ARPACK's value in brackets. The solver uses {LANCZOS_STEPS} Lanczos steps "
        f"(three random columns, the largest Ritz value) times {LIPSCHITZ_SAFETY}; before, 30 power iterations "
        "times 1.05. Every Lanczos step and every power iteration costs one product W_highᵀ W_high.", "",
        md_table(["mesh", "n", "regular vertices", "ARPACK"] + [f"power, {k} iterations" for k in POWER]
                 + [f"Lanczos, {k} steps" for k in LANCZOS] + ["solver's L / ARPACK"], rows)])
