"""The paper's mixed Gaussian + impulse noise (§3, docs/design.md §4)."""

from __future__ import annotations

import numpy as np

from .metrics import mean_edge_length, vertex_normals
from .options import check_choice, check_positive
from .topology import validate_faces, validate_vertices

#: Units of the noise levels: the mean edge length, or the bounding-box diagonal.
SCALES = ("edge", "bbox")


def _rng(seed):
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def add_mixed_noise(
    vertices,
    faces,
    *,
    impulse_ratio: float,
    sigma: float,
    mu: float = 0.0,
    amplitude: float,
    scale: str = "edge",
    seed=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Displace vertices along the area-weighted normals of the clean mesh.

    With probability ``impulse_ratio`` a vertex gets an impulse, uniform in
    ``[-amplitude, amplitude]``; otherwise a Gaussian ``N(mu, sigma²)`` displacement.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    impulse_ratio : float in [0, 1]
    sigma, mu, amplitude : float
        In units of ``scale``.
    scale : {"edge", "bbox"}
        Mean edge length, or bounding-box diagonal.
    seed : int or numpy.random.Generator, optional

    Returns
    -------
    noisy : (n, 3) float64
    impulse_mask : (n,) bool
    """
    V = validate_vertices(vertices).astype(np.float64)
    F = validate_faces(faces, V.shape[0])
    r = float(impulse_ratio)
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"'impulse_ratio' must be in [0, 1], got {impulse_ratio!r}.")
    check_positive(sigma, "sigma", allow_zero=True)
    check_positive(amplitude, "amplitude", allow_zero=True)
    check_choice(scale, SCALES, "scale")
    unit = mean_edge_length(V, F) if scale == "edge" else float(np.linalg.norm(V.max(0) - V.min(0)))
    rng = _rng(seed)
    n = V.shape[0]
    mask = rng.random(n) < r
    disp = rng.normal(float(mu), float(sigma), n)
    disp[mask] = rng.uniform(-float(amplitude), float(amplitude), int(mask.sum()))
    N = vertex_normals(V, F)
    return V + (disp * unit)[:, None] * N, mask


def add_mixed_noise_field(values, *, impulse_ratio: float, sigma: float, mu: float = 0.0, seed=None):
    """Mixed noise on a field: random-valued impulses uniform in [min, max], else additive N(mu, sigma²).

    Parameters
    ----------
    values : (n,) or (n, d) float

    Returns
    -------
    noisy : same shape, float64
    impulse_mask : (n,) bool
    """
    arr = np.asarray(values)
    F = validate_vertices(arr, name="values", ncols=None).astype(np.float64)
    squeeze = F.ndim == 1
    if squeeze:
        F = F[:, None]
    r = float(impulse_ratio)
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"'impulse_ratio' must be in [0, 1], got {impulse_ratio!r}.")
    check_positive(sigma, "sigma", allow_zero=True)
    rng = _rng(seed)
    n, d = F.shape
    mask = rng.random(n) < r
    out = F + rng.normal(float(mu), float(sigma), (n, d))
    lo, hi = F.min(axis=0), F.max(axis=0)
    out[mask] = rng.uniform(lo, hi, (int(mask.sum()), d))
    return (out[:, 0] if squeeze else out), mask
