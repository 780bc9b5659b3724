"""Optional stages after the variational solve, for vertex positions (beyond the paper).

- **polish**: a few Taubin λ|μ iterations (λ = 0.5, μ = −0.53), the non-shrinking low-pass of
  Taubin (1995), over feature-aware umbrella weights ``w_ij = max(n_i·n_j, 0)^p`` from the
  vertex normals of the solved surface (``p = 0``: the uniform umbrella). The ℓ1 model removes
  the impulses and flattens the surface between features, but leaves a small residual
  roughness in the face normals; a short low-pass removes most of it, and the weights keep it
  from rounding the creases that the model kept.
- **normal displacement**: keep only the component of each vertex's displacement along the
  vertex normal of the denoised surface, ``S̃ + n nᵀ(S − S̃)``. The solver's regulariser also
  moves vertices tangentially (it evens out the triangulation), which costs vertex accuracy and
  moves per-vertex attributes off the points they belong to; noise from a scanner, and the
  paper's noise model, act along the normal. With this stage the sampling of the input surface
  is kept.
- **normal filtering** (:func:`filter_normals`, after the other stages): a few iterations of
  bilateral normal filtering (Zheng et al. 2011) over the faces that share an edge, then the
  vertex update of Sun et al. (2007) with the boundary held (:mod:`warpframe.normal_filter`).
  What the ℓ1 model leaves of the noise is a small, nearly flat roughness of the face normals;
  two iterations of the range-weighted mean remove it without crossing the creases, whose
  normals differ by far more than the range σ (docs/design.md §5). Here in float64 on the host:
  the numpy backend's path, and the oracle of the kernels that the fast backends run instead
  (``DeviceMesh.filter_normals``).

The first two stages are O(n), here on the host in float64 (SciPy sparse): the numpy backend's path, and
the oracle of the kernels that the fast backends run instead (``DeviceSolver.refined``,
docs/design.md §5). They are measured against the plain model in ``bench/results/quality.md``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .metrics import folded_faces, vertex_normals
from .model import power_squarings
from .normal_filter import adjacent_pairs, bilateral_filter, face_adjacency, vertex_faces
from .topology import Topology

TAUBIN_LAMBDA = 0.5
TAUBIN_MU = -0.53
#: Rounds of the fold guard's local averaging before it falls back on the input's positions.
UNFOLD_ROUNDS = 10
#: The normal filtering's range σ (on ``||n_i - n_j||``), spatial σ (in mean distances between
#: the centroids of faces that share an edge) and vertex-update sweeps: the defaults of the
#: bilateral filter's reference implementation (bench/normal_filters.py says where they are).
NORMAL_FILTER_SIGMA_R = 0.35
NORMAL_FILTER_SIGMA_S = 1.0
NORMAL_FILTER_SWEEPS = 10


def umbrella(topo: Topology, normals: np.ndarray | None = None, sharpness: float = 0.0) -> sp.csr_matrix:
    """The (n, n) weighted mean-of-neighbours operator; an isolated vertex's row is zero.

    Without ``normals`` (or with ``sharpness`` 0) every neighbour weighs the same. Otherwise
    neighbour j of i weighs ``max(n_i·n_j, 0)^sharpness`` (plus a tiny floor, so that a vertex
    whose neighbours all face away still averages them). The uniform one is the topology's
    :meth:`~warpframe.topology.Topology.neighbour_mean`, built once and read-only.
    """
    if normals is None or sharpness == 0:
        return topo.neighbour_mean()
    n = topo.n_vertices
    rows = topo.row_of_entries()
    nbrs = topo.neighbors.astype(np.int64)
    N = np.asarray(normals, dtype=np.float64)
    w = _power(np.clip(np.einsum("ij,ij->i", np.take(N, rows, axis=0), np.take(N, nbrs, axis=0)), 0.0, 1.0),
               sharpness) + 1e-12
    total = np.bincount(rows, weights=w, minlength=n)
    return topo.entry_matrix(w / total[rows])


def _power(x: np.ndarray, p: float) -> np.ndarray:
    """``x ** p``, by repeated squaring when ``p`` is a power of two (:func:`~warpframe.model.power_squarings`)."""
    k = power_squarings(p)
    if k is None:
        return x**p
    for _ in range(k):
        x = x * x
    return x


def taubin(S: np.ndarray, topo: Topology, iterations: int, *, lam: float = TAUBIN_LAMBDA, mu: float = TAUBIN_MU,
           normals: np.ndarray | None = None, sharpness: float = 0.0, fixed: np.ndarray | None = None) -> np.ndarray:
    """``iterations`` Taubin λ|μ steps on an (n, d) array over :func:`umbrella`'s weights
    (fixed during the steps); isolated vertices, and those of the mask ``fixed``, do not move."""
    X = np.array(S, dtype=np.float64)
    if iterations <= 0:
        return X
    P = umbrella(topo, normals, sharpness)
    moving = (topo.valence > 0) if fixed is None else (topo.valence > 0) & ~fixed
    moving = moving[:, None]
    for _ in range(iterations):
        X = X + lam * np.where(moving, P @ X - X, 0.0)
        X = X + mu * np.where(moving, P @ X - X, 0.0)
    return X


def refine(S_noisy: np.ndarray, S: np.ndarray, topo: Topology, *, polish: int, sharpness: float,
           displacement: str, unfold_folds: bool = False, pin_boundary: bool = False) -> np.ndarray:
    """The stages after the solve, in order: the boundary's vertices back at their input
    positions (``pin_boundary``), normal displacement (when asked), polish over weights from the
    normals of that surface (the pinned rim held), normal displacement again, the fold guard
    (when asked)."""
    X = np.array(S, dtype=np.float64)
    rim = topo.open_rim() if pin_boundary else None
    if pin_boundary:  # the polish and the displacement then work against the rim where it stays
        X[rim] = np.asarray(S_noisy, dtype=np.float64)[rim]
    if displacement == "normal":
        X = normal_displacement(S_noisy, X, topo.faces)
    if polish > 0:
        N = vertex_normals(X, topo.faces) if sharpness > 0 else None
        X = taubin(X, topo, polish, normals=N, sharpness=sharpness, fixed=rim)
        if displacement == "normal":
            X = normal_displacement(S_noisy, X, topo.faces)
    if unfold_folds:
        X = unfold(S_noisy, X, topo, pinned=rim)
    return X


def filter_normals(S: np.ndarray, topo: Topology, iterations: int) -> np.ndarray:
    """``iterations`` of bilateral normal filtering over the faces that share an edge, then
    :data:`NORMAL_FILTER_SWEEPS` sweeps of the vertex update that fits the mesh to the filtered
    normals; the vertices of open boundaries (an edge of one face) and isolated ones do not
    move. The spatial σ is in each component's own unit (its mean distance between the
    centroids of edge-adjacent faces), so that a component comes out as it would alone.
    Returns (n, 3) float64 (a copy of ``S`` when there is nothing to filter)."""
    X = np.array(S, dtype=np.float64)
    F = topo.faces
    if iterations <= 0 or len(F) == 0:
        return X
    adj, rim = face_adjacency(topo)
    if not adj.nnz:
        return X
    return bilateral_filter(X, F, adj, adjacent_pairs(adj), vertex_faces(F, topo.n_vertices),
                            normal_iterations=iterations, vertex_iterations=NORMAL_FILTER_SWEEPS,
                            sigma_s=NORMAL_FILTER_SIGMA_S, sigma_r=NORMAL_FILTER_SIGMA_R, fixed=rim,
                            face_component=topo.components()[1][F[:, 0]])


def unfold(S_noisy: np.ndarray, S: np.ndarray, topo: Topology, rounds: int = UNFOLD_ROUNDS, *,
           pinned: np.ndarray | None = None) -> np.ndarray:
    """The fold guard: the result has no fold that the input does not have.

    A fold is a face that :func:`~warpframe.metrics.folded_faces` flags (its normal against the
    surface around it); thin slivers of scans fold when their vertices move by a fraction of an
    edge. Each round moves the vertices of the new folds to the mean of their neighbours, for
    at most ``rounds`` rounds; the vertices of any fold still new, and their neighbours, then
    take the input's positions, until none is left (a face whose neighbourhood is the input's
    folds only where the input does, so this ends). Folds of the input stay: they may be
    creases sharper than 90°. The vertices of the (n,) bool mask ``pinned`` (the open rim under
    ``pin_boundary``) are at their input positions and stay there: the rounds move the others.
    """
    F = topo.faces
    X = np.array(S, dtype=np.float64)
    new = folded_faces(X, F)
    if not np.any(new):  # the common case costs one evaluation
        return X
    allowed = folded_faces(S_noisy, F)
    new &= ~allowed
    if not np.any(new):
        return X
    P = umbrella(topo)
    for _ in range(rounds):
        v = np.unique(F[new])
        if pinned is not None:
            v = v[~pinned[v]]
        X[v] = P[v] @ X
        new = folded_faces(X, F) & ~allowed
        if not np.any(new):
            return X
    St = np.asarray(S_noisy, dtype=np.float64)
    fixed = np.zeros(len(X), dtype=bool)
    while np.any(new):
        v = np.unique(F[new])
        fixed[v] = True
        fixed[P[v].indices] = True  # and their neighbours
        X[fixed] = St[fixed]
        new = folded_faces(X, F) & ~allowed
    return X


def normal_displacement(S_noisy: np.ndarray, S: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``S̃ + n nᵀ(S − S̃)`` with n the area-weighted vertex normal of S; a vertex without a
    normal (isolated, or only degenerate faces) keeps S."""
    St = np.asarray(S_noisy, dtype=np.float64)
    X = np.asarray(S, dtype=np.float64)
    N = vertex_normals(X, faces)
    out = St + N * np.sum(N * (X - St), axis=1, keepdims=True)
    none = ~np.any(N != 0.0, axis=1)
    out[none] = X[none]
    return out
