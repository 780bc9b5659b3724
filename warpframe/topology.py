"""Mesh validation, ordered one-rings and the neighbour tables the frame operator reads.

Everything here is vectorised NumPy/SciPy: no Python loop runs over vertices or faces, so the
tables for a 1M-vertex mesh build in seconds.

The primary layout is CSR: ``offsets (n+1,)`` and ``neighbors (2E,)``, where the row of vertex
``v`` is ``neighbors[offsets[v]:offsets[v+1]]``. A regular vertex's row holds its six
neighbours in cyclic order (counter-clockwise seen from outside, starting at the neighbour with
the smallest index); every other row is sorted by index. ``reverse[p]`` is, for the entry
``p`` of vertex ``m`` whose neighbour is ``k``, the position of ``m`` in ``k``'s row, which
turns the adjoint into a gather. CSR keeps memory at O(E) even when a few vertices have a
huge valence; :meth:`Topology.padded` gives the ``(n, K)`` padded table on request.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, reverse_cuthill_mckee

#: Vertex classes, as stored in :attr:`Topology.kind`.
REGULAR = 0
IRREGULAR = 1
BOUNDARY = 2
NONMANIFOLD = 3
ISOLATED = 4
KIND_NAMES = ("regular", "irregular", "boundary", "non-manifold", "isolated")


def validate_vertices(vertices, *, name: str = "vertices", ncols: int | None = 3) -> np.ndarray:
    """Check a coordinate or value array and return it as a float ndarray (not copied if not needed).

    Integer arrays are accepted and converted to float64; float16 to float32.
    """
    arr = np.asarray(vertices)
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ) or arr.dtype == np.bool_:
        raise TypeError(f"Expected a real numeric array for '{name}', but got dtype {arr.dtype}.")
    if ncols is not None:
        if arr.ndim != 2 or arr.shape[1] != ncols:
            raise ValueError(f"Expected an (n, {ncols}) array for '{name}', but got shape {arr.shape}.")
    elif arr.ndim not in (1, 2):
        raise ValueError(f"Expected an (n,) or (n, d) array for '{name}', but got shape {arr.shape}.")
    if arr.shape[0] == 0 or arr.size == 0:
        raise ValueError(f"'{name}' is empty: the mesh needs at least one vertex.")
    if np.issubdtype(arr.dtype, np.integer):
        arr = arr.astype(np.float64)
    elif arr.dtype == np.float16:
        arr = arr.astype(np.float32)
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr).all(axis=-1) if arr.ndim == 2 else ~np.isfinite(arr)))
        raise ValueError(f"'{name}' contains NaN or Inf values ({bad} rows).")
    return arr


def validate_faces(faces, n_vertices: int, *, allow_empty: bool = False) -> np.ndarray:
    """Check a triangle index array against ``n_vertices`` and return it as int64 (m, 3).

    An empty face array is an error unless ``allow_empty`` (a point set: every vertex isolated).
    """
    arr = np.asarray(faces)
    if allow_empty and arr.size == 0 and int(n_vertices) > 0:
        return np.zeros((0, 3), dtype=np.int64)
    if arr.dtype == object or arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        if np.issubdtype(arr.dtype, np.floating) and arr.size and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            raise TypeError(
                f"Expected an integer array for 'faces', but got dtype {arr.dtype} "
                "(cast it with faces.astype(int) if the values are indices)."
            )
        raise TypeError(f"Expected an integer array for 'faces', but got dtype {arr.dtype}.")
    if arr.ndim != 2 or arr.shape[1] != 3:
        if arr.ndim == 2 and arr.shape[1] > 3:
            raise ValueError(
                f"Expected triangles, an (m, 3) array for 'faces', but got shape {arr.shape} "
                "(polygons must be triangulated first)."
            )
        raise ValueError(f"Expected an (m, 3) array for 'faces', but got shape {arr.shape}.")
    if arr.shape[0] == 0:
        raise ValueError("'faces' is empty: the mesh needs at least one triangle.")
    if int(n_vertices) <= 0:
        raise ValueError("The mesh has no vertices.")
    arr = arr.astype(np.int64, copy=False)
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0:
        raise ValueError(f"'faces' contains a negative vertex index ({lo}).")
    if hi >= n_vertices:
        raise ValueError(f"'faces' contains vertex index {hi}, out of range for {n_vertices} vertices.")
    rep = (arr[:, 0] == arr[:, 1]) | (arr[:, 1] == arr[:, 2]) | (arr[:, 0] == arr[:, 2])
    if np.any(rep):
        i = int(np.flatnonzero(rep)[0])
        raise ValueError(
            f"'faces' has {int(rep.sum())} degenerate triangle(s) with a repeated vertex index "
            f"(first: face {i} = {arr[i].tolist()})."
        )
    return arr


@dataclass(frozen=True)
class Topology:
    """Connectivity tables of a triangle mesh.

    Attributes
    ----------
    n_vertices : int
    faces : (m, 3) int64
    offsets : (n+1,) int64
        CSR row pointers into ``neighbors``.
    neighbors : (2E,) int32
        Distinct neighbours of each vertex; ordered one-ring for regular vertices.
    reverse : (2E,) int32
        ``reverse[p]`` is the CSR position of the row vertex of ``p`` inside the row of
        ``neighbors[p]``.
    valence : (n,) int32
        Number of distinct neighbours.
    kind : (n,) int8
        One of REGULAR, IRREGULAR, BOUNDARY, NONMANIFOLD, ISOLATED.
    regular : (n,) bool
    ring_ordered : (n,) bool
        Whether the row follows the face orientation (all single-fan, consistently oriented
        vertices; otherwise the row is sorted by index).
    flipped_edges : int
        Number of interior edges whose two faces have opposite orientation.
    """

    n_vertices: int
    faces: np.ndarray
    offsets: np.ndarray
    neighbors: np.ndarray
    reverse: np.ndarray
    valence: np.ndarray
    kind: np.ndarray
    ring_ordered: np.ndarray
    flipped_edges: int = 0
    boundary_edges: int = 0
    nonmanifold_edges: int = 0

    @property
    def regular(self) -> np.ndarray:
        return self.kind == REGULAR

    @property
    def n_entries(self) -> int:
        return int(self.neighbors.shape[0])

    @property
    def max_valence(self) -> int:
        return int(self.valence.max()) if self.n_vertices else 0

    def counts(self) -> dict[str, int]:
        """Number of vertices of each kind."""
        c = np.bincount(self.kind, minlength=len(KIND_NAMES))
        return {name: int(c[i]) for i, name in enumerate(KIND_NAMES)}

    def row_of_entries(self) -> np.ndarray:
        """(2E,) int64: the row vertex of each CSR entry."""
        return np.repeat(np.arange(self.n_vertices, dtype=np.int64), self.valence)

    def ring(self, v: int) -> np.ndarray:
        """The neighbours of vertex ``v`` (ordered for regular/manifold vertices)."""
        return self.neighbors[self.offsets[v] : self.offsets[v + 1]]

    def regular_rings(self) -> np.ndarray:
        """(n_regular, 6) int64: the ordered rings of the regular vertices, in vertex order."""
        reg = np.flatnonzero(self.regular)
        return self.neighbors[self.offsets[reg][:, None] + np.arange(6)].astype(np.int64)

    def padded(self, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The padded tables ``(table, reverse_slot)``, both ``(n, K) int32`` with -1 padding.

        ``table[v, t]`` is the t-th neighbour of ``v``; ``reverse_slot[v, t]`` is the slot of
        ``v`` in the row of ``table[v, t]``. ``K`` defaults to the maximum valence.
        """
        k = self.max_valence if width is None else int(width)
        if k < self.max_valence:
            raise ValueError(f"width {k} is smaller than the maximum valence {self.max_valence}.")
        rows = self.row_of_entries()
        slot = np.arange(self.n_entries, dtype=np.int64) - self.offsets[rows]
        table = np.full((self.n_vertices, max(k, 1)), -1, dtype=np.int32)
        rslot = np.full_like(table, -1)
        table[rows, slot] = self.neighbors
        nb = self.neighbors.astype(np.int64)
        rslot[rows, slot] = (self.reverse.astype(np.int64) - self.offsets[nb]).astype(np.int32)
        return table, rslot

    def permuted(self, perm: np.ndarray) -> "Topology":
        """The same operator with vertices renumbered: new vertex ``i`` is old vertex ``perm[i]``.

        Each row keeps its order (so a regular ring keeps the starting neighbour chosen in the
        original numbering), which makes the renumbered frame exactly ``P W Pᵀ``.
        """
        perm = np.asarray(perm, dtype=np.int64)
        n = self.n_vertices
        if perm.shape != (n,) or not np.array_equal(np.sort(perm), np.arange(n)):
            raise ValueError("perm must be a permutation of range(n_vertices).")
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        val = self.valence[perm]
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(val, out=offsets[1:])
        new_rows = np.repeat(np.arange(n, dtype=np.int64), val)
        src_pos = self.offsets[perm][new_rows] + (np.arange(offsets[-1]) - offsets[new_rows])
        neighbors = inv[self.neighbors[src_pos]].astype(np.int32)
        # old position -> new position, to remap the reverse table
        old_to_new = np.empty(self.n_entries, dtype=np.int64)
        old_to_new[src_pos] = np.arange(offsets[-1])
        reverse = old_to_new[self.reverse[src_pos]].astype(np.int32)
        return Topology(
            n_vertices=n,
            faces=inv[self.faces],
            offsets=offsets,
            neighbors=neighbors,
            reverse=reverse,
            valence=val,
            kind=self.kind[perm],
            ring_ordered=self.ring_ordered[perm],
            flipped_edges=self.flipped_edges,
            boundary_edges=self.boundary_edges,
            nonmanifold_edges=self.nonmanifold_edges,
        )

    def locality_permutation(self) -> tuple[np.ndarray, np.ndarray]:
        """Reverse Cuthill–McKee order: ``(perm, inverse)`` with new vertex i = old ``perm[i]``."""
        return locality_permutation(self)


def build_topology(faces, n_vertices: int | None = None, *, allow_empty: bool = False) -> Topology:
    """Validate ``faces`` and build the :class:`Topology` of the mesh.

    Parameters
    ----------
    faces : (m, 3) int
        Triangles, counter-clockwise seen from outside.
    n_vertices : int, optional
        Number of vertices (defaults to ``faces.max() + 1``); vertices referenced by no face
        are isolated.
    allow_empty : bool
        Accept an empty face array (needs ``n_vertices``): every vertex is then isolated.
    """
    if n_vertices is None:
        f0 = np.asarray(faces)
        if f0.size == 0:
            raise ValueError("'faces' is empty: the mesh needs at least one triangle.")
        if np.issubdtype(f0.dtype, np.integer) and f0.size:
            n_vertices = int(f0.max()) + 1
        else:
            n_vertices = 1
    n = int(n_vertices)
    F = validate_faces(faces, n, allow_empty=allow_empty)
    m = F.shape[0]

    # Corners: corner (f, i) is vertex v = F[f, i] with the next two vertices b, c of the face.
    # Going from b to c turns counter-clockwise around v.
    cv = F.reshape(-1)
    cb = F[:, [1, 2, 0]].reshape(-1)
    cc = F[:, [2, 0, 1]].reshape(-1)

    # Undirected edges from the half-edges v->b (one per corner).
    lo = np.minimum(cv, cb)
    hi = np.maximum(cv, cb)
    ekey = lo * n + hi
    ukey, einv, ecount = np.unique(ekey, return_inverse=True, return_counts=True)
    forward = (cv < cb).astype(np.int64)
    fsum = np.bincount(einv, weights=forward, minlength=ukey.shape[0])
    boundary_edge = ecount == 1
    nonmanifold_edge = ecount > 2
    flipped_edge = (ecount == 2) & (fsum != 1)

    ea = ukey // n
    eb = ukey % n
    src = np.concatenate([ea, eb])
    dst = np.concatenate([eb, ea])
    order = np.lexsort((dst, src))
    src = src[order]
    dst = dst[order]
    edge_of_entry = np.concatenate([np.arange(ukey.shape[0])] * 2)[order]
    valence = np.bincount(src, minlength=n).astype(np.int32)
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(valence, out=offsets[1:])
    nE2 = src.shape[0]
    dkey = src * n + dst  # sorted ascending

    def pos(a, b):
        return np.searchsorted(dkey, a * n + b)

    # Per-vertex edge flags.
    def touches(edge_mask):
        out = np.zeros(n, dtype=bool)
        if np.any(edge_mask):
            out[src[edge_mask[edge_of_entry]]] = True
        return out

    v_boundary = touches(boundary_edge)
    v_nonmanifold_edge = touches(nonmanifold_edge)
    v_flipped = touches(flipped_edge)

    # Fans: nodes are the CSR entries (v, b); each corner (v, b, c) links (v, b) with (v, c).
    node_b = pos(cv, cb)
    node_c = pos(cv, cc)
    g = sp.coo_matrix((np.ones(3 * m, dtype=np.int8), (node_b, node_c)), shape=(nE2, nE2)).tocsr()
    ncomp, labels = connected_components(g, directed=True, connection="weak")
    comp_vertex = np.zeros(ncomp, dtype=np.int64)
    comp_vertex[labels] = src
    n_fans = np.bincount(comp_vertex, minlength=n)

    isolated = valence == 0
    single_fan = (n_fans == 1) & ~v_nonmanifold_edge
    nonmanifold = ~isolated & ~single_fan
    kind = np.full(n, IRREGULAR, dtype=np.int8)
    kind[v_boundary] = BOUNDARY
    kind[nonmanifold] = NONMANIFOLD
    kind[isolated] = ISOLATED
    orientable = single_fan & ~v_flipped & ~isolated
    kind[(kind == IRREGULAR) & (valence == 6) & orientable] = REGULAR

    # Successor of each node around its vertex, from the corners (unique on orientable fans).
    nxt = np.full(nE2, -1, dtype=np.int64)
    ok_corner = orientable[cv]
    nxt[node_b[ok_corner]] = node_c[ok_corner]
    has_pred = np.zeros(nE2, dtype=bool)
    has_pred[node_c[ok_corner]] = True

    neighbors = dst.copy()
    ring_ordered = np.zeros(n, dtype=bool)
    walk_v = np.flatnonzero(orientable)
    if walk_v.size:
        # Start node: the smallest neighbour for a closed fan, the chain's first node on a boundary.
        start = offsets[walk_v].copy()
        bnd = v_boundary[walk_v]
        if np.any(bnd):
            rows = src[~has_pred]  # nodes without predecessor, one per orientable boundary vertex
            heads = np.flatnonzero(~has_pred)
            sel = orientable[rows] & v_boundary[rows]
            head_of = np.full(n, -1, dtype=np.int64)
            head_of[rows[sel]] = heads[sel]
            start[bnd] = head_of[walk_v[bnd]]
        lengths = valence[walk_v].astype(np.int64)
        order_v = np.argsort(-lengths, kind="stable")
        walk_v, start, lengths = walk_v[order_v], start[order_v], lengths[order_v]
        cur = start.copy()
        out_base = offsets[walk_v]
        ordered = np.zeros(int(lengths.sum()), dtype=np.int64)
        out_off = np.zeros(walk_v.size + 1, dtype=np.int64)
        np.cumsum(lengths, out=out_off[1:])
        active = walk_v.size
        valid = np.ones(walk_v.size, dtype=bool)
        for step in range(int(lengths[0])):
            while active and lengths[active - 1] <= step:
                active -= 1
            if not active:
                break
            c = cur[:active]
            bad = c < 0
            valid[:active] &= ~bad
            cs = np.where(bad, 0, c)
            ordered[out_off[:active] + step] = dst[cs]
            cur[:active] = np.where(bad, -1, nxt[cs])
        # A correct walk visits every neighbour once.
        seg = np.repeat(np.arange(walk_v.size), lengths)
        key = np.sort(seg * n + ordered)
        same = key[1:] == key[:-1]
        valid[key[1:][same] // n] = False
        # Scatter the ordered rows of the vertices whose walk succeeded back into the CSR rows.
        seg = np.repeat(np.arange(walk_v.size), lengths)
        keep = valid[seg]
        local = np.arange(ordered.shape[0]) - out_off[seg]
        neighbors[(out_base[seg] + local)[keep]] = ordered[keep]
        ring_ordered[walk_v[valid]] = True
        failed = walk_v[~valid]
        kind[failed[kind[failed] == REGULAR]] = IRREGULAR

    neighbors32 = neighbors.astype(np.int32)
    reverse = _reverse_table(offsets, neighbors, src, n)
    return Topology(
        n_vertices=n,
        faces=F,
        offsets=offsets,
        neighbors=neighbors32,
        reverse=reverse,
        valence=valence,
        kind=kind,
        ring_ordered=ring_ordered,
        flipped_edges=int(flipped_edge.sum()),
        boundary_edges=int(boundary_edge.sum()),
        nonmanifold_edges=int(nonmanifold_edge.sum()),
    )


def _reverse_table(offsets, neighbors, rows, n) -> np.ndarray:
    key = rows.astype(np.int64) * n + neighbors.astype(np.int64)
    sorter = np.argsort(key, kind="stable")
    q = np.searchsorted(key[sorter], neighbors.astype(np.int64) * n + rows)
    return sorter[q].astype(np.int32)


def locality_permutation(topo: Topology) -> tuple[np.ndarray, np.ndarray]:
    """Reverse Cuthill–McKee renumbering of the vertex graph.

    Returns ``(perm, inverse)``: new vertex ``i`` is old vertex ``perm[i]``, and
    ``inverse[old] = new``.
    """
    n = topo.n_vertices
    adj = sp.csr_matrix(
        (np.ones(topo.n_entries, dtype=np.int8), topo.neighbors.astype(np.int64), topo.offsets),
        shape=(n, n),
    )
    perm = np.asarray(reverse_cuthill_mckee(adj, symmetric_mode=True), dtype=np.int64)
    inv = np.empty(n, dtype=np.int64)
    inv[perm] = np.arange(n)
    return perm, inv
