"""Convenience API on ``trimesh.Trimesh`` objects."""

from __future__ import annotations

import numpy as np

from .solver import DenoiseResult, denoise


def denoise_mesh(mesh, *, return_result: bool = False, **kwargs):
    """Denoise a ``trimesh.Trimesh`` and return a new mesh.

    The new mesh keeps the faces, the vertex order and every per-vertex attribute (colors,
    UVs, ``vertex_attributes``, metadata) of the input; only the positions change. The input is
    not modified.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    return_result : bool
        Also return the :class:`~warpframe.solver.DenoiseResult` (statistics).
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
    res: DenoiseResult = denoise(np.asarray(mesh.vertices), np.asarray(mesh.faces), **kwargs)
    out = mesh.copy()
    out.vertices = np.asarray(res.vertices, dtype=np.float64)
    return (out, res) if return_result else out
