"""The paper's mixed Gaussian + impulse noise (§3, docs/design.md §4)."""

from __future__ import annotations

import numpy as np

from .metrics import mean_edge_length, vertex_normals
from .options import check_choice, check_positive
from .topology import validate_faces, validate_vertices

#: Units of the noise levels: the mean edge length, or the bounding-box diagonal.
SCALES = ("edge", "bbox")
#: Directions of the displacements: along the vertex normals, or in every direction.
DIRECTIONS = ("normal", "isotropic")


def _rng(seed):
    """A Generator for ``seed``: None, a non-negative integer, a SeedSequence or a Generator
    (used as it is)."""
    if isinstance(seed, np.random.Generator):
        return seed
    negative = isinstance(seed, (int, np.integer)) and seed < 0
    if negative or isinstance(seed, (bool, np.bool_, float, np.floating, str)):
        raise ValueError(f"'seed' must be a non-negative integer, got {seed!r}.")
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"'seed' must be a non-negative integer, got {seed!r} ({exc}).") from None


def _check_finite(value, what: str) -> float:
    """A finite real number (any sign)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"Expected a number for '{what}', but got {type(value).__name__}.")
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"'{what}' must be a finite number, got {value!r}.")
    return v


#: A Gaussian sample lies within this many σ of μ (the probability of more is below 1e-200).
_GAUSS_REACH = 32.0


def _check_reach(levels: dict, unit: float, magnitude: float, what: str | None) -> None:
    """Refuse noise levels whose displacements would overflow float64.

    ``levels`` maps a parameter name to ``(value, reach)``: the value as given and the largest
    displacement it causes, in units of ``unit``; ``magnitude`` is the largest coordinate the
    displacements are added to.
    """
    def fits(reach):
        return bool(np.isfinite(reach) and np.isfinite(reach * unit) and np.isfinite(magnitude + reach * unit))

    if fits(sum(reach for _, reach in levels.values())):
        return
    bad = [k for k, (_, reach) in levels.items() if not fits(reach)] or [k for k, (_, reach) in levels.items() if reach]
    names = " and ".join(f"'{k}' = {levels[k][0]!r}" for k in bad)
    units = f", in units of the {what} ({unit:.3g})," if what else ""
    verb = "is" if len(bad) == 1 else "are"
    raise ValueError(f"{names} {verb} too large: the displacements{units} would overflow float64.")


def add_mixed_noise(
    vertices,
    faces,
    *,
    impulse_ratio: float,
    sigma: float,
    mu: float = 0.0,
    amplitude: float,
    scale: str = "edge",
    direction: str = "normal",
    seed=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Displace vertices along the area-weighted normals of the clean mesh (the paper's noise),
    or in every direction.

    With probability ``impulse_ratio`` a vertex gets an impulse, uniform in
    ``[-amplitude, amplitude]``; otherwise a Gaussian ``N(mu, sigma²)`` displacement. With
    ``direction="isotropic"`` the Gaussian displacement is ``mu`` along the normal plus
    ``N(0, sigma²)`` in each coordinate, and an impulse points in a uniformly random direction.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    impulse_ratio : float in [0, 1]
    sigma, mu, amplitude : float
        In units of ``scale``.
    scale : {"edge", "bbox"}
        Mean edge length, or bounding-box diagonal.
    direction : {"normal", "isotropic"}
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
    sigma = check_positive(sigma, "sigma", allow_zero=True)
    mu = _check_finite(mu, "mu")
    amplitude = check_positive(amplitude, "amplitude", allow_zero=True)
    check_choice(scale, SCALES, "scale")
    check_choice(direction, DIRECTIONS, "direction")
    rng = _rng(seed)
    unit = mean_edge_length(V, F) if scale == "edge" else float(np.linalg.norm(V.max(0) - V.min(0)))
    magnitude = float(np.max(np.abs(V))) if V.size else 0.0
    what = "mean edge length" if scale == "edge" else "bounding-box diagonal"
    _check_reach({"mu": (mu, abs(mu)), "sigma": (sigma, _GAUSS_REACH * sigma)}, unit, magnitude, what)
    # uniform(-a, a) needs the width 2a to be finite
    _check_reach({"amplitude": (amplitude, 2.0 * amplitude)}, unit, magnitude, what)
    n = V.shape[0]
    mask = rng.random(n) < r
    disp = _displacements(rng, vertex_normals(V, F), mask, sigma, mu, amplitude, direction)
    with np.errstate(over="ignore", invalid="ignore"):
        noisy = V + disp * unit
    if not np.all(np.isfinite(noisy)):  # pragma: no cover - excluded by the reach checks above
        raise ValueError("'sigma', 'mu' or 'amplitude' too large: the noisy coordinates overflow float64.")
    return noisy, mask


def _displacements(rng, N: np.ndarray, mask: np.ndarray, sigma: float, mu: float, amplitude: float,
                   direction: str) -> np.ndarray:
    """(n, 3) displacements in noise units: Gaussian, with impulses where ``mask``."""
    n = len(N)
    k = int(mask.sum())
    if direction == "normal":
        d = rng.normal(mu, sigma, n)
        d[mask] = rng.uniform(-amplitude, amplitude, k)
        return d[:, None] * N
    disp = mu * N + rng.normal(0.0, sigma, (n, 3))
    u = rng.normal(size=(k, 3))
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    disp[mask] = u * rng.uniform(-amplitude, amplitude, k)[:, None]
    return disp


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
    F = validate_vertices(values, name="values", ncols=None).astype(np.float64)
    squeeze = F.ndim == 1
    if squeeze:
        F = F[:, None]
    r = float(impulse_ratio)
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"'impulse_ratio' must be in [0, 1], got {impulse_ratio!r}.")
    sigma = check_positive(sigma, "sigma", allow_zero=True)
    mu = _check_finite(mu, "mu")
    rng = _rng(seed)
    magnitude = float(np.max(np.abs(F))) if F.size else 0.0
    _check_reach({"mu": (mu, abs(mu)), "sigma": (sigma, _GAUSS_REACH * sigma)}, 1.0, magnitude, None)
    n, d = F.shape
    mask = rng.random(n) < r
    out = F + rng.normal(mu, sigma, (n, d))
    lo, hi = F.min(axis=0), F.max(axis=0)
    with np.errstate(over="ignore"):
        if not np.all(np.isfinite(hi - lo)):
            raise ValueError("'values' span a range wider than float64 can hold, so impulses cannot be drawn from it.")
    out[mask] = rng.uniform(lo, hi, (int(mask.sum()), d))
    return (out[:, 0] if squeeze else out), mask
