"""The undecimated one-level tight wavelet frame on a triangle mesh (docs/design.md §1).

``W`` maps a function ``S (n, d)`` to coefficients ``alpha (n, 7, d)``: for every vertex, the
filter matrix :data:`FILTERS` applied to the data column ``[S(v), S(P1), ..., S(P6)]``. A
regular vertex (interior, manifold, closed fan of six) uses its ordered ring; any other vertex
puts the mean of its distinct neighbours in all six slots, and an isolated vertex puts itself.
``R alpha = r · alpha`` with ``r = [1, 1, 1, 1, 0, 0, 0]`` inverts it: ``R W S = S``.

.. math::

    \\alpha[:, v] = M \\, [S(v), S(P_1), \\dots, S(P_6)]^T
"""

from __future__ import annotations

import numpy as np

from . import backends
from .kernels.filterbank import FILTERS, N_ROWS, RECONSTRUCT
from .topology import Topology, build_topology, check_vertex_count, validate_vertices

__all__ = ["Frame", "FILTERS", "RECONSTRUCT"]


def _as_2d(S, n: int, name: str = "S") -> tuple[np.ndarray, bool]:
    """Validate ``S`` as (n,) or (n, d) finite real values; return it as (n, d) and whether it was 1-D."""
    arr = validate_vertices(S, name=name, ncols=None)
    squeeze = arr.ndim == 1
    if squeeze:
        arr = arr[:, None]
    if arr.shape[0] != n:
        raise ValueError(f"'{name}' has {arr.shape[0]} rows, but the mesh has {n} vertices.")
    return arr, squeeze


class Frame:
    """The frame operator of one mesh.

    Parameters
    ----------
    faces : (m, 3) int
        Triangles.
    n_vertices : int, optional
        Number of vertices (defaults to ``faces.max() + 1``).

    Examples
    --------
    >>> fr = Frame(faces, len(vertices))
    >>> alpha = fr.analysis(vertices)          # (n, 7, 3)
    >>> np.allclose(fr.reconstruct(alpha), vertices)
    True
    """

    def __init__(self, faces, n_vertices: int | None = None):
        n_vertices = check_vertex_count(n_vertices)
        self.topology = build_topology(faces, n_vertices, allow_empty=n_vertices is not None)

    @classmethod
    def from_topology(cls, topo: Topology) -> "Frame":
        obj = cls.__new__(cls)
        obj.topology = topo
        return obj

    @property
    def n_vertices(self) -> int:
        return self.topology.n_vertices

    def analysis(self, S, *, backend: str = "numpy", device=None, dtype=None) -> np.ndarray:
        """W S.

        Parameters
        ----------
        S : (n,) or (n, d) float
        backend : {"numpy", "warp", "opencl", "auto"}
        device : str or int, optional
        dtype : {float32, float64}, optional
            Working precision of the fast backends (default float64 for these operator calls).

        Returns
        -------
        alpha : (n, 7) or (n, 7, d) float64
        """
        arr, squeeze = _as_2d(S, self.n_vertices)
        mod = backends.get(backend, device)
        out = mod.analysis(self.topology, arr, device=device, dtype=dtype)
        return out[:, :, 0] if squeeze else out

    def adjoint(self, alpha, *, backend: str = "numpy", device=None, dtype=None) -> np.ndarray:
        """Wᵀ alpha, the exact transpose of :meth:`analysis`.

        Parameters
        ----------
        alpha : (n, 7) or (n, 7, d) float

        Returns
        -------
        (n,) or (n, d) float64
        """
        a, squeeze = self._coeffs(alpha)
        mod = backends.get(backend, device)
        out = mod.adjoint(self.topology, a, device=device, dtype=dtype)
        return out[:, 0] if squeeze else out

    def reconstruct(self, alpha) -> np.ndarray:
        """R alpha = r · alpha, with ``R W S = S``."""
        a, squeeze = self._coeffs(alpha)
        out = np.einsum("r,nrd->nd", RECONSTRUCT, a)
        return out[:, 0] if squeeze else out

    def high_pass(self, S, **kw) -> np.ndarray:
        """Rows 1-6 of W S, shape (n, 6) or (n, 6, d): the regulariser's coefficients."""
        return self.analysis(S, **kw)[:, 1:]

    def _coeffs(self, alpha) -> tuple[np.ndarray, bool]:
        a = np.asarray(alpha, dtype=np.float64)
        squeeze = a.ndim == 2
        if squeeze:
            a = a[:, :, None]
        if a.ndim != 3 or a.shape[0] != self.n_vertices or a.shape[1] != N_ROWS:
            raise ValueError(
                f"Expected coefficients of shape ({self.n_vertices}, {N_ROWS}[, d]), but got {np.shape(alpha)}."
            )
        if not np.all(np.isfinite(a)):
            raise ValueError("'alpha' contains NaN or Inf values.")
        return a, squeeze


