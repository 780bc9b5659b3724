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
