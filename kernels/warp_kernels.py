"""Warp kernels for the wavelet frame W, its adjoint, and the fused ALM-APG steps.

One thread per vertex throughout. The mesh is given as a neighbour table (``offsets``, ``nbrs``),
CSR or "hyb" (see ``LAYOUT`` and ``entry_at``), with ``rcode`` the reverse-slot codes (m's slot
in each neighbour's ring, see ``warpframe.backends.core.reverse_codes``), so the adjoint is a
gather: no atomics, and results are bitwise reproducible.

Data layout: a function with d columns is stored as ``q = ceil(d / 3)`` *lanes* of 3-vectors,
``S[v, b]`` holding columns ``3b .. 3b + 2`` (unused columns are zero and stay zero). Vertex
positions are exactly one lane. Frame coefficients are ``(n, q, R)`` arrays of lanes, rows
fastest. Working in 3-vectors lets the compiler keep the three coordinates in registers, which
made the adjoint gather about six times faster on the CPU than a loop over coordinates.

The filter bank is a compile-time constant built from ``filterbank.FILTERS``: rows whose index
is known at compile time fold into the arithmetic. Where the adjoint needs a column picked at
run time (the slot of a vertex in its neighbour's ring) it reads the same table from a small
array ``MT`` (see ``filterbank.transposed_table``).

Every kernel is generic over the float type and overloaded for float32 and float64 below, so
the module compiles once. Reductions write per-vertex float64 partials, summed in fixed blocks.
"""

from typing import Any

import warp as wp

from .filterbank import extended_table
from .layout import ELL_K as _ELL_K, ELL_SLICE as _ELL_SLICE, GROUP_CODES, LAYOUTS, PARAM_INDEX, STEP_INDEX, STEPS
from .layout import NORMAL_CANCEL as _NORMAL_CANCEL

wp.set_module_options({"enable_backward": False})

#: The neighbour-table layout this module's kernels read (kernels/layout.py): "csr" here, and
#: "hyb" in the copy that ``warpframe.backends.warp.kernel_module`` loads under another module
#: name with ``LAYOUT`` preset, so that each layout compiles as a module of its own.
LAYOUT = globals().get("LAYOUT", "csr")
assert LAYOUT in LAYOUTS, LAYOUT
LAYOUT_HYB = wp.constant(int(LAYOUT == "hyb"))
ELL_K = wp.constant(_ELL_K)
ELL_SLICE = wp.constant(_ELL_SLICE)
NORMAL_CANCEL = wp.constant(_NORMAL_CANCEL)

GROUP_NONE = wp.constant(GROUP_CODES["none"])
GROUP_COORDINATE = wp.constant(GROUP_CODES["coordinate"])
GROUP_VERTEX = wp.constant(GROUP_CODES["vertex"])
P_SIGMA = wp.constant(PARAM_INDEX["sigma"])
P_TAU = wp.constant(PARAM_INDEX["tau"])
P_NU = wp.constant(PARAM_INDEX["nu"])
P_LAM = wp.constant(PARAM_INDEX["lam"])
P_W1 = wp.constant(PARAM_INDEX["w1"])
P_WODD = wp.constant(PARAM_INDEX["wodd"])
S_SIGMA = wp.constant(STEP_INDEX["sigma"])
S_TAU = wp.constant(STEP_INDEX["tau"])
S_THETA = wp.constant(STEP_INDEX["theta"])
N_STEPS = wp.constant(len(STEPS))

IntArray = wp.array(dtype=wp.int32)

# Columns 0-6 are M; column 7 is Σ_{j=1..6} M[r, j], the weight of a non-regular vertex's ring mean.
MF = wp.constant(wp.types.matrix(shape=(7, 8), dtype=wp.float64)(*[float(x) for x in extended_table().ravel()]))


# ----------------------------------------------------------------------------- lane helpers


@wp.func
def lane_sqrt(x: Any):
    return type(x)(wp.sqrt(x[0]), wp.sqrt(x[1]), wp.sqrt(x[2]))


@wp.func
def lane_abs_sum(x: Any):
    return wp.float64(wp.abs(x[0])) + wp.float64(wp.abs(x[1])) + wp.float64(wp.abs(x[2]))


@wp.func
def lane_clamp(x: Any, radius: Any):
    return type(x)(wp.clamp(x[0], -radius, radius), wp.clamp(x[1], -radius, radius), wp.clamp(x[2], -radius, radius))


@wp.func
def lane_soft(x: Any, t: Any):
    """Soft-threshold per component: x − clamp(x, −t, t)."""
    return x - lane_clamp(x, t)


@wp.func
def lane_dot64(x: Any, y: Any):
    return wp.float64(x[0]) * wp.float64(y[0]) + wp.float64(x[1]) * wp.float64(y[1]) + wp.float64(x[2]) * wp.float64(y[2])


@wp.func
def lane_ball_scale(sumsq: Any, radius: Any):
    """Per lane: the factor min(1, radius / sqrt(sumsq)) that projects onto the ball."""
    one = type(radius)(1.0)
    f0 = one
    f1 = one
    f2 = one
    n0 = wp.sqrt(sumsq[0])
    n1 = wp.sqrt(sumsq[1])
    n2 = wp.sqrt(sumsq[2])
    if n0 > radius:
        f0 = radius / n0
    if n1 > radius:
        f1 = radius / n1
    if n2 > radius:
        f2 = radius / n2
    return type(sumsq)(f0, f1, f2)


@wp.func
def ball_factor(sumsq: wp.float64, radius: Any):
    """The factor min(1, radius / sqrt(sumsq)) that projects a group onto the ball (the
    "vertex" group: one norm over all of a vertex's lanes)."""
    f = type(radius)(1.0)
    nrm = wp.sqrt(sumsq)
    if nrm > wp.float64(radius):
        f = radius / type(radius)(nrm)
    return f


@wp.func
def project_lanes(group: int, nu: Any, e1: Any, e2: Any, e3: Any, e4: Any, e5: Any, e6: Any):
    """Project six coefficient lanes for the groups "none" (clamp) and "coordinate" (a ball per
    coordinate); the "vertex" group needs the norm over all lanes and is scaled by the caller."""
    if group == GROUP_NONE:
        return (lane_clamp(e1, nu), lane_clamp(e2, nu), lane_clamp(e3, nu),
                lane_clamp(e4, nu), lane_clamp(e5, nu), lane_clamp(e6, nu))
    if group == GROUP_COORDINATE:
        ss = wp.cw_mul(e1, e1) + wp.cw_mul(e2, e2) + wp.cw_mul(e3, e3) + wp.cw_mul(e4, e4) + wp.cw_mul(e5, e5) + wp.cw_mul(e6, e6)
        f = lane_ball_scale(ss, nu)
        return wp.cw_mul(e1, f), wp.cw_mul(e2, f), wp.cw_mul(e3, f), wp.cw_mul(e4, f), wp.cw_mul(e5, f), wp.cw_mul(e6, f)
    return e1, e2, e3, e4, e5, e6


@wp.func
def dot64(x: Any):
    return wp.float64(x[0]) * wp.float64(x[0]) + wp.float64(x[1]) * wp.float64(x[1]) + wp.float64(x[2]) * wp.float64(x[2])


@wp.func
def group_norms(group: int, h1: Any, h2: Any, h3: Any, h4: Any, h5: Any, h6: Any):
    """Σ of the group norms of six coefficient lanes for the groups "none" and "coordinate"
    (float64), and their Σ of squares, which the "vertex" group needs over all lanes."""
    sq = dot64(h1) + dot64(h2) + dot64(h3) + dot64(h4) + dot64(h5) + dot64(h6)
    reg = wp.float64(0.0)
    if group == GROUP_NONE:
        reg = lane_abs_sum(h1) + lane_abs_sum(h2) + lane_abs_sum(h3) + lane_abs_sum(h4) + lane_abs_sum(h5) + lane_abs_sum(h6)
    elif group == GROUP_COORDINATE:
        ss = wp.cw_mul(h1, h1) + wp.cw_mul(h2, h2) + wp.cw_mul(h3, h3) + wp.cw_mul(h4, h4) + wp.cw_mul(h5, h5) + wp.cw_mul(h6, h6)
        rn = lane_sqrt(ss)
        reg = wp.float64(rn[0]) + wp.float64(rn[1]) + wp.float64(rn[2])
    return reg, sq


@wp.func
def entry_terms(z: Any, w: Any, w1: Any, lam: wp.float64):
    """The certificate's entry half at one lane, in float64 (docs/design.md §3b): (g(z), g*(w) − w·z)
    with g(z) = w1|z| + λz²/2 and g*(w) = max(|w| − w1, 0)²/(2λ); their sum is ≥ 0 (Fenchel–Young)."""
    over = wp.vec3d(wp.float64(wp.max(wp.abs(w[0]) - w1, type(w1)(0.0))),
                    wp.float64(wp.max(wp.abs(w[1]) - w1, type(w1)(0.0))),
                    wp.float64(wp.max(wp.abs(w[2]) - w1, type(w1)(0.0))))
    fid = wp.float64(w1) * lane_abs_sum(z) + wp.float64(0.5) * lam * dot64(z)
    return fid, wp.dot(over, over) / (wp.float64(2.0) * lam) - lane_dot64(w, z)


# ----------------------------------------------------------------------------- the neighbour table


@wp.func
def ell_slot(v: int, j: int):
    """Slot j of vertex v in the "hyb" table: column-major within slices of ELL_SLICE vertices."""
    return ((v // ELL_SLICE) * ELL_K + j) * ELL_SLICE + v % ELL_SLICE


@wp.func
def row_of(offsets: IntArray, nbrs: IntArray, v: int):
    """What :func:`entry_at` needs of v's row, read once per vertex. CSR: the row's start. "hyb":
    0, or for a vertex of valence above ELL_K, whose last slot holds -(s + 1) with s where its
    other entries start in the spill, s - (ELL_K - 1)."""
    if LAYOUT_HYB != 0:
        if offsets[v + 1] - offsets[v] > ELL_K:
            return -nbrs[ell_slot(v, ELL_K - 1)] - ELL_K
        return 0
    return offsets[v]


@wp.func
def entry_at(v: int, j: int, row: int):
    """Position of v's entry j (0 <= j < valence) in ``nbrs`` and ``rcode``."""
    if LAYOUT_HYB != 0:
        if row == 0 or j < ELL_K - 1:
            return ell_slot(v, j)
    return row + j


# ----------------------------------------------------------------------------- the frame


@wp.func
def ring_column(S: wp.array2d(dtype=Any), offsets: IntArray, nbrs: IntArray, regular: IntArray, v: int, b: int):
    """The data column [S(v), S(P1), ..., S(P6)] of vertex v, lane b."""
    s0 = S[v, b]
    row = row_of(offsets, nbrs, v)
    deg = offsets[v + 1] - offsets[v]
    p1 = s0
    p2 = s0
    p3 = s0
    p4 = s0
    p5 = s0
    p6 = s0
    if regular[v] != 0:
        p1 = S[nbrs[entry_at(v, 0, row)], b]
        p2 = S[nbrs[entry_at(v, 1, row)], b]
        p3 = S[nbrs[entry_at(v, 2, row)], b]
        p4 = S[nbrs[entry_at(v, 3, row)], b]
        p5 = S[nbrs[entry_at(v, 4, row)], b]
        p6 = S[nbrs[entry_at(v, 5, row)], b]
    elif deg > 0:
        acc = S.dtype()
        for j in range(deg):
            acc += S[nbrs[entry_at(v, j, row)], b]
        mean = acc / type(s0[0])(deg)
        p1 = mean
        p2 = mean
        p3 = mean
        p4 = mean
        p5 = mean
        p6 = mean
    return s0, p1, p2, p3, p4, p5, p6


@wp.func
def frow(r: int, s0: Any, p1: Any, p2: Any, p3: Any, p4: Any, p5: Any, p6: Any):
    """Row r of the filter bank applied to a data column of lanes."""
    return (
        type(s0[0])(MF[r, 0]) * s0 + type(s0[0])(MF[r, 1]) * p1 + type(s0[0])(MF[r, 2]) * p2
        + type(s0[0])(MF[r, 3]) * p3 + type(s0[0])(MF[r, 4]) * p4 + type(s0[0])(MF[r, 5]) * p5
        + type(s0[0])(MF[r, 6]) * p6
    )


@wp.func
def high_coeffs(S: wp.array2d(dtype=Any), offsets: IntArray, nbrs: IntArray, regular: IntArray, v: int, b: int):
    """High-pass rows 1-6 of (W S) at vertex v, lane b."""
    s0, p1, p2, p3, p4, p5, p6 = ring_column(S, offsets, nbrs, regular, v, b)
    return (
        frow(1, s0, p1, p2, p3, p4, p5, p6),
        frow(2, s0, p1, p2, p3, p4, p5, p6),
        frow(3, s0, p1, p2, p3, p4, p5, p6),
        frow(4, s0, p1, p2, p3, p4, p5, p6),
        frow(5, s0, p1, p2, p3, p4, p5, p6),
        frow(6, s0, p1, p2, p3, p4, p5, p6),
    )


@wp.func
def offset_high_coeffs(Ht: wp.array3d(dtype=Any), Z: wp.array2d(dtype=Any), offsets: IntArray, nbrs: IntArray,
                       regular: IntArray, v: int, b: int):
    """High-pass rows 1-6 of W (S̃ + Z) at vertex v, lane b, as Ht + W_high Z: the solver's
    iterate is the displacement Z, and Ht holds W_high S̃ (docs/design.md §6)."""
    h1, h2, h3, h4, h5, h6 = high_coeffs(Z, offsets, nbrs, regular, v, b)
    return (Ht[v, b, 0] + h1, Ht[v, b, 1] + h2, Ht[v, b, 2] + h3, Ht[v, b, 3] + h4, Ht[v, b, 4] + h5,
            Ht[v, b, 5] + h6)


@wp.func
def weighted_high_coeffs(Ht: wp.array3d(dtype=Any), Z: wp.array2d(dtype=Any), offsets: IntArray, nbrs: IntArray,
                         regular: IntArray, wodd: Any, v: int, b: int):
    """Rows 1-6 of D W_high (S̃ + Z) at vertex v, lane b: the odd rows 4-6 weighted by wodd."""
    h1, h2, h3, h4, h5, h6 = offset_high_coeffs(Ht, Z, offsets, nbrs, regular, v, b)
    return h1, h2, h3, wodd * h4, wodd * h5, wodd * h6


@wp.func
def eta_and_coeffs(
    Ht: wp.array3d(dtype=Any),
    Z: wp.array2d(dtype=Any),
    y2: wp.array3d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    sigma: Any,
    nu: Any,
    wodd: Any,
    group: int,
    v: int,
    b: int,
):
    """η = y2 − σ a at vertex v, lane b, projected for the "none" and "coordinate" groups, (for
    the "vertex" group only, else 0) Σ‖η‖² in float64, which that group needs to scale all lanes
    afterwards, and a = D W_high (S̃ + Z) itself, whose rows 4-6 D weights by wodd."""
    h1, h2, h3, h4, h5, h6 = offset_high_coeffs(Ht, Z, offsets, nbrs, regular, v, b)
    so = sigma * wodd
    e1 = y2[v, b, 0] - sigma * h1
    e2 = y2[v, b, 1] - sigma * h2
    e3 = y2[v, b, 2] - sigma * h3
    e4 = y2[v, b, 3] - so * h4
    e5 = y2[v, b, 4] - so * h5
    e6 = y2[v, b, 5] - so * h6
    sq = wp.float64(0.0)
    if group == GROUP_VERTEX:
        sq = dot64(e1) + dot64(e2) + dot64(e3) + dot64(e4) + dot64(e5) + dot64(e6)
    e1, e2, e3, e4, e5, e6 = project_lanes(group, nu, e1, e2, e3, e4, e5, e6)
    return e1, e2, e3, e4, e5, e6, sq, h1, h2, h3, wodd * h4, wodd * h5, wodd * h6


@wp.func
def fcol(j: int, e1: Any, e2: Any, e3: Any, e4: Any, e5: Any, e6: Any):
    """Σ_{r=1..6} M[r, j] e_r: data-column j of the high-pass adjoint at one vertex."""
    return (
        type(e1[0])(MF[1, j]) * e1 + type(e1[0])(MF[2, j]) * e2 + type(e1[0])(MF[3, j]) * e3
        + type(e1[0])(MF[4, j]) * e4 + type(e1[0])(MF[5, j]) * e5 + type(e1[0])(MF[6, j]) * e6
    )


@wp.func
def column_weight(MT: wp.array2d(dtype=Any), code: int):
    """(column, factor) for a neighbour: ``code`` is m's slot in k's ring when k is regular
    (column slot + 1, factor 1), else ``-deg(k)`` (column 7, the ring-mean weight, / deg(k))."""
    col = 7
    f = MT.dtype(1.0)
    if code >= 0:
        col = code + 1
    else:
        f = MT.dtype(1.0) / MT.dtype(-code)
    return col, f


@wp.func
def neighbour_term(alpha: wp.array3d(dtype=Any), MT: wp.array2d(dtype=Any), k: int, code: int, b: int, R: int):
    """Σ_r M[r, col] alpha[k, b, r] over the R rows that ``alpha`` holds (filter rows 7-R .. 6):
    the part of k's column that involves m. The loop runs over all seven filter rows, so that
    Warp unrolls it, and skips the rows that ``alpha`` does not hold."""
    col, f = column_weight(MT, code)
    lo = 7 - R
    acc = alpha.dtype()
    for r in range(7):
        if r >= lo:
            acc += MT[col, r] * alpha[k, b, r - lo]
    return f * acc


@wp.func
def adjoint_at(
    alpha: wp.array3d(dtype=Any),
    MT: wp.array2d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    rcode: IntArray,
    m: int,
    b: int,
    R: int,
):
    """(Wᵀ alpha)[m, lane b] as a gather; ``alpha`` is (n, q, R) and holds filter rows 7-R .. 6
    (R = 7: all rows; R = 6: the high-pass rows)."""
    lo = 7 - R
    acc = alpha.dtype()
    for r in range(7):
        if r >= lo:
            acc += type(acc[0])(MF[r, 0]) * alpha[m, b, r - lo]
    row = row_of(offsets, nbrs, m)
    deg = offsets[m + 1] - offsets[m]
    if deg == 0:  # isolated: its six slots hold the vertex itself
        for r in range(7):
            if r >= lo:
                acc += type(acc[0])(MF[r, 7]) * alpha[m, b, r - lo]
    for j in range(deg):
        p = entry_at(m, j, row)
        acc += neighbour_term(alpha, MT, nbrs[p], rcode[p], b, R)
    return acc


@wp.func
def store_columns(cb: wp.array3d(dtype=Any), v: int, b: int, reg: int, deg: int, wodd: Any, e1: Any, e2: Any,
                  e3: Any, e4: Any, e5: Any, e6: Any):
    """Write v's per-vertex columns of (D W_high)ᵀ e, lane b, ready to gather (see prox_cols)."""
    f4 = wodd * e4  # the adjoint of D W_high: the odd rows carry the weight once more
    f5 = wodd * e5
    f6 = wodd * e6
    c0 = fcol(0, e1, e2, e3, f4, f5, f6)
    if reg != 0:
        cb[v, b, 0] = c0
        cb[v, b, 1] = fcol(1, e1, e2, e3, f4, f5, f6)
        cb[v, b, 2] = fcol(2, e1, e2, e3, f4, f5, f6)
        cb[v, b, 3] = fcol(3, e1, e2, e3, f4, f5, f6)
        cb[v, b, 4] = fcol(4, e1, e2, e3, f4, f5, f6)
        cb[v, b, 5] = fcol(5, e1, e2, e3, f4, f5, f6)
        cb[v, b, 6] = fcol(6, e1, e2, e3, f4, f5, f6)
    else:
        ring = fcol(7, e1, e2, e3, f4, f5, f6)
        if deg == 0:
            cb[v, b, 0] = c0 + ring
        else:
            cb[v, b, 0] = c0
            cb[v, b, 1] = ring / type(ring[0])(deg)


@wp.func
def scale_columns(cb: wp.array3d(dtype=Any), q: int, v: int, f: Any):
    for b in range(q):
        for j in range(7):
            cb[v, b, j] = f * cb[v, b, j]


@wp.func
def gather_columns(cb: wp.array3d(dtype=Any), offsets: IntArray, nbrs: IntArray, rcode: IntArray, v: int, b: int):
    """(D W_high)ᵀ e at v, lane b, from the per-vertex columns: one lane per neighbour."""
    wt = cb[v, b, 0]
    row = row_of(offsets, nbrs, v)
    for j in range(offsets[v + 1] - offsets[v]):
        p = entry_at(v, j, row)
        code = rcode[p]
        slot = 1
        if code >= 0:
            slot = code + 1
        wt += cb[nbrs[p], b, slot]
    return wt


# ----------------------------------------------------------------------------- operator kernels
# Every kernel takes the vertex count n (and the lane count q) first, with the same parameter
# names and order as its twin in frame.cl; tests/test_kernel_sources.py checks that.


@wp.kernel
def analysis(
    n: int,
    q: int,
    S: wp.array2d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    out: wp.array3d(dtype=Any),
):
    """out[v, b, :] = all seven rows of W S."""
    v = wp.tid()
    if v >= n:
        return
    for b in range(q):
        s0, p1, p2, p3, p4, p5, p6 = ring_column(S, offsets, nbrs, regular, v, b)
        for r in range(7):
            out[v, b, r] = frow(r, s0, p1, p2, p3, p4, p5, p6)


@wp.kernel
def adjoint(
    n: int,
    q: int,
    alpha: wp.array3d(dtype=Any),
    MT: wp.array2d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    rcode: IntArray,
    out: wp.array2d(dtype=Any),
):
    """out = Wᵀ alpha for all seven rows; ``alpha`` is (n, q, 7)."""
    m = wp.tid()
    if m >= n:
        return
    for b in range(q):
        out[m, b] = adjoint_at(alpha, MT, offsets, nbrs, rcode, m, b, 7)


@wp.kernel
def high_pass(
    n: int,
    q: int,
    S: wp.array2d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    out: wp.array3d(dtype=Any),
):
    """out[v, b, :] = rows 1-6 of W S."""
    v = wp.tid()
    if v >= n:
        return
    for b in range(q):
        h1, h2, h3, h4, h5, h6 = high_coeffs(S, offsets, nbrs, regular, v, b)
        out[v, b, 0] = h1
        out[v, b, 1] = h2
        out[v, b, 2] = h3
        out[v, b, 3] = h4
        out[v, b, 4] = h5
        out[v, b, 5] = h6


@wp.kernel
def high_pass_adjoint(
    n: int,
    q: int,
    alpha: wp.array3d(dtype=Any),
    MT: wp.array2d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    rcode: IntArray,
    out: wp.array2d(dtype=Any),
):
    """out = W_highᵀ alpha; ``alpha`` is (n, q, 6): rows 1-6 only."""
    m = wp.tid()
    if m >= n:
        return
    for b in range(q):
        out[m, b] = adjoint_at(alpha, MT, offsets, nbrs, rcode, m, b, 6)


@wp.kernel
def high_pass_columns(
    n: int,
    q: int,
    S: wp.array2d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    cb: wp.array3d(dtype=Any),
):
    """cb = the per-vertex columns of W_highᵀ h for h = W_high S (rows 1-6, the odd rows
    unweighted), ready to gather (see prox_cols): W_highᵀ W_high S is then gather_adjoint's one
    lane per neighbour instead of high_pass_adjoint's six rows (the Lanczos steps of the
    operator norm)."""
    v = wp.tid()
    if v >= n:
        return
    deg = offsets[v + 1] - offsets[v]
    one = S.dtype.dtype(1.0)
    for b in range(q):
        h1, h2, h3, h4, h5, h6 = high_coeffs(S, offsets, nbrs, regular, v, b)
        store_columns(cb, v, b, regular[v], deg, one, h1, h2, h3, h4, h5, h6)


@wp.kernel
def gather_adjoint(
    n: int,
    q: int,
    cb: wp.array3d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    rcode: IntArray,
    out: wp.array2d(dtype=Any),
):
    """out = W_highᵀ h from the per-vertex columns of h (high_pass_columns)."""
    v = wp.tid()
    if v >= n:
        return
    for b in range(q):
        out[v, b] = gather_columns(cb, offsets, nbrs, rcode, v, b)


@wp.func
def split_difference(S: wp.array2d(dtype=Any), R: wp.array2d(dtype=Any), k: int, v: int, b: int):
    """(S̃(k) − S̃(v)) for S̃ = S + R held as a sum of two arrays: each part's difference first,
    which is exact for S when the two are within a factor of two (Sterbenz) and else within
    half an ulp of the difference, so that the result keeps the precision of an edge rather than
    of the coordinates."""
    return (S[k, b] - S[v, b]) + (R[k, b] - R[v, b])


@wp.kernel
def noisy_high_pass(
    n: int,
    q: int,
    S: wp.array2d(dtype=Any),
    R: wp.array2d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    out: wp.array3d(dtype=Any),
):
    """out[v, b, :] = rows 1-6 of W S̃ for S̃ = S + R (S̃ rounded to the working precision, R the
    rounding's remainder), from the data column's differences to S̃(v): the high-pass rows
    annihilate constants, so the column [0, S̃(P1) − S̃(v), ...] gives the same rows, with the
    rounding error of an edge's length instead of a coordinate's (docs/design.md §6)."""
    v = wp.tid()
    if v >= n:
        return
    row = row_of(offsets, nbrs, v)
    deg = offsets[v + 1] - offsets[v]
    for b in range(q):
        z = S.dtype()
        p1 = z
        p2 = z
        p3 = z
        p4 = z
        p5 = z
        p6 = z
        if regular[v] != 0:
            p1 = split_difference(S, R, nbrs[entry_at(v, 0, row)], v, b)
            p2 = split_difference(S, R, nbrs[entry_at(v, 1, row)], v, b)
            p3 = split_difference(S, R, nbrs[entry_at(v, 2, row)], v, b)
            p4 = split_difference(S, R, nbrs[entry_at(v, 3, row)], v, b)
            p5 = split_difference(S, R, nbrs[entry_at(v, 4, row)], v, b)
            p6 = split_difference(S, R, nbrs[entry_at(v, 5, row)], v, b)
        elif deg > 0:
            acc = S.dtype()
            for j in range(deg):
                acc += split_difference(S, R, nbrs[entry_at(v, j, row)], v, b)
            mean = acc / type(z[0])(deg)
            p1 = mean
            p2 = mean
            p3 = mean
            p4 = mean
            p5 = mean
            p6 = mean
        for r in range(6):
            out[v, b, r] = frow(r + 1, z, p1, p2, p3, p4, p5, p6)


# ----------------------------------------------------------------------------- solver kernels
# params: see layout.PARAMS. The regulariser's operator is D W_high with
# D = diag(1, 1, 1, wodd, wodd, wodd): wodd weights the odd (antisymmetric) rows 4-6.
# Every iterate (X, Yb, Xb) is the displacement from S̃, and Ht = W_high S̃ (rows 1-6): the
# fidelity is then evaluated on small numbers, so float32 keeps its relative precision on
# meshes whose noise is tiny against their coordinates (docs/design.md §6).


@wp.kernel
def prox_cols(
    n: int,
    q: int,
    Ht: wp.array3d(dtype=Any),
    Yb: wp.array2d(dtype=Any),
    y2: wp.array3d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    params: wp.array(dtype=Any),
    group: int,
    cb: wp.array3d(dtype=Any),
):
    """cb = per-vertex columns of (D W_high)ᵀ applied to g2 = P_ν(y2 − σ D W (S̃ + Ȳ)), ready to
    gather (Ȳ, like every iterate on the device, is a displacement from S̃).

    Slot 0 is v's own column. For a regular v, slots 1-6 are the columns of its ring P1..P6,
    so a neighbour m at slot t reads slot t + 1. For a non-regular v, slot 1 holds the ring
    total divided by the valence (every ring slot carries the mean); an isolated vertex folds
    the ring into slot 0. The fused step then gathers one lane per neighbour instead of six.
    """
    v = wp.tid()
    if v >= n:
        return
    sigma = params[P_SIGMA]
    nu = params[P_NU]
    wodd = params[P_WODD]
    start = offsets[v]
    deg = offsets[v + 1] - start
    reg = regular[v]
    total = wp.float64(0.0)
    for b in range(q):
        e1, e2, e3, e4, e5, e6, sq, a1, a2, a3, a4, a5, a6 = eta_and_coeffs(Ht, Yb, y2, offsets, nbrs, regular, sigma,
                                                                              nu, wodd, group, v, b)
        total += sq
        store_columns(cb, v, b, reg, deg, wodd, e1, e2, e3, e4, e5, e6)
    if group == GROUP_VERTEX:
        fv = ball_factor(total, nu)
        if fv < type(nu)(1.0):
            scale_columns(cb, q, v, fv)


@wp.kernel
def apg_step_cols(
    n: int,
    q: int,
    cb: wp.array3d(dtype=Any),
    y1: wp.array2d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    rcode: IntArray,
    params: wp.array(dtype=Any),
    momentum: wp.array(dtype=Any),
    it: int,
    X: wp.array2d(dtype=Any),
    Yb: wp.array2d(dtype=Any),
):
    """S⁺ = Ȳ − τ∇H(Ȳ), then Ȳ⁺ = S⁺ + β(S⁺ − S), fused; X and Yb are updated in place.

    (D W_high)ᵀ g2 is gathered from :func:`prox_cols`: one lane per neighbour.
    """
    v = wp.tid()
    if v >= n:
        return
    sigma = params[P_SIGMA]
    tau = params[P_TAU]
    lam = params[P_LAM]
    w1 = params[P_W1]
    beta = momentum[it]
    one = type(sigma)(1.0)
    for b in range(q):
        wt = gather_columns(cb, offsets, nbrs, rcode, v, b)
        yb = Yb[v, b]
        g1 = w1 * lane_clamp(y1[v, b] - sigma * yb, one)
        xn = yb - tau * (lam * yb - g1 - wt)
        Yb[v, b] = xn + beta * (xn - X[v, b])
        X[v, b] = xn


@wp.kernel
def dual_step(
    n: int,
    q: int,
    Ht: wp.array3d(dtype=Any),
    X: wp.array2d(dtype=Any),
    y1: wp.array2d(dtype=Any),
    y2: wp.array3d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    params: wp.array(dtype=Any),
    group: int,
    res_v: wp.array(dtype=wp.float64),
    energy_v: wp.array(dtype=wp.float64),
    cb: wp.array3d(dtype=Any),
):
    """y ← P_β(σ(C − AS) + y); per vertex, Σ(Δy/σ)² and the energy E(S) at v. cb receives the
    per-vertex columns of (D W_high)ᵀ y2 for the new y2, which pd_gap gathers."""
    v = wp.tid()
    if v >= n:
        return
    sigma = params[P_SIGMA]
    nu = params[P_NU]
    lam = params[P_LAM]
    w1 = params[P_W1]
    wodd = params[P_WODD]
    one = type(sigma)(1.0)
    reg = wp.float64(0.0)
    hsq = wp.float64(0.0)
    esq = wp.float64(0.0)
    # first pass: the regulariser's value and, for the vertex group, the norm of η
    for b in range(q):
        h1, h2, h3, h4, h5, h6 = weighted_high_coeffs(Ht, X, offsets, nbrs, regular, wodd, v, b)
        rb, sb = group_norms(group, h1, h2, h3, h4, h5, h6)
        reg += rb
        if group == GROUP_VERTEX:
            hsq += sb
            esq += dot64(y2[v, b, 0] - sigma * h1) + dot64(y2[v, b, 1] - sigma * h2) + dot64(y2[v, b, 2] - sigma * h3)
            esq += dot64(y2[v, b, 3] - sigma * h4) + dot64(y2[v, b, 4] - sigma * h5) + dot64(y2[v, b, 5] - sigma * h6)
    fvert = one
    if group == GROUP_VERTEX:
        reg = wp.sqrt(hsq)
        fvert = ball_factor(esq, nu)
    # second pass: the dual update and its change
    res = wp.float64(0.0)
    fid1 = wp.float64(0.0)
    fid2 = wp.float64(0.0)
    for b in range(q):
        o1 = y2[v, b, 0]
        o2 = y2[v, b, 1]
        o3 = y2[v, b, 2]
        o4 = y2[v, b, 3]
        o5 = y2[v, b, 4]
        o6 = y2[v, b, 5]
        e1, e2, e3, e4, e5, e6, sq, a1, a2, a3, a4, a5, a6 = eta_and_coeffs(Ht, X, y2, offsets, nbrs, regular, sigma,
                                                                              nu, wodd, group, v, b)
        if group == GROUP_VERTEX:
            e1 = fvert * e1
            e2 = fvert * e2
            e3 = fvert * e3
            e4 = fvert * e4
            e5 = fvert * e5
            e6 = fvert * e6
        res += dot64(e1 - o1) + dot64(e2 - o2) + dot64(e3 - o3) + dot64(e4 - o4) + dot64(e5 - o5) + dot64(e6 - o6)
        y2[v, b, 0] = e1
        y2[v, b, 1] = e2
        y2[v, b, 2] = e3
        y2[v, b, 3] = e4
        y2[v, b, 4] = e5
        y2[v, b, 5] = e6
        store_columns(cb, v, b, regular[v], offsets[v + 1] - offsets[v], wodd, e1, e2, e3, e4, e5, e6)
        dr = X[v, b]
        fid1 += lane_abs_sum(dr)
        fid2 += dot64(dr)
        ny = w1 * lane_clamp(y1[v, b] - sigma * dr, one)
        res += dot64(ny - y1[v, b])
        y1[v, b] = ny
    s = wp.float64(sigma)
    res_v[v] = res / (s * s)
    energy_v[v] = wp.float64(w1) * fid1 + wp.float64(0.5) * wp.float64(lam) * fid2 + wp.float64(nu) * reg


# ----------------------------------------------------------------------------- primal-dual kernels
# The accelerated primal-dual iteration (docs/design.md §3b) on min_S G(S) + F(D W_high S), with
# G(S) = w1|S − S̃| + λ/2 (S − S̃)² and F = ν Σ_g ‖·‖, iterating on the displacement X = S − S̃.
# The dual variable is stored as y2 = −y (the sign ALM's y2 has), so one dual step reads as
# ALM's: y2 ← P_ν(y2 − σ D W_high (S̃ + X̄)).
# steps is (k, 3): σ_k, τ_k, θ_k per iteration (layout.STEPS), precomputed on the host.


@wp.kernel
def pd_dual(
    n: int,
    q: int,
    Ht: wp.array3d(dtype=Any),
    Xb: wp.array2d(dtype=Any),
    y2: wp.array3d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    params: wp.array(dtype=Any),
    steps: wp.array(dtype=Any),
    it: int,
    group: int,
    cb: wp.array3d(dtype=Any),
    check: int,
    gap_v: wp.array(dtype=wp.float64),
    energy_v: wp.array(dtype=wp.float64),
):
    """y2 ← P_ν(y2 − σ_k a), a = D W_high (S̃ + X̄), and cb ← the per-vertex columns of (D W_high)ᵀ y2
    (as in prox_cols). With ``check``, also the group half of the certificate of (X̄, the new y2),
    ν‖a‖ + ⟨y2, a⟩, into gap_v and ν‖a‖ into energy_v (pd_primal adds the entry half)."""
    v = wp.tid()
    if v >= n:
        return
    sigma = steps[it * N_STEPS + S_SIGMA]
    nu = params[P_NU]
    wodd = params[P_WODD]
    start = offsets[v]
    deg = offsets[v + 1] - start
    reg = regular[v]
    total = wp.float64(0.0)
    norms = wp.float64(0.0)
    asq = wp.float64(0.0)
    cross = wp.float64(0.0)
    for b in range(q):
        e1, e2, e3, e4, e5, e6, sq, a1, a2, a3, a4, a5, a6 = eta_and_coeffs(Ht, Xb, y2, offsets, nbrs, regular, sigma,
                                                                              nu, wodd, group, v, b)
        total += sq
        y2[v, b, 0] = e1
        y2[v, b, 1] = e2
        y2[v, b, 2] = e3
        y2[v, b, 3] = e4
        y2[v, b, 4] = e5
        y2[v, b, 5] = e6
        store_columns(cb, v, b, reg, deg, wodd, e1, e2, e3, e4, e5, e6)
        if check != 0:
            rb, sb = group_norms(group, a1, a2, a3, a4, a5, a6)
            norms += rb
            asq += sb
            cross += lane_dot64(e1, a1) + lane_dot64(e2, a2) + lane_dot64(e3, a3)
            cross += lane_dot64(e4, a4) + lane_dot64(e5, a5) + lane_dot64(e6, a6)
    if group == GROUP_VERTEX:
        fv = ball_factor(total, nu)
        if fv < type(nu)(1.0):
            scale_columns(cb, q, v, fv)
            for b in range(q):
                for r in range(6):
                    y2[v, b, r] = fv * y2[v, b, r]
            cross = cross * wp.float64(fv)
        norms = wp.sqrt(asq)
    if check != 0:
        e = wp.float64(nu) * norms
        gap_v[v] = e + cross
        energy_v[v] = e


@wp.kernel
def pd_primal(
    n: int,
    q: int,
    cb: wp.array3d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    rcode: IntArray,
    params: wp.array(dtype=Any),
    steps: wp.array(dtype=Any),
    it: int,
    X: wp.array2d(dtype=Any),
    Xb: wp.array2d(dtype=Any),
    check: int,
    gap_v: wp.array(dtype=wp.float64),
    energy_v: wp.array(dtype=wp.float64),
    Xc: wp.array2d(dtype=Any),
    entry_v: wp.array(dtype=wp.float64),
):
    """X⁺ = prox_{τG}(X − τ Kᵀy) in closed form, X̄ = X⁺ + θ(X⁺ − X), for the displacement X
    (G(X) = w1|X| + λ/2 X²); Kᵀy = −(D W_high)ᵀ y2 is gathered from the columns of pd_dual. With
    ``check``, before X̄ is overwritten: Xc ← X̄, and the entry half of the certificate of (X̄, y2),
    g(z) + g*(w) − w·z with z = X̄ and w = (D W_high)ᵀ y2 (as in pd_gap), added to gap_v and
    written to entry_v (the solver balances the steps by the two halves), and g(z) added to energy_v."""
    v = wp.tid()
    if v >= n:
        return
    tau = steps[it * N_STEPS + S_TAU]
    theta = steps[it * N_STEPS + S_THETA]
    lam = params[P_LAM]
    w1 = params[P_W1]
    one = type(tau)(1.0)
    shrink = one / (one + tau * lam)
    fid = wp.float64(0.0)
    rest = wp.float64(0.0)
    for b in range(q):
        wt = gather_columns(cb, offsets, nbrs, rcode, v, b)
        x = X[v, b]
        if check != 0:
            z = Xb[v, b]
            Xc[v, b] = z
            fz, rz = entry_terms(z, wt, w1, wp.float64(lam))
            fid += fz
            rest += rz
        xn = lane_soft(shrink * (x + tau * wt), tau * w1 * shrink)
        Xb[v, b] = xn + theta * (xn - x)
        X[v, b] = xn
    if check != 0:
        entry_v[v] = fid + rest
        gap_v[v] = gap_v[v] + fid + rest
        energy_v[v] = energy_v[v] + fid


@wp.kernel
def pd_gap(
    n: int,
    q: int,
    Ht: wp.array3d(dtype=Any),
    X: wp.array2d(dtype=Any),
    cb: wp.array3d(dtype=Any),
    y2: wp.array3d(dtype=Any),
    offsets: IntArray,
    nbrs: IntArray,
    regular: IntArray,
    rcode: IntArray,
    params: wp.array(dtype=Any),
    group: int,
    gap_v: wp.array(dtype=wp.float64),
    energy_v: wp.array(dtype=wp.float64),
):
    """Per vertex, the duality gap of (X, y) as two Fenchel–Young sums, each term ≥ 0:
    g(z) + g*(w) − w·z with z = X (the displacement), w = (D W_high)ᵀ y2,
    g*(w) = max(|w| − w1, 0)²/(2λ); and ν‖a‖ + ⟨y2, a⟩ with a = D W_high (S̃ + X). Also E at v.
    Needs λ > 0 and cb holding y2's columns."""
    v = wp.tid()
    if v >= n:
        return
    nu = params[P_NU]
    lam = wp.float64(params[P_LAM])
    w1 = params[P_W1]
    wodd = params[P_WODD]
    fid = wp.float64(0.0)
    conj = wp.float64(0.0)
    cross = wp.float64(0.0)
    reg = wp.float64(0.0)
    hsq = wp.float64(0.0)
    for b in range(q):
        fz, rz = entry_terms(X[v, b], gather_columns(cb, offsets, nbrs, rcode, v, b), w1, lam)
        fid += fz
        conj += rz  # g*(w) − w·z
        h1, h2, h3, h4, h5, h6 = weighted_high_coeffs(Ht, X, offsets, nbrs, regular, wodd, v, b)
        rb, sb = group_norms(group, h1, h2, h3, h4, h5, h6)
        reg += rb
        hsq += sb
        cross += lane_dot64(y2[v, b, 0], h1) + lane_dot64(y2[v, b, 1], h2) + lane_dot64(y2[v, b, 2], h3)
        cross += lane_dot64(y2[v, b, 3], h4) + lane_dot64(y2[v, b, 4], h5) + lane_dot64(y2[v, b, 5], h6)
    if group == GROUP_VERTEX:
        reg = wp.sqrt(hsq)
    e = fid + wp.float64(nu) * reg
    gap_v[v] = e + conj + cross
    energy_v[v] = e


# ----------------------------------------------------------------------------- refine stages
# The stages after the solve on vertex positions, one lane each (q = 1), in the solver's frame;
# warpframe/refine.py is their float64 oracle on the host.


@wp.kernel
def refine_start(n: int, St: wp.array2d(dtype=Any), X: wp.array2d(dtype=Any), fixed: IntArray,
                 P: wp.array2d(dtype=Any)):
    """P = S̃ + X, the solved positions; S̃ itself at the vertices ``fixed`` marks (a pinned rim)."""
    v = wp.tid()
    if v >= n:
        return
    if fixed[v] != 0:
        P[v, 0] = St[v, 0]
    else:
        P[v, 0] = St[v, 0] + X[v, 0]


@wp.kernel
def vertex_normals(n: int, P: wp.array2d(dtype=Any), vf_offsets: IntArray, vf_faces: IntArray, tri: IntArray,
                   N: wp.array2d(dtype=Any)):
    """Area-weighted unit vertex normals of P (zero where undefined: no faces, or faces that
    cancel, ``layout.NORMAL_CANCEL``): the sum of the cross products of v's faces
    ``vf_faces[vf_offsets[v]:vf_offsets[v + 1]]``, whose corners are ``tri[3f:3f + 3]``."""
    v = wp.tid()
    if v >= n:
        return
    s = P.dtype()
    t = wp.length(s)  # 0, in P's scalar type: the sum of the faces' area-vector lengths
    for k in range(vf_offsets[v], vf_offsets[v + 1]):
        f = vf_faces[k]
        a = P[tri[3 * f], 0]
        c = wp.cross(P[tri[3 * f + 1], 0] - a, P[tri[3 * f + 2], 0] - a)
        s += c
        t += wp.length(c)
    r = wp.length(s)
    if r > type(r)(NORMAL_CANCEL) * t:
        s = s / r
    else:
        s = P.dtype()
    N[v, 0] = s


@wp.kernel
def normal_displacement(n: int, St: wp.array2d(dtype=Any), P: wp.array2d(dtype=Any), N: wp.array2d(dtype=Any),
                        out: wp.array2d(dtype=Any)):
    """out = S̃ + N Nᵀ(P − S̃): only the motion along the vertex normal N; P where N is zero."""
    v = wp.tid()
    if v >= n:
        return
    nv = N[v, 0]
    p = P[v, 0]
    if wp.dot(nv, nv) > type(p[0])(0.0):
        s = St[v, 0]
        p = s + wp.dot(nv, p - s) * nv
    out[v, 0] = p


@wp.func
def sharp_power(c: Any, p: Any, squarings: int):
    """c^p: ``squarings`` squarings of c when p = 2^squarings (the host's power_squarings), 1 for
    p = 0 (the uniform weights), else pow. The squarings run in float64: in float32 each would
    double the relative error, seven roundings' worth for the default 8, where pow makes one."""
    if squarings < 0:
        if p == type(p)(0.0):
            return type(c)(1.0)
        return wp.pow(c, p)
    r = wp.float64(c)
    for i in range(squarings):
        r = r * r
    return type(c)(r)


@wp.kernel
def umbrella_weights(n: int, N: wp.array2d(dtype=Any), offsets: IntArray, nbrs: IntArray, sharpness: Any,
                     squarings: int, wts: wp.array(dtype=Any)):
    """The polish's neighbour weights ``max(n_v·n_j, 0)^sharpness + 1e-12``, each row divided by
    its sum, at v's CSR positions ``offsets[v] + j`` (in either table layout); sharpness 0 gives
    the uniform umbrella."""
    v = wp.tid()
    if v >= n:
        return
    row = row_of(offsets, nbrs, v)
    start = offsets[v]
    deg = offsets[v + 1] - start
    nv = N[v, 0]
    zero = type(sharpness)(0.0)
    total = zero
    for j in range(deg):
        c = wp.clamp(wp.dot(nv, N[nbrs[entry_at(v, j, row)], 0]), zero, type(sharpness)(1.0))
        w = sharp_power(c, sharpness, squarings) + type(sharpness)(1e-12)
        wts[start + j] = w
        total += w
    for j in range(deg):
        wts[start + j] = wts[start + j] / total


@wp.kernel
def taubin_step(n: int, P: wp.array2d(dtype=Any), offsets: IntArray, nbrs: IntArray, wts: wp.array(dtype=Any),
                fixed: IntArray, c: Any, out: wp.array2d(dtype=Any)):
    """out = P + c (Σ_j w_vj P_j − P) at the vertices that move (valence > 0, not ``fixed``), P
    elsewhere: one half of a Taubin λ|μ step."""
    v = wp.tid()
    if v >= n:
        return
    p = P[v, 0]
    start = offsets[v]
    deg = offsets[v + 1] - start
    if deg > 0 and fixed[v] == 0:
        row = row_of(offsets, nbrs, v)
        m = P.dtype()
        for j in range(deg):
            m += wts[start + j] * P[nbrs[entry_at(v, j, row)], 0]
        p = p + c * (m - p)
    out[v, 0] = p


@wp.func
def removed_height(St: wp.array2d(dtype=Any), P: wp.array2d(dtype=Any), N: wp.array2d(dtype=Any), v: int):
    """h_v = (S̃_v − P_v) · N_v: the height of the removed part along the vertex normal N of P."""
    return wp.dot(St[v, 0] - P[v, 0], N[v, 0])


@wp.kernel
def residual_products(n: int, St: wp.array2d(dtype=Any), P: wp.array2d(dtype=Any), N: wp.array2d(dtype=Any),
                      offsets: IntArray, nbrs: IntArray, hh: wp.array(dtype=wp.float64),
                      hp: wp.array(dtype=wp.float64)):
    """The whiteness guard's terms (``warpframe.estimate.residual_correlation`` is their float64
    oracle): per vertex hh = h_v² and hp = h_v times the mean of h over v's neighbours (0 for an
    isolated vertex), h from :func:`removed_height`, the neighbours' formed where they are read."""
    v = wp.tid()
    if v >= n:
        return
    h = wp.float64(removed_height(St, P, N, v))
    deg = offsets[v + 1] - offsets[v]
    m = wp.float64(0.0)
    if deg > 0:
        row = row_of(offsets, nbrs, v)
        for j in range(deg):
            m += wp.float64(removed_height(St, P, N, nbrs[entry_at(v, j, row)]))
        m /= wp.float64(deg)
    hh[v] = h * h
    hp[v] = h * m


# ----------------------------------------------------------------------------- normal filtering
# Bilateral normal filtering over the faces that share an edge, then the vertex update that fits
# the mesh to the filtered normals (warpframe/normal_filter.py is their float64 oracle; one lane
# each, in the solver's frame). fa_offsets/fa_faces: each face's edge neighbours as CSR rows.


@wp.kernel
def face_geometry(m: int, P: wp.array2d(dtype=Any), tri: IntArray, FN: wp.array2d(dtype=Any),
                  FA: wp.array(dtype=Any), FC: wp.array2d(dtype=Any)):
    """Unit normal (zero for a zero-area face), area and centroid of each face of P."""
    f = wp.tid()
    if f >= m:
        return
    a = P[tri[3 * f], 0]
    b = P[tri[3 * f + 1], 0]
    c = P[tri[3 * f + 2], 0]
    s = wp.cross(b - a, c - a)
    r = wp.length(s)
    if r > type(r)(0.0):
        s = s / r
    FN[f, 0] = s
    FA[f] = type(r)(0.5) * r
    FC[f, 0] = (a + b + c) / type(r)(3.0)


@wp.kernel
def face_spacing(m: int, FC: wp.array2d(dtype=Any), fa_offsets: IntArray, fa_faces: IntArray,
                 dsum: wp.array(dtype=wp.float64)):
    """dsum[f] = Σ over f's edge neighbours g of ||c_f − c_g||: the host divides the sums of a
    component by its entries for the spatial σ's unit."""
    f = wp.tid()
    if f >= m:
        return
    c = FC[f, 0]
    s = wp.float64(0.0)
    for k in range(fa_offsets[f], fa_offsets[f + 1]):
        s += wp.float64(wp.length(c - FC[fa_faces[k], 0]))
    dsum[f] = s


@wp.kernel
def bilateral_normals(m: int, FN: wp.array2d(dtype=Any), FA: wp.array(dtype=Any), FC: wp.array2d(dtype=Any),
                      fa_offsets: IntArray, fa_faces: IntArray, sigma: wp.array(dtype=Any), sigma_r: Any,
                      out: wp.array2d(dtype=Any)):
    """out_i = normalize(Σ_j A_j exp(−||c_i − c_j||²/2σ_i²) exp(−||n_i − n_j||²/2σ_r²) n_j) over i's
    edge neighbours j (areas and centroids of the mesh the filter started from); n_i where the
    sum vanishes."""
    i = wp.tid()
    if i >= m:
        return
    ni = FN[i, 0]
    ci = FC[i, 0]
    ks = type(sigma_r)(-0.5) / (sigma[i] * sigma[i])
    kr = type(sigma_r)(-0.5) / (sigma_r * sigma_r)
    s = FN.dtype()
    for k in range(fa_offsets[i], fa_offsets[i + 1]):
        j = fa_faces[k]
        nj = FN[j, 0]
        dc = ci - FC[j, 0]
        dn = ni - nj
        s += FA[j] * wp.exp(ks * wp.dot(dc, dc) + kr * wp.dot(dn, dn)) * nj
    r = wp.length(s)
    if r > type(r)(0.0):
        out[i, 0] = s / r
    else:
        out[i, 0] = ni


@wp.kernel
def face_plane(m: int, P: wp.array2d(dtype=Any), tri: IntArray, FN: wp.array2d(dtype=Any),
               d: wp.array(dtype=Any)):
    """d[f] = n_f·c_f, the offset of face f's plane, with c_f the centroid of P."""
    f = wp.tid()
    if f >= m:
        return
    nf = FN[f, 0]
    c = (P[tri[3 * f], 0] + P[tri[3 * f + 1], 0] + P[tri[3 * f + 2], 0]) / type(nf[0])(3.0)
    d[f] = wp.dot(nf, c)


@wp.kernel
def plane_update(n: int, P: wp.array2d(dtype=Any), vf_offsets: IntArray, vf_faces: IntArray,
                 FN: wp.array2d(dtype=Any), d: wp.array(dtype=Any), fixed: IntArray, out: wp.array2d(dtype=Any)):
    """One Jacobi sweep of the vertex update: out_v = p_v + (1/|F_v|) Σ_f n_f (d_f − n_f·p_v) over
    v's faces; p_v at a fixed vertex and at one without faces."""
    v = wp.tid()
    if v >= n:
        return
    p = P[v, 0]
    start = vf_offsets[v]
    deg = vf_offsets[v + 1] - start
    if deg > 0 and fixed[v] == 0:
        s = P.dtype()
        for k in range(start, start + deg):
            f = vf_faces[k]
            nf = FN[f, 0]
            s += (d[f] - wp.dot(nf, p)) * nf
        p = p + s / type(p[0])(deg)
    out[v, 0] = p


# ----------------------------------------------------------------------------- Lanczos
# Three Lanczos recurrences at once, one per component of a lane (the operator norm's three
# random starts); coef = [α0, α1, α2, β0, β1, β2, s0, s1, s2], written by the host.


@wp.kernel
def lanczos_dots(n: int, x: wp.array2d(dtype=Any), w: wp.array2d(dtype=Any), d0: wp.array(dtype=wp.float64),
                 d1: wp.array(dtype=wp.float64), d2: wp.array(dtype=wp.float64)):
    """d_c[v] = x[v]_c w[v]_c: the terms of α_c = x_cᵀ w_c."""
    v = wp.tid()
    if v >= n:
        return
    a = x[v, 0]
    b = w[v, 0]
    d0[v] = wp.float64(a[0]) * wp.float64(b[0])
    d1[v] = wp.float64(a[1]) * wp.float64(b[1])
    d2[v] = wp.float64(a[2]) * wp.float64(b[2])


@wp.kernel
def lanczos_update(n: int, w: wp.array2d(dtype=Any), x: wp.array2d(dtype=Any), prev: wp.array2d(dtype=Any),
                   coef: wp.array(dtype=Any), d0: wp.array(dtype=wp.float64), d1: wp.array(dtype=wp.float64),
                   d2: wp.array(dtype=wp.float64)):
    """w ← w − α∘x − β∘prev, column by column; d_c[v] = w[v]_c², the terms of β_next_c²."""
    v = wp.tid()
    if v >= n:
        return
    a = x[v, 0]
    p = prev[v, 0]
    r = w[v, 0]
    r = type(r)(r[0] - coef[0] * a[0] - coef[3] * p[0], r[1] - coef[1] * a[1] - coef[4] * p[1],
                r[2] - coef[2] * a[2] - coef[5] * p[2])
    w[v, 0] = r
    d0[v] = wp.float64(r[0]) * wp.float64(r[0])
    d1[v] = wp.float64(r[1]) * wp.float64(r[1])
    d2[v] = wp.float64(r[2]) * wp.float64(r[2])


@wp.kernel
def lanczos_scale(n: int, w: wp.array2d(dtype=Any), coef: wp.array(dtype=Any)):
    """w ← w ∘ s, column by column (s_c = 1/β_c, or 1 where β_c = 0)."""
    v = wp.tid()
    if v >= n:
        return
    r = w[v, 0]
    w[v, 0] = type(r)(r[0] * coef[6], r[1] * coef[7], r[2] * coef[8])


# ----------------------------------------------------------------------------- small helpers


@wp.kernel
def block_sum(n: int, block: int, x: wp.array(dtype=wp.float64), out: wp.array(dtype=wp.float64)):
    """out[c] = Σ x[c·block : (c+1)·block] over the first n entries of x, in a fixed order;
    one thread per block."""
    c = wp.tid()
    start = c * block
    if start >= n:
        return
    end = wp.min(start + block, n)
    s = wp.float64(0.0)
    for i in range(start, end):
        s += x[i]
    out[c] = s


def _declare_overloads():
    for T, V in ((wp.float32, wp.vec3f), (wp.float64, wp.vec3d)):
        a1, t2 = wp.array(dtype=T), wp.array2d(dtype=T)
        v2, v3 = wp.array2d(dtype=V), wp.array3d(dtype=V)
        wp.overload(analysis, {"S": v2, "out": v3})
        wp.overload(adjoint, {"alpha": v3, "MT": t2, "out": v2})
        wp.overload(high_pass, {"S": v2, "out": v3})
        wp.overload(high_pass_adjoint, {"alpha": v3, "MT": t2, "out": v2})
        wp.overload(high_pass_columns, {"S": v2, "cb": v3})
        wp.overload(gather_adjoint, {"cb": v3, "out": v2})
        wp.overload(noisy_high_pass, {"S": v2, "R": v2, "out": v3})
        wp.overload(dual_step, {"Ht": v3, "X": v2, "y1": v2, "y2": v3, "params": a1, "cb": v3})
        wp.overload(prox_cols, {"Ht": v3, "Yb": v2, "y2": v3, "params": a1, "cb": v3})
        wp.overload(apg_step_cols, {"cb": v3, "y1": v2, "params": a1, "momentum": a1, "X": v2, "Yb": v2})
        wp.overload(pd_dual, {"Ht": v3, "Xb": v2, "y2": v3, "params": a1, "steps": a1, "cb": v3})
        wp.overload(pd_primal, {"cb": v3, "params": a1, "steps": a1, "X": v2, "Xb": v2, "Xc": v2})
        wp.overload(pd_gap, {"Ht": v3, "X": v2, "cb": v3, "y2": v3, "params": a1})
        wp.overload(refine_start, {"St": v2, "X": v2, "P": v2})
        wp.overload(vertex_normals, {"P": v2, "N": v2})
        wp.overload(normal_displacement, {"St": v2, "P": v2, "N": v2, "out": v2})
        wp.overload(umbrella_weights, {"N": v2, "sharpness": T, "wts": a1})
        wp.overload(taubin_step, {"P": v2, "wts": a1, "c": T, "out": v2})
        wp.overload(residual_products, {"St": v2, "P": v2, "N": v2})
        wp.overload(face_geometry, {"P": v2, "FN": v2, "FA": a1, "FC": v2})
        wp.overload(face_spacing, {"FC": v2})
        wp.overload(bilateral_normals, {"FN": v2, "FA": a1, "FC": v2, "sigma": a1, "sigma_r": T, "out": v2})
        wp.overload(face_plane, {"P": v2, "FN": v2, "d": a1})
        wp.overload(plane_update, {"P": v2, "FN": v2, "d": a1, "out": v2})
        wp.overload(lanczos_dots, {"x": v2, "w": v2})
        wp.overload(lanczos_update, {"w": v2, "x": v2, "prev": v2, "coef": a1})
        wp.overload(lanczos_scale, {"w": v2, "coef": a1})


_declare_overloads()
