"""The stages after the solve: Taubin polish, the normal-only displacement and the normal
filtering (warpframe.refine)."""

import numpy as np
import pytest

import warpframe as wf
from warpframe.meshes import box, icosphere, torus, tri_grid
from warpframe.metrics import folded_faces, mean_edge_length, vertex_normals
from warpframe.normal_filter import adjacent_pairs, face_adjacency
from warpframe.refine import filter_normals, normal_displacement, taubin, umbrella, unfold
from warpframe.topology import build_topology

from backends import fast_backends


def test_umbrella_is_the_mean_of_the_neighbours():
    V, F = torus(12, 8)
    topo = build_topology(F, len(V))
    P = umbrella(topo)
    x = np.random.default_rng(0).standard_normal(len(V))
    for v in (0, 5, 40):
        assert (P @ x)[v] == pytest.approx(np.mean(x[topo.ring(v)]))


def test_taubin_keeps_linear_functions_inside_a_regular_grid_and_isolated_vertices():
    V, F = tri_grid(30, 30)
    n = len(V)
    topo = build_topology(F, n + 1)  # one isolated vertex at the end
    S = np.vstack([V[:, :2] @ np.array([[0.3, -1.0], [2.0, 0.5]]), [[7.0, 7.0]]])
    out = taubin(S, topo, 5)
    interior = np.flatnonzero(topo.regular)
    assert len(interior) > 20
    # the umbrella mean is exact for linear functions at regular vertices; boundary effects
    # reach inwards one ring per half-step, so the vertices over 10 rings away stay exact
    far = [j * 31 + i for i in range(12, 19) for j in range(12, 19)]  # vertex (i, j) of the lattice
    assert set(far) <= set(interior)
    np.testing.assert_allclose(out[far], S[far], atol=1e-12)
    np.testing.assert_array_equal(out[n], S[n])
    np.testing.assert_array_equal(taubin(S, topo, 0), S)


def test_taubin_smooths_without_shrinking_a_sphere():
    V, F = icosphere(3)
    topo = build_topology(F, len(V))
    noisy = V + 0.02 * np.random.default_rng(1).standard_normal(V.shape)
    out = taubin(noisy, topo, 10)
    r = np.linalg.norm(out, axis=1)
    assert np.std(r) < 0.5 * np.std(np.linalg.norm(noisy, axis=1))
    assert abs(np.mean(r) - 1.0) < 0.01  # plain Laplacian smoothing would shrink it
    lap = noisy.copy()
    P = umbrella(topo)
    for _ in range(20):
        lap = lap + 0.5 * (P @ lap - lap)
    assert np.mean(np.linalg.norm(lap, axis=1)) < np.mean(r) - 0.005


def test_umbrella_weights_fall_across_creases():
    V, F = box(6)
    topo = build_topology(F, len(V))
    N = vertex_normals(V, F)
    uniform, sharp = umbrella(topo), umbrella(topo, N, 16.0)
    np.testing.assert_allclose(np.asarray(sharp.sum(axis=1)).ravel(), 1.0, atol=1e-12)  # still a mean
    # a vertex next to an edge gives its neighbour on the edge (normal at 45°) a weight of
    # 0.707^16 relative to its coplanar neighbours, so polishing a clean box keeps its faces
    # flat (measured: θ 12.0° uniform, 1.5° with sharpness 16)
    theta_u = wf.normal_error(taubin(V, topo, 8), F, V)
    theta_s = wf.normal_error(taubin(V, topo, 8, normals=N, sharpness=16.0), F, V)
    assert theta_s < 0.25 * theta_u
    assert (uniform != sharp).nnz > 0


def test_normal_displacement_keeps_the_tangential_position():
    V, F = icosphere(2)
    rng = np.random.default_rng(2)
    S = V * (1 + 0.05 * rng.standard_normal((len(V), 1)))  # "denoised": radial moves...
    S = S + 0.01 * np.cross(V, rng.standard_normal(V.shape))  # ...plus a tangential drift
    out = normal_displacement(V, S, F)
    N = vertex_normals(S, F)
    d = out - V
    # the displacement is along the normal of S, with the normal component of S − S̃
    np.testing.assert_allclose(d, N * np.sum(N * (S - V), axis=1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.cross(d, N), axis=1), 0.0, atol=1e-12)


def test_normal_displacement_keeps_a_vertex_without_normal():
    V, F = icosphere(1)
    V2 = np.vstack([V, [[3.0, 0.0, 0.0]]])
    S = V2 + 0.01
    out = normal_displacement(V2, S, F)
    np.testing.assert_array_equal(out[-1], S[-1])


@pytest.fixture(scope="module")
def noisy_torus():
    """A torus sampled irregularly (its lattice jittered by 0.3 edges in the tangent planes, as
    a scan's sampling is uneven), under mixed noise along the normals."""
    V, F = torus(80, 40)
    N = vertex_normals(V, F)
    g = np.random.default_rng(0).standard_normal(V.shape)
    V = V + 0.3 * mean_edge_length(V, F) * (g - N * np.sum(g * N, axis=1, keepdims=True))
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=3)
    return V, F, noisy


def test_normal_displacement_beats_the_free_minimiser(noisy_torus):
    V, F, noisy = noisy_torus
    free = wf.denoise(noisy, F, displacement="free", polish=0, unfold=False, normal_filter=0)
    normal = wf.denoise(noisy, F, displacement="normal", polish=0, unfold=False, normal_filter=0)
    assert normal.params["displacement"] == "normal" and free.params["displacement"] == "free"
    # the regulariser evens out the sampling, which costs vertex accuracy: measured +8.2 dB
    assert wf.snr(normal.vertices, V) > wf.snr(free.vertices, V) + 3.0
    # the fast backends run the stage as a kernel on float32 positions in the solver's frame
    np.testing.assert_allclose(normal.vertices, normal_displacement(noisy, free.vertices, F), atol=1e-6)
    # the numpy backend runs this very function on the host in float64: the composition is exact
    kw = dict(backend="numpy", polish=0, unfold=False, max_outer=5, strength=1.0, normal_filter=0)  # one solve each
    free64 = wf.denoise(noisy, F, displacement="free", **kw)
    normal64 = wf.denoise(noisy, F, displacement="normal", **kw)
    np.testing.assert_allclose(normal64.vertices, normal_displacement(noisy, free64.vertices, F), atol=1e-12)


def test_polish_lowers_the_normal_error_on_a_fine_smooth_surface():
    # measured with the defaults: 3.2° -> 2.4°. (On coarse, anisotropic grids such as an
    # 80 x 40 torus the uniform umbrella shrinks thin tubes and a uniform polish loses.)
    V, F = icosphere(4)
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=3)
    plain = wf.denoise(noisy, F, polish=0, normal_filter=0)
    polished = wf.denoise(noisy, F, polish=5, normal_filter=0)
    assert polished.params["polish"] == 5
    assert wf.normal_error(polished.vertices, F, V) < wf.normal_error(plain.vertices, F, V) - 0.4


@pytest.mark.parametrize("kw, exc, match", [({"polish": -1}, ValueError, "polish"), ({"polish": 1.5}, ValueError, "polish"),
                                            ({"polish": True}, ValueError, "polish"),
                                            ({"displacement": "tangent"}, ValueError, "displacement"),
                                            ({"sharpness": -1.0}, ValueError, "sharpness"),
                                            ({"sharpness": "high"}, TypeError, "sharpness"),
                                            ({"displacement": 1}, TypeError, "displacement"),
                                            ({"normal_filter": -1}, ValueError, "normal_filter"),
                                            ({"normal_filter": 1.5}, ValueError, "normal_filter"),
                                            ({"normal_filter": True}, ValueError, "normal_filter")])
def test_refine_parameter_validation(noisy_torus, kw, exc, match):
    V, F, noisy = noisy_torus
    with pytest.raises(exc, match=match):
        wf.denoise(noisy, F, **kw)


def sliver_grid():
    """A wavy grid of triangles ten times longer than wide, under strong mixed noise: without the
    fold guard the default denoise folds dozens of its slivers."""
    V, F = tri_grid(30, 30)
    V = V * np.array([10.0, 1.0, 1.0])
    V[:, 2] += 0.02 * np.sin(0.3 * V[:, 0])
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.3, amplitude=1.5, seed=1)
    return V, F, noisy


def test_fold_guard_leaves_no_new_fold():
    V, F, noisy = sliver_grid()
    before = folded_faces(noisy, F)
    raw = wf.denoise(noisy, F, auto=False)  # the fixed defaults, whose folds this grid was made for
    guarded = wf.denoise(noisy, F, unfold=True, auto=False)
    assert guarded.params["unfold"] is True and raw.params["unfold"] is False
    assert np.count_nonzero(folded_faces(raw.vertices, F) & ~before) > 10  # the guard has work to do
    assert not np.any(folded_faces(guarded.vertices, F) & ~before)
    assert guarded.surface()["new_folds"] == 0
    # the fallback alone (no averaging rounds: the input's positions around each fold) also ends
    # with none
    topo = build_topology(F, len(V))
    assert not np.any(folded_faces(unfold(noisy, raw.vertices, topo, rounds=0), F) & ~before)
    # it only touches the neighbourhoods of folds: most vertices are those of the raw result
    moved = np.any(guarded.vertices != raw.vertices, axis=1)
    assert 0 < moved.sum() < 0.1 * len(V)


def test_fold_guard_leaves_a_pinned_rim_where_it_was():
    """With pin_boundary the fold guard's averaging rounds move the other vertices only: the rim
    stays at the input's positions and still no new fold is left (before, the guard averaged
    rim vertices of folded faces too, up to 1.7 mean edges on the angel scan)."""
    V, F, noisy = sliver_grid()
    before = folded_faces(noisy, F)
    topo = build_topology(F, len(V))
    rim = topo.open_rim()
    for normal_filter in (0, 2):
        res = wf.denoise(noisy, F, unfold=True, pin_boundary=True, auto=False, normal_filter=normal_filter)
        np.testing.assert_array_equal(res.vertices[rim], noisy[rim])
        assert res.surface()["max_boundary_displacement"] == 0.0 and res.surface()["new_folds"] == 0
        assert not np.any(folded_faces(res.vertices, F) & ~before)
    raw = wf.denoise(noisy, F, pin_boundary=True, auto=False)
    folded_rim = np.unique(F[folded_faces(raw.vertices, F) & ~before])
    assert rim[folded_rim].any()  # the guard has rim vertices among those of the new folds
    assert np.any(unfold(noisy, raw.vertices, topo)[rim] != noisy[rim])  # and moves them unless pinned
    np.testing.assert_array_equal(unfold(noisy, raw.vertices, topo, pinned=rim)[rim], noisy[rim])


def test_fold_guard_keeps_the_folds_of_the_input():
    """Folds that the input has (creases sharper than 90° among them) are not the guard's: given
    the input itself it changes nothing."""
    V, F, noisy = sliver_grid()
    topo = build_topology(F, len(V))
    assert folded_faces(noisy, F).any()
    np.testing.assert_array_equal(unfold(noisy, noisy, topo), noisy)


# ------------------------------------------------------------------ normal filtering


def test_normal_filtering_leaves_a_plane_and_its_rim_where_they_are():
    # filtered normals of a plane are its normal, and the vertex update moves a vertex only
    # along the normals of its faces, by its height over their centroids: 0 in the plane.
    # The rim, and an isolated vertex, are held.
    V, F = tri_grid(12, 9)
    rng = np.random.default_rng(4)
    V = np.vstack([V + np.c_[0.2 * rng.standard_normal((len(V), 2)), np.zeros(len(V))], [[5.0, 5.0, 5.0]]])
    topo = build_topology(F, len(V))
    out = filter_normals(V, topo, 3)
    assert np.array_equal(out[:, 2], V[:, 2]) and np.array_equal(out[-1], V[-1])
    assert np.array_equal(filter_normals(V, topo, 0), V)
    # a bumpy patch: the interior moves, its rim and the isolated vertex do not
    B = V.copy()
    B[:-1, 2] = 0.3 * np.sin(B[:-1, 0]) * np.cos(B[:-1, 1]) + 0.05 * rng.standard_normal(len(B) - 1)
    out = filter_normals(B, topo, 3)
    rim = face_adjacency(topo)[1]
    assert rim.sum() == 2 * (12 + 9) and np.array_equal(out[rim], B[rim]) and np.array_equal(out[-1], B[-1])
    assert np.all(np.any(out[:-1][~rim[:-1]] != B[:-1][~rim[:-1]], axis=1))


def test_normal_filtering_lowers_the_normal_error_and_keeps_the_creases():
    V, F = box(8)
    X = wf.add_mixed_noise(V, F, impulse_ratio=0.0, sigma=0.1, amplitude=0.0, scale="edge", seed=2)[0]
    topo = build_topology(F, len(V))
    out = filter_normals(X, topo, 2)
    assert wf.normal_error(out, F, V) < 0.6 * wf.normal_error(X, F, V)
    assert wf.snr(out, V) > wf.snr(X, V)
    # across the box's edges the faces come closer to right angles than the noisy input's (a
    # plain mean of the normals, without the range weights, rounds them: |cos| 0.65 on average)
    from warpframe.metrics import face_normals

    pairs = adjacent_pairs(face_adjacency(topo)[0])
    N0 = face_normals(V, F)
    crease = np.abs(np.sum(N0[pairs[:, 0]] * N0[pairs[:, 1]], axis=1)) < 0.5
    assert crease.sum() > 50

    def crease_cos(Y):
        N = face_normals(Y, F)
        return np.abs(np.sum(N[pairs[crease, 0]] * N[pairs[crease, 1]], axis=1))

    assert np.mean(crease_cos(out)) < 0.6 * np.mean(crease_cos(X)) and np.max(crease_cos(out)) < 0.35


def _brute_adjacency(F: np.ndarray, n: int):
    """The faces that share two vertices or more (an edge), from the (m, m) count of shared vertices, and
    the vertices of an edge of one face, from a count of the sorted edges."""
    import scipy.sparse as sp

    m = len(F)
    fv = sp.csr_matrix((np.ones(3 * m), (np.repeat(np.arange(m), 3), F.ravel())), shape=(m, n))
    shared = (fv @ fv.T).tocoo()
    two = (shared.data >= 2) & (shared.row < shared.col)
    pairs = np.unique(np.stack([shared.row[two], shared.col[two]], axis=1), axis=0)
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    edges, count = np.unique(E, axis=0, return_counts=True)
    rim = np.zeros(n, dtype=bool)
    rim[edges[count == 1].ravel()] = True
    return pairs, rim


def test_face_adjacency_matches_shared_vertex_counts_on_damaged_meshes(mixed):
    # a bow-tie, an isolated vertex and a pillow (two faces on the same three edges; every edge
    # has one half-edge each way); then a fin (an edge of three faces); then a duplicated face and a
    # face turned over (flipped edges), the faces shuffled; then a closed manifold; each also in a
    # given face order
    from conftest import high_valence_mesh

    V, F = mixed
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    edges, count = np.unique(E, axis=0, return_counts=True)
    fin = np.array([[*edges[count == 2][0], len(V)]])
    pillow = np.array([[0, 1, 2], [0, 2, 1]]) + len(V)
    Vh, Fh = high_valence_mesh()
    turned = Fh.copy()
    turned[5] = turned[5, ::-1]
    shuffle = np.random.default_rng(2).permutation(len(Fh) + 3)
    Vc, Fc = icosphere(2)  # closed and manifold: three faces across each, the table's rows as they are
    cases = [(len(V) + 3, np.vstack([F, pillow])), (len(V) + 1, np.vstack([F, fin])),
             (len(Vh), np.vstack([turned, Fh[:3]])[shuffle]), (len(Vc), Fc)]
    for n, Fx in cases:
        topo = build_topology(Fx, n)
        adj, rim = face_adjacency(topo)
        want_pairs, want_rim = _brute_adjacency(Fx, n)
        assert adj.has_sorted_indices and (adj != adj.T).nnz == 0 and np.all(adj.diagonal() == 0)
        assert np.array_equal(adjacent_pairs(adj), want_pairs)
        assert np.array_equal(rim, want_rim)
        order = np.random.default_rng(1).permutation(len(Fx))
        moved, moved_rim = face_adjacency(topo, order)
        assert np.array_equal(moved_rim, rim) and moved.has_sorted_indices
        assert (moved != adj[order][:, order]).nnz == 0
    closed = face_adjacency(build_topology(Fc, len(Vc)))[0]
    assert np.array_equal(closed.indptr, np.arange(0, 3 * len(Fc) + 1, 3))
    pillow_rows = face_adjacency(build_topology(cases[0][1], cases[0][0]))[0][len(F):]
    assert pillow_rows.indices.tolist() == [len(F) + 1, len(F)]  # each other, once
    fin_pairs = {tuple(p) for p in adjacent_pairs(face_adjacency(build_topology(cases[1][1], cases[1][0]))[0])}
    assert fin_pairs >= {(a, len(F)) for a in range(len(F)) if set(F[a]) >= set(fin[0, :2])}


def test_face_adjacency_links_no_faces_across_an_edge_of_too_many():
    # a "book": k faces on one edge would be k² pairs; up to MAX_LINKED_FACES they are all linked
    from warpframe.normal_filter import MAX_LINKED_FACES

    for k, linked in ((MAX_LINKED_FACES, True), (MAX_LINKED_FACES + 1, False), (3000, False)):
        F = np.array([[0, 1, 2 + p] for p in range(k)])
        adj, rim = face_adjacency(build_topology(F, k + 2))
        assert adj.nnz == (k * (k - 1) if linked else 0)
        assert rim.all()  # every page has two open edges, which end at the spine


def test_the_host_stages_run_in_the_solver_frame_at_any_scale_and_offset():
    # the numpy backend's normal filtering and refine stages (float64 host code): at 1e80 the
    # face cross products overflowed and at 1e-140 they underflowed, and the filter did nothing
    V, F = icosphere(3)
    X = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=0)[0]
    base = wf.denoise(X, F, backend="numpy", normal_filter=2).vertices
    unfiltered = wf.denoise(X, F, backend="numpy", normal_filter=0).vertices
    assert np.abs(base - unfiltered).max() > 1e-3
    for scale, offset in ((1e80, 0.0), (1e-140, 0.0), (1.0, 1e7)):
        got = (wf.denoise(scale * X + offset, F, backend="numpy", normal_filter=2).vertices - offset) / scale
        # within the input's rounding at that offset
        assert np.abs(got - base).max() < 1e-12 + 4 * np.finfo(float).eps * offset, (scale, offset)


@pytest.mark.parametrize("backend, device", [("numpy", None)] + fast_backends())
def test_a_lone_triangle_comes_back_the_same_wherever_it_lies(backend, device):
    # the fixed defaults (the automatic parameters keep a component this small as it is) collapse
    # a lone triangle to a point, less the working precision's last digits, and the normal
    # displacement keeps only what lies along that remnant's normal: the input.
    # The refine stages read the solver's positions in its frame; from the result's round trip
    # through the caller's coordinates, at an offset of 1000 the numpy backend saw an exact
    # point, with no normal, and returned it
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    F = np.array([[0, 1, 2]])
    free = wf.denoise(V, F, backend=backend, device=device, auto=False, displacement="free").vertices
    assert np.ptp(free, axis=0).max() < 1e-6  # the collapse the case rests on
    for offset in (0.0, 1e3, 1e6):
        got = wf.denoise(V + offset, F, backend=backend, device=device, auto=False).vertices - offset
        assert np.abs(got - V).max() < 1e-6 + 4 * np.finfo(float).eps * offset, offset


def test_denoise_filters_the_normals_when_the_estimate_asks_and_not_when_told_not_to():
    from warpframe.meshes import cad_part

    V, F = cad_part(12)
    X = wf.add_mixed_noise(V, F, impulse_ratio=0.1, sigma=0.2, amplitude=1.0, seed=0)[0]
    auto = wf.denoise(X, F)
    off = wf.denoise(X, F, normal_filter=0)
    assert auto.params["normal_filter"] > 0 and off.params["normal_filter"] == 0
    # with the solve's parameters given (the paper's model among them) the estimate is off, and so
    # is the normal filtering
    given = wf.denoise(X, F, lam=11.0, nu=2.0, polish=0, displacement="free")
    assert given.params["auto"] is False and given.params["normal_filter"] == 0 and given.noise is None
    assert wf.normal_error(auto.vertices, F, V) < wf.normal_error(off.vertices, F, V)
    # the stage comes after the solve and the refine stages, on the same solve: on the host in
    # float64 with the numpy backend, as kernels in float32 with the fast one (coordinates ~1)
    topo = build_topology(F, len(V))
    k = auto.params["normal_filter"]
    np.testing.assert_allclose(auto.vertices, filter_normals(off.vertices, topo, k), rtol=0, atol=2e-5)
    host = wf.denoise(X, F, backend="numpy"), wf.denoise(X, F, backend="numpy", normal_filter=0)
    assert host[0].params["normal_filter"] == k
    np.testing.assert_allclose(host[0].vertices, filter_normals(host[1].vertices, topo, k), rtol=0, atol=1e-12)


def test_sampled_face_pairs_are_the_edge_adjacency_both_ways_or_a_strided_sample_of_it():
    from warpframe.normal_filter import sampled_face_pairs

    V, F = box(6)
    F = np.vstack([F, [[0, 1, 2]]])  # a duplicated face makes three edges non-simple: no pair across them
    topo = build_topology(F, len(V))
    adj, _ = face_adjacency(topo)
    pairs = sampled_face_pairs(topo, len(F))
    simple = {tuple(p) for p in pairs.tolist()}
    assert len(simple) == len(pairs) and all((g, f) in simple for f, g in simple)  # both ways, each once
    full = {(i, int(j)) for i in range(len(F)) for j in adj.indices[adj.indptr[i]:adj.indptr[i + 1]]}
    assert simple <= full and len(full - simple) > 0  # the duplicate's edges are left out
    some = sampled_face_pairs(topo, 10)
    step = -(-len(F) // 10)
    assert set(some[:, 0].tolist()) <= set(range(0, len(F), step)) and {tuple(p) for p in some.tolist()} <= simple


def test_crease_share_tells_a_piecewise_flat_part_from_a_smooth_surface():
    from warpframe.estimate import CREASE_TOP, crease_share

    def share(mesh):
        V, F = mesh
        return crease_share(V, build_topology(F, len(V)))

    assert share(tri_grid(8, 8)) == 0.0  # no bending at all
    assert share(box(16)) == pytest.approx(1.0)  # every bend on the 12 creases, under 5 % of the edges
    # an even bending: the largest 5 % of the angles hold about 5 % of their sum
    assert share(icosphere(4)) == pytest.approx(CREASE_TOP, abs=0.03)
    V, F = icosphere(4)
    assert share((V * 7.0 + 3.0, F)) == pytest.approx(share((V, F)), abs=1e-12)  # angles: any scale and offset


def test_the_automatic_normal_filtering_runs_longer_on_a_creased_result():
    import dataclasses

    from warpframe.estimate import AUTO_RULE

    at = AUTO_RULE.crease_sigma
    assert at > AUTO_RULE.sigma_floor * 0.5 and AUTO_RULE.level(0.5 * at, 2.0) == at
    assert AUTO_RULE.normal_filter_iterations_for(0, 1.0, 1.0) == 0  # no filtering stays none
    assert AUTO_RULE.normal_filter_iterations_for(2, AUTO_RULE.crease_share, at) == AUTO_RULE.crease_iterations
    assert AUTO_RULE.normal_filter_iterations_for(2, 0.9 * AUTO_RULE.crease_share, at) == 2
    # below the level (a light noise the guard weakened the solve for): the detail is kept
    assert AUTO_RULE.normal_filter_iterations_for(2, 1.0, 0.9 * at) == 2
    for mesh, creased in ((box(16), True), (icosphere(4), False)):
        V, F = mesh
        X = wf.add_mixed_noise(V, F, impulse_ratio=0.0, sigma=0.2, amplitude=0.0, seed=3)[0]
        auto = wf.denoise(X, F)
        assert (auto.params["crease_share"] >= AUTO_RULE.crease_share) is creased
        assert auto.params["normal_filter"] == (AUTO_RULE.crease_iterations if creased else 2)
        # the iterations given are the iterations run, and nothing is read off the result
        given = wf.denoise(X, F, normal_filter=2)
        assert given.params["normal_filter"] == 2 and "crease_share" not in given.params
        if creased:  # on the part, the longer filtering is the better one
            assert wf.normal_error(auto.vertices, F, V) < wf.normal_error(given.vertices, F, V)
            assert wf.snr(auto.vertices, V) > wf.snr(given.vertices, V)
            np.testing.assert_allclose(auto.vertices, wf.denoise(X, F, normal_filter=AUTO_RULE.crease_iterations).vertices,
                                       rtol=0, atol=1e-12)
    assert dataclasses.replace(AUTO_RULE, crease_share=np.inf).normal_filter_iterations_for(2, 1.0, 1.0) == 2
