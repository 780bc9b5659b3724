"""The variational model (paper eq. 6, docs/design.md §2), the float64 frame operator it is
built on, and the normalised frame it is solved in. This is the maths every backend shares:
the NumPy oracle solves with it, and the solver evaluates the initial energy with it.

.. math::

    E(S) = w_1 \\sum |S - \\tilde S| + \\frac{\\lambda}{2} \\sum (S - \\tilde S)^2
           + \\nu \\sum_{g} \\| (D W_{high} S)_g \\|_2

with ``(w1, λ) = (1, lam)`` for ``"l1+l2"``, ``(1, 0)`` for ``"l1"`` and ``(0, 1)`` for ``"l2"``
(the last is ``½‖S − S̃‖²``, the paper's §3.3 ℓ2 model).

``D = diag(1, 1, 1, ω, ω, ω)`` weights the high-pass rows 1-6 (0-based filter rows): rows 1-3
are even (symmetric) second differences, which vanish on locally linear functions; rows 4-6
are odd (antisymmetric) first differences. The paper's model is ``ω = 1``. Its ℓ1 norm of the
first differences is a total variation of the coordinates, which is never small on a curved
surface and pulls it inwards; ``ω = 0`` keeps only the second differences (an ℓ1 curvature
penalty), which is what warpframe uses on surfaces by default (bench/results/defaults.md).
"""

from __future__ import annotations

import numpy as np

from .kernels.filterbank import FILTERS
from .options import GROUPS, check_choice, check_odd_weight, fidelity_weights
from .topology import ISOLATED, Topology, build_topology, squared_edge_lengths, validate_vertices

__all__ = ["FrameOps", "energy", "energy_terms", "group_norm_sum", "odd_weights", "power_squarings", "project",
           "shrink"]


class FrameOps:
    """W, Wᵀ and the high-pass part on one topology, in float64, written to be obviously
    correct rather than fast (docs/design.md §1).

    The analysis builds the paper's data columns explicitly and multiplies by the filter
    matrix; the adjoint is the literal transpose of that construction, done as a scatter with
    ``np.add.at`` (the fast backends use a gather, so the two are independent implementations).
    """

    def __init__(self, topo: Topology):
        self.topo = topo
        self.n = topo.n_vertices
        self.reg = np.flatnonzero(topo.regular)
        self.rings = topo.regular_rings()
        self.rows = topo.row_of_entries()
        self.nbrs = topo.neighbors.astype(np.int64)
        other = ~topo.regular & (topo.kind != ISOLATED)
        self.other = np.flatnonzero(other)
        self.other_entry = other[self.rows]
        self.isolated = np.flatnonzero(topo.kind == ISOLATED)
        self.valence = topo.valence.astype(np.float64)

    def columns(self, S: np.ndarray) -> np.ndarray:
        """(n, 7, d): the data column [S(v), S(P1), ..., S(P6)] of every vertex."""
        n, d = S.shape
        cols = np.empty((n, 7, d))
        cols[:, 0] = S
        cols[self.reg, 1:] = S[self.rings]
        sums = np.zeros((n, d))
        np.add.at(sums, self.rows[self.other_entry], S[self.nbrs[self.other_entry]])
        mean = sums[self.other] / self.valence[self.other, None]
        cols[self.other, 1:] = mean[:, None, :]
        cols[self.isolated, 1:] = S[self.isolated, None, :]
        return cols

    def analysis(self, S: np.ndarray) -> np.ndarray:
        """(n, 7, d): all seven rows of W S."""
        return np.einsum("rj,njd->nrd", FILTERS, self.columns(S), optimize=True)  # optimize: BLAS, 10x faster

    def adjoint(self, alpha: np.ndarray) -> np.ndarray:
        """(n, d): Wᵀ alpha for (n, 7, d) coefficients."""
        n, _, d = alpha.shape
        cb = np.einsum("rj,nrd->njd", FILTERS[: alpha.shape[1]], alpha, optimize=True)
        out = cb[:, 0].copy()
        np.add.at(out, self.rings, cb[self.reg, 1:])
        share = cb[:, 1:].sum(axis=1)
        contrib = share[self.rows[self.other_entry]] / self.valence[self.rows[self.other_entry], None]
        np.add.at(out, self.nbrs[self.other_entry], contrib)
        out[self.isolated] += share[self.isolated]
        return out

    def high(self, S: np.ndarray) -> np.ndarray:
        """(n, 6, d): high-pass rows 1-6 only."""
        return self.analysis(S)[:, 1:]

    def high_adjoint(self, a: np.ndarray) -> np.ndarray:
        """(n, d): W_highᵀ a for (n, 6, d) coefficients."""
        full = np.zeros((a.shape[0], 7, a.shape[2]))
        full[:, 1:] = a
        return self.adjoint(full)


def odd_weights(odd_weight: float) -> np.ndarray:
    """(6, 1) row weights D of the regulariser's operator D W_high: 1 for the even rows 1-3,
    ``odd_weight`` for the odd (antisymmetric, first-difference) rows 4-6."""
    return np.array([1.0, 1.0, 1.0, odd_weight, odd_weight, odd_weight])[:, None]


def project(eta: np.ndarray, radius: float, group: str) -> np.ndarray:
    """Projection of (n, 6, d) coefficients onto the dual ball of the group norm."""
    if group == "none":
        return np.clip(eta, -radius, radius)
    if group == "coordinate":
        norm = np.sqrt(np.sum(eta * eta, axis=1, keepdims=True))
    elif group == "vertex":
        norm = np.sqrt(np.sum(eta * eta, axis=(1, 2), keepdims=True))
    else:
        raise ValueError(f"unknown group {group!r}")
    scale = np.where(norm > radius, radius / np.where(norm > 0, norm, 1.0), 1.0)
    return eta * scale


def shrink(eta: np.ndarray, radius: float, group: str) -> np.ndarray:
    """The group soft-threshold T(eta) = eta - project(eta)."""
    return eta - project(eta, radius, group)


def group_norm_sum(alpha: np.ndarray, group: str) -> float:
    """Σ over groups of ‖alpha_group‖₂ for (n, 6, d) coefficients."""
    if group == "none":
        return float(np.sum(np.abs(alpha)))
    if group == "coordinate":
        return float(np.sum(np.sqrt(np.sum(alpha * alpha, axis=1))))
    if group == "vertex":
        return float(np.sum(np.sqrt(np.sum(alpha * alpha, axis=(1, 2)))))
    raise ValueError(f"unknown group {group!r}")


def largest_eigenvalue(apply, x0: np.ndarray, steps: int) -> float:
    """The largest Ritz value of ``steps`` Lanczos steps on the symmetric PSD operator ``apply``
    ((n, c) -> (n, c), column by column), each column of ``x0`` a start of its own; the largest
    over the columns. A lower bound on the largest eigenvalue that converges much faster than
    the power iteration with as many products (``bench/results/opnorm.md``: within 0.7 % after
    15 steps on seven shared meshes, where 30 power steps were up to 13 % short). No
    reorthogonalisation: lost orthogonality duplicates converged Ritz values but does not lift
    the largest one above the spectrum; a column whose Krylov space closes (β = 0) goes on as 0."""
    x = unit_columns(x0)
    prev, beta = np.zeros_like(x), np.zeros(x.shape[1])
    w, tmp = np.empty_like(x), np.empty_like(x)  # four vectors, reused: no allocation per step
    alphas, betas = [], []
    for _ in range(steps):
        w[...] = apply(x)
        a = np.einsum("ij,ij->j", w, x)
        w -= np.multiply(a, x, out=tmp)
        w -= np.multiply(beta, prev, out=tmp)
        b = np.sqrt(np.einsum("ij,ij->j", w, w))
        alphas.append(a)
        betas.append(b)
        w /= np.where(b > 0, b, 1.0)
        prev, x, w, beta = x, w, prev, b
    return ritz_max(alphas, betas)


def unit_columns(x0: np.ndarray) -> np.ndarray:
    """The Lanczos starts: the columns of ``x0`` in float64, each of norm 1 (a zero one stays 0)."""
    x = np.asarray(x0, dtype=np.float64)
    norms = np.linalg.norm(x, axis=0)
    return x / np.where(norms > 0, norms, 1.0)


def ritz_max(alphas: list, betas: list) -> float:
    """The largest Ritz value of Lanczos recurrences run column by column: ``alphas[k]`` and
    ``betas[k]`` hold step k's α and β of every column; the largest over the columns of the top
    eigenvalue of each column's tridiagonal (0 after no step)."""
    if not alphas:
        return 0.0
    A, B = np.array(alphas), np.array(betas)[:-1]
    return float(max(np.linalg.eigvalsh(np.diag(A[:, c]) + np.diag(B[:, c], 1) + np.diag(B[:, c], -1))[-1]
                     for c in range(A.shape[1])))


def power_squarings(p: float) -> int | None:
    """k where ``p = 2**k`` (k ≥ 0): ``x**p`` is then k squarings of x, three products for the
    polish's default sharpness 8 instead of a ``pow`` per weight (on the host and in the device
    kernels alike, so that both round the same way); None for any other ``p``."""
    if p >= 1 and float(p).is_integer() and int(p) & (int(p) - 1) == 0:
        return int(p).bit_length() - 1
    return None


def huber_grad(x: np.ndarray, beta: float) -> np.ndarray:
    """Derivative of the Huber function: the clip to [-beta, beta]."""
    return np.clip(x, -beta, beta)


def energy_terms(S, S_noisy, topo: Topology, *, lam, nu, fidelity="l1+l2", group="coordinate", odd_weight,
                 ops: FrameOps | None = None) -> dict:
    """The three terms of E(S) in float64, on the coordinates as given: ``{"l1", "l2", "reg", "total"}``.
    ``ops``: the topology's :class:`FrameOps`, when the caller keeps one."""
    w1, lam_eff = fidelity_weights(fidelity, lam)
    check_choice(group, GROUPS, "group")
    D = odd_weights(check_odd_weight(odd_weight))
    S = np.asarray(S, dtype=np.float64)
    St = np.asarray(S_noisy, dtype=np.float64)
    if S.ndim == 1:
        S, St = S[:, None], St[:, None]
    r = S - St
    high = D * (ops or FrameOps(topo)).high(S)
    l1 = w1 * float(np.sum(np.abs(r)))
    l2 = 0.5 * lam_eff * float(np.sum(r * r))
    reg = float(nu) * group_norm_sum(high, group)
    return {"l1": l1, "l2": l2, "reg": reg, "total": l1 + l2 + reg}


def energy(S, S_noisy, faces, *, lam, nu, odd_weight, fidelity="l1+l2", group="coordinate", frame=None) -> float:
    """E(S) of eq. 6 (docs/design.md §2).

    ``wf.energy(S, S_noisy, faces, **result.model)`` evaluates the model that a
    :class:`~warpframe.DenoiseResult` came from, in the frame it was solved in; for a result
    without refine stages (``polish=0, displacement="free", unfold=False``) that is ``result.energy[-1]``.

    Parameters
    ----------
    S, S_noisy : (n,) or (n, d) float
        The candidate and the observed function.
    faces : (m, 3) int or Topology
    lam, nu : float
        Weights of the quadratic fidelity and of the frame regulariser.
    odd_weight : float in [0, 1]
        Weight ω of the odd high-pass rows (see the module docstring; 1 is the paper's model).
    fidelity : {"l1+l2", "l1", "l2"}
    group : {"coordinate", "vertex", "none"}
    frame : (centre, scale), optional
        Evaluate on ``(S − centre) / scale`` and ``(S_noisy − centre) / scale``: the normalised
        frame that λ and ν are defined in (``centre`` (d,) or per vertex (n, d), ``scale`` a
        number or per vertex (n, 1)). None: the coordinates as given.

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
    if frame is not None:
        centre, scale = frame
        centre = np.asarray(centre, dtype=np.float64)
        S, St = normalize(S, centre, scale), normalize(St, centre, scale)
    return energy_terms(S, St, topo, lam=lam, nu=nu, fidelity=fidelity, group=group, odd_weight=odd_weight)["total"]


def _diagonal(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Length of each row of the extents ``hi − lo``, without overflow or underflow near the
    float64 limits: where the plain norm is not finite or below 1e-150 (its squares overflow or
    underflow), the half extents are scaled by their largest entry first."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        diag = np.linalg.norm(hi - lo, axis=-1)
        half = 0.5 * hi - 0.5 * lo
        m = np.abs(half).max(axis=-1)
        redo = (~np.isfinite(diag) | (diag < 1e-150)) & (m > 0)
        if np.any(redo):
            diag[redo] = 2.0 * m[redo] * np.linalg.norm(half[redo] / m[redo, None], axis=-1)
    return diag


def bbox_normalization(vertices) -> tuple[np.ndarray, float]:
    """(centre (3,), diagonal): bounding-box centre and diagonal length of the vertices."""
    V = validate_vertices(vertices)
    lo, hi = V.min(axis=0).astype(np.float64), V.max(axis=0).astype(np.float64)
    diag = float(_diagonal(lo[None], hi[None])[0])
    if not diag > 0:
        diag = 1.0
    return 0.5 * lo + 0.5 * hi, diag


#: The surface frame's unit, in mean edge lengths of the input (docs/design.md §2): the geometric
#: mean of diagonal / mean edge length over the six models the defaults were fitted on
#: (bench/results/defaults.md; 54-135, geometric mean 77.5), so that they see nearly the frame
#: they were fitted in.
FRAME_EDGES = 80.0


def component_normalization(vertices, topo: Topology) -> tuple[np.ndarray, np.ndarray]:
    """(centres (n, 3), scales (n, 1)): each vertex gets the bounding-box centre of its own
    connected component, and as unit ``FRAME_EDGES`` mean edge lengths of that component
    (docs/design.md §2).

    λ weighs a squared displacement against the ℓ1 terms, so the unit fixes the balance
    between them; measured in edge lengths, it is the same on a coarse and a fine sampling of
    one surface with the same noise (in edge lengths). The energy
    separates over components, so solving every component in its own frame gives each exactly
    the result it would get alone: a stray far-away part, or points that no face references, do
    not change the result on the rest, and a small part is not treated as noise of a large one.
    An isolated vertex is its own frame (centre itself, scale 1); it does not move. A component
    whose edges all have length 0 takes its bounding-box diagonal (or 1) as unit.
    """
    V = np.asarray(validate_vertices(vertices), dtype=np.float64)
    ncomp, label = topo.components()
    if ncomp == 1:
        lo, hi = V.min(axis=0)[None], V.max(axis=0)[None]
    else:
        order = np.argsort(label, kind="stable")
        starts = np.flatnonzero(np.r_[True, np.diff(label[order]) != 0])
        lo = np.minimum.reduceat(V[order], starts, axis=0)
        hi = np.maximum.reduceat(V[order], starts, axis=0)
    diag = _diagonal(lo, hi)
    diag[~(diag > 0)] = 1.0
    unit = diag * (FRAME_EDGES * component_mean_edges(V, topo, label, diag))  # no overflow near 1e308
    unit = np.where(unit > 0, unit, diag)
    centre = 0.5 * lo + 0.5 * hi
    return np.take(centre, label, axis=0), np.take(unit, label)[:, None]  # np.take: rows faster than [label]


def component_mean_edges(V: np.ndarray, topo: Topology, label: np.ndarray, diag: np.ndarray) -> np.ndarray:
    """Per component of ``topo.components()`` (``label``), its mean edge length in units of
    ``diag`` (one per component: its diagonal keeps the lengths finite near the float64 limits,
    ones give the lengths themselves); 0 for a component without edges."""
    comp = label[topo.edges()[0]]
    scale = diag[0] if len(diag) == 1 else diag[comp]  # one component: one divisor, no gather
    length = np.sqrt(squared_edge_lengths(V, topo, scale))
    total = np.bincount(comp, weights=length, minlength=len(diag))
    count = np.bincount(comp, minlength=len(diag))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), 0.0)


def field_normalization(values, topo: Topology | None = None) -> tuple[np.ndarray, float]:
    """(midrange per column, range): a field's own midrange and its largest column range.

    With ``topo``, only vertices that some face references count (an isolated vertex keeps its
    value anyway); a field's values share one unit across components, so one frame serves all.
    """
    F = np.asarray(values, dtype=np.float64)
    if F.ndim == 1:
        F = F[:, None]
    if topo is not None and np.any(topo.valence > 0):
        F = F[topo.valence > 0]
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
