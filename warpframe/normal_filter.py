"""Bilateral filtering of face normals, and the vertex update that fits a mesh to filtered normals.

- **Bilateral normal filtering** (Zheng, Fu, Au, Tai, IEEE TVCG 2011, local scheme): each face
  normal becomes the normalised sum over its neighbour faces j of
  ``A_j exp(-||c_i - c_j||² / 2σ_s²) exp(-||n_i - n_j||² / 2σ_r²) n_j`` (areas A, centroids c
  and the spatial weights of the mesh the filter starts from).
- **Vertex update** (Sun, Rosin, Martin, Langbein, IEEE TVCG 2007): Jacobi sweeps of
  ``x_i += 1/|F_i| Σ_{f∈F_i} n_f (n_f · (c_f - x_i))``, centroids refreshed every sweep.

:func:`warpframe.refine.filter_normals` runs them after the variational solve (docs/design.md
§5), over the faces that share an edge; the literature peers of ``bench/normal_filters.py``
(bilateral and guided normal filtering, with the reference implementation's neighbourhoods)
are built from the same steps. Host code, float64, SciPy sparse, O(faces) per step: the oracle
of the kernels of ``DeviceMesh.filter_normals``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .topology import Topology

#: the most faces on one edge that the face adjacency links pairwise; an edge of more (a "book"
#: of faces, which a damaged file can hold thousands of) links none, where its k faces would
#: make k² pairs (3000 faces: 9M pairs, 0.7 GB)
MAX_LINKED_FACES = 16


def unit_rows(X: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of ``X`` scaled to unit length; rows of zero length are taken from ``fallback``."""
    length = np.linalg.norm(X, axis=1, keepdims=True)
    return np.where(length > 0, X / np.where(length > 0, length, 1.0), fallback)


def square_distances(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Row-wise ``||x - y||²``."""
    D = X - Y
    return np.einsum("ij,ij->i", D, D)


def columns(X: np.ndarray) -> np.ndarray:
    """The columns of an (k, d) array as the rows of a C-contiguous (d, k) float64 array: the
    host's gathers then read contiguous 1-D arrays, several times faster than row gathers of
    the (k, d) array (docs/design.md §7)."""
    return np.ascontiguousarray(np.asarray(X, dtype=np.float64).T)


def pair_square_distances(X: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``||X[i] - X[j]||²`` for index arrays ``i`` and ``j``, coordinate by coordinate."""
    out = np.zeros(len(i))
    for x in columns(X):
        d = x[i]
        d -= x[j]
        d *= d
        out += d
    return out


def entry_rows(M: sp.csr_matrix) -> np.ndarray:
    """The row index of each stored entry of a CSR matrix."""
    return np.repeat(np.arange(M.shape[0]), np.diff(M.indptr))


def face_geometry(V: np.ndarray, F: np.ndarray):
    """(unit normals, areas, centroids) of the faces; a zero-area face gets a zero normal.
    Coordinate by coordinate (:func:`columns`)."""
    P = [[x[F[:, k]] for x in columns(V)] for k in range(3)]  # P[corner][coordinate], each (m,)
    e1 = [p1 - p0 for p0, p1 in zip(P[0], P[1])]
    e2 = [p2 - p0 for p0, p2 in zip(P[0], P[2])]
    cross = np.stack([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
                      e1[0] * e2[1] - e1[1] * e2[0]], axis=1)
    length = np.linalg.norm(cross, axis=1)
    centroid = np.stack([(P[0][c] + P[1][c] + P[2][c]) / 3.0 for c in range(3)], axis=1)
    return unit_rows(cross, np.zeros_like(cross)), 0.5 * length, centroid


def vertex_faces(F: np.ndarray, n: int) -> sp.csr_matrix:
    """(n, m) vertex-face incidence (1 where the vertex is a corner of the face)."""
    m = len(F)
    return sp.csr_matrix((np.ones(3 * m), (F.ravel(), np.repeat(np.arange(m), 3))), shape=(n, m))


def face_adjacency(topo: Topology, order: np.ndarray | None = None) -> tuple[sp.csr_matrix, np.ndarray]:
    """((m, m) CSR pattern of the faces that share an edge, symmetric, no diagonal, each row
    sorted; (n,) bool, the vertices of an edge that only one face has, ``topo.open_rim()``), with
    face ``k`` of the pattern ``topo.faces[order[k]]`` when ``order`` is given. An edge of
    2 < k ≤ ``MAX_LINKED_FACES`` faces links every two of them, one of more faces links none (a
    "book" of k faces on one edge would make k² pairs), and a duplicated face is linked to its
    copy.

    From the topology's half-edge entries (:attr:`~warpframe.topology.Topology.face_entries`),
    with no sort of the edges: where each of an edge's two entries holds one half-edge (an
    interior edge of a consistently oriented manifold), the face across a half-edge is the face
    of the reverse entry's half-edge, and each face's row is its (at most three) faces across,
    sorted and deduplicated in an (m, 3) table. The other edges (non-manifold, flipped,
    duplicated) are grouped by a sort of their few half-edges, and their pairs merged in by
    SciPy's assembly. 0.26–0.33 s at 655k vertices in the device's face order, where grouping
    the 3m edges and assembling the pairs took 0.63–0.74 s (docs/design.md §7)."""
    he = (topo.face_entries if order is None else np.take(topo.face_entries, order, axis=0)).reshape(-1)
    face = np.repeat(np.arange(len(he) // 3, dtype=np.int32), 3)
    across, tangled = _faces_across(topo, he, order)
    rim = topo.open_rim()
    if not tangled.size:
        return _rows_of_table(across), rim
    rev = topo.reverse[he[tangled]]
    rows, cols = _pairs_by_edge(np.minimum(he[tangled], rev), face[tangled])
    simple = across.reshape(-1) >= 0
    rows, cols = np.concatenate([face[simple], rows]), np.concatenate([across.reshape(-1)[simple], cols])
    m = len(face) // 3
    adj = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(m, m))  # no face is on one edge twice
    adj.data[:] = 1.0  # the assembly summed the repeats
    adj.sort_indices()
    return adj, rim


def sampled_face_pairs(topo: Topology, limit: int) -> np.ndarray:
    """(k, 2) int64 ``(f, g)``: each face ``f`` of an evenly strided sample of at most ``limit``
    faces (every face, below that) with each face ``g`` across one of its simple edges (one
    half-edge in each of its two entries, as :func:`_faces_across`). A pair of two sampled
    faces is listed from both sides. O(limit) gathers once the topology has its
    :meth:`~warpframe.topology.Topology.entry_faces`: a statistic's sample, not the adjacency
    (:func:`face_adjacency`)."""
    m = len(topo.faces)
    if m == 0:
        return np.zeros((0, 2), dtype=np.int64)
    sample = np.arange(0, m, -(-m // max(int(limit), 1)))
    across, simple, _ = _across_entries(topo, topo.face_entries[sample].reshape(-1))
    return np.stack([np.repeat(sample, 3)[simple], across[simple].astype(np.int64)], axis=1)


def _across_entries(topo: Topology, he: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the half-edges ``he`` (their entries): the face across each in the topology's own face
    order (-1 where its edge is not simple), and the masks of the simple ones (one half-edge in
    each of its two entries) and of those alone on their edge (an open edge)."""
    per_entry = topo.entry_half_edges()  # the same counts in any order of the faces
    rev = topo.reverse[he]
    here, there = per_entry[he], per_entry[rev]
    simple = (here == 1) & (there == 1)
    across = np.where(simple, topo.entry_faces()[rev], -1)  # the face of the reverse entry's half-edge
    return across, simple, here + there == 1


def _faces_across(topo: Topology, he: np.ndarray, order: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """For the half-edges ``he`` (their entries) of the faces ``topo.faces[order]`` (all faces in
    their own order when ``order`` is None), three per face: the (m, 3) face across each, in that
    order (-1 where its edge is not simple: one half-edge in each of its two entries), and the
    positions of the half-edges that are neither simple nor the one face of their edge (tangled:
    non-manifold, flipped, duplicated)."""
    across, simple, alone = _across_entries(topo, he)
    if order is not None:  # renumbered: face order[k] is face k here
        position = np.empty(len(order), dtype=np.int32)
        position[order] = np.arange(len(order), dtype=np.int32)
        across = np.where(simple, position[np.maximum(across, 0)], -1)
    return across.astype(np.int32, copy=False).reshape(-1, 3), np.flatnonzero(~simple & ~alone)


def _rows_of_table(across: np.ndarray) -> sp.csr_matrix:
    """The CSR pattern of an (m, 3) table of faces across (-1: none), each row sorted, a face met
    more than once (two faces on the same three vertices, a pillow) kept once; ``across`` is
    sorted in place."""
    m = len(across)
    across.sort(axis=1)  # -1 first
    keep = across >= 0
    keep[:, 1:] &= across[:, 1:] != across[:, :-1]
    if keep.all():  # a closed manifold: three faces across each
        return sp.csr_matrix((np.ones(3 * m), across.reshape(-1), np.arange(0, 3 * m + 1, 3)), shape=(m, m))
    indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(keep.view(np.int8).sum(axis=1, dtype=np.int64), out=indptr[1:])
    return sp.csr_matrix((np.ones(int(indptr[-1])), across[keep], indptr), shape=(m, m))


def _pairs_by_edge(edge: np.ndarray, face: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols): every two faces of half-edges on one ``edge`` (an id per half-edge), both ways,
    for the edges of at most ``MAX_LINKED_FACES`` half-edges."""
    by_edge = np.argsort(edge, kind="stable")
    edge, face = edge[by_edge], face[by_edge]
    start = np.flatnonzero(np.r_[True, edge[1:] != edge[:-1]])
    count = np.diff(np.r_[start, len(edge)])
    rows, cols = [np.zeros(0, dtype=face.dtype)], [np.zeros(0, dtype=face.dtype)]
    for c in np.unique(count[(count > 1) & (count <= MAX_LINKED_FACES)]):  # one pass per group size
        i, j = np.triu_indices(c, 1)
        s = start[count == c][:, None]
        a, b = face[s + i].ravel(), face[s + j].ravel()
        rows += [a, b]
        cols += [b, a]
    return np.concatenate(rows), np.concatenate(cols)


def adjacent_pairs(adj: sp.csr_matrix) -> np.ndarray:
    """(e, 2) the pairs ``(i, j)``, ``i < j``, of a symmetric pattern (:func:`face_adjacency`),
    each once, in ascending order."""
    i = entry_rows(adj)
    upper = i < adj.indices
    return np.stack([i[upper], adj.indices[upper].astype(np.int64)], axis=1)


def mean_adjacent_distance(C: np.ndarray, pairs: np.ndarray) -> float:
    """Mean distance between the centroids of faces sharing an edge (the unit of σ_s)."""
    if not len(pairs):
        raise ValueError("The mesh has no two faces that share an edge.")
    return float(np.mean(np.linalg.norm(C[pairs[:, 0]] - C[pairs[:, 1]], axis=1)))


def component_distances(C: np.ndarray, pairs: np.ndarray, face_component: np.ndarray) -> np.ndarray:
    """Per face, the mean distance between the centroids of the faces that share an edge in its
    own component (``face_component``: a label per face); 1 where a component has no such pair
    or where that mean is 0 (:func:`component_means`)."""
    d = np.linalg.norm(C[pairs[:, 0]] - C[pairs[:, 1]], axis=1)
    return component_means(face_component, face_component[pairs[:, 0]], d)


def component_means(face_component: np.ndarray, comp: np.ndarray, values: np.ndarray,
                    counts: np.ndarray | None = None) -> np.ndarray:
    """Per face, the mean of ``values`` over its component (``face_component``: a label per
    face; ``comp``: the component of each value; ``counts``: how many items each value sums,
    1 each when None); 1 where a component has no value or where that mean is 0 (no pair, or
    all centroids in one point). The spatial σ's unit, on the host and from the device's sums."""
    k = int(face_component.max()) + 1 if len(face_component) else 0
    count = np.bincount(comp, minlength=k) if counts is None else np.bincount(comp, weights=counts, minlength=k)
    mean = np.bincount(comp, weights=values, minlength=k) / np.maximum(count, 1)
    return np.where(mean > 0, mean, 1.0)[face_component]


def spatial_weights(nb: sp.csr_matrix, A: np.ndarray, C: np.ndarray, sigma) -> np.ndarray:
    """Per stored entry (i, j) of ``nb``: ``A_j exp(-||c_i - c_j||² / 2σ²)``; ``sigma`` is one
    number or one per face (σ of face i)."""
    i, j = entry_rows(nb), nb.indices
    s = sigma if np.ndim(sigma) == 0 else np.asarray(sigma)[i]
    return A[j] * np.exp(-0.5 * pair_square_distances(C, i, j) / s**2)


def bilateral_normals(nb: sp.csr_matrix, spatial: np.ndarray, guide: np.ndarray, N: np.ndarray,
                      sigma_r: float) -> np.ndarray:
    """``n_i ← normalize(Σ_j w_ij exp(-||g_i - g_j||² / 2σ_r²) n_j)`` over the pattern of ``nb``
    (``w``: :func:`spatial_weights`); a face whose sum vanishes keeps its normal."""
    w = spatial * np.exp(-0.5 * pair_square_distances(guide, entry_rows(nb), nb.indices) / sigma_r**2)
    W = sp.csr_matrix((w, nb.indices, nb.indptr), shape=nb.shape)
    return unit_rows(W @ N, N)


def update_vertices(V: np.ndarray, F: np.ndarray, N: np.ndarray, vf: sp.csr_matrix, iterations: int,
                    fixed: np.ndarray | None = None) -> np.ndarray:
    """Sun et al. 2007: ``iterations`` Jacobi sweeps of ``x_i += 1/|F_i| Σ_f n_f n_f·(c_f - x_i)``,
    written as ``(Σ_f n_f (n_f·c_f) - (Σ_f n_f n_fᵀ) x_i) / |F_i|``; ``fixed`` vertices stay.
    The centroids' dot products are taken coordinate by coordinate (:func:`columns`)."""
    degree = np.asarray(vf.sum(axis=1)).ravel()
    still = degree == 0 if fixed is None else (degree == 0) | fixed
    scale = np.where(still, 0.0, 1.0 / np.maximum(degree, 1.0))[:, None]
    S = (vf @ (N[:, :, None] * N[:, None, :]).reshape(-1, 9)).reshape(-1, 3, 3)
    corners, normal = [np.ascontiguousarray(F[:, k]) for k in range(3)], columns(N)
    V = np.array(V, dtype=np.float64)
    for _ in range(iterations):
        along = np.zeros(len(F))  # n_f · c_f
        for x, n_c in zip(columns(V), normal):
            c = x[corners[0]]
            c += x[corners[1]]
            c += x[corners[2]]
            c *= n_c / 3.0
            along += c
        V += scale * (vf @ (N * along[:, None]) - np.einsum("nij,nj->ni", S, V))
    return V


def bilateral_filter(V: np.ndarray, F: np.ndarray, nb: sp.csr_matrix, pairs: np.ndarray, vf: sp.csr_matrix, *,
                     normal_iterations: int, vertex_iterations: int, sigma_s: float, sigma_r: float,
                     fixed: np.ndarray | None = None, face_component: np.ndarray | None = None) -> np.ndarray:
    """Bilateral normal filtering over the neighbour pattern ``nb`` (σ_s in mean distances
    between the centroids of the face ``pairs`` that share an edge: over the whole mesh, or
    within each component when ``face_component`` labels the faces), then the vertex update
    with ``fixed`` vertices held. Areas, centroids and spatial weights are those of ``V``
    throughout. Returns the new (n, 3) float64 vertices."""
    N, A, C = face_geometry(V, F)
    unit = mean_adjacent_distance(C, pairs) if face_component is None else component_distances(C, pairs, face_component)
    spatial = spatial_weights(nb, A, C, sigma_s * unit)
    for _ in range(normal_iterations):
        N = bilateral_normals(nb, spatial, N, N, sigma_r)
    return update_vertices(V, F, N, vf, vertex_iterations, fixed=fixed)
