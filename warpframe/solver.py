"""The solvers of the wavelet-frame model: the accelerated primal-dual iteration (the default,
docs/design.md §3b) and ALM-APG (paper Algorithm 3, corrected as in docs/design.md §3).

Both stop on a duality-gap certificate of the relative energy gap. ALM-APG splits ``A = [I; W]``, ``C = [S̃; 0]``, ``β = [1; ν]``, ``η = σ(C − A S) + y``:

- inner problem: APG on ``H(S) = (1/σ) Σ huber_β(η) + λ/2 ‖S − S̃‖²`` with step
  ``τ = 1/L``, ``L = σ(w1 + ‖W‖²) + λ`` (the paper's τ = 1 diverges once L > 2);
- outer update: ``y ← P_β(η)`` (equivalently ``y + σ(C − AS − Z)`` with ``Z = T_β(η)/σ``),
  then σ grows by the schedule;
- stop when the RMS of the constraint residual ``C − AS − Z`` is below ``tol``.

The driver is written once against the :class:`~warpframe.backends.core.SolverState`
interface. :class:`Denoiser` holds one connectivity: its topology, and the device tables and
operator norm per backend, device and precision, so that many inputs on one mesh (an animation,
a parameter sweep, the fields of a simulation) pay for them once. :func:`denoise` and
:func:`denoise_field` are one-shot wrappers around it.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from . import backends
from .estimate import (AUTO_RULE, FIELD_RULE, automatic_estimate, automatic_field_estimate, readable_part,
                       crease_share, residual_correlation, rough_correlation)
from .metrics import surface_changes
from .model import component_normalization, denormalize, field_normalization, normalize
from .options import (AUTO_FIELDS, AUTO_SOLVE_FIELDS, RESIDUAL_TOL, SCHEDULES, Options, Schedule, check_field_keywords,
                      check_positive, fidelity_weights)
from .refine import (NORMAL_FILTER_SIGMA_R, NORMAL_FILTER_SIGMA_S, NORMAL_FILTER_SWEEPS, TAUBIN_LAMBDA, TAUBIN_MU,
                     filter_normals, refine, unfold)
from .topology import Topology, build_topology, check_vertex_count, validate_vertices

__all__ = ["DenoiseResult", "Denoiser", "DivergenceError", "SCHEDULES", "Schedule", "denoise", "denoise_field"]

#: Safety factor on the Lanczos estimate of ‖W_high‖² (a lower bound), and its step count
#: (bench/results/opnorm.md: within 0.7 % of the norm after 15 steps on the shared meshes measured).
LIPSCHITZ_SAFETY = 1.05
LANCZOS_STEPS = 15
#: The certified relative gap at which the whiteness guard's screening solves stop: their
#: residual correlation is then within 0.008 of the converged solve's, and the guard keeps the
#: same strength in 375 of 378 cells (bench/results/guard.md).
GUARD_SCREEN_TOL = 1e-3
#: The range of λḡ/ν that the first step's rule holds on (solver.first_step): it was fitted where
#: λḡ/ν is 0.008-0.3, and outside this range the nearest end stands in (an extreme λ or ν would
#: otherwise take a vanishing first step, or one past the balanced one).
FIRST_STEP_RATIOS = (0.002, 1.0)


class DivergenceError(FloatingPointError):
    """The iteration produced a non-finite value or blew up; no result is returned."""


@dataclass
class DenoiseResult:
    """What :func:`denoise` returns.

    Attributes
    ----------
    vertices : (n, d) array
        The result, in the input's dtype (float64 for integer input) and vertex order.
    energy : list of float
        E(S) after each outer iteration, in the normalised frame.
    gap : list of float
        After each outer iteration, the duality gap's bound on the relative energy gap
        ``(E − E*)/E*`` (docs/design.md §3b); empty for ``"l1"``.
    residual : list of float
        ALM only: the RMS constraint residual after each outer iteration (normalised frame).
    outer_iterations, inner_iterations : int
    operator_applications : int
        W/Wᵀ pairs applied: one per iteration, plus those of the convergence checks; for a
        surface, summed over the whiteness guard's solves (``solves``).
    converged : bool
        Whether the stopping rule (``tol`` on the gap; ``RESIDUAL_TOL`` for ``"l1"``) was met
        within ``max_outer``.
    seconds : float
        Wall time of the denoise (tables on first use, upload, iterations, download, refine).
    model : dict
        The keywords of :func:`warpframe.energy` for the minimised model, including the
        normalised ``frame``: ``wf.energy(S, S_noisy, faces, **result.model)``.
    params : dict
        Every resolved option (JSON-ready).
    noise : dict or None
        The noise estimate that chose the parameters (:meth:`warpframe.NoiseEstimate.as_dict`;
        for functions :meth:`warpframe.FieldNoiseEstimate.as_dict`), when ``auto`` did; None
        otherwise. ``params["auto"]`` lists the fields it chose (False
        when it chose none: ``auto=False``, every one of them given, another fidelity, or a
        mesh too small to estimate). Where it chooses λ or ν, ``params["kept_vertices"]`` counts
        the vertices of the components too small to read, which come back as they were
        (:func:`warpframe.estimate.too_small_to_read`; isolated vertices, which never move, are
        not counted); the other statistics and ``noise`` then describe the solve of the remaining
        components as a mesh of their own, ``vertices[readable_part(topology).vertices]``
        (:func:`warpframe.estimate.readable_part`), and ``model`` holds the whole mesh's frame, so
        that ``wf.energy`` of the result is that of the whole mesh, kept components included. With
        none left there is no solve: ``solves`` is 0, the parameters left to the estimate are
        None, and a ``UserWarning`` says so.
    residual_correlation : float or None
        Surfaces: :func:`warpframe.estimate.residual_correlation` of what the solve that the
        whiteness guard kept, with its refine stages, removed (the normal filtering comes after);
        on the fast backends from their kernels in the working precision (float32: within about
        1e-5 of the host's float64 value).
    solves : int
        Surfaces: the solves run, the whiteness guard's repeats included (``params["strength"]``
        is that of the last, the one returned); the statistics other than ``operator_applications``
        and ``seconds`` are those of the last.
    stopped : bool
        The callback asked to stop (then the whiteness guard does not repeat the solve).

    For vertex positions, :meth:`surface` (also in :meth:`stats`) says how the surface changed.
    """

    vertices: np.ndarray
    energy: list = field(default_factory=list)
    gap: list = field(default_factory=list)
    residual: list = field(default_factory=list)
    outer_iterations: int = 0
    inner_iterations: int = 0
    operator_applications: int = 0
    converged: bool = False
    seconds: float = 0.0
    initial_energy: float = float("nan")
    lipschitz_w: float = float("nan")
    backend: str = ""
    device: str = ""
    model: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    noise: dict | None = None
    residual_correlation: float | None = None
    solves: int = 1
    stopped: bool = False
    #: (input, output, topology) of a surface denoise, for :meth:`surface`
    #: (the output as the Denoiser returned it: a caller may map ``vertices`` onward)
    _surface_inputs: tuple | None = field(default=None, repr=False, compare=False)
    _surface: dict | None = field(default=None, repr=False, compare=False)

    def surface(self) -> dict | None:
        """For vertex positions, :func:`~warpframe.metrics.surface_changes` of the input and the
        result: ``folded_faces``, ``new_folds``, ``max_displacement`` and
        ``max_boundary_displacement`` (each vertex's move in mean edge lengths of its own
        component; computed on first call); None for a field."""
        if self._surface is None and self._surface_inputs is not None:
            self._surface = surface_changes(*self._surface_inputs)
        return self._surface

    def stats(self) -> dict:
        """JSON-ready statistics (no arrays)."""
        return {
            **(self.surface() or {}),
            "backend": self.backend,
            "device": self.device,
            "outer_iterations": self.outer_iterations,
            "inner_iterations": self.inner_iterations,
            "operator_applications": self.operator_applications,
            "converged": self.converged,
            "final_gap": self.gap[-1] if self.gap else None,
            "seconds": self.seconds,
            "initial_energy": self.initial_energy,
            "final_energy": self.energy[-1] if self.energy else None,
            "final_residual": self.residual[-1] if self.residual else None,
            "lipschitz_w": self.lipschitz_w,
            "residual_correlation": self.residual_correlation,
            "solves": self.solves,
            "stopped": self.stopped,
            **self.params,
            "noise_estimate": self.noise,
        }


def _params(opts: Options, kind: str) -> dict:
    """The resolved options as a JSON-ready record."""
    out = {**opts.model(), "tol": opts.tol, "max_outer": opts.max_outer, "schedule": opts.schedule.name,
           "inner_iters": opts.schedule.inner_iters}
    if kind == "surface":
        out.update(polish=opts.polish, sharpness=opts.sharpness, displacement=opts.displacement, unfold=opts.unfold,
                   pin_boundary=opts.pin_boundary, normal_filter=opts.normal_filter,
                   strength=opts.strength)  # "auto": Denoiser.denoise
    return out


# --------------------------------------------------------------------------- the outer loop


def pd_steps(tau0: float, lipschitz: float, gamma: float, count: int, sigma0: float | None = None) -> np.ndarray:
    """(count, 3) rows (σ_k, τ_k, θ_k) of the accelerated primal-dual iteration (Chambolle &
    Pock 2011, Alg. 2): σ₀τ₀L = 1, θ_k = 1/√(1 + 2γτ_k), τ_{k+1} = θ_kτ_k, σ_{k+1} = σ_k/θ_k.
    ``sigma0`` continues a sequence from a row (τ, σ) already stepped to."""
    rows = np.empty((count, 3))
    tau, sigma = tau0, 1.0 / (lipschitz * tau0) if sigma0 is None else sigma0
    for k in range(count):
        theta = 1.0 / math.sqrt(1.0 + 2.0 * gamma * tau)
        rows[k] = (sigma, tau, theta)
        tau, sigma = tau * theta, sigma / theta
    return rows


def relative_gap(gap: float, energy: float, floor: float) -> float:
    """The certified bound on (E − E*)/E*: the gap over the lower bound E − gap ≤ E*, with
    ``floor`` standing in for a lower bound at or near 0 (an input that is already a minimiser)."""
    return gap / max(energy - gap, floor)


def first_step(opts: Options, lipschitz_w: float, mean_group_norm: float) -> float:
    """τ₀ = tau_scale · (ḡ/ν) · (λḡ/ν)^tau_power, at most the balanced step 1/√L.

    τ₀/σ₀ = τ₀²L weighs the primal against the dual step, and should be the squared ratio of
    their distances to the solution: the displacement, of the order of the input's mean
    high-pass group norm ḡ = E(S̃)/(ν · groups), against the dual ball's radius ν. How much of
    the distance is the dual's also depends on the dimensionless λḡ/ν, which the automatic
    parameters set about 5× smaller under outliers (small λ, the dual spread over flat regions)
    than without; tau_scale and tau_power are fitted on a training split of procedural and shared
    meshes under four noise families (docs/design.md §3b, bench/results/first_step.md), and
    λḡ/ν is held within FIRST_STEP_RATIOS. An input with ḡ = 0 (already a minimiser) takes
    the balanced step."""
    balanced = 1.0 / math.sqrt(lipschitz_w)
    if not mean_group_norm > 0:
        return balanced
    sched = opts.schedule
    reach = mean_group_norm / opts.nu
    _, lam = fidelity_weights(opts.fidelity, opts.lam)
    ratio = min(max(lam * reach, FIRST_STEP_RATIOS[0]), FIRST_STEP_RATIOS[1])
    return min(sched.tau_scale * reach * ratio ** sched.tau_power, balanced)


def rebalanced(sched: Schedule, gap: float, entry: float, energy: float, changes: int) -> float:
    """The factor for τ (and its inverse for σ, so that στL stays 1) after a certificate whose
    gap has the entry half ``entry`` and the group half ``gap − entry`` (docs/design.md §3b).

    The entry half, Σ g(z) + g*(w) − w·z, is zero when X̄ is the proximal point of the dual's
    Kᵀy: it measures the primal's lag behind the dual. The group half, Σ ν‖a_g‖ + ⟨y2_g, a_g⟩,
    is zero when y2 is optimal for X̄'s coefficients: the dual's lag. A group share above the
    band asks for a longer dual step (τ divided by the factor), below it a longer primal one, as
    residual balancing does for ADMM (Boyd et al. 2011, §3.4.1) and adaptive primal-dual steps
    (Goldstein et al. 2015); the factor's exponent decays by ``balance_decay`` with each change,
    so the ratio changes by a bounded total and the iteration ends as Chambolle & Pock's. Below
    the certified relative gap ``balance_until`` (``energy``: E at the certified point) the ratio
    stays: near the minimum the share fluctuates, and each change would set the accelerated
    sequence back."""
    # no rebalancing either while the certificate bounds nothing (gap ≥ E)
    if sched.balance is None or not 0 < gap < energy or relative_gap(gap, energy, 0.0) <= sched.balance_until:
        return 1.0
    lo, hi = sched.balance
    share = (gap - entry) / gap
    step = sched.balance_factor ** (sched.balance_decay**changes)
    return 1.0 / step if share > hi else step if share < lo else 1.0


class _AlmBlocks:
    """ALM-APG, one outer iteration per block: APG steps at penalty σ, the dual update (which
    also writes the columns of the new y2), then the duality-gap check (one operator pair)."""

    check_pairs = 1

    def __init__(self, state, opts: Options, lipschitz_w: float, step=None):
        self.state, self.sched = state, opts.schedule
        self.w1, self.lam = fidelity_weights(opts.fidelity, opts.lam)
        self.lipschitz_w = lipschitz_w
        self.sigma = self.sched.sigma0 if step is None else step

    @property
    def step(self) -> float:
        """The penalty σ to go on with."""
        return self.sigma

    def run(self, k: int) -> tuple[float, float | None, float | None]:
        """(energy, gap or None, Σ residual²) after block k."""
        sched, sigma = self.sched, self.sigma
        tau = sched.tau if sched.tau is not None else 1.0 / (sigma * (self.w1 + self.lipschitz_w) + self.lam)
        self.state.apg(sigma, tau, sched.inner_iters)
        res_sumsq, E = self.state.dual_update(sigma)
        gap = self.state.gap()[0] if self.lam > 0 else None
        self.sigma = sched.next(sigma)
        return E, gap, res_sumsq if res_sumsq >= 0 else float("nan")


class _PrimalDualBlocks:
    """The accelerated primal-dual iteration (docs/design.md §3b): ``inner_iters`` iterations per
    block, the last of which also forms the duality-gap certificate of the pair it holds (no
    operator pair of its own)."""

    check_pairs = 0

    def __init__(self, state, opts: Options, lipschitz_w: float, mean_group_norm: float, step=None):
        self.state, self.sched = state, opts.schedule
        _, self.gamma = fidelity_weights(opts.fidelity, opts.lam)
        self.lipschitz_w = lipschitz_w
        # τ, σ and the step-ratio changes so far (rebalanced): a resumed solve goes on with all three
        if step is None:
            step = first_step(opts, lipschitz_w, mean_group_norm), None, 0
        self.tau, self.sigma, self.changes = step

    @property
    def step(self) -> tuple:
        """The (τ, σ, changes) to go on with."""
        return self.tau, self.sigma, self.changes

    def run(self, k: int) -> tuple[float, float, None]:
        # the block's step rows, continuing the sequence (computed per block: max_outer may be huge)
        rows = pd_steps(self.tau, self.lipschitz_w, self.gamma, self.sched.inner_iters, self.sigma)
        sigma, tau, theta = rows[-1]
        self.tau, self.sigma = tau * theta, sigma / theta
        self.state.pd_iterations(rows, certify=True)
        gap, E, entry = self.state.certificate()
        factor = rebalanced(self.sched, gap, entry, E, self.changes)
        if factor != 1.0:
            self.tau, self.sigma, self.changes = self.tau * factor, self.sigma / factor, self.changes + 1
        return E, gap, None


def iterate(state, Sn: np.ndarray, opts: Options, result: DenoiseResult, *, n_active: int | None = None,
            progress=False, callback=None, step=None, stop_tol: float = 0.0) -> tuple[np.ndarray, object]:
    """Run the schedule's method on a solver state until the duality gap certifies a relative
    energy gap of ``opts.tol`` (for ``"l1"``: ALM's RMS residual below ``RESIDUAL_TOL``) or
    ``max_outer`` outer iterations; fills ``result``'s histories and returns the (normalised)
    solution and the step to go on with.

    A ``result`` with outer iterations already recorded is gone on with (``step``: the step
    this returned then). ``stop_tol`` above ``opts.tol`` stops earlier, at that certified gap,
    without ``converged``: a screening solve, which a later call may finish.

    The RMS residual is taken over the entries of the ``n_active`` vertices that some face
    references (default: all): an isolated vertex's residual is zero, and counting it would let
    points unrelated to the mesh loosen the rule."""
    sched: Schedule = opts.schedule
    w1, lam_eff = fidelity_weights(opts.fidelity, opts.lam)
    n_rows = Sn.shape[0] if n_active is None else max(int(n_active), 1)
    if sched.method == "primal-dual":
        groups = {"vertex": 1, "coordinate": Sn.shape[1], "none": 6 * Sn.shape[1]}[opts.group] * n_rows
        blocks = _PrimalDualBlocks(state, opts, result.lipschitz_w, result.initial_energy / (opts.nu * groups), step)
    else:
        blocks = _AlmBlocks(state, opts, result.lipschitz_w, step)
    stop_tol = max(stop_tol, opts.tol)
    n_entries = n_rows * Sn.shape[1] * (6 + (1 if w1 > 0 else 0))
    floor = 1e-9 * n_rows * Sn.shape[1]
    # Any sane iterate has an energy of the order of E(S̃) or E(0); far above that is a blow-up.
    blowup = 1e3 * (result.initial_energy + w1 * float(np.abs(Sn).sum()) + 0.5 * lam_eff * float(np.square(Sn).sum())
                    + 1.0)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=opts.max_outer, desc="warpframe", unit="outer", leave=False)
    try:
        for k in range(result.outer_iterations, opts.max_outer):
            E, gap, res_sumsq = blocks.run(k)
            rel = relative_gap(gap, E, floor) if gap is not None else None
            rms = math.sqrt(res_sumsq / n_entries) if res_sumsq is not None else None
            _record(result, k, sched.inner_iters, blocks.check_pairs, E, rel, rms)
            _check_finite(k, E, rel if rel is not None else rms, blowup)
            if bar is not None:
                bar.set_postfix(gap=f"{rel:.2e}" if rel is not None else f"{rms:.2e}", energy=f"{E:.5g}")
                bar.update(1)
            if callback is not None and callback({"outer": k + 1, "energy": E, "gap": rel, "residual": rms,
                                                "operator_applications": result.operator_applications}):
                result.stopped = True
                break
            if (rel <= stop_tol) if rel is not None else (rms < RESIDUAL_TOL):
                result.converged = rel is None or rel <= opts.tol
                break
        out = state.result()
    finally:
        if bar is not None:
            bar.close()
    if not np.all(np.isfinite(out)):
        raise DivergenceError("The solver returned non-finite values; no result is returned.")
    return out, blocks.step


def _record(result: DenoiseResult, k: int, iters: int, check_pairs: int, E: float, rel, rms) -> None:
    result.energy.append(E)
    if rel is not None:
        result.gap.append(rel)
    if rms is not None:
        result.residual.append(rms)
    result.outer_iterations = k + 1
    result.inner_iterations += iters
    result.operator_applications += iters + check_pairs


def _check_finite(k: int, E: float, measure: float, blowup: float) -> None:
    if not (math.isfinite(E) and math.isfinite(measure)):
        raise DivergenceError(
            f"The solver produced a non-finite value at outer iteration {k + 1} "
            f"(energy {E}, convergence measure {measure}); no result is returned."
        )
    if E > blowup:
        raise DivergenceError(f"The solver blew up at outer iteration {k + 1} (energy {E:.3g}); no result is returned.")


def _outside_the_package() -> int:
    """The ``stacklevel`` of ``warnings.warn``, called by the caller of this function, that names the
    first frame outside warpframe (Python 3.10 and 3.11 have no ``skip_file_prefixes``)."""
    here = os.path.dirname(os.path.abspath(__file__))
    frame, level = sys._getframe(1), 1  # the caller, which warns: stacklevel 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(here + os.sep):
        frame, level = frame.f_back, level + 1
    return level


def _output_dtype(original) -> np.dtype:
    """Floating inputs come back in their own dtype; integer inputs as float64."""
    dt = np.asarray(original).dtype
    return dt if np.issubdtype(dt, np.floating) else np.dtype(np.float64)


def _merge(options: Options | None, overrides: dict) -> Options:
    if options is not None and not isinstance(options, Options):
        raise TypeError(f"Expected warpframe.Options for 'options', but got {type(options).__name__}.")
    return (options or Options()).replace(**overrides)


# --------------------------------------------------------------------------- one connectivity


class Denoiser:
    """Denoise many inputs that share one triangle connectivity.

    The topology is built once; the device tables (renumbered CSR tables on the device) and the
    operator norm ‖W_high‖² are built once per backend, device and precision, on first use.

    Parameters
    ----------
    faces : (m, 3) int or Topology
    n_vertices : int, optional
        Number of vertices (defaults to ``faces.max() + 1``).
    options : Options, optional (keyword)
        Defaults for every call; keywords of :class:`~warpframe.Options` override them.

    Examples
    --------
    >>> dn = wf.Denoiser(faces, len(frames[0]), backend="opencl")
    >>> clean = [dn.denoise(V).vertices for V in frames]
    """

    def __init__(self, faces, n_vertices: int | None = None, *, options: Options | None = None, **overrides):
        n_vertices = check_vertex_count(n_vertices)
        if isinstance(faces, Topology) and n_vertices is not None and int(n_vertices) != faces.n_vertices:
            raise ValueError(f"n_vertices is {n_vertices}, but the topology has {faces.n_vertices} vertices.")
        self.topology = faces if isinstance(faces, Topology) else build_topology(faces, n_vertices)
        self.options = _merge(options, overrides)
        self.options.resolve("surface")  # fail early on a bad option
        self._meshes: dict = {}
        self._rough: float | None = None
        self._readable: tuple | None = None  # (ReadablePart, its Denoiser or None): _denoise_readable

    @property
    def n_vertices(self) -> int:
        return self.topology.n_vertices

    @property
    def built_for(self) -> tuple:
        """The (backend, device, dtype) keys whose device tables this Denoiser has built (for the
        whole mesh, or for its readable part: :meth:`_denoise_readable`)."""
        part = () if self._readable is None or self._readable[1] is None else self._readable[1].built_for
        return tuple(dict.fromkeys(tuple(self._meshes) + part))

    def denoise(self, vertices, options: Options | None = None, *, progress: bool = False, callback=None,
                **overrides) -> DenoiseResult:
        """Denoise vertex positions on this mesh: the surface model and the refine stages.
        Parameters as in :func:`warpframe.denoise`; ``options``, when given, replaces the
        Denoiser's own options for this call, and ``overrides`` apply on top."""
        t0 = time.perf_counter()
        V = self._check_rows(validate_vertices(vertices), "vertices")
        given = _merge(options or self.options, overrides)
        if self._keeps_small(given):
            res = self._denoise_readable(V, given, progress, callback)
        else:
            res = self._denoise(V, given, progress, callback)
        res.vertices = res.vertices.astype(_output_dtype(vertices), copy=False)
        res.seconds = time.perf_counter() - t0
        res._surface_inputs = (V, res.vertices, self.topology)
        return res

    def _keeps_small(self, given: Options) -> bool:
        """Whether the components too small to read keep their positions: when the estimate
        chooses λ or ν (a user who gives both has chosen the model for every component)."""
        return given.automatic("surface") and (given.lam is None or given.nu is None)

    def _denoise_readable(self, V: np.ndarray, given: Options, progress, callback) -> DenoiseResult:
        """:meth:`_denoise` of the components large enough to read, the others as they were
        (:func:`~warpframe.estimate.readable_part`): the estimate, the whiteness guard and the
        solve see only the readable part, as a mesh of its own (built on first use)."""
        part, solver = self._readable_part()
        if not part.kept:
            res = self._denoise(V, given, progress, callback)
        elif solver is None:  # nothing to read: every vertex comes back as it was, with no solve
            res = self._unsolved(V, given)
        else:
            res = solver._denoise(V[part.vertices], given, progress, callback)
            out = np.array(V, dtype=np.float64)
            out[part.vertices] = res.vertices
            res.vertices = out
            # the frame of the whole mesh (per component: the part's on its vertices), for wf.energy
            res.model["frame"] = component_normalization(V, self.topology)
        res.params["kept_vertices"] = part.kept
        return res

    def _readable_part(self) -> tuple:
        """(:func:`~warpframe.estimate.readable_part` of this mesh, a Denoiser of it, or None when
        nothing is kept or nothing is readable), built on first use."""
        if self._readable is None:
            part = readable_part(self.topology)
            solver = None
            if part.kept and len(part.faces):
                solver = Denoiser(part.faces, part.vertices.size, options=self.options)
            self._readable = (part, solver)
        return self._readable

    def _noise_estimate(self, V: np.ndarray, frame):
        """The automatic estimate of ``V`` (whose frame is ``frame``), read off the components large
        enough to read, as the solve reads them when it keeps the others; None if there are none."""
        part, solver = self._readable_part()
        if not part.kept:
            return automatic_estimate(V, self.topology, frame)
        if solver is None:
            return None
        sub = V[part.vertices]
        return automatic_estimate(sub, solver.topology, component_normalization(sub, solver.topology))

    def _unsolved(self, V: np.ndarray, given: Options) -> DenoiseResult:
        """The result of an input with no component large enough to read: the input, no solve,
        and the parameters the estimate would have chosen left unset (None)."""
        count = self.topology.components()[0]
        m = len(self.topology.faces)
        # no face shares a vertex, and some share a position: welding would join them
        soup = (m > 1 and count - int(np.count_nonzero(self.topology.valence == 0)) == m
                and len(np.unique(V, axis=0)) < self.n_vertices)
        weld = ("; its faces share no vertex but share positions: weld it first (warpframe.io.welded, or "
                "denoise_mesh(..., weld=True); denoise_mesh and the CLI weld the repeated positions of a file by "
                "themselves)") if soup else ""
        warnings.warn(f"every component of this mesh is too small to read ({self.n_vertices} vertices, "
                      f"{count} component{'s' if count != 1 else ''}): it comes back as it was{weld}; give lam and "
                      "nu to solve it", UserWarning, stacklevel=_outside_the_package())
        opts = given.resolve("surface")
        params = _params(opts, "surface")
        params.update({k: getattr(given, k) for k in AUTO_FIELDS}, auto=False, strength=given.strength,
                      strength_guarded=False)
        return DenoiseResult(vertices=np.array(V, dtype=np.float64), converged=True, solves=0, initial_energy=0.0,
                             lipschitz_w=0.0, backend="none", params=params,
                             model={**opts.model(), "frame": component_normalization(V, self.topology)})

    def _denoise(self, V: np.ndarray, given: Options, progress, callback) -> DenoiseResult:
        """The surface denoise of validated ``V`` with merged options ``given``: the estimate,
        the whiteness guard's solves with their refine stages, and the normal filtering."""
        frame = component_normalization(V, self.topology)  # of the input: the estimate's, each solve's and ρ's
        noise = self._noise_estimate(V, frame) if given.automatic("surface") else None
        strengths = [None]
        if noise is not None:
            strengths = (AUTO_RULE.guard_strengths() if given.strength is None
                         else [check_positive(given.strength, "strength")])
        # the whiteness guard: weaker while the removed part is not white (above the first
        # threshold at strength 1, then above the settling one; on light noise above the settling
        # one from the start: AutoRule.keep_threshold, AutoRule.light), and
        # while weaker changes what the estimate chooses (not at a clipped λ, or with those
        # parameters given); a callback's stop ends it. Each repeat starts from the solve
        # before (a warm start), and the repeats but the last possible one screen: they stop at
        # the gap GUARD_SCREEN_TOL, and the one kept is then finished to ``tol``. The first
        # solve, which most inputs keep, runs to ``tol`` at once (screening it would refine
        # twice).
        pairs, solves, used, last, warm, tried = 0, 0, None, None, None, None
        outliers = noise is not None and bool(AUTO_RULE.has_outliers(noise.outlier_ratio))
        light = noise is not None and AUTO_RULE.light(noise, given.displacement)
        for i, strength in enumerate(strengths):
            chosen = {} if strength is None else AUTO_RULE.parameters(noise, strength)
            left = {k: v for k, v in chosen.items() if getattr(given, k) is None}
            if solves and _solve_choices(left) == _solve_choices(last):  # the normal filter comes after
                break
            tried = given.filled(chosen)
            screen = GUARD_SCREEN_TOL if 0 < i < len(strengths) - 1 else 0.0
            before = None if warm is None else (warm.result, warm.result.operator_applications)
            res, warm = self._surface_once(V, frame, tried, progress, callback, warm, screen)
            solves, used, last = solves + 1, strength, left
            # a repeat at the same λ and ν goes on with the same result, whose count holds the solve before
            pairs += res.operator_applications - (before[1] if before and res is before[0] else 0)
            res.residual_correlation = self._residual_correlation(V, res.vertices, frame, tried.resolve("surface"))
            keep_at = AUTO_RULE.keep_threshold(i, outliers, self._rough_correlation, light)
            if res.stopped or res.residual_correlation <= keep_at:
                break
        if screen and res.gap and res.gap[-1] <= screen and not (res.converged or res.stopped):
            # a screening solve kept: go on with it to ``tol``
            screened = res.operator_applications
            res, _ = self._surface_once(V, frame, tried, progress, callback, warm)
            pairs += res.operator_applications - screened
            res.residual_correlation = self._residual_correlation(V, res.vertices, frame, tried.resolve("surface"))
        res.solves, res.operator_applications = solves, pairs
        kept = self._creased(res, tried.resolve("surface"), given, noise, used)
        if kept.normal_filter:  # after the guard, which judges the solve and its refine stages (no fold guard)
            res.vertices = self._filter_normals(res.vertices, frame, kept)
            if kept.unfold:
                res.vertices = unfold(V, res.vertices, self.topology, pinned=self._pinned(kept))
        res.noise = None if noise is None else noise.as_dict()
        res.params["auto"] = sorted(last) if last else False
        res.params["strength"] = given.strength if noise is None else used
        res.params["strength_guarded"] = noise is not None and given.strength is None
        return res

    def _creased(self, res: DenoiseResult, kept: Options, given: Options, noise, strength) -> Options:
        """``kept`` with the normal filtering's iterations that the automatic rule chooses once the
        guard has kept a solve (:meth:`~warpframe.estimate.AutoRule.normal_filter_iterations_for`:
        more where ``res`` holds its bending in creases), the statistic in
        ``res.params["crease_share"]``, at the strength the guard kept; ``kept`` itself where the
        user gave the iterations or the rule filters nothing."""
        if noise is None or given.normal_filter is not None or not kept.normal_filter:
            return kept
        share = crease_share(res.vertices, self.topology)
        res.params["crease_share"] = share
        level = AUTO_RULE.level(noise.sigma, strength)  # with an estimate, the guard always keeps a strength
        iterations = int(AUTO_RULE.normal_filter_iterations_for(kept.normal_filter, share, level))
        res.params["normal_filter"] = iterations
        return replace(kept, normal_filter=iterations)

    def _pinned(self, opts: Options) -> np.ndarray | None:
        """The vertices the fold guard must leave at their input positions: the open rim under
        ``pin_boundary``."""
        return self.topology.open_rim() if opts.pin_boundary else None

    def _residual_correlation(self, V: np.ndarray, S: np.ndarray, frame, opts: Options) -> float:
        """:func:`~warpframe.estimate.residual_correlation` of the input ``V`` and a solve's
        result ``S``, the whiteness guard's test: on the fast backends as kernels in the solver's
        frame ``frame`` (``component_normalization`` of V, whose units are the oracle's), else
        on the host in float64 (its oracle)."""
        on_device = getattr(self._tables(opts).mesh, "residual_correlation", None)
        if on_device is None or not opts.normalize:
            return residual_correlation(V, S, self.topology, frame=frame)
        centre, scale = frame
        return on_device(normalize(V, centre, scale), normalize(S, centre, scale))

    def _filter_normals(self, S: np.ndarray, frame, opts: Options) -> np.ndarray:
        """:func:`~warpframe.refine.filter_normals` of the kept positions ``S`` in the solver's
        frame ``frame`` (the caller's coordinates when ``normalize=False``): as kernels on the
        fast backends (their tables, built once per Denoiser), else on the host in float64 (its
        oracle)."""
        if not opts.normalize:
            return filter_normals(S, self.topology, opts.normal_filter)
        centre, scale = frame
        Sn = normalize(S, centre, scale)
        on_device = getattr(self._tables(opts).mesh, "filter_normals", None)
        if on_device is None:  # the host's code, in the frame too: no product of coordinates overflows
            moved = filter_normals(Sn, self.topology, opts.normal_filter) - Sn
        else:
            moved = on_device(Sn, opts.normal_filter, sweeps=NORMAL_FILTER_SWEEPS, sigma_s=NORMAL_FILTER_SIGMA_S,
                              sigma_r=NORMAL_FILTER_SIGMA_R)
        return S + moved * scale

    def _surface_once(self, V: np.ndarray, frame, given: Options, progress, callback, warm=None,
                      stop_tol: float = 0.0) -> tuple[DenoiseResult, "_Warm"]:
        """The surface model's solve and the refine stages, for options with every automatic
        choice filled in; ``frame`` is ``component_normalization(V, self.topology)``. ``warm``,
        ``stop_tol`` and what it returns: as in :meth:`_solve`."""
        opts = given.resolve("surface")
        res, warm = self._solve(V, opts, frame, "surface", progress, callback, warm, stop_tol)
        stages = {"polish": opts.polish, "sharpness": opts.sharpness, "displacement": opts.displacement,
                  "pin_boundary": opts.pin_boundary}
        on_device = getattr(warm.state, "refined", None)  # the fast backends run the stages as kernels
        last = opts.unfold and not opts.normal_filter  # else the fold guard runs after the normal filter
        if not opts.normalize or not (opts.polish or opts.displacement == "normal" or opts.pin_boundary):
            res.vertices = refine(V, res.vertices, self.topology, **stages, unfold_folds=last)
            return res, warm
        # in the solver's frame, from the solver's own positions there (not from res.vertices, whose
        # round trip through the caller's coordinates loses the digits below their offset): the
        # working precision holds them well, and no face's normal depends on where the mesh lies
        centre, scale = frame
        if on_device is None:  # the host's float64 code (the numpy backend)
            Vn = normalize(V, centre, scale)
            moved = refine(Vn, warm.state.result(), self.topology, **stages) - Vn
        else:
            moved = on_device(**stages, lam=TAUBIN_LAMBDA, mu=TAUBIN_MU)
        res.vertices = V + moved * scale
        if last:
            res.vertices = unfold(V, res.vertices, self.topology, pinned=self._pinned(opts))
        return res, warm

    def denoise_field(self, values, options: Options | None = None, *, progress: bool = False, callback=None,
                      **overrides) -> DenoiseResult:
        """Denoise a function on this mesh, ``values`` of shape (n,) or (n, d). Parameters as in
        :func:`warpframe.denoise_field`."""
        t0 = time.perf_counter()
        check_field_keywords(overrides)
        F = self._check_rows(validate_vertices(values, name="values", ncols=None), "values")
        F2 = F[:, None] if F.ndim == 1 else F
        given = _merge(options or self.options, overrides)
        noise = automatic_field_estimate(F2, self.topology) if given.automatic("field") else None
        strength = 1.0 if given.strength is None else check_positive(given.strength, "strength")
        chosen = {} if noise is None else FIELD_RULE.parameters(noise, strength)
        left = sorted(k for k, v in chosen.items() if getattr(given, k) is None)
        opts = given.filled(chosen).resolve("field")
        frame = field_normalization(F2, self.topology) if opts.normalize else None
        res, _ = self._solve(F2, opts, frame, "field", progress, callback)
        res.noise = None if noise is None else noise.as_dict()
        res.params["auto"] = left or False
        res.params["strength"] = given.strength if noise is None else strength
        res.vertices = res.vertices.astype(_output_dtype(values), copy=False)
        if F.ndim == 1:
            res.vertices = res.vertices[:, 0]
        res.seconds = time.perf_counter() - t0
        return res

    def _rough_correlation(self) -> float:
        """:func:`warpframe.estimate.rough_correlation` of this mesh, the guard's settling
        reference: computed when a guard first repeats, then kept."""
        if self._rough is None:
            self._rough = rough_correlation(self.topology)
        return self._rough

    def _check_rows(self, arr: np.ndarray, name: str) -> np.ndarray:
        if arr.shape[0] != self.n_vertices:
            raise ValueError(f"'{name}' has {arr.shape[0]} rows, but the mesh has {self.n_vertices} vertices.")
        return arr

    def _tables(self, opts: Options) -> _Tables:
        """The backend, its device tables and ‖W_high‖² (with its safety factor) for the options'
        backend, device and precision, built on first use."""
        name = backends.resolve(opts.backend, opts.device)
        key = (name, str(opts.device), None if opts.dtype is None else np.dtype(opts.dtype).name)
        if key not in self._meshes:
            be = backends.get(name)
            self._meshes[key] = _Tables(be, be.mesh(self.topology, device=opts.device, dtype=opts.dtype))
        return self._meshes[key]

    def _solve(self, S, opts: Options, frame, kind: str, progress, callback, warm=None,
               stop_tol: float = 0.0) -> tuple[DenoiseResult, "_Warm"]:
        """The model's solve of ``S`` in ``frame``, its (centre, scale) normalisation (used when
        ``opts.normalize``); ``stop_tol``: as in :func:`iterate`. Returns the result and the
        solve's state. ``warm``, the state of an earlier solve of the same ``S`` with the same
        options but for λ and ν, is started from (its iterate and dual); with the same λ and ν
        too, that solve is gone on with (its result, and the step it stopped at)."""
        centre, scale = frame if opts.normalize else (np.zeros(S.shape[1]), 1.0)
        Sn = normalize(S, centre, scale)
        tables = self._tables(opts)
        w1, lam_eff = fidelity_weights(opts.fidelity, opts.lam)
        same = (id(tables), w1, opts.group, opts.odd_weight, opts.normalize)
        warm = warm if warm is not None and warm.same == same else None
        resume = warm is not None and (warm.lam, warm.nu) == (lam_eff, opts.nu)
        if warm is not None:
            state = warm.state
            if not resume:
                state.retarget(lam=lam_eff, nu=opts.nu)
            E0 = warm.result.initial_energy * (opts.nu / warm.nu)  # E(S̃) = ν Σ ‖W_high S̃‖: no fidelity term
        else:
            state = tables.backend.solver(tables.mesh, Sn, lam=lam_eff, nu=opts.nu, w1=w1, group=opts.group,
                                          odd_weight=opts.odd_weight)
            if tables.lipschitz_w is None:
                # ‖D W_high‖ ≤ ‖W_high‖ for ω ≤ 1, so the full operator's norm is a safe Lipschitz bound
                # (for ω = 0 it is 1-30 % above the exact one on fandisk, rockerarm and twelve).
                tables.lipschitz_w = state.op_norm_sq(LANCZOS_STEPS, 0) * LIPSCHITZ_SAFETY
            E0 = state.energy()  # at S̃, by the backend
        res = warm.result if resume else DenoiseResult(
            vertices=S, initial_energy=E0, lipschitz_w=tables.lipschitz_w, backend=tables.backend.name,
            device=state.device_name, params=_params(opts, kind), model={**opts.model(), "frame": (centre, scale)})
        if resume:  # the same λ and ν, other options (the refine stages a weaker strength chose): those are these
            res.params.update(_params(opts, kind))
        out, step = iterate(state, Sn, opts, res, n_active=int(np.count_nonzero(self.topology.valence)),
                            progress=progress, callback=callback, step=warm.step if resume else None,
                            stop_tol=stop_tol)
        res.vertices = denormalize(out, centre, scale)
        return res, _Warm(state, same, lam_eff, opts.nu, step, res)


@dataclass
class _Warm:
    """A finished solve's state, for a repeat at other λ and ν to start from."""

    state: object
    same: tuple  # what a repeat must share: the tables, the ℓ1 fidelity weight, the group, ω, the frame
    lam: float
    nu: float
    step: object  # the step to go on with (iterate)
    result: "DenoiseResult"  # its initial_energy is E(S̃)


@dataclass
class _Tables:
    """What a Denoiser keeps per backend, device and precision."""

    backend: object
    mesh: object
    lipschitz_w: float | None = None


def _solve_choices(chosen: dict) -> dict:
    """The automatic choices that change the solve or its refine stages (not the normal filter)."""
    return {k: v for k, v in chosen.items() if k in AUTO_SOLVE_FIELDS}


# --------------------------------------------------------------------------- one-shot wrappers


def denoise(vertices, faces, options: Options | None = None, *, progress: bool = False, callback=None,
            **overrides) -> DenoiseResult:
    """Denoise vertex positions with the ℓ1+ℓ2 wavelet-frame model (paper eq. 6), by default
    without its first-difference rows, with λ, ν, the polish, the displacement and the normal
    filtering chosen from the input's noise estimate (``auto``; docs/design.md §8), and followed
    by the refine stages (``odd_weight=1, lam=11, nu=2, polish=0, displacement="free",
    unfold=False`` is the paper's model: with those four given, the estimate is off and so is the
    normal filtering). Where the estimate chooses λ or ν, a connected component with fewer than
    ``estimate.AUTO_MIN_INTERIOR`` (40) vertices off its open boundaries and fewer than
    ``estimate.SMALL_COMPONENT`` (100) in all comes back as it was, and the estimate, the
    whiteness guard and the solve see only the others: that few vertices do not tell noise from
    shape (``params["kept_vertices"]``; give λ and ν, or ``auto=False``, to solve every
    component; with no larger component a ``UserWarning`` says that nothing was solved).

    .. math::

        \\min_S \\; \\|S - \\tilde S\\|_1 + \\frac{\\lambda}{2}\\|S - \\tilde S\\|_2^2
              + \\nu \\sum_g \\|(D W S)_g\\|_2

    Parameters
    ----------
    vertices : (n, 3) float
        Noisy vertex positions S̃.
    faces : (m, 3) int
        Triangles.
    options : Options, optional
        All parameters at once; the keywords below override them.
    progress : bool
        Show a tqdm bar over outer iterations.
    callback : callable, optional
        Called with a dict after each outer iteration; returning True stops. Its
        ``operator_applications`` counts the current solve's (the whiteness guard may run several).
    **overrides
        Any field of :class:`~warpframe.Options`: ``lam``, ``nu``, ``polish`` and
        ``displacement`` (default: from the noise estimate; with ``auto=False`` 100, 6, 8 and
        ``"normal"`` for ``"l1+l2"``; ν = 2 for ``"l1"``, 0.005 for ``"l2"``), ``auto``
        (default True), ``strength`` (default None: 1, the noise taken as its estimate, under
        the whiteness guard, which halves it, when what strength 1 removed is structure, until
        the removed part is mostly rough; a given strength is used as it is),
        ``fidelity``, ``group``, ``odd_weight`` (default 0), ``sharpness`` (8), ``unfold``,
        ``pin_boundary``, ``normal_filter`` (default: from the estimate; 0 without it),
        ``backend``, ``device``, ``dtype`` (working precision of the fast
        backends, default float32; NumPy is float64), ``tol``, ``max_outer``,
        ``inner_iters``, ``schedule``, ``normalize``.

    Returns
    -------
    DenoiseResult
    """
    n = validate_vertices(vertices).shape[0]
    return Denoiser(faces, n, options=options, **overrides).denoise(vertices, progress=progress, callback=callback)


def denoise_field(values, faces, options: Options | None = None, *, progress: bool = False, callback=None,
                  **overrides) -> DenoiseResult:
    """Denoise a function on a mesh: ``values`` of shape (n,) or (n, d).

    The field is normalised by its own midrange and range (its largest column range). With
    ``auto`` (the default, ``"l1+l2"``), λ and ν left unset follow the field's noise estimate
    (:func:`warpframe.estimate_field_noise`, :data:`warpframe.estimate.FIELD_RULE`; ``strength``
    > 1 smooths more); without it, or on a mesh too small to estimate, the paper model's
    defaults apply (λ = 11, ν = 2). ω = 1, no refine stages (their keywords, ``polish``,
    ``sharpness``, ``displacement``, ``unfold``, ``pin_boundary`` and ``normal_filter``, are a
    ValueError). Other parameters as in :func:`denoise`. ``result.vertices`` holds the denoised values, with the shape of ``values``.
    """
    check_field_keywords(overrides)
    n = validate_vertices(values, name="values", ncols=None).shape[0]
    return Denoiser(faces, n, options=options, **overrides).denoise_field(values, progress=progress, callback=callback)
