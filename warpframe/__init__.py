"""warpframe: feature-preserving denoising of triangle meshes and mesh functions under mixed
Gaussian and impulse noise, with a wavelet-frame ℓ1+ℓ2 model solved by ALM-APG on Warp
(CPU/CUDA), OpenCL and a NumPy reference."""

from .api import denoise_mesh
from .frame import Frame
from .metrics import normal_error, snr, vertex_error
from .model import energy
from .noise import add_mixed_noise, add_mixed_noise_field
from .options import Options, Schedule
from .solver import DenoiseResult, Denoiser, DivergenceError, denoise, denoise_field
from .topology import Topology, build_topology

__version__ = "0.1.0"

__all__ = [
    "DenoiseResult",
    "Denoiser",
    "DivergenceError",
    "Frame",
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
    "normal_error",
    "snr",
    "vertex_error",
]
