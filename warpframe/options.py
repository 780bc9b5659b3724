"""Every default and every choice of warpframe, in one place.

:class:`Options` is the frozen set of parameters that :func:`warpframe.denoise`,
:func:`warpframe.denoise_field`, :class:`warpframe.Denoiser`, the CLI, the batch driver and the
benchmarks read. A field left ``None`` takes its measured default when the options are
resolved for a kind of input (:meth:`Options.resolve`). For surfaces with the ``"l1+l2"``
fidelity, ``auto`` (on by default) first fills λ, ν, the polish, the displacement and the
normal filtering from the input's noise estimate (:mod:`warpframe.estimate`, docs/design.md
§8), and for functions on meshes λ and ν from theirs; the fixed defaults below are what
``auto=False`` gives:

- **surfaces** (vertex positions, ``"l1+l2"``): ω = 0, λ = 100, ν = 6, 8 polish steps of
  sharpness 8, normal displacement, no normal filtering (``bench/results/defaults.md``,
  docs/design.md §5);
- **the paper's model** (fields, and the ``"l1"``/``"l2"`` fidelities on surfaces): λ = 11,
  ν = 2 (0.005 for ``"l2"``), ω = 1 for fields (docs/design.md §2).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

FIDELITIES = ("l1+l2", "l1", "l2")
GROUPS = ("coordinate", "vertex", "none")
DISPLACEMENTS = ("normal", "free")
BACKEND_CHOICES = ("auto", "warp", "opencl", "numpy")
DTYPE_CHOICES = ("float32", "float64")
KINDS = ("surface", "field")
#: The fields of the solve and its refine stages that the noise estimate fills when ``auto`` is
#: on (warpframe.estimate.AutoRule); leaving one of them ``None`` is what turns the estimate on.
AUTO_SOLVE_FIELDS = ("lam", "nu", "polish", "displacement")
#: Every field that the estimate fills: those, and the normal filtering after the whiteness
#: guard, which alone does not turn the estimate on (given λ, ν, polish and displacement, as
#: the paper's model is, it stays at its fixed default 0).
AUTO_FIELDS = AUTO_SOLVE_FIELDS + ("normal_filter",)
#: The same for functions on meshes (warpframe.estimate.FieldRule).
AUTO_FIELD_FIELDS = ("lam", "nu")
#: The options of the surface's refine stages and normal filtering: a function on a mesh has
#: none of them, and ``denoise_field`` refuses them as keywords rather than ignore them.
SURFACE_ONLY_FIELDS = ("polish", "sharpness", "displacement", "unfold", "pin_boundary", "normal_filter")


def check_field_keywords(overrides: dict) -> None:
    """ValueError naming the keywords of ``overrides`` that only surfaces have
    (:data:`SURFACE_ONLY_FIELDS`), for ``denoise_field``."""
    given = [k for k in SURFACE_ONLY_FIELDS if k in overrides]
    if given:
        raise ValueError(f"denoise_field has no refine stages: {', '.join(given)} "
                         f"{'applies' if len(given) == 1 else 'apply'} to surfaces only (denoise)")


@dataclass(frozen=True)
class ModelDefaults:
    """Measured defaults of one kind of input."""

    lam: float
    nu: dict
    odd_weight: float
    polish: int = 0
    sharpness: float = 0.0
    displacement: str = "free"
    unfold: bool = False
    normal_filter: int = 0

    def keywords(self, fidelity: str = "l1+l2") -> dict:
        """The model keywords ``lam``, ``nu`` and ``odd_weight`` of these defaults."""
        return {"lam": self.lam, "nu": self.nu[fidelity], "odd_weight": self.odd_weight}


#: The paper's model (ω = 1), measured on surfaces before the options beyond the paper existed.
PAPER = ModelDefaults(lam=11.0, nu={"l1+l2": 2.0, "l1": 2.0, "l2": 0.005}, odd_weight=1.0)
#: Surfaces, measured with every option (bench/results/defaults.md); λ and ν only for "l1+l2",
#: the other fidelities keep the paper model's values.
SURFACE = ModelDefaults(lam=100.0, nu={"l1+l2": 6.0, "l1": 2.0, "l2": 0.005}, odd_weight=0.0, polish=8,
                        sharpness=8.0, displacement="normal")
DEFAULTS = {"surface": SURFACE, "field": PAPER}


@dataclass(frozen=True)
class Schedule:
    """How the solver iterates (docs/design.md §3).

    ``method="alm"``: ALM-APG with the penalty schedule σ₀, ``σ ← σ·growth + step`` (capped at
    ``sigma_max``) and ``inner_iters`` APG iterations per outer iteration.
    ``method="primal-dual"``: the accelerated primal-dual iteration with the first step
    ``τ₀ = tau_scale · (ḡ/ν) · (λḡ/ν)^tau_power`` (``solver.first_step``), ``inner_iters``
    iterations between two duality-gap checks (one "outer iteration"), and after each check the
    step ratio rebalanced by the certificate's two halves (``balance``, ``solver.rebalanced``);
    ``sigma0``, ``growth`` and ``step`` are unused.
    """

    name: str
    sigma0: float
    growth: float
    step: float
    inner_iters: int
    sigma_max: float = math.inf
    #: Fixed APG step; None (the default) uses τ = 1/L. The paper's τ = 1 diverges for L > 2.
    tau: float | None = None
    method: str = "alm"
    #: Primal-dual only: the first step's constant and power (solver.first_step), fitted on a training
    #: split of procedural and shared meshes under four noise families, with the automatic parameters,
    #: and reported on other models and another seed in bench/results/first_step.md.
    tau_scale: float = 150.0
    tau_power: float = 1.0
    #: Primal-dual only: the band (lo, hi) of the certificate's group share that leaves the steps as
    #: they are; outside it τ is divided (above) or multiplied (below) by balance_factor, whose
    #: exponent shrinks by balance_decay with each change (solver.rebalanced). None: never rebalanced.
    #: Band and factor fitted on the first step's training split in bench/results/step_balance.md.
    balance: tuple[float, float] | None = (0.3, 0.7)
    balance_factor: float = 2.0
    balance_decay: float = 0.95
    #: Primal-dual only: the certified relative gap below which the ratio stays as it is (near the
    #: minimum the share fluctuates, and each change would set the accelerated sequence back).
    balance_until: float = 1e-4

    def next(self, sigma: float) -> float:
        return min(sigma * self.growth + self.step, self.sigma_max)


#: ALM's stopping rule for the "l1" fidelity: the RMS constraint residual in the normalised frame,
#: whose unit for surfaces is 80 mean edge lengths (model.FRAME_EDGES): 2.4e-5 edge lengths.
RESIDUAL_TOL = 3e-7

SCHEDULES = {
    "primal-dual": Schedule("primal-dual", sigma0=0.0, growth=1.0, step=0.0, inner_iters=10, method="primal-dual"),
    "fast": Schedule("fast", sigma0=1.0, growth=1.5, step=0.0, inner_iters=5, sigma_max=1e4),
    "paper": Schedule("paper", sigma0=1.0, growth=1.0, step=1.0, inner_iters=25),
}


# --------------------------------------------------------------------------- checks


def check_choice(value, allowed, what: str) -> str:
    if not isinstance(value, str):
        raise TypeError(f"Expected a string for '{what}', but got {type(value).__name__}.")
    if value not in allowed:
        raise ValueError(f"Unknown {what} {value!r}; expected one of {', '.join(map(repr, allowed))}.")
    return value


def check_positive(value, what: str, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"Expected a number for '{what}', but got {type(value).__name__}.")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"'{what}' must be a finite {'non-negative' if allow_zero else 'positive'} number, got {value!r}.")
    return v


#: The range of λ and ν: the fast backends work in float32 (largest value 3.4e38) and form
#: products such as λ·σ with σ up to 1e4 on the "fast" schedule (``SCHEDULES["fast"].sigma_max``),
#: so 1e30 keeps four orders of magnitude of headroom; below 1e-30 a weight comes near float32's
#: smallest normal number (1.2e-38), where its products with small step sizes flush to zero.
WEIGHT_RANGE = (1e-30, 1e30)


def check_weight(value, what: str) -> float:
    """A model weight (λ, ν): positive, finite and within :data:`WEIGHT_RANGE`."""
    v = check_positive(value, what)
    lo, hi = WEIGHT_RANGE
    if not lo <= v <= hi:
        raise ValueError(f"'{what}' must lie in [{lo:g}, {hi:g}] (the float32 working precision cannot hold the "
                         f"solver's products beyond that), got {value!r}.")
    return v


def check_flag(value, what: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"Expected True or False for '{what}', but got {type(value).__name__}.")
    return bool(value)


def check_count(value, what: str, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        kind = "positive" if minimum == 1 else "non-negative"
        raise ValueError(f"'{what}' must be a {kind} integer, got {value!r}.")
    return int(value)


def check_odd_weight(value) -> float:
    """ω must be a number in [0, 1]."""
    w = check_positive(value, "odd_weight", allow_zero=True)
    if w > 1.0:
        raise ValueError(f"'odd_weight' must lie in [0, 1], got {value!r}.")
    return w


def check_balance(schedule: Schedule) -> None:
    """A primal-dual schedule's rebalancing: a band 0 ≤ lo ≤ hi ≤ 1 of the group share, a finite
    factor ≥ 1 (below 1 it would turn the other way), a decay in (0, 1), which bounds the total,
    and a finite relative gap ≥ 0 below which the ratio stays."""
    band, f, decay, until = schedule.balance, schedule.balance_factor, schedule.balance_decay, schedule.balance_until
    ok = (isinstance(band, tuple) and len(band) == 2 and all(isinstance(b, (int, float)) for b in band)
          and 0.0 <= band[0] <= band[1] <= 1.0 and isinstance(f, (int, float)) and math.isfinite(f) and f >= 1.0
          and isinstance(decay, (int, float)) and 0.0 < decay < 1.0
          and isinstance(until, (int, float)) and math.isfinite(until) and until >= 0.0)
    if not ok:
        raise ValueError(f"A schedule's balance must be a band (lo, hi) with 0 <= lo <= hi <= 1, balance_factor a "
                         f"finite number >= 1, 0 < balance_decay < 1 and balance_until a finite gap >= 0; got "
                         f"{band!r}, {f!r}, {decay!r}, {until!r}.")


def check_schedule(schedule, inner_iters=None, fidelity: str = "l1+l2") -> Schedule:
    """The schedule for a name or a Schedule; None picks "primal-dual", or "fast" for the
    ``"l1"`` fidelity, whose energy is not strongly convex (no finite duality-gap certificate)."""
    if schedule is None:
        schedule = "fast" if fidelity == "l1" else "primal-dual"
    if isinstance(schedule, str):
        schedule = SCHEDULES[check_choice(schedule, tuple(SCHEDULES), "schedule")]
    elif not isinstance(schedule, Schedule):
        raise TypeError(f"Expected a schedule name or Schedule, but got {type(schedule).__name__}.")
    check_choice(schedule.method, ("alm", "primal-dual"), "schedule method")
    if schedule.method == "primal-dual" and fidelity == "l1":
        raise ValueError("The primal-dual schedule needs a strongly convex fidelity (λ > 0): use fidelity "
                         "'l1+l2' or 'l2', or schedule 'fast' or 'paper' with 'l1'.")
    if schedule.method == "primal-dual" and schedule.balance is not None:
        check_balance(schedule)
    if inner_iters is not None:
        schedule = dataclasses.replace(schedule, inner_iters=check_count(inner_iters, "inner_iters"))
    return schedule


def fidelity_weights(fidelity: str, lam: float) -> tuple[float, float]:
    """(w1, λ_eff): the ℓ1 weight and the quadratic weight of a fidelity variant."""
    check_choice(fidelity, FIDELITIES, "fidelity")
    if fidelity == "l1+l2":
        return 1.0, float(lam)
    if fidelity == "l1":
        return 1.0, 0.0
    return 0.0, 1.0


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class Options:
    """The parameters of one denoise; ``None`` means "the measured default" (see the module).

    Attributes
    ----------
    lam : float, optional
        Quadratic fidelity weight λ (normalised frame; ignored by ``"l1"`` and ``"l2"``).
    nu : float, optional
        Regulariser weight ν (normalised frame).
    fidelity : {"l1+l2", "l1", "l2"}
    group : {"coordinate", "vertex", "none"}
    odd_weight : float in [0, 1], optional
        Weight ω of the odd (first-difference) high-pass rows 4-6; the paper's model is 1.
    polish : int ≥ 0, optional
        Taubin λ|μ iterations after the solve (surfaces only). See :mod:`warpframe.refine`.
    sharpness : float ≥ 0, optional
        Exponent p of the polish's neighbour weights ``max(n_i·n_j, 0)^p`` (0: uniform).
    displacement : {"normal", "free"}, optional
        ``"normal"`` keeps only each vertex's motion along the denoised normal (surfaces only);
        the normal filtering, when on, comes after it and moves vertices along face normals.
    normal_filter : int ≥ 0, optional
        Iterations of bilateral normal filtering after the other stages (surfaces only;
        :func:`warpframe.refine.filter_normals`): the face normals are filtered over the faces
        that share an edge, and the vertices moved to fit them, the boundary held.
    unfold : bool, optional
        The fold guard (surfaces only; default off): the result gets no folded face that the
        input does not have (:func:`warpframe.refine.unfold`). Off by default because it costs
        sharp parts accuracy (bench/results/folds.md).
    pin_boundary : bool
        Surfaces only: the vertices on an open boundary, an edge of one face (the rims of holes
        and of open scans, non-manifold vertices on such an edge included:
        :meth:`~warpframe.topology.Topology.open_rim`), keep their input positions (default off).
    backend : {"auto", "warp", "opencl", "numpy"}
    device : str or int, optional
        ``"cpu"``/``"cuda:0"`` for Warp, an index or name for OpenCL.
    dtype : {"float32", "float64"}, optional
        Working precision of the fast backends (default float32; NumPy is always float64).
    tol : float
        Stop when the duality gap certifies a relative energy gap ``(E − E*)/E* ≤ tol``
        (docs/design.md §3b), checked once per outer iteration. For ``"l1"``, which has no such
        certificate, ALM stops when its RMS constraint residual falls below ``RESIDUAL_TOL``.
    max_outer : int
        Outer iterations at most: gap checks for "primal-dual", penalty updates for ALM.
    inner_iters : int, optional
        Iterations per outer iteration (default from the schedule: 10 primal-dual, 5 or 25 APG).
    schedule : {"primal-dual", "fast", "paper"} or Schedule, optional
        Default "primal-dual" ("fast" for ``"l1"``).
    normalize : bool
        Solve in the normalised frame (docs/design.md §2).
    auto : bool
        With the ``"l1+l2"`` fidelity: derive λ, ν, the polish, the displacement and the normal
        filtering (surfaces),
        or λ and ν (functions, with ``normalize``), that are left ``None`` from the input's noise
        estimate (default on). ``False`` gives the fixed defaults of the module docstring.
    strength : float > 0, optional
        For ``auto``: treat the noise as this many times its estimate; above 1 smooths more,
        below 1 keeps more of the input (it scales the estimate after its floor, so a small
        strength weakens even a clean-looking input). Left ``None`` (the default), it is 1 under
        the whiteness guard: when what strength 1 removed is not white noise but structure, it
        is halved until the removed part is mostly the noise's roughest (with outliers: until it
        looks white; :class:`warpframe.estimate.AutoRule`); a given strength is used as it is.
    """

    lam: float | None = None
    nu: float | None = None
    fidelity: str = "l1+l2"
    group: str = "coordinate"
    odd_weight: float | None = None
    polish: int | None = None
    sharpness: float | None = None
    displacement: str | None = None
    unfold: bool | None = None
    pin_boundary: bool = False
    normal_filter: int | None = None
    backend: str = "auto"
    device: object = None
    dtype: object = None
    tol: float = 1e-4
    max_outer: int = 200
    inner_iters: int | None = None
    schedule: object = None
    normalize: bool = True
    auto: bool = True
    strength: float | None = None

    def replace(self, **changes) -> "Options":
        """A copy with ``changes``; an unknown name is a TypeError that names it."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise TypeError(f"Unknown option {unknown[0]!r}; expected one of {', '.join(sorted(names))}.")
        return dataclasses.replace(self, **changes)

    def resolve(self, kind: str = "surface") -> "Options":
        """The options with every default filled in for ``kind`` ("surface" or "field") and
        every value checked (ValueError/TypeError naming the parameter)."""
        check_choice(kind, KINDS, "kind")
        d = DEFAULTS[kind]
        fidelity = check_choice(self.fidelity, FIDELITIES, "fidelity")
        # the surface λ and ν were measured for "l1+l2" only; the other fidelities keep the paper's
        model = d if fidelity == "l1+l2" else PAPER
        pick = lambda value, default: default if value is None else value  # noqa: E731
        return Options(
            lam=check_weight(pick(self.lam, model.lam), "lam"),
            nu=check_weight(pick(self.nu, d.nu[fidelity]), "nu"),
            fidelity=fidelity,
            group=check_choice(self.group, GROUPS, "group"),
            odd_weight=check_odd_weight(pick(self.odd_weight, d.odd_weight)),
            polish=check_count(pick(self.polish, d.polish), "polish", minimum=0),
            sharpness=check_positive(pick(self.sharpness, d.sharpness), "sharpness", allow_zero=True),
            displacement=check_choice(pick(self.displacement, d.displacement), DISPLACEMENTS, "displacement"),
            unfold=check_flag(pick(self.unfold, d.unfold), "unfold"),
            pin_boundary=check_flag(self.pin_boundary, "pin_boundary"),
            normal_filter=check_count(pick(self.normal_filter, d.normal_filter), "normal_filter", minimum=0),
            backend=check_choice(self.backend, BACKEND_CHOICES, "backend"),
            device=self.device,
            dtype=self.dtype,
            tol=check_positive(self.tol, "tol"),
            max_outer=check_count(self.max_outer, "max_outer"),
            inner_iters=None,
            schedule=check_schedule(self.schedule, self.inner_iters, fidelity),
            normalize=bool(self.normalize),
            auto=check_flag(self.auto, "auto"),
            strength=None if self.strength is None else check_positive(self.strength, "strength"),
        )

    def filled(self, values: dict) -> "Options":
        """A copy whose fields left ``None`` take ``values`` (the explicit ones stay)."""
        return self.replace(**{k: v for k, v in values.items() if getattr(self, k) is None})

    def automatic(self, kind: str) -> bool:
        """Whether the noise estimate chooses the parameters for ``kind``: ``auto`` on, the
        ``"l1+l2"`` fidelity, and at least one of the parameters it fills left ``None`` (for a
        surface λ, ν, polish, displacement, normal filtering; for a field λ and ν, with ``normalize`` on)."""
        check_choice(kind, KINDS, "kind")
        if not (check_flag(self.auto, "auto") and self.fidelity == "l1+l2"):
            return False
        if kind == "field":
            return bool(self.normalize) and any(getattr(self, k) is None for k in AUTO_FIELD_FIELDS)
        return any(getattr(self, k) is None for k in AUTO_SOLVE_FIELDS)

    def model(self) -> dict:
        """The keywords of :func:`warpframe.energy` that define the minimised model."""
        return {"lam": self.lam, "nu": self.nu, "fidelity": self.fidelity, "group": self.group,
                "odd_weight": self.odd_weight}
