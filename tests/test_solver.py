import dataclasses

import numpy as np
import pytest

import warpframe as wf
from warpframe.options import SCHEDULES, Schedule
from warpframe.meshes import icosphere, omega1, tri_grid
from warpframe.metrics import mean_edge_length, surface_changes
from warpframe.model import component_normalization, energy_terms, normalize
from warpframe.topology import REGULAR, build_topology

from reference_solvers import chambolle_pock


def surface_frame(noisy, F):
    """The (centre, unit) of a one-component surface's normalised frame, as the solver uses it."""
    c, s = component_normalization(noisy, build_topology(F, len(noisy)))
    return c[0], float(s[0, 0])


@pytest.fixture(scope="module")
def small_noisy():
    V, F = icosphere(1)
    V = V * (1 + 0.1 * V[:, :1])
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=1)
    return V, F, noisy


CASES = [
    ("l1+l2", "coordinate", 2.0),
    ("l1+l2", "vertex", 2.0),
    ("l1", "coordinate", 2.0),
    ("l1", "vertex", 2.0),
    ("l2", "none", 0.005),
    ("l2", "coordinate", 0.005),
]


# The minimiser tests return the solution as it is (displacement
# "free"), so that the output is the minimiser whose energy they check. They use 20 APG steps
# per outer iteration: with the default 5 and σ up to 1e4, the inexact inner solves leave this
# 42-vertex mesh at a relative gap of about 1e-4 (on fandisk and the 35k bunny, 2e-5 or less:
# bench/results/schedules.md and the sweep in the issue note).
ACCURATE = Schedule("accurate", sigma0=1.0, growth=1.5, step=0.0, inner_iters=20, sigma_max=1e4)


# every case by ALM; the strongly convex ones (not "l1", which the primal-dual schedule refuses)
# also by the primal-dual default
SOLVES = [(*c, ACCURATE) for c in CASES] + [(*c, "primal-dual") for c in CASES if c[0] != "l1"]


@pytest.mark.parametrize("fidelity, group, nu, schedule", SOLVES,
                         ids=[f"{f}-{g}-{'alm' if s is ACCURATE else s}" for f, g, _, s in SOLVES])
def test_reaches_the_minimum(small_noisy, fidelity, group, nu, schedule):
    V, F, noisy = small_noisy
    c, s = surface_frame(noisy, F)
    Sn = normalize(noisy, c, s)
    topo = build_topology(F, len(V))
    x = chambolle_pock(topo, Sn, lam=11.0, nu=nu, fidelity=fidelity, group=group, iters=20000)
    e_ref = energy_terms(x, Sn, topo, lam=11.0, nu=nu, fidelity=fidelity, group=group, odd_weight=1.0)["total"]
    res = wf.denoise(noisy, F, odd_weight=1.0, displacement="free", polish=0, unfold=False, lam=11.0, nu=nu, fidelity=fidelity, group=group, tol=1e-6, schedule=schedule, max_outer=1000, backend="numpy")
    assert res.converged
    if fidelity != "l1":
        # the certificate bounds the true relative gap (e_ref ≥ E*, so this is implied by it)
        assert (res.energy[-1] - e_ref) / e_ref <= res.gap[-1] <= 1e-6
    e = energy_terms(normalize(res.vertices, c, s), Sn, topo, lam=11.0, nu=nu, fidelity=fidelity, group=group,
                     odd_weight=1.0)["total"]
    assert e == pytest.approx(res.energy[-1], rel=1e-9)
    # the public energy, given the result's model, evaluates the same model in the same frame
    assert wf.energy(res.vertices, noisy, F, **res.model) == pytest.approx(res.energy[-1], rel=1e-9)
    assert np.all(res.model["frame"][1] == s)
    assert abs(e - e_ref) <= 1e-4 * e_ref
    # the result is not the input: the minimum is a real smoothing
    assert np.max(np.abs(res.vertices - noisy)) > 1e-3 * s


@pytest.mark.parametrize("odd_weight, group, nu", [(0.0, "coordinate", 3.0), (0.0, "vertex", 4.0), (0.5, "coordinate", 2.0)])
def test_reaches_the_minimum_with_weighted_odd_rows(small_noisy, odd_weight, group, nu):
    # The reference weights the rows of its explicit W_high itself, so a kernel that forgot the
    # weight in the prox, the adjoint or the energy would miss this minimum.
    V, F, noisy = small_noisy
    c, s = surface_frame(noisy, F)
    Sn = normalize(noisy, c, s)
    topo = build_topology(F, len(V))
    kw = dict(lam=11.0, nu=nu, fidelity="l1+l2", group=group)
    x = chambolle_pock(topo, Sn, odd_weight=odd_weight, iters=20000, **kw)
    e_ref = energy_terms(x, Sn, topo, odd_weight=odd_weight, **kw)["total"]
    res = wf.denoise(noisy, F, displacement="free", polish=0, unfold=False, odd_weight=odd_weight, tol=1e-6, max_outer=1000, backend="numpy", **kw)
    assert res.converged and res.params["odd_weight"] == odd_weight
    e = energy_terms(normalize(res.vertices, c, s), Sn, topo, odd_weight=odd_weight, **kw)["total"]
    assert e == pytest.approx(res.energy[-1], rel=1e-9)
    assert abs(e - e_ref) <= 1e-4 * e_ref
    # and it is a different minimum from the paper's model (ω = 1)
    paper = wf.denoise(noisy, F, displacement="free", polish=0, unfold=False, odd_weight=1.0, tol=1e-6, max_outer=500, backend="numpy", **kw)
    assert np.max(np.abs(paper.vertices - res.vertices)) > 1e-3 * s


def test_default_tolerance_is_within_gap(small_noisy):
    V, F, noisy = small_noisy
    c, s = surface_frame(noisy, F)
    Sn = normalize(noisy, c, s)
    topo = build_topology(F, len(V))
    x = chambolle_pock(topo, Sn, lam=11.0, nu=2.0, fidelity="l1+l2", group="coordinate", iters=20000)
    e_ref = energy_terms(x, Sn, topo, lam=11.0, nu=2.0, odd_weight=1.0)["total"]
    res = wf.denoise(noisy, F, odd_weight=1.0, displacement="free", polish=0, unfold=False, lam=11.0, nu=2.0, backend="numpy")
    assert res.converged and abs(res.energy[-1] - e_ref) <= 1e-4 * e_ref


def test_paper_and_default_schedules_agree(small_noisy):
    V, F, noisy = small_noisy
    a = wf.denoise(noisy, F, odd_weight=1.0, displacement="free", polish=0, unfold=False, lam=11.0, nu=2.0, schedule="paper", tol=1e-6, max_outer=1000, backend="numpy")
    b = wf.denoise(noisy, F, odd_weight=1.0, displacement="free", polish=0, unfold=False, lam=11.0, nu=2.0, tol=1e-6, backend="numpy")
    c = wf.denoise(noisy, F, odd_weight=1.0, displacement="free", polish=0, unfold=False, lam=11.0, nu=2.0, schedule="fast", tol=1e-6, max_outer=1000, backend="numpy")
    assert a.converged and b.converged and c.converged
    # each within its certified 1e-6 of the minimum, so within 2e-6 of each other
    assert a.energy[-1] == pytest.approx(b.energy[-1], rel=2e-6)
    assert c.energy[-1] == pytest.approx(b.energy[-1], rel=2e-6)
    assert b.operator_applications < c.operator_applications < a.operator_applications
    # ALM: one pair per iteration and one per gap check; primal-dual: the check is part of a block's last iteration
    assert c.operator_applications == 6 * c.outer_iterations and b.operator_applications == 10 * b.outer_iterations
    # the energy is only weakly convex (λ small in the normalised frame), so positions at equal
    # energy may still differ a little: check them loosely, the energies tightly
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-2 * np.ptp(noisy))


def test_energy_decreases_from_input(small_noisy):
    V, F, noisy = small_noisy
    res = wf.denoise(noisy, F)
    assert res.energy[-1] < res.initial_energy


def test_paper_nu_is_a_no_op(small_noisy):
    # docs/design.md §2: on normalised meshes the paper's ν = 0.2 returns the input unchanged (paper model).
    V, F, noisy = small_noisy
    res = wf.denoise(noisy, F, odd_weight=1.0, displacement="free", polish=0, unfold=False, lam=11.0, nu=0.2, tol=1e-6, backend="numpy")
    np.testing.assert_allclose(res.vertices, noisy, atol=1e-5 * np.ptp(noisy))


@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_denoising_raises_snr(backend):
    V, F = omega1(3)
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.3, amplitude=2.0, seed=0)
    res = wf.denoise(noisy, F, lam=100.0, nu=4.0, backend=backend)
    before, after = wf.snr(noisy, V), wf.snr(res.vertices, V)
    assert after >= before + 3.0, (before, after)
    assert wf.normal_error(res.vertices, F, V) < wf.normal_error(noisy, F, V)


def test_output_dtype_and_order(small_noisy):
    V, F, noisy = small_noisy
    r32 = wf.denoise(noisy.astype(np.float32), F, backend="numpy")
    assert r32.vertices.dtype == np.float32 and r32.vertices.shape == noisy.shape
    r64 = wf.denoise(noisy, F, backend="numpy")
    np.testing.assert_allclose(r32.vertices, r64.vertices, atol=1e-5 * np.ptp(noisy))
    ri = wf.denoise(np.round(noisy * 1000).astype(np.int64), F)
    assert ri.vertices.dtype == np.float64


def test_divergence_is_an_error(small_noisy):
    V, F, noisy = small_noisy
    # the paper's step τ = 1 diverges for λ = 11 (docs/design.md §3): that must raise, never return a mesh
    paper_tau = dataclasses.replace(SCHEDULES["paper"], tau=1.0)
    with pytest.raises(wf.DivergenceError, match="no result"):
        wf.denoise(noisy, F, lam=11.0, nu=2.0, schedule=paper_tau, max_outer=50, backend="numpy")


def test_denoise_field_shapes():
    V, F = icosphere(2)
    f = np.sin(3 * V[:, 0]) + (V[:, 2] > 0)
    noisy, _ = wf.add_mixed_noise_field(f, impulse_ratio=0.2, sigma=0.05, seed=0)
    r = wf.denoise_field(noisy, F, nu=1.0)
    assert r.vertices.shape == f.shape
    assert np.linalg.norm(r.vertices - f) < np.linalg.norm(noisy - f)
    r2 = wf.denoise_field(np.stack([noisy, 2 * noisy], 1), F, nu=1.0)
    assert r2.vertices.shape == (len(f), 2)


@pytest.mark.parametrize(
    "kw, exc, match",
    [
        ({"lam": -1.0}, ValueError, "lam"),
        ({"lam": 0.0}, ValueError, "lam"),
        ({"nu": 0.0}, ValueError, "nu"),
        ({"tol": -1e-3}, ValueError, "tol"),
        ({"nu": "big"}, TypeError, "nu"),
        ({"fidelity": "l3"}, ValueError, "fidelity"),
        ({"group": "face"}, ValueError, "group"),
        ({"backend": "torch"}, ValueError, "backend"),
        ({"schedule": "slow"}, ValueError, "schedule"),
        ({"schedule": "primal-dual", "fidelity": "l1"}, ValueError, "strongly convex"),
        ({"max_outer": 0}, ValueError, "max_outer"),
        ({"inner_iters": 0}, ValueError, "inner_iters"),
        ({"odd_weight": -0.1}, ValueError, "odd_weight"),
        ({"odd_weight": 1.5}, ValueError, "odd_weight"),
        ({"odd_weight": "even"}, TypeError, "odd_weight"),
        ({"schedule": dataclasses.replace(SCHEDULES["primal-dual"], balance=(0.7, 0.3))}, ValueError, "balance"),
        ({"schedule": dataclasses.replace(SCHEDULES["primal-dual"], balance_decay=0.0)}, ValueError, "balance"),
        ({"schedule": dataclasses.replace(SCHEDULES["primal-dual"], balance_decay=1.0)}, ValueError, "balance"),
        ({"schedule": dataclasses.replace(SCHEDULES["primal-dual"], balance_factor=0.5)}, ValueError, "balance"),
        ({"schedule": dataclasses.replace(SCHEDULES["primal-dual"], balance_factor=np.inf)}, ValueError, "balance"),
        ({"schedule": dataclasses.replace(SCHEDULES["primal-dual"], balance=(0.1, 0.5, 0.9))}, ValueError, "balance"),
        ({"schedule": dataclasses.replace(SCHEDULES["primal-dual"], balance="0.3-0.7")}, ValueError, "balance"),
        ({"schedule": dataclasses.replace(SCHEDULES["primal-dual"], balance_until=-1.0)}, ValueError, "balance"),
    ],
)
def test_parameter_validation(small_noisy, kw, exc, match):
    V, F, noisy = small_noisy
    with pytest.raises(exc, match=match):
        wf.denoise(noisy, F, **kw)


def test_field_length_mismatch():
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="out of range"):
        wf.denoise_field(np.zeros(len(V) - 1), F)


@pytest.mark.parametrize("kw", [{"polish": 3}, {"pin_boundary": True}, {"displacement": "free", "normal_filter": 2}])
def test_field_refuses_the_surface_stages_it_would_ignore(kw):
    """A function on a mesh has no refine stages: their keywords were accepted and changed
    nothing; now they are refused by name, through the function and a Denoiser alike."""
    V, F = icosphere(1)
    values = V[:, 0]
    for call in (lambda: wf.denoise_field(values, F, **kw), lambda: wf.Denoiser(F, len(V)).denoise_field(values, **kw)):
        with pytest.raises(ValueError, match=f"no refine stages: {', '.join(kw)}"):
            call()


def _folded_by_loops(V, F):
    """The folds of metrics.folded_faces, with loops: a face whose unit normal has a negative dot
    product with the sum of its corners' area-weighted vertex normals."""
    cross = [np.cross(V[b] - V[a], V[c] - V[a]) for a, b, c in F.tolist()]
    vn = np.zeros_like(V)
    for f, c in zip(F.tolist(), cross):
        for v in f:
            vn[v] += c
    vn = [x / np.linalg.norm(x) if np.linalg.norm(x) > 0 else x for x in vn]
    return np.array([c @ (vn[a] + vn[b] + vn[d]) < 0 for (a, b, d), c in zip(F.tolist(), cross)])


def test_surface_changes_count_folds_and_travel():
    """A vertex of a wavy grid pushed across its ring folds faces; the counts agree with a loop
    over the faces, and the largest displacement is that push, in mean edge lengths."""
    V, F = tri_grid(6, 6)
    V = V + 0.05 * np.sin(3 * V[:, [1, 0, 0]]) * np.array([0.0, 0.0, 1.0])
    t = build_topology(F, len(V))
    v = int(np.flatnonzero(t.kind == REGULAR)[0])
    W = V.copy()
    W[v, :2] = 2.0 * V[t.ring(v)[0], :2] - V[v, :2]  # the mirror image of v through a neighbour
    out = surface_changes(V, W, t)
    before, after = _folded_by_loops(V, F), _folded_by_loops(W, F)
    assert out["folded_faces"] == after.sum() > 0 and out["new_folds"] == (after & ~before).sum() > 0
    edges = {tuple(sorted(e)) for f in F.tolist() for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    mean_edge = np.mean([np.linalg.norm(V[a] - V[b]) for a, b in edges])
    assert mean_edge_length(V, t) == pytest.approx(mean_edge, rel=1e-12) == mean_edge_length(V, F)
    assert out["max_displacement"] == pytest.approx(np.linalg.norm(W[v] - V[v]) / mean_edge, rel=1e-12)
    same = surface_changes(V, V, t)
    assert same == {"folded_faces": int(before.sum()), "new_folds": 0, "max_displacement": 0.0,
                    "max_boundary_displacement": 0.0}


def test_displacement_is_measured_in_each_components_own_edges():
    """A small sphere beside a large one: a vertex of each moved by two of its own component's
    mean edge lengths reads 2, not a fraction of the mesh's mean edge (the large sphere's
    edges, ten times longer, are most of the mesh's)."""
    Vb, Fb = icosphere(3)
    Vs, Fs = icosphere(2)
    V = np.vstack([10.0 * Vb, Vs + 30.0])
    F = np.vstack([Fb, Fs + len(Vb)])
    t = build_topology(F, len(V))
    small, big = mean_edge_length(Vs, Fs), mean_edge_length(10.0 * Vb, Fb)
    for v, edge in ((len(Vb) + 5, small), (7, big)):
        W = V.copy()
        W[v] += 2.0 * edge * np.array([0.6, 0.0, 0.8])
        assert surface_changes(V, W, t)["max_displacement"] == pytest.approx(2.0, rel=1e-12)
    # a component collapsed to a point, moved by one unit: in the whole mesh's mean edge
    Vc = np.vstack([V, np.zeros_like(Vs)])
    Fc = np.vstack([F, Fs + len(V)])
    tc = build_topology(Fc, len(Vc))
    Wc = Vc.copy()
    Wc[len(V):] += [1.0, 0.0, 0.0]
    assert surface_changes(Vc, Wc, tc)["max_displacement"] == pytest.approx(1.0 / mean_edge_length(Vc, tc), rel=1e-12)


def test_denoise_reports_surface_changes():
    V, F = icosphere(3)
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.3, sigma=0.2, amplitude=1.0, seed=2)
    res = wf.denoise(noisy, F, backend="numpy", max_outer=3)
    t = build_topology(F, len(V))
    expect = surface_changes(noisy, res.vertices, t)
    assert res.surface() == expect and {k: res.stats()[k] for k in expect} == expect
    assert wf.denoise_field(noisy[:, 0], F, backend="numpy", max_outer=2).surface() is None


def test_first_step_follows_the_fitted_rule_below_the_balanced_step():
    from warpframe.options import Options
    from warpframe.solver import first_step

    sched = SCHEDULES["primal-dual"]
    L = 1.05
    for lam, nu, g in ((30.0, 4.0, 0.003), (1000.0, 6.0, 0.0008)):
        opts = Options(lam=lam, nu=nu).resolve("surface")
        expect = sched.tau_scale * (g / nu) * (lam * g / nu) ** sched.tau_power
        assert expect < 1 / np.sqrt(L) and first_step(opts, L, g) == pytest.approx(expect, rel=1e-12)
    # the outlier branch's small λ takes a smaller first step than the same ḡ at a large λ
    small, large = (first_step(Options(lam=lam, nu=4.0).resolve("surface"), L, 0.003) for lam in (30.0, 1000.0))
    assert small < large
    # an extreme λ takes the step of the nearest end of the range the rule was fitted on
    from warpframe.solver import FIRST_STEP_RATIOS

    opts = Options(lam=1e-8, nu=4.0).resolve("surface")
    lo = sched.tau_scale * (0.003 / 4.0) * FIRST_STEP_RATIOS[0] ** sched.tau_power
    assert first_step(opts, L, 0.003) == pytest.approx(lo, rel=1e-12)
    # capped at the balanced step, which an input that is already a minimiser (ḡ = 0) takes
    opts = Options(lam=1e4, nu=1.0).resolve("surface")
    assert first_step(opts, L, 10.0) == first_step(opts, L, 0.0) == pytest.approx(1 / np.sqrt(L))


def test_the_step_ratio_follows_the_certificate_halves_by_a_bounded_total():
    from warpframe.solver import rebalanced

    sched = SCHEDULES["primal-dual"]
    lo, hi = sched.balance
    f = sched.balance_factor
    # a group share above the band: the dual lags, so a shorter primal step; below: a longer one
    assert rebalanced(sched, 1.0, 1.0 - (hi + 1.0) / 2, 10.0, 0) == pytest.approx(1 / f)
    assert rebalanced(sched, 1.0, 1.0 - lo / 2, 10.0, 0) == pytest.approx(f)
    assert rebalanced(sched, 1.0, 1.0 - (lo + hi) / 2, 10.0, 0) == 1.0
    assert rebalanced(dataclasses.replace(sched, balance=None), 1.0, 0.0, 10.0, 0) == 1.0
    assert rebalanced(sched, 0.0, 0.0, 10.0, 0) == 1.0  # a zero gap: at the minimum already
    assert rebalanced(sched, 10.0, 0.0, 10.0, 0) == 1.0  # a gap ≥ E: the certificate bounds nothing
    # below the relative gap balance_until the ratio stays
    until = sched.balance_until
    assert rebalanced(sched, until * 10.0 * 0.99, 0.0, 10.0, 0) == 1.0
    assert rebalanced(sched, until * 10.0 * 1.01, 0.0, 10.0, 0) == pytest.approx(1 / f)
    # the exponent decays with each change, so all changes together stay within f^(1/(1 − decay))
    total = np.prod([rebalanced(sched, 1.0, 1.0, 10.0, j) for j in range(2000)])
    assert 1 < total < f ** (1 / (1 - sched.balance_decay)) * (1 + 1e-9)
    assert 1 < rebalanced(sched, 1.0, 1.0, 10.0, 60) < f**0.05


class _FixedCertificate:
    """A solver state whose every block certifies the same gap and entry half."""

    def __init__(self, gap, entry):
        self.cert = (gap, 10.0, entry)

    def pd_iterations(self, rows, certify=False):
        self.rows = rows

    def certificate(self):
        return self.cert


def test_the_blocks_rebalance_tau_against_sigma_and_a_resumed_solve_goes_on_with_the_changes():
    from warpframe.options import Options
    from warpframe.solver import _PrimalDualBlocks

    opts, L = Options().resolve("surface"), 1.1
    f = opts.schedule.balance_factor
    for entry, factor in ((0.05, 1 / f), (0.95, f), (0.5, 1.0)):  # group share 0.95, 0.05, 0.5
        blocks = _PrimalDualBlocks(_FixedCertificate(1.0, entry), opts, L, 0.01)
        for k in range(3):
            before = blocks.changes
            blocks.run(k)
            sigma, tau, theta = blocks.state.rows[-1]
            # the next block's τ: the sequence's next one times the factor, decayed per change
            decayed = factor ** (opts.schedule.balance_decay**before)
            assert blocks.tau == pytest.approx(tau * theta * decayed, rel=1e-12)
            assert blocks.changes == before + (factor != 1.0)
            # and the rows go on from it with στL = 1
            assert all(sg * t * L == pytest.approx(1.0, rel=1e-12) for sg, t, _ in blocks.state.rows)
            assert blocks.tau * blocks.sigma * L == pytest.approx(1.0, rel=1e-12)
        # a resumed solve starts where this one stopped, changes included
        again = _PrimalDualBlocks(_FixedCertificate(1.0, entry), opts, L, 0.01, blocks.step)
        assert again.step == blocks.step


def test_balanced_steps_reach_the_certified_gap_in_fewer_pairs_on_a_regular_sphere():
    # a fine regular sphere under mixed noise is where the dual lags (its group share climbs to
    # 0.9 and more), docs/design.md §3b; both runs are certified to the same tolerance
    V, F = icosphere(5)
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=2)
    plain = dataclasses.replace(SCHEDULES["primal-dual"], balance=None)
    runs = [wf.denoise(noisy, F, schedule=s, strength=1.0) for s in (plain, "primal-dual")]
    assert all(r.converged and r.gap[-1] <= 1e-4 for r in runs)
    assert runs[1].operator_applications <= runs[0].operator_applications - 2 * SCHEDULES["primal-dual"].inner_iters
