"""How noisy is a mesh? Noise levels estimated from the noisy input alone (docs/design.md §8).

The noise model is the one :func:`warpframe.add_mixed_noise` draws: every vertex moves by a
Gaussian displacement, of standard deviation ``sigma`` along the surface normal and
``tangential`` in each of the two tangent directions, except a fraction of outliers that move
by up to ``outlier_amplitude`` (uniform) instead. Levels are in mean edge lengths of the clean
surface.

Each level is a robust statistic of a local residual, scaled by its exact noise gain:

- **the Gaussian levels** come from the bi-Laplacian ``(I − P)² x`` of the positions (P the
  mean of the neighbours), split along and across the normal: a surface that is smooth at the
  scale of two rings contributes little to it, while independent noise passes with the gain
  ``‖row_i (I − P)²‖``, known per vertex. The scale is the median absolute value over 0.6745
  (Donoho and Johnstone's robust scale), which a minority of outliers and of crease vertices
  does not move much.
- **the outliers** come from each vertex's height above the median of its neighbours along the
  normal, a residual that an outlier among the neighbours barely moves; a two-component
  mixture (Gaussian core, uniform outliers) fitted by EM gives their fraction and amplitude.
  Only outliers beyond about three Gaussian levels are distinguishable from the Gaussian noise
  at all; sharp creases of a clean CAD model count as outliers (their vertices stand out of
  their rings the same way).

On a clean surface the estimates are not zero: the part of the shape that varies on the scale
of an edge (the detail of a coarse mesh, the irregularity of its sampling) reads as noise. The
measured floor and the accuracy on synthetic noise are in ``bench/results/estimate.md``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import scipy.sparse as sp

from .metrics import face_normals, mean_edge_length, vertex_normals
from .model import component_normalization, normalize
from .normal_filter import sampled_face_pairs
from .refine import umbrella
from .topology import HOST_BLOCK, Topology, build_topology, squared_edge_lengths, validate_faces, validate_vertices

#: Median absolute value of a standard normal variable.
MAD_NORMAL = 0.6744897501960817
#: Smoothing steps ``x ← (x + P x)/2`` before the normals that split the residuals are taken.
NORMAL_SMOOTHING = 3
#: EM iterations of the outlier mixture.
EM_ITERS = 100
#: ... stopped earlier once no parameter of the mixture moves by more than this, relatively
EM_TOL = 1e-10
#: ... and fitted to at most this many vertices (an evenly strided sample of a larger mesh)
EM_SAMPLE = 200_000
#: Levels below this (edge lengths) are rounding, not noise: no tangential share is read from them.
TINY_LEVEL = 1e-6
#: Values of white noise sampled for :func:`rough_correlation` (the guard's reference)
ROUGH_SAMPLES = 1 << 20
#: :func:`crease_share`: the share of the angles between edge-adjacent face normals held by
#: their largest ``CREASE_TOP`` fraction, over the pairs of at most ``CREASE_SAMPLE`` faces (above
#: every training model's 21k faces: the fit saw every pair)
CREASE_TOP = 0.05
CREASE_SAMPLE = 50_000
#: A component of a surface needs this many vertices off its open boundaries for the automatic
#: parameters to read it, or at least :data:`SMALL_COMPONENT` vertices in all: where they choose
#: λ or ν, a smaller one keeps its positions and the estimate, the whiteness guard and the solve
#: see only the others (:func:`readable_part`, ``Denoiser.denoise``), so a mesh with none larger
#: comes back as it was. Such a component is only a few edges across, and every vertex of it is
#: as much shape as noise: the fixed defaults, in edge lengths, shrink a clean 8-vertex cube to a
#: third of its size, and the estimate reads the bend of a clean 26-vertex cube or 32-vertex torus
#: as noise (21 and 10 dB). From about 40 up it keeps a clean closed mesh (a 42-vertex sphere at
#: 64 dB, a 50-vertex torus at 49, a 56-vertex box at 55), where the fixed defaults still shrink
#: it (docs/design.md §8). The estimate itself needs this many vertices off the open boundaries in
#: the part it reads (:func:`automatic_estimate`); a long strip, all rim, takes the fixed defaults.
AUTO_MIN_INTERIOR = 40
#: A component of this many vertices is not small, however few lie off its rims (a long strip).
SMALL_COMPONENT = 100
#: The same for functions on meshes (:func:`automatic_field_estimate`), kept where it was:
#: :data:`FIELD_RULE` was fitted on meshes of 10k vertices, and it is not held to the input on
#: coarse ones (the Ω1 function on a 162-vertex sphere under σ = 0.02 of its range: 22.2 dB in,
#: 6.0 out, the fixed defaults 16.8), so it is not taken to smaller meshes.
FIELD_MIN_INTERIOR = 100


@dataclass(frozen=True)
class NoiseEstimate:
    """Noise levels of a mesh, in mean edge lengths of the clean surface (:func:`estimate_noise`).

    Attributes
    ----------
    sigma : float
        Gaussian standard deviation along the normal.
    tangential : float
        Gaussian standard deviation in each tangent direction.
    outlier_ratio : float
        Fraction of the vertices that are outliers beyond the Gaussian noise.
    outlier_amplitude : float
        Half-width of the outliers' (uniform) displacements along the normal.
    edge_length : float
        The clean surface's mean edge length, in model units (the noisy mean edge length with
        the noise's share taken out; of the component of the median vertex, when there are
        several: each component is measured in its own edge lengths).
    isolated_outliers : float
        Fraction of the vertices (those some face references) that are outliers with no outlier
        among their neighbours: impulses, not the lines of vertices that stand out along a sharp
        crease.
    outlier_tangent : float
        Median over those isolated outliers of the ratio of their offset across the normal to
        their height along it (0 when there are none): 0.11–0.31 for outliers along the normals
        and 0.57–1.01 for outliers in every direction on the training split of
        ``bench/auto_params.py``; 0.09–0.39 and 0.53–1.20 over the 12 shared clean models
        (``bench/results/estimate.md``).
    """

    sigma: float
    tangential: float
    outlier_ratio: float
    outlier_amplitude: float
    edge_length: float
    isolated_outliers: float = 0.0
    outlier_tangent: float = 0.0

    @property
    def tangential_share(self) -> float:
        """The tangential part of the Gaussian noise's energy, in [0, 1]: 0 for noise along the
        normals only, 2/3 for isotropic noise."""
        t2, n2 = 2.0 * self.tangential**2, self.sigma**2
        return float(t2 / (t2 + n2)) if t2 + n2 > TINY_LEVEL**2 else 0.0

    def as_dict(self) -> dict:
        return {**asdict(self), "tangential_share": self.tangential_share}

    @classmethod
    def from_dict(cls, d: dict) -> "NoiseEstimate":
        """The estimate of an :meth:`as_dict` record (derived and unknown keys ignored)."""
        return cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})


def estimate_noise(vertices, faces=None, *, topology: Topology | None = None) -> NoiseEstimate:
    """Estimate the noise of a mesh from its noisy vertex positions alone.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
        Triangles (or give ``topology``).
    topology : Topology, optional
        The mesh's tables, when already built.

    Returns
    -------
    NoiseEstimate

    Examples
    --------
    >>> noisy = wf.add_mixed_noise(V, F, impulse_ratio=0.0, sigma=0.1, amplitude=0.0, seed=0)[0]
    >>> wf.estimate_noise(noisy, F).sigma  # about 0.1
    """
    V0 = validate_vertices(vertices)
    topo = _topology(V0, faces, topology)
    return _estimate(V0, topo, component_normalization(V0, topo))


def _estimate(V0: np.ndarray, topo: Topology, frame: tuple[np.ndarray, np.ndarray]) -> NoiseEstimate:
    """:func:`estimate_noise` of validated vertices, given their ``component_normalization``."""
    # every level is in edge lengths: each component in the solver's own frame of it (any scale)
    centre, unit = frame
    V = normalize(V0, centre, unit)
    active = topo.valence > 0
    if not np.any(active):
        raise ValueError("The mesh has no edges: noise levels cannot be estimated on isolated vertices.")
    P = umbrella(topo)
    N = _smoothed_normals(V, topo, P)
    h_noisy = mean_edge_length(V, topo)
    if not (np.isfinite(h_noisy) and h_noisy > 0):
        raise ValueError("Every edge of the mesh has length 0: noise levels cannot be estimated.")
    level_rows = _level_rows(active)
    L2, gain = _bilaplacian(topo, P, level_rows)
    heights = _ring_median_heights(V, N, topo, h_noisy)
    sigma0 = _gaussian_levels(V, N, L2, gain, level_rows, h_noisy)[0]
    ratio, amplitude, outlier = _outlier_mixture(heights, active, sigma0)
    # the Gaussian levels of the input with its outliers moved onto their rings' median heights
    inliers = V - (np.where(outlier, heights, 0.0) * h_noisy)[:, None] * N
    sq = squared_edge_lengths(inliers, topo)
    h_inliers = float(np.mean(np.sqrt(sq)))  # mean_edge_length(inliers, topo), from the squares kept for h
    sigma, tangential = _gaussian_levels(inliers, N, L2, gain, level_rows, h_inliers)
    h = _clean_edge_length(h_inliers, float(np.mean(sq)), sigma, tangential)
    scale = h_inliers / h  # the levels above are in noisy mean edge lengths
    isolated, tangent = _isolated_outliers(V, N, P, topo, heights, outlier, h_noisy)
    return NoiseEstimate(sigma=float(sigma * scale), tangential=float(tangential * scale),
                         outlier_ratio=float(ratio), outlier_amplitude=float(amplitude * h_noisy / h),
                         edge_length=float(h * np.quantile(unit[active], 0.5, method="lower")),
                         isolated_outliers=isolated, outlier_tangent=tangent)


def _topology(V: np.ndarray, faces, topology: Topology | None, caller: str = "estimate_noise",
              name: str = "vertices") -> Topology:
    if topology is not None:
        if faces is not None:
            raise TypeError(f"{caller} takes 'faces' or 'topology', not both.")
        if not isinstance(topology, Topology):
            raise TypeError(f"Expected a warpframe Topology for 'topology', but got {type(topology).__name__}.")
        if topology.n_vertices != len(V):
            raise ValueError(f"'{name}' has {len(V)} rows, but the topology has {topology.n_vertices} vertices.")
        return topology
    if faces is None:
        raise TypeError(f"{caller} needs 'faces' or 'topology'.")
    return build_topology(validate_faces(faces, len(V)), len(V))


def _smoothed_normals(V: np.ndarray, topo: Topology, P: sp.csr_matrix) -> np.ndarray:
    """Vertex normals of the positions after a few half-steps towards the neighbours' mean,
    which the noise turns far less than those of the input."""
    X = V
    for _ in range(NORMAL_SMOOTHING):
        X = 0.5 * (X + P @ X)
    return vertex_normals(X, topo.faces)


def _robust_scale(z: np.ndarray) -> float:
    return float(np.median(np.abs(z)) / MAD_NORMAL) if z.size else 0.0


def _level_rows(active: np.ndarray) -> np.ndarray:
    """The vertices whose bi-Laplacian residuals give the Gaussian levels: every ``active``
    one, or above ``EM_SAMPLE`` of them an evenly strided sample (the EM's stride), so that the
    cost of the levels stops growing with the mesh. No model of the training or quality
    matrices reaches that size, so the fitted rules saw the levels of every vertex."""
    rows = np.flatnonzero(active)
    return rows[:: -(-rows.size // EM_SAMPLE)] if rows.size > EM_SAMPLE else rows


def _bilaplacian(topo: Topology, P: sp.csr_matrix, rows: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """The ``rows`` of (I − P)², and the noise gain ‖row_i (I − P)²‖ of each."""
    n = topo.n_vertices
    L = sp.identity(n, format="csr") - P
    L2 = (L[rows] @ L).tocsr()
    sq, counts = L2.data * L2.data, np.diff(L2.indptr)
    if L2.shape[0] and np.all(counts > 0):  # every row holds its diagonal: sums of runs of the CSR data
        norms = np.add.reduceat(sq, L2.indptr[:-1])  # (an elementwise product took 1.5 s at 2.77M)
    else:
        norms = np.bincount(np.repeat(np.arange(L2.shape[0]), counts), weights=sq, minlength=L2.shape[0])
    return L2, np.sqrt(norms)


def _gaussian_levels(V, N, L2: sp.csr_matrix, gain: np.ndarray, rows: np.ndarray,
                     edge: float) -> tuple[float, float]:
    """(along the normal, per tangent direction) of the bi-Laplacian residual at ``rows``
    (``L2``'s rows: :func:`_bilaplacian`), each over its per-vertex noise gain, in units of
    ``edge`` (V's mean edge length)."""
    R = (L2 @ V) / edge
    n = N[rows]
    along = np.einsum("ij,ij->i", R, n)
    across = np.linalg.norm(R - along[:, None] * n, axis=1)
    # |across| of 2-D Gaussian noise with deviation t per axis is Rayleigh: median t·√(2 ln 2)
    return _robust_scale(along / gain), float(np.median(across / gain) / np.sqrt(2.0 * np.log(2.0)))


def _ring_median_heights(V, N, topo: Topology, unit: float) -> np.ndarray:
    """Each vertex's height along its normal above the median of its neighbours' heights, in
    units of ``unit`` (0 for an isolated vertex)."""
    deg, off = topo.valence, topo.offsets
    own = np.einsum("ij,ij->i", V, N)  # v·n_v, so that h_vk = v·n_v − k·n_v without gathering v
    # k·n_v coordinate by coordinate (1-D gathers instead of row gathers and einsum), the rows of
    # HOST_BLOCK / 8 vertices at a time; each row's normal and own height repeated over its entries
    X, U = np.ascontiguousarray(V.T), np.ascontiguousarray(N.T)
    h = np.empty(topo.n_entries)
    step = max(HOST_BLOCK // 8, 1)  # vertices per block
    for v0 in range(0, topo.n_vertices, step):
        v1 = min(v0 + step, topo.n_vertices)
        rows, k, entries = slice(v0, v1), deg[v0:v1], slice(off[v0], off[v1])
        out, nbrs = h[entries], topo.neighbors[entries]
        np.multiply(X[0][nbrs], np.repeat(U[0][rows], k), out=out)
        for j in (1, 2):
            out += X[j][nbrs] * np.repeat(U[j][rows], k)
        np.subtract(np.repeat(own[rows], k), out, out=out)
        out /= unit
    return _row_medians(h, off)


def _row_medians(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The median of each CSR row of ``values`` (0 for an empty row), one sort of a
    (rows, valence) block per distinct valence and ``HOST_BLOCK`` rows instead of a sort of all
    entries."""
    off = offsets.astype(np.int64)
    k = np.diff(off)
    out = np.zeros(len(k))
    for deg in np.unique(k[k > 0]):
        rows = np.flatnonzero(k == deg)
        for lo in range(0, rows.size, HOST_BLOCK):
            v = rows[lo : lo + HOST_BLOCK]
            block = np.sort(values[off[v][:, None] + np.arange(deg)], axis=1)
            out[v] = 0.5 * (block[:, (deg - 1) // 2] + block[:, deg // 2])
    return out


def _outlier_mixture(heights: np.ndarray, active: np.ndarray, sigma0: float) -> tuple[float, float, np.ndarray]:
    """(fraction, half-width, mask) of the outliers of a Gaussian + uniform mixture fitted by EM
    to the ``active`` vertices' heights, started from the Gaussian level ``sigma0``; the mask
    flags the vertices more likely outliers than not. Above ``EM_SAMPLE`` vertices the mixture
    is fitted to an evenly strided sample of them (the mask still covers every vertex), so that
    its cost stops growing with the mesh."""
    z = heights[active]
    fit = z[:: -(-z.size // EM_SAMPLE)] if z.size > EM_SAMPLE else z
    s = max(sigma0, _robust_scale(z), 1e-12)
    p = 0.05
    a = max(float(np.quantile(np.abs(z), 0.999)), 4.0 * s)
    w = np.zeros_like(fit)
    z2 = fit * fit
    inside, total, count = np.abs(fit), float(np.sum(z2)), float(fit.size)
    params = (p, s, a)
    for _ in range(EM_ITERS):
        params = (p, s, a)
        w = _responsibilities(inside, z2, *params)
        ws, wz = float(np.sum(w)), float(w @ z2)
        p = ws / count
        s = max(float(np.sqrt(max(total - wz, 0.0) / max(count - ws, 1e-12))), 1e-12)
        if ws >= 1.0:
            a = max(float(np.sqrt(3.0 * wz / ws)), 3.0 * s)
        if all(abs(x - y) <= EM_TOL * abs(y) for x, y in zip((p, s, a), params)):
            break
    mask = np.zeros(len(heights), dtype=bool)
    if p * z.size < 1.0:
        return 0.0, 0.0, mask
    if fit is not z:  # the last E-step again, over every vertex
        w = _responsibilities(np.abs(z), z * z, *params)
    mask[np.flatnonzero(active)[w > 0.5]] = True
    return p, a, mask


def _responsibilities(inside: np.ndarray, z2: np.ndarray, p: float, s: float, a: float) -> np.ndarray:
    """The E-step: each height's probability of being an outlier (uniform on ±a, weight p)
    rather than Gaussian (deviation s)."""
    core = np.exp(z2 * (-0.5 / (s * s)))
    core *= (1.0 - p) / (s * np.sqrt(2.0 * np.pi))
    wide = p / (2.0 * a)
    return np.where(inside <= a, wide / np.maximum(core + wide, 1e-300), 0.0)


def _alone(topo: Topology, flagged: np.ndarray) -> np.ndarray:
    """(n,) bool: the vertices of the mask ``flagged`` that have no flagged neighbour."""
    flagged_nbrs = np.bincount(topo.row_of_entries(), weights=flagged[topo.neighbors.astype(np.int64)],
                               minlength=topo.n_vertices)
    return flagged & (flagged_nbrs == 0)


def _isolated_outliers(V, N, P: sp.csr_matrix, topo: Topology, heights: np.ndarray, outlier: np.ndarray,
                       unit: float) -> tuple[float, float]:
    """(fraction of the active vertices, median tangent-to-normal offset ratio) of the outliers that
    have no outlier among their neighbours. The offset is the vertex's from its neighbours'
    mean, split by the smoothed normal; the height is its ring-median height."""
    isolated = _alone(topo, outlier)
    if not np.any(isolated):
        return 0.0, 0.0
    D = (V[isolated] - P[isolated] @ V) / unit
    n = N[isolated]
    across = np.linalg.norm(D - np.einsum("ij,ij->i", D, n)[:, None] * n, axis=1)
    ratio = across / np.maximum(np.abs(heights[isolated]), TINY_LEVEL)
    return float(np.count_nonzero(isolated) / np.count_nonzero(topo.valence > 0)), float(np.median(ratio))


def _clean_edge_length(h: float, mean_sq: float, sigma: float, tangential: float) -> float:
    """The mean edge length without the noise, from the noisy mean edge length ``h`` and mean
    squared edge length ``mean_sq``: noise of deviations (σ, t, t) per vertex adds
    ``2(σ² + 2t²)`` noisy-edge-lengths² to each squared edge length on average."""
    added = 2.0 * (sigma**2 + 2.0 * tangential**2) * h * h
    return h * float(np.sqrt(max(1.0 - added / mean_sq, 0.25)))


# --------------------------------------------------------------------------- functions on meshes


@dataclass(frozen=True)
class FieldNoiseEstimate:
    """Noise levels of a function on a mesh, in the function's own units
    (:func:`estimate_field_noise`).

    Attributes
    ----------
    sigma : float
        Gaussian standard deviation, the root mean square over the columns of each column's
        (a constant column does not count).
    outlier_ratio : float
        Fraction of the values (vertices × columns) that are outliers beyond the Gaussian noise.
    outlier_amplitude : float
        Half-width of the outliers' (uniform) deviations from their neighbours' median.
    scale : float
        The largest column range of the values at the vertices some face references.
    isolated_outliers : float
        Fraction of the values that are outliers with no outlier among their neighbours (in
        their column): impulses, not the lines of values that stand out along a jump of a
        piecewise-constant function: under Gaussian noise alone 0–0.004 on
        ``bench/field_params.py``'s cases, where the outlier ratio reads up to 0.036; with
        impulses 0.008–0.057 on its report split.
    isolated_count : int
        How many values that fraction is: on a coarse mesh a few values along a jump stand
        alone (up to 13 of a 642-vertex sphere's), as many as impulses at 1 or 2 % there.
    """

    sigma: float
    outlier_ratio: float
    outlier_amplitude: float
    scale: float
    isolated_outliers: float = 0.0
    isolated_count: int = 0

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FieldNoiseEstimate":
        """The estimate of an :meth:`as_dict` record (unknown keys ignored)."""
        return cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})


def estimate_field_noise(values, faces=None, *, topology: Topology | None = None) -> FieldNoiseEstimate:
    """Estimate the noise of a function on a mesh from its noisy values alone.

    The same statistics as :func:`estimate_noise`, on the values instead of the heights along
    the normals: each value's deviation from its neighbours' median, fitted by a Gaussian +
    uniform mixture, gives the outliers; the bi-Laplacian residual of the values with their
    outliers replaced by that median, over its per-vertex noise gain, gives the Gaussian level
    by its median absolute deviation (Donoho–Johnstone's estimate, on the mesh).

    Parameters
    ----------
    values : (n,) or (n, d) float
    faces : (m, 3) int
        Triangles (or give ``topology``).
    topology : Topology, optional

    Examples
    --------
    >>> f = np.sin(3 * V[:, 0]) + 0.05 * np.random.default_rng(0).standard_normal(len(V))
    >>> wf.estimate_field_noise(f, F).sigma  # about 0.05
    """
    X = validate_vertices(values, name="values", ncols=None)
    X = X[:, None] if X.ndim == 1 else X
    topo = _topology(X, faces, topology, "estimate_field_noise", "values")
    return _field_estimate(np.asarray(X, dtype=np.float64), topo)


def _field_estimate(X: np.ndarray, topo: Topology) -> FieldNoiseEstimate:
    active = topo.valence > 0
    if not np.any(active):
        raise ValueError("The mesh has no edges: noise levels cannot be estimated on isolated vertices.")
    scale = float(np.max(np.ptp(X[active], axis=0)))
    if not (np.isfinite(scale) and scale > 0):
        return FieldNoiseEstimate(sigma=0.0, outlier_ratio=0.0, outlier_amplitude=0.0, scale=0.0)
    Z = X / scale  # any value scale, with no overflow in the squares
    P = umbrella(topo)
    L2, gain = _bilaplacian(topo, P, _level_rows(active))
    rows, nbrs = topo.row_of_entries(), topo.neighbors.astype(np.int64)
    # a constant column (a zero component, a flat channel) has nothing to estimate, and its
    # exact zeros would narrow the pooled mixture: it stays out
    Z = Z[:, np.ptp(Z[active], axis=0) > 0]
    levels = np.array([_robust_scale((L2 @ Z[:, c]) / gain) for c in range(Z.shape[1])])
    unit = np.where(levels > TINY_LEVEL, levels, TINY_LEVEL)  # each column's deviations in its own level
    d = Z.shape[1]
    dev = np.stack([_row_medians(Z[rows, c] - Z[nbrs, c], topo.offsets) for c in range(d)], axis=1)
    heights = (dev / unit).T.ravel()
    ratio, amplitude, outlier = _outlier_mixture(heights, np.tile(active, d), 1.0)
    flagged = outlier.reshape(d, -1).T
    inliers = Z - np.where(flagged, dev, 0.0)
    sigma = np.array([_robust_scale((L2 @ inliers[:, c]) / gain) for c in range(d)])
    amp = amplitude * float(np.sqrt(np.mean(unit**2)))
    alone = sum(np.count_nonzero(_alone(topo, flagged[:, c])) for c in range(d))
    return FieldNoiseEstimate(sigma=float(np.sqrt(np.mean(sigma**2)) * scale), outlier_ratio=float(ratio),
                              outlier_amplitude=float(amp * scale), scale=scale,
                              isolated_outliers=float(alone / (np.count_nonzero(active) * d)),
                              isolated_count=int(alone))


# --------------------------------------------------------------------------- automatic parameters


@dataclass(frozen=True)
class AutoRule:
    """How the surface model's parameters follow the noise estimate (docs/design.md §8).

    With ``s`` the estimated Gaussian level along the normal (edge lengths, at least
    ``sigma_floor``) times the user's ``strength``:

    - with outliers (an estimated outlier ratio above ``outlier_ratio``): ``λ = lam_outliers``
      and ``ν = nu_outliers``: a small λ leaves the outliers to the ℓ1 fidelity;
    - without: ``log10 λ = lam_log10_at_unit + lam_slope · log10 s``, within ``lam_range`` (the
      weaker the noise, the more the quadratic fidelity holds the result to the input), and
      ``ν = nu_inliers``;
    - 8 polish steps from ``s ≥ full_polish_sigma``, 2 from ``s ≥ light_polish_sigma``, else none;
    - ``displacement = "free"`` when the tangential share reaches ``free_share`` and the
      tangential level ``free_tangential`` (noise in every direction, stronger than the
      irregularity of a clean mesh's sampling, which reads up to 0.17), or when at least a
      fraction ``free_isolated`` of the vertices are isolated outliers whose offsets across the
      normal reach ``free_outlier_tangent`` times their heights (impulses in every direction,
      which leave a tangential error that moving along the normals cannot undo); else ``"normal"``;
    - ``normal_filter_iterations`` of bilateral normal filtering after the other stages
      (:func:`warpframe.refine.filter_normals`) from ``s ≥ normal_filter_sigma`` or with
      outliers, else none: below that level what is left of the noise is finer than the detail
      that the filter would round; ``crease_iterations`` instead where the solve's result
      holds its bending in creases (:func:`crease_share` at least ``crease_share``: a piecewise
      flat part, whose flat faces more iterations make flatter without rounding its creases)
      and ``s ≥ crease_sigma``.

    The **whiteness guard** (:meth:`guard_strengths` and :meth:`keep_threshold`, applied by the
    Denoiser when the user leaves ``strength`` unset): what a denoiser removes from white noise
    is white, so a removed part whose neighbours agree with it (:func:`residual_correlation`
    above ``max_residual_correlation`` at strength 1) is the surface's own detail taken for
    noise. The solve is then repeated at half the strength, at most ``guard_halvings`` times,
    until the part removed is mostly the noise's roughest: its correlation at most
    ``settle_fraction`` times that of a high-pass of white noise on the same mesh
    (:func:`rough_correlation`, about −0.24); with outliers, until it is at most
    ``max_residual_correlation`` again (:meth:`keep_threshold` says why).

    The constants are fitted by ``bench/auto_params.py`` on a training split of models, seeds
    and noise families, and reported on the rest (``bench/results/auto_params.md``); the guard's
    two thresholds by ``bench/whiteness.py`` (``bench/results/whiteness.md``); the normal
    filtering's level and iterations, and its iterations on creased results, on the same
    training split with the other choices fixed, by ``bench/normal_stage.py``
    (``bench/results/normal_stage.md``).
    """

    lam_log10_at_unit: float
    lam_slope: float
    outlier_ratio: float
    lam_outliers: float
    nu_inliers: float
    nu_outliers: float
    light_polish_sigma: float
    full_polish_sigma: float
    free_share: float
    free_tangential: float
    free_isolated: float = 1.0
    free_outlier_tangent: float = np.inf
    max_residual_correlation: float = np.inf
    settle_fraction: float = 0.0
    guard_halvings: int = 6
    sigma_floor: float = 0.02
    light_sigma: float = 0.0
    lam_range: tuple = (10.0, 1e5)
    normal_filter_sigma: float = np.inf
    normal_filter_iterations: int = 0
    crease_share: float = np.inf
    crease_iterations: int = 0
    crease_sigma: float = 0.0

    def parameters(self, estimate: NoiseEstimate, strength: float = 1.0) -> dict:
        """The keywords ``lam``, ``nu``, ``polish``, ``displacement`` and ``normal_filter`` for
        ``estimate``; ``strength`` > 1 treats the noise as that much stronger (smoother
        results), < 1 weaker. ``normal_filter`` is the level rule's choice, before the solve:
        the Denoiser refines it once the result is known (:meth:`normal_filter_iterations_for`)."""
        e = {k: np.asarray(v) for k, v in estimate.as_dict().items()}
        lam, nu, polish, free = self.choices(e, strength)
        return {"lam": float(lam), "nu": float(nu), "polish": int(polish), "displacement": "free" if free else "normal",
                "normal_filter": int(self.normal_filtering(e, strength))}

    def normal_filtering(self, e: dict, strength: float = 1.0) -> np.ndarray:
        """The iterations of normal filtering for the arrays of estimates ``e``, element by
        element (as :meth:`choices`)."""
        s = self.level(e["sigma"], strength)
        on = (s >= self.normal_filter_sigma) | self.has_outliers(e["outlier_ratio"])
        return np.where(on, self.normal_filter_iterations, 0)

    def level(self, sigma, strength: float = 1.0):
        """``s``, the level the rule reads: the estimated Gaussian level (edge lengths, at least
        ``sigma_floor``) times the strength; element by element."""
        return np.maximum(sigma, self.sigma_floor) * strength

    def normal_filter_iterations_for(self, iterations, share, level):
        """The normal filtering's iterations once the solve's result is known: ``iterations``
        (:meth:`normal_filtering`'s choice), or ``crease_iterations`` where it filters at all, the
        result's :func:`crease_share` reaches ``crease_share`` and the level :meth:`level` reaches
        ``crease_sigma`` (below it the guard has weakened the solve to keep a light noise's
        detail, which more iterations would round); element by element."""
        iterations = np.asarray(iterations)
        creased = (iterations > 0) & (np.asarray(share) >= self.crease_share) & (np.asarray(level) >= self.crease_sigma)
        return np.where(creased, self.crease_iterations, iterations)

    def choices(self, e: dict, strength: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(λ, ν, polish, free displacement?) for the arrays of estimates ``e`` (the keys of
        :meth:`NoiseEstimate.as_dict`), element by element: the rule, written once for one
        estimate and for the fit's many (``bench/auto_params.py``)."""
        s = self.level(e["sigma"], strength)
        outliers = self.has_outliers(e["outlier_ratio"])
        lam = np.where(outliers, self.lam_outliers / strength,
                       10.0 ** (self.lam_log10_at_unit + self.lam_slope * np.log10(s)))
        nu = np.where(outliers, self.nu_outliers, self.nu_inliers)
        polish = np.where(s >= self.full_polish_sigma, 8, np.where(s >= self.light_polish_sigma, 2, 0))
        gaussian = (e["tangential_share"] >= self.free_share) & (e["tangential"] >= self.free_tangential)
        impulses = (e["isolated_outliers"] >= self.free_isolated) & (e["outlier_tangent"] >= self.free_outlier_tangent)
        free = gaussian | impulses
        return np.clip(lam, *self.lam_range), nu, polish, free

    def guard_strengths(self, strength: float = 1.0) -> list[float]:
        """The strengths the whiteness guard tries, in order, starting from ``strength``."""
        return [strength / 2.0**k for k in range(self.guard_halvings + 1)]

    def has_outliers(self, outlier_ratio):
        """Whether an estimated outlier ratio takes the rule's outlier branch (element by element)."""
        return np.asarray(outlier_ratio) > self.outlier_ratio

    def light(self, estimate: NoiseEstimate, displacement: str | None = None) -> bool:
        """Whether ``estimate`` is light noise for the guard (:meth:`keep_threshold`): σ̂ below
        ``light_sigma``, no outliers, and the normal displacement, ``displacement`` where given,
        else the rule's choice (no tangential noise for the solve to repair, which the guard's
        heights do not see and its halvings would take back)."""
        if displacement is None:
            e = {k: np.asarray(v) for k, v in estimate.as_dict().items()}
            displacement = "free" if self.choices(e)[3] else "normal"
        return bool(estimate.sigma < self.light_sigma and not self.has_outliers(estimate.outlier_ratio)
                    and displacement == "normal")

    def keep_threshold(self, tried: int, outliers: bool, rough, light: bool = False) -> float:
        """The residual correlation at or below which the guard keeps its solve number ``tried``
        (0: the first, at the starting strength): ``max_residual_correlation`` for the first,
        then ``settle_fraction`` times ``rough()`` (the mesh's :func:`rough_correlation`, asked
        for only here, so that a caller can compute it on demand) — or, with ``outliers`` (the
        estimate takes the outlier branch), ``max_residual_correlation`` again. The part removed
        from an input with outliers holds them, isolated spikes that no neighbour shares, and
        they pull its correlation towards 0 whatever else went with them: the settling level is
        out of reach there, and each halving doubles λ, which lets the outliers back.

        On ``light`` noise (:meth:`light`) the first solve too must reach the settling level:
        there the estimate reads the mesh's own fine detail as noise, and a first solve that
        removes that detail can still look white (bench/results/light_noise.md)."""
        if outliers or (tried == 0 and not light):
            return self.max_residual_correlation
        return self.settle_fraction * rough()


def residual_correlation(noisy, denoised, topology: Topology, *, frame=None) -> float:
    """How much the part a denoiser removed agrees with itself across edges, along the surface:
    ``Σ hᵢ (P h)ᵢ / Σ hᵢ²`` with ``h`` the heights of ``noisy − denoised`` along the vertex
    normals of ``denoised``, P the mean over each vertex's neighbours, and h in each component's
    own edge lengths (so that no component outweighs another by its size). Detail is a
    displacement across the surface; a move along it (the "free" displacement evening the
    sampling) removes none, and is left out. About 0 for white noise removed, down to
    :func:`rough_correlation` (about −0.24) when only its roughest part was removed, positive
    when structure that spans several vertices went with it (0 for h = 0). ``frame``:
    ``component_normalization(noisy, topology)``, when the caller has it already."""
    noisy = np.asarray(noisy, dtype=np.float64)
    denoised = np.asarray(denoised, dtype=np.float64)
    h = np.einsum("ij,ij->i", noisy - denoised, vertex_normals(denoised, topology.faces))
    h = h / (component_normalization(noisy, topology) if frame is None else frame)[1][:, 0]
    return _self_correlation(h, umbrella(topology))


def crease_share(vertices, topology: Topology) -> float:
    """How much of a surface's bending its creases hold: of the angles between the normals of
    faces that share an edge, the share of their sum held by the largest ``CREASE_TOP`` of
    them (0 without a pair that bends). About 0.05 on an evenly bent surface (a sphere), where
    every edge bends alike; on the denoised training cells (``bench/results/normal_stage.json``)
    0.19-0.38 on the organic models, whose bending follows their detail, and 0.36-0.68 on the
    machined parts, where a few edges along their creases hold most of it; 1 on a clean box.
    Read off a denoiser's result, where the noise no longer spreads the bending; from an evenly
    strided sample of at most ``CREASE_SAMPLE`` faces of a larger mesh and their neighbours
    (:func:`~warpframe.normal_filter.sampled_face_pairs`: a pair of two sampled faces counts from
    both sides, which rounds the count of the largest differently only on a mesh of a few
    dozen pairs). The automatic normal filtering's choice of iterations
    (:meth:`AutoRule.normal_filter_iterations_for`)."""
    pairs = sampled_face_pairs(topology, CREASE_SAMPLE)
    # each face's normal once (a face is in up to six pairs of a sample), both ends in one call
    faces, which = np.unique(pairs.reshape(-1), return_inverse=True)
    N = face_normals(np.asarray(vertices, dtype=np.float64), topology.faces[faces])
    a, b = N[which[0::2]], N[which[1::2]]
    defined = np.any(a != 0, axis=1) & np.any(b != 0, axis=1)  # no zero-area face
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", a[defined], b[defined]), -1.0, 1.0))
    total = float(np.sum(angle))
    if not total > 0:
        return 0.0
    top = max(int(np.ceil(CREASE_TOP * angle.size)), 1)
    return float(np.sum(np.partition(angle, angle.size - top)[angle.size - top :]) / total)


def rough_correlation(topology: Topology) -> float:
    """The :func:`residual_correlation` of the roughest part of white noise on this mesh: of
    ``z − P z`` for white ``z`` over the vertices that have neighbours (about −0.24 at valence 6,
    lower where valences are low). The guard's reference for a removed part that is noise.
    Estimated from a fixed-seed sample of about ``ROUGH_SAMPLES`` values (4 to 256 fields): its
    sampling error is about 0.0003 from a few thousand vertices up, 0.0015 at 162."""
    active = np.flatnonzero(topology.valence > 0)
    if active.size == 0:
        return 0.0
    P = umbrella(topology)[active][:, active]  # the neighbours of a vertex that has some have some
    z = np.random.default_rng(0).standard_normal((active.size, int(np.clip(-(-ROUGH_SAMPLES // active.size), 4, 256))))
    return _self_correlation(z - P @ z, P)


def _self_correlation(h: np.ndarray, P: sp.csr_matrix) -> float:
    peak = float(np.max(np.abs(h))) if h.size else 0.0
    if not peak > 0.0:
        return 0.0
    h = h / peak  # any coordinate scale, with no overflow in the squares
    return float(np.sum(h * (P @ h)) / np.sum(h * h))


def too_small_to_read(topology: Topology) -> np.ndarray:
    """(n,) bool: the vertices of the components with fewer than :data:`AUTO_MIN_INTERIOR`
    vertices off their open boundaries and fewer than :data:`SMALL_COMPONENT` in all (isolated
    vertices included), which the automatic parameters leave where they are."""
    count, label = topology.components()
    small = ((np.bincount(label[topology.inside()], minlength=count) < AUTO_MIN_INTERIOR)
             & (np.bincount(label, minlength=count) < SMALL_COMPONENT))
    return small[label]


@dataclass(frozen=True)
class ReadablePart:
    """The components that the automatic parameters read, as a mesh of their own."""

    kept: int  #: vertices of the components too small to read (isolated vertices, which never move, aside)
    vertices: np.ndarray  #: (k,) indices of the readable components' vertices, ascending
    faces: np.ndarray  #: their faces, in those indices


def readable_part(topology: Topology) -> ReadablePart:
    """The vertices and faces of ``topology`` outside :func:`too_small_to_read`."""
    unread = too_small_to_read(topology)
    if not unread.any():  # every component is read: the mesh itself (no copy of its faces)
        return ReadablePart(kept=0, vertices=np.arange(topology.n_vertices), faces=topology.faces)
    idx = np.flatnonzero(~unread)
    new_of_old = np.full(topology.n_vertices, -1, dtype=np.int64)
    new_of_old[idx] = np.arange(idx.size)
    faces = topology.faces[~unread[topology.faces[:, 0]]]  # a face's component is its first vertex's
    return ReadablePart(kept=int(np.count_nonzero(unread & (topology.valence > 0))), vertices=idx,
                        faces=new_of_old[faces])


def estimable(topology: Topology) -> bool:
    """Whether the mesh has the ``AUTO_MIN_INTERIOR`` vertices off its open boundaries that
    :func:`automatic_estimate` needs (a thin strip has not: its statistics would be its rims')."""
    return int(np.count_nonzero(topology.inside())) >= AUTO_MIN_INTERIOR


def automatic_estimate(vertices: np.ndarray, topology: Topology, frame) -> NoiseEstimate | None:
    """The noise estimate that :data:`AUTO_RULE` reads, of validated ``vertices`` whose
    ``component_normalization`` is ``frame``, or None where none can be made: too few vertices
    off the open boundaries (:func:`estimable`), or no edge of non-zero length. Then the fixed
    defaults apply."""
    if not estimable(topology):
        return None
    try:
        return _estimate(vertices, topology, frame)
    except ValueError:  # every edge of length 0
        return None


@dataclass(frozen=True)
class FieldRule:
    """How :func:`warpframe.denoise_field`'s λ and ν follow the noise estimate
    (:class:`FieldNoiseEstimate`, docs/design.md §8).

    In units of the estimated Gaussian level (``s = max(σ̂, sigma_floor · range) · strength``)
    the noise has the same amplitude whatever its level, so there λ and ν can be constants: the
    model's two ℓ1 terms scale alike and ν does not change with the unit, while λ, which weighs a
    square, does. In the field's own frame (its range, ``model.field_normalization``) that is
    ``λ = lam · range / s`` and ``ν = nu``; one pair without outliers and one with (an estimated
    fraction of isolated outliers above ``isolated_outliers``, and at least ``min_isolated`` of
    them: fewer on a coarse mesh are as likely the values along a jump). ``strength`` > 1 treats
    the noise as that much stronger (smoother results). Fitted by ``bench/field_params.py``
    (``bench/results/field_params.md``), ``min_isolated`` on coarse meshes by
    ``bench/field_coarse.py`` (``bench/results/field_coarse.md``).
    """

    isolated_outliers: float
    lam_inliers: float
    nu_inliers: float
    lam_outliers: float
    nu_outliers: float
    min_isolated: int = 0
    sigma_floor: float = 1e-3
    lam_range: tuple = (1e-6, 1e12)

    def parameters(self, estimate: FieldNoiseEstimate, strength: float = 1.0) -> dict:
        """The keywords ``lam`` and ``nu`` for ``estimate``, in the range frame."""
        lam, nu = self.choices({k: np.asarray(v) for k, v in estimate.as_dict().items()}, strength)
        return {"lam": float(lam), "nu": float(nu)}

    def choices(self, e: dict, strength: float = 1.0, *, lam_nu=None) -> tuple[np.ndarray, np.ndarray]:
        """(λ, ν) for the arrays of estimates ``e`` (the keys of :meth:`FieldNoiseEstimate.as_dict`),
        element by element; ``lam_nu`` = ((λ, ν) without outliers, (λ, ν) with) replaces the
        rule's constants (the fit's candidates, ``bench/field_params.py``)."""
        (li, ni), (lo, no) = lam_nu or ((self.lam_inliers, self.nu_inliers), (self.lam_outliers, self.nu_outliers))
        outliers = self.has_outliers(e)
        rel = np.maximum(e["sigma"] / np.where(e["scale"] > 0, e["scale"], 1.0), self.sigma_floor) * strength
        return np.clip(np.where(outliers, lo, li) / rel, *self.lam_range), np.where(outliers, no, ni)

    def has_outliers(self, e: dict):
        """Whether estimates ``e`` take the outlier branch (element by element)."""
        return (np.asarray(e["isolated_outliers"]) > self.isolated_outliers) & (
            np.asarray(e["isolated_count"]) >= self.min_isolated)


def automatic_field_estimate(values: np.ndarray, topology: Topology) -> FieldNoiseEstimate | None:
    """The estimate that :data:`FIELD_RULE` reads, of validated (n, d) ``values``, or None where
    none can be made (fewer than ``FIELD_MIN_INTERIOR`` vertices off the open boundaries, or a
    constant field): then the fixed defaults apply."""
    if np.count_nonzero(topology.inside()) < FIELD_MIN_INTERIOR:
        return None
    est = _field_estimate(np.asarray(values, dtype=np.float64), topology)
    return est if est.scale > 0 else None


#: The fitted rule (bench/results/auto_params.md).
AUTO_RULE = AutoRule(lam_log10_at_unit=1.75, lam_slope=-1.0, outlier_ratio=0.06, lam_outliers=30.0, nu_inliers=6.0,
                     nu_outliers=4.0, light_polish_sigma=0.05, full_polish_sigma=0.15, free_share=0.45,
                     free_tangential=0.2, free_isolated=0.01, free_outlier_tangent=0.45, max_residual_correlation=0.0,
                     settle_fraction=0.5, light_sigma=0.05, normal_filter_sigma=0.1, normal_filter_iterations=2,
                     crease_share=0.32, crease_iterations=6, crease_sigma=0.05)

#: The fitted rule for functions on meshes (bench/results/field_params.md; ``min_isolated``:
#: bench/results/field_coarse.md).
FIELD_RULE = FieldRule(isolated_outliers=0.005, lam_inliers=3.0, nu_inliers=8.0, lam_outliers=0.001, nu_outliers=2.0,
                       min_isolated=16)
