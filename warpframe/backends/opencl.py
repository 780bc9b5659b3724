"""PyOpenCL backend: the same kernels as the Warp backend, in OpenCL C (``kernels/frame.cl``).

Runs on any OpenCL platform; the ``opencl`` and ``test`` extras install PoCL
(``pocl-binary-distribution``) so that a plain CPU machine has one. Programs are built once per
context and dtype and memoised; each solve creates its kernel objects once, allocates its
buffers once, and does not read back from the device inside the inner loop. The global size is
padded to the work-group size, so any n works.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

import numpy as np

from ..kernels.filterbank import FILTERS, N_HIGH, transposed_table
from ..topology import REGULAR, Topology
from .warp import Renumbered, from_lanes, lanes, momentum_coefficients, reverse_codes, to_lanes

name = "opencl"
BLOCK = 1024
LOCAL = 64
_GROUP_CODES = {"none": 0, "coordinate": 1, "vertex": 2}
_programs: dict = {}
_contexts: dict = {}


def _cl():
    if "POCL_CACHE_DIR" not in os.environ:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        os.environ["POCL_CACHE_DIR"] = str(Path(base) / "warpframe" / "pocl")
    try:
        import pyopencl as cl
    except ImportError as exc:
        raise ImportError(
            "backend='opencl' needs PyOpenCL and an OpenCL platform: "
            "pip install 'warpframe[opencl]' (installs pyopencl and PoCL)"
        ) from exc
    return cl


def list_devices() -> list:
    """All OpenCL devices, GPUs first."""
    cl = _cl()
    try:
        platforms = cl.get_platforms()
    except Exception:  # noqa: BLE001 - pyopencl raises LogicError/RuntimeError when no ICD is found
        return []
    devs = [d for p in platforms for d in p.get_devices()]
    return sorted(devs, key=lambda d: 0 if d.type & cl.device_type.GPU else 1)


def available() -> bool:
    try:
        return bool(list_devices())
    except ImportError:
        return False


def _pick_device(device):
    cl = _cl()
    devs = list_devices()
    if not devs:
        raise RuntimeError(
            "No OpenCL platform found: pip install pocl-binary-distribution (a CPU OpenCL driver), "
            "or install your GPU vendor's OpenCL runtime."
        )
    if device is None:
        if os.environ.get("PYOPENCL_CTX"):
            ctx = cl.create_some_context(interactive=False)
            return ctx.devices[0], ctx
        return devs[0], None
    if isinstance(device, (int, np.integer)) and not isinstance(device, bool):
        if not 0 <= device < len(devs):
            raise ValueError(f"OpenCL device index {device} out of range ({len(devs)} devices).")
        return devs[int(device)], None
    if isinstance(device, str):
        for d in devs:
            if device.lower() in d.name.lower():
                return d, None
        raise ValueError(f"No OpenCL device matches {device!r} (found: {', '.join(d.name for d in devs)}).")
    raise TypeError(f"Expected an OpenCL device index or name, but got {device!r}.")


def _context(device):
    cl = _cl()
    dev, ctx = _pick_device(device)
    key = dev.int_ptr
    if key not in _contexts:
        ctx = ctx or cl.Context([dev])
        _contexts[key] = (ctx, cl.CommandQueue(ctx, dev), dev)
    return _contexts[key]


def supports_fp64(dev) -> bool:
    return "cl_khr_fp64" in dev.extensions


def _program(ctx, dev, np_dtype):
    key = (ctx.int_ptr, np.dtype(np_dtype).name)
    if key not in _programs:
        cl = _cl()
        src = resources.files("warpframe.kernels").joinpath("frame.cl").read_text()
        double = np.dtype(np_dtype) == np.float64
        opts = [f"-DREAL={'double' if double else 'float'}", f"-DREAL_IS_DOUBLE={int(double)}"]
        opts += [f"-DWF_M_{r}_{j}={float(FILTERS[r, j])!r}" for r in range(7) for j in range(7)]
        _programs[key] = cl.Program(ctx, src).build(options=opts)
    return _programs[key]


def _float(dtype, dev):
    dt = np.dtype(np.float32 if dtype is None else dtype)
    if dt not in (np.float32, np.float64):
        raise ValueError(f"Unsupported dtype {dt}; expected float32 or float64.")
    if dt == np.float64 and not supports_fp64(dev):
        raise ValueError(f"OpenCL device {dev.name!r} has no float64 support (cl_khr_fp64).")
    return dt.type


def _acc_dtype(dev):
    return np.float64 if supports_fp64(dev) else np.float32


def _gsize(n):
    return ((max(n, 1) + LOCAL - 1) // LOCAL) * LOCAL


class DeviceMesh(Renumbered):
    """CSR tables of a (renumbered) topology as OpenCL buffers."""

    def __init__(self, topo: Topology, ctx, np_dtype, *, reorder=True):
        cl = _cl()
        mf = cl.mem_flags
        topo = self.renumber(topo, reorder)
        self.n = topo.n_vertices

        def buf(a):
            a = np.ascontiguousarray(a)
            if a.size == 0:
                a = np.zeros(1, dtype=a.dtype)
            return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)

        self.offsets = buf(topo.offsets.astype(np.int32))
        self.nbrs = buf(topo.neighbors.astype(np.int32))
        self.rcode = buf(reverse_codes(topo))
        self.regular = buf((topo.kind == REGULAR).astype(np.int32))
        self.MT = buf(transposed_table(np_dtype))



def _rw(ctx, a):
    cl = _cl()
    a = np.ascontiguousarray(a)
    return cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=a if a.size else np.zeros(1, a.dtype))


def _zeros(ctx, shape, dtype):
    return _rw(ctx, np.zeros(shape, dtype=dtype))


def _read(queue, buf, shape, dtype):
    cl = _cl()
    out = np.empty(shape, dtype=dtype)
    cl.enqueue_copy(queue, out, buf)
    return out


def analysis(topo: Topology, S: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
    cl = _cl()
    ctx, queue, dev = _context(device)
    npt = _float(np.float64 if dtype is None and supports_fp64(dev) else dtype, dev)
    prg = _program(ctx, dev, npt)
    mesh = DeviceMesh(topo, ctx, npt)
    n, d = S.shape
    q = lanes(d)
    Sb = _rw(ctx, to_lanes(mesh.to_device_order(S), npt))
    out = _zeros(ctx, (n, q, 7, 3), npt)
    k = cl.Kernel(prg, "analysis")
    k.set_args(np.int32(n), np.int32(q), Sb, mesh.offsets, mesh.nbrs, mesh.regular, mesh.MT, out)
    cl.enqueue_nd_range_kernel(queue, k, (_gsize(n),), (LOCAL,))
    return mesh.to_caller_order(from_lanes(_read(queue, out, (n, q, 7, 3), npt), d)).astype(np.float64)


def adjoint(topo: Topology, alpha: np.ndarray, *, device=None, dtype=None) -> np.ndarray:
    cl = _cl()
    ctx, queue, dev = _context(device)
    npt = _float(np.float64 if dtype is None and supports_fp64(dev) else dtype, dev)
    prg = _program(ctx, dev, npt)
    mesh = DeviceMesh(topo, ctx, npt)
    n, _, d = alpha.shape
    q = lanes(d)
    ab = _rw(ctx, to_lanes(mesh.to_device_order(alpha), npt))
    out = _zeros(ctx, (n, q, 3), npt)
    k = cl.Kernel(prg, "adjoint")
    k.set_args(np.int32(n), np.int32(q), np.int32(7), ab, mesh.MT, mesh.offsets, mesh.nbrs, mesh.rcode, out)
    cl.enqueue_nd_range_kernel(queue, k, (_gsize(n),), (LOCAL,))
    return mesh.to_caller_order(from_lanes(_read(queue, out, (n, q, 3), npt), d)).astype(np.float64)


class SolverState:
    """ALM-APG state in OpenCL buffers (see :mod:`warpframe.backends` for the interface)."""

    def __init__(self, topo: Topology, S_noisy: np.ndarray, *, lam, nu, w1, group, odd_weight=1.0, device=None, dtype=None, reorder=True):
        cl = self.cl = _cl()
        self.ctx, self.queue, self.dev = _context(device)
        self.device_name = f"opencl:{self.dev.name.strip()}"
        self.np_dtype = _float(dtype, self.dev)
        self.acc = _acc_dtype(self.dev)
        prg = _program(self.ctx, self.dev, self.np_dtype)
        self.mesh = m = DeviceMesh(topo, self.ctx, self.np_dtype, reorder=reorder)
        n, d = S_noisy.shape
        q = lanes(d)
        self.n, self.d, self.q = n, d, q
        T, ctx = self.np_dtype, self.ctx
        St = to_lanes(m.to_device_order(S_noisy), T)
        self.St = _rw(ctx, St)
        self.X = _rw(ctx, St)
        self.Yb = _zeros(ctx, St.shape, T)
        self.y1 = _zeros(ctx, St.shape, T)
        self.y2 = _zeros(ctx, (n, q, N_HIGH, 3), T)
        self.cb = _zeros(ctx, (n, q, 7, 3), T)  # per-vertex adjoint columns (prox_cols)
        self.g2 = None  # g2 itself, allocated only for inspection (prox())
        self.res_v = _zeros(ctx, n, self.acc)
        self.energy_v = _zeros(ctx, n, self.acc)
        self.nblocks = (n + BLOCK - 1) // BLOCK
        self.partial = _zeros(ctx, self.nblocks, self.acc)
        self.params_host = np.array([1.0, 1.0, nu, lam, w1, odd_weight], dtype=T)
        self.params = _rw(ctx, self.params_host)
        self.group = np.int32(_GROUP_CODES[group])
        self.momentum = None
        self.bytes_per_lane = St.nbytes // max(n * q, 1)
        N, Q = np.int32(n), np.int32(q)
        K = {name: cl.Kernel(prg, name) for name in ("prox_w", "prox_cols", "apg_step_cols", "dual_step", "block_sum",
                                                     "high_pass", "adjoint", "sumsq_rows", "scale_rows")}
        self.K = K
        K["prox_cols"].set_args(N, Q, self.Yb, self.y2, m.offsets, m.nbrs, m.regular, m.MT, self.params, self.group, self.cb)
        K["dual_step"].set_args(N, Q, self.X, self.St, self.y1, self.y2, m.offsets, m.nbrs, m.regular, m.MT,
                                self.params, self.group, self.res_v, self.energy_v)
        self.gsize = (_gsize(n),)

    def device_bytes(self) -> int:
        bufs = [self.St, self.X, self.Yb, self.y1, self.y2, self.cb, self.res_v, self.energy_v, self.partial,
                self.mesh.offsets, self.mesh.nbrs, self.mesh.rcode, self.mesh.regular, self.mesh.MT]
        return int(sum(b.size for b in bufs))

    def _run(self, kernel, size=None):
        self.cl.enqueue_nd_range_kernel(self.queue, kernel, size or self.gsize, (LOCAL,))

    def _set_params(self, sigma, tau=None):
        self.params_host[0] = sigma
        if tau is not None:
            self.params_host[1] = tau
        self.cl.enqueue_copy(self.queue, self.params, self.params_host)

    def _sum(self, buf) -> float:
        k = self.K["block_sum"]
        k.set_args(np.int32(self.n), np.int32(BLOCK), buf, self.partial, np.int32(self.nblocks))
        self._run(k, (_gsize(self.nblocks),))
        return float(np.sum(_read(self.queue, self.partial, self.nblocks, self.acc)))

    def op_norm_sq(self, iters: int = 30, seed: int = 0) -> float:
        m, K, T = self.mesh, self.K, self.np_dtype
        x0 = np.random.default_rng(seed).standard_normal((self.n, 1, 3))
        x = _rw(self.ctx, (x0 / np.linalg.norm(x0)).astype(T))
        a = _zeros(self.ctx, (self.n, 1, N_HIGH, 3), T)
        N, one = np.int32(self.n), np.int32(1)
        K["high_pass"].set_args(N, one, x, m.offsets, m.nbrs, m.regular, m.MT, a)
        K["adjoint"].set_args(N, one, np.int32(N_HIGH), a, m.MT, m.offsets, m.nbrs, m.rcode, x)
        K["sumsq_rows"].set_args(N, one, x, self.res_v)
        val = 0.0
        for _ in range(iters):
            self._run(K["high_pass"])
            self._run(K["adjoint"])
            self._run(K["sumsq_rows"])
            val = float(np.sqrt(self._sum(self.res_v)))
            if val == 0.0:
                return 0.0
            K["scale_rows"].set_args(N, one, x, T(1.0 / val))
            self._run(K["scale_rows"])
        return val

    def apg(self, sigma: float, tau: float, iters: int) -> None:
        cl, m, K = self.cl, self.mesh, self.K
        if self.momentum is None or self._mom_len < iters:
            self.momentum = _rw(self.ctx, momentum_coefficients(iters).astype(self.np_dtype))
            self._mom_len = iters
            K["apg_step_cols"].set_args(np.int32(self.n), np.int32(self.q), self.cb, self.St, self.y1, m.offsets,
                                        m.nbrs, m.rcode, self.params, self.momentum, np.int32(0), self.X, self.Yb)
        self._set_params(sigma, tau)
        cl.enqueue_copy(self.queue, self.Yb, self.X)
        step = K["apg_step_cols"]
        for it in range(iters):
            self._run(K["prox_cols"])
            step.set_arg(10, np.int32(it))
            self._run(step)

    def dual_update(self, sigma: float) -> tuple[float, float]:
        self._set_params(sigma)
        self._run(self.K["dual_step"])
        return self._sum(self.res_v), self._sum(self.energy_v)

    def result(self) -> np.ndarray:
        X = _read(self.queue, self.X, (self.n, self.q, 3), self.np_dtype)
        return self.mesh.to_caller_order(from_lanes(X, self.d).astype(np.float64))

    # -- inspection (tests, warm starts): host arrays in the caller's vertex order
    def set_dual(self, y1: np.ndarray, y2: np.ndarray) -> None:
        cl, m = self.cl, self.mesh
        cl.enqueue_copy(self.queue, self.y1, to_lanes(m.to_device_order(y1), self.np_dtype))
        cl.enqueue_copy(self.queue, self.y2, to_lanes(m.to_device_order(y2), self.np_dtype))

    def dual(self) -> tuple[np.ndarray, np.ndarray]:
        m, T = self.mesh, self.np_dtype
        y1 = _read(self.queue, self.y1, (self.n, self.q, 3), T)
        y2 = _read(self.queue, self.y2, (self.n, self.q, N_HIGH, 3), T)
        return (m.to_caller_order(from_lanes(y1, self.d)).astype(np.float64),
                m.to_caller_order(from_lanes(y2, self.d)).astype(np.float64))

    def prox(self, sigma: float) -> np.ndarray:
        """One prox_w launch at Ȳ = X: returns g2 = P_ν(y2 − σ W X), (n, 6, d)."""
        self._set_params(sigma)
        self.cl.enqueue_copy(self.queue, self.Yb, self.X)
        if self.g2 is None:
            self.g2 = _zeros(self.ctx, (self.n, self.q, N_HIGH, 3), self.np_dtype)
        m = self.mesh
        self.K["prox_w"].set_args(np.int32(self.n), np.int32(self.q), self.Yb, self.y2, m.offsets, m.nbrs, m.regular,
                                  m.MT, self.params, self.group, self.g2)
        self._run(self.K["prox_w"])
        g2 = _read(self.queue, self.g2, (self.n, self.q, N_HIGH, 3), self.np_dtype)
        return self.mesh.to_caller_order(from_lanes(g2, self.d)).astype(np.float64)


def make_solver(topo: Topology, S_noisy: np.ndarray, *, lam, nu, w1, group, odd_weight=1.0, device=None, dtype=None) -> SolverState:
    return SolverState(topo, S_noisy, lam=lam, nu=nu, w1=w1, group=group, odd_weight=odd_weight, device=device, dtype=dtype)
