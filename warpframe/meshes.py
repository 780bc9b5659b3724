"""Procedural meshes that the tests, the demo and the benchmarks build themselves."""

from __future__ import annotations

import numpy as np


def subdivide(vertices, faces, levels: int = 1, *, project_to_sphere: bool = False):
    """4-way midpoint subdivision, ``levels`` times (vectorised).

    Returns
    -------
    vertices : (n', 3) float64
    faces : (4^levels m, 3) int64
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    for _ in range(int(levels)):
        n = V.shape[0]
        e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
        ukey, inv = np.unique(key, return_inverse=True)
        mid = 0.5 * (V[ukey // n] + V[ukey % n])
        if project_to_sphere:
            mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = F.shape[0]
        a, b, c = (n + inv[:m], n + inv[m : 2 * m], n + inv[2 * m :])  # midpoints of 01, 12, 20
        F = np.concatenate(
            [
                np.stack([F[:, 0], a, c], 1),
                np.stack([a, F[:, 1], b], 1),
                np.stack([c, b, F[:, 2]], 1),
                np.stack([a, b, c], 1),
            ]
        )
        V = np.concatenate([V, mid])
    return V, F


def icosphere(subdivisions: int = 3, radius: float = 1.0):
    """Unit icosphere: 10·4^k + 2 vertices, all of valence 6 except 12 of valence 5."""
    t = (1.0 + 5**0.5) / 2.0
    V = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
        dtype=np.float64,
    )
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    F = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )
    V, F = subdivide(V, F, subdivisions, project_to_sphere=True)
    return V * radius, F


def tri_grid(nx: int, ny: int, spacing: float = 1.0):
    """A flat equilateral triangular lattice: interior vertices are regular (valence 6).

    Vertex ``(i, j)`` has index ``j * (nx + 1) + i`` and position ``(i + j/2, j·√3/2, 0)``.
    """
    i, j = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1))
    V = np.stack([i + 0.5 * j, j * (np.sqrt(3.0) / 2.0), np.zeros_like(i, dtype=float)], -1).reshape(-1, 3)
    idx = lambda a, b: b * (nx + 1) + a  # noqa: E731
    a, b = np.meshgrid(np.arange(nx), np.arange(ny))
    a, b = a.ravel(), b.ravel()
    F = np.concatenate(
        [np.stack([idx(a, b), idx(a + 1, b), idx(a, b + 1)], 1),
         np.stack([idx(a + 1, b), idx(a + 1, b + 1), idx(a, b + 1)], 1)]
    )
    return V * spacing, F.astype(np.int64)


def _merge(V, F, decimals: int = 9):
    key = np.round(V, decimals)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return V[first], inv.reshape(-1)[F]


def box(n: int = 8, size=(1.0, 1.0, 1.0)):
    """A closed box with sharp edges and corners, each side an n×n grid of split squares."""
    sides = []
    u, v = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    u, v = u.ravel(), v.ravel()
    q = np.arange(n * n)
    a = (q // n) * (n + 1) + q % n
    tri = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    one, zero = np.ones_like(u), np.zeros_like(u)
    # (origin, e1, e2) with e1 × e2 pointing outwards
    frames = [
        (np.stack([u, v, zero], 1), True), (np.stack([u, v, one], 1), False),
        (np.stack([u, zero, v], 1), False), (np.stack([u, one, v], 1), True),
        (np.stack([zero, u, v], 1), True), (np.stack([one, u, v], 1), False),
    ]
    off = 0
    Vs, Fs = [], []
    for P, flip in frames:
        Vs.append(P)
        Fs.append((tri[:, ::-1] if flip else tri) + off)
        off += P.shape[0]
    V, F = _merge(np.concatenate(Vs), np.concatenate(Fs))
    V = (V - 0.5) * np.asarray(size, dtype=np.float64)
    return V, F


def cad_part(n: int = 12):
    """A sharp-edged CAD-like part: a box carrying a raised step, merged from box pieces.

    The top of a 2:1:1 block has a step along its length (two flat terraces joined by a
    vertical wall), so the mesh has convex and concave sharp edges and corners.
    """
    V, F = box(n, size=(2.0, 1.0, 1.0))
    # raise the half y > 0 of the top face and its upper side walls: a step along x
    top = V[:, 2] > 0.5 - 1e-9
    half = V[:, 1] > 1e-9
    V = V.copy()
    V[top & half, 2] += 0.35
    # the wall vertices at y == 0 on the top rows stay; pull y>0 side-wall rows up linearly
    side = (~top) & half & (V[:, 2] > 0.0)
    V[side, 2] += 0.35 * (V[side, 2] / 0.5)
    return V, F


def sphere_function(V):
    """The paper's S1(x, y, z) = 1 + x⁸ + e^{2y³} + e^{2z²} + 10xyz."""
    x, y, z = V[:, 0], V[:, 1], V[:, 2]
    return 1.0 + x**8 + np.exp(2 * y**3) + np.exp(2 * z**2) + 10 * x * y * z


def omega1(subdivisions: int = 4, scale: float = 1.0):
    """The paper's Ω1: the unit sphere offset along its normal by ``scale · S1`` (the paper: 1)."""
    V, F = icosphere(subdivisions)
    return V * (1.0 + scale * sphere_function(V))[:, None], F


def torus(nu: int = 24, nv: int = 12, R: float = 1.0, r: float = 0.35):
    """A torus from a periodic triangular lattice: every vertex is regular (valence 6).

    Row ``j`` of the lattice is shifted by half a column per row, so going once round the tube
    (``j → j + nv``) shifts the columns by ``nv // 2``: the seam joins each vertex to the ones
    next to it (exactly for an even ``nv``, within half a column for an odd one)."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    u = 2 * np.pi * (i + 0.5 * j) / nu
    v = 2 * np.pi * j / nv
    V = np.stack([(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)], -1).reshape(-1, 3)
    idx = lambda a, b: ((a + (b // nv) * (nv // 2)) % nu) * nv + (b % nv)  # noqa: E731
    a, b = i.ravel(), j.ravel()
    F = np.concatenate(
        [np.stack([idx(a, b), idx(a + 1, b), idx(a, b + 1)], 1),
         np.stack([idx(a + 1, b), idx(a + 1, b + 1), idx(a, b + 1)], 1)]
    )
    return V, F.astype(np.int64)
