"""Backends: one module each, all behind the same small interface.

A backend module provides

- ``name``: its name;
- ``analysis(topo, S, *, device, dtype) -> (n, 7, d)`` and
  ``adjoint(topo, alpha, *, device, dtype) -> (n, d)``, as NumPy arrays;
- ``make_solver(topo, S_noisy, *, lam, nu, w1, group, odd_weight, device, dtype)``, returning a state with
  ``op_norm_sq(iters, seed)``, ``apg(sigma, tau, iters)``, ``dual_update(sigma) ->
  (residual_sumsq, energy)`` and ``result() -> (n, d)``.

The solver (:mod:`warpframe.solver`) is written once against that interface.
"""

from __future__ import annotations

import importlib

BACKENDS = ("numpy", "warp", "opencl")
#: The CPU backend "auto" picks when an OpenCL platform is present: PoCL on two cores measured
#: faster per APG iteration than Warp's single-threaded CPU kernels from 100k vertices up
#: (bench/results/throughput_full.md); without OpenCL, "auto" uses Warp on the CPU.
AUTO_CPU = "opencl"
_MODULES = {"numpy": "numpy_ref", "warp": "warp", "opencl": "opencl"}


def check_name(backend) -> str:
    if not isinstance(backend, str):
        raise TypeError(f"Expected a backend name (str), but got {type(backend).__name__}.")
    if backend not in BACKENDS and backend != "auto":
        raise ValueError(f"Unknown backend {backend!r}; expected one of {', '.join(BACKENDS + ('auto',))}.")
    return backend


def resolve(backend: str = "auto", device=None) -> str:
    """The concrete backend name for ``backend`` (``"auto"`` picks by availability)."""
    backend = check_name(backend)
    if backend != "auto":
        return backend
    if isinstance(device, str) and device.startswith("cuda"):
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
    """Import and return the backend module for ``backend``."""
    name = resolve(backend, device)
    return importlib.import_module(f".{_MODULES[name]}", __name__)
