"""Two optional stages after the variational solve, for vertex positions (beyond the paper).

- **polish**: a few Taubin λ|μ iterations (uniform umbrella weights, λ = 0.5, μ = −0.53), the
  non-shrinking low-pass of Taubin (1995). The ℓ1 model removes the impulses and flattens the
  surface between features, but leaves a small residual roughness in the face normals on
  organic, irregularly meshed surfaces; a short low-pass removes most of it.
- **normal displacement**: keep only the component of each vertex's displacement along the
  vertex normal of the denoised surface, ``S̃ + n nᵀ(S − S̃)``. The solver's regulariser also
  moves vertices tangentially (it evens out the triangulation), which costs vertex accuracy and
  moves per-vertex attributes off the points they belong to; noise from a scanner, and the
  paper's noise model, act along the normal. With this stage the sampling of the input surface
  is kept.

Both stages are O(n) on the host (SciPy sparse); they are measured against the plain model in
``bench/results/quality.md``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .metrics import vertex_normals
from .topology import Topology

TAUBIN_LAMBDA = 0.5
TAUBIN_MU = -0.53
DISPLACEMENTS = ("normal", "free")


def umbrella(topo: Topology) -> sp.csr_matrix:
    """The (n, n) mean-of-neighbours operator; an isolated vertex's row is zero."""
    n = topo.n_vertices
    val = topo.valence.astype(np.float64)
    w = np.repeat(np.divide(1.0, val, out=np.zeros(n), where=val > 0), topo.valence)
    return sp.csr_matrix((w, topo.neighbors.astype(np.int64), topo.offsets.astype(np.int64)), shape=(n, n))


def taubin(S: np.ndarray, topo: Topology, iterations: int, *, lam: float = TAUBIN_LAMBDA, mu: float = TAUBIN_MU) -> np.ndarray:
    """``iterations`` Taubin λ|μ steps on an (n, d) array; isolated vertices do not move."""
    X = np.array(S, dtype=np.float64)
    if iterations <= 0:
        return X
    P = umbrella(topo)
    moving = (topo.valence > 0)[:, None]
    for _ in range(iterations):
        X = X + lam * np.where(moving, P @ X - X, 0.0)
        X = X + mu * np.where(moving, P @ X - X, 0.0)
    return X


def normal_displacement(S_noisy: np.ndarray, S: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``S̃ + n nᵀ(S − S̃)`` with n the area-weighted vertex normal of S; a vertex without a
    normal (isolated, or only degenerate faces) keeps S."""
    St = np.asarray(S_noisy, dtype=np.float64)
    X = np.asarray(S, dtype=np.float64)
    span = float(np.ptp(X)) if X.size else 0.0
    N = vertex_normals((X - X.mean(axis=0)) / span if span > 0 else X, faces)  # no under/overflow at any scale
    out = St + N * np.sum(N * (X - St), axis=1, keepdims=True)
    none = ~np.any(N != 0.0, axis=1)
    out[none] = X[none]
    return out
