"""warpframe: feature-preserving denoising of triangle meshes and mesh functions under mixed
Gaussian and impulse noise, with a wavelet-frame ℓ1+ℓ2 model solved by ALM-APG on Warp
(CPU/CUDA), OpenCL and a NumPy reference."""

def _kernels_from_the_source_tree() -> None:
    """Run from a checkout (its root on sys.path, as ``python -c`` in the clone root has it), the
    source folder ``warpframe/`` shadows the installed package and has no ``kernels``
    subpackage: the repository keeps the kernels in ``kernels/`` beside it, which installs as
    ``warpframe.kernels``. Register that folder under its installed name, so that the checkout
    imports exactly as the installed package does."""
    import importlib.util
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    src = here.parent / "kernels"
    if "warpframe.kernels" in sys.modules or (here / "kernels").is_dir() or not (src / "filterbank.py").is_file():
        return
    if importlib.util.find_spec("warpframe.kernels") is not None:  # an editable install maps it already
        return
    spec = importlib.util.spec_from_file_location("warpframe.kernels", src / "__init__.py",
                                                  submodule_search_locations=[str(src)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["warpframe.kernels"] = module
    spec.loader.exec_module(module)


_kernels_from_the_source_tree()

#: The public names and the submodules that define them, imported on first use (PEP 562), so
#: that `import warpframe` (which `python -m warpframe.cli` runs first) does not import NumPy
#: and SciPy before the CLI can install its interrupt handling.
_EXPORTS = {
    "denoise_mesh": "api", "Frame": "frame", "normal_error": "metrics", "snr": "metrics",
    "vertex_error": "metrics", "energy": "model", "add_mixed_noise": "noise",
    "add_mixed_noise_field": "noise",
    "estimate_noise": "estimate", "NoiseEstimate": "estimate", "estimate_field_noise": "estimate",
    "FieldNoiseEstimate": "estimate", "Options": "options", "Schedule": "options",
    "DenoiseResult": "solver", "Denoiser": "solver", "DivergenceError": "solver", "denoise": "solver",
    "denoise_field": "solver", "Topology": "topology", "build_topology": "topology",
}


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'warpframe' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))


__version__ = "0.1.0"

__all__ = [
    "DenoiseResult",
    "Denoiser",
    "DivergenceError",
    "FieldNoiseEstimate",
    "Frame",
    "NoiseEstimate",
    "Options",
    "Schedule",
    "Topology",
    "add_mixed_noise",
    "add_mixed_noise_field",
    "build_topology",
    "denoise",
    "denoise_field",
    "denoise_mesh",
    "energy",
    "estimate_field_noise",
    "estimate_noise",
    "normal_error",
    "snr",
    "vertex_error",
]
