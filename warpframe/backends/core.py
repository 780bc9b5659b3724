"""The device-solver core: the host side of ALM-APG on a device, written once for every device
backend (docs/design.md §3, §6).

A device backend (:mod:`.warp`, :mod:`.opencl`) only opens a :class:`Device`: an object with the
handful of primitives below (upload, download, launch, copy, capture, synchronise) over one
compiled kernel program. Everything else is here, once:

- :class:`DeviceMesh`: the renumbered CSR tables of one topology on one device;
- :class:`DeviceSolver`: the solver state (parameter vector, momentum, operator norm, the
  fused APG launches, the dual step, reductions, inspection in the caller's order);
- :class:`DeviceBackend`: the :class:`Backend` interface (one-shot operators, meshes, solvers)
  on top of a device factory.

The kernels of both sources have the same names and the same parameter lists, so a launch is
written once: ``dev.bind("prox_cols", n, [n, q, Yb, y2, ...])``. The parameter layout and the
group codes come from ``kernels/layout.py``, which both kernel sources read.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import scipy.sparse as sp

from ..kernels.filterbank import N_HIGH, N_ROWS, transposed_table
from ..kernels.layout import ELL_K, ELL_SLICE, GROUP_CODES, LAYOUTS, PARAM_INDEX, PARAMS, STEPS
from ..model import power_squarings, ritz_max, unit_columns
from ..normal_filter import component_means, face_adjacency
from ..options import check_choice
from ..topology import REGULAR, Topology, locality_permutation

#: Entries per block of the fixed-order partial sums.
BLOCK = 1024
#: Largest index a 32-bit signed kernel index can hold.
INT32_MAX = 2**31 - 1


# --------------------------------------------------------------------------- interfaces


class Launch(Protocol):
    """A kernel launch bound to its arguments, replayed cheaply."""

    def set(self, index: int, value) -> None: ...

    def run(self) -> None: ...


class Device(Protocol):
    """The primitives a device backend implements over one compiled program and one precision.

    Arrays are opaque handles. Lane arrays hold 3-vectors: their host form is ``(..., 3)`` of
    :attr:`real`. Kernel arguments are handles, Python ints (32-bit in the kernels) and
    floats of the working precision.
    """

    name: str  #: e.g. "cpu", "cuda:0", "opencl:<device name>"
    real: type  #: working precision, np.float32 or np.float64
    acc: type  #: precision of the reductions' partial sums
    layout: str  #: the neighbour-table layout its kernels read, "csr" or "hyb" (kernels/layout.py)

    def array(self, a: np.ndarray) -> Any: ...  # upload as it is (tables, parameters)

    def lanes(self, a: np.ndarray) -> Any: ...  # upload (..., 3) lanes of `real`

    def zeros(self, shape: tuple, dtype, *, lanes: bool = False) -> Any: ...

    def read(self, h) -> np.ndarray: ...  # download (lanes come back as (..., 3))

    def write(self, h, a: np.ndarray) -> None: ...  # host -> an existing device array

    def copy(self, dst, src) -> None: ...

    def bind(self, kernel: str, size: int, args: list) -> Launch: ...

    def captured(self, cache: dict, key, fn) -> None: ...  # run fn; a graph-capable device captures it into cache[key] once and replays

    def synchronize(self) -> None: ...

    def nbytes(self, h) -> int: ...


class SolverState(Protocol):
    """The interface :mod:`warpframe.solver` drives, implemented by :class:`DeviceSolver` and
    by the NumPy oracle (:class:`warpframe.backends.numpy_ref.SolverState`).

    Host arrays are float64 in the caller's vertex order.
    """

    device_name: str

    def op_norm_sq(self, steps: int = 15, seed: int = 0) -> float: ...  # ‖W_high‖², Lanczos

    def apg(self, sigma: float, tau: float, iters: int) -> None: ...

    def dual_update(self, sigma: float) -> tuple[float, float]: ...  # (Σ residual², energy)

    def pd_iterations(self, steps: np.ndarray, certify: bool = False) -> None: ...  # one row (σ, τ, θ) each

    def certificate(self) -> tuple[float, float, float]: ...  # (gap, energy, gap's entry half) of the pair (X̄, y2)

    def gap(self) -> tuple[float, float]: ...  # (duality gap, energy) of the current iterate and y2

    def energy(self) -> float: ...  # E(X) of the current iterate

    def result(self) -> np.ndarray: ...  # (n, d)

    def dual(self) -> tuple[np.ndarray, np.ndarray]: ...  # (y1 (n, d), y2 (n, 6, d))

    def set_dual(self, y1: np.ndarray, y2: np.ndarray) -> None: ...

    def retarget(self, *, lam: float, nu: float) -> None: ...  # new λ, ν; the iterate and dual stay (a warm start)

    def high_pass(self) -> None: ...  # W_high of the current iterate, on the device (benchmarks)

    def high_pass_adjoint(self) -> None: ...  # W_highᵀ of the last high_pass (benchmarks)

    def synchronize(self) -> None: ...

    def device_bytes(self) -> int: ...


class Backend(Protocol):
    """What :func:`warpframe.backends.get` returns."""

    name: str

    def analysis(self, topo: Topology, S: np.ndarray, *, device=None, dtype=None) -> np.ndarray: ...

    def adjoint(self, topo: Topology, alpha: np.ndarray, *, device=None, dtype=None) -> np.ndarray: ...

    def mesh(self, topo: Topology, *, device=None, dtype=None, reorder: bool = True, layout=None) -> Any: ...

    def solver(self, mesh, S_noisy: np.ndarray, *, lam, nu, w1, group, odd_weight) -> SolverState: ...


# --------------------------------------------------------------------------- host-side helpers


def lanes(d: int) -> int:
    """Number of 3-vector lanes that hold d columns."""
    return (int(d) + 2) // 3


def to_lanes(A: np.ndarray, np_dtype) -> np.ndarray:
    """(n, d) -> (n, q, 3), zero-padded; (n, R, d) -> (n, q, R, 3)."""
    d = A.shape[-1]
    q = lanes(d)
    pad = np.zeros(A.shape[:-1] + (3 * q,), dtype=np_dtype)
    pad[..., :d] = A
    if A.ndim == 2:
        return pad.reshape(A.shape[0], q, 3)
    return np.ascontiguousarray(pad.reshape(A.shape[0], A.shape[1], q, 3).transpose(0, 2, 1, 3))


def from_lanes(L: np.ndarray, d: int) -> np.ndarray:
    """The inverse of :func:`to_lanes`, in float64."""
    if L.ndim == 3:
        return L.reshape(L.shape[0], -1)[:, :d].astype(np.float64)
    n, q, R, _ = L.shape
    return L.transpose(0, 2, 1, 3).reshape(n, R, 3 * q)[:, :, :d].astype(np.float64)


def reverse_codes(topo: Topology) -> np.ndarray:
    """(2E,) int32: for entry p of m with neighbour k, m's slot in k's ring if k is regular,
    else ``-valence(k)``. One integer tells the adjoint gather which filter column to use."""
    nb = topo.neighbors  # int32 throughout (check_index_range): half the bytes of int64
    slot = topo.reverse - np.take(topo.offsets.astype(np.int32), nb)  # np.take: docs/design.md §7
    reg = np.take(topo.kind, nb) == REGULAR
    return np.where(reg, slot, -np.take(topo.valence, nb)).astype(np.int32, copy=False)


def stable_groups(keys: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (n+1,), positions): the positions of ``keys`` (integers in [0, n)) grouped by
    key as CSR rows, each row in position order: a stable counting sort, by SciPy's compressed
    assembly, in 32-bit indices (which SciPy keeps: half the traffic of 64-bit ones). At 655k
    vertices it orders the 1.3M faces by their lowest corner in 14 ms, where a stable argsort
    took 49 ms."""
    g = sp.csr_array((np.ones(len(keys), dtype=np.int8), (keys, np.arange(len(keys), dtype=np.int32))),
                     shape=(n, max(len(keys), 1)))
    return g.indptr, g.indices


def resolve_layout(layout, default: str) -> str:
    """The neighbour-table layout a device opens with: ``default`` (the backend's measured
    choice) for None, else ``layout``, checked against ``kernels/layout.LAYOUTS``."""
    return default if layout is None else check_choice(layout, LAYOUTS, "layout")


def hybrid_table(offsets: np.ndarray, *columns: tuple[np.ndarray, int]) -> list[np.ndarray]:
    """Each ``(entries (2E,), fill)`` of CSR entries rewritten in the "hyb" layout that
    ``frame.cl``'s ``ell_slot``/``row_of``/``entry_at`` read (kernels/layout.py): ``ELL_K`` slots
    per vertex, column-major within slices of ``ELL_SLICE`` vertices, unused slots ``fill``; a
    vertex of valence above ``ELL_K`` keeps ``ELL_K − 1`` entries there and, in its last slot,
    ``−(s + 1)`` where ``s`` is the position of its other entries in the spill after the table.
    The positions are computed once for all the columns."""
    n = len(offsets) - 1
    deg = np.diff(offsets).astype(np.int64)
    spills = deg > ELL_K
    kept = np.where(spills, ELL_K - 1, deg)
    size = -(-n // ELL_SLICE) * ELL_K * ELL_SLICE
    spill_start = size + np.concatenate(([0], np.cumsum(deg - kept)[:-1])) if n else np.zeros(0, np.int64)
    v = np.repeat(np.arange(n, dtype=np.int64), deg)
    j = np.arange(int(offsets[-1]) if n else 0, dtype=np.int64) - offsets[v]

    def slot(v, j):
        return ((v // ELL_SLICE) * ELL_K + j) * ELL_SLICE + v % ELL_SLICE

    pos = np.where(j < kept[v], slot(v, j), spill_start[v] + j - kept[v])
    heavy = np.flatnonzero(spills)
    out = []
    for entries, fill in columns:
        table = np.full(size + int(np.sum(deg - kept)), fill, dtype=np.int32)
        table[pos] = entries
        table[slot(heavy, ELL_K - 1)] = -(spill_start[heavy] + 1)
        out.append(table)
    return out


def neighbour_tables(topo: Topology, layout: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(offsets, nbrs, rcode) int32 of ``topo`` in ``layout`` ("csr" or "hyb", kernels/layout.py):
    the CSR row pointers give every vertex's valence in both layouts."""
    offsets, nbrs, rcode = topo.offsets.astype(np.int32), topo.neighbors.astype(np.int32), reverse_codes(topo)
    if layout == "hyb":
        nbrs, rcode = hybrid_table(topo.offsets, (nbrs, -1), (rcode, 0))
    return offsets, nbrs, rcode


def momentum_coefficients(iters: int) -> np.ndarray:
    """β_j = (t_{j+1} − 1)/t_{j+2}, the extrapolation weight after APG step j (t_1 = 1)."""
    t = [1.0, 1.0]
    for _ in range(iters + 1):
        t.append((1.0 + np.sqrt(1.0 + 4.0 * t[-1] ** 2)) / 2.0)
    # t[1] = t_1 = 1 (t[0] is a placeholder)
    return np.array([(t[j + 1] - 1.0) / t[j + 2] for j in range(iters)])


def check_index_range(topo: Topology, d: int) -> None:
    """The kernels index tables and lanes with 32-bit ints: refuse a mesh whose indices overflow."""
    largest = max(topo.n_entries, topo.n_vertices * lanes(d) * N_ROWS)
    if largest >= INT32_MAX:
        raise ValueError(
            f"Mesh too large for 32-bit kernel indices ({topo.n_vertices} vertices, {topo.n_entries} "
            f"neighbour entries, {d} columns)."
        )


# --------------------------------------------------------------------------- the mesh on a device


class DeviceMesh:
    """The CSR tables of one topology on one device, renumbered for locality (reverse
    Cuthill–McKee) unless ``reorder`` is False; ``perm[new] = old``."""

    def __init__(self, dev: Device, topo: Topology, *, reorder: bool = True):
        check_index_range(topo, 1)
        self.dev = dev
        self.topo = topo
        self.perm, self._new_of_old = locality_permutation(topo) if reorder else (None, None)
        t = topo if self.perm is None else topo.permuted(self.perm)
        self.n = t.n_vertices
        self.offsets, self.nbrs, self.rcode = (dev.array(a) for a in neighbour_tables(t, dev.layout))
        self.regular = dev.array((t.kind == REGULAR).astype(np.int32))
        self.MT = dev.array(transposed_table(dev.real))
        self._faces = None
        self._face_pairs = None
        self.face_order = None  #: (m,) the caller's face at each device face, where they differ

    def face_tables(self):
        """(tri, vf_offsets, vf_faces) int32 on the device, built on first use: the faces'
        corners in the device's vertex order, and each vertex's faces as CSR rows (the refine
        stages' vertex normals, the normal filtering). With the vertices renumbered for
        locality, the faces are put in the order of their lowest corner too
        (:attr:`face_order`): a face's corners and a vertex's faces are then near in memory,
        which makes the face kernels 1.2–8 times faster at 655k vertices (docs/design.md §5)."""
        if self._faces is None:
            n, F = self.n, self.topo.faces
            if 3 * len(F) >= INT32_MAX:
                raise ValueError(f"Mesh too large for 32-bit kernel indices ({len(F)} faces).")
            tri = (F if self._new_of_old is None else self._new_of_old[F]).astype(np.int32)
            if self.perm is not None:
                self.face_order = stable_groups(np.minimum(np.minimum(tri[:, 0], tri[:, 1]), tri[:, 2]), n)[1]
                tri = np.take(tri, self.face_order, axis=0)
            corners = tri.reshape(-1)
            corner_offsets, by_vertex = stable_groups(corners, n)  # each vertex's corners, in face order
            tables = (corners, corner_offsets, by_vertex // 3)
            self._faces = tuple(self.dev.array(a.astype(np.int32, copy=False)) for a in tables)
        return self._faces

    def face_pair_tables(self):
        """(fa_offsets, fa_faces, held) int32 on the device and (label, count) on the host, built on
        first use, or None where no two faces share an edge: each face's edge neighbours as CSR
        rows (:func:`~warpframe.normal_filter.face_adjacency`, in the device's face order), the
        vertices of open boundaries (the normal filtering holds them), each face's component and
        its number of edge neighbours."""
        if self._face_pairs is None:
            self.face_tables()  # the faces' device order
            adj, rim = face_adjacency(self.topo, self.face_order)
            if not adj.nnz:
                self._face_pairs = ()
            else:
                label = self.topo.components()[1][self.topo.faces[:, 0]]
                tables = (adj.indptr, adj.indices, self.to_device_order(rim))
                self._face_pairs = (tuple(self.dev.array(a.astype(np.int32)) for a in tables)
                                    + (label if self.face_order is None else label[self.face_order],
                                       np.diff(adj.indptr)))
        return self._face_pairs or None

    def filter_normals(self, S: np.ndarray, iterations: int, *, sweeps: int, sigma_s: float,
                       sigma_r: float) -> np.ndarray:
        """The normal filtering of :func:`warpframe.refine.filter_normals` (its float64 oracle,
        :func:`~warpframe.normal_filter.bilateral_filter`) on the device, from (n, 3) positions
        ``S`` in the caller's order, in a frame where the working precision holds them well:
        ``iterations`` of bilateral normal filtering over the faces that share an edge (σ_s in
        each component's mean distance between the centroids of edge-adjacent faces), then
        ``sweeps`` of the vertex update with the open boundaries held. Returns the (n, 3)
        float64 displacement of the filtered positions from ``S`` in the working precision,
        which is exact (0 at a vertex that does not move)."""
        dev, n, m = self.dev, self.n, len(self.topo.faces)
        if iterations <= 0:  # nothing to filter: no tables to build
            return np.zeros((len(S), 3))
        tables = self.face_pair_tables()
        if tables is None:
            return np.zeros((len(S), 3))
        fa_offsets, fa_faces, held = tables[:3]
        tri, vf_offsets, vf_faces = self.face_tables()
        S32 = to_lanes(self.to_device_order(np.asarray(S, dtype=np.float64)), dev.real)
        P, Q = dev.lanes(S32), dev.zeros((n, 1), dev.real, lanes=True)
        FN, FN2, FC = (dev.zeros((m, 1), dev.real, lanes=True) for _ in range(3))
        FA, plane, sigma = (dev.zeros(m, dev.real) for _ in range(3))
        dev.bind("face_geometry", m, [m, P, tri, FN, FA, FC]).run()
        dev.write(sigma, (sigma_s * self._component_spacing(FC)).astype(dev.real))
        for _ in range(iterations):
            dev.bind("bilateral_normals", m, [m, FN, FA, FC, fa_offsets, fa_faces, sigma, float(sigma_r), FN2]).run()
            FN, FN2 = FN2, FN
        steps = [(dev.bind("face_plane", m, [m, a, tri, FN, plane]),
                  dev.bind("plane_update", n, [n, a, vf_offsets, vf_faces, FN, plane, held, b]))
                 for a, b in ((P, Q), (Q, P))]
        for i in range(sweeps):
            for launch in steps[i % 2]:
                launch.run()
        moved = dev.read(Q if sweeps % 2 else P).reshape(n, 1, 3).astype(np.float64) - S32
        return self.to_caller_order(from_lanes(moved, 3))

    def residual_correlation(self, noisy: np.ndarray, denoised: np.ndarray) -> float:
        """:func:`~warpframe.estimate.residual_correlation` (its float64 oracle) on the device,
        from (n, 3) positions in the caller's order, in a frame where the working precision
        holds them well and each component is in its own unit (the solver's frame, where the
        oracle's per-component edge lengths are that unit): ``Σ hᵢ (P h)ᵢ / Σ hᵢ²`` with h the
        heights of ``noisy − denoised`` along the vertex normals of ``denoised``, summed in
        float64 where the device has it. The whiteness guard's test after each solve."""
        dev, n = self.dev, self.n
        tri, vf_offsets, vf_faces = self.face_tables()
        St, P = self.upload(np.asarray(noisy, dtype=np.float64)), self.upload(np.asarray(denoised, dtype=np.float64))
        N = dev.zeros((n, 1), dev.real, lanes=True)
        hh, hp = dev.zeros(n, dev.acc), dev.zeros(n, dev.acc)
        dev.bind("vertex_normals", n, [n, P, vf_offsets, vf_faces, tri, N]).run()
        dev.bind("residual_products", n, [n, St, P, N, self.offsets, self.nbrs, hh, hp]).run()
        reduce = Reduction(dev, n)
        total = reduce(hh)
        return reduce(hp) / total if total > 0.0 else 0.0

    def _component_spacing(self, FC) -> np.ndarray:
        """Per device face, the mean distance between the centroids ``FC`` of the faces that share
        an edge in its component (:func:`~warpframe.normal_filter.component_distances`: 1 where
        that mean is 0), from each face's summed distances to its edge neighbours (every pair
        counted from both sides, in the sums and in the counts alike)."""
        fa_offsets, fa_faces, _, label, count = self.face_pair_tables()
        m = len(label)
        spacing = self.dev.zeros(m, self.dev.acc)
        self.dev.bind("face_spacing", m, [m, FC, fa_offsets, fa_faces, spacing]).run()
        return component_means(label, label, self.dev.read(spacing).astype(np.float64), counts=count)

    def to_device_order(self, a: np.ndarray) -> np.ndarray:
        """Rows of ``a`` (caller's order) in the device's order. ``np.take`` gathers rows 3 times
        faster than ``a[perm]`` (37 against 115 ms for (655k, 3) float64; docs/design.md §7)."""
        return a if self.perm is None else np.take(a, self.perm, axis=0)

    def to_caller_order(self, a: np.ndarray) -> np.ndarray:
        """Rows of ``a`` (device's order) in the caller's order, gathered as in :meth:`to_device_order`."""
        return a if self.perm is None else np.take(a, self._new_of_old, axis=0)

    def upload(self, A: np.ndarray):
        """(n, d) or (n, R, d) host values in the caller's order -> device lanes."""
        return self.dev.lanes(to_lanes(self.to_device_order(A), self.dev.real))

    def download(self, h, d: int) -> np.ndarray:
        """Device lanes -> (n, d) or (n, R, d) float64 in the caller's order."""
        return self.to_caller_order(from_lanes(self.dev.read(h), d))

    def nbytes(self) -> int:
        tables = (self.offsets, self.nbrs, self.rcode, self.regular, self.MT) + (self._faces or ()) \
            + (self._face_pairs or ())[:3]
        return sum(self.dev.nbytes(h) for h in tables)

    # one-shot operators (Frame): W and Wᵀ with all seven rows
    def analysis(self, S: np.ndarray) -> np.ndarray:
        n, d = S.shape
        check_index_range(self.topo, d)
        out = self.dev.zeros((n, lanes(d), N_ROWS), self.dev.real, lanes=True)
        self.dev.bind("analysis", n, [n, lanes(d), self.upload(S), self.offsets, self.nbrs, self.regular, out]).run()
        return self.download(out, d)

    def adjoint(self, alpha: np.ndarray) -> np.ndarray:
        n, _, d = alpha.shape
        check_index_range(self.topo, d)
        out = self.dev.zeros((n, lanes(d)), self.dev.real, lanes=True)
        self.dev.bind("adjoint", n, [n, lanes(d), self.upload(alpha), self.MT, self.offsets, self.nbrs, self.rcode,
                                     out]).run()
        return self.download(out, d)

    def op_norm_sq(self, steps: int = 15, seed: int = 0) -> float:
        """‖W_high‖², as :func:`~warpframe.model.largest_eigenvalue` on W_highᵀ W_high gives it,
        with every vector on the device: three random columns in one lane, each step's two dot
        products per column summed in blocks on the device (in float64 where it has it) and the
        host reading only the block sums (n/1024 numbers each); the tridiagonals' largest Ritz
        value on the host (:func:`~warpframe.model.ritz_max`). Each step forms W_highᵀ W_high x as
        the solver's dual step does, from per-vertex columns of W_high x gathered one lane per
        neighbour (``high_pass_columns``, ``gather_adjoint``): at 655k on PoCL 24 ms against
        53–66 ms for ``high_pass`` and ``high_pass_adjoint``. Runs in the device's vertex order:
        the renumbered operator has the same spectrum. Nothing of size n crosses to the host
        after the starts, which on a GPU at 10M vertices would be 15 round trips of 120 MB and
        float64 work on the host."""
        dev, n = self.dev, self.n
        x0 = unit_columns(np.random.default_rng(seed).standard_normal((n, 3)))
        vec = [dev.lanes(x0.reshape(n, 1, 3)), dev.zeros((n, 1), dev.real, lanes=True),
               dev.zeros((n, 1), dev.real, lanes=True)]
        cb = dev.zeros((n, 1, N_ROWS), dev.real, lanes=True)  # the columns of W_high x, gathered for W_highᵀ
        d = [dev.zeros(n, dev.acc) for _ in range(3)]
        coef_host = np.zeros(9, dtype=dev.real)
        coef = dev.array(coef_host)
        reduce = Reduction(dev, n)
        rotations = []  # (x, prev, w) step by step: prev <- x, x <- w, w <- the old prev
        for xi, pi, wi in ((0, 1, 2), (2, 0, 1), (1, 2, 0)):
            x, prev, w = vec[xi], vec[pi], vec[wi]
            rotations.append((
                dev.bind("high_pass_columns", n, [n, 1, x, self.offsets, self.nbrs, self.regular, cb]),
                dev.bind("gather_adjoint", n, [n, 1, cb, self.offsets, self.nbrs, self.rcode, w]),
                dev.bind("lanczos_dots", n, [n, x, w, *d]),
                dev.bind("lanczos_update", n, [n, w, x, prev, coef, *d]),
                dev.bind("lanczos_scale", n, [n, w, coef])))
        alphas, betas, beta = [], [], np.zeros(3)
        for k in range(steps):
            W, Wt, dots, update, scale = rotations[k % 3]
            W.run()
            Wt.run()
            dots.run()
            alpha = np.array([reduce(dc) for dc in d])
            coef_host[:3], coef_host[3:6] = alpha, beta
            dev.write(coef, coef_host)
            update.run()
            beta = np.sqrt(np.array([reduce(dc) for dc in d]))
            alphas.append(alpha)
            betas.append(beta)
            # a closed column (β = 0, or below the working precision's smallest normal, whose
            # reciprocal would overflow) goes on unscaled, as the host recurrence's does at β = 0
            coef_host[6:] = 1.0 / np.where(beta > np.finfo(dev.real).tiny, beta, 1.0)
            dev.write(coef, coef_host)
            scale.run()
        return ritz_max(alphas, betas)


class Reduction:
    """Σ of a per-vertex accumulator array: fixed blocks on the device, then the host. The
    block-sum launch is bound once per array."""

    def __init__(self, dev: Device, n: int):
        self.dev, self.n = dev, n
        self.nblocks = (n + BLOCK - 1) // BLOCK
        self.partial = dev.zeros(self.nblocks, dev.acc)
        self._launches: dict = {}

    def __call__(self, per_vertex) -> float:
        launch = self._launches.get(id(per_vertex))
        if launch is None:
            launch = self._launches[id(per_vertex)] = self.dev.bind(
                "block_sum", self.nblocks, [self.n, BLOCK, per_vertex, self.partial])
        launch.run()
        return float(np.sum(self.dev.read(self.partial)))


# --------------------------------------------------------------------------- the solver state


class DeviceSolver:
    """The solver state of one solve on a :class:`DeviceMesh` (docs/design.md §3, §3b, §6).

    The device iterates on the displacement ``X = S − S̃``, starting at 0, and holds
    ``Ht = W_high S̃`` in place of S̃: the fidelity terms then work on small numbers, so float32
    does not lose the noise against the coordinates; :meth:`result` adds S̃ back in float64.
    Device arrays are allocated once; the inner loop launches two fused kernels per iteration
    and never synchronises with the host (on CUDA it is captured once as a graph and replayed).
    The host reads two small partial-sum arrays once per outer iteration.
    """

    def __init__(self, mesh: DeviceMesh, S_noisy: np.ndarray, *, lam, nu, w1, group, odd_weight):
        dev = self.dev = mesh.dev
        self.mesh, self.device_name = mesh, dev.name
        n, d = S_noisy.shape
        check_index_range(mesh.topo, d)
        self.n, self.d, self.q = n, d, lanes(d)
        self.S_noisy = np.asarray(S_noisy, dtype=np.float64)
        self.Ht = self._noisy_high_pass(mesh, self.S_noisy)
        self.X = dev.zeros((n, self.q), dev.real, lanes=True)
        self.Yb = dev.zeros((n, self.q), dev.real, lanes=True)
        self.y1 = dev.zeros((n, self.q), dev.real, lanes=True)
        self.y2 = dev.zeros((n, self.q, N_HIGH), dev.real, lanes=True)
        self.cb = dev.zeros((n, self.q, N_ROWS), dev.real, lanes=True)  # per-vertex adjoint columns
        self.res_v = dev.zeros(n, dev.acc)
        self.energy_v = dev.zeros(n, dev.acc)
        self.reduce = Reduction(dev, n)
        self.params_host = np.zeros(len(PARAMS), dtype=dev.real)
        for name, value in (("nu", nu), ("lam", lam), ("w1", w1), ("wodd", odd_weight)):
            self.params_host[PARAM_INDEX[name]] = value
        self.params = dev.array(self.params_host)
        self.group = GROUP_CODES[group]
        self.momentum = None
        self._scratch = None
        self._graphs: dict = {}  # captured launch sequences of this solve (CUDA), which hold its arrays
        self._steps = None  # device copy of the current block of primal-dual step rows
        self._xbar_from_x = True  # the next primal-dual block starts X̄ at X
        self._refine_input = None  # S̃ for the refine stages, uploaded on first use
        self._columns_of_y2 = False  # whether cb holds the columns of y2 itself (after pd_dual, dual_step)
        self.Xc = self.entry_v = None  # the last certified block's X̄ (before its last iteration), gap's entry half
        self._cert = None  # (gap, E, entry half) of Xc when the last block certified it: the solution is then Xc, not X
        self._bind_launches()

    @staticmethod
    def _noisy_high_pass(mesh: DeviceMesh, S_noisy: np.ndarray):
        """Ht = W_high S̃ on the device (``noisy_high_pass``), from S̃ split into its rounding S to
        the working precision and the remainder R, and from differences along the edges: in
        float32 from S alone its error would be 6e-8 of the coordinates, which on a fine mesh is
        a growing part of the noise, and the certificate would be that of another problem
        (docs/design.md §6). This way its error is that of an edge's length, as if computed in
        float64 and rounded once."""
        dev = mesh.dev
        n, d = S_noisy.shape
        S = S_noisy.astype(dev.real)
        R = S_noisy - S
        Ht = dev.zeros((n, lanes(d), N_HIGH), dev.real, lanes=True)
        dev.bind("noisy_high_pass", n, [n, lanes(d), mesh.upload(S), mesh.upload(R), mesh.offsets, mesh.nbrs,
                                        mesh.regular, Ht]).run()
        return Ht

    def _bind_launches(self) -> None:
        m, n, q, dev = self.mesh, self.n, self.q, self.dev
        self.prox_cols = dev.bind("prox_cols", n, [n, q, self.Ht, self.Yb, self.y2, m.offsets, m.nbrs, m.regular,
                                                   self.params, self.group, self.cb])
        self.dual_step = dev.bind("dual_step", n, [n, q, self.Ht, self.X, self.y1, self.y2, m.offsets, m.nbrs,
                                                   m.regular, self.params, self.group, self.res_v, self.energy_v,
                                                   self.cb])
        self.apg_step = None  # bound once the momentum table exists (apg)
        self.gap_step = dev.bind("pd_gap", n, [n, q, self.Ht, self.X, self.cb, self.y2, m.offsets, m.nbrs, m.regular,
                                               m.rcode, self.params, self.group, self.res_v, self.energy_v])

    def _set_params(self, sigma: float, tau: float | None = None) -> None:
        self.params_host[PARAM_INDEX["sigma"]] = sigma
        if tau is not None:
            self.params_host[PARAM_INDEX["tau"]] = tau
        self.dev.write(self.params, self.params_host)

    def op_norm_sq(self, steps: int = 15, seed: int = 0) -> float:
        return self.mesh.op_norm_sq(steps, seed)

    def apg(self, sigma: float, tau: float, iters: int) -> None:
        """``iters`` fused APG iterations on the inner problem at penalty σ and step τ."""
        if self.momentum is None or self._momentum_len < iters:
            m, n, q = self.mesh, self.n, self.q
            self.momentum = self.dev.array(momentum_coefficients(iters).astype(self.dev.real))
            self._momentum_len = iters
            self.apg_step = self.dev.bind("apg_step_cols", n, [n, q, self.cb, self.y1, m.offsets, m.nbrs,
                                                              m.rcode, self.params, self.momentum, 0, self.X, self.Yb])
        self._set_params(sigma, tau)
        self.dev.copy(self.Yb, self.X)
        self._columns_of_y2 = False
        self._cert = None
        self.dev.captured(self._graphs, ("apg", iters, self._momentum_len), lambda: self._inner_launches(iters))

    def _inner_launches(self, iters: int) -> None:
        it_arg = 9  # position of `it` in apg_step_cols's parameter list
        for it in range(iters):
            self.prox_cols.run()
            self.apg_step.set(it_arg, it)
            self.apg_step.run()

    def dual_update(self, sigma: float) -> tuple[float, float]:
        """y ← P_β(η); returns (Σ residual², E(S))."""
        self._set_params(sigma)
        self.dual_step.run()
        self._columns_of_y2 = True
        return self.reduce(self.res_v), self.reduce(self.energy_v)

    # ------------------------------------------------------------------ primal-dual (§3b)

    def _bind_steps(self, k: int) -> None:
        """A device block of k step rows and the launches that read it (X̄ lives in Yb)."""
        m, n, q, dev = self.mesh, self.n, self.q, self.dev
        self._steps = dev.array(np.zeros(k * len(STEPS), dtype=dev.real))
        self._steps_len = k
        if self.Xc is None:
            self.Xc = dev.zeros((n, q), dev.real, lanes=True)
            self.entry_v = dev.zeros(n, dev.acc)
        self.pd_dual = dev.bind("pd_dual", n, [n, q, self.Ht, self.Yb, self.y2, m.offsets, m.nbrs, m.regular,
                                               self.params, self._steps, 0, self.group, self.cb, 0, self.res_v,
                                               self.energy_v])
        self.pd_primal = dev.bind("pd_primal", n, [n, q, self.cb, m.offsets, m.nbrs, m.rcode, self.params,
                                                   self._steps, 0, self.X, self.Yb, 0, self.res_v, self.energy_v,
                                                   self.Xc, self.entry_v])

    def pd_iterations(self, steps: np.ndarray, certify: bool = False) -> None:
        """One primal-dual iteration per row (σ_k, τ_k, θ_k) of ``steps``; X̄ starts at X on the
        first call (and the first after :meth:`retarget`). ``certify``: the last iteration also
        forms the duality-gap certificate of the pair it holds, the X̄ its dual step reads and
        the y2 it writes (:meth:`certificate`), at no extra operator application; that X̄ is
        then the solution (:meth:`result`) (docs/design.md §3b)."""
        k = len(steps)
        if self._xbar_from_x:
            self.dev.copy(self.Yb, self.X)
            self._xbar_from_x = False
        if self._steps is None or self._steps_len != k:
            self._bind_steps(k)
        self.dev.write(self._steps, np.ascontiguousarray(steps, dtype=self.dev.real).ravel())
        certify = bool(certify) and k > 0
        self.dev.captured(self._graphs, ("pd", k, id(self._steps), certify), lambda: self._pd_launches(k, certify))
        self._columns_of_y2 = True
        # read now: energy(), gap() and dual_update() reuse the per-vertex sums
        self._cert = ((self.reduce(self.res_v), self.reduce(self.energy_v), self.reduce(self.entry_v)) if certify
                      else None)

    def _pd_launches(self, k: int, certify: bool) -> None:
        # positions of `it` and `check` in the parameter lists of pd_dual and pd_primal
        dual_it, primal_it, dual_check, primal_check = 10, 8, 13, 11
        for it in range(k):
            check = int(certify and it == k - 1)
            self.pd_dual.set(dual_it, it)
            self.pd_dual.set(dual_check, check)
            self.pd_dual.run()
            self.pd_primal.set(primal_it, it)
            self.pd_primal.set(primal_check, check)
            self.pd_primal.run()

    def certificate(self) -> tuple[float, float, float]:
        """(duality gap, E, the gap's entry half) of the pair the last certifying block formed
        (:meth:`pd_iterations`); the group half is the gap less the entry half."""
        if self._cert is None:
            raise RuntimeError("certificate() needs a block of pd_iterations run with certify=True, and no "
                               "iteration since.")
        return self._cert

    def gap(self) -> tuple[float, float]:
        """(duality gap, E(X)) of the current X and y2 (docs/design.md §3b), from the columns of
        y2 that the last dual step (``pd_iterations`` or ``dual_update``) wrote."""
        if not self._columns_of_y2:
            raise RuntimeError("gap() needs the columns of the current y2: call it after pd_iterations or "
                               "dual_update.")
        self.gap_step.run()
        return self.reduce(self.res_v), self.reduce(self.energy_v)

    def energy(self) -> float:
        """E(X) of the current iterate, on the device: the gap kernel's energy sum, which does not
        read y2 (its gap sum, which does, is not returned)."""
        self.gap_step.run()
        return self.reduce(self.energy_v)

    @property
    def _solution(self):
        """The device iterate that :meth:`result` returns: the certified X̄ after a certifying block."""
        return self.X if self._cert is None else self.Xc

    def result(self) -> np.ndarray:
        """S̃ + X (or the certified X̄, :meth:`pd_iterations`) in float64 and the caller's order."""
        return self.S_noisy + self.mesh.download(self._solution, self.d)

    def refined(self, *, polish: int, sharpness: float, displacement: str, pin_boundary: bool, lam: float,
                mu: float) -> np.ndarray:
        """The refine stages of :func:`warpframe.refine.refine` (their float64 oracle), without
        the fold guard, on the device from the solution S̃ + X (:meth:`result`'s: the certified X̄
        after a certifying block): the (n, 3) float64 displacement of the refined
        positions from S̃, in the caller's order. The stages work on positions in the working
        precision; the displacement is their difference from S̃ in that precision, which is
        exact, so a vertex that no stage moves from S̃ gets 0. The state itself is left as it
        is (a later solve may go on from it)."""
        if self.d != 3:
            raise ValueError(f"The refine stages work on vertex positions (3 columns), not {self.d}.")
        m, dev, n = self.mesh, self.dev, self.n
        tri, vf_offsets, vf_faces = m.face_tables()
        if self._refine_input is None:  # S̃ in lanes of the working precision, on the host and the device
            St32 = to_lanes(m.to_device_order(self.S_noisy), dev.real)
            self._refine_input = (St32, dev.lanes(St32))
        St32, St = self._refine_input
        rim = m.topo.open_rim() if pin_boundary else np.zeros(n, dtype=bool)
        fixed = dev.array(m.to_device_order(rim).astype(np.int32))
        P, Q, N = (dev.zeros((n, 1), dev.real, lanes=True) for _ in range(3))
        wts = dev.zeros(max(m.topo.n_entries, 1), dev.real)

        def along_normals(P, Q):  # Q = S̃ + N Nᵀ(P − S̃) with N the normals of P; returns (Q, P)
            dev.bind("vertex_normals", n, [n, P, vf_offsets, vf_faces, tri, N]).run()
            dev.bind("normal_displacement", n, [n, St, P, N, Q]).run()
            return Q, P

        dev.bind("refine_start", n, [n, St, self._solution, fixed, P]).run()
        if displacement == "normal":
            P, Q = along_normals(P, Q)
        if polish > 0:
            if sharpness > 0:
                dev.bind("vertex_normals", n, [n, P, vf_offsets, vf_faces, tri, N]).run()
            squarings = power_squarings(sharpness)  # the weights' power: squarings, or pow where -1
            dev.bind("umbrella_weights", n, [n, N, m.offsets, m.nbrs, float(sharpness),
                                             -1 if squarings is None else squarings, wts]).run()
            steps = [dev.bind("taubin_step", n, [n, a, m.offsets, m.nbrs, wts, fixed, float(c), b])
                     for a, b, c in ((P, Q, lam), (Q, P, mu))]
            for _ in range(polish):
                for step in steps:
                    step.run()
            if displacement == "normal":
                P, Q = along_normals(P, Q)
        moved = dev.read(P).reshape(n, 1, 3).astype(np.float64) - St32  # exact: both in the working precision
        return m.to_caller_order(from_lanes(moved, 3))

    def dual(self) -> tuple[np.ndarray, np.ndarray]:
        return self.mesh.download(self.y1, self.d), self.mesh.download(self.y2, self.d)

    def set_dual(self, y1: np.ndarray, y2: np.ndarray) -> None:
        self.dev.write(self.y1, to_lanes(self.mesh.to_device_order(y1), self.dev.real))
        self.dev.write(self.y2, to_lanes(self.mesh.to_device_order(y2), self.dev.real))
        self._columns_of_y2 = False

    def retarget(self, *, lam: float, nu: float) -> None:
        """Go on from the current iterate and dual at new λ and ν (a warm start): y2 is scaled
        into the new ν-ball, so that the dual stays feasible."""
        old_nu = float(self.params_host[PARAM_INDEX["nu"]])
        if nu != old_nu:
            y1, y2 = self.dual()
            self.set_dual(y1, y2 * (nu / old_nu))
        self.params_host[PARAM_INDEX["lam"]], self.params_host[PARAM_INDEX["nu"]] = lam, nu
        self.dev.write(self.params, self.params_host)
        self._xbar_from_x = True

    def high_pass(self) -> None:
        m, n, q = self.mesh, self.n, self.q
        if self._scratch is None:
            self._scratch = self.dev.zeros((n, q, N_HIGH), self.dev.real, lanes=True)
            self._W = self.dev.bind("high_pass", n, [n, q, self.X, m.offsets, m.nbrs, m.regular, self._scratch])
            self._Wt = self.dev.bind("high_pass_adjoint", n, [n, q, self._scratch, m.MT, m.offsets, m.nbrs, m.rcode,
                                                              self.Yb])
        self._W.run()

    def high_pass_adjoint(self) -> None:
        if self._scratch is None:
            self.high_pass()
        self._Wt.run()

    def synchronize(self) -> None:
        self.dev.synchronize()

    def device_bytes(self) -> int:
        arrays = [self.Ht, self.X, self.Yb, self.y1, self.y2, self.cb, self.res_v, self.energy_v, self.reduce.partial]
        arrays += [self.Xc, self.entry_v] if self.Xc is not None else []  # the certified point (primal-dual)
        arrays += [self._refine_input[1]] if self._refine_input is not None else []  # S̃ for the refine stages
        return self.mesh.nbytes() + sum(self.dev.nbytes(a) for a in arrays)


# --------------------------------------------------------------------------- the backend


class DeviceBackend:
    """The :class:`Backend` interface over a device factory ``open_device(device, dtype, layout)``.

    ``open_device(device, None, None)`` opens the most precise type the device has (float64, or
    float32 without fp64): the one-shot operators (``Frame``) use that by default, while the
    solver's working precision defaults to float32.
    """

    def __init__(self, name: str, open_device):
        self.name = name
        self.open_device = open_device

    def mesh(self, topo: Topology, *, device=None, dtype=None, reorder: bool = True, layout=None) -> DeviceMesh:
        """The tables of ``topo`` on ``device``; ``layout`` None: the backend's own for the device."""
        dev = self.open_device(device, np.float32 if dtype is None else dtype, layout)
        return DeviceMesh(dev, topo, reorder=reorder)

    def solver(self, mesh: DeviceMesh, S_noisy: np.ndarray, *, lam, nu, w1, group, odd_weight) -> DeviceSolver:
        return DeviceSolver(mesh, S_noisy, lam=lam, nu=nu, w1=w1, group=group, odd_weight=odd_weight)

    def _operator_mesh(self, topo, device, dtype) -> DeviceMesh:
        return DeviceMesh(self.open_device(device, dtype, None), topo)

    def analysis(self, topo: Topology, S: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
        return self._operator_mesh(topo, device, dtype).analysis(S)

    def adjoint(self, topo: Topology, alpha: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
        return self._operator_mesh(topo, device, dtype).adjoint(alpha)
