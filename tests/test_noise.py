import numpy as np
import pytest

import warpframe as wf
from warpframe.meshes import icosphere
from warpframe.metrics import mean_edge_length, vertex_normals


def test_mixed_noise_statistics():
    V, F = icosphere(5)
    n = len(V)
    r, sigma, amp = 0.2, 0.3, 1.5
    noisy, mask = wf.add_mixed_noise(V, F, impulse_ratio=r, sigma=sigma, amplitude=amp, seed=42)
    # impulse fraction within 5 binomial standard deviations
    assert abs(mask.mean() - r) < 5 * np.sqrt(r * (1 - r) / n)
    N = vertex_normals(V, F)
    L = mean_edge_length(V, F)
    d = np.sum((noisy - V) * N, axis=1) / L
    # displacement is along the normal
    np.testing.assert_allclose(np.linalg.norm(noisy - V, axis=1), np.abs(d) * L, rtol=1e-9, atol=1e-12)
    assert abs(np.std(d[~mask]) - sigma) < 0.05 * sigma
    assert abs(np.mean(d[~mask])) < 5 * sigma / np.sqrt((~mask).sum())
    assert np.max(np.abs(d[mask])) <= amp
    assert abs(np.std(d[mask]) - amp / np.sqrt(3)) < 0.05 * amp / np.sqrt(3)


def test_noise_is_seeded_and_bbox_scale():
    V, F = icosphere(2)
    a = wf.add_mixed_noise(V, F, impulse_ratio=0.1, sigma=0.01, amplitude=0.05, scale="bbox", seed=3)
    b = wf.add_mixed_noise(V, F, impulse_ratio=0.1, sigma=0.01, amplitude=0.05, scale="bbox", seed=3)
    np.testing.assert_array_equal(a[0], b[0])
    diag = np.linalg.norm(V.max(0) - V.min(0))
    assert np.max(np.linalg.norm(a[0] - V, axis=1)) <= 0.05 * diag + 1e-12


def test_field_noise_impulses_within_range():
    f = np.linspace(-2, 5, 5000)
    noisy, mask = wf.add_mixed_noise_field(f, impulse_ratio=0.4, sigma=0.2, seed=1)
    assert abs(mask.mean() - 0.4) < 5 * np.sqrt(0.24 / 5000)
    assert noisy[mask].min() >= -2 and noisy[mask].max() <= 5
    assert abs(np.std((noisy - f)[~mask]) - 0.2) < 0.05 * 0.2


def test_noise_validation():
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="impulse_ratio"):
        wf.add_mixed_noise(V, F, impulse_ratio=1.5, sigma=0.1, amplitude=1.0)
    with pytest.raises(ValueError, match="scale"):
        wf.add_mixed_noise(V, F, impulse_ratio=0.1, sigma=0.1, amplitude=1.0, scale="mm")


def test_metrics():
    V, F = icosphere(2)
    assert wf.snr(V, V) == float("inf")
    assert wf.normal_error(V, F, V) == pytest.approx(0.0, abs=1e-6)
    W = V * 1.01
    assert wf.vertex_error(W, V) == pytest.approx(0.01 / (2 * np.sqrt(3)), rel=1e-6)  # |V| = 1, diag = 2√3
    assert 30 < wf.snr(V + 0.01, V) < 50


def test_mean_edge_length_from_faces_counts_each_edge_once():
    # from the faces (a sort of the edge keys) as from the topology's edges, on a mesh with a rim,
    # a non-manifold edge, a duplicated face and an isolated vertex; and by hand on two triangles
    from conftest import high_valence_mesh
    from warpframe.topology import build_topology

    V, F = high_valence_mesh()
    V = np.concatenate([V, [[9.0, 9.0, 9.0]]])
    F = np.concatenate([F, F[:1], [[F[0, 0], F[0, 1], len(V) - 2]]])
    assert mean_edge_length(V, F) == pytest.approx(mean_edge_length(V, build_topology(F, len(V))), rel=1e-12)
    square = np.array([[0.0, 0, 0], [1, 0, 0], [1, 2, 0], [0, 2, 0]])
    assert mean_edge_length(square, np.array([[0, 1, 2], [0, 2, 3]])) == pytest.approx((2 + 4 + np.sqrt(5)) / 5)
    assert np.isnan(mean_edge_length(square, np.zeros((0, 3), dtype=int)))  # no faces, no edges


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"mu": float("nan")}, "'mu'"),
        ({"mu": float("inf")}, "'mu'"),
        ({"mu": -float("inf")}, "'mu'"),
        ({"sigma": float("nan")}, "'sigma'"),
        ({"sigma": 1e308}, "'sigma'"),
        ({"amplitude": 1e308}, "'amplitude'"),
        ({"amplitude": float("inf")}, "'amplitude'"),
        ({"mu": 1e308, "scale": "bbox"}, "'mu'"),  # the bounding-box diagonal of the unit sphere is 2√3
        ({"seed": -1}, "'seed'"),
        ({"seed": 1.5}, "'seed'"),
    ],
)
def test_noise_levels_must_give_finite_coordinates(kw, match):
    V, F = icosphere(1)
    args = {"impulse_ratio": 0.2, "sigma": 0.1, "amplitude": 1.0, **kw}
    with pytest.raises(ValueError, match=match):
        wf.add_mixed_noise(V, F, **args)


def test_noise_overflow_depends_on_the_mesh_scale():
    # the levels are in units of the mesh: what overflows is the product with its scale
    V, F = icosphere(1)
    wf.add_mixed_noise(V, F, impulse_ratio=0.5, sigma=1e300, amplitude=1e300, seed=0)
    with pytest.raises(ValueError, match="'sigma'"):
        wf.add_mixed_noise(V * 1e10, F, impulse_ratio=0.5, sigma=1e300, amplitude=0.0, seed=0)
    with pytest.raises(ValueError, match="'amplitude'"):
        wf.add_mixed_noise(V * 1e10, F, impulse_ratio=0.5, sigma=0.0, amplitude=1e300, seed=0)
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.5, sigma=1e300, amplitude=1e300, seed=0)
    assert np.all(np.isfinite(noisy))


def test_field_noise_levels_must_be_finite():
    f = np.linspace(0, 1, 50)
    for kw, match in [({"mu": float("nan")}, "'mu'"), ({"sigma": 1e308}, "'sigma'"), ({"seed": -3}, "'seed'")]:
        with pytest.raises(ValueError, match=match):
            wf.add_mixed_noise_field(f, impulse_ratio=0.1, **{"sigma": 0.1, **kw})
    with pytest.raises(ValueError, match="'values'"):
        wf.add_mixed_noise_field(np.array([-1e308, 1e308]), impulse_ratio=0.5, sigma=0.0)
    # seeds: an integer, a SeedSequence and a Generator all work
    a, _ = wf.add_mixed_noise_field(f, impulse_ratio=0.1, sigma=0.1, seed=np.random.SeedSequence(4))
    b, _ = wf.add_mixed_noise_field(f, impulse_ratio=0.1, sigma=0.1, seed=np.random.default_rng(np.random.SeedSequence(4)))
    np.testing.assert_array_equal(a, b)
