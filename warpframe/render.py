"""Headless flat-shaded renders (matplotlib Agg), as in the paper's figures.

Faces are projected orthographically, sorted back to front and drawn as one 2-D
``PolyCollection`` with Lambert shading from the face normals: 100k faces render in seconds.
"""

from __future__ import annotations

import numpy as np

from .model import bbox_normalization


def _view_matrix(elev: float, azim: float) -> np.ndarray:
    e, a = np.radians(elev), np.radians(azim)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    # look along -y' after rotation: screen x = x', screen y = z', depth = y'
    return Rx @ Rz


def facing_view(vertices, faces) -> np.ndarray:
    """The rotation (rows: screen x, depth, screen y) of a camera that faces the surface: it
    looks along the direction in which the mesh is thinnest (the principal axis of least
    spread), from the side that most of the area faces, with the widest spread across the
    screen. A scan, which is nearly a height field, is seen face-on; a closed object from its
    broadest side."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    c, s = bbox_normalization(V)
    P = (V / s) - (c / s)
    _, vecs = np.linalg.eigh(P.T @ P)  # ascending: vecs[:, 0] is the thinnest direction
    depth, x = vecs[:, 0], vecs[:, 2]
    area_normal = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]).sum(axis=0)
    if area_normal @ depth > 0:  # the camera looks against the normals of the area it shows
        depth = -depth
    y = np.cross(depth, x)  # screen y completes a right-handed (x, depth, y) frame
    return np.stack([x, depth, y])


def panel_frame(vertices, faces, *, elev: float | None = 20.0, azim: float | None = -60.0):
    """(centre, scale, rotation) that places a mesh in a panel; ``elev=None`` faces the
    surface (:func:`facing_view`). Panels drawn with one frame line up, zoomed or not."""
    V = np.asarray(vertices, dtype=np.float64)
    c, s = bbox_normalization(V)
    R = facing_view(V, faces) if elev is None or azim is None else _view_matrix(elev, azim)
    return c, s, R


def _screen_extent(vertices, frame, margin: float = 0.02) -> tuple:
    """((x0, x1), (y0, y1)): where a mesh lands on the screen in ``frame``, with a margin."""
    c, s, R = frame
    P = ((np.asarray(vertices, dtype=np.float64) / s) - (c / s)) @ np.asarray(R).T
    lo, hi = P[:, [0, 2]].min(axis=0), P[:, [0, 2]].max(axis=0)
    pad = margin * max(float((hi - lo).max()), 1e-12)
    return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)


def draw_mesh(ax, vertices, faces, *, elev: float | None = 20.0, azim: float | None = -60.0,
              color=(0.75, 0.78, 0.85), title: str | None = None, zoom: tuple | None = None, frame=None):
    """Draw one flat-shaded mesh into a matplotlib axes (2-D).

    ``frame`` = (centre, scale, rotation) from :func:`panel_frame` (default: the mesh's own,
    with the view from ``elev`` and ``azim``; ``elev=None`` faces the surface). ``zoom`` =
    ((x0, x1), (y0, y1)) in that frame's screen coordinates (the mesh spans about ±0.5).
    """
    from matplotlib.collections import PolyCollection

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    c, s, R = panel_frame(V, F, elev=elev, azim=azim) if frame is None else frame
    P = ((V / s) - (c / s)) @ np.asarray(R).T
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


def _checked_zoom(zoom):
    """``zoom`` as ((x0, x1), (y0, y1)) floats, or None; ValueError unless every limit is finite
    and each range runs upwards (x0 < x1, y0 < y1): an empty range draws a blank picture."""
    if zoom is None:
        return None
    try:
        (x0, x1), (y0, y1) = ((float(a), float(b)) for a, b in zoom)
    except (TypeError, ValueError):
        raise ValueError(f"zoom must be ((x0, x1), (y0, y1)), got {zoom!r}") from None
    if not all(np.isfinite([x0, x1, y0, y1])):
        raise ValueError(f"zoom limits must be finite numbers, got x {x0:g}..{x1:g}, y {y0:g}..{y1:g}")
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"zoom needs X0 < X1 and Y0 < Y1 (a range that runs upwards), got x {x0:g}..{x1:g}, "
                         f"y {y0:g}..{y1:g}")
    return (x0, x1), (y0, y1)


def render_meshes(meshes, path, *, titles=None, elev: float | None = None, azim: float | None = None,
                  size: float = 4.0, dpi: int = 110, zoom=None):
    """Render ``[(vertices, faces), ...]`` side by side into a PNG at ``path`` (written
    atomically), all panels in the first mesh's frame; by default the camera faces the surface."""
    return render_grid([meshes], path, titles=[titles] if titles is not None else None, elev=elev, azim=azim,
                       size=size, dpi=dpi, zoom=zoom)


def render_grid(rows, path, *, titles=None, elev: float | None = 20.0, azim: float | None = -60.0, size: float = 4.0,
                dpi: int = 110, zoom=None):
    """Render a grid: ``rows`` is a list of rows of ``(vertices, faces)``; ``titles`` likewise.

    Every panel of a row is drawn in the frame (centre, scale, view) of the row's first mesh,
    so that the variants of one model line up, zoomed or not.
    """
    zoom = _checked_zoom(zoom)
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from .io import atomic_write

    nr = len(rows)
    nc = max(len(r) for r in rows)
    fig, axes = plt.subplots(nr, nc, figsize=(size * nc, size * nr), squeeze=False)
    for i, row in enumerate(rows):
        frame = panel_frame(*row[0], elev=elev, azim=azim) if row else None
        limits = zoom if zoom is not None or not row else _screen_extent(row[0][0], frame)
        for j in range(nc):
            if j >= len(row):
                axes[i, j].axis("off")
                continue
            V, F = row[j]
            t = None if titles is None else titles[i][j]
            draw_mesh(axes[i, j], V, F, title=t, zoom=limits, frame=frame)
    fig.tight_layout()
    with atomic_write(path) as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    plt.close(fig)
    return path
