import numpy as np
import pytest

from warpframe.meshes import icosphere, tri_grid
from warpframe.topology import (
    BOUNDARY,
    IRREGULAR,
    ISOLATED,
    NONMANIFOLD,
    REGULAR,
    build_topology,
    locality_permutation,
    validate_vertices,
)


def oriented_corners(F):
    return {tuple(f) for f in np.concatenate([F, np.roll(F, 1, 1), np.roll(F, 2, 1)]).tolist()}


def test_grid_classes_and_ring_order():
    nx, ny = 6, 5
    V, F = tri_grid(nx, ny)
    t = build_topology(F, len(V))
    interior = np.zeros((ny + 1, nx + 1), dtype=bool)
    interior[1:-1, 1:-1] = True
    interior = interior.ravel()
    assert np.array_equal(t.kind == REGULAR, interior)
    assert np.all(t.kind[~interior] == BOUNDARY)
    corners = oriented_corners(F)
    for v in np.flatnonzero(interior):
        r = t.ring(v)
        assert r[0] == r.min()
        # consecutive neighbours span a face of the mesh, counter-clockwise around v
        assert all((v, int(r[j]), int(r[(j + 1) % 6])) in corners for j in range(6))


def test_boundary_ring_follows_orientation():
    V, F = tri_grid(4, 4)
    t = build_topology(F, len(V))
    corners = oriented_corners(F)
    for v in np.flatnonzero(t.kind == BOUNDARY):
        r = t.ring(v)
        assert t.ring_ordered[v]
        assert all((v, int(r[j]), int(r[j + 1])) in corners for j in range(len(r) - 1))


def test_classes_on_mixed_mesh(mixed):
    V, F = mixed
    t = build_topology(F, len(V))
    c = t.counts()
    assert c["isolated"] == 1
    assert c["non-manifold"] == 1  # the bow-tie centre
    assert c["irregular"] == 12  # the icosahedron's valence-5 vertices
    assert c["regular"] == (30 + 12)  # icosphere(1) valence-6 vertices + grid interior 4*3
    bow = np.flatnonzero(t.kind == NONMANIFOLD)[0]
    assert t.valence[bow] == 4
    assert t.valence[t.kind == ISOLATED][0] == 0


def test_reverse_table(mixed):
    V, F = mixed
    t = build_topology(F, len(V))
    rows = t.row_of_entries()
    assert t.neighbors.dtype == np.int32 and t.reverse.dtype == np.int32
    assert np.array_equal(t.neighbors[t.reverse], rows)
    assert np.array_equal(rows[t.reverse], t.neighbors)
    # reverse[p] lies in the row of neighbors[p]: its slot there is reverse[p] - offsets[k]
    nb = t.neighbors.astype(np.int64)
    assert np.all(t.offsets[nb] <= t.reverse) and np.all(t.reverse < t.offsets[nb + 1])
    for v in range(len(V)):
        for p in range(t.offsets[v], t.offsets[v + 1]):
            assert t.ring(t.neighbors[p])[t.reverse[p] - t.offsets[t.neighbors[p]]] == v


def test_nonmanifold_edge_and_flipped_orientation():
    V, F = tri_grid(4, 4)
    # a third face on an interior edge -> non-manifold edge
    e = F[10, :2]
    V2 = np.concatenate([V, [[0.0, 0.0, 1.0]]])
    F2 = np.concatenate([F, [[e[0], e[1], len(V)]]])
    t = build_topology(F2, len(V2))
    assert t.nonmanifold_edges == 1
    assert np.all(t.kind[e] == NONMANIFOLD)
    # flip the orientation of half of the faces: the vertices on the seam are not regular
    F3 = F.copy()
    F3[: len(F) // 2] = F3[: len(F) // 2, ::-1]
    t3 = build_topology(F3, len(V))
    assert t3.flipped_edges > 0
    assert t3.counts()["regular"] < build_topology(F, len(V)).counts()["regular"]


def test_permuted_topology_is_a_relabelling(mixed):
    V, F = mixed
    t = build_topology(F, len(V))
    perm = np.random.default_rng(0).permutation(len(V))
    tp = t.permuted(perm)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    for new in range(len(V)):
        assert np.array_equal(tp.ring(new), inv[t.ring(perm[new])])
    rows = tp.row_of_entries()
    assert np.array_equal(tp.neighbors[tp.reverse], rows)
    _assert_face_entries(t)
    _assert_face_entries(tp)
    for bad in (np.r_[perm[:-1], perm[0]], np.r_[perm[:-1], len(V)], perm[:-1], np.r_[perm[:-1], -1]):
        with pytest.raises(ValueError, match="permutation of range"):
            t.permuted(bad)


def test_locality_permutation_reduces_bandwidth():
    V, F = icosphere(3)
    perm0 = np.random.default_rng(1).permutation(len(V))
    inv0 = np.empty_like(perm0)
    inv0[perm0] = np.arange(len(V))
    t = build_topology(inv0[F], len(V))
    perm, inv = locality_permutation(t)
    assert np.array_equal(np.sort(perm), np.arange(len(V)))
    assert np.array_equal(inv[perm], np.arange(len(V)))
    rows = t.row_of_entries()
    before = np.abs(rows - t.neighbors).mean()
    after = np.abs(inv[rows] - inv[t.neighbors]).mean()
    assert after < before / 5


def test_large_valence_fan_stays_compact():
    k = 150
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    V = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([np.cos(ang), np.sin(ang), 0 * ang], 1)])
    F = np.stack([np.zeros(k, int), 1 + np.arange(k), 1 + (np.arange(k) + 1) % k], 1)
    t = build_topology(F, len(V))
    assert t.valence[0] == k
    assert t.ring_ordered[0] and t.ring(0)[0] == 1
    assert t.neighbors.nbytes == 4 * 2 * (2 * k)  # CSR: O(E), not O(n * max valence)


@pytest.mark.parametrize(
    "faces, n, exc, match",
    [
        (np.zeros((0, 3), int), 3, ValueError, "empty"),
        (np.array([[0, 1, 2.0]]), 3, TypeError, "integer"),
        (np.array([[0, 1]]), 3, ValueError, r"\(m, 3\)"),
        (np.array([[0, 1, 2, 3]]), 4, ValueError, "triangulated"),
        (np.array([[0, 1, 5]]), 3, ValueError, "out of range"),
        (np.array([[0, -1, 2]]), 3, ValueError, "negative"),
        (np.array([[0, 1, 1]]), 3, ValueError, "repeated"),
        (np.array([["a", "b", "c"]]), 3, TypeError, "integer"),
    ],
)
def test_face_validation(faces, n, exc, match):
    with pytest.raises(exc, match=match):
        build_topology(faces, n)


@pytest.mark.parametrize(
    "verts, exc, match",
    [
        (np.zeros((0, 3)), ValueError, "empty"),
        (np.zeros((4, 2)), ValueError, r"\(n, 3\)"),
        (np.array([[0, 0, np.nan]]), ValueError, "NaN"),
        (np.array([[0, 0, np.inf]]), ValueError, "NaN or Inf"),
        (np.array([["x", "y", "z"]]), TypeError, "numeric"),
        (np.ones((2, 3), dtype=complex), TypeError, "numeric"),
    ],
)
def test_vertex_validation(verts, exc, match):
    with pytest.raises(exc, match=match):
        validate_vertices(verts)


def test_integer_and_float16_vertices_are_accepted():
    assert validate_vertices(np.ones((3, 3), dtype=np.int32)).dtype == np.float64
    assert validate_vertices(np.ones((3, 3), dtype=np.float16)).dtype == np.float32


def _reference_topology(F, n):
    """Per vertex, with Python loops: the neighbours, the faces on each edge, the fans (connected
    components of the vertex's corners, joined through shared neighbours) and the class."""
    faces_on = {}
    forward = {}
    for f in F.tolist():
        for i in range(3):
            a, b = f[i], f[(i + 1) % 3]
            e = (min(a, b), max(a, b))
            faces_on[e] = faces_on.get(e, 0) + 1
            forward[e] = forward.get(e, 0) + (a < b)
    nbrs = {v: set() for v in range(n)}
    corners = {v: [] for v in range(n)}
    for f in F.tolist():
        for i in range(3):
            v, b, c = f[i], f[(i + 1) % 3], f[(i + 2) % 3]
            nbrs[v] |= {b, c}
            corners[v].append((b, c))
    kinds = []
    for v in range(n):
        if not nbrs[v]:
            kinds.append(ISOLATED)
            continue
        parent = {u: u for u in nbrs[v]}

        def root(u):
            while parent[u] != u:
                u = parent[u]
            return u

        for b, c in corners[v]:
            parent[root(b)] = root(c)
        fans = len({root(u) for u in nbrs[v]})
        counts = [faces_on[(min(v, u), max(v, u))] for u in nbrs[v]]
        flipped = any(faces_on[(min(v, u), max(v, u))] == 2 and forward[(min(v, u), max(v, u))] != 1 for u in nbrs[v])
        if fans != 1 or max(counts) > 2:
            kinds.append(NONMANIFOLD)
        elif min(counts) == 1:
            kinds.append(BOUNDARY)
        elif len(nbrs[v]) == 6 and not flipped:
            kinds.append(REGULAR)
        else:
            kinds.append(IRREGULAR)
    return nbrs, np.array(kinds), faces_on


@pytest.mark.parametrize("seed", range(6))
def test_tables_match_a_per_vertex_reference_on_damaged_meshes(seed):
    """Holes, flipped faces, duplicated faces and rewired corners (bowties, non-manifold edges):
    the vectorised build agrees with a per-vertex loop on every class and edge count, each row
    holds the vertex's neighbours, every ordered row follows its faces, and ``reverse`` inverts."""
    rng = np.random.default_rng(seed)
    V, F = icosphere(2) if seed % 2 else tri_grid(9, 8)
    n, m = len(V), len(F)
    F = F[rng.random(m) > 0.15]
    flip = rng.random(len(F)) < 0.05
    F[flip] = F[flip][:, ::-1]
    F = np.concatenate([F, F[rng.integers(0, len(F), 3)]])
    k = rng.integers(0, len(F), 6)
    F[k, 0] = rng.integers(0, n, k.size)
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    t = build_topology(F, n + 2)
    nbrs, kinds, faces_on = _reference_topology(F, n + 2)
    np.testing.assert_array_equal(t.kind, kinds)
    assert t.boundary_edges == sum(c == 1 for c in faces_on.values())
    assert t.nonmanifold_edges == sum(c > 2 for c in faces_on.values())
    corners = oriented_corners(F)
    for v in range(n + 2):
        row = t.ring(v).tolist()
        assert sorted(row) == sorted(nbrs[v])
        if t.ring_ordered[v]:
            k = len(row)
            closed = t.kind[v] != BOUNDARY
            assert all((v, row[i], row[(i + 1) % k]) in corners for i in range(k if closed else k - 1))
        else:
            assert row == sorted(row)
    rows = t.row_of_entries()
    np.testing.assert_array_equal(t.neighbors[t.reverse], rows)
    np.testing.assert_array_equal(rows[t.reverse], t.neighbors)
    _assert_face_entries(t)


def _assert_face_entries(t):
    # each face's half-edge f[i] -> f[i+1] is the entry of the row f[i] that holds f[i+1]
    assert t.face_entries.shape == t.faces.shape and t.face_entries.dtype == np.int32
    np.testing.assert_array_equal(t.row_of_entries()[t.face_entries], t.faces)
    np.testing.assert_array_equal(t.neighbors[t.face_entries], np.roll(t.faces, -1, axis=1))


def test_two_closed_fans_on_one_vertex_are_non_manifold():
    """Two closed surfaces pinched at one vertex: every edge there is in two faces, consistently
    oriented, yet the vertex has two fans, so its row cannot be one ring."""
    _, F = icosphere(1)
    G = F + 42
    G[G == 42] = 0  # the second sphere's vertex 0 is the first one's vertex 0
    t = build_topology(np.concatenate([F, G]), 84)
    assert t.kind[0] == NONMANIFOLD and not t.ring_ordered[0]
    assert t.counts()["non-manifold"] == 1 and t.boundary_edges == 0 and t.flipped_edges == 0
    assert sorted(t.ring(0).tolist()) == sorted(set(F[(F == 0).any(1)].ravel()) - {0}) + sorted(set(G[(G == 0).any(1)].ravel()) - {0})


@pytest.mark.parametrize("nu, nv", [(24, 12), (81, 41)])
def test_torus_is_regular_and_its_seam_is_short(nu, nv):
    """The procedural torus: every vertex regular, and no long edge where the sheared lattice
    closes round the tube (it used to join each column there to one nv/2 columns away)."""
    from warpframe.meshes import torus

    V, F = torus(nu, nv)
    t = build_topology(F, len(V))
    assert t.counts()["regular"] == len(V)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    length = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    assert length.max() < 2.0 * np.median(length)


def test_edges_are_every_undirected_edge_once_computed_once_and_read_only():
    V, F = tri_grid(4, 3)
    t = build_topology(F, len(V))
    a, b = t.edges()
    expected = {tuple(sorted(e)) for f in F.tolist() for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    assert np.all(a < b) and set(zip(a.tolist(), b.tolist())) == expected and len(a) == len(expected)
    assert t.edges()[0] is a  # the cached arrays, which no caller may change
    with pytest.raises(ValueError):
        a[0] = 0


def test_entry_faces_name_the_face_of_each_half_edge_and_none_outside_an_open_edge():
    from warpframe.meshes import tri_grid

    V, F = tri_grid(4, 3)
    F = np.vstack([F, F[:1]])  # a duplicated face: its entries hold two half-edges
    topo = build_topology(F, len(V))
    owner = topo.entry_faces()
    m = len(F)
    for f in range(m):
        for e in topo.face_entries[f]:
            # the face recorded holds the same half-edge (one of two for the duplicate)
            assert e in topo.face_entries[owner[e]] and (owner[e] == f or {f, owner[e]} == {0, m - 1})
    held = np.zeros(topo.n_entries, dtype=bool)
    held[topo.face_entries.reshape(-1)] = True
    assert np.all((owner >= 0) == held) and not owner.flags.writeable
    plain = build_topology(F[:-1], len(V))  # without the duplicate: -1 exactly on the outer side of the rim
    assert np.count_nonzero(plain.entry_faces() < 0) == plain.boundary_edges > 0
