/* OpenCL C port of warpframe's kernels: the same kernels as warp_kernels.py, with the same
 * names, the same parameter names in the same order, and the same helper names
 * (tests/test_kernel_sources.py checks that).
 *
 * Build options (made by warpframe.backends.opencl from kernels/filterbank.py and
 * kernels/layout.py): -DREAL=float|double -DREAL_IS_DOUBLE=0|1 -DACC_IS_DOUBLE=0|1, the filter
 * bank as -DWF_M_r_j=..., the parameter indices -DP_SIGMA=... and the group codes
 * -DGROUP_NONE=.... One work-item per vertex; every kernel takes the vertex count n and returns
 * early past it, so the global size may be padded to the work-group size.
 *
 * Layout: a function with d columns is stored as q = ceil(d/3) lanes of 3 packed REALs; lane
 * (v, b) is at index v*q + b in units of 3 REALs (vload3/vstore3), and coefficient arrays are
 * (n, q, R, 3) with rows fastest: lane (v, b, r) at (v*q + b)*R + r. Lane indices are computed
 * in size_t (LANE); the adjoint's gather keeps int lane indices, which the host's guard
 * n*q*7 < 2^31 (backends/core.py, check_index_range) makes safe.
 *
 * MT is the (8, 7) filter table MT[j*7 + r] = M[r][j], with column 7 the ring-mean weight
 * sum_{j=1..6} M[r][j]; the adjoint gathers read it where the column is only known at run time.
 * The solver's regulariser uses D W_high with D = diag(1, 1, 1, wodd, wodd, wodd): wodd weights
 * the odd (antisymmetric) rows 4-6 (0-based filter rows).
 */

#if REAL_IS_DOUBLE || ACC_IS_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif

#if ACC_IS_DOUBLE
typedef double ACC;
#else
typedef float ACC;
#endif

#if REAL_IS_DOUBLE
typedef double3 real3;
#else
typedef float3 real3;
#endif

#define LANE(v, b) ((size_t)(v) * (size_t)q + (size_t)(b))
#define LOAD(p, i) vload3((i), (p))
#define STORE(x, p, i) vstore3((x), (i), (p))

/* ------------------------------------------------------------------ lane helpers */

static inline real3 lane_sqrt(real3 x) { return sqrt(x); }

static inline ACC lane_abs_sum(real3 x) {
    return (ACC)fabs(x.x) + (ACC)fabs(x.y) + (ACC)fabs(x.z);
}

static inline real3 lane_clamp(real3 x, REAL r) {
    return clamp(x, (real3)(-r), (real3)(r));
}

/* Soft-threshold per component: x - clamp(x, -t, t). */
static inline real3 lane_soft(real3 x, REAL t) { return x - lane_clamp(x, t); }

static inline ACC lane_dot64(real3 x, real3 y) {
    return (ACC)x.x * (ACC)y.x + (ACC)x.y * (ACC)y.y + (ACC)x.z * (ACC)y.z;
}

/* Per lane: the factor min(1, r / sqrt(ss)) that projects onto the ball. */
static inline real3 lane_ball_scale(real3 ss, REAL r) {
    real3 nrm = sqrt(ss);
    real3 f;
    f.x = nrm.x > r ? r / nrm.x : (REAL)1;
    f.y = nrm.y > r ? r / nrm.y : (REAL)1;
    f.z = nrm.z > r ? r / nrm.z : (REAL)1;
    return f;
}

/* min(1, r / sqrt(sumsq)): the factor that projects a "vertex" group (all of a vertex's lanes)
 * onto the ball of radius r. */
static inline REAL ball_factor(ACC sumsq, REAL r) {
    ACC nrm = sqrt(sumsq);
    return nrm > (ACC)r ? r / (REAL)nrm : (REAL)1;
}

/* Project six coefficient lanes (ss = their lane-wise sum of squares) for the groups "none"
 * (clamp) and "coordinate" (a ball per coordinate); the "vertex" group is scaled by the caller. */
static inline void project_lanes(real3 *h, real3 ss, REAL nu, int group) {
    if (group == GROUP_NONE) {
        for (int r = 0; r < 6; ++r) h[r] = lane_clamp(h[r], nu);
    } else if (group == GROUP_COORDINATE) {
        real3 f = lane_ball_scale(ss, nu);
        for (int r = 0; r < 6; ++r) h[r] *= f;
    }
}

static inline ACC dot64(real3 x) {
    return (ACC)x.x * (ACC)x.x + (ACC)x.y * (ACC)x.y + (ACC)x.z * (ACC)x.z;
}

/* Sum of the group norms of six coefficient lanes for the groups "none" and "coordinate";
 * *sq receives their sum of squares, which the "vertex" group needs over all lanes. */
static inline ACC group_norms(int group, const real3 *h, ACC *sq) {
    real3 ss = (real3)(0);
    ACC reg = 0;
    *sq = 0;
    for (int r = 0; r < 6; ++r) {
        if (group == GROUP_NONE) reg += lane_abs_sum(h[r]);
        ss += h[r] * h[r];
        *sq += dot64(h[r]);
    }
    if (group == GROUP_COORDINATE) {
        real3 rn = lane_sqrt(ss);
        reg += (ACC)rn.x + (ACC)rn.y + (ACC)rn.z;
    }
    return reg;
}

/* The certificate's entry half at one lane (docs/design.md §3b): returns g(z) = w1|z| + lam z^2/2
 * and adds g*(w) - w z, with g*(w) = max(|w| - w1, 0)^2 / (2 lam), to *rest; the sum is >= 0. */
static inline ACC entry_terms(real3 z, real3 w, REAL w1, ACC lam, ACC *rest) {
    real3 over = fmax(fabs(w) - w1, (real3)(0));
    *rest += dot64(over) / ((ACC)2 * lam) - lane_dot64(w, z);
    return (ACC)w1 * lane_abs_sum(z) + (ACC)0.5 * lam * dot64(z);
}

/* ------------------------------------------------------------------ the neighbour table */
/* Entry j (0 <= j < deg) of vertex v sits at position entry_at(v, j, row) of nbrs and rcode, with
 * row = row_of(offsets, nbrs, v) read once per vertex; deg = offsets[v + 1] - offsets[v] in both
 * layouts (kernels/layout.py, warpframe/backends/core.py):
 * - CSR (LAYOUT_HYB 0): the entries of v at offsets[v] ..; row = offsets[v], entry = row + j.
 * - HYB (LAYOUT_HYB 1): a padded table of ELL_K slots per vertex, column-major within slices of
 *   ELL_SLICE vertices (slot j of v at ((v / ELL_SLICE) * ELL_K + j) * ELL_SLICE + v % ELL_SLICE),
 *   so that consecutive vertices read consecutive words. A vertex of valence above ELL_K keeps
 *   ELL_K - 1 entries there, and its last slot holds -(s + 1): its other entries are at s ..,
 *   in the spill after the table; row = s - (ELL_K - 1) then (0 without a spill). */
static inline int ell_slot(int v, int j) {
    return ((v / ELL_SLICE) * ELL_K + j) * ELL_SLICE + v % ELL_SLICE;
}

static inline int row_of(__global const int *offsets, __global const int *nbrs, int v) {
#if LAYOUT_HYB
    return offsets[v + 1] - offsets[v] > ELL_K ? -nbrs[ell_slot(v, ELL_K - 1)] - ELL_K : 0;
#else
    return offsets[v];
#endif
}

static inline int entry_at(int v, int j, int row) {
#if LAYOUT_HYB
    return row == 0 || j < ELL_K - 1 ? ell_slot(v, j) : row + j;
#else
    return row + j;
#endif
}

/* ------------------------------------------------------------------ the frame */

/* The data column [S(v), S(P1..P6)] of vertex v, lane b. */
static inline void ring_column(__global const REAL *S, int q, __global const int *offsets,
                               __global const int *nbrs, __global const int *regular, int v, int b,
                               real3 *col) {
    real3 s0 = LOAD(S, LANE(v, b));
    int row = row_of(offsets, nbrs, v);
    int deg = offsets[v + 1] - offsets[v];
    col[0] = s0;
    if (regular[v]) {
        for (int j = 0; j < 6; ++j) col[j + 1] = LOAD(S, LANE(nbrs[entry_at(v, j, row)], b));
    } else {
        real3 m = s0;
        if (deg > 0) {
            real3 acc = (real3)(0);
            for (int j = 0; j < deg; ++j) acc += LOAD(S, LANE(nbrs[entry_at(v, j, row)], b));
            m = acc / (REAL)deg;
        }
        for (int j = 0; j < 6; ++j) col[j + 1] = m;
    }
}

/* M(r, j): the filter bank as compile-time constants (-DWF_M_r_j=... from the host, built from
 * the same FILTERS table), so that rows and columns known at compile time fold into the
 * arithmetic. frow: row r applied to a data column; fcol: data-column j of the high-pass
 * adjoint, sum_{r=1..6} M[r][j] h[r-1]. */
#define WF_CAT(r, j) WF_M_##r##_##j
#define M(r, j) ((REAL)WF_CAT(r, j))
#define frow(r, col) (M(r, 0) * col[0] + M(r, 1) * col[1] + M(r, 2) * col[2] + M(r, 3) * col[3] + \
                      M(r, 4) * col[4] + M(r, 5) * col[5] + M(r, 6) * col[6])
#define fcol(j, h) (M(1, j) * h[0] + M(2, j) * h[1] + M(3, j) * h[2] + M(4, j) * h[3] + M(5, j) * h[4] + \
                    M(6, j) * h[5])

/* High-pass rows 1-6 of (W S) at vertex v, lane b. */
static inline void high_coeffs(__global const REAL *S, int q, __global const int *offsets,
                               __global const int *nbrs, __global const int *regular, int v, int b,
                               real3 *h) {
    real3 col[7];
    ring_column(S, q, offsets, nbrs, regular, v, b, col);
    h[0] = frow(1, col);
    h[1] = frow(2, col);
    h[2] = frow(3, col);
    h[3] = frow(4, col);
    h[4] = frow(5, col);
    h[5] = frow(6, col);
}

/* High-pass rows 1-6 of W (St + Z) at vertex v, lane b, as Ht + W_high Z: the solver's iterate is
 * the displacement Z, and Ht holds W_high St (docs/design.md §6). */
static inline void offset_high_coeffs(__global const REAL *Ht, __global const REAL *Z, int q,
                                      __global const int *offsets, __global const int *nbrs,
                                      __global const int *regular, int v, int b, real3 *h) {
    high_coeffs(Z, q, offsets, nbrs, regular, v, b, h);
    for (int r = 0; r < 6; ++r) h[r] += LOAD(Ht, LANE(v, b) * 6 + r);
}

/* Rows 1-6 of D W_high (St + Z) at vertex v, lane b: the odd rows 4-6 weighted by wodd. */
static inline void weighted_high_coeffs(__global const REAL *Ht, __global const REAL *Z, int q,
                                        __global const int *offsets, __global const int *nbrs,
                                        __global const int *regular, REAL wodd, int v, int b, real3 *h) {
    offset_high_coeffs(Ht, Z, q, offsets, nbrs, regular, v, b, h);
    for (int r = 3; r < 6; ++r) h[r] *= wodd;
}

/* h = eta = y2 - sigma a at vertex v, lane b, with a = D W_high (St + Z) (the odd rows 4-6
 * weighted by wodd), projected for the "none" and "coordinate" groups; a itself; returns
 * sum |eta|^2 for the "vertex" group (else 0), which scales all lanes after. */
static inline ACC eta_and_coeffs(__global const REAL *Ht, __global const REAL *Z, int q, __global const REAL *y2,
                                 __global const int *offsets, __global const int *nbrs,
                                 __global const int *regular, REAL sigma, REAL nu, REAL wodd, int group,
                                 int v, int b, real3 *h, real3 *a) {
    offset_high_coeffs(Ht, Z, q, offsets, nbrs, regular, v, b, a);
    real3 ss = (real3)(0);
    ACC sq = 0;
    for (int r = 0; r < 6; ++r) {
        h[r] = LOAD(y2, LANE(v, b) * 6 + r) - (r < 3 ? sigma : sigma * wodd) * a[r];
        ss += h[r] * h[r];
    }
    for (int r = 3; r < 6; ++r) a[r] *= wodd;
    if (group == GROUP_VERTEX)
        for (int r = 0; r < 6; ++r) sq += dot64(h[r]);
    project_lanes(h, ss, nu, group);
    return sq;
}

/* (column, factor) for a neighbour: code is m's slot in k's ring when k is regular (column
 * slot + 1, factor 1), else -deg(k) (column 7, the ring-mean weight, / deg(k)). */
static inline int column_weight(int code, REAL *f) {
    *f = code >= 0 ? (REAL)1 : (REAL)1 / (REAL)(-code);
    return code >= 0 ? code + 1 : 7;
}

/* sum_r M[r][col] alpha[k, b, r] over the R rows that alpha holds (filter rows 7-R .. 6). */
static inline real3 neighbour_term(__global const REAL *alpha, int q, __constant const REAL *MT,
                                   int k, int code, int b, int R) {
    REAL f;
    int col = column_weight(code, &f);
    __constant const REAL *w = MT + col * 7 + (7 - R);
    __global const REAL *a = alpha + (size_t)((k * q + b) * R) * 3; /* int-safe: n*q*7 < 2^31 */
    real3 acc = (real3)(0);
    for (int r = 0; r < R; ++r) acc += w[r] * vload3(r, a);
    return f * acc;
}

/* (W^T alpha)[m, lane b] as a gather; alpha has R rows: filter rows 7-R .. 6. rcode[p], for the
 * entry p of m whose neighbour is k: the slot of m in k's ring (0..5) when k is regular, else
 * -deg(k) (k's six slots hold the mean of its deg(k) neighbours). */
static inline real3 adjoint_at(__global const REAL *alpha, int q, __constant const REAL *MT,
                               __global const int *offsets, __global const int *nbrs,
                               __global const int *rcode, int m, int b, int R) {
    int lo = 7 - R;
    int own = (m * q + b) * R; /* the host guarantees n*q*7 < 2^31 (check_index_range) */
    real3 acc = (real3)(0);
    for (int r = 0; r < R; ++r) acc += MT[r + lo] * LOAD(alpha, own + r);
    int row = row_of(offsets, nbrs, m);
    int deg = offsets[m + 1] - offsets[m];
    if (deg == 0)
        for (int r = 0; r < R; ++r) acc += MT[7 * 7 + r + lo] * LOAD(alpha, own + r);
    if (deg == 6) { /* the common case: a fixed trip count keeps work-items in step */
        for (int j = 0; j < 6; ++j) {
            int p = entry_at(m, j, row);
            acc += neighbour_term(alpha, q, MT, nbrs[p], rcode[p], b, R);
        }
    } else {
        for (int j = 0; j < deg; ++j) {
            int p = entry_at(m, j, row);
            acc += neighbour_term(alpha, q, MT, nbrs[p], rcode[p], b, R);
        }
    }
    return acc;
}

/* Write v's per-vertex columns of (D W_high)^T e, lane b, ready to gather (see prox_cols);
 * h is modified (the odd rows carry the weight once more: the adjoint of D W_high). */
static inline void store_columns(__global REAL *cb, int q, int v, int b, int reg, int deg, REAL wodd,
                                 real3 *h) {
    for (int r = 3; r < 6; ++r) h[r] *= wodd;
    size_t base = LANE(v, b) * 7;
    real3 c0 = fcol(0, h);
    if (reg) {
        STORE(c0, cb, base);
        STORE(fcol(1, h), cb, base + 1);
        STORE(fcol(2, h), cb, base + 2);
        STORE(fcol(3, h), cb, base + 3);
        STORE(fcol(4, h), cb, base + 4);
        STORE(fcol(5, h), cb, base + 5);
        STORE(fcol(6, h), cb, base + 6);
    } else {
        real3 ring = fcol(1, h) + fcol(2, h) + fcol(3, h) + fcol(4, h) + fcol(5, h) + fcol(6, h);
        if (deg == 0) {
            STORE(c0 + ring, cb, base);
        } else {
            STORE(c0, cb, base);
            STORE(ring / (REAL)deg, cb, base + 1);
        }
    }
}

static inline void scale_columns(__global REAL *cb, int q, int v, REAL f) {
    for (int b = 0; b < q; ++b)
        for (int j = 0; j < 7; ++j) {
            size_t i = LANE(v, b) * 7 + j;
            STORE(f * LOAD(cb, i), cb, i);
        }
}

/* (D W_high)^T e at v, lane b, from the per-vertex columns: one lane per neighbour. */
static inline real3 gather_columns(__global const REAL *cb, int q, __global const int *offsets,
                                   __global const int *nbrs, __global const int *rcode, int v, int b) {
    real3 wt = LOAD(cb, LANE(v, b) * 7);
    int row = row_of(offsets, nbrs, v);
    int deg = offsets[v + 1] - offsets[v];
    for (int j = 0; j < deg; ++j) {
        int p = entry_at(v, j, row);
        int code = rcode[p];
        wt += LOAD(cb, LANE(nbrs[p], b) * 7 + (code >= 0 ? code + 1 : 1));
    }
    return wt;
}

/* ------------------------------------------------------------------ operator kernels */

/* out[v, b, :] = all seven rows of W S. */
__kernel void analysis(int n, int q, __global const REAL *S, __global const int *offsets,
                       __global const int *nbrs, __global const int *regular, __global REAL *out) {
    int v = get_global_id(0);
    if (v >= n) return;
    for (int b = 0; b < q; ++b) {
        real3 col[7];
        ring_column(S, q, offsets, nbrs, regular, v, b, col);
        size_t i = LANE(v, b) * 7;
        STORE(frow(0, col), out, i);
        STORE(frow(1, col), out, i + 1);
        STORE(frow(2, col), out, i + 2);
        STORE(frow(3, col), out, i + 3);
        STORE(frow(4, col), out, i + 4);
        STORE(frow(5, col), out, i + 5);
        STORE(frow(6, col), out, i + 6);
    }
}

/* out = W^T alpha for all seven rows; alpha is (n, q, 7). */
__kernel void adjoint(int n, int q, __global const REAL *alpha, __constant const REAL *MT,
                      __global const int *offsets, __global const int *nbrs, __global const int *rcode,
                      __global REAL *out) {
    int m = get_global_id(0);
    if (m >= n) return;
    for (int b = 0; b < q; ++b) STORE(adjoint_at(alpha, q, MT, offsets, nbrs, rcode, m, b, 7), out, LANE(m, b));
}

/* out[v, b, :] = rows 1-6 of W S. */
__kernel void high_pass(int n, int q, __global const REAL *S, __global const int *offsets,
                        __global const int *nbrs, __global const int *regular, __global REAL *out) {
    int v = get_global_id(0);
    if (v >= n) return;
    for (int b = 0; b < q; ++b) {
        real3 h[6];
        high_coeffs(S, q, offsets, nbrs, regular, v, b, h);
        for (int r = 0; r < 6; ++r) STORE(h[r], out, LANE(v, b) * 6 + r);
    }
}

/* (S~(k) - S~(v)) for S~ = S + R held as a sum of two arrays: each part's difference first, which
 * is exact for S when the two are within a factor of two (Sterbenz) and else within half an ulp
 * of the difference, so that the result keeps the precision of an edge rather than of the
 * coordinates. */
static inline real3 split_difference(__global const REAL *S, __global const REAL *R, int q, int k, int v, int b) {
    return (LOAD(S, LANE(k, b)) - LOAD(S, LANE(v, b))) + (LOAD(R, LANE(k, b)) - LOAD(R, LANE(v, b)));
}

/* out[v, b, :] = rows 1-6 of W S~ for S~ = S + R (S~ rounded to the working precision, R the
 * rounding's remainder), from the data column's differences to S~(v): the high-pass rows
 * annihilate constants, so the column [0, S~(P1) - S~(v), ...] gives the same rows, with the
 * rounding error of an edge's length instead of a coordinate's (docs/design.md §6). */
__kernel void noisy_high_pass(int n, int q, __global const REAL *S, __global const REAL *R,
                              __global const int *offsets, __global const int *nbrs,
                              __global const int *regular, __global REAL *out) {
    int v = get_global_id(0);
    if (v >= n) return;
    int row = row_of(offsets, nbrs, v);
    int deg = offsets[v + 1] - offsets[v];
    for (int b = 0; b < q; ++b) {
        real3 col[7];
        col[0] = (real3)(0);
        if (regular[v]) {
            for (int j = 0; j < 6; ++j) col[j + 1] = split_difference(S, R, q, nbrs[entry_at(v, j, row)], v, b);
        } else {
            real3 m = (real3)(0);
            if (deg > 0) {
                for (int j = 0; j < deg; ++j) m += split_difference(S, R, q, nbrs[entry_at(v, j, row)], v, b);
                m /= (REAL)deg;
            }
            for (int j = 0; j < 6; ++j) col[j + 1] = m;
        }
        STORE(frow(1, col), out, LANE(v, b) * 6);
        STORE(frow(2, col), out, LANE(v, b) * 6 + 1);
        STORE(frow(3, col), out, LANE(v, b) * 6 + 2);
        STORE(frow(4, col), out, LANE(v, b) * 6 + 3);
        STORE(frow(5, col), out, LANE(v, b) * 6 + 4);
        STORE(frow(6, col), out, LANE(v, b) * 6 + 5);
    }
}

/* out = W_high^T alpha; alpha is (n, q, 6): rows 1-6 only. */
__kernel void high_pass_adjoint(int n, int q, __global const REAL *alpha, __constant const REAL *MT,
                                __global const int *offsets, __global const int *nbrs,
                                __global const int *rcode, __global REAL *out) {
    int m = get_global_id(0);
    if (m >= n) return;
    for (int b = 0; b < q; ++b) STORE(adjoint_at(alpha, q, MT, offsets, nbrs, rcode, m, b, 6), out, LANE(m, b));
}

/* cb = the per-vertex columns of W_high^T h for h = W_high S (rows 1-6, the odd rows unweighted),
 * ready to gather (see prox_cols): W_high^T W_high S is then gather_adjoint's one lane per
 * neighbour instead of high_pass_adjoint's six rows (the Lanczos steps of the operator norm). */
__kernel void high_pass_columns(int n, int q, __global const REAL *S, __global const int *offsets,
                                __global const int *nbrs, __global const int *regular, __global REAL *cb) {
    int v = get_global_id(0);
    if (v >= n) return;
    int deg = offsets[v + 1] - offsets[v];
    for (int b = 0; b < q; ++b) {
        real3 h[6];
        high_coeffs(S, q, offsets, nbrs, regular, v, b, h);
        store_columns(cb, q, v, b, regular[v], deg, (REAL)1, h);
    }
}

/* out = W_high^T h from the per-vertex columns of h (high_pass_columns). */
__kernel void gather_adjoint(int n, int q, __global const REAL *cb, __global const int *offsets,
                             __global const int *nbrs, __global const int *rcode, __global REAL *out) {
    int v = get_global_id(0);
    if (v >= n) return;
    for (int b = 0; b < q; ++b) STORE(gather_columns(cb, q, offsets, nbrs, rcode, v, b), out, LANE(v, b));
}

/* ------------------------------------------------------------------ solver kernels */
/* Every iterate (X, Yb, Xb) is the displacement from St, and Ht = W_high St (rows 1-6): the
 * fidelity is evaluated on small numbers, so float32 keeps its relative precision on meshes whose
 * noise is tiny against their coordinates (docs/design.md §6). */

/* cb = per-vertex columns of (D W_high)^T applied to g2 = P_nu(y2 - sigma D W (St + Ybar)), ready
 * to gather (Ybar, like every iterate on the device, is a displacement from St). Slot 0: v's own
 * column. Regular v: slots 1-6 are the columns of its ring, so neighbour m at slot t reads slot
 * t + 1. Non-regular v: slot 1 holds the ring total divided by the valence; an isolated vertex
 * folds the ring into slot 0. The fused step then gathers one lane per neighbour instead of six. */
__kernel void prox_cols(int n, int q, __global const REAL *Ht, __global const REAL *Yb, __global const REAL *y2,
                        __global const int *offsets, __global const int *nbrs,
                        __global const int *regular, __global const REAL *params, int group,
                        __global REAL *cb) {
    int v = get_global_id(0);
    if (v >= n) return;
    REAL sigma = params[P_SIGMA], nu = params[P_NU], wodd = params[P_WODD];
    int deg = offsets[v + 1] - offsets[v];
    int reg = regular[v];
    ACC total = 0;
    for (int b = 0; b < q; ++b) {
        real3 h[6], a[6];
        total += eta_and_coeffs(Ht, Yb, q, y2, offsets, nbrs, regular, sigma, nu, wodd, group, v, b, h, a);
        store_columns(cb, q, v, b, reg, deg, wodd, h);
    }
    if (group == GROUP_VERTEX) {
        REAL f = ball_factor(total, nu);
        if (f < (REAL)1) scale_columns(cb, q, v, f);
    }
}

/* S+ = Ybar - tau grad H(Ybar); Ybar+ = S+ + beta (S+ - S), fused and in place. (D W_high)^T g2
 * is gathered from prox_cols: one lane per neighbour. */
__kernel void apg_step_cols(int n, int q, __global const REAL *cb, __global const REAL *y1, __global const int *offsets,
                            __global const int *nbrs, __global const int *rcode,
                            __global const REAL *params, __global const REAL *momentum, int it,
                            __global REAL *X, __global REAL *Yb) {
    int v = get_global_id(0);
    if (v >= n) return;
    REAL sigma = params[P_SIGMA], tau = params[P_TAU], lam = params[P_LAM], w1 = params[P_W1];
    REAL beta = momentum[it];
    for (int b = 0; b < q; ++b) {
        size_t i = LANE(v, b);
        real3 wt = gather_columns(cb, q, offsets, nbrs, rcode, v, b);
        real3 yb = LOAD(Yb, i);
        real3 g1 = w1 * lane_clamp(LOAD(y1, i) - sigma * yb, (REAL)1);
        real3 xn = yb - tau * (lam * yb - g1 - wt);
        STORE(xn + beta * (xn - LOAD(X, i)), Yb, i);
        STORE(xn, X, i);
    }
}

/* y <- P_beta(sigma (C - A S) + y); per vertex sum (dy/sigma)^2 and the energy at v; cb receives
 * the per-vertex columns of (D W_high)^T y2 for the new y2, which pd_gap gathers. */
__kernel void dual_step(int n, int q, __global const REAL *Ht, __global const REAL *X,
                        __global REAL *y1, __global REAL *y2, __global const int *offsets,
                        __global const int *nbrs, __global const int *regular,
                        __global const REAL *params, int group, __global ACC *res_v,
                        __global ACC *energy_v, __global REAL *cb) {
    int v = get_global_id(0);
    if (v >= n) return;
    REAL sigma = params[P_SIGMA], nu = params[P_NU], lam = params[P_LAM], w1 = params[P_W1],
         wodd = params[P_WODD];
    ACC reg = 0, hsq = 0, esq = 0;
    for (int b = 0; b < q; ++b) {
        real3 h[6];
        weighted_high_coeffs(Ht, X, q, offsets, nbrs, regular, wodd, v, b, h);
        ACC sb;
        reg += group_norms(group, h, &sb);
        hsq += sb;
        for (int r = 0; r < 6; ++r) esq += dot64(LOAD(y2, LANE(v, b) * 6 + r) - sigma * h[r]);
    }
    REAL fvert = (REAL)1;
    if (group == GROUP_VERTEX) {
        reg = sqrt(hsq);
        fvert = ball_factor(esq, nu);
    }
    ACC res = 0, fid1 = 0, fid2 = 0;
    for (int b = 0; b < q; ++b) {
        size_t i = LANE(v, b);
        real3 o[6];
        for (int r = 0; r < 6; ++r) o[r] = LOAD(y2, i * 6 + r);
        real3 h[6], a[6];
        eta_and_coeffs(Ht, X, q, y2, offsets, nbrs, regular, sigma, nu, wodd, group, v, b, h, a);
        if (group == GROUP_VERTEX)
            for (int r = 0; r < 6; ++r) h[r] *= fvert;
        for (int r = 0; r < 6; ++r) {
            res += dot64(h[r] - o[r]);
            STORE(h[r], y2, i * 6 + r);
        }
        store_columns(cb, q, v, b, regular[v], offsets[v + 1] - offsets[v], wodd, h); /* scales h's odd rows */
        real3 dr = LOAD(X, i);
        fid1 += lane_abs_sum(dr);
        fid2 += dot64(dr);
        real3 oy = LOAD(y1, i);
        real3 ny = w1 * lane_clamp(oy - sigma * dr, (REAL)1);
        res += dot64(ny - oy);
        STORE(ny, y1, i);
    }
    ACC s = (ACC)sigma;
    res_v[v] = res / (s * s);
    energy_v[v] = (ACC)w1 * fid1 + (ACC)0.5 * (ACC)lam * fid2 + (ACC)nu * reg;
}

/* ------------------------------------------------------------------ primal-dual kernels */
/* The accelerated primal-dual iteration (docs/design.md §3b) on min_S G(S) + F(D W_high S), with
 * G(S) = w1|S - St| + lam/2 (S - St)^2 and F = nu sum_g |.|, iterating on the displacement
 * X = S - St. The dual variable is stored as y2 = -y, so a dual step reads as ALM's:
 * y2 <- P_nu(y2 - sigma D W_high (St + Xbar)). steps is (k, 3): sigma_k, tau_k, theta_k per
 * iteration (layout.STEPS), precomputed on the host. */

/* y2 <- P_nu(y2 - sigma_k a), a = D W_high (St + Xbar); cb <- the per-vertex columns of
 * (D W_high)^T y2. With check, also the group half of the certificate of (Xbar, the new y2),
 * nu |a| + <y2, a>, into gap_v and nu |a| into energy_v (pd_primal adds the entry half). */
__kernel void pd_dual(int n, int q, __global const REAL *Ht, __global const REAL *Xb, __global REAL *y2,
                      __global const int *offsets, __global const int *nbrs, __global const int *regular,
                      __global const REAL *params, __global const REAL *steps, int it, int group,
                      __global REAL *cb, int check, __global ACC *gap_v, __global ACC *energy_v) {
    int v = get_global_id(0);
    if (v >= n) return;
    REAL sigma = steps[it * N_STEPS + S_SIGMA], nu = params[P_NU], wodd = params[P_WODD];
    int deg = offsets[v + 1] - offsets[v];
    int reg = regular[v];
    ACC total = 0, norms = 0, asq = 0, cross = 0;
    for (int b = 0; b < q; ++b) {
        real3 h[6], a[6];
        total += eta_and_coeffs(Ht, Xb, q, y2, offsets, nbrs, regular, sigma, nu, wodd, group, v, b, h, a);
        for (int r = 0; r < 6; ++r) STORE(h[r], y2, LANE(v, b) * 6 + r);
        if (check) {
            ACC sb;
            norms += group_norms(group, a, &sb);
            asq += sb;
            for (int r = 0; r < 6; ++r) cross += lane_dot64(h[r], a[r]);
        }
        store_columns(cb, q, v, b, reg, deg, wodd, h); /* scales h's odd rows */
    }
    if (group == GROUP_VERTEX) {
        REAL f = ball_factor(total, nu);
        if (f < (REAL)1) {
            scale_columns(cb, q, v, f);
            for (int b = 0; b < q; ++b)
                for (int r = 0; r < 6; ++r) {
                    size_t i = LANE(v, b) * 6 + r;
                    STORE(f * LOAD(y2, i), y2, i);
                }
            cross *= (ACC)f;
        }
        norms = sqrt(asq);
    }
    if (check) {
        ACC e = (ACC)nu * norms;
        gap_v[v] = e + cross;
        energy_v[v] = e;
    }
}

/* X+ = prox_{tau G}(X - tau K^T y) in closed form for the displacement X (G(X) = w1|X| + lam/2 X^2),
 * Xbar = X+ + theta (X+ - X); K^T y is gathered. With check, before Xbar is overwritten: Xc <- Xbar,
 * and the entry half of the certificate of (Xbar, y2), g(z) + g*(w) - w z with z = Xbar and
 * w = (D W_high)^T y2 (as in pd_gap), added to gap_v and written to entry_v (the solver balances the
 * steps by the two halves), and g(z) added to energy_v. */
__kernel void pd_primal(int n, int q, __global const REAL *cb, __global const int *offsets,
                        __global const int *nbrs, __global const int *rcode, __global const REAL *params,
                        __global const REAL *steps, int it, __global REAL *X, __global REAL *Xb, int check,
                        __global ACC *gap_v, __global ACC *energy_v, __global REAL *Xc,
                        __global ACC *entry_v) {
    int v = get_global_id(0);
    if (v >= n) return;
    REAL tau = steps[it * N_STEPS + S_TAU], theta = steps[it * N_STEPS + S_THETA];
    REAL lam = params[P_LAM], w1 = params[P_W1];
    REAL shrink = (REAL)1 / ((REAL)1 + tau * lam);
    ACC fid = 0, rest = 0;
    for (int b = 0; b < q; ++b) {
        size_t i = LANE(v, b);
        real3 wt = gather_columns(cb, q, offsets, nbrs, rcode, v, b);
        real3 x = LOAD(X, i);
        if (check) {
            real3 z = LOAD(Xb, i);
            STORE(z, Xc, i);
            fid += entry_terms(z, wt, w1, (ACC)lam, &rest);
        }
        real3 xn = lane_soft(shrink * (x + tau * wt), tau * w1 * shrink);
        STORE(xn + theta * (xn - x), Xb, i);
        STORE(xn, X, i);
    }
    if (check) {
        entry_v[v] = fid + rest;
        gap_v[v] += fid + rest;
        energy_v[v] += fid;
    }
}

/* Per vertex, the duality gap of (X, y) as two Fenchel-Young sums of non-negative terms, and
 * E(X) at v (see warp_kernels.pd_gap). Needs lam > 0 and cb holding y2's columns. */
__kernel void pd_gap(int n, int q, __global const REAL *Ht, __global const REAL *X, __global const REAL *cb,
                     __global const REAL *y2, __global const int *offsets, __global const int *nbrs,
                     __global const int *regular, __global const int *rcode, __global const REAL *params,
                     int group, __global ACC *gap_v, __global ACC *energy_v) {
    int v = get_global_id(0);
    if (v >= n) return;
    REAL nu = params[P_NU], w1 = params[P_W1], wodd = params[P_WODD];
    ACC lam = (ACC)params[P_LAM];
    ACC fid = 0, conj = 0, cross = 0, reg = 0, hsq = 0;
    for (int b = 0; b < q; ++b) {
        size_t i = LANE(v, b);
        fid += entry_terms(LOAD(X, i), gather_columns(cb, q, offsets, nbrs, rcode, v, b), w1, lam, &conj);
        real3 h[6];
        weighted_high_coeffs(Ht, X, q, offsets, nbrs, regular, wodd, v, b, h);
        ACC sb;
        reg += group_norms(group, h, &sb);
        hsq += sb;
        for (int r = 0; r < 6; ++r) cross += lane_dot64(LOAD(y2, i * 6 + r), h[r]);
    }
    if (group == GROUP_VERTEX) reg = sqrt(hsq);
    ACC e = fid + (ACC)nu * reg;
    gap_v[v] = e + conj + cross;
    energy_v[v] = e;
}

/* ------------------------------------------------------------------ refine stages */
/* The stages after the solve on vertex positions, one lane each (q = 1), in the solver's frame
 * (see warp_kernels.py; warpframe/refine.py is their float64 oracle). */

/* P = S~ + X, the solved positions; S~ itself at the vertices fixed marks (a pinned rim). */
__kernel void refine_start(int n, __global const REAL *St, __global const REAL *X, __global const int *fixed,
                           __global REAL *P) {
    int v = get_global_id(0);
    if (v >= n) return;
    STORE(fixed[v] != 0 ? LOAD(St, v) : LOAD(St, v) + LOAD(X, v), P, v);
}

/* Area-weighted unit vertex normals of P (zero where undefined) over v's faces
 * vf_faces[vf_offsets[v] .. vf_offsets[v + 1]), whose corners are tri[3f .. 3f + 3). */
__kernel void vertex_normals(int n, __global const REAL *P, __global const int *vf_offsets,
                             __global const int *vf_faces, __global const int *tri, __global REAL *N) {
    int v = get_global_id(0);
    if (v >= n) return;
    real3 s = (real3)(0);
    REAL t = 0;
    for (int k = vf_offsets[v]; k < vf_offsets[v + 1]; ++k) {
        int f = vf_faces[k];
        real3 a = LOAD(P, tri[3 * f]);
        real3 c = cross(LOAD(P, tri[3 * f + 1]) - a, LOAD(P, tri[3 * f + 2]) - a);
        s += c;
        t += length(c);
    }
    REAL r = length(s);
    STORE(r > (REAL)NORMAL_CANCEL * t ? s / r : (real3)(0), N, v);
}

/* out = S~ + N N^T (P - S~): only the motion along the vertex normal N; P where N is zero. */
__kernel void normal_displacement(int n, __global const REAL *St, __global const REAL *P, __global const REAL *N,
                                  __global REAL *out) {
    int v = get_global_id(0);
    if (v >= n) return;
    real3 nv = LOAD(N, v), p = LOAD(P, v);
    if (dot(nv, nv) > (REAL)0) {
        real3 s = LOAD(St, v);
        p = s + dot(nv, p - s) * nv;
    }
    STORE(p, out, v);
}

/* c^p: `squarings` squarings of c when p = 2^squarings (the host's power_squarings), else pow,
 * which PoCL evaluates about a hundred times slower than a product (1 for p = 0, the uniform
 * weights, without it). The squarings run in ACC (double where the device has it): in float32
 * each would double the relative error, seven roundings' worth for the default 8, where pow
 * makes one. */
static inline REAL sharp_power(REAL c, REAL p, int squarings) {
    if (squarings < 0) return p == (REAL)0 ? (REAL)1 : pow(c, p);
    ACC r = c;
    for (int i = 0; i < squarings; ++i) r *= r;
    return (REAL)r;
}

/* The polish's neighbour weights max(n_v . n_j, 0)^sharpness + 1e-12, each row divided by its
 * sum, at v's CSR positions offsets[v] + j (in either table layout); sharpness 0: uniform. */
__kernel void umbrella_weights(int n, __global const REAL *N, __global const int *offsets, __global const int *nbrs,
                               REAL sharpness, int squarings, __global REAL *wts) {
    int v = get_global_id(0);
    if (v >= n) return;
    int row = row_of(offsets, nbrs, v), start = offsets[v], deg = offsets[v + 1] - start;
    real3 nv = LOAD(N, v);
    REAL total = 0;
    for (int j = 0; j < deg; ++j) {
        REAL c = clamp(dot(nv, LOAD(N, nbrs[entry_at(v, j, row)])), (REAL)0, (REAL)1);
        REAL w = sharp_power(c, sharpness, squarings) + (REAL)1e-12;
        wts[start + j] = w;
        total += w;
    }
    for (int j = 0; j < deg; ++j) wts[start + j] /= total;
}

/* out = P + c (sum_j w_vj P_j - P) at the vertices that move (valence > 0, not fixed), P
 * elsewhere: one half of a Taubin lambda|mu step. */
__kernel void taubin_step(int n, __global const REAL *P, __global const int *offsets, __global const int *nbrs,
                          __global const REAL *wts, __global const int *fixed, REAL c, __global REAL *out) {
    int v = get_global_id(0);
    if (v >= n) return;
    real3 p = LOAD(P, v);
    int start = offsets[v], deg = offsets[v + 1] - start;
    if (deg > 0 && fixed[v] == 0) {
        int row = row_of(offsets, nbrs, v);
        real3 m = (real3)(0);
        for (int j = 0; j < deg; ++j) m += wts[start + j] * LOAD(P, nbrs[entry_at(v, j, row)]);
        p = p + c * (m - p);
    }
    STORE(p, out, v);
}

/* The whiteness guard's terms (warpframe.estimate.residual_correlation is their float64 oracle):
 * h_v = (St_v - P_v) . N_v, the height of the removed part along the vertex normal N of P,
 * and per vertex hh = h_v^2 and hp = h_v times the mean of h over v's neighbours (0 for an
 * isolated vertex). The neighbours' heights are formed where they are read. */
static inline REAL removed_height(__global const REAL *St, __global const REAL *P, __global const REAL *N, int v) {
    return dot(LOAD(St, v) - LOAD(P, v), LOAD(N, v));
}

__kernel void residual_products(int n, __global const REAL *St, __global const REAL *P, __global const REAL *N,
                                __global const int *offsets, __global const int *nbrs, __global ACC *hh,
                                __global ACC *hp) {
    int v = get_global_id(0);
    if (v >= n) return;
    ACC h = (ACC)removed_height(St, P, N, v);
    int deg = offsets[v + 1] - offsets[v];
    ACC m = 0;
    if (deg > 0) {
        int row = row_of(offsets, nbrs, v);
        for (int j = 0; j < deg; ++j) m += (ACC)removed_height(St, P, N, nbrs[entry_at(v, j, row)]);
        m /= (ACC)deg;
    }
    hh[v] = h * h;
    hp[v] = h * m;
}

/* ------------------------------------------------------------------ normal filtering */
/* Bilateral normal filtering over the faces that share an edge, then the vertex update that
 * fits the mesh to the filtered normals (warpframe/normal_filter.py is their float64 oracle;
 * one lane each, in the solver's frame). fa_offsets/fa_faces: each face's edge neighbours as
 * CSR rows. */

/* Unit normal (zero for a zero-area face), area and centroid of each face of P. */
__kernel void face_geometry(int m, __global const REAL *P, __global const int *tri, __global REAL *FN,
                            __global REAL *FA, __global REAL *FC) {
    int f = get_global_id(0);
    if (f >= m) return;
    real3 a = LOAD(P, tri[3 * f]), b = LOAD(P, tri[3 * f + 1]), c = LOAD(P, tri[3 * f + 2]);
    real3 s = cross(b - a, c - a);
    REAL r = length(s);
    STORE(r > (REAL)0 ? s / r : (real3)(0), FN, f);
    FA[f] = (REAL)0.5 * r;
    STORE((a + b + c) / (REAL)3, FC, f);
}

/* dsum[f] = sum over f's edge neighbours g of ||c_f - c_g||: the host divides the sums of a
 * component by its entries for the spatial sigma's unit. */
__kernel void face_spacing(int m, __global const REAL *FC, __global const int *fa_offsets,
                           __global const int *fa_faces, __global ACC *dsum) {
    int f = get_global_id(0);
    if (f >= m) return;
    real3 c = LOAD(FC, f);
    ACC s = 0;
    for (int k = fa_offsets[f]; k < fa_offsets[f + 1]; ++k) s += (ACC)length(c - LOAD(FC, fa_faces[k]));
    dsum[f] = s;
}

/* out_i = normalize(sum_j A_j exp(-||c_i - c_j||^2 / 2 sigma_i^2) exp(-||n_i - n_j||^2 / 2 sigma_r^2) n_j)
 * over i's edge neighbours j (areas and centroids of the mesh the filter started from); n_i
 * where the sum vanishes. */
__kernel void bilateral_normals(int m, __global const REAL *FN, __global const REAL *FA, __global const REAL *FC,
                                __global const int *fa_offsets, __global const int *fa_faces,
                                __global const REAL *sigma, REAL sigma_r, __global REAL *out) {
    int i = get_global_id(0);
    if (i >= m) return;
    real3 ni = LOAD(FN, i), ci = LOAD(FC, i), s = (real3)(0);
    REAL ks = (REAL)-0.5 / (sigma[i] * sigma[i]), kr = (REAL)-0.5 / (sigma_r * sigma_r);
    for (int k = fa_offsets[i]; k < fa_offsets[i + 1]; ++k) {
        int j = fa_faces[k];
        real3 nj = LOAD(FN, j), dc = ci - LOAD(FC, j), dn = ni - nj;
        s += FA[j] * exp(ks * dot(dc, dc) + kr * dot(dn, dn)) * nj;
    }
    REAL r = length(s);
    STORE(r > (REAL)0 ? s / r : ni, out, i);
}

/* d[f] = n_f . c_f, the offset of face f's plane, with c_f the centroid of P. */
__kernel void face_plane(int m, __global const REAL *P, __global const int *tri, __global const REAL *FN,
                         __global REAL *d) {
    int f = get_global_id(0);
    if (f >= m) return;
    real3 c = (LOAD(P, tri[3 * f]) + LOAD(P, tri[3 * f + 1]) + LOAD(P, tri[3 * f + 2])) / (REAL)3;
    d[f] = dot(LOAD(FN, f), c);
}

/* One Jacobi sweep of the vertex update: out_v = p_v + (1/|F_v|) sum_f n_f (d_f - n_f . p_v) over
 * v's faces; p_v at a fixed vertex and at one without faces. */
__kernel void plane_update(int n, __global const REAL *P, __global const int *vf_offsets,
                           __global const int *vf_faces, __global const REAL *FN, __global const REAL *d,
                           __global const int *fixed, __global REAL *out) {
    int v = get_global_id(0);
    if (v >= n) return;
    real3 p = LOAD(P, v);
    int start = vf_offsets[v], deg = vf_offsets[v + 1] - start;
    if (deg > 0 && fixed[v] == 0) {
        real3 s = (real3)(0);
        for (int k = start; k < start + deg; ++k) {
            int f = vf_faces[k];
            real3 nf = LOAD(FN, f);
            s += (d[f] - dot(nf, p)) * nf;
        }
        p += s / (REAL)deg;
    }
    STORE(p, out, v);
}

/* ------------------------------------------------------------------ Lanczos */
/* Three Lanczos recurrences at once, one per component of a lane (the operator norm's three
 * random starts); coef = [a0, a1, a2, b0, b1, b2, s0, s1, s2], written by the host. */

/* d_c[v] = x[v]_c w[v]_c: the terms of alpha_c = x_c^T w_c. */
__kernel void lanczos_dots(int n, __global const REAL *x, __global const REAL *w, __global ACC *d0,
                           __global ACC *d1, __global ACC *d2) {
    int v = get_global_id(0);
    if (v >= n) return;
    real3 a = vload3(v, x), b = vload3(v, w);
    d0[v] = (ACC)a.x * (ACC)b.x;
    d1[v] = (ACC)a.y * (ACC)b.y;
    d2[v] = (ACC)a.z * (ACC)b.z;
}

/* w <- w - alpha o x - beta o prev, column by column; d_c[v] = w[v]_c^2, the terms of the next
 * beta_c^2. */
__kernel void lanczos_update(int n, __global REAL *w, __global const REAL *x, __global const REAL *prev,
                             __global const REAL *coef, __global ACC *d0, __global ACC *d1, __global ACC *d2) {
    int v = get_global_id(0);
    if (v >= n) return;
    real3 a = vload3(v, x), p = vload3(v, prev), r = vload3(v, w);
    real3 alpha = (real3)(coef[0], coef[1], coef[2]), beta = (real3)(coef[3], coef[4], coef[5]);
    r = r - alpha * a - beta * p;
    vstore3(r, v, w);
    d0[v] = (ACC)r.x * (ACC)r.x;
    d1[v] = (ACC)r.y * (ACC)r.y;
    d2[v] = (ACC)r.z * (ACC)r.z;
}

/* w <- w o s, column by column (s_c = 1 / beta_c, or 1 where beta_c = 0). */
__kernel void lanczos_scale(int n, __global REAL *w, __global const REAL *coef) {
    int v = get_global_id(0);
    if (v >= n) return;
    vstore3(vload3(v, w) * (real3)(coef[6], coef[7], coef[8]), v, w);
}

/* ------------------------------------------------------------------ small helpers */

/* out[c] = sum x[c*block : (c+1)*block] over the first n entries of x, in a fixed order; one
 * work-item per block. */
__kernel void block_sum(int n, int block, __global const ACC *x, __global ACC *out) {
    int c = get_global_id(0);
    int start = c * block;
    if (start >= n) return;
    int end = min(start + block, n);
    ACC s = 0;
    for (int i = start; i < end; ++i) s += x[i];
    out[c] = s;
}
