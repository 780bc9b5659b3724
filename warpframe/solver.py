"""ALM-APG for the wavelet-frame model (paper Algorithm 3, corrected as in DESIGN §3).

Splitting ``A = [I; W]``, ``C = [S̃; 0]``, ``β = [1; ν]``, ``η = σ(C − A S) + y``:

- inner problem: APG on ``H(S) = (1/σ) Σ huber_β(η) + λ/2 ‖S − S̃‖²`` with step
  ``τ = 1/L``, ``L = σ(w1 + ‖W‖²) + λ`` (the paper's τ = 1 diverges once L > 2);
- outer update: ``y ← P_β(η)`` (equivalently ``y + σ(C − AS − Z)`` with ``Z = T_β(η)/σ``),
  then σ grows by the schedule;
- stop when the RMS of the constraint residual ``C − AS − Z`` is below ``tol``.

The driver is written once against the backend interface of :mod:`warpframe.backends`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import backends
from .model import (
    DEFAULT_ODD_WEIGHT,
    FIDELITIES,
    GROUPS,
    bbox_normalization,
    check_choice,
    check_odd_weight,
    check_positive,
    denormalize,
    field_normalization,
    fidelity_weights,
    normalize,
)
from .refine import DISPLACEMENTS, refine
from .topology import Topology, build_topology, validate_vertices

#: Defaults of the paper's model (ω = 1), measured for it on surfaces before the options beyond
#: the paper existed; denoise_field uses them, and denoise for the "l1" and "l2" fidelities.
DEFAULT_LAM = 11.0
DEFAULT_NU = {"l1+l2": 2.0, "l1": 2.0, "l2": 0.005}
DEFAULT_TOL = 3e-7
DEFAULT_MAX_OUTER = 200
#: Surface defaults of denoise, measured with every option (bench/results/defaults.md): the odd
#: rows dropped, λ = 100 and ν = 6 for "l1+l2", 8 Taubin polish steps over feature weights of
#: sharpness 8, normal-only displacement.
DEFAULT_ODD_WEIGHT_SURFACE = 0.0
DEFAULT_LAM_SURFACE = 100.0
DEFAULT_NU_SURFACE = 6.0
DEFAULT_POLISH = 8
DEFAULT_SHARPNESS = 8.0
DEFAULT_DISPLACEMENT = "normal"
#: Safety factor on the power-iteration estimate of ‖W_high‖².
LIPSCHITZ_SAFETY = 1.05
POWER_ITERS = 30


class DivergenceError(FloatingPointError):
    """The iteration produced a non-finite value or blew up; no result is returned."""


@dataclass(frozen=True)
class Schedule:
    """Penalty schedule: σ₀, the update ``σ ← σ·growth + step`` (capped at ``sigma_max``), and
    the number of APG iterations per outer iteration."""

    name: str
    sigma0: float
    growth: float
    step: float
    inner_iters: int
    sigma_max: float = math.inf
    #: Fixed APG step; None (the default) uses τ = 1/L. The paper's τ = 1 diverges for L > 2.
    tau: float | None = None

    def next(self, sigma: float) -> float:
        return min(sigma * self.growth + self.step, self.sigma_max)


SCHEDULES = {
    "paper": Schedule("paper", sigma0=1.0, growth=1.0, step=1.0, inner_iters=25),
    "fast": Schedule("fast", sigma0=1.0, growth=1.5, step=0.0, inner_iters=5, sigma_max=1e4),
}
DEFAULT_SCHEDULE = "fast"


@dataclass
class DenoiseResult:
    """What :func:`denoise` returns.

    Attributes
    ----------
    vertices : (n, d) array
        The result, in the input's dtype (float64 for integer input) and vertex order.
    energy : list of float
        E(S) after each outer iteration, in the normalised frame.
    residual : list of float
        RMS constraint residual after each outer iteration (normalised frame).
    outer_iterations, inner_iterations : int
    converged : bool
        Whether the residual reached ``tol`` within ``max_outer``.
    seconds : float
        Wall time of the solve (tables, upload, iterations, download).
    """

    vertices: np.ndarray
    energy: list = field(default_factory=list)
    residual: list = field(default_factory=list)
    outer_iterations: int = 0
    inner_iterations: int = 0
    converged: bool = False
    seconds: float = 0.0
    initial_energy: float = float("nan")
    lipschitz_w: float = float("nan")
    backend: str = ""
    device: str = ""
    params: dict = field(default_factory=dict)

    def stats(self) -> dict:
        """JSON-ready statistics (no arrays)."""
        return {
            "backend": self.backend,
            "device": self.device,
            "outer_iterations": self.outer_iterations,
            "inner_iterations": self.inner_iterations,
            "converged": self.converged,
            "seconds": self.seconds,
            "initial_energy": self.initial_energy,
            "final_energy": self.energy[-1] if self.energy else None,
            "final_residual": self.residual[-1] if self.residual else None,
            "lipschitz_w": self.lipschitz_w,
            **self.params,
        }


def _check_params(lam, nu, fidelity, group, tol, max_outer, inner_iters, schedule, surface=False):
    check_choice(fidelity, FIDELITIES, "fidelity")
    check_choice(group, GROUPS, "group")
    surface_defaults = surface and fidelity == "l1+l2"  # measured for that fidelity only
    if lam is None:
        lam = DEFAULT_LAM_SURFACE if surface_defaults else DEFAULT_LAM
    lam = check_positive(lam, "lam")
    if nu is None:
        nu = DEFAULT_NU_SURFACE if surface_defaults else DEFAULT_NU[fidelity]
    nu = check_positive(nu, "nu")
    tol = check_positive(tol, "tol")
    if isinstance(max_outer, bool) or not isinstance(max_outer, (int, np.integer)) or max_outer < 1:
        raise ValueError(f"'max_outer' must be a positive integer, got {max_outer!r}.")
    if isinstance(schedule, str):
        check_choice(schedule, tuple(SCHEDULES), "schedule")
        schedule = SCHEDULES[schedule]
    elif not isinstance(schedule, Schedule):
        raise TypeError(f"Expected a schedule name or Schedule, but got {type(schedule).__name__}.")
    if inner_iters is not None:
        if isinstance(inner_iters, bool) or not isinstance(inner_iters, (int, np.integer)) or inner_iters < 1:
            raise ValueError(f"'inner_iters' must be a positive integer, got {inner_iters!r}.")
        schedule = dataclasses.replace(schedule, inner_iters=int(inner_iters))
    return lam, nu, tol, int(max_outer), schedule


def solve(
    topo: Topology,
    S_noisy: np.ndarray,
    *,
    lam: float,
    nu: float,
    fidelity: str,
    group: str,
    backend: str,
    device,
    dtype,
    tol: float,
    max_outer: int,
    schedule: Schedule,
    odd_weight: float = DEFAULT_ODD_WEIGHT,
    progress: bool = False,
    callback=None,
) -> DenoiseResult:
    """Run ALM-APG on an already normalised (n, d) float64 ``S_noisy``; returns normalised output."""
    t0 = time.perf_counter()
    w1, lam_eff = fidelity_weights(fidelity, lam)
    mod = backends.get(backend, device)
    state = mod.make_solver(topo, S_noisy, lam=lam_eff, nu=nu, w1=w1, group=group, odd_weight=odd_weight,
                            device=device, dtype=dtype)
    # ‖D W_high‖ ≤ ‖W_high‖ for ω ≤ 1, so the full operator's norm is a safe Lipschitz bound
    # (for ω = 0 it is 1-30 % above the exact one on fandisk, rockerarm and twelve).
    Lw = state.op_norm_sq(POWER_ITERS, 0) * LIPSCHITZ_SAFETY
    n_entries = S_noisy.size * (6 + (1 if w1 > 0 else 0))
    from .backends.numpy_ref import FrameOps, group_norm_sum, odd_weights

    E0 = nu * group_norm_sum(odd_weights(odd_weight) * FrameOps(topo).high(S_noisy), group)
    # Any sane iterate has an energy of the order of E(S̃) or E(0); far above that is a blow-up.
    blowup = 1e3 * (E0 + w1 * float(np.abs(S_noisy).sum()) + 0.5 * lam_eff * float(np.square(S_noisy).sum()) + 1.0)
    result = DenoiseResult(
        vertices=S_noisy,
        initial_energy=E0,
        lipschitz_w=Lw,
        backend=mod.name,
        device=str(getattr(state, "device_name", "cpu")),
        params={"lam": lam, "nu": nu, "fidelity": fidelity, "group": group, "odd_weight": odd_weight, "tol": tol,
                "max_outer": max_outer, "schedule": schedule.name, "inner_iters": schedule.inner_iters},
    )
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_outer, desc="warpframe", unit="outer", leave=False)
    sigma = schedule.sigma0
    try:
        for k in range(max_outer):
            tau = schedule.tau if schedule.tau is not None else 1.0 / (sigma * (w1 + Lw) + lam_eff)
            state.apg(sigma, tau, schedule.inner_iters)
            res_sumsq, E = state.dual_update(sigma)
            rms = math.sqrt(res_sumsq / n_entries) if res_sumsq >= 0 else float("nan")
            result.energy.append(E)
            result.residual.append(rms)
            result.outer_iterations = k + 1
            result.inner_iterations += schedule.inner_iters
            if not (math.isfinite(E) and math.isfinite(rms)):
                raise DivergenceError(
                    f"ALM-APG produced a non-finite value at outer iteration {k + 1} "
                    f"(energy {E}, residual {rms}); no result is returned."
                )
            if E > blowup:
                raise DivergenceError(
                    f"ALM-APG blew up at outer iteration {k + 1} (energy {E:.3g}); no result is returned."
                )
            if bar is not None:
                bar.set_postfix(residual=f"{rms:.2e}", energy=f"{E:.5g}")
                bar.update(1)
            if callback is not None and callback({"outer": k + 1, "energy": E, "residual": rms, "sigma": sigma}):
                break
            if rms < tol:
                result.converged = True
                break
            sigma = schedule.next(sigma)
        out = state.result()
    finally:
        if bar is not None:
            bar.close()
    if not np.all(np.isfinite(out)):
        raise DivergenceError("ALM-APG returned non-finite values; no result is returned.")
    result.vertices = out
    result.seconds = time.perf_counter() - t0
    return result


def _output_dtype(original) -> np.dtype:
    """Floating inputs come back in their own dtype; integer inputs as float64."""
    dt = np.asarray(original).dtype
    return dt if np.issubdtype(dt, np.floating) else np.dtype(np.float64)


def _run(S, topo, normalization, *, lam, nu, fidelity, group, odd_weight, backend, device, dtype, tol,
         max_outer, inner_iters, schedule, normalize_input, progress, callback, out_dtype, surface=False):
    lam, nu, tol, max_outer, sched = _check_params(lam, nu, fidelity, group, tol, max_outer, inner_iters, schedule,
                                                   surface)
    odd_weight = check_odd_weight(odd_weight)
    backends.check_name(backend)
    if normalize_input:
        centre, scale = normalization(S)
    else:
        centre, scale = np.zeros(S.shape[1]), 1.0
    Sn = normalize(S, centre, scale)
    res = solve(topo, Sn, lam=lam, nu=nu, fidelity=fidelity, group=group, odd_weight=odd_weight, backend=backend,
                device=device, dtype=dtype, tol=tol, max_outer=max_outer, schedule=sched,
                progress=progress, callback=callback)
    res.vertices = denormalize(res.vertices, centre, scale).astype(out_dtype, copy=False)
    return res


def denoise(
    vertices,
    faces,
    *,
    lam: float | None = None,
    nu: float | None = None,
    fidelity: str = "l1+l2",
    group: str = "coordinate",
    odd_weight: float = DEFAULT_ODD_WEIGHT_SURFACE,
    polish: int = DEFAULT_POLISH,
    sharpness: float = DEFAULT_SHARPNESS,
    displacement: str = DEFAULT_DISPLACEMENT,
    backend: str = "auto",
    device=None,
    dtype=None,
    tol: float = DEFAULT_TOL,
    max_outer: int = DEFAULT_MAX_OUTER,
    inner_iters: int | None = None,
    schedule: str | Schedule = DEFAULT_SCHEDULE,
    normalize: bool = True,
    progress: bool = False,
    callback=None,
) -> DenoiseResult:
    """Denoise vertex positions with the ℓ1+ℓ2 wavelet-frame model (paper eq. 6), by default
    without its first-difference rows and followed by the refine stages (measured defaults;
    ``odd_weight=1, lam=11, nu=2, polish=0, displacement="free"`` is the paper's model).

    .. math::

        \\min_S \\; \\|S - \\tilde S\\|_1 + \\frac{\\lambda}{2}\\|S - \\tilde S\\|_2^2
              + \\nu \\sum_g \\|(D W S)_g\\|_2

    Parameters
    ----------
    vertices : (n, 3) float
        Noisy vertex positions S̃.
    faces : (m, 3) int
        Triangles.
    lam : float, optional
        Quadratic fidelity weight λ (normalised frame; ignored by ``"l1"`` and ``"l2"``).
        Default 100 for ``"l1+l2"``.
    nu : float, optional
        Regulariser weight ν (normalised frame). Default 6 for ``"l1+l2"``; the other
        fidelities keep the paper model's measured values (2 for ``"l1"``, 0.005 for ``"l2"``).
    fidelity : {"l1+l2", "l1", "l2"}
    group : {"coordinate", "vertex", "none"}
    odd_weight : float in [0, 1]
        Weight ω of the odd (first-difference) high-pass rows 5-7 in the regulariser; the
        paper's model is 1. See :mod:`warpframe.model`. Default measured
        (bench/results/defaults.md).
    polish : int
        Taubin λ|μ iterations after the solve (0: none). See :mod:`warpframe.refine`.
    sharpness : float ≥ 0
        Exponent p of the polish's neighbour weights ``max(n_i·n_j, 0)^p`` (0: uniform).
    displacement : {"normal", "free"}
        ``"normal"`` keeps only each vertex's motion along the normal of the denoised surface
        (the input's sampling is kept); ``"free"`` returns the minimiser as it is.
    backend : {"numpy", "warp", "opencl", "auto"}
    device : str or int, optional
        ``"cpu"``/``"cuda:0"`` for Warp, an index or name for OpenCL.
    dtype : {numpy.float32, numpy.float64}, optional
        Working precision of the fast backends (default float32 on CUDA, float64 on CPU).
    tol : float
        Stop when the RMS constraint residual falls below this.
    max_outer : int
    inner_iters : int, optional
        APG iterations per outer iteration (default from the schedule).
    schedule : {"fast", "paper"} or Schedule
    normalize : bool
        Solve in the frame centred on the bounding box and scaled by its diagonal.
    progress : bool
        Show a tqdm bar over outer iterations.
    callback : callable, optional
        Called with a dict after each outer iteration; returning True stops.

    Returns
    -------
    DenoiseResult
    """
    V = validate_vertices(vertices)
    topo = build_topology(faces, V.shape[0])
    polish = _check_polish(polish)
    sharpness = check_positive(sharpness, "sharpness", allow_zero=True)
    check_choice(displacement, DISPLACEMENTS, "displacement")
    res = _run(V, topo, bbox_normalization, lam=lam, nu=nu, fidelity=fidelity, group=group, odd_weight=odd_weight,
               backend=backend, device=device, dtype=dtype, tol=tol, max_outer=max_outer,
               inner_iters=inner_iters, schedule=schedule, normalize_input=normalize,
               progress=progress, callback=callback, out_dtype=np.float64, surface=True)
    t0 = time.perf_counter()
    out = refine(V, res.vertices, topo, polish=polish, sharpness=sharpness, displacement=displacement)
    res.vertices = out.astype(_output_dtype(vertices), copy=False)
    res.seconds += time.perf_counter() - t0
    res.params.update(polish=polish, sharpness=sharpness, displacement=displacement)
    return res


def _check_polish(polish) -> int:
    if isinstance(polish, bool) or not isinstance(polish, (int, np.integer)) or polish < 0:
        raise ValueError(f"'polish' must be a non-negative integer, got {polish!r}.")
    return int(polish)


def denoise_field(
    values,
    faces,
    *,
    lam: float | None = None,
    nu: float | None = None,
    fidelity: str = "l1+l2",
    group: str = "coordinate",
    odd_weight: float = DEFAULT_ODD_WEIGHT,
    backend: str = "auto",
    device=None,
    dtype=None,
    tol: float = DEFAULT_TOL,
    max_outer: int = DEFAULT_MAX_OUTER,
    inner_iters: int | None = None,
    schedule: str | Schedule = DEFAULT_SCHEDULE,
    normalize: bool = True,
    progress: bool = False,
    callback=None,
) -> DenoiseResult:
    """Denoise a function on a mesh: ``values`` of shape (n,) or (n, d).

    The field is normalised by its own midrange and range (its largest column range). Other
    parameters as in :func:`denoise`. ``result.vertices`` holds the denoised values, with the
    shape of ``values``.
    """
    arr = np.asarray(values)
    squeeze = arr.ndim == 1
    F = validate_vertices(arr, name="values", ncols=None)
    if squeeze:
        F = F[:, None]
    topo = build_topology(faces, F.shape[0])
    res = _run(F, topo, field_normalization, lam=lam, nu=nu, fidelity=fidelity, group=group, odd_weight=odd_weight,
               backend=backend, device=device, dtype=dtype, tol=tol, max_outer=max_outer,
               inner_iters=inner_iters, schedule=schedule, normalize_input=normalize,
               progress=progress, callback=callback, out_dtype=_output_dtype(arr))
    if squeeze:
        res.vertices = res.vertices[:, 0]
    return res
