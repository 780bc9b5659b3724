"""Mesh validation, ordered one-rings and the neighbour tables the frame operator reads.

Everything here is vectorised NumPy/SciPy: no Python loop runs over vertices or faces, so the
tables for a 1M-vertex mesh build in seconds.

The primary layout is CSR: ``offsets (n+1,)`` and ``neighbors (2E,)``, where the row of vertex
``v`` is ``neighbors[offsets[v]:offsets[v+1]]``. A regular vertex's row holds its six
neighbours in cyclic order (counter-clockwise seen from outside, starting at the neighbour with
the smallest index); every other row is sorted by index. ``reverse[p]`` is, for the entry
``p`` of vertex ``m`` whose neighbour is ``k``, the position of ``m`` in ``k``'s row, which
turns the adjoint into a gather. CSR keeps memory at O(E) even when a few vertices have a
huge valence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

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
    if arr.dtype.kind == "u" and arr.dtype.itemsize >= 8 and int(arr.max()) >= n_vertices:  # before int64 wraps it
        raise ValueError(f"'faces' contains vertex index {int(arr.max())}, out of range for {n_vertices} vertices.")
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
    n = _default_vertex_count(faces) if n_vertices is None else int(n_vertices)
    F = validate_faces(faces, n, allow_empty=allow_empty)
    cv, cb, cc = _corners(F)
    et = _edge_table(cv, cb, n)
    flags = _vertex_flags(et)
    # Fan nodes are CSR entries: corner (v, b, c) links the entry (v, b) with the entry (v, c).
    node_b, node_c = _entry_position(et, cv, cb), _entry_position(et, cv, cc)
    kind, orientable = _classify(et.valence, _fan_count(et, node_b, node_c), flags)
    ok = orientable[cv]
    nxt, has_pred = _successors(et, node_b[ok], node_c[ok])
    neighbors, ring_ordered = _order_rings(et, nxt, has_pred, orientable, flags.boundary)
    kind[(kind == REGULAR) & orientable & ~ring_ordered] = IRREGULAR  # walk failed: demote
    return Topology(
        n_vertices=n,
        faces=F,
        offsets=et.offsets,
        neighbors=neighbors.astype(np.int32),
        reverse=_reverse_table(neighbors, et.src, n),
        valence=et.valence,
        kind=kind,
        ring_ordered=ring_ordered,
        flipped_edges=int(et.flipped.sum()),
        boundary_edges=int(et.boundary.sum()),
        nonmanifold_edges=int(et.nonmanifold.sum()),
    )


def _default_vertex_count(faces) -> int:
    """``faces.max() + 1`` for an integer face array (1 for other dtypes, which validation rejects)."""
    f0 = np.asarray(faces)
    if f0.size == 0:
        raise ValueError("'faces' is empty: the mesh needs at least one triangle.")
    if np.issubdtype(f0.dtype, np.integer):
        return int(f0.max()) + 1
    return 1


def _corners(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``3m`` corners ``(cv, cb, cc)``: corner (f, i) is vertex ``cv = F[f, i]`` followed by
    the face's next two vertices ``cb``, ``cc``; going from ``cb`` to ``cc`` turns
    counter-clockwise around ``cv``."""
    cv = F.reshape(-1)
    cb = F[:, [1, 2, 0]].reshape(-1)
    cc = F[:, [2, 0, 1]].reshape(-1)
    return cv, cb, cc


class _EdgeTable(NamedTuple):
    """Undirected edges of a mesh (E of them) and its directed CSR entries (2E, sorted by
    ``(src, dst)``)."""

    n: int  #: number of vertices
    boundary: np.ndarray  #: (E,) bool, edge in one face
    nonmanifold: np.ndarray  #: (E,) bool, edge in more than two faces
    flipped: np.ndarray  #: (E,) bool, interior edge whose two faces run it the same way
    src: np.ndarray  #: (2E,) int64, row vertex of each entry
    dst: np.ndarray  #: (2E,) int64, neighbour of each entry (rows sorted by index)
    key: np.ndarray  #: (2E,) int64, ``src * n + dst``, ascending
    edge_of_entry: np.ndarray  #: (2E,) int64, undirected edge of each entry
    valence: np.ndarray  #: (n,) int32
    offsets: np.ndarray  #: (n+1,) int64, CSR row pointers


def _edge_table(cv: np.ndarray, cb: np.ndarray, n: int) -> _EdgeTable:
    """Undirected edges from the half-edges ``cv -> cb`` (one per corner), their face counts
    and orientation flags, and the sorted directed CSR entries."""
    lo = np.minimum(cv, cb)
    hi = np.maximum(cv, cb)
    ukey, einv, ecount = np.unique(lo * n + hi, return_inverse=True, return_counts=True)
    # How many of an edge's half-edges run from its smaller to its larger vertex: exactly one
    # of the two on a consistently oriented interior edge.
    forward = (cv < cb).astype(np.int64)
    fsum = np.bincount(einv, weights=forward, minlength=ukey.shape[0])

    # Each undirected edge a-b gives the entries (a, b) and (b, a).
    ea = ukey // n
    eb = ukey % n
    src = np.concatenate([ea, eb])
    dst = np.concatenate([eb, ea])
    order = np.lexsort((dst, src))
    src = src[order]
    dst = dst[order]
    valence = np.bincount(src, minlength=n).astype(np.int32)
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(valence, out=offsets[1:])
    return _EdgeTable(
        n=n,
        boundary=ecount == 1,
        nonmanifold=ecount > 2,
        flipped=(ecount == 2) & (fsum != 1),
        src=src,
        dst=dst,
        key=src * n + dst,
        edge_of_entry=np.concatenate([np.arange(ukey.shape[0])] * 2)[order],
        valence=valence,
        offsets=offsets,
    )


def _entry_position(et: _EdgeTable, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """CSR position of the entry ``(a, b)`` (which must exist)."""
    return np.searchsorted(et.key, a * et.n + b)


class _VertexFlags(NamedTuple):
    """Which vertices touch a boundary, non-manifold or flipped edge, (n,) bool each."""

    boundary: np.ndarray
    nonmanifold_edge: np.ndarray
    flipped: np.ndarray


def _vertex_flags(et: _EdgeTable) -> _VertexFlags:
    """The per-vertex edge flags of :class:`_VertexFlags`."""
    return _VertexFlags(
        boundary=_touches(et, et.boundary),
        nonmanifold_edge=_touches(et, et.nonmanifold),
        flipped=_touches(et, et.flipped),
    )


def _touches(et: _EdgeTable, edge_mask: np.ndarray) -> np.ndarray:
    """(n,) bool: the vertices with at least one edge in ``edge_mask``."""
    out = np.zeros(et.n, dtype=bool)
    if np.any(edge_mask):
        out[et.src[edge_mask[et.edge_of_entry]]] = True
    return out


def _fan_count(et: _EdgeTable, node_b: np.ndarray, node_c: np.ndarray) -> np.ndarray:
    """(n,) number of fans of each vertex: the connected components, per vertex, of the corner
    graph whose nodes are the CSR entries and whose links are the corners ``node_b -> node_c``."""
    n_entries = et.src.shape[0]
    g = sp.coo_matrix(
        (np.ones(node_b.shape[0], dtype=np.int8), (node_b, node_c)), shape=(n_entries, n_entries)
    ).tocsr()
    ncomp, labels = connected_components(g, directed=True, connection="weak")
    comp_vertex = np.zeros(ncomp, dtype=np.int64)
    comp_vertex[labels] = et.src
    return np.bincount(comp_vertex, minlength=et.n)


def _classify(valence: np.ndarray, n_fans: np.ndarray, flags: _VertexFlags) -> tuple[np.ndarray, np.ndarray]:
    """Vertex kinds ``(n,) int8`` and the ``(n,) bool`` mask of orientable vertices (one fan,
    no non-manifold or flipped edge), whose rings can be put in order.

    Isolated beats non-manifold beats boundary beats irregular; REGULAR is an orientable
    interior vertex of valence 6.
    """
    isolated = valence == 0
    single_fan = (n_fans == 1) & ~flags.nonmanifold_edge
    nonmanifold = ~isolated & ~single_fan
    kind = np.full(valence.shape[0], IRREGULAR, dtype=np.int8)
    kind[flags.boundary] = BOUNDARY
    kind[nonmanifold] = NONMANIFOLD
    kind[isolated] = ISOLATED
    orientable = single_fan & ~flags.flipped & ~isolated
    kind[(kind == IRREGULAR) & (valence == 6) & orientable] = REGULAR
    return kind, orientable


def _successors(et: _EdgeTable, node_b: np.ndarray, node_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Successor of each fan node around its vertex, ``-1`` where none, and whether a node has
    a predecessor, from the corners ``node_b -> node_c`` of the orientable vertices (on which
    both are unique)."""
    n_entries = et.src.shape[0]
    nxt = np.full(n_entries, -1, dtype=np.int64)
    nxt[node_b] = node_c
    has_pred = np.zeros(n_entries, dtype=bool)
    has_pred[node_c] = True
    return nxt, has_pred


def _order_rings(
    et: _EdgeTable, nxt: np.ndarray, has_pred: np.ndarray, orientable: np.ndarray, v_boundary: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Walk each orientable fan from its start node and write the ordered rows.

    Returns ``(neighbors, ring_ordered)``: the (2E,) int64 neighbour column, where the row of
    each vertex whose walk succeeded follows its fan and every other row stays sorted by
    index, and the (n,) bool mask of those vertices.
    """
    neighbors = et.dst.copy()
    ring_ordered = np.zeros(et.n, dtype=bool)
    walk_v = np.flatnonzero(orientable)
    if not walk_v.size:
        return neighbors, ring_ordered
    start = _walk_starts(et, walk_v, has_pred, orientable, v_boundary)
    lengths = et.valence[walk_v].astype(np.int64)
    # Longest walks first: the walks still running at any step are then a prefix.
    order_v = np.argsort(-lengths, kind="stable")
    walk_v, start, lengths = walk_v[order_v], start[order_v], lengths[order_v]
    out_off = np.zeros(walk_v.size + 1, dtype=np.int64)
    np.cumsum(lengths, out=out_off[1:])
    ordered, valid = _walk(et.dst, nxt, start, lengths, out_off)
    # A correct walk visits every neighbour once.
    seg = np.repeat(np.arange(walk_v.size), lengths)  # the walk of each entry of `ordered`
    key = np.sort(seg * et.n + ordered)
    same = key[1:] == key[:-1]
    valid[key[1:][same] // et.n] = False
    # Scatter the ordered rows of the vertices whose walk succeeded back into the CSR rows.
    keep = valid[seg]
    local = np.arange(ordered.shape[0]) - out_off[seg]
    neighbors[(et.offsets[walk_v][seg] + local)[keep]] = ordered[keep]
    ring_ordered[walk_v[valid]] = True
    return neighbors, ring_ordered


def _walk_starts(
    et: _EdgeTable, walk_v: np.ndarray, has_pred: np.ndarray, orientable: np.ndarray, v_boundary: np.ndarray
) -> np.ndarray:
    """Start node of each walk: the smallest neighbour (the row's first entry) for a closed fan,
    the chain's first node (the one without predecessor) for a boundary vertex; -1 if none."""
    start = et.offsets[walk_v]
    bnd = v_boundary[walk_v]
    if np.any(bnd):
        heads = np.flatnonzero(~has_pred)
        rows = et.src[heads]  # nodes without predecessor, one per orientable boundary vertex
        sel = orientable[rows] & v_boundary[rows]
        head_of = np.full(et.n, -1, dtype=np.int64)
        head_of[rows[sel]] = heads[sel]
        start[bnd] = head_of[walk_v[bnd]]
    return start


def _walk(
    dst: np.ndarray, nxt: np.ndarray, start: np.ndarray, lengths: np.ndarray, out_off: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Follow ``nxt`` from ``start`` for ``lengths`` steps, all walks at once (``lengths``
    non-increasing); walk ``i`` writes its neighbours to ``ordered[out_off[i]:out_off[i+1]]``.

    Returns ``(ordered, valid)``, ``valid`` false for the walks that ran off a chain (reached
    ``-1``) before their length.
    """
    cur = start.copy()
    ordered = np.zeros(int(lengths.sum()), dtype=np.int64)
    active = lengths.size
    valid = np.ones(lengths.size, dtype=bool)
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
    return ordered, valid


def _reverse_table(neighbors: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """(2E,) int32: for each entry ``(rows[p], neighbors[p])``, the position of the entry
    ``(neighbors[p], rows[p])``."""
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
