"""Two feature-preserving mesh denoisers from the literature, as benchmark peers.

* :func:`bilateral_normal_filtering`: Zheng, Fu, Au, Tai, "Bilateral Normal Filtering for Mesh
  Denoising", IEEE TVCG 2011, local (iterative) scheme.
* :func:`guided_normal_filtering`: Zhang, Deng, Zhang, Bouaziz, Liu, "Guided Mesh Normal
  Filtering", Computer Graphics Forum (Pacific Graphics) 2015, local scheme.

Both filter the face normals, then move the vertices to fit them with the update of Sun et al.
2007, ``x_i += 1/|F_i| Σ_{f∈F_i} n_f (n_f · (c_f - x_i))`` (Jacobi sweeps, centroids refreshed
each sweep). Each is ``f(V, F, **params) -> V'`` like the peers in ``peers.py``.

Defaults are those of the authors' C++ code, github.com/bldeng/GuidedDenoising (read at commit
c44b55b35b950930b8b3ab54cddad7435002b32a), ``src/Denoising/Algorithms/``:

``BilateralNormalFilteringForMeshDenoising.cpp`` (``initParameters``, local scheme)
    "Denoise Type" = Local; "Face Neighbor" = common vertices (``neighbourhood="vertex"``), the
    central face excluded (``getAllFaceNeighbor(..., false)``); "Multiple(* sigma_c)" = 1.0
    (``sigma_s``: the spatial σ in units of the mean distance between the centroids of faces
    sharing an edge, ``getSigmaC``, measured once on the noisy mesh); "sigma_s" = 0.35 (``sigma_r``:
    the range σ, on ``||n_i - n_j||``); "Normal Iteration Num." = 20; "Vertex Iteration Num." =
    10, run once after the normal iterations with the boundary vertices fixed
    (``updateVertexPosition(..., true)``). Weights ``A_j W_s W_r``; areas and centroids stay those
    of the noisy mesh while the normals iterate.

``GuidedMeshNormalFiltering.cpp`` (``initParameters``, ``updateFilteredNormalsLocalScheme``)
    "Face Neighbor" = geometrical (``neighbourhood="radius"``: the faces reached from face i
    through faces sharing a vertex without leaving the ball of radius r around its centroid,
    ``getRadiusBasedFaceNeighbor``, found once on the noisy mesh); "include central face" = true;
    "Multiple(* avg face dis.)" = 2.0 (``radius``: r in units of the mean edge-adjacent centroid
    distance); "Multiple(* sigma_s)" = 1.0 (``sigma_s``, same unit, re-measured every iteration);
    "sigma_r" = 0.35; "(Local)Normal Iteration Num." = 20; "Vertex Iteration Num." = 10, run
    after *every* normal iteration, boundary free (``updateVertexPosition(..., false)``); normals,
    areas and centroids are those of the current mesh in each iteration. Candidate patches of
    face i: the patches centred at i and at each face sharing a vertex with i
    (``getAllGuidedNeighborGMNF``), a patch being a face and the faces sharing a vertex with it.
    Consistency ``H = D · R``, ``D`` the largest ``||n_a - n_b||`` in the patch, ``R = max φ /
    (Σ φ + 1e-9)`` over its inner edges, ``φ = ||n_f - n_g||`` of the two faces of the edge
    (``getRangeAndMeanNormal``); the guidance normal is the area-weighted mean normal of the
    candidate with the smallest ``H`` (first one on ties, neighbours in increasing index, i last).

Differences from the reference, on degenerate input only: a face whose weights sum to zero keeps
its normal (the reference divides by zero); a patch without an inner edge is never preferred
(``H = inf``; the reference gives it ``-1e9 · D``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from warpframe.normal_filter import (adjacent_pairs, bilateral_filter, bilateral_normals, entry_rows, face_adjacency,
                                     face_geometry, mean_adjacent_distance, spatial_weights, square_distances,
                                     unit_rows, update_vertices)
from warpframe.topology import build_topology, validate_faces

#: the reference's defaults (module docstring)
BNF_DEFAULTS = {"normal_iterations": 20, "vertex_iterations": 10, "sigma_s": 1.0, "sigma_r": 0.35,
                "neighbourhood": "vertex"}
GNF_DEFAULTS = {"normal_iterations": 20, "vertex_iterations": 10, "sigma_s": 1.0, "sigma_r": 0.35,
                "radius": 2.0, "neighbourhood": "radius"}
#: tuning grids: range σ around the default, and the number of normal iterations
BNF_GRID = [{"sigma_r": s, "normal_iterations": k} for s in (0.2, 0.35, 0.5) for k in (10, 20, 40)]
GNF_GRID = [{"sigma_r": s, "normal_iterations": k} for s in (0.25, 0.35, 0.5) for k in (10, 20, 30)]

_CHOICES = {"bilateral_normal_filtering": ("vertex", "edge"), "guided_normal_filtering": ("radius", "vertex")}
_EPSILON = 1.0e-9  # the reference's ε in R(P)
_GRAM_CHUNK = 1 << 21  # entries of one block of patch Gram matrices


# ---------------------------------------------------------------- parameters and mesh tables


def _resolve(name: str, defaults: dict, params: dict) -> dict:
    """``defaults`` updated by ``params``, checked: ValueError on an unknown or invalid parameter."""
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        raise ValueError(f"{name}: unknown parameter(s) {unknown}; known: {sorted(defaults)}")
    p = {**defaults, **params}
    for key in ("normal_iterations", "vertex_iterations"):
        if not isinstance(p[key], (int, np.integer)) or isinstance(p[key], bool) or p[key] < 0:
            raise ValueError(f"{name}: {key} must be a non-negative integer, got {p[key]!r}")
    for key in set(p) & {"sigma_s", "sigma_r", "radius"}:
        if not isinstance(p[key], (int, float, np.number)) or not np.isfinite(p[key]) or p[key] <= 0:
            raise ValueError(f"{name}: {key} must be a positive number, got {p[key]!r}")
    if p["neighbourhood"] not in _CHOICES[name]:
        raise ValueError(f"{name}: neighbourhood must be one of {_CHOICES[name]}, got {p['neighbourhood']!r}")
    return p


def _check_mesh(V, F) -> tuple[np.ndarray, np.ndarray]:
    """(V float64 copy, F int64), or ValueError on shapes, on no faces, and on faces that the
    topology rejects (indices out of range, a vertex repeated in a face)."""
    V = np.array(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"expected V (n, 3) and F (m, 3), got {V.shape} and {F.shape}")
    return V, validate_faces(F, len(V))


class _Tables:
    """Connectivity of a triangle mesh, fixed while the vertices move.

    ``vf``: (n, m) vertex-face incidence; ``ring``: (m, m) faces sharing at least one vertex,
    self excluded, sorted indices; ``edge``: (m, m) faces sharing an edge, and ``pairs``: (e, 2)
    the same, each pair once; ``boundary``: (n,) vertices on an edge of a single face.
    """

    def __init__(self, F: np.ndarray, n: int):
        m = len(F)
        fv = sp.csr_matrix((np.ones(3 * m), (np.repeat(np.arange(m), 3), F.ravel())), shape=(m, n))
        self.vf = fv.T.tocsr()
        shared = (fv @ self.vf).tocoo()  # shared vertex counts: 3 on the diagonal
        off = shared.row != shared.col
        self.ring = sp.csr_matrix((np.ones(off.sum()), (shared.row[off], shared.col[off])), shape=(m, m))
        self.ring.sort_indices()
        self.edge, self.boundary = face_adjacency(build_topology(F, n))
        self.pairs = adjacent_pairs(self.edge)


# ---------------------------------------------------------------- bilateral normal filtering


def bilateral_normal_filtering(V, F, **params) -> np.ndarray:
    """Bilateral normal filtering (Zheng et al. 2011, local scheme); defaults ``BNF_DEFAULTS``.

    ``normal_iterations`` times, each face normal becomes the normalised sum over its neighbours j
    (faces sharing a vertex, or an edge with ``neighbourhood="edge"``; the face itself excluded)
    of ``A_j W_s(||c_i - c_j||) W_r(||n_i - n_j||) n_j`` with Gaussians of σ = ``sigma_s`` mean
    adjacent-centroid distances and σ = ``sigma_r``; then ``vertex_iterations`` sweeps of the
    vertex update, boundary vertices fixed. Returns the new (n, 3) vertices.
    """
    p = _resolve("bilateral_normal_filtering", BNF_DEFAULTS, params)
    V, F = _check_mesh(V, F)
    tables = _Tables(F, len(V))
    nb = tables.ring if p["neighbourhood"] == "vertex" else tables.edge
    return bilateral_filter(V, F, nb, tables.pairs, tables.vf, normal_iterations=p["normal_iterations"],
                            vertex_iterations=p["vertex_iterations"], sigma_s=p["sigma_s"], sigma_r=p["sigma_r"],
                            fixed=tables.boundary)


# ---------------------------------------------------------------- guided mesh normal filtering


def _radius_neighbourhood(ring: sp.csr_matrix, C: np.ndarray, radius: float) -> sp.csr_matrix:
    """(m, m) pattern, i included in row i: the faces reached from face i through faces sharing
    a vertex, stepping only on faces whose centroid lies within ``radius`` of c_i (breadth first,
    all faces at once)."""
    m = len(C)
    step = (ring + sp.identity(m, format="csr")).tocsr()
    known = np.arange(m, dtype=np.int64) * (m + 1)  # keys i·m + j, sorted
    front = sp.identity(m, format="csr")
    while front.nnz:
        reach = (front @ step).tocoo()
        near = square_distances(C[reach.row], C[reach.col]) <= radius**2
        keys = reach.row[near].astype(np.int64) * m + reach.col[near]
        new = keys[~np.isin(keys, known, assume_unique=True)]
        known = np.union1d(known, new)
        front = sp.csr_matrix((np.ones(len(new)), (new // m, new % m)), shape=(m, m))
    return sp.csr_matrix((np.ones(len(known)), (known // m, known % m)), shape=(m, m))


class _Patches:
    """The GNF patches, one per face j: j and the faces sharing a vertex with it.

    ``members``: (m, m) pattern; ``size``: (m,) member counts; ``padded``: (m, K) the members of
    each patch, neighbours in increasing index then j, padded with j (so the candidates of face
    i, in the reference's order, are ``padded[i]``); ``inner``: (m, e) the edges (``pairs``
    rows) of each patch whose two faces are both in it.
    """

    def __init__(self, tables: _Tables):
        ring = tables.ring
        m = ring.shape[0]
        self.members = (ring + sp.identity(m, format="csr")).tocsr()
        count = np.diff(ring.indptr)
        self.size = count + 1
        self.padded = np.repeat(np.arange(m)[:, None], count.max(initial=0) + 1, axis=1)
        self.padded[entry_rows(ring), np.arange(ring.nnz) - np.repeat(ring.indptr[:-1], count)] = ring.indices
        e = len(tables.pairs)
        sides = sp.csr_matrix((np.ones(2 * e), (tables.pairs.T.ravel(), np.tile(np.arange(e), 2))), shape=(m, e))
        inner = (self.members @ sides).tocsr()
        inner.data = (inner.data == 2).astype(np.float64)
        inner.eliminate_zeros()
        inner.sort_indices()
        self.inner = inner


def _max_normal_difference(N: np.ndarray, padded: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Per patch, D = max ||n_a - n_b|| over its ``size`` members (the first ones of its row of
    ``padded``), from Gram matrices (``||a - b||² = 2 - 2 a·b`` for unit normals) of the patches
    of each size, in blocks."""
    out = np.empty(len(padded))
    for k in np.unique(size):
        rows = np.flatnonzero(size == k)
        step = max(1, _GRAM_CHUNK // (k * k))
        for start in range(0, len(rows), step):
            block = rows[start:start + step]
            P = N[padded[block, :k]]
            lowest = np.matmul(P, P.transpose(0, 2, 1)).reshape(len(block), -1).min(axis=1)
            out[block] = np.sqrt(np.maximum(2.0 - 2.0 * lowest, 0.0))
    return out


def _edge_saliency(N: np.ndarray, pairs: np.ndarray, inner: sp.csr_matrix) -> np.ndarray:
    """Per patch, R = max φ / (Σ φ + ε) over its inner edges, φ = ||n_f - n_g||; inf without one."""
    phi = np.linalg.norm(N[pairs[:, 0]] - N[pairs[:, 1]], axis=1)
    total = inner @ phi
    has = np.diff(inner.indptr) > 0
    peak = np.zeros(inner.shape[0])
    if has.any():
        peak[has] = np.maximum.reduceat(phi[inner.indices], inner.indptr[:-1][has])
    return np.where(has, peak / (total + _EPSILON), np.inf)


def _guidance_normals(N: np.ndarray, A: np.ndarray, tables: _Tables, patches: _Patches) -> np.ndarray:
    """Per face, the area-weighted mean normal of its most consistent candidate patch (least
    H = D · R)."""
    mean = unit_rows(patches.members @ (A[:, None] * N), N)
    H = _max_normal_difference(N, patches.padded, patches.size) * _edge_saliency(N, tables.pairs, patches.inner)
    H = np.where(np.isnan(H), np.inf, H)  # D = 0 with R = inf: a flat patch without inner edge
    best = patches.padded[np.arange(len(N)), np.argmin(H[patches.padded], axis=1)]
    return mean[best]


def guided_normal_filtering(V, F, **params) -> np.ndarray:
    """Guided mesh normal filtering (Zhang et al. 2015, local scheme); defaults ``GNF_DEFAULTS``.

    ``normal_iterations`` times: compute the guidance normals g of the current mesh (see
    ``_guidance_normals``), replace each face normal by the normalised sum over its neighbourhood
    (``neighbourhood="radius"``: faces connected to it within ``radius`` mean adjacent-centroid
    distances of the noisy mesh; ``"vertex"``: faces sharing a vertex; the face itself included)
    of ``A_j W_s(||c_i - c_j||) W_r(||g_i - g_j||) n_j`` (σ = ``sigma_s`` mean adjacent-centroid
    distances of the current mesh, σ = ``sigma_r``), then run ``vertex_iterations`` sweeps of the
    vertex update. Returns the new (n, 3) vertices.
    """
    p = _resolve("guided_normal_filtering", GNF_DEFAULTS, params)
    V, F = _check_mesh(V, F)
    tables = _Tables(F, len(V))
    patches = _Patches(tables)
    _, _, C = face_geometry(V, F)
    if p["neighbourhood"] == "radius":
        nb = _radius_neighbourhood(tables.ring, C, p["radius"] * mean_adjacent_distance(C, tables.pairs))
    else:
        nb = patches.members
    for _ in range(p["normal_iterations"]):
        N, A, C = face_geometry(V, F)
        spatial = spatial_weights(nb, A, C, p["sigma_s"] * mean_adjacent_distance(C, tables.pairs))
        N = bilateral_normals(nb, spatial, _guidance_normals(N, A, tables, patches), N, p["sigma_r"])
        V = update_vertices(V, F, N, tables.vf, p["vertex_iterations"])
    return V


#: name -> (function, default kwargs, tuning grid), as ``peers.PEERS``
FILTERS = {
    "BNF (Zheng et al. 2011)": (bilateral_normal_filtering, {}, BNF_GRID),
    "GNF (Zhang et al. 2015)": (guided_normal_filtering, {}, GNF_GRID),
}
