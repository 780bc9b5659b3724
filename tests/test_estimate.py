"""The noise estimate against the known noise of synthetic inputs, and the automatic parameters
it chooses."""

import dataclasses
import sys
import warnings

import numpy as np
import pytest

import warpframe as wf
from warpframe.estimate import AUTO_RULE, FIELD_RULE, NoiseEstimate, residual_correlation, rough_correlation
from warpframe.meshes import box, cad_part, icosphere, torus, tri_grid
from warpframe.options import SURFACE
from warpframe.topology import build_topology


@pytest.fixture(scope="module")
def sphere():
    return icosphere(5)  # 10242 vertices, 0.56 % of the radius per edge: almost flat at the scale of a ring


def noisy(V, F, sigma, *, ratio=0.0, amplitude=0.0, direction="normal", seed=3):
    return wf.add_mixed_noise(V, F, impulse_ratio=ratio, sigma=sigma, amplitude=amplitude, direction=direction,
                              seed=seed)[0]


@pytest.mark.parametrize("sigma", [0.05, 0.1, 0.2, 0.4])
def test_gaussian_level_along_the_normals(sphere, sigma):
    e = wf.estimate_noise(noisy(*sphere, sigma), sphere[1])
    assert e.sigma == pytest.approx(sigma, rel=0.1)
    assert e.tangential < 0.3 * sigma + 0.01 and e.tangential_share < 0.15
    assert e.outlier_ratio < 0.02


@pytest.mark.parametrize("sigma", [0.1, 0.3])
def test_isotropic_noise_has_two_thirds_tangential_share(sphere, sigma):
    e = wf.estimate_noise(noisy(*sphere, sigma, direction="isotropic"), sphere[1])
    assert e.sigma == pytest.approx(sigma, rel=0.15) and e.tangential == pytest.approx(sigma, rel=0.15)
    assert e.tangential_share == pytest.approx(2 / 3, abs=0.06)


def test_outliers_are_counted_and_do_not_inflate_the_gaussian_level(sphere):
    V, F = sphere
    e = wf.estimate_noise(noisy(V, F, 0.1, ratio=0.3, amplitude=3.0), F)
    # impulses within about 3σ of 0 cannot be told from the Gaussian noise: 30 % · (1 − 0.3/3) = 27 %
    assert e.outlier_ratio == pytest.approx(0.27, abs=0.04)
    assert e.outlier_amplitude == pytest.approx(3.0, rel=0.1)
    assert e.sigma == pytest.approx(0.1, rel=0.35)


def test_outlier_mixture_fitted_to_a_sample_of_a_large_mesh_agrees_with_the_full_fit(monkeypatch):
    # above EM_SAMPLE vertices the EM runs on an evenly strided sample; the mask covers every vertex
    V, F = icosphere(4)
    N = noisy(V, F, 0.1, ratio=0.2, amplitude=2.0)
    full = wf.estimate_noise(N, F)
    monkeypatch.setattr(sys.modules["warpframe.estimate"], "EM_SAMPLE", 700)  # the module: wf.estimate is a function
    sampled = wf.estimate_noise(N, F)
    assert sampled != full  # the sample was used
    assert sampled.outlier_ratio == pytest.approx(full.outlier_ratio, abs=0.02)
    assert sampled.outlier_amplitude == pytest.approx(full.outlier_amplitude, rel=0.1)
    assert sampled.sigma == pytest.approx(full.sigma, rel=0.05)
    assert sampled.isolated_outliers == pytest.approx(full.isolated_outliers, rel=0.2)


def test_the_host_arithmetic_in_blocks_gives_the_values_of_one_block(monkeypatch):
    # the face normals, edge lengths and ring heights run HOST_BLOCK items at a time; on two
    # components of different size with two isolated vertices between them (per-edge divisors
    # in the normalisation, empty rows), blocks of 7 faces and edges and single-vertex blocks of
    # ring entries must give the very values of a single block, and those values must be the
    # plain formulas': np.cross's area vectors and the corners' sums of them
    from warpframe.metrics import _area_vectors, mean_edge_length, vertex_normals

    A, FA = icosphere(3)
    B, FB = torus(12, 8)
    V = np.vstack([A, [[5.0, 0, 0], [6.0, 0, 0]], 1e3 * B + 4e3])
    F = np.vstack([FA, FB + len(A) + 2])
    Vn = noisy(V, F, 0.2, ratio=0.1, amplitude=2.0)
    topo = build_topology(F, len(V))

    def values():
        return (vertex_normals(Vn, F), _area_vectors(Vn, F), mean_edge_length(Vn, topo),
                wf.estimate_noise(Vn, topology=topo), residual_correlation(Vn, V, topo))

    whole = values()
    for name in ("warpframe.topology", "warpframe.metrics", "warpframe.estimate"):
        monkeypatch.setattr(sys.modules[name], "HOST_BLOCK", 7)
    blocked = values()
    for got, want in zip(blocked[:2], whole[:2]):
        np.testing.assert_array_equal(got, want)
    assert blocked[2:] == whole[2:]
    W = np.ldexp(Vn, -np.frexp(np.max(np.abs(Vn)))[1])
    np.testing.assert_array_equal(blocked[1], np.cross(W[F[:, 1]] - W[F[:, 0]], W[F[:, 2]] - W[F[:, 0]]))
    sums = np.stack([np.bincount(F.T.ravel(), weights=np.tile(blocked[1][:, j], 3), minlength=len(V))
                     for j in range(3)], axis=1)
    lengths = np.linalg.norm(sums, axis=1, keepdims=True)
    np.testing.assert_array_equal(blocked[0], np.divide(sums, lengths, out=np.zeros_like(sums), where=lengths > 0))
    assert not np.any(blocked[0][len(A) : len(A) + 2])  # the isolated vertices have none
    from warpframe.topology import squared_edge_lengths

    with pytest.raises(ValueError, match="one divisor per edge"):
        squared_edge_lengths(Vn, topo, np.ones(3))


def test_the_levels_read_the_bilaplacian_rows_of_every_vertex_or_of_a_strided_sample(monkeypatch):
    # the rows of (I − P)² that the Gaussian levels read are exactly those of the whole matrix,
    # and above EM_SAMPLE vertices they are an evenly strided sample of the active ones
    from warpframe.estimate import _bilaplacian, _level_rows
    from warpframe.refine import umbrella

    V, F = icosphere(3)
    F = F[F.max(axis=1) < len(V) - 2]  # two isolated vertices, which no level reads
    topo = build_topology(F, len(V))
    P = umbrella(topo)
    L = np.eye(len(V)) - P.toarray()
    active = topo.valence > 0
    rows = _level_rows(active)
    np.testing.assert_array_equal(rows, np.flatnonzero(active))
    L2, gain = _bilaplacian(topo, P, rows)
    np.testing.assert_allclose(L2.toarray(), (L @ L)[rows], rtol=0, atol=1e-15)
    np.testing.assert_allclose(gain, np.linalg.norm((L @ L)[rows], axis=1), rtol=1e-14)
    monkeypatch.setattr(sys.modules["warpframe.estimate"], "EM_SAMPLE", 100)
    sample = _level_rows(active)
    np.testing.assert_array_equal(sample, np.flatnonzero(active)[:: -(-active.sum() // 100)])
    assert 50 < sample.size <= 100


@pytest.mark.parametrize("direction, free", [("normal", False), ("isotropic", True)])
def test_the_direction_of_impulses_is_read_from_the_isolated_ones(sphere, direction, free):
    V, F = sphere
    e = wf.estimate_noise(noisy(V, F, 0.1, ratio=0.1, amplitude=2.0, direction=direction), F)
    # 10 % impulses: about 0.9⁶ of them have no impulse among their six neighbours
    assert 0.02 < e.isolated_outliers < 0.06
    # along the normals the offset across is the Gaussian part's; in every direction the median
    # impulse is as far across the normal as along it, less the ones the height test misses
    assert (e.outlier_tangent > 0.6) if free else (e.outlier_tangent < 0.3)
    assert (AUTO_RULE.parameters(e)["displacement"] == "free") is free


def test_estimate_round_trips_through_its_record(sphere):
    e = wf.estimate_noise(noisy(*sphere, 0.1, ratio=0.1, amplitude=2.0), sphere[1])
    assert NoiseEstimate.from_dict({**e.as_dict(), "unknown": 1}) == e


def test_clean_smooth_mesh_reads_as_nearly_noise_free(sphere):
    e = wf.estimate_noise(*sphere)
    assert e.sigma < 0.01 and e.outlier_ratio == 0.0
    assert e.edge_length == pytest.approx(wf.metrics.mean_edge_length(*sphere), rel=0.01)


def test_estimate_is_invariant_to_scale_and_rigid_motion():
    V, F = cad_part()
    X = noisy(V, F, 0.2, ratio=0.1, amplitude=1.0)
    a = wf.estimate_noise(X, F)
    Q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))
    b = wf.estimate_noise(1e3 * X @ Q.T + 7.0, F)
    for k in ("sigma", "tangential", "outlier_ratio", "outlier_amplitude"):
        assert getattr(b, k) == pytest.approx(getattr(a, k), rel=1e-6, abs=1e-9), k
    assert b.edge_length == pytest.approx(1e3 * a.edge_length, rel=1e-9)


def test_estimate_takes_a_topology_and_checks_its_input():
    V, F = torus(20, 10)
    topo = build_topology(F, len(V))
    assert wf.estimate_noise(V, topology=topo) == wf.estimate_noise(V, F)
    with pytest.raises(TypeError, match="faces"):
        wf.estimate_noise(V)
    with pytest.raises(ValueError, match="rows"):
        wf.estimate_noise(V[:-1], topology=topo)
    with pytest.raises(TypeError, match="not both"):
        wf.estimate_noise(V, F, topology=topo)
    with pytest.raises(ValueError, match="no edges"):
        wf.estimate_noise(V, topology=build_topology(np.zeros((0, 3), int), len(V), allow_empty=True))
    with pytest.raises(ValueError, match="length 0"):
        wf.estimate_noise(np.zeros_like(V), F)
    with pytest.raises(ValueError, match="NaN"):
        wf.estimate_noise(np.full_like(V, np.nan), F)


# ------------------------------------------------------------------ the automatic parameters


def estimate(sigma, *, ratio=0.0, tangential=0.0):
    return NoiseEstimate(sigma=sigma, tangential=tangential, outlier_ratio=ratio,
                         outlier_amplitude=1.0 if ratio else 0.0, edge_length=1.0)


def test_rule_holds_weak_noise_closer_to_the_input():
    lams = [AUTO_RULE.parameters(estimate(s))["lam"] for s in (0.03, 0.05, 0.1, 0.2, 0.4)]
    assert all(a >= b for a, b in zip(lams, lams[1:])) and lams[0] > lams[-1]
    assert AUTO_RULE.parameters(estimate(0.1), strength=2.0) == AUTO_RULE.parameters(estimate(0.2))
    iso = AUTO_RULE.parameters(estimate(0.3, tangential=0.3))
    assert iso["displacement"] == "free" and AUTO_RULE.parameters(estimate(0.3))["displacement"] == "normal"


def test_rule_filters_the_normals_from_its_level_or_with_outliers():
    at = AUTO_RULE.normal_filter_sigma
    k = AUTO_RULE.normal_filter_iterations
    assert k > 0 and AUTO_RULE.sigma_floor < at < AUTO_RULE.full_polish_sigma
    assert AUTO_RULE.parameters(estimate(at))["normal_filter"] == k
    assert AUTO_RULE.parameters(estimate(0.99 * at))["normal_filter"] == 0
    assert AUTO_RULE.parameters(estimate(0.99 * at, ratio=0.2))["normal_filter"] == k  # the outlier branch
    assert AUTO_RULE.parameters(estimate(at), strength=0.5)["normal_filter"] == 0  # weakened by the guard


def test_denoise_chooses_from_the_estimate_and_explicit_values_win():
    V, F = cad_part()
    X = noisy(V, F, 0.2, ratio=0.2, amplitude=1.0)
    auto = wf.denoise(X, F)
    est = wf.estimate_noise(X, F)
    assert auto.noise == est.as_dict() and auto.stats()["noise_estimate"] == est.as_dict()
    chosen = AUTO_RULE.parameters(est, auto.params["strength"])
    # the normal filtering's iterations as the rule refines them once the result is known
    level = AUTO_RULE.level(est.sigma, auto.params["strength"])
    chosen["normal_filter"] = int(AUTO_RULE.normal_filter_iterations_for(chosen["normal_filter"],
                                                                         auto.params["crease_share"], level))
    assert {k: auto.params[k] for k in chosen} == chosen and auto.params["strength_guarded"]
    mixed = wf.denoise(X, F, lam=5.0, displacement="free")
    assert (mixed.params["lam"], mixed.params["displacement"]) == (5.0, "free")
    left = AUTO_RULE.parameters(est, mixed.params["strength"])  # the guard may weaken what is left to it
    assert (mixed.params["nu"], mixed.params["polish"]) == (left["nu"], left["polish"])
    assert auto.params["auto"] == ["displacement", "lam", "normal_filter", "nu", "polish"]
    assert mixed.params["auto"] == ["normal_filter", "nu", "polish"] and auto.params["normal_filter"] > 0
    fixed = wf.denoise(X, F, auto=False)
    assert fixed.noise is None and fixed.params["auto"] is False and fixed.params["normal_filter"] == 0
    assert (fixed.params["lam"], fixed.params["nu"], fixed.params["polish"]) == (SURFACE.lam, SURFACE.nu["l1+l2"],
                                                                                 SURFACE.polish)
    with pytest.raises(ValueError, match="strength"):
        wf.denoise(X, F, strength=0.0)
    with pytest.raises(TypeError, match="auto"):
        wf.denoise(X, F, auto="yes")


def test_weak_noise_comes_back_no_worse_than_the_input(sphere):
    V, F = sphere
    X = noisy(V, F, 0.05)
    out = wf.denoise(X, F).vertices
    assert wf.snr(out, V) > wf.snr(X, V) and wf.normal_error(out, F, V) < wf.normal_error(X, F, V)


def test_residual_correlation_tells_white_noise_from_structure(sphere):
    from warpframe.refine import taubin, umbrella

    V, F = sphere
    topo = build_topology(F, len(V))
    white = np.random.default_rng(0).standard_normal(V.shape)
    assert abs(residual_correlation(V + white, V, topo)) < 0.03
    # its roughest part alone: neighbours of a high-passed white field disagree (about −0.24)
    rough = white - umbrella(topo) @ white
    assert -0.3 < residual_correlation(V + rough, V, topo) < -0.18
    # structure that spans several rings: neighbours agree
    assert residual_correlation(V + taubin(white, topo, 10, mu=0.0), V, topo) > 0.6
    assert residual_correlation(V, V, topo) == 0.0
    # the guard's reference for the roughest part: the same, from its own fixed-seed fields
    assert rough_correlation(topo) == pytest.approx(residual_correlation(V + rough, V, topo), abs=0.01)


def test_rough_correlation_ignores_vertices_that_no_face_uses(sphere):
    V, F = sphere
    alone = rough_correlation(build_topology(F, len(V)))
    padded = rough_correlation(build_topology(F, 2 * len(V)))  # as many unreferenced points again
    assert -0.26 < alone < -0.22 and padded == pytest.approx(alone, abs=0.003)


def test_guard_thresholds_start_at_zero_and_settle_only_without_outliers():
    def rough():
        return -0.24

    assert AUTO_RULE.keep_threshold(0, False, rough) == AUTO_RULE.max_residual_correlation
    assert AUTO_RULE.keep_threshold(1, False, rough) == pytest.approx(AUTO_RULE.settle_fraction * -0.24)
    assert AUTO_RULE.keep_threshold(1, False, rough) < AUTO_RULE.keep_threshold(0, False, rough)
    # with outliers the removed spikes hold the correlation near 0: the repeats stop at 0 as well
    assert AUTO_RULE.keep_threshold(3, True, rough) == AUTO_RULE.max_residual_correlation

    def unused():
        raise AssertionError("the rough correlation is computed only for a settling repeat")

    assert AUTO_RULE.keep_threshold(0, False, unused) == AUTO_RULE.keep_threshold(2, True, unused)
    assert AUTO_RULE.has_outliers(AUTO_RULE.outlier_ratio * 1.01) and not AUTO_RULE.has_outliers(0.0)


def test_light_noise_makes_the_first_solve_settle_too(monkeypatch):
    """Below ``light_sigma`` (and without outliers) the first solve is kept only at the settling
    level, as every repeat is. A sphere whose own detail is white at 0.03 edge lengths, under
    noise of 0.01: the estimate reads 0.03, the first solve removes the detail and still looks
    white (ρ ≈ −0.07, which the first threshold 0 keeps: 6 dB below the input); settling weakens
    it, and the result is better by more than 2 dB."""
    def rough():
        return -0.24

    assert AUTO_RULE.keep_threshold(0, False, rough, True) == AUTO_RULE.keep_threshold(1, False, rough)
    assert AUTO_RULE.keep_threshold(0, False, rough, False) == AUTO_RULE.max_residual_correlation
    assert AUTO_RULE.keep_threshold(0, True, rough, True) == AUTO_RULE.max_residual_correlation  # outliers: as before
    quiet = dict(sigma=0.5 * AUTO_RULE.light_sigma, tangential=0.0, outlier_ratio=0.0, outlier_amplitude=0.0,
                 edge_length=1.0)
    assert AUTO_RULE.light(NoiseEstimate(**quiet))
    assert not AUTO_RULE.light(NoiseEstimate(**{**quiet, "sigma": AUTO_RULE.light_sigma}))
    assert not AUTO_RULE.light(NoiseEstimate(**{**quiet, "outlier_ratio": 2 * AUTO_RULE.outlier_ratio}))
    # tangential noise that the free displacement repairs: the halvings would take the repair back
    jitter = NoiseEstimate(**{**quiet, "tangential": 2 * AUTO_RULE.free_tangential})
    assert AUTO_RULE.parameters(jitter)["displacement"] == "free" and not AUTO_RULE.light(jitter)
    # a displacement the caller gives decides, not the rule's choice
    assert AUTO_RULE.light(jitter, "normal") and not AUTO_RULE.light(NoiseEstimate(**quiet), "free")
    import warpframe.solver as solver
    from warpframe.metrics import mean_edge_length, vertex_normals

    V, F = icosphere(4)
    topo = build_topology(F, len(V))
    detail = np.random.default_rng(100).standard_normal(len(V))
    C = V + (0.03 * mean_edge_length(V, topo) * detail / detail.std())[:, None] * vertex_normals(V, F)
    X = noisy(C, F, 0.01)
    res = wf.denoise(X, F)
    assert res.noise["sigma"] < AUTO_RULE.light_sigma and res.params["strength"] < 1.0
    assert res.residual_correlation <= AUTO_RULE.keep_threshold(1, False, lambda: rough_correlation(topo))
    monkeypatch.setattr(solver, "AUTO_RULE", dataclasses.replace(AUTO_RULE, light_sigma=0.0))
    before = wf.denoise(X, F)
    assert before.params["strength"] == 1.0 and before.residual_correlation <= AUTO_RULE.max_residual_correlation
    assert wf.snr(res.vertices, C) > wf.snr(before.vertices, C) + 2.0


def test_denoiser_settles_by_the_estimates_branch(monkeypatch):
    import dataclasses

    import warpframe.solver as solver

    # a rule whose first threshold no result meets, and whose settling level (0) most meet:
    # without outliers the guard keeps its first repeat at or below 0; with them it keeps
    # repeating at the first threshold, to the last strength (or until λ stops changing)
    rule = dataclasses.replace(AUTO_RULE, max_residual_correlation=-1.0, settle_fraction=0.0)
    monkeypatch.setattr(solver, "AUTO_RULE", rule)
    V, F = detailed_sphere()
    plain = wf.denoise(noisy(V, F, 0.1), F)
    assert not AUTO_RULE.has_outliers(plain.noise["outlier_ratio"])
    assert plain.solves == 2 and plain.residual_correlation <= 0.01
    spiky = wf.denoise(noisy(V, F, 0.1, ratio=0.2, amplitude=2.0), F)
    assert AUTO_RULE.has_outliers(spiky.noise["outlier_ratio"])
    assert spiky.solves == len(rule.guard_strengths()) and spiky.params["strength"] == rule.guard_strengths()[-1]


def test_strength_scales_the_estimate_below_its_floor():
    # σ̂ under the floor reads as the floor; a strength then still scales it (λ ∝ 1/s there)
    e = {k: np.asarray(v) for k, v in NoiseEstimate(sigma=0.2 * AUTO_RULE.sigma_floor, tangential=0.0,
                                                     outlier_ratio=0.0, outlier_amplitude=0.0,
                                                     edge_length=1.0).as_dict().items()}
    lam = [float(AUTO_RULE.choices(e, s)[0]) for s in (1.0, 0.5, 0.25)]
    assert lam[1] == pytest.approx(2.0 * lam[0]) and lam[2] == pytest.approx(4.0 * lam[0])


def test_residual_correlation_leaves_out_moves_along_the_surface(sphere):
    from warpframe.metrics import vertex_normals
    from warpframe.refine import taubin

    V, F = sphere
    topo = build_topology(F, len(V))
    N = vertex_normals(V, F)
    rng = np.random.default_rng(1)
    smooth = taubin(rng.standard_normal(V.shape), topo, 10, mu=0.0)
    along = smooth - np.sum(smooth * N, axis=1, keepdims=True) * N  # a smooth move along the surface
    white = rng.standard_normal(len(V))[:, None] * N  # white heights, ten times smaller
    moved = V + 10.0 * along / np.abs(along).max() + white / np.abs(white).max()
    assert abs(residual_correlation(moved, V, topo)) < 0.05
    # the same smooth field across the surface is the structure the guard looks for
    assert residual_correlation(V + smooth - along, V, topo) > 0.6


def detailed_sphere():
    """An icosphere with bumps a few edges wide, high against the edge length: detail that the
    estimate reads as noise."""
    V, F = icosphere(4)
    x, y, z = V.T
    bumps = np.sin(19.0 * x) * np.sin(19.0 * y) * np.sin(19.0 * z)
    return V * (1.0 + 0.025 * bumps)[:, None], F


def test_whiteness_guard_keeps_detail_that_reads_as_noise():
    V, F = detailed_sphere()
    X = noisy(V, F, 0.05)
    unguarded = wf.denoise(X, F, strength=1.0)
    assert unguarded.solves == 1 and not unguarded.params["strength_guarded"]
    assert unguarded.residual_correlation > AUTO_RULE.max_residual_correlation  # the detail went with the noise
    guarded = wf.denoise(X, F)
    assert guarded.solves > 1 and guarded.params["strength"] < 1.0 and guarded.params["strength_guarded"]
    assert guarded.stats()["solves"] == guarded.solves
    # the model of the last strength tried, solved to the certified gap (from a warm start, so
    # not bitwise the cold solve's iterate), and the work of every solve
    last = wf.denoise(X, F, strength=guarded.params["strength"])
    assert guarded.params == last.params | {"strength_guarded": True} and guarded.converged and guarded.gap[-1] <= 1e-4
    np.testing.assert_allclose(guarded.vertices, last.vertices, rtol=0, atol=1e-3 * np.ptp(V))
    assert guarded.operator_applications > last.operator_applications
    # warm, screened repeats: less work than the cold solves at the same strengths
    tried = [s for s in AUTO_RULE.guard_strengths() if s >= guarded.params["strength"]]
    assert len(tried) == guarded.solves
    assert guarded.operator_applications < sum(wf.denoise(X, F, strength=s).operator_applications for s in tried)
    assert guarded.params["strength"] in AUTO_RULE.guard_strengths()[1:]
    assert wf.snr(guarded.vertices, V) > wf.snr(unguarded.vertices, V) + 1.0
    assert wf.normal_error(guarded.vertices, F, V) < wf.normal_error(unguarded.vertices, F, V)


def test_whiteness_guard_settles_where_the_removed_part_is_mostly_rough():
    V, F = detailed_sphere()
    X = noisy(V, F, 0.1)
    guarded = wf.denoise(X, F)
    kept = guarded.params["strength"]
    assert kept in AUTO_RULE.guard_strengths()[2:-1]  # past the first repeat, before the last
    # kept where the removed part became mostly the noise's roughest (decided on a screening
    # solve, within 0.004 of the finished one), and not at the strength before, which was
    # already white-looking (at most 0): stopping there was the guard's first version
    settle = AUTO_RULE.keep_threshold(1, False, lambda: rough_correlation(build_topology(F, len(V))))
    assert guarded.residual_correlation <= settle + 0.01 and settle < -0.1
    before = wf.denoise(X, F, strength=2.0 * kept)
    assert settle - 0.01 < before.residual_correlation <= 0.0
    assert wf.snr(guarded.vertices, V) > wf.snr(X, V)
    assert wf.normal_error(guarded.vertices, F, V) < wf.normal_error(X, F, V)


def test_whiteness_guard_repeats_only_what_would_change_and_obeys_a_stop():
    V, F = detailed_sphere()
    X = noisy(V, F, 0.05)
    # λ and the polish given: a weaker strength would change neither ν nor the displacement
    fixed = wf.denoise(X, F, lam=1000.0, polish=2)
    assert fixed.solves == 1 and fixed.params["strength"] == 1.0
    assert fixed.residual_correlation > AUTO_RULE.max_residual_correlation
    calls = []
    stopped = wf.denoise(X, F, callback=lambda info: calls.append(info) or True)
    assert stopped.stopped and stopped.solves == 1 and len(calls) == 1 and not stopped.converged


def test_unreferenced_vertices_do_not_dilute_the_impulse_direction(sphere):
    V, F = sphere
    X = noisy(V, F, 0.1, ratio=0.1, amplitude=2.0, direction="isotropic")
    alone = wf.estimate_noise(X, F)
    far = np.random.default_rng(1).standard_normal((3 * len(V), 3)) + 10.0
    padded = wf.estimate_noise(np.concatenate([X, far]), F)
    assert padded.isolated_outliers == pytest.approx(alone.isolated_outliers, rel=1e-9)
    assert AUTO_RULE.parameters(padded)["displacement"] == "free"


def test_residual_correlation_weighs_every_component_in_its_own_edge_lengths():
    V, F = detailed_sphere()
    X = noisy(V, F, 0.05)
    out = wf.denoise(X, F, strength=1.0).vertices
    topo = build_topology(F, len(V))
    one = residual_correlation(X, out, topo)
    # the same component twice, once at a thousandth of the size: the same correlation
    F2 = np.concatenate([F, F + len(V)])
    two = residual_correlation(np.concatenate([X, 1e-3 * X]), np.concatenate([out, 1e-3 * out]),
                               build_topology(F2, 2 * len(V)))
    assert two == pytest.approx(one, rel=1e-9)


def test_pinned_boundary_keeps_the_rim_and_statistics_report_it():
    from warpframe.meshes import tri_grid
    from warpframe.topology import BOUNDARY

    V, F = tri_grid(30, 30)
    X = noisy(V, F, 0.2, ratio=0.2, amplitude=1.0)
    rim = build_topology(F, len(V)).kind == BOUNDARY
    free = wf.denoise(X, F)
    assert free.surface()["max_boundary_displacement"] > 0.05
    pinned = wf.denoise(X, F, pin_boundary=True)
    assert np.array_equal(pinned.vertices[rim], X[rim]) and not np.allclose(pinned.vertices[~rim], X[~rim])
    assert pinned.surface()["max_boundary_displacement"] == 0.0 and pinned.params["pin_boundary"] is True


@pytest.mark.parametrize("mesh", [lambda: icosphere(1), lambda: torus(10, 5), lambda: box(3), lambda: torus(12, 6)],
                         ids=["sphere 42", "torus 50", "box 56", "torus 72"])
def test_a_small_closed_mesh_keeps_its_shape(mesh):
    """A closed mesh a few edges across, from AUTO_MIN_INTERIOR vertices up, is read by the
    estimate, not shrunk by the fixed defaults (which take a clean 72-vertex torus to 14 dB, a
    56-vertex box to 19 dB): clean, it comes back as it was; noisy, no worse than it went in."""
    V, F = mesh()
    V = np.asarray(V, dtype=np.float64)
    clean = wf.denoise(V, F, backend="numpy")
    assert clean.params["auto"] and clean.params["kept_vertices"] == 0 and wf.snr(clean.vertices, V) > 45.0
    for seed in (0, 1):
        X = noisy(V, F, 0.1, seed=seed)
        out = wf.denoise(X, F, backend="numpy").vertices
        assert wf.snr(out, V) >= wf.snr(X, V) and wf.normal_error(out, F, V) <= wf.normal_error(X, F, V)


@pytest.mark.parametrize("mesh", [lambda: box(1), lambda: icosphere(0), lambda: box(2), lambda: torus(8, 4)],
                         ids=["cube 8", "icosahedron", "cube 26", "torus 32"])
def test_a_component_too_small_to_read_comes_back_as_it_was(mesh):
    """Fewer than AUTO_MIN_INTERIOR vertices: alone or beside a large noisy component (which is
    denoised), it keeps its positions, where the fixed defaults shrink or bend it (an 8-vertex
    cube to a third of its size) and the estimate reads its bend as noise (a clean 32-vertex
    torus at 10 dB). With ``auto=False`` the model moves it as asked."""
    small, Fs = mesh()
    small = np.asarray(small, dtype=np.float64) + 5.0
    with pytest.warns(UserWarning, match="every component of this mesh is too small to read") as caught:
        alone = wf.denoise(small, Fs)
    assert "weld" not in str(caught[0].message)  # its faces share vertices: no advice to weld it
    assert np.array_equal(alone.vertices, small) and alone.params["kept_vertices"] == len(small)
    assert alone.noise is None and alone.params["auto"] is False and alone.solves == 0 and alone.params["lam"] is None
    big, Fb = icosphere(3)
    X = np.vstack([noisy(big, Fb, 0.2), small])
    F = np.vstack([Fb, Fs + len(big)])
    both = wf.denoise(X, F)
    assert np.array_equal(both.vertices[len(big):], small) and both.params["kept_vertices"] == len(small)
    assert both.params["auto"] and wf.snr(both.vertices[:len(big)], big) > wf.snr(X[:len(big)], big) + 5.0
    assert not np.allclose(wf.denoise(X, F, auto=False).vertices[len(big):], small)


def test_params_are_those_of_the_solve_the_guard_kept_with_lam_and_nu_given():
    """λ and ν given: every component is solved, and the guard's repeat at a weaker strength goes
    on with the same solve (same λ, ν) under the refine stages that strength chooses: the result's
    params are those (they were the first solve's: polish 8 where 2 was applied)."""
    big, Fb = icosphere(3)
    parts, faces = [noisy(big, Fb, 0.2, seed=0)], [Fb]
    for i in range(30):  # small tori that λ = 30, ν = 4 crush: what is removed is structure
        V, F = torus(8, 4)
        faces.append(F + sum(len(p) for p in parts))
        parts.append(0.3 * np.asarray(V, dtype=np.float64) + 3.0 + i)
    res = wf.denoise(np.vstack(parts), np.vstack(faces), backend="numpy", lam=30.0, nu=4.0)
    assert res.solves >= 2 and res.params["strength"] < 1.0
    chosen = AUTO_RULE.parameters(NoiseEstimate.from_dict(res.noise), res.params["strength"])
    assert {k: res.params[k] for k in ("polish", "displacement", "normal_filter")} == \
        {k: chosen[k] for k in ("polish", "displacement", "normal_filter")}


def test_a_denoiser_with_fragments_takes_each_call_s_options_and_counts_its_work():
    """A reused Denoiser on a mesh with fragments: the readable part's solve takes the call's
    options, the result's frame is the whole mesh's (wf.energy works on it), its tables are
    listed, and a guard repeat that goes on with the same solve counts that solve once."""
    big, Fb = icosphere(3)
    parts, faces = [noisy(big, Fb, 0.2, seed=0)], [Fb]
    for i in range(30):
        V, F = torus(8, 4)
        faces.append(F + sum(len(p) for p in parts))
        parts.append(0.3 * np.asarray(V, dtype=np.float64) + 3.0 + i)
    X, F = np.vstack(parts), np.vstack(faces)
    dn = wf.Denoiser(F, len(X))
    short = dn.denoise(X, backend="numpy", max_outer=2)
    assert short.params["max_outer"] == 2 and short.outer_iterations <= 2 and short.params["kept_vertices"] > 0
    assert any(k[0] == "numpy" for k in dn.built_for)
    full = dn.denoise(X, backend="numpy")
    e = wf.energy(full.vertices, X, F, **full.model)
    assert np.isfinite(e) and e > 0
    counted = []
    guarded = dn.denoise(X, backend="numpy", lam=30.0, nu=4.0,
                         callback=lambda info: counted.append(info["operator_applications"]) and False)
    # λ and ν given: every repeat goes on with the one solve, so its count is the last callback's
    assert guarded.solves >= 2 and guarded.operator_applications == counted[-1]


def test_lam_and_nu_given_on_a_mesh_of_fragments_only_take_the_fixed_defaults_for_the_rest():
    cubes = [np.asarray(box(2)[0], dtype=np.float64) + 3.0 * i for i in range(10)]
    F = np.vstack([box(2)[1] + 26 * i for i in range(10)])
    res = wf.denoise(np.vstack(cubes), F, backend="numpy", lam=50.0, nu=6.0)
    assert res.noise is None and res.params["auto"] is False and res.params["normal_filter"] == 0


@pytest.mark.parametrize("nx, kept", [(48, True), (49, False)])
def test_a_strip_of_100_vertices_is_not_small(nx, kept):
    V, F = tri_grid(nx, 1)  # 98 and 100 vertices, none off the rims
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        res = wf.denoise(noisy(V, F, 0.2), F, backend="numpy")
    assert res.params["kept_vertices"] == (len(V) if kept else 0)


def test_fragments_too_small_to_read_do_not_sway_the_rest():
    """A scan's small floating fragments: the estimate, the whiteness guard and the solve see the
    large component alone (before, 60 such cubes took a sphere's λ from 301 to 1480 and had the
    guard weaken it to 1/8)."""
    big, Fb = icosphere(3)
    X = noisy(big, Fb, 0.2)
    alone = wf.denoise(X, Fb, backend="numpy")
    cube, Fc = box(2)
    parts = [np.asarray(cube, dtype=np.float64) + 3.0 + i for i in range(20)]
    V = np.vstack([X] + parts)
    F = np.vstack([Fb] + [Fc + len(X) + i * len(cube) for i in range(20)])
    both = wf.denoise(V, F, backend="numpy")
    assert both.params["kept_vertices"] == 20 * len(cube) and both.noise == alone.noise
    assert (both.params["lam"], both.params["strength"], both.solves) == (alone.params["lam"], 1.0, alone.solves)
    np.testing.assert_array_equal(both.vertices[:len(X)], alone.vertices)
    np.testing.assert_array_equal(both.vertices[len(X):], V[len(X):])


@pytest.mark.parametrize("nx, ny, kept", [(4, 14, True), (6, 9, False), (200, 1, False)],
                         ids=["39 inside of 75", "40 inside of 70", "a strip of 402, none inside"])
def test_a_component_is_read_from_its_vertices_inside_or_its_size(nx, ny, kept):
    """Open grids: 39 vertices off the rims and 75 in all are too few, 40 of 70 enough, and a
    strip of 402 is not small however few lie off its rims (there the estimate, which reads
    only vertices inside, gives way to the fixed defaults). An isolated vertex counts as neither
    and stays put. The keeping applies where the estimate chooses λ or ν, in every dtype, and not
    where both are given or the estimate is off."""
    V, F = tri_grid(nx, ny)
    V = np.vstack([noisy(V, F, 0.2), [[7.0, 7.0, 7.0]]])
    for dtype in (np.float64, np.float32):
        X = V.astype(dtype)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = wf.denoise(X, F, backend="numpy")
        assert res.params["kept_vertices"] == (len(V) - 1 if kept else 0)
        assert np.array_equal(res.vertices, X) == kept and np.array_equal(res.vertices[-1], X[-1])
        assert any(str(w.message).startswith("every component of this mesh is too small") for w in caught) == kept
        assert (res.solves == 0) == kept and (res.noise is None) == (kept or ny == 1)
    for given in ({"lam": 50.0, "nu": 6.0}, {"auto": False}, {"fidelity": "l1"}):
        res = wf.denoise(V, F, backend="numpy", **given)
        assert "kept_vertices" not in res.params and not np.array_equal(res.vertices, V), given
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        assert "kept_vertices" in wf.denoise(V, F, backend="numpy", lam=50.0).params  # ν is still the estimate's


def test_too_small_or_degenerate_meshes_take_the_fixed_defaults():
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    with pytest.warns(UserWarning, match="too small to read"):
        one = wf.denoise(tri, np.array([[0, 1, 2]]))
    assert one.noise is None and one.params["auto"] is False and one.solves == 0
    np.testing.assert_array_equal(one.vertices, tri)
    soup = np.vstack([tri, tri[[0, 2]], [[-1.0, 0, 0]]])  # two triangles on a shared edge, unwelded
    with pytest.warns(UserWarning, match="its faces share no vertex but share positions: weld it first"):
        wf.denoise(soup, np.array([[0, 1, 2], [3, 4, 5]]))
    apart = np.vstack([tri, tri + [0.0, 0.0, 1.0]])  # two triangles apart: welding would change nothing
    with pytest.warns(UserWarning, match="too small to read") as caught:
        wf.denoise(apart, np.array([[0, 1, 2], [3, 4, 5]]))
    assert "weld" not in str(caught[0].message)
    fixed = wf.denoise(tri, np.array([[0, 1, 2]]), auto=False)
    assert fixed.params["lam"] == SURFACE.lam
    np.testing.assert_allclose(fixed.vertices, tri, atol=1e-12)
    V, F = icosphere(3)
    flat = wf.denoise(np.zeros_like(V), F)  # every edge of length 0
    assert flat.noise is None and np.all(flat.vertices == 0.0)
    assert wf.denoise(V, F, auto=np.True_).params["auto"]  # NumPy booleans are booleans


# --------------------------------------------------------------------------- functions on meshes


def _field(V):
    X = (V - V.min(axis=0)) / np.ptp(V, axis=0).max()
    return np.sin(4 * X[:, 0]) + np.cos(3 * X[:, 1]) * X[:, 2]


@pytest.mark.parametrize("sigma", [0.005, 0.02, 0.08])
def test_field_gaussian_level_is_read_from_the_values(sphere, sigma):
    f = _field(sphere[0])
    g = wf.add_mixed_noise_field(f, impulse_ratio=0.0, sigma=sigma, seed=1)[0]
    e = wf.estimate_field_noise(g, sphere[1])
    assert e.sigma == pytest.approx(sigma, rel=0.1) and e.outlier_ratio < 0.03
    assert e.scale == pytest.approx(np.ptp(g), rel=1e-12)
    # scale-free: the same estimate, in the field's units, at any scale and offset
    e2 = wf.estimate_field_noise(1e6 * g - 3e6, topology=build_topology(sphere[1], len(g)))
    assert e2.sigma == pytest.approx(1e6 * e.sigma, rel=1e-6) and e2.outlier_ratio == pytest.approx(e.outlier_ratio)


def test_field_outliers_are_counted_and_do_not_inflate_the_gaussian_level(sphere):
    f = _field(sphere[0])
    rng = np.random.default_rng(2)
    g = f + 0.01 * rng.standard_normal(len(f))
    hit = rng.random(len(f)) < 0.15
    g[hit] += rng.choice([-1.0, 1.0], hit.sum()) * rng.uniform(0.3, 0.6, hit.sum())  # impulses of 30-60 σ
    e = wf.estimate_field_noise(g, sphere[1])
    assert e.outlier_ratio == pytest.approx(0.15, abs=0.03)
    assert e.sigma == pytest.approx(0.01, rel=0.2)
    with pytest.raises(ValueError, match="'values' has 5 rows"):
        wf.estimate_field_noise(g[:5], topology=build_topology(sphere[1], len(g)))


def test_denoise_field_chooses_from_the_estimate_and_explicit_values_win(sphere):
    V, F = sphere
    f = _field(V)
    g = wf.add_mixed_noise_field(f, impulse_ratio=0.0, sigma=0.02, seed=4)[0]
    auto = wf.denoise_field(g, F)
    assert auto.params["auto"] == ["lam", "nu"] and auto.noise["sigma"] == pytest.approx(0.02, rel=0.1)
    assert auto.params["lam"] == pytest.approx(FIELD_RULE.parameters(wf.estimate_field_noise(g, F))["lam"])
    fixed = wf.denoise_field(g, F, auto=False)
    assert fixed.params["auto"] is False and fixed.noise is None and fixed.params["lam"] == 11.0
    given = wf.denoise_field(g, F, lam=5.0, nu=0.5)
    assert given.params["auto"] is False and (given.params["lam"], given.params["nu"]) == (5.0, 0.5)
    half = wf.denoise_field(g, F, nu=0.5)
    assert half.params["auto"] == ["lam"] and half.params["nu"] == 0.5
    assert not wf.Options(normalize=False).automatic("field") and not wf.Options(fidelity="l1").automatic("field")
    stronger = wf.denoise_field(g, F, strength=4.0)
    assert stronger.params["lam"] == pytest.approx(auto.params["lam"] / 4.0)


def test_field_rule_is_the_committed_fit():
    # the constants come from bench/field_params.py's fit, not from a hand
    import json
    from pathlib import Path

    chosen = json.loads((Path(__file__).resolve().parents[1] / "bench" / "results" / "field_params.json")
                        .read_text())["chosen"]
    assert FIELD_RULE.isolated_outliers == chosen["threshold"]
    assert (FIELD_RULE.lam_inliers, FIELD_RULE.nu_inliers) == tuple(map(float, chosen["inliers"].split(",")))
    assert (FIELD_RULE.lam_outliers, FIELD_RULE.nu_outliers) == tuple(map(float, chosen["outliers"].split(",")))
    coarse = json.loads((Path(__file__).resolve().parents[1] / "bench" / "results" / "field_coarse.json").read_text())
    assert FIELD_RULE.min_isolated == coarse["fitted"]


def test_a_few_values_alone_along_a_jump_are_no_impulses():
    """A piecewise-constant function on a 642-vertex sphere: 4 of its values stand alone along the
    jumps, a fraction above the threshold, and the outlier branch's λ took it from 40.4 dB to 22.1;
    with FIELD_RULE.min_isolated they do not count as impulses. 10 % impulses still do."""
    V, F = icosphere(3)
    X = (V - V.min(axis=0)) / np.ptp(V, axis=0).max()
    f = np.where(np.sin(6 * X[:, 0]) * np.cos(5 * X[:, 1]) + 0.3 * X[:, 2] > 0, 1.0, 0.2)
    for ratio, outliers in ((0.0, False), (0.1, True)):
        g = wf.add_mixed_noise_field(f, impulse_ratio=ratio, sigma=0.01 * 0.8, seed=0)[0]
        est = wf.estimate_field_noise(g, F)
        assert est.isolated_outliers > FIELD_RULE.isolated_outliers
        assert (est.isolated_count >= FIELD_RULE.min_isolated) == outliers
        res = wf.denoise_field(g, F)
        assert res.params["nu"] == (FIELD_RULE.nu_outliers if outliers else FIELD_RULE.nu_inliers)
        if not outliers:
            err = np.linalg.norm(res.vertices - f)
            as_impulses = wf.denoise_field(g, F, **dataclasses.replace(FIELD_RULE, min_isolated=0).parameters(est))
            assert err < 0.5 * np.linalg.norm(as_impulses.vertices - f)


def test_a_constant_column_changes_no_field_estimate(sphere):
    f = _field(sphere[0])
    g = wf.add_mixed_noise_field(f, impulse_ratio=0.0, sigma=0.02, seed=6)[0]
    alone = wf.estimate_field_noise(g, sphere[1])
    for extra in (np.zeros_like(g), np.full_like(g, 0.3)):
        both = wf.estimate_field_noise(np.stack([g, extra], axis=1), sphere[1])
        assert both.sigma == pytest.approx(alone.sigma, rel=1e-12)
        assert both.outlier_ratio == alone.outlier_ratio and both.isolated_outliers == alone.isolated_outliers
    assert wf.FieldNoiseEstimate.from_dict(alone.as_dict()) == alone


def test_readable_part_is_the_mesh_itself_or_its_large_components_renumbered():
    from warpframe.estimate import readable_part

    V, F = icosphere(3)
    whole = readable_part(build_topology(F, len(V)))
    assert whole.kept == 0 and np.array_equal(whole.vertices, np.arange(len(V))) and np.array_equal(whole.faces, F)
    Vb, Fb = box(2)  # a small component beside the sphere: kept where it is, its faces left out
    both = build_topology(np.vstack([F, Fb + len(V)]), len(V) + len(Vb))
    part = readable_part(both)
    assert part.kept == len(Vb) and np.array_equal(part.vertices, np.arange(len(V))) and np.array_equal(part.faces, F)


def test_the_shipped_crease_rule_is_the_fit_of_the_committed_training_cells():
    # bench/normal_stage.py's fit on its stored cells: the shipped constants must score what the
    # committed report says the fitted rule scores, with no training cell worse than its input
    import json
    import re
    from pathlib import Path

    bench = Path(__file__).resolve().parents[1] / "bench"
    sys.path.insert(0, str(bench))
    try:
        import normal_stage
    finally:
        sys.path.remove(str(bench))
    cells = json.loads((bench / "results" / "normal_stage.json").read_text())["cells"]
    report = (bench / "results" / "normal_stage.md").read_text()
    fitted = re.search(r"\*\*Fitted on creased results\*\*.*?(\d+) iterations where .*? at least ([\d.]+) and "
                       r"s ≥ ([\d.]+): mean score ([\d.]+)", report)
    k, share, level, score = int(fitted[1]), float(fitted[2]), float(fitted[3]), float(fitted[4])
    assert (AUTO_RULE.crease_iterations, AUTO_RULE.crease_sigma) == (k, level)
    shipped = normal_stage.evaluate(cells, normal_stage.chosen(cells, AUTO_RULE))
    assert shipped["score"] / len(cells) == pytest.approx(score, abs=5e-4) and shipped["worse_than_input"] == 0
    # the shipped threshold lies in the fitted one's interval of equal score: no stored share between them
    shares = [c["crease_share"] for c in cells]
    lo, hi = sorted((AUTO_RULE.crease_share, share))
    assert not any(lo <= s < hi for s in shares)
