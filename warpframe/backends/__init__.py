"""Backends: the NumPy oracle and the two device backends, all behind one interface.

:func:`get` returns a :class:`~warpframe.backends.core.Backend`: the one-shot operators
``analysis``/``adjoint`` (for :class:`warpframe.Frame`), ``mesh(topo, device, dtype)`` (the
tables of one connectivity on one device) and ``solver(mesh, S_noisy, ...)`` (a
:class:`~warpframe.backends.core.SolverState`). The device backends share their solver, written
once in :mod:`.core`; :mod:`.warp` and :mod:`.opencl` only open devices and launch kernels.
The ALM-APG driver (:mod:`warpframe.solver`) is written once against that interface.
"""

from __future__ import annotations

import importlib

from ..options import BACKEND_CHOICES, check_choice

BACKENDS = tuple(b for b in BACKEND_CHOICES if b != "auto")
#: The CPU backend "auto" picks when an OpenCL platform is present: PoCL on two cores measured
#: faster per APG iteration than Warp's single-threaded CPU kernels at every size measured, 10k to
#: 4M vertices (bench/results/throughput_full.md; tests/test_backends.py checks the committed
#: tables agree); without OpenCL, "auto" uses Warp on the CPU. An explicit Warp device ("cpu",
#: "cuda:N") always selects Warp.
AUTO_CPU = "opencl"
_MODULES = {"numpy": "numpy_ref", "warp": "warp", "opencl": "opencl"}


def check_name(backend) -> str:
    return check_choice(backend, BACKEND_CHOICES, "backend")


def resolve(backend: str = "auto", device=None) -> str:
    """The concrete backend name for ``backend`` (``"auto"`` picks by availability)."""
    backend = check_name(backend)
    if backend != "auto":
        return backend
    if isinstance(device, str) and (device == "cpu" or device.startswith("cuda")):
        return "warp"
    from . import warp as wb

    if wb.cuda_available():
        return "warp"
    if AUTO_CPU == "opencl":
        from . import opencl as ob

        if ob.available():
            return "opencl"
    return "warp"


def get(backend: str = "numpy", device=None):
    """The :class:`~warpframe.backends.core.Backend` for ``backend`` (and ``device``, which
    ``"auto"`` looks at)."""
    name = resolve(backend, device)
    return importlib.import_module(f".{_MODULES[name]}", __name__).backend
