"""The literature peers of bench/normal_filters.py (BNF, GNF) on meshes built here."""

from __future__ import annotations

import sys
from collections import deque
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import normal_filters as nf  # noqa: E402
import warpframe as wf  # noqa: E402
from warpframe.meshes import box, cad_part, tri_grid  # noqa: E402
from warpframe.metrics import face_normals, mean_edge_length  # noqa: E402
from warpframe.normal_filter import face_geometry, mean_adjacent_distance  # noqa: E402

FILTERS = [nf.bilateral_normal_filtering, nf.guided_normal_filtering]


def noisy(V, F, sigma=0.2, seed=0):
    """Gaussian noise along the normals, σ in mean edge lengths."""
    return wf.add_mixed_noise(V, F, impulse_ratio=0.0, sigma=sigma, amplitude=0.0, scale="edge", seed=seed)[0]


def face_angles(A, B, F):
    """Per face, the angle in degrees between the normals of (A, F) and (B, F)."""
    cos = np.sum(face_normals(A, F) * face_normals(B, F), axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


@pytest.mark.parametrize("fn", FILTERS)
def test_denoises_a_cad_part(fn):
    V, F = cad_part(12)
    X = noisy(V, F)
    out = fn(X, F)
    assert out.shape == V.shape and out.dtype == np.float64
    assert wf.normal_error(out, F, V) < 0.2 * wf.normal_error(X, F, V)
    assert wf.snr(out, V) > wf.snr(X, V) + 3.0


@pytest.mark.parametrize("fn", FILTERS)
def test_clean_plane_is_a_fixed_point(fn):
    V, F = tri_grid(8, 8)
    V = np.c_[V[:, :2], 0.3 * V[:, 0] - 0.2 * V[:, 1]]  # a tilted plane with a boundary
    np.testing.assert_allclose(fn(V, F), V, rtol=0, atol=1e-12 * mean_edge_length(V, F))


@pytest.mark.parametrize("fn", FILTERS)
def test_clean_cad_part_nearly_unchanged(fn):
    # GNF rounds the box corners a little: there every candidate patch straddles an edge
    V, F = cad_part(16)
    out = fn(V, F)
    assert wf.normal_error(out, F, V) < 0.6
    assert np.median(np.linalg.norm(out - V, axis=1)) < 0.01 * mean_edge_length(V, F)


def test_gnf_keeps_box_edges_better_than_bnf():
    V, F = box(12)
    X = noisy(V, F, sigma=0.5)
    near_edge = ((np.abs(np.abs(V) - 0.5) < 1e-9).sum(axis=1) >= 2)[F].any(axis=1)
    bnf, gnf = (face_angles(fn(X, F), V, F) for fn in FILTERS)
    assert gnf.mean() < 0.75 * bnf.mean()
    assert gnf[near_edge].mean() < 0.75 * bnf[near_edge].mean()


def test_guidance_is_exact_on_a_clean_box_away_from_corners():
    V, F = box(8)
    tables = nf._Tables(F, len(V))
    N, A, _ = face_geometry(V, F)
    G = nf._guidance_normals(N, A, tables, nf._Patches(tables))
    corner = (np.abs(np.abs(V) - 0.5) < 1e-9).all(axis=1)
    away = ~corner[F].any(axis=1)
    assert away.sum() > 0.9 * len(F)
    np.testing.assert_allclose(G[away], N[away], atol=1e-12)


def test_radius_neighbourhood_is_the_reference_breadth_first_search():
    V, F = cad_part(4)
    V = noisy(V, F, sigma=0.3)
    tables = nf._Tables(F, len(V))
    C = V[F].mean(axis=1)
    radius = 2.0 * mean_adjacent_distance(C, tables.pairs)
    got = nf._radius_neighbourhood(tables.ring, C, radius)
    ring = tables.ring.tolil().rows
    for i in range(len(F)):
        seen, queue = {i}, deque([i])
        while queue:
            for j in ring[queue.popleft()]:
                if j not in seen and np.linalg.norm(C[j] - C[i]) <= radius:
                    seen.add(j)
                    queue.append(j)
        assert set(got.indices[got.indptr[i]:got.indptr[i + 1]]) == seen


def test_bnf_keeps_the_boundary_like_the_reference():
    V, F = tri_grid(8, 8)
    X = noisy(V, F)
    out = nf.bilateral_normal_filtering(X, F)
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    edges, count = np.unique(E, axis=0, return_counts=True)
    boundary = np.zeros(len(V), dtype=bool)
    boundary[edges[count == 1].ravel()] = True  # the vertices of an edge that one face has
    np.testing.assert_array_equal(out[boundary], X[boundary])
    assert not np.allclose(out[~boundary], X[~boundary])


@pytest.mark.parametrize("fn, defaults", [(FILTERS[0], nf.BNF_DEFAULTS), (FILTERS[1], nf.GNF_DEFAULTS)])
def test_defaults_and_inputs(fn, defaults):
    V, F = cad_part(4)
    X = noisy(V, F)
    before = X.copy()
    np.testing.assert_array_equal(fn(X, F), fn(X, F, **defaults))
    np.testing.assert_array_equal(X, before)


@pytest.mark.parametrize("fn", FILTERS)
@pytest.mark.parametrize("bad", [{"sigma": 0.3}, {"neighbourhood": "ring"}, {"normal_iterations": -1},
                                 {"sigma_r": 0.0}, {"vertex_iterations": 2.5}])
def test_bad_parameter_raises(fn, bad):
    V, F = cad_part(4)
    with pytest.raises(ValueError):
        fn(V, F, **bad)


@pytest.mark.parametrize("fn", FILTERS)
@pytest.mark.parametrize("faces, says", [(np.zeros((0, 3), dtype=int), "empty"), ([[0, 1, 99]], "out of range"),
                                         ([[0, 1, 1]], "repeated vertex")])
def test_bad_mesh_raises_and_names_it(fn, faces, says):
    V, _ = cad_part(4)
    with pytest.raises(ValueError, match=says):
        fn(V, np.asarray(faces))


@pytest.mark.parametrize("defaults, grid", [(nf.BNF_DEFAULTS, nf.BNF_GRID), (nf.GNF_DEFAULTS, nf.GNF_GRID)])
def test_grids_use_known_parameters(defaults, grid):
    assert 6 <= len(grid) <= 12
    assert all(set(point) <= set(defaults) for point in grid)


def test_the_library_normal_filtering_is_the_edge_neighbourhood_bilateral_filter():
    # one implementation: warpframe.refine.filter_normals is the peer's filter over the faces
    # that share an edge, with the reference's σ and sweeps and k normal iterations
    from warpframe.refine import filter_normals
    from warpframe.topology import build_topology

    for V, F in (cad_part(10), tri_grid(10, 7)):  # closed, and with a rim that both hold
        X = noisy(V, F, 0.3, seed=5)
        topo = build_topology(F, len(V))
        for k in (1, 2):
            want = nf.bilateral_normal_filtering(X, F, neighbourhood="edge", normal_iterations=k)
            got = filter_normals(X, topo, k)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)  # the pairs in another order
            assert not np.allclose(got, X)
