"""PyOpenCL backend: the kernels of ``kernels/frame.cl`` on any OpenCL platform.

This module only finds devices, builds programs and launches; the solver state is written once
in :mod:`.core`. The ``opencl`` and ``test`` extras install PoCL (``pocl-binary-distribution``),
so a plain CPU machine has a platform. Programs are built once per context and precision and
memoised; kernel objects are created once per bound launch, which sets its arguments once. The
global size is padded to the work-group size, so any n works.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from ..kernels.filterbank import FILTERS
from ..kernels.layout import cl_defines
from .core import DeviceBackend, resolve_layout

name = "opencl"
LOCAL = 64
#: The neighbour-table layout of the OpenCL kernels: CSR (see bench/results/layout.md).
DEFAULT_LAYOUT = "csr"
_programs: dict = {}
_contexts: dict = {}
_failures: dict = {}
PROBE_SOURCE = "__kernel void probe(__global float *a) { a[get_global_id(0)] += 1.0f; }"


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


def _all_devices() -> list:
    cl = _cl()
    try:
        platforms = cl.get_platforms()
    except Exception:  # noqa: BLE001 - pyopencl raises LogicError/RuntimeError when no ICD is found
        return []
    devs = [d for p in platforms for d in p.get_devices()]
    _keep_sigint_ignored()
    return sorted(devs, key=lambda d: 0 if d.type & cl.device_type.GPU else 1)


def _keep_sigint_ignored() -> None:
    """PoCL's device set-up installs a SIGINT handler of its own, over an ignored SIGINT too; a
    SIGINT then interrupts its kernel builds (BUILD_PROGRAM_FAILURE). A process that Python
    started with SIGINT ignored (``command &`` in a script, ``nohup``) gets the ignore back."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def build_failure(dev) -> str | None:
    """None when ``dev``'s compiler builds a kernel, else the first line of its error (memoised
    per device; the probe's context is kept for :func:`context`). CPU devices only: a GPU's
    compiler comes with its driver, and a probe would hold a context on every GPU.

    A platform can list a device that cannot compile: the PoCL wheel's LLVM 14 does not know
    CPUs newer than itself (AMD Zen 5 among them), names them ``generic`` and fails every
    build with "unknown target CPU 'generic'". A newer PoCL (Debian's ``pocl-opencl-icd``)
    builds there.
    """
    key = dev.int_ptr
    if key not in _failures:
        cl = _cl()
        if not dev.type & cl.device_type.CPU:
            _failures[key] = None
            return None
        try:
            with warnings.catch_warnings():  # a non-empty build log is a CompilerWarning
                warnings.simplefilter("ignore")
                ctx = cl.Context([dev])
                cl.Program(ctx, PROBE_SOURCE).build()
        except cl.Error as exc:
            lines = [ln.strip() for ln in str(exc).splitlines() if "error:" in ln]
            _failures[key] = (lines[0] if lines else type(exc).__name__)[:200]
        else:
            _failures[key] = None
            _contexts.setdefault(key, (ctx, cl.CommandQueue(ctx, dev), dev))
    return _failures[key]


def list_devices() -> list:
    """The OpenCL devices that can build kernels, GPUs first (what ``device=`` indexes)."""
    return [d for d in _all_devices() if build_failure(d) is None]


def unusable_devices() -> list[str]:
    """'device (platform): why' for each listed device whose compiler fails."""
    out = []
    for d in _all_devices():
        if build_failure(d) is not None:
            version = d.platform.version.split()
            llvm = re.search(r"LLVM [\d.]+", d.platform.version)
            line = (f"{d.name.strip()} ({' '.join(version[2:4])}{', ' + llvm.group(0) if llvm else ''}): "
                    f"{build_failure(d)}")
            out += [line] if line not in out else []
    return out


def available() -> bool:
    try:
        return bool(list_devices())
    except ImportError:
        return False


def _passed_over() -> str:
    broken = unusable_devices()
    return f"; passed over, as they cannot build kernels: {'; '.join(broken)}" if broken else ""


def _none_usable() -> str:
    broken = unusable_devices()
    if not broken:
        return ("No OpenCL platform found: pip install pocl-binary-distribution (a CPU OpenCL driver), "
                "or install your GPU vendor's OpenCL runtime.")
    return ("No OpenCL device here can build kernels: " + "; ".join(broken) + ". Install a PoCL whose LLVM "
            "knows this CPU (Debian and Ubuntu: apt install pocl-opencl-icd), or use backend='warp'.")


def pick_device(device):
    """(cl.Device, context or None) for a device index, a name fragment, or None (the first
    device, or what PYOPENCL_CTX selects)."""
    cl = _cl()
    devs = list_devices()
    if not devs:
        raise ValueError(_none_usable())  # as Warp does for a missing CUDA device: the CLI exits 2
    if device is None:
        spec = os.environ.get("PYOPENCL_CTX")
        if spec:
            try:
                ctx = cl.create_some_context(interactive=False)
            except (RuntimeError, ValueError, IndexError, cl.Error) as exc:
                found = "; ".join(f"{i}: {p.name.strip()} ({', '.join(d.name.strip() for d in p.get_devices())})"
                                  for i, p in enumerate(cl.get_platforms()))
                raise ValueError(f"PYOPENCL_CTX={spec!r} selects no OpenCL device ({exc}); platforms: {found}. "
                                 "Set it to PLATFORM[:DEVICE] (indices or name fragments, e.g. '0' or '0:0'), "
                                 "unset it, or pass --device.") from None
            why = build_failure(ctx.devices[0])
            if why is not None:
                raise ValueError(f"PYOPENCL_CTX={spec!r} selects {ctx.devices[0].name.strip()!r}, which cannot build "
                                 f"kernels ({why}); select another device or unset it.")
            return ctx.devices[0], ctx
        return devs[0], None
    if isinstance(device, (int, np.integer)) and not isinstance(device, bool):
        if not 0 <= device < len(devs):
            raise ValueError(f"OpenCL device index {device} out of range ({len(devs)} devices{_passed_over()}).")
        return devs[int(device)], None
    if isinstance(device, str):
        for d in devs:
            if device.lower() in d.name.lower():
                return d, None
        raise ValueError(f"No OpenCL device matches {device!r} (found: {', '.join(d.name for d in devs)}"
                         f"{_passed_over()}).")
    raise TypeError(f"Expected an OpenCL device index or name, but got {device!r}.")


def context(device=None):
    """(context, queue, cl.Device) for ``device``, created once per device."""
    cl = _cl()
    dev, ctx = pick_device(device)
    key = dev.int_ptr
    if key not in _contexts:
        ctx = ctx or cl.Context([dev])
        _contexts[key] = (ctx, cl.CommandQueue(ctx, dev), dev)
    return _contexts[key]


def supports_fp64(dev) -> bool:
    return "cl_khr_fp64" in dev.extensions


def float_type(dtype, dev) -> type:
    """np.float32 or np.float64 for ``dtype`` (None: float64 where the device has it)."""
    if dtype is None:
        return np.float64 if supports_fp64(dev) else np.float32
    dt = np.dtype(dtype)
    if dt not in (np.float32, np.float64):
        raise ValueError(f"Unsupported dtype {dt}; expected float32 or float64.")
    if dt == np.float64 and not supports_fp64(dev):
        raise ValueError(f"OpenCL device {dev.name!r} has no float64 support (cl_khr_fp64).")
    return dt.type


def build_options(real, acc, layout: str = "csr") -> list[str]:
    """The -D options of frame.cl: precisions, the filter bank and the layout constants."""
    opts = [f"-DREAL={'double' if real == np.float64 else 'float'}", f"-DREAL_IS_DOUBLE={int(real == np.float64)}",
            f"-DACC_IS_DOUBLE={int(acc == np.float64)}"]
    opts += [f"-DWF_M_{r}_{j}={float(FILTERS[r, j])!r}" for r in range(7) for j in range(7)]
    return opts + cl_defines(layout)


def program(ctx, real, acc, layout: str = "csr"):
    """The frame.cl program for one context, precision and neighbour-table layout, built once."""
    key = (ctx.int_ptr, np.dtype(real).name, np.dtype(acc).name, layout)
    if key not in _programs:
        src = resources.files("warpframe.kernels").joinpath("frame.cl").read_text()
        _programs[key] = _cl().Program(ctx, src).build(options=build_options(real, acc, layout))
    return _programs[key]


class _Buffer:
    """A device buffer with the host shape and dtype it stands for."""

    def __init__(self, buf, shape, dtype):
        self.buf, self.shape, self.dtype = buf, tuple(shape), np.dtype(dtype)


class _Launch:
    def __init__(self, dev, kernel, size, args):
        self.dev, self.kernel, self.gsize = dev, kernel, (((max(size, 1) + LOCAL - 1) // LOCAL) * LOCAL,)
        self.args = list(args)  # set_args keeps no reference: the buffers must outlive the launches
        kernel.set_args(*[dev.kernel_arg(a) for a in args])

    def set(self, index: int, value) -> None:
        self.kernel.set_arg(index, self.dev.kernel_arg(value))

    def run(self) -> None:
        self.dev.cl.enqueue_nd_range_kernel(self.dev.queue, self.kernel, self.gsize, (LOCAL,))


class OpenCLDevice:
    """The :class:`~warpframe.backends.core.Device` primitives on one OpenCL device."""

    def __init__(self, device=None, dtype=None, layout=None):
        self.cl = _cl()
        self.ctx, self.queue, self.cl_device = context(device)
        self.name = f"opencl:{self.cl_device.name.strip()}"
        self.real = float_type(dtype, self.cl_device)
        # the one decision both the host and the kernels follow (-DACC_IS_DOUBLE)
        self.acc = np.float64 if supports_fp64(self.cl_device) else np.float32
        self.layout = resolve_layout(layout, DEFAULT_LAYOUT)
        self.program = program(self.ctx, self.real, self.acc, self.layout)

    def kernel_arg(self, a):
        if isinstance(a, _Buffer):
            return a.buf
        if isinstance(a, (bool, np.bool_)):
            raise TypeError("boolean kernel arguments are not supported")
        if isinstance(a, (int, np.integer)):
            return np.int32(a)
        if isinstance(a, (float, np.floating)):
            return self.real(a)
        raise TypeError(f"unsupported kernel argument {type(a).__name__}")

    def array(self, a):
        a = np.ascontiguousarray(a)
        mf = self.cl.mem_flags
        host = a if a.size else np.zeros(1, a.dtype)
        return _Buffer(self.cl.Buffer(self.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=host), a.shape, a.dtype)

    def lanes(self, a):
        return self.array(np.asarray(a, dtype=self.real))

    def zeros(self, shape, dtype, *, lanes=False):
        # filled on the device: no host array of zeros to touch and copy (34 buffers, 0.14 s of a
        # default denoise at 655k vertices on PoCL)
        shape = tuple(int(k) for k in np.atleast_1d(shape)) + ((3,) if lanes else ())
        dtype = np.dtype(self.real if lanes else dtype)
        nbytes = max(int(np.prod(shape)) * dtype.itemsize, dtype.itemsize)
        buf = self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_WRITE, size=nbytes)
        self.cl.enqueue_fill_buffer(self.queue, buf, np.zeros(1, dtype), 0, nbytes)
        return _Buffer(buf, shape, dtype)

    def read(self, h):
        out = np.empty(h.shape, dtype=h.dtype)
        self.cl.enqueue_copy(self.queue, out, h.buf)
        return out

    def write(self, h, a):
        self.cl.enqueue_copy(self.queue, h.buf, np.ascontiguousarray(a, dtype=h.dtype))

    def copy(self, dst, src):
        self.cl.enqueue_copy(self.queue, dst.buf, src.buf)

    def bind(self, kernel, size, args):
        return _Launch(self, self.cl.Kernel(self.program, kernel), size, args)

    def captured(self, cache: dict, key, fn):
        fn()

    def synchronize(self):
        self.queue.finish()

    def nbytes(self, h):
        return int(h.buf.size)


def open_device(device=None, dtype=None, layout=None) -> OpenCLDevice:
    return OpenCLDevice(device, dtype, layout)


backend = DeviceBackend(name, open_device)
