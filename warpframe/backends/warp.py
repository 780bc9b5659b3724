"""Warp backend: the frame operator and the whole ALM-APG inner loop as Warp kernels.

Runs on Warp's CPU backend and on CUDA devices. Device arrays are allocated once per solve;
the inner loop launches two kernels per APG iteration and never synchronises with the host
(on CUDA it is captured once in a graph and replayed). The host reads two small partial-sum
arrays once per outer iteration. Vertices are renumbered for locality (reverse Cuthill–McKee)
before the tables are uploaded, and results come back in the caller's order.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..kernels.filterbank import N_HIGH, transposed_table
from ..topology import REGULAR, Topology, locality_permutation

name = "warp"
BLOCK = 1024
_GROUP_CODES = {"none": 0, "coordinate": 1, "vertex": 2}
_state = {}


def _cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return str(Path(base) / "warpframe" / "warp")


def _warp():
    """Import and initialise Warp once, with warpframe's settings."""
    if "wp" not in _state:
        try:
            import warp as wp
        except ImportError as exc:  # pragma: no cover - warp-lang is a core dependency
            raise ImportError("backend='warp' needs warp-lang: pip install warp-lang") from exc
        if hasattr(wp, "LOG_WARNING") and hasattr(wp.config, "log_level"):
            wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
        else:  # older Warp
            wp.config.quiet = True
        wp.config.enable_backward = False
        if "WARP_CACHE_PATH" not in os.environ:
            wp.config.kernel_cache_dir = _cache_dir()
        wp.init()
        from ..kernels import warp_kernels

        _state["wp"] = wp
        _state["k"] = warp_kernels
    return _state["wp"], _state["k"]


def cuda_available() -> bool:
    try:
        wp, _ = _warp()
    except ImportError:  # pragma: no cover
        return False
    return wp.is_cuda_available()


def devices() -> list[str]:
    wp, _ = _warp()
    return [str(d) for d in wp.get_devices()]


def resolve_device(device) -> str:
    wp, _ = _warp()
    if device is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if not isinstance(device, str):
        raise TypeError(f"Expected a Warp device name such as 'cpu' or 'cuda:0', but got {device!r}.")
    if device == "cuda":
        device = "cuda:0"
    if device != "cpu" and not device.startswith("cuda:"):
        raise ValueError(f"Unknown Warp device {device!r}; expected 'cpu' or 'cuda:N'.")
    if device.startswith("cuda") and device not in devices():
        raise ValueError(f"Warp device {device!r} is not available (found: {', '.join(devices())}).")
    return device


def _float(dtype, device: str):
    wp, _ = _warp()
    if dtype is None:
        return np.float32, wp.float32
    dt = np.dtype(dtype)
    if dt == np.float32:
        return np.float32, wp.float32
    if dt == np.float64:
        return np.float64, wp.float64
    raise ValueError(f"Unsupported dtype {dt}; expected float32 or float64.")


def reverse_codes(topo: Topology) -> np.ndarray:
    """(2E,) int32: for entry p of m with neighbour k, m's slot in k's ring if k is regular,
    else ``-valence(k)``. One integer tells the adjoint gather which filter column to use."""
    nb = topo.neighbors.astype(np.int64)
    slot = topo.reverse.astype(np.int64) - topo.offsets[nb]
    reg = topo.kind[nb] == REGULAR
    return np.where(reg, slot, -topo.valence[nb].astype(np.int64)).astype(np.int32)


class Renumbered:
    """A locality renumbering (``perm[new] = old``, or None) and the two ways across it."""

    perm: np.ndarray | None = None

    def renumber(self, topo: Topology, reorder: bool) -> Topology:
        """Pick the locality order (reverse Cuthill–McKee) when ``reorder``; return the topology in it."""
        if not reorder:
            self.perm = None
            return topo
        self.perm, _ = locality_permutation(topo)
        return topo.permuted(self.perm)

    def to_device_order(self, a: np.ndarray) -> np.ndarray:
        return a if self.perm is None else a[self.perm]

    def to_caller_order(self, a: np.ndarray) -> np.ndarray:
        if self.perm is None:
            return a
        out = np.empty_like(a)
        out[self.perm] = a
        return out


class DeviceMesh(Renumbered):
    """The CSR tables of a (renumbered) topology on one Warp device."""

    def __init__(self, topo: Topology, device: str, np_dtype, *, reorder: bool = True):
        wp, _ = _warp()
        if topo.n_entries >= 2**31 - 1:
            raise ValueError(f"mesh too large for 32-bit neighbour tables ({topo.n_entries} entries)")
        topo = self.renumber(topo, reorder)
        self.n = topo.n_vertices
        self.device = device
        self.offsets = wp.array(topo.offsets.astype(np.int32), dtype=wp.int32, device=device)
        self.nbrs = wp.array(topo.neighbors, dtype=wp.int32, device=device)
        self.rcode = wp.array(reverse_codes(topo), dtype=wp.int32, device=device)
        self.regular = wp.array((topo.kind == REGULAR).astype(np.int32), dtype=wp.int32, device=device)
        self.MT = wp.array(transposed_table(np_dtype), device=device)

    def nbytes(self) -> int:
        return sum(x.capacity for x in (self.offsets, self.nbrs, self.rcode, self.regular, self.MT))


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
    """The inverse of :func:`to_lanes`."""
    if L.ndim == 3:
        return L.reshape(L.shape[0], -1)[:, :d]
    n, q, R, _ = L.shape
    return L.transpose(0, 2, 1, 3).reshape(n, R, 3 * q)[:, :, :d]


def _vec(np_dtype):
    wp, _ = _warp()
    return wp.vec3f if np_dtype == np.float32 else wp.vec3d


def analysis(topo: Topology, S: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
    wp, k = _warp()
    dev = resolve_device(device)
    npt, _ = _float(np.float64 if dtype is None else dtype, dev)
    mesh = DeviceMesh(topo, dev, npt)
    d = S.shape[1]
    Sd = wp.array(to_lanes(mesh.to_device_order(S), npt), dtype=_vec(npt), device=dev)
    out = wp.zeros((mesh.n, lanes(d), 7), dtype=_vec(npt), device=dev)
    wp.launch(k.analysis, dim=mesh.n, inputs=[Sd, mesh.offsets, mesh.nbrs, mesh.regular, out], device=dev)
    return mesh.to_caller_order(from_lanes(out.numpy(), d)).astype(np.float64)


def adjoint(topo: Topology, alpha: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
    wp, k = _warp()
    dev = resolve_device(device)
    npt, _ = _float(np.float64 if dtype is None else dtype, dev)
    mesh = DeviceMesh(topo, dev, npt)
    d = alpha.shape[2]
    ad = wp.array(to_lanes(mesh.to_device_order(alpha), npt), dtype=_vec(npt), device=dev)
    out = wp.zeros((mesh.n, lanes(d)), dtype=_vec(npt), device=dev)
    wp.launch(k.adjoint, dim=mesh.n, inputs=[ad, mesh.MT, mesh.offsets, mesh.nbrs, mesh.rcode, out], device=dev)
    return mesh.to_caller_order(from_lanes(out.numpy(), d)).astype(np.float64)


def momentum_coefficients(iters: int) -> np.ndarray:
    """β_j = (t_{j+1} − 1)/t_{j+2}, the extrapolation weight after APG step j (t_1 = 1)."""
    t = [1.0, 1.0]
    for _ in range(iters + 1):
        t.append((1.0 + np.sqrt(1.0 + 4.0 * t[-1] ** 2)) / 2.0)
    # t[1] = t_1 = 1 (t[0] is a placeholder)
    return np.array([(t[j + 1] - 1.0) / t[j + 2] for j in range(iters)])


class SolverState:
    """ALM-APG state on a Warp device (see :mod:`warpframe.backends` for the interface)."""

    def __init__(self, topo: Topology, S_noisy: np.ndarray, *, lam, nu, w1, group, odd_weight=1.0, device=None, dtype=None, reorder=True, use_graph=None):
        wp, self.k = _warp()
        self.wp = wp
        self.device = resolve_device(device)
        self.device_name = self.device
        self.np_dtype, self.wp_dtype = _float(dtype, self.device)
        self.mesh = DeviceMesh(topo, self.device, self.np_dtype, reorder=reorder)
        n, d = S_noisy.shape
        q = lanes(d)
        dev, T = self.device, self.wp_dtype
        V = _vec(self.np_dtype)
        St = to_lanes(self.mesh.to_device_order(S_noisy), self.np_dtype)
        self.St = wp.array(St, dtype=V, device=dev)
        self.X = wp.array(St, dtype=V, device=dev)
        self.Yb = wp.zeros((n, q), dtype=V, device=dev)
        self.y1 = wp.zeros((n, q), dtype=V, device=dev)
        self.y2 = wp.zeros((n, q, N_HIGH), dtype=V, device=dev)
        self.cb = wp.zeros((n, q, 7), dtype=V, device=dev)  # per-vertex adjoint columns (prox_cols)
        self._g2 = None  # g2 itself, only for inspection (prox())
        self.res_v = wp.zeros(n, dtype=wp.float64, device=dev)
        self.energy_v = wp.zeros(n, dtype=wp.float64, device=dev)
        self.partial = wp.zeros((n + BLOCK - 1) // BLOCK, dtype=wp.float64, device=dev)
        self.params_host = np.array([1.0, 1.0, nu, lam, w1, odd_weight], dtype=self.np_dtype)
        self.params = wp.array(self.params_host, dtype=T, device=dev)
        self.group = _GROUP_CODES[group]
        self.n, self.d = n, d
        self.momentum = None
        self.use_graph = wp.get_device(dev).is_cuda if use_graph is None else use_graph
        self._graphs = {}

    # -- helpers
    def _set_params(self, sigma, tau=None):
        self.params_host[0] = sigma
        if tau is not None:
            self.params_host[1] = tau
        self.params.assign(self.params_host)

    def _sum(self, per_vertex) -> float:
        wp, k = self.wp, self.k
        wp.launch(k.block_sum, dim=self.partial.shape[0], inputs=[per_vertex, BLOCK, self.partial], device=self.device)
        return float(np.sum(self.partial.numpy()))

    def _inner_launches(self, iters: int):
        wp, k, m = self.wp, self.k, self.mesh
        for it in range(iters):
            wp.launch(k.prox_cols, dim=self.n, device=self.device,
                      inputs=[self.Yb, self.y2, m.offsets, m.nbrs, m.regular, self.params, self.group, self.cb])
            wp.launch(k.apg_step_cols, dim=self.n, device=self.device,
                      inputs=[self.cb, self.St, self.y1, m.offsets, m.nbrs, m.rcode,
                              self.params, self.momentum, it, self.X, self.Yb])

    # -- interface
    def op_norm_sq(self, iters: int = 30, seed: int = 0) -> float:
        wp, k, m = self.wp, self.k, self.mesh
        # W acts on each column alike, so three independent columns in one lane cost nothing more
        # and the estimate is the largest over the three starts.
        x0 = np.random.default_rng(seed).standard_normal((self.n, 1, 3))
        x = wp.array((x0 / np.linalg.norm(x0)).astype(self.np_dtype), dtype=_vec(self.np_dtype), device=self.device)
        a = wp.zeros((self.n, 1, N_HIGH), dtype=_vec(self.np_dtype), device=self.device)
        val = 0.0
        for _ in range(iters):
            wp.launch(k.high_pass, dim=self.n, inputs=[x, m.offsets, m.nbrs, m.regular, a], device=self.device)
            wp.launch(k.high_pass_adjoint, dim=self.n, inputs=[a, m.MT, m.offsets, m.nbrs, m.rcode, x], device=self.device)
            wp.launch(k.sumsq_rows, dim=self.n, inputs=[x, self.res_v], device=self.device)
            val = float(np.sqrt(self._sum(self.res_v)))
            if val == 0.0:
                return 0.0
            wp.launch(k.scale_rows, dim=self.n, inputs=[x, self.wp_dtype(1.0 / val)], device=self.device)
        return val

    def apg(self, sigma: float, tau: float, iters: int) -> None:
        wp = self.wp
        if self.momentum is None or self.momentum.shape[0] < iters:
            self.momentum = wp.array(momentum_coefficients(iters).astype(self.np_dtype), dtype=self.wp_dtype, device=self.device)
            self._graphs.clear()
        self._set_params(sigma, tau)
        wp.copy(self.Yb, self.X)
        if self.use_graph:
            graph = self._graphs.get(iters)
            if graph is None:
                wp.load_module(self.k, device=self.device)
                with wp.ScopedCapture(device=self.device) as cap:
                    self._inner_launches(iters)
                graph = self._graphs[iters] = cap.graph
            wp.capture_launch(graph)
        else:
            self._inner_launches(iters)

    def dual_update(self, sigma: float) -> tuple[float, float]:
        wp, k, m = self.wp, self.k, self.mesh
        self._set_params(sigma)
        wp.launch(k.dual_step, dim=self.n, device=self.device,
                  inputs=[self.X, self.St, self.y1, self.y2, m.offsets, m.nbrs, m.regular,
                          self.params, self.group, self.res_v, self.energy_v])
        return self._sum(self.res_v), self._sum(self.energy_v)

    def result(self) -> np.ndarray:
        return self.mesh.to_caller_order(from_lanes(self.X.numpy(), self.d).astype(np.float64))

    # -- inspection (tests, warm starts): host arrays in the caller's vertex order
    def set_dual(self, y1: np.ndarray, y2: np.ndarray) -> None:
        self.y1.assign(to_lanes(self.mesh.to_device_order(y1), self.np_dtype))
        self.y2.assign(to_lanes(self.mesh.to_device_order(y2), self.np_dtype))

    def dual(self) -> tuple[np.ndarray, np.ndarray]:
        m = self.mesh
        return (m.to_caller_order(from_lanes(self.y1.numpy(), self.d)).astype(np.float64),
                m.to_caller_order(from_lanes(self.y2.numpy(), self.d)).astype(np.float64))

    def prox(self, sigma: float) -> np.ndarray:
        """One prox_w launch at Ȳ = X: returns g2 = P_ν(y2 − σ W X), (n, 6, d)."""
        wp, k, m = self.wp, self.k, self.mesh
        self._set_params(sigma)
        wp.copy(self.Yb, self.X)
        if self._g2 is None:
            self._g2 = wp.zeros(self.y2.shape, dtype=self.y2.dtype, device=self.device)
        wp.launch(k.prox_w, dim=self.n, device=self.device,
                  inputs=[self.Yb, self.y2, m.offsets, m.nbrs, m.regular, self.params, self.group, self._g2])
        return m.to_caller_order(from_lanes(self._g2.numpy(), self.d)).astype(np.float64)

    def prox_columns(self, sigma: float) -> np.ndarray:
        """One prox_cols launch at Ȳ = X: the (n, 7, d) per-vertex adjoint columns, device order."""
        wp, k, m = self.wp, self.k, self.mesh
        self._set_params(sigma)
        wp.copy(self.Yb, self.X)
        wp.launch(k.prox_cols, dim=self.n, device=self.device,
                  inputs=[self.Yb, self.y2, m.offsets, m.nbrs, m.regular, self.params, self.group, self.cb])
        return from_lanes(self.cb.numpy(), self.d).astype(np.float64)

    def device_bytes(self) -> int:
        arrays = (self.St, self.X, self.Yb, self.y1, self.y2, self.cb, self.res_v, self.energy_v, self.partial)
        return self.mesh.nbytes() + sum(a.capacity for a in arrays)


def make_solver(topo: Topology, S_noisy: np.ndarray, *, lam, nu, w1, group, odd_weight=1.0, device=None, dtype=None) -> SolverState:
    return SolverState(topo, S_noisy, lam=lam, nu=nu, w1=w1, group=group, odd_weight=odd_weight, device=device, dtype=dtype)
