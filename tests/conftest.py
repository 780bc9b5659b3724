"""Shared fixtures: procedural meshes that exercise every vertex class."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from warpframe.meshes import box, icosphere, tri_grid

#: Per-dtype tolerances (relative), as in PyWavelets' tests.
RTOL = {np.float32: 1e-5, np.float64: 1e-12}

SHARED_MESHES = Path(os.environ.get("WARPFRAME_MESHES", Path(__file__).resolve().parents[1].parent / "shared" / "meshes"))


def mixed_mesh():
    """Several components: a grid patch (boundary + regular), an icosphere (valence 5 and 6),
    a bow-tie (non-manifold vertex) and one isolated vertex."""
    Vg, Fg = tri_grid(5, 4)
    Vs, Fs = icosphere(1)
    Vs = Vs + np.array([10.0, 0.0, 0.0])
    # bow-tie: two triangles sharing only one vertex
    Vb = np.array([[0, 0, 5], [1, 0, 5], [0, 1, 5], [-1, 0, 5], [0, -1, 5]], dtype=float)
    Fb = np.array([[0, 1, 2], [0, 3, 4]])
    iso = np.array([[3.0, 3.0, 3.0]])
    parts_V = [Vg, Vs, Vb, iso]
    parts_F = [Fg, Fs, Fb]
    V = np.concatenate(parts_V)
    offs = np.cumsum([0] + [p.shape[0] for p in parts_V])
    F = np.concatenate([f + o for f, o in zip(parts_F, offs)])
    # shuffle vertex numbering so that rings do not start where the generators put them
    perm = np.random.default_rng(3).permutation(V.shape[0])
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    return V[perm], inv[F]


@pytest.fixture
def mixed():
    return mixed_mesh()


def high_valence_mesh():
    """The mixed mesh with a closed double cone whose two apices have valence 20 and an open fan
    of valence 9 beside it: rows longer than the padded table's six slots (its spill)."""
    V, F = mixed_mesh()
    parts = [(V, F)]
    for k, closed, shift in ((20, True, (0.0, 20.0, 0.0)), (9, False, (0.0, -20.0, 0.0))):
        ang = np.linspace(0.0, 2 * np.pi if closed else np.pi, k if closed else k + 1, endpoint=not closed)
        rim = np.stack([np.cos(ang), np.sin(ang), 0.2 * np.sin(3 * ang)], 1)
        Vc = np.concatenate([[[0.0, 0.0, 1.0]], rim] + ([[[0.0, 0.0, -1.0]]] if closed else [])) + shift
        i = np.arange(k)
        Fc = [np.stack([0 * i, 1 + i, 1 + (i + 1) % len(rim)], 1)]
        if closed:
            Fc.append(np.stack([0 * i + len(rim) + 1, 1 + (i + 1) % len(rim), 1 + i], 1))
        parts.append((Vc, np.concatenate(Fc)))
    offs = np.cumsum([0] + [len(p[0]) for p in parts])
    return np.concatenate([p[0] for p in parts]), np.concatenate([f + o for (_, f), o in zip(parts, offs)])


@pytest.fixture
def sphere():
    return icosphere(2)


@pytest.fixture
def cube():
    return box(6)


def shared_mesh(rel: str) -> Path:
    p = SHARED_MESHES / rel
    if not p.exists():
        pytest.skip(f"shared mesh {rel} not found under {SHARED_MESHES} (set WARPFRAME_MESHES)")
    return p
