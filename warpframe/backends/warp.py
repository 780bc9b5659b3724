"""Warp backend: the kernels of ``kernels/warp_kernels.py`` on Warp's CPU backend and on CUDA.

This module only opens devices and launches; the solver state is written once in
:mod:`.core`. Launches are recorded once with their arguments (``record_cmd``) and replayed;
on CUDA the inner APG loop is captured as a graph and replayed. warpframe leaves Warp's global
configuration alone: its kernel module disables the backward pass for itself only.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import os
import sys
import tempfile

import numpy as np

from .core import DeviceBackend, resolve_layout

name = "warp"
_state = {}
#: The neighbour-table layout of the Warp kernels: CSR on the CPU (bench/results/layout.md); on
#: CUDA as well until bench/gpu.sh has compared the two on a device (docs/design.md §6).
DEFAULT_LAYOUT = "csr"

#: What Warp's native library prints on stderr, from ``wp.init()``, on a machine without the
#: CUDA driver (warp/native/cuda_util.cpp, ``init_cuda_driver``): no Warp setting turns it off.
_NO_DRIVER_WARNING = "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver"


@contextlib.contextmanager
def _without_no_driver_warning():
    """Run the block with file descriptor 2 captured, then pass on everything it wrote except
    Warp's "no CUDA driver" line (it is written by C code, so ``sys.stderr`` cannot catch it)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no usable stderr: nothing to keep clean
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            with contextlib.suppress(OSError, ValueError):
                sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            rest = [ln for ln in tmp.read().decode(errors="replace").splitlines(keepends=True)
                    if not ln.startswith(_NO_DRIVER_WARNING)]
            if rest:
                sys.stderr.write("".join(rest))
                sys.stderr.flush()


def _warp():
    """Import and initialise Warp once.

    Warp stays quiet: no greeting (``log_level`` WARNING) and, unless WARPFRAME_VERBOSE is set,
    no "could not find the CUDA driver" line on machines without one, even when CUDA is asked
    for: :func:`resolve_device` then refuses the device in its one-line error, which says why.
    """
    if "wp" not in _state:
        try:
            import warp as wp
        except ImportError as exc:  # pragma: no cover - warp-lang is a core dependency
            raise ImportError("backend='warp' needs warp-lang: pip install warp-lang") from exc
        if hasattr(wp, "LOG_WARNING") and hasattr(wp.config, "log_level"):
            wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
        else:  # older Warp
            wp.config.quiet = True
        with contextlib.nullcontext() if os.environ.get("WARPFRAME_VERBOSE") else _without_no_driver_warning():
            wp.init()
        from ..kernels import warp_kernels

        _state["wp"] = wp
        _state["k"] = warp_kernels
    return _state["wp"], _state["k"]


def kernel_module(layout: str):
    """The Warp kernel module for a neighbour-table layout (kernels/layout.py). "csr" is
    ``warpframe.kernels.warp_kernels``; another layout is a second copy of the same source, loaded
    under its own module name with ``LAYOUT`` preset, which Warp compiles and caches separately."""
    _, k = _warp()
    if layout == k.LAYOUT:
        return k
    name = f"{k.__name__}_{layout}"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, k.__file__)
        mod = importlib.util.module_from_spec(spec)
        mod.LAYOUT = layout
        sys.modules[name] = mod
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[name]
            raise
    return sys.modules[name]


def _cuda_driver_present() -> bool:
    """Whether the CUDA driver library loads, looked for under the names that Warp's native
    loader opens (warp/native/cuda_util.cpp, ``init_cuda_driver``). Without it there is no CUDA
    device, and "auto" need not import and initialise Warp (1.7 s of a CLI run) to learn that."""
    if sys.platform == "win32":
        names = ("nvcuda.dll",)
    elif sys.platform.startswith("linux"):
        names = ("libcuda.so", "libcuda.so.1")
    else:  # Warp has no CUDA driver elsewhere (macOS)
        return False
    for lib in names:
        try:
            ctypes.CDLL(lib)
        except OSError:
            continue
        return True
    return False


def cuda_available() -> bool:
    if "wp" not in _state and not _cuda_driver_present():
        return False
    try:
        wp, _ = _warp()
    except ImportError:  # pragma: no cover
        return False
    return wp.is_cuda_available()


def devices() -> list[str]:
    wp, _ = _warp()
    return [str(d) for d in wp.get_devices()]


def resolve_device(device) -> str:
    """The Warp device name for ``device`` (None: CUDA when present, else the CPU)."""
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
        why = "" if wp.is_cuda_available() else "; Warp found no CUDA driver or device on this machine"
        raise ValueError(f"Warp device {device!r} is not available (found: {', '.join(devices())}{why}).")
    return device


def float_type(dtype) -> type:
    """np.float32 or np.float64 for ``dtype`` (None: float64, which every Warp device has)."""
    dt = np.dtype(np.float64 if dtype is None else dtype)
    if dt not in (np.float32, np.float64):
        raise ValueError(f"Unsupported dtype {dt}; expected float32 or float64.")
    return dt.type


class _Launch:
    """A recorded Warp launch; it keeps its arguments alive as long as it can be replayed."""

    def __init__(self, dev, cmd, args):
        self.dev, self.cmd, self.args = dev, cmd, args

    def set(self, index: int, value) -> None:
        self.cmd.set_param_at_index(index, self.dev.scalar(value))

    def run(self) -> None:
        self.cmd.launch()


class WarpDevice:
    """The :class:`~warpframe.backends.core.Device` primitives on one Warp device."""

    acc = np.float64

    def __init__(self, device=None, dtype=None, layout=None):
        self.wp, _ = _warp()
        self.layout = resolve_layout(layout, DEFAULT_LAYOUT)
        self.k = kernel_module(self.layout)
        self.name = resolve_device(device)
        self.real = float_type(dtype)
        wp = self.wp
        self._vec = wp.vec3f if self.real == np.float32 else wp.vec3d
        self._scalar = wp.float32 if self.real == np.float32 else wp.float64
        self.use_graph = wp.get_device(self.name).is_cuda

    def array(self, a):
        return self.wp.array(np.ascontiguousarray(a), device=self.name)

    def lanes(self, a):
        return self.wp.array(np.ascontiguousarray(a, dtype=self.real), dtype=self._vec, device=self.name)

    def zeros(self, shape, dtype, *, lanes=False):
        wp = self.wp
        return wp.zeros(shape, dtype=self._vec if lanes else wp.dtype_from_numpy(np.dtype(dtype)), device=self.name)

    def read(self, h):
        return h.numpy()

    def write(self, h, a):
        h.assign(a)

    def copy(self, dst, src):
        self.wp.copy(dst, src)

    def bind(self, kernel, size, args):
        args = [self.scalar(a) for a in args]
        cmd = self.wp.launch(getattr(self.k, kernel), dim=size, inputs=args, device=self.name, record_cmd=True)
        return _Launch(self, cmd, args)

    def scalar(self, a):
        """A float argument in the working precision's Warp type; anything else as it is."""
        return self._scalar(float(a)) if isinstance(a, (float, np.floating)) else a

    def load(self) -> None:
        """Compile (or load from Warp's kernel cache) the kernel module for this device."""
        self.wp.load_module(self.k, device=self.name)

    def captured(self, cache: dict, key, fn):
        if not self.use_graph:
            fn()
            return
        wp = self.wp
        graph = cache.get(key)
        if graph is None:
            self.load()
            with wp.ScopedCapture(device=self.name) as cap:
                fn()
            graph = cache[key] = cap.graph
        wp.capture_launch(graph)

    def synchronize(self):
        self.wp.synchronize_device(self.name)

    def nbytes(self, h):
        return int(h.capacity)


def open_device(device=None, dtype=None, layout=None) -> WarpDevice:
    return WarpDevice(device, dtype, layout)


backend = DeviceBackend(name, open_device)
