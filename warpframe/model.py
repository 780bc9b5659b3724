"""The variational model (paper eq. 6, DESIGN §2) and the normalised frame it is solved in.

.. math::

    E(S) = w_1 \\sum |S - \\tilde S| + \\frac{\\lambda}{2} \\sum (S - \\tilde S)^2
           + \\nu \\sum_{g} \\| (D W_{high} S)_g \\|_2

with ``(w1, λ) = (1, lam)`` for ``"l1+l2"``, ``(1, 0)`` for ``"l1"`` and ``(0, 1)`` for ``"l2"``
(the last is ``½‖S − S̃‖²``, the paper's §3.3 ℓ2 model).

``D = diag(1, 1, 1, ω, ω, ω)`` weights the high-pass rows: rows 2-4 are even (symmetric)
second differences, which vanish on locally linear functions; rows 5-7 are odd (antisymmetric)
first differences. The paper's model is ``ω = 1``. Its ℓ1 norm of the first differences is a
total variation of the coordinates, which is never small on a curved surface and pulls it
inwards; ``ω = 0`` keeps only the second differences (an ℓ1 curvature penalty), which is what
warpframe uses by default (bench/results/defaults.md).
"""

from __future__ import annotations

import numpy as np

from .backends.numpy_ref import FrameOps, group_norm_sum, odd_weights
from .topology import Topology, build_topology, validate_vertices

FIDELITIES = ("l1+l2", "l1", "l2")
GROUPS = ("coordinate", "vertex", "none")
#: Weight ω of the odd high-pass rows 5-7 in the regulariser (1 is the paper's model).
DEFAULT_ODD_WEIGHT = 1.0


def check_choice(value, allowed, what: str) -> str:
    if not isinstance(value, str):
        raise TypeError(f"Expected a string for '{what}', but got {type(value).__name__}.")
    if value not in allowed:
        raise ValueError(f"Unknown {what} {value!r}; expected one of {', '.join(map(repr, allowed))}.")
    return value


def check_positive(value, what: str, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"Expected a number for '{what}', but got {type(value).__name__}.")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"'{what}' must be a finite {'non-negative' if allow_zero else 'positive'} number, got {value!r}.")
    return v


def check_odd_weight(value) -> float:
    """ω must be a number in [0, 1]."""
    w = check_positive(value, "odd_weight", allow_zero=True)
    if w > 1.0:
        raise ValueError(f"'odd_weight' must lie in [0, 1], got {value!r}.")
    return w


def fidelity_weights(fidelity: str, lam: float) -> tuple[float, float]:
    """(w1, λ_eff): the ℓ1 weight and the quadratic weight of a fidelity variant."""
    check_choice(fidelity, FIDELITIES, "fidelity")
    if fidelity == "l1+l2":
        return 1.0, float(lam)
    if fidelity == "l1":
        return 1.0, 0.0
    return 0.0, 1.0


def energy_terms(S, S_noisy, topo: Topology, *, lam, nu, fidelity="l1+l2", group="coordinate",
                 odd_weight=DEFAULT_ODD_WEIGHT) -> dict:
    """The three terms of E(S) in float64: ``{"l1", "l2", "reg", "total"}``."""
    w1, lam_eff = fidelity_weights(fidelity, lam)
    check_choice(group, GROUPS, "group")
    D = odd_weights(check_odd_weight(odd_weight))
    S = np.asarray(S, dtype=np.float64)
    St = np.asarray(S_noisy, dtype=np.float64)
    if S.ndim == 1:
        S, St = S[:, None], St[:, None]
    r = S - St
    high = D * FrameOps(topo).high(S)
    l1 = w1 * float(np.sum(np.abs(r)))
    l2 = 0.5 * lam_eff * float(np.sum(r * r))
    reg = float(nu) * group_norm_sum(high, group)
    return {"l1": l1, "l2": l2, "reg": reg, "total": l1 + l2 + reg}


def energy(S, S_noisy, faces, *, lam, nu, fidelity="l1+l2", group="coordinate", odd_weight=DEFAULT_ODD_WEIGHT) -> float:
    """E(S) of eq. 6 on the coordinates as given (no normalisation).

    Parameters
    ----------
    S, S_noisy : (n,) or (n, d) float
        The candidate and the observed function.
    faces : (m, 3) int or Topology
    lam, nu : float
        Weights of the quadratic fidelity and of the frame regulariser.
    fidelity : {"l1+l2", "l1", "l2"}
    group : {"coordinate", "vertex", "none"}
    odd_weight : float in [0, 1]
        Weight ω of the odd high-pass rows (see the module docstring).

    Returns
    -------
    float
    """
    S = np.asarray(S)
    St = np.asarray(S_noisy)
    if S.shape != St.shape:
        raise ValueError(f"S has shape {S.shape} but S_noisy has shape {St.shape}.")
    topo = faces if isinstance(faces, Topology) else build_topology(faces, S.shape[0])
    if topo.n_vertices != S.shape[0]:
        raise ValueError(f"S has {S.shape[0]} rows, but the mesh has {topo.n_vertices} vertices.")
    return energy_terms(S, St, topo, lam=lam, nu=nu, fidelity=fidelity, group=group, odd_weight=odd_weight)["total"]


def bbox_normalization(vertices) -> tuple[np.ndarray, float]:
    """(centre (3,), diagonal): bounding-box centre and diagonal length of the vertices."""
    V = validate_vertices(vertices)
    lo, hi = V.min(axis=0).astype(np.float64), V.max(axis=0).astype(np.float64)
    diag = float(np.linalg.norm(hi - lo))
    if not np.isfinite(diag):
        # the extent overflowed: rescale before taking the norm
        ext = hi - lo
        s = np.abs(ext).max()
        diag = float(s * np.linalg.norm(ext / s))
    if not diag > 0:
        diag = 1.0
    return 0.5 * (lo + hi), diag


def field_normalization(values) -> tuple[np.ndarray, float]:
    """(midrange per column, range): a field's own midrange and its largest column range."""
    F = np.asarray(values, dtype=np.float64)
    if F.ndim == 1:
        F = F[:, None]
    lo, hi = F.min(axis=0), F.max(axis=0)
    rng = float(np.max(hi - lo))
    if not rng > 0 or not np.isfinite(rng):
        rng = 1.0
    return 0.5 * (lo + hi), rng


def normalize(S, centre, scale) -> np.ndarray:
    """(S − centre) / scale, in float64."""
    return (np.asarray(S, dtype=np.float64) - centre) / scale


def denormalize(S, centre, scale) -> np.ndarray:
    """The inverse of :func:`normalize`."""
    return np.asarray(S, dtype=np.float64) * scale + centre
