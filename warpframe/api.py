"""Convenience API on ``trimesh.Trimesh`` objects."""

from __future__ import annotations

import dataclasses

import numpy as np

from .io import welded
from .solver import DenoiseResult, denoise


def denoise_mesh(mesh, *, return_result: bool = False, weld: bool | None = None, **kwargs):
    """Denoise a ``trimesh.Trimesh`` and return a new mesh.

    The new mesh keeps the faces, the vertex order and every per-vertex attribute (colors,
    UVs, ``vertex_attributes``, metadata) of the input; only the positions change. The input is
    not modified.

    Vertices that share a position (an STL triangle soup, the UV seams of an OBJ) are solved as
    one vertex on the welded connectivity, and every copy gets the welded vertex's result, so
    the mesh comes back without cracks. :func:`warpframe.io.load_mesh` records where this
    applies; ``weld=True`` welds any mesh, ``weld=False`` never.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    return_result : bool
        Also return the :class:`~warpframe.solver.DenoiseResult` (statistics; its ``vertices``
        are those of the returned mesh, its ``model`` is that of the welded mesh).
    weld : bool, optional
        ``None`` (default): weld where :func:`~warpframe.io.load_mesh` found repeated positions.
    **kwargs
        Any keyword of :func:`warpframe.denoise` (``lam``, ``nu``, ``fidelity``, ``group``,
        ``backend``, ``device``, ``tol``, ``max_outer``, ``inner_iters``, ...).

    Returns
    -------
    trimesh.Trimesh, or (trimesh.Trimesh, DenoiseResult)
    """
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"Expected a trimesh.Trimesh, but got {type(mesh).__name__}.")
    V, F, inverse = welded(mesh, weld=weld)
    res: DenoiseResult = denoise(V, F, **kwargs)
    if inverse is not None:
        res = dataclasses.replace(res, vertices=np.asarray(res.vertices)[inverse])
    out = mesh.copy()
    out.vertices = np.asarray(res.vertices, dtype=np.float64)
    return (out, res) if return_result else out
