"""Headless flat-shaded renders (matplotlib Agg), as in the paper's figures.

Faces are projected orthographically, sorted back to front and drawn as one 2-D
``PolyCollection`` with Lambert shading from the face normals: 100k faces render in seconds.
"""

from __future__ import annotations

import numpy as np


def _view_matrix(elev: float, azim: float) -> np.ndarray:
    e, a = np.radians(elev), np.radians(azim)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    # look along -y' after rotation: screen x = x', screen y = z', depth = y'
    return Rx @ Rz


def draw_mesh(ax, vertices, faces, *, elev: float = 20.0, azim: float = -60.0, color=(0.75, 0.78, 0.85),
              title: str | None = None, zoom: tuple | None = None):
    """Draw one flat-shaded mesh into a matplotlib axes (2-D)."""
    from matplotlib.collections import PolyCollection

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    c = 0.5 * (V.min(0) + V.max(0))
    s = np.linalg.norm(V.max(0) - V.min(0)) or 1.0
    P = ((V - c) / s) @ _view_matrix(elev, azim).T
    tri = P[F]  # (m, 3, 3)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.divide(nrm, ln, out=np.zeros_like(nrm), where=ln > 0)
    # camera looks along +y (depth); faces towards the camera have normal.y < 0
    light = np.array([-0.3, -1.0, 0.5])
    light /= np.linalg.norm(light)
    shade = np.abs(nrm @ light)  # two-sided
    order = np.argsort(-tri[:, :, 1].mean(axis=1))  # far (large depth) first
    base = np.asarray(color, dtype=float)
    cols = np.clip(0.15 + 0.85 * shade[order, None] * base[None, :], 0, 1)
    polys = tri[order][:, :, [0, 2]]
    pc = PolyCollection(polys, facecolors=cols, edgecolors="none", antialiased=False)
    ax.add_collection(pc)
    if zoom is not None:
        (x0, x1), (y0, y1) = zoom
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    else:
        ax.set_xlim(polys[..., 0].min(), polys[..., 0].max())
        ax.set_ylim(polys[..., 1].min(), polys[..., 1].max())
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=10)


def render_meshes(meshes, path, *, titles=None, elev: float = 20.0, azim: float = -60.0, size: float = 4.0,
                  dpi: int = 110, zoom=None):
    """Render ``[(vertices, faces), ...]`` side by side into a PNG at ``path`` (written atomically)."""
    return render_grid([meshes], path, titles=[titles] if titles is not None else None, elev=elev, azim=azim,
                       size=size, dpi=dpi, zoom=zoom)


def render_grid(rows, path, *, titles=None, elev: float = 20.0, azim: float = -60.0, size: float = 4.0,
                dpi: int = 110, zoom=None):
    """Render a grid: ``rows`` is a list of rows of ``(vertices, faces)``; ``titles`` likewise."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from .io import atomic_write

    nr = len(rows)
    nc = max(len(r) for r in rows)
    fig, axes = plt.subplots(nr, nc, figsize=(size * nc, size * nr), squeeze=False)
    for i, row in enumerate(rows):
        for j in range(nc):
            if j >= len(row):
                axes[i, j].axis("off")
                continue
            V, F = row[j]
            t = None if titles is None else titles[i][j]
            draw_mesh(axes[i, j], V, F, elev=elev, azim=azim, title=t, zoom=zoom)
    fig.tight_layout()
    with atomic_write(path) as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    plt.close(fig)
    return path
