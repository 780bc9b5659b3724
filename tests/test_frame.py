import dataclasses

import numpy as np
import pytest

from warpframe import Frame
from warpframe.kernels.filterbank import FILTERS, RECONSTRUCT
from warpframe.meshes import torus, tri_grid
from warpframe.topology import build_topology


def test_reconstruction_row():
    # r M = δ0
    assert np.allclose(RECONSTRUCT @ FILTERS, np.eye(7)[0], atol=1e-15)


def test_tight_frame_on_regular_lattice():
    # On a mesh where every vertex is regular (a periodic lattice), WᵀW = I (unitary extension
    # principle), so ‖W_high‖² ≤ 1.
    V, F = torus(18, 12)
    t = build_topology(F, len(V))
    assert t.counts()["regular"] == len(V)
    fr = Frame.from_topology(t)
    x = np.random.default_rng(0).standard_normal((len(V), 3))
    np.testing.assert_allclose(fr.adjoint(fr.analysis(x)), x, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("d", [1, 3, 5])
def test_adjoint_identity_float64(mixed, d):
    V, F = mixed
    fr = Frame(F, len(V))
    rng = np.random.default_rng(d)
    x = rng.standard_normal((len(V), d))
    a = rng.standard_normal((len(V), 7, d))
    lhs = np.sum(fr.analysis(x) * a)
    rhs = np.sum(x * fr.adjoint(a))
    assert abs(lhs - rhs) <= 1e-12 * max(abs(lhs), 1.0)


def test_adjoint_matches_dense_transpose(mixed):
    V, F = mixed
    fr = Frame(F, len(V))
    n = len(V)
    Wd = np.stack([fr.analysis(np.eye(n)[:, j]).ravel() for j in range(n)], axis=1)  # (7n, n)
    a = np.random.default_rng(0).standard_normal((n, 7))
    np.testing.assert_allclose(fr.adjoint(a), Wd.T @ a.ravel(), rtol=1e-12, atol=1e-12)


def test_reconstruct_inverts_analysis(mixed):
    V, F = mixed
    fr = Frame(F, len(V))
    np.testing.assert_allclose(fr.reconstruct(fr.analysis(V)), V, rtol=1e-13, atol=1e-13)
    s = np.random.default_rng(1).standard_normal(len(V))
    np.testing.assert_allclose(fr.reconstruct(fr.analysis(s)), s, rtol=1e-13, atol=1e-13)


def test_constant_has_no_high_pass(mixed):
    V, F = mixed
    fr = Frame(F, len(V))
    alpha = fr.analysis(np.full((len(V), 2), 3.7))
    assert np.max(np.abs(alpha[:, 1:])) < 1e-14


def test_linear_function_on_flat_grid():
    nx, ny = 7, 6
    V, F = tri_grid(nx, ny)
    t = build_topology(F, len(V))
    fr = Frame.from_topology(t)
    s3, s6, s2 = np.sqrt(3), np.sqrt(6), np.sqrt(2)
    for a, b in [(1.0, 0.0), (0.0, 1.0), (0.7, -1.3)]:
        alpha = fr.analysis(a * V[:, 0] + b * V[:, 1])
        inner = t.regular
        assert inner.sum() == (nx - 1) * (ny - 1)
        # rows 1-3 annihilate linear functions at interior vertices
        assert np.max(np.abs(alpha[inner, 1:4])) < 1e-13
        # Worked out by hand: P1 is the lower-left neighbour (the smallest index), the ring runs
        # counter-clockwise, so P1..P3 sit at (-1/2, -√3/2), (1/2, -√3/2), (1, 0) from the
        # centre and P4..P6 opposite them. With u_j = S(Pj) − S(v) and u_{j+3} = −u_j:
        #   row5 = (2√3/3)(−2)(u1+u2+u3)/8, row6 = (√6/3)(2u1+2u2−4u3)/8, row7 = √2(2u1−2u2)/8
        expect5 = -s3 / 6 * a + b / 2
        expect6 = -s6 / 6 * a - s2 / 4 * b
        expect7 = -s2 / 4 * a
        np.testing.assert_allclose(alpha[inner, 4], expect5, atol=1e-13)
        np.testing.assert_allclose(alpha[inner, 5], expect6, atol=1e-13)
        np.testing.assert_allclose(alpha[inner, 6], expect7, atol=1e-13)


@pytest.mark.parametrize("change", ["rotate", "reverse"])
def test_high_pass_energy_invariant_under_ring_changes(mixed, change):
    V, F = mixed
    t = build_topology(F, len(V))
    reg = np.flatnonzero(t.regular)
    nb = t.neighbors.copy()
    rng = np.random.default_rng(7)
    for v in reg:
        ring = nb[t.offsets[v] : t.offsets[v] + 6]
        ring[:] = np.roll(ring, rng.integers(1, 6)) if change == "rotate" else ring[::-1]
    t2 = dataclasses.replace(t, neighbors=nb)
    S = np.random.default_rng(2).standard_normal((len(V), 3))
    e1 = np.sum(Frame.from_topology(t).analysis(S)[:, 1:] ** 2, axis=1)
    a2 = Frame.from_topology(t2).analysis(S)
    e2 = np.sum(a2[:, 1:] ** 2, axis=1)
    np.testing.assert_allclose(e1, e2, rtol=1e-12, atol=1e-14)
    # ...while the individual coefficients do change (elementwise thresholding is not invariant)
    assert not np.allclose(Frame.from_topology(t).analysis(S)[reg], a2[reg])


def test_frame_shape_errors(mixed):
    V, F = mixed
    fr = Frame(F, len(V))
    with pytest.raises(ValueError, match="rows"):
        fr.analysis(np.zeros(len(V) + 1))
    with pytest.raises(ValueError, match="coefficients"):
        fr.adjoint(np.zeros((len(V), 6)))
    with pytest.raises(ValueError, match="NaN"):
        fr.analysis(np.full(len(V), np.nan))
    with pytest.raises(ValueError, match="Unknown backend"):
        fr.analysis(V, backend="cuda")
