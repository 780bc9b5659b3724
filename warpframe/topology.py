"""Mesh validation, ordered one-rings and the neighbour tables the frame operator reads.

Everything here is vectorised NumPy/SciPy: no Python loop runs over vertices or faces, so the
tables for a 1M-vertex mesh build in about a second (no global sort: see :func:`_edge_table`).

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
from functools import cached_property
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, reverse_cuthill_mckee

#: Items per block where the host's per-edge, per-entry and per-face arithmetic runs in blocks
#: (:func:`squared_edge_lengths`, the face normals of ``metrics``, the ring heights of
#: ``estimate``): each temporary then takes a few megabytes at most and the allocator reuses it,
#: where whole arrays of millions of items would be fresh memory, whose first touch costs more
#: than the arithmetic on it (docs/design.md §7).
HOST_BLOCK = 1 << 16

#: Vertex classes, as stored in :attr:`Topology.kind`.
REGULAR = 0
IRREGULAR = 1
BOUNDARY = 2
NONMANIFOLD = 3
ISOLATED = 4
KIND_NAMES = ("regular", "irregular", "boundary", "non-manifold", "isolated")


def _as_array(value, name: str) -> np.ndarray:
    """``np.asarray(value)``, refusing ``None`` and a ragged nesting of sequences by ``name``."""
    if value is None:
        raise TypeError(f"Expected an array for '{name}', but got None.")
    try:
        return np.asarray(value)
    except ValueError as exc:
        if "inhomogeneous" not in str(exc):  # some other failure (an object's own __array__): as it is
            raise
        raise ValueError(f"Expected an array for '{name}', but its rows differ in length.") from None


def validate_vertices(vertices, *, name: str = "vertices", ncols: int | None = 3) -> np.ndarray:
    """Check a coordinate or value array and return it as a float ndarray (not copied if not needed).

    Integer arrays are accepted and converted to float64; float16 to float32.
    """
    arr = _as_array(vertices, name)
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
    arr = _as_array(faces, "faces")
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
    face_entries : (m, 3) int32
        ``face_entries[f, i]`` is the CSR position of the half-edge ``faces[f, i] -> faces[f, (i+1) % 3]``
        in the row of ``faces[f, i]``: the faces on an edge are those of its two entries (the
        normal filtering's face adjacency).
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
    face_entries: np.ndarray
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

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """(a, b), int64 arrays of the E undirected edges with ``a < b``: the CSR tables list each
        edge twice, so no sort is needed. Computed once per topology (a denoise reads them four times
        or more: the edge lengths of the noise estimate and of the solver's frame); read-only."""
        return self._edges

    @cached_property
    def _edges(self) -> tuple[np.ndarray, np.ndarray]:
        rows, nbrs = self.row_of_entries(), self.neighbors.astype(np.int64)
        once = rows < nbrs
        a, b = rows[once], nbrs[once]
        a.setflags(write=False)
        b.setflags(write=False)
        return a, b

    def entry_half_edges(self) -> np.ndarray:
        """(2E,) int8: how many of the faces' half-edges each entry holds (:attr:`face_entries`),
        2 standing for two or more. An edge is open where its two entries hold one between them,
        simple where each holds one. Found once per topology; read-only."""
        return self._entry_half_edges

    @cached_property
    def _entry_half_edges(self) -> np.ndarray:
        per_entry = np.minimum(np.bincount(self.face_entries.reshape(-1), minlength=self.n_entries), 2)
        per_entry = per_entry.astype(np.int8)  # a small table: the gathers of it stay in cache
        per_entry.setflags(write=False)
        return per_entry

    def entry_faces(self) -> np.ndarray:
        """(2E,) int32 (int64 from 2^31 faces): the face whose half-edge each entry holds
        (:attr:`face_entries`), one of them where it holds several, -1 where it holds none (the
        outer side of an open edge). The face across a simple edge is that of its reverse
        entry. Found once per topology; read-only."""
        return self._entry_faces

    @cached_property
    def _entry_faces(self) -> np.ndarray:
        m = len(self.faces)
        owner = np.full(self.n_entries, -1, dtype=np.int32 if m < 2**31 else np.int64)
        owner[self.face_entries] = np.arange(m, dtype=owner.dtype)[:, None]
        owner.setflags(write=False)
        return owner

    def inside(self) -> np.ndarray:
        """(n,) bool: the vertices that are neither ``BOUNDARY`` nor ``ISOLATED``, those whose
        count the automatic parameters read (``estimate.AUTO_MIN_INTERIOR``)."""
        return (self.kind != BOUNDARY) & (self.kind != ISOLATED)

    def open_rim(self) -> np.ndarray:
        """(n,) bool: the vertices on an open edge, an edge of one face (the ends of a half-edge
        whose edge has no other). Every ``BOUNDARY`` vertex, and the ``NONMANIFOLD`` ones on an
        open edge too (a bow-tie's centre, the ends of a fin): the rim that ``pin_boundary``
        pins, the normal filtering holds and ``max_boundary_displacement`` measures. Found once
        per topology; read-only."""
        return self._open_rim

    @cached_property
    def _open_rim(self) -> np.ndarray:
        per_entry = self.entry_half_edges()
        open_entry = per_entry + np.take(per_entry, self.reverse) == 1  # both of an open edge's entries
        rim = np.zeros(self.n_vertices, dtype=bool)
        rim[self.row_of_entries()[open_entry]] = True
        rim.setflags(write=False)
        return rim

    def neighbour_mean(self) -> sp.csr_matrix:
        """The (n, n) mean-of-neighbours operator, every neighbour weighing the same (an isolated
        vertex's row is zero). Built once per topology, as the edges are (the noise estimate, the
        whiteness guard after each solve and the refine stages read it); read-only."""
        return self._neighbour_mean

    @cached_property
    def _neighbour_mean(self) -> sp.csr_matrix:
        P = self.entry_matrix(1.0 / self.valence.astype(np.float64)[self.row_of_entries()])
        for a in (P.data, P.indices, P.indptr):
            a.setflags(write=False)
        return P

    def components(self) -> tuple[int, np.ndarray]:
        """(count, (n,) label) of the connected components of the vertex graph, every isolated
        vertex a component of its own. Found once per topology (a Denoiser normalises each input
        by its components); the labels are read-only."""
        return self._components

    @cached_property
    def _components(self) -> tuple[int, np.ndarray]:
        count, label = connected_components(self.entry_matrix(np.ones(self.n_entries, dtype=np.int8)),
                                            directed=False)
        label.setflags(write=False)
        return int(count), label

    def entry_matrix(self, values: np.ndarray) -> sp.csr_matrix:
        """The (n, n) CSR matrix with ``values`` at the CSR entries, row ``v`` column
        ``neighbors[p]``, indexed in 32 bits where they fit (SciPy's graph routines take only
        those, and sparse products move half the index bytes)."""
        idx = np.int32 if self.n_entries < 2**31 else np.int64
        n = self.n_vertices
        return sp.csr_matrix((values, self.neighbors.astype(idx), self.offsets.astype(idx)), shape=(n, n))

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
        if perm.shape != (n,) or (n and (perm.min() < 0 or perm.max() >= n)):
            raise ValueError("perm must be a permutation of range(n_vertices).")
        inv = np.full(n, -1, dtype=np.int64)
        inv[perm] = np.arange(n)
        if n and inv.min() < 0:  # some vertex missed: a value repeats
            raise ValueError("perm must be a permutation of range(n_vertices).")
        # every gather by np.take, faster than fancy indexing on these random reads (1.2 against
        # 2.0–2.3 s at 2.77M vertices, 0.17 against 0.21 s at 655k; docs/design.md §7)
        val = np.take(self.valence, perm)
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(val, out=offsets[1:])
        # entry j of new row i comes from entry j of old row perm[i]: its old start plus j (the
        # entries are int32-indexed, as neighbors and reverse are)
        shift = (np.take(self.offsets, perm) - offsets[:-1]).astype(np.int32)
        src_pos = np.repeat(shift, val)
        src_pos += np.arange(offsets[-1], dtype=np.int32)
        neighbors = np.take(inv.astype(np.int32), np.take(self.neighbors, src_pos))
        # old position -> new position, to remap the reverse table
        old_to_new = np.empty(self.n_entries, dtype=np.int32)
        old_to_new[src_pos] = np.arange(offsets[-1], dtype=np.int32)
        reverse = np.take(old_to_new, np.take(self.reverse, src_pos))
        return Topology(
            n_vertices=n,
            faces=np.take(inv, self.faces),
            offsets=offsets,
            neighbors=neighbors,
            reverse=reverse,
            valence=val,
            kind=np.take(self.kind, perm),
            ring_ordered=np.take(self.ring_ordered, perm),
            face_entries=np.take(old_to_new, self.face_entries),
            flipped_edges=self.flipped_edges,
            boundary_edges=self.boundary_edges,
            nonmanifold_edges=self.nonmanifold_edges,
        )


def check_vertex_count(n_vertices) -> int | None:
    """``n_vertices`` as given to :class:`~warpframe.Frame` and :class:`~warpframe.Denoiser`: None,
    or an integer (TypeError otherwise: 2.5 would silently become 2) of at least 1 (ValueError)."""
    if n_vertices is None:
        return None
    if isinstance(n_vertices, (bool, np.bool_)) or not isinstance(n_vertices, (int, np.integer)):
        raise TypeError(f"Expected an integer for 'n_vertices', but got {type(n_vertices).__name__} {n_vertices!r}.")
    if n_vertices < 1:
        raise ValueError(f"'n_vertices' must be at least 1, but got {int(n_vertices)}.")
    return int(n_vertices)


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
    et = _edge_table(F, n)
    flags = _vertex_flags(et)
    node_b, node_c = _corner_nodes(et)
    walkable = (et.valence > 0) & ~flags.nonmanifold_edge & ~flags.flipped
    ok = walkable[F.reshape(-1)]
    nxt, has_pred = _successors(et.n_entries, node_b[ok], node_c[ok], et.dst.dtype)
    source, ring_ordered = _order_rings(et, nxt, has_pred, walkable, flags.boundary)
    single_fan = ring_ordered | _single_fans(et, node_b, node_c, flags.flipped & ~flags.nonmanifold_edge, F)
    kind = _classify(et.valence, single_fan, ring_ordered, flags)
    new_of_old = np.empty_like(source)
    new_of_old[source] = np.arange(source.shape[0])
    return Topology(
        n_vertices=n,
        faces=F,
        offsets=et.offsets,
        neighbors=et.dst[source].astype(np.int32, copy=False),
        reverse=new_of_old[et.reverse[source]].astype(np.int32, copy=False),
        valence=et.valence,
        kind=kind,
        ring_ordered=ring_ordered,
        face_entries=new_of_old[et.node].reshape(-1, 3).astype(np.int32, copy=False),
        flipped_edges=int(et.flipped.sum()) // 2,
        boundary_edges=int(et.boundary.sum()) // 2,
        nonmanifold_edges=int(et.nonmanifold.sum()) // 2,
    )


def _default_vertex_count(faces) -> int:
    """``faces.max() + 1`` for an integer face array (1 for other dtypes, which validation rejects)."""
    f0 = _as_array(faces, "faces")
    if f0.size == 0:
        raise ValueError("'faces' is empty: the mesh needs at least one triangle.")
    if np.issubdtype(f0.dtype, np.integer):
        return int(f0.max()) + 1
    return 1


class _EdgeTable(NamedTuple):
    """The directed CSR entries of a mesh (2E of them, sorted by ``(src, dst)``; entry ``(a, b)``
    and entry ``(b, a)`` both exist for every edge) and the faces on each edge."""

    n: int  #: number of vertices
    src: np.ndarray  #: (2E,) int32 (int64 when n or 6m reaches 2^31), row vertex of each entry
    dst: np.ndarray  #: (2E,) int32 (the same), neighbour of each entry (rows sorted by index)
    reverse: np.ndarray  #: (2E,) int32 (the same), position of the entry (dst, src)
    boundary: np.ndarray  #: (2E,) bool, edge in one face
    nonmanifold: np.ndarray  #: (2E,) bool, edge in more than two faces
    flipped: np.ndarray  #: (2E,) bool, edge in two faces that run it the same way
    valence: np.ndarray  #: (n,) int32
    offsets: np.ndarray  #: (n+1,) int64, CSR row pointers
    node: np.ndarray  #: (3m,) int32 (the same), the entry (a, b) of each half-edge a -> b (corner order)

    @property
    def n_entries(self) -> int:
        return int(self.dst.shape[0])


def _edge_table(F: np.ndarray, n: int) -> _EdgeTable:
    """The sorted entries from the half-edges ``F[:, i] -> F[:, i+1]``, with no global sort:
    each half-edge ``a -> b`` is listed as ``(a, b)`` and, reversed, as ``(b, a)``; SciPy's
    compressed assembly groups the list by row (a counting sort), a sort within each row orders
    it by neighbour, and the runs of equal neighbours are the entries. The 2 × 3m items are
    indexed in 32 bits where they fit (half the memory traffic: this is the slowest host stage
    of a large mesh)."""
    h = F.shape[0] * 3
    idx = np.int32 if max(n, 2 * h) < 2**31 else np.int64
    Fi = F.astype(idx)
    a, b = Fi.reshape(-1), np.roll(Fi, -1, axis=1).reshape(-1)
    rows, cols = np.concatenate([a, b]), np.concatenate([b, a])
    # Row grouping: the tags are distinct column indices, so nothing is merged.
    by_row = sp.csr_array((cols, (rows, np.arange(2 * h, dtype=idx))), shape=(n, 2 * h))
    grouped = sp.csr_array((by_row.indices, by_row.data, by_row.indptr), shape=(n, n))
    grouped.sort_indices()  # within each row, by neighbour; data: the tag of each item
    nbr, tag, indptr = grouped.indices, grouped.data, grouped.indptr
    first = np.ones(2 * h, dtype=bool)  # the first item of each entry: a row's first, or a new neighbour
    np.not_equal(nbr[1:], nbr[:-1], out=first[1:])
    first[indptr[:-1][np.diff(indptr) > 0]] = True
    starts = np.flatnonzero(first).astype(idx)  # the first item of each entry
    entry = np.cumsum(first, dtype=idx)  # the entry of each item, plus one
    entry -= 1
    entry_of_tag = np.empty(2 * h, dtype=idx)
    entry_of_tag[tag] = entry
    n_entries = starts.shape[0]
    offsets = np.zeros(n + 1, dtype=np.int64)  # the entries before each row's first item
    after = indptr > 0
    offsets[after] = entry[indptr[after] - 1] + 1
    faces_on_edge = np.diff(starts, append=idx(2 * h))
    # an edge in two faces is flipped when both run it the same way: its two items, listed from
    # the half-edges a -> b (tag < h) or reversed from b -> a, agree in that
    forward = tag < h
    flipped = (faces_on_edge == 2) & (forward[starts] == forward[np.minimum(starts + 1, 2 * h - 1)])
    reverse = np.empty(n_entries, dtype=idx)
    reverse[entry_of_tag[:h]] = entry_of_tag[h:]
    reverse[entry_of_tag[h:]] = entry_of_tag[:h]
    valence = np.diff(offsets).astype(np.int32)
    return _EdgeTable(
        n=n,
        src=np.repeat(np.arange(n, dtype=idx), valence),
        dst=nbr[starts],
        reverse=reverse,
        boundary=faces_on_edge == 1,
        nonmanifold=faces_on_edge > 2,
        flipped=flipped,
        valence=valence,
        offsets=offsets,
        node=entry_of_tag[:h],
    )


def _corner_nodes(et: _EdgeTable) -> tuple[np.ndarray, np.ndarray]:
    """The fan links of the ``3m`` corners. Corner ``(f, i)`` is vertex ``v = F[f, i]`` with the
    face's next two vertices ``b``, ``c`` (``b -> c`` turns counter-clockwise around ``v``); it
    links the entries ``(v, b)`` and ``(v, c)``, returned as ``(node_b, node_c)``. ``(v, b)`` is
    the entry of the half-edge ``v -> b``; ``(v, c)`` is the reverse of the entry of ``c -> v``,
    the face's half-edge at its corner ``c``."""
    node_b = et.node
    node_c = et.reverse[node_b.reshape(-1, 3)[:, [2, 0, 1]].reshape(-1)]
    return node_b, node_c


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


def _touches(et: _EdgeTable, entry_mask: np.ndarray) -> np.ndarray:
    """(n,) bool: the vertices with at least one entry in ``entry_mask``."""
    out = np.zeros(et.n, dtype=bool)
    out[et.src[entry_mask]] = True
    return out


def _single_fans(et: _EdgeTable, node_b: np.ndarray, node_c: np.ndarray, which: np.ndarray,
                 F: np.ndarray) -> np.ndarray:
    """(n,) bool: the vertices of ``which`` whose corners form one fan, that is one connected
    component of the corner graph (nodes: the vertex's entries; links: its corners). For the
    vertices the ring walk cannot follow (a flipped edge gives a node two successors); the
    others' fans are counted by the walk."""
    out = np.zeros(et.n, dtype=bool)
    if not np.any(which):
        return out
    sel = which[F.reshape(-1)]
    g = sp.coo_array((np.ones(int(sel.sum()), dtype=np.int8), (node_b[sel], node_c[sel])),
                     shape=(et.n_entries, et.n_entries)).tocsr()
    ncomp, labels = connected_components(g, directed=True, connection="weak")
    comp_vertex = np.zeros(ncomp, dtype=np.int64)
    comp_vertex[labels] = et.src
    out[which & (np.bincount(comp_vertex, minlength=et.n) == 1)] = True
    return out


def _classify(valence: np.ndarray, single_fan: np.ndarray, ring_ordered: np.ndarray, flags: _VertexFlags) -> np.ndarray:
    """Vertex kinds ``(n,) int8``. Isolated beats non-manifold (more than one fan, or an edge in
    more than two faces) beats boundary beats irregular; REGULAR is an interior vertex of valence
    6 whose ring is in order (one fan, consistently oriented)."""
    isolated = valence == 0
    nonmanifold = ~isolated & ~(single_fan & ~flags.nonmanifold_edge)
    kind = np.full(valence.shape[0], IRREGULAR, dtype=np.int8)
    kind[flags.boundary] = BOUNDARY
    kind[nonmanifold] = NONMANIFOLD
    kind[isolated] = ISOLATED
    kind[(kind == IRREGULAR) & (valence == 6) & ring_ordered] = REGULAR
    return kind


def _successors(n_entries: int, node_b: np.ndarray, node_c: np.ndarray, dtype) -> tuple[np.ndarray, np.ndarray]:
    """Successor of each fan node around its vertex, ``-1`` where none, and whether a node has
    a predecessor, from the corners ``node_b -> node_c`` of the walkable vertices (no flipped or
    non-manifold edge: every node has at most one successor and one predecessor), the successors
    in ``dtype`` (the edge table's index type)."""
    nxt = np.full(n_entries, -1, dtype=dtype)
    nxt[node_b] = node_c
    has_pred = np.zeros(n_entries, dtype=bool)
    has_pred[node_c] = True
    return nxt, has_pred


def _order_rings(
    et: _EdgeTable, nxt: np.ndarray, has_pred: np.ndarray, walkable: np.ndarray, v_boundary: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Walk the fan of each walkable vertex from its start node and put its row in that order.

    Returns ``(source, ring_ordered)``: the (2E,) sorted position (in the edge table's index
    type) each entry of the new table comes from, where the row of each vertex whose walk went
    round its one fan follows that fan and every other row stays sorted by index, and the (n,)
    bool mask of those vertices.
    """
    source = np.arange(et.n_entries, dtype=et.dst.dtype)
    ring_ordered = np.zeros(et.n, dtype=bool)
    walk_v = np.flatnonzero(walkable)
    if not walk_v.size:
        return source, ring_ordered
    start = _walk_starts(et, walk_v, has_pred, v_boundary)
    lengths = et.valence[walk_v].astype(np.int64)
    # Longest walks first: the walks still running at any step are then a prefix.
    order_v = np.argsort(-lengths, kind="stable")
    walk_v, start, lengths = walk_v[order_v], start[order_v], lengths[order_v]
    valid = _walk(nxt, start, lengths, et.offsets[walk_v], source)
    # The rows of the walks that failed (few: a vertex with more than one fan) back in sorted order.
    failed = walk_v[~valid]
    if failed.size:
        at = np.flatnonzero(np.isin(et.src, failed))
        source[at] = at
    ring_ordered[walk_v[valid]] = True
    return source, ring_ordered


def _walk_starts(et: _EdgeTable, walk_v: np.ndarray, has_pred: np.ndarray, v_boundary: np.ndarray) -> np.ndarray:
    """Start node of each walk: the smallest neighbour (the row's first entry) for a closed fan,
    a node without predecessor (the chain's first) for a boundary vertex; -1 if none."""
    start = et.offsets[walk_v]
    bnd = v_boundary[walk_v]
    if np.any(bnd):
        head_of = np.full(et.n, -1, dtype=np.int64)
        rows = np.zeros(et.n, dtype=bool)
        rows[walk_v[bnd]] = True
        heads = np.flatnonzero(~has_pred & rows[et.src])
        head_of[et.src[heads]] = heads
        start[bnd] = head_of[walk_v[bnd]]
    return start


def _walk(nxt: np.ndarray, start: np.ndarray, lengths: np.ndarray, row_start: np.ndarray,
          out: np.ndarray) -> np.ndarray:
    """Follow ``nxt`` from ``start`` for ``lengths`` steps, all walks at once (``lengths``
    non-increasing); walk ``i`` writes the node of its step ``s`` to ``out[row_start[i] + s]``.

    Returns ``valid``, false for the walks that ran off a chain (reached ``-1``) or came back
    to their start before their length; their part of ``out`` is then garbage. No node has two
    predecessors, so a walk that does neither visits ``lengths`` distinct nodes: all of its
    vertex's entries.
    """
    cur = start.copy()
    active = lengths.size
    valid = np.ones(lengths.size, dtype=bool)
    for step in range(int(lengths[0])):
        while active and lengths[active - 1] <= step:
            active -= 1
        if not active:
            break
        c = cur[:active]
        bad = (c < 0) | ((c == start[:active]) if step else False)
        valid[:active] &= ~bad
        cs = np.where(bad, 0, c)
        out[row_start[:active] + step] = cs
        cur[:active] = np.where(bad, -1, nxt[cs])
    return valid


def squared_edge_lengths(vertices, topo: Topology, scale=1.0) -> np.ndarray:
    """(E,) the squared lengths of the undirected edges of ``topo`` (``topo.edges()``) under
    the coordinates ``vertices``, each edge vector divided by ``scale`` first (a number, or one
    per edge: a divisor near the coordinates' size keeps the squares finite near the float64
    limits). Coordinate by coordinate (gathers of contiguous 1-D arrays instead of row gathers),
    ``HOST_BLOCK`` edges at a time."""
    a, b = topo.edges()
    X = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64).T)
    per_edge = np.ndim(scale) > 0
    if per_edge and np.shape(scale) != a.shape:
        raise ValueError(f"Expected one divisor per edge ({a.shape[0]}) for 'scale', but got shape {np.shape(scale)}.")
    sq = np.empty(a.shape[0])
    for lo in range(0, a.shape[0], HOST_BLOCK):
        ia, ib, out = a[lo : lo + HOST_BLOCK], b[lo : lo + HOST_BLOCK], sq[lo : lo + HOST_BLOCK]
        s = scale[lo : lo + HOST_BLOCK] if per_edge else scale
        for j, x in enumerate(X):
            d = x[ia] - x[ib]
            d /= s
            if j:
                out += d * d
            else:
                np.multiply(d, d, out=out)
    return sq


def locality_permutation(topo: Topology) -> tuple[np.ndarray, np.ndarray]:
    """Reverse Cuthill–McKee renumbering of the vertex graph.

    Returns ``(perm, inverse)``: new vertex ``i`` is old vertex ``perm[i]``, and
    ``inverse[old] = new``.
    """
    n = topo.n_vertices
    adj = topo.entry_matrix(np.ones(topo.n_entries, dtype=np.int8))
    perm = np.asarray(reverse_cuthill_mckee(adj, symmetric_mode=True), dtype=np.int64)
    inv = np.empty(n, dtype=np.int64)
    inv[perm] = np.arange(n)
    return perm, inv
