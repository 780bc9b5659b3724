"""An independent solver for the model: primal-dual Chambolle–Pock on K = [I; W_high].

It uses an explicit sparse matrix for W_high, built column by column from the oracle, and none
of warpframe's solver code. Small meshes only.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from warpframe.model import FrameOps, project
from warpframe.options import fidelity_weights


def high_pass_matrix(topo) -> sp.csr_matrix:
    n = topo.n_vertices
    ops = FrameOps(topo)
    cols = [sp.csr_matrix(ops.high(np.eye(n)[:, [j]]).reshape(-1, 1)) for j in range(n)]
    return sp.hstack(cols).tocsr()  # (6n, n), rows ordered (vertex, row)


def chambolle_pock(topo, S_noisy, *, lam, nu, fidelity, group, odd_weight=1.0, iters=40000):
    """min_S h(S) + w1‖S − S̃‖₁ + ν Σ_g ‖(D W S)_g‖, returning S (n, d); D weights the odd
    rows 4-6 (entries 3, 4, 5 of each vertex's six high-pass coefficients) by ``odd_weight``."""
    w1, lam_eff = fidelity_weights(fidelity, lam)
    # Solve for S/a, with a the extent of S̃: the balanced steps below suit data of unit size.
    # min h(S) + ... over S = a S' is a times min w1|S' − S̃'| + (λa)/2 |S' − S̃'|² + ν Σ‖(D W S')_g‖.
    a = float(np.linalg.norm(np.ptp(S_noisy, axis=0))) or 1.0
    if w1 > 0:
        lam_eff = lam_eff * a
    else:  # the ℓ2 model ½‖S − S̃‖² (w1 = 0) is a² times ½‖S' − S̃'‖² + (ν/a) Σ‖…‖
        nu = nu / a
    Wm = high_pass_matrix(topo)
    row_w = np.where(np.arange(Wm.shape[0]) % 6 < 3, 1.0, odd_weight)
    Wm = (sp.diags(row_w) @ Wm).tocsr()
    n, d = S_noisy.shape
    St = S_noisy.astype(np.float64) / a
    L2 = sp.linalg.svds(Wm, k=1, return_singular_vectors=False)[0] ** 2 + w1
    tau = sigma = 0.99 / np.sqrt(L2)
    x = St.copy()
    xbar = x.copy()
    p1 = np.zeros_like(St)
    p2 = np.zeros((n, 6, d))
    gamma = lam_eff  # strong convexity of h: use the accelerated variant when available
    for _ in range(iters):
        if w1 > 0:
            p1 = np.clip(p1 + sigma * xbar - sigma * St, -w1, w1)
        q = p2 + sigma * (Wm @ xbar).reshape(n, 6, d)
        p2 = project(q, nu, group)
        kt = w1 * p1 + (Wm.T @ p2.reshape(6 * n, d))
        x_old = x
        x = (x - tau * kt + tau * lam_eff * St) / (1.0 + tau * lam_eff)
        if gamma > 0:
            theta = 1.0 / np.sqrt(1.0 + 2.0 * gamma * tau)
            tau, sigma = tau * theta, sigma / theta
        else:
            theta = 1.0
        xbar = x + theta * (x - x_old)
    return a * x
