"""The bad-input matrix through the API (docs/robustness.md lists every case and its test),
numerical safety at extreme parameters, and determinism across processes."""

import subprocess
import sys
import warnings

import numpy as np
import pytest

import warpframe as wf
from warpframe.meshes import cad_part, icosphere, tri_grid
from warpframe.topology import NONMANIFOLD, build_topology

from backends import fast_backends


def noisy_grid(seed=0):
    V, F = tri_grid(8, 8)
    V = V.copy()
    V[:, 2] = 0.4 * (V[:, 0] > 4)  # a step
    rng = np.random.default_rng(seed)
    return V + 0.05 * rng.standard_normal(V.shape), F


def finite_result(V, F, **kw):
    """The default denoise, finite and of the input's shape, and so the model's solve of every
    component (``auto=False``: the automatic parameters keep one too small to read as it was)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "every component of this mesh is too small to read", UserWarning)
        auto = wf.denoise(V, F, **kw)
    for r in (wf.denoise(V, F, auto=False, **kw), auto):
        assert np.all(np.isfinite(r.vertices)) and r.vertices.shape == np.shape(V)
    return r


# ------------------------------------------------------------------ inputs that must be refused


@pytest.mark.parametrize(
    "V, F, exc, match",
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), ValueError, "empty"),
        (np.zeros((3, 3)), np.zeros((0, 3), int), ValueError, "empty"),
        (np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]], ValueError, "NaN"),
        (np.array([[0, 0, np.inf], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]], ValueError, "NaN or Inf"),
        (np.eye(3), [[0, 1, 3]], ValueError, "out of range"),
        (np.eye(3), [[0, -1, 2]], ValueError, "negative"),
        (np.eye(4)[:, :3], [[0, 1, 2, 3]], ValueError, "triangulated"),
        (np.eye(3), [[0, 1, 1]], ValueError, "repeated"),
        (np.eye(3), np.array([[0.0, 1.0, 2.0]]), TypeError, "integer"),
        (np.eye(3).astype(complex), [[0, 1, 2]], TypeError, "numeric"),
        ([[0.0, 0, 0], [1, 0, 0], [0, 1]], [[0, 1, 2]], ValueError, "'vertices'.*differ in length"),
        (np.eye(3), [[0, 1, 2], [1, 2]], ValueError, "'faces'.*differ in length"),
        (None, [[0, 1, 2]], TypeError, "array for 'vertices', but got None"),
        (np.eye(3), None, TypeError, "array for 'faces', but got None"),
    ],
    ids=["empty", "no-faces", "nan", "inf", "index-out-of-range", "negative-index", "quads",
         "repeated-index", "float-faces", "complex-vertices", "ragged-vertices", "ragged-faces", "no-vertices-given",
         "no-faces-given"],
)
def test_refused_inputs(V, F, exc, match):
    with pytest.raises(exc, match=match):
        wf.denoise(V, F)


def test_a_denoiser_refuses_ragged_rows_by_name():
    V, F = icosphere(1)
    dn = wf.Denoiser(F, len(V))
    with pytest.raises(ValueError, match="'values'.*differ in length"):
        dn.denoise_field([[1.0], [2.0, 3.0]] + [[0.0]] * 40)
    with pytest.raises(ValueError, match="'vertices'.*differ in length"):
        dn.denoise([[1.0, 0, 0], [2.0, 3.0]] + [[0.0, 0, 0]] * 40)
    with pytest.raises(ValueError, match="'values'.*differ in length"):
        wf.add_mixed_noise_field([[1.0], [2.0, 3.0]], impulse_ratio=0.1, sigma=0.1)


@pytest.mark.parametrize(
    "kw, match",
    [({"lam": -1.0}, "lam"), ({"lam": 0.0}, "lam"), ({"nu": -2.0}, "nu"), ({"nu": 0.0}, "nu"),
     ({"tol": 0.0}, "tol"), ({"tol": -1.0}, "tol"), ({"fidelity": "huber"}, "fidelity"),
     ({"group": "edge"}, "group"), ({"backend": "jax"}, "backend"), ({"lam": float("nan")}, "lam")],
)
def test_refused_parameters(kw, match):
    V, F = noisy_grid()
    with pytest.raises(ValueError, match=match):
        wf.denoise(V, F, **kw)


def test_field_length_mismatch():
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="out of range"):
        wf.denoise_field(np.zeros(len(V) - 3), F)


# ------------------------------------------------------------------ inputs that must work


def test_degenerate_zero_area_faces_work():
    V, F = noisy_grid()
    V[F[0, 1]] = V[F[0, 0]]  # a zero-area face
    finite_result(V, F)


def test_duplicate_faces_work():
    V, F = noisy_grid()
    finite_result(V, np.concatenate([F, F[:5]]))


def test_nonmanifold_edge_and_bowtie_work():
    V, F = noisy_grid()
    e = F[20, :2]
    V2 = np.concatenate([V, [[1.0, 1.0, 1.0]], [[20.0, 20.0, 0.0], [21.0, 20.0, 0.0], [20.0, 21.0, 0.0], [19.0, 20.0, 0.0], [20.0, 19.0, 0.0]]])
    n = len(V)
    F2 = np.concatenate([F, [[e[0], e[1], n]], [[n + 1, n + 2, n + 3], [n + 1, n + 4, n + 5]]])
    t = build_topology(F2, len(V2))
    assert t.nonmanifold_edges == 1 and t.kind[n + 1] == NONMANIFOLD
    finite_result(V2, F2)


def test_isolated_vertices_stay_put():
    V, F = noisy_grid()
    V2 = np.concatenate([V, [[3.0, 3.0, 3.0], [-2.0, 5.0, 1.0]]])
    r = finite_result(V2, F, backend="numpy")
    np.testing.assert_allclose(r.vertices[-2:], V2[-2:], rtol=1e-12)


def test_several_components_and_open_strip():
    V1, F1 = noisy_grid(1)
    strip_V = np.array([[i, j, 0.05 * ((i + j) % 2)] for i in range(12) for j in range(2)], dtype=float) + 30
    strip_F = np.array([[2 * i, 2 * i + 2, 2 * i + 1] for i in range(11)] + [[2 * i + 1, 2 * i + 2, 2 * i + 3] for i in range(11)])
    t = build_topology(strip_F, len(strip_V))
    assert t.counts()["boundary"] == len(strip_V)  # every vertex on the boundary
    V = np.concatenate([V1, strip_V])
    F = np.concatenate([F1, strip_F + len(V1)])
    finite_result(V, F)
    finite_result(strip_V, strip_F)


def test_single_triangle():
    finite_result(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0.1]]), np.array([[0, 1, 2]]))


def test_huge_valence_fan():
    k = 150
    ang = np.linspace(0, 2 * np.pi, k, endpoint=False)
    V = np.concatenate([[[0.0, 0.0, 0.3]], np.stack([np.cos(ang), np.sin(ang), 0.05 * np.cos(7 * ang)], 1)])
    F = np.stack([np.zeros(k, int), 1 + np.arange(k), 1 + (np.arange(k) + 1) % k], 1)
    t = build_topology(F, len(V))
    assert t.valence[0] == k and t.neighbors.shape[0] == 4 * k  # CSR stays O(E)
    for backend in ["numpy"] + sorted({b for b, _ in fast_backends()}):
        finite_result(V, F, backend=backend)


@pytest.mark.parametrize("scale", [1e30, 1e-30, 1e300, 1e-300, 1e306, 1e-306])
def test_extreme_coordinate_scales(scale):
    V, F = noisy_grid()
    base = wf.denoise(V, F).vertices
    r = finite_result(V * scale, F)
    np.testing.assert_allclose(r.vertices / scale, base, rtol=1e-4, atol=1e-4 * np.ptp(V))


@pytest.mark.parametrize("dtype", [np.int32, np.int64, np.float16, np.float32])
def test_integer_and_low_precision_vertices(dtype):
    V, F = noisy_grid()
    r = finite_result((V * 100).astype(dtype), F)
    assert r.vertices.dtype == (np.float64 if np.issubdtype(dtype, np.integer) else dtype)


def test_partly_flipped_orientation():
    V, F = noisy_grid()
    F = F.copy()
    F[::3] = F[::3, ::-1]
    assert build_topology(F, len(V)).flipped_edges > 0
    finite_result(V, F)


# ------------------------------------------------------------------ numerical safety


@pytest.mark.parametrize("lam", [1e-8, 1e8])
@pytest.mark.parametrize("nu", [1e-8, 1e8])
@pytest.mark.parametrize("backend", ["numpy", "warp"])
def test_extreme_parameters(lam, nu, backend):
    # τ = 1/L keeps ALM-APG stable at any weights: no DivergenceError, and the iterate either
    # is the input (no regularisation to speak of) or lowers the energy the solver minimises
    V, F = noisy_grid()
    r = wf.denoise(V, F, lam=lam, nu=nu, backend=backend, max_outer=60, polish=0, displacement="free", unfold=False)
    assert np.all(np.isfinite(r.vertices))
    if nu == 1e-8:  # no regularisation: the input comes back
        np.testing.assert_allclose(r.vertices, V, atol=1e-5 * np.ptp(V))
        assert r.converged
    else:
        e_in, e_out = wf.energy(V, V, F, **r.model), wf.energy(r.vertices, V, F, **r.model)
        assert e_out < (0.5 if lam == 1e-8 else 0.9995) * e_in
        assert e_out == pytest.approx(r.energy[-1], rel=1e-4)


def test_input_arrays_are_not_modified():
    V, F = noisy_grid()
    V0, F0 = V.copy(), F.copy()
    wf.denoise(V, F)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(F, F0)


# ------------------------------------------------------------------ determinism across processes

_DET = (
    "import sys, hashlib, numpy as np, warpframe as wf\n"
    "from warpframe.meshes import icosphere\n"
    "V, F = icosphere(3)\n"
    "noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.3, amplitude=1.0, seed=5)\n"
    "r = wf.denoise(noisy, F, backend=sys.argv[1], max_outer=30)\n"
    "print(hashlib.sha256(np.ascontiguousarray(r.vertices).tobytes()).hexdigest())\n"
)


@pytest.mark.parametrize("backend", sorted({b for b, _ in fast_backends()}))
def test_bitwise_identical_across_processes(backend, tmp_path):
    # run outside the checkout so that the subprocess imports the installed package
    outs = [subprocess.run([sys.executable, "-c", _DET, backend], capture_output=True, text=True, check=True,
                           cwd=tmp_path).stdout.split()[-1] for _ in range(2)]
    assert outs[0] == outs[1] and len(outs[0]) == 64


# ------------------------------------------------------------------ unrelated geometry


def test_unreferenced_far_points_do_not_change_the_result():
    # 50 points that no face references, 1000 diagonals away: the mesh's result is the same
    V, F = cad_part()
    noisy = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=3)[0]
    diag = np.linalg.norm(np.ptp(V, axis=0))
    far = 1000 * diag * np.random.default_rng(0).standard_normal((50, 3))
    alone = wf.denoise(noisy, F, backend="numpy")
    with_far = wf.denoise(np.vstack([noisy, far]), F, backend="numpy")
    np.testing.assert_allclose(with_far.vertices[: len(V)], alone.vertices, atol=1e-6 * diag)
    np.testing.assert_array_equal(with_far.vertices[len(V):], far)  # unreferenced points stay put


def test_each_component_is_denoised_in_its_own_frame():
    # a part at 1e-6 scale beside a large one comes out as it would alone, and better than noisy
    V, F = cad_part()
    noisy = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=4)[0]
    small_V, small_noisy = 1e-6 * V, 1e-6 * noisy
    both = wf.denoise(np.vstack([noisy * 10.0, small_noisy]), np.vstack([F, F + len(V)]), backend="numpy")
    alone = wf.denoise(small_noisy, F, backend="numpy")
    got = both.vertices[len(V):]
    np.testing.assert_allclose(got, alone.vertices, atol=1e-6 * np.ptp(small_V))
    assert wf.snr(got, small_V) > wf.snr(small_noisy, small_V) + 3
    assert wf.normal_error(got, F, small_V) < wf.normal_error(small_noisy, F, small_V)


def test_frame_unit_is_80_mean_edges_of_each_component():
    # a coarse and a fine sphere side by side: each gets its own bounding-box centre and
    # 80 of its own mean edge lengths as unit; a component of coincident points takes unit 1
    from warpframe.metrics import mean_edge_length
    from warpframe.model import FRAME_EDGES, component_normalization

    (Va, Fa), (Vb, Fb) = icosphere(2), icosphere(4)
    Vb = 3.0 * Vb + 10.0
    pinched = np.zeros((3, 3))
    V = np.vstack([Va, Vb, pinched])
    F = np.vstack([Fa, Fb + len(Va), np.array([[0, 1, 2]]) + len(Va) + len(Vb)])
    centre, unit = component_normalization(V, build_topology(F, len(V)))
    a, b = slice(0, len(Va)), slice(len(Va), len(Va) + len(Vb))
    assert unit.shape == (len(V), 1)
    np.testing.assert_allclose(unit[a], FRAME_EDGES * mean_edge_length(Va, Fa), rtol=1e-12)
    np.testing.assert_allclose(unit[b], FRAME_EDGES * mean_edge_length(Vb, Fb), rtol=1e-12)
    np.testing.assert_allclose(centre[b], 10.0, atol=1e-12)
    np.testing.assert_array_equal(unit[-3:], 1.0)
    # two subdivisions quarter the edges and the fine sphere is 3 times larger: its unit is about
    # 3/4 of the coarse one's, where the diagonals' ratio is 3; the unit follows the sampling
    assert 0.6 < unit[b][0, 0] / unit[a][0, 0] < 0.9
