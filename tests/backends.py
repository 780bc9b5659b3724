"""Which backends and devices the suite runs on (CPU always; CUDA and OpenCL when present)."""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=None)
def warp_devices() -> tuple[str, ...]:
    from warpframe.backends import warp as wb

    return tuple(["cpu"] + (["cuda:0"] if wb.cuda_available() else []))


@functools.lru_cache(maxsize=None)
def opencl_devices() -> tuple:
    try:
        from warpframe.backends import opencl as ob
    except ImportError:
        return ()
    return tuple(range(len(ob.list_devices()))) if ob.available() else ()


def fast_backends() -> list[tuple[str, object]]:
    """(backend, device) pairs of every fast backend available here."""
    out = [("warp", d) for d in warp_devices()]
    out += [("opencl", d) for d in opencl_devices()]
    return out
