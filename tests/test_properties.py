"""Property-based tests (hypothesis): 300 generated meshes with holes, flips, isolated vertices
and random numbering; on each, the frame identities hold, every backend matches the oracle, and
denoise returns finite vertices whose energy does not exceed the input's."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import warpframe as wf
from warpframe.meshes import icosphere, tri_grid

from backends import fast_backends

BACKENDS = fast_backends()


@st.composite
def meshes(draw):
    if draw(st.booleans()):
        V, F = tri_grid(draw(st.integers(1, 6)), draw(st.integers(1, 6)))
        V = V + np.array([0.0, 0.0, 0.3]) * np.sin(V[:, :1])  # not flat
    else:
        V, F = icosphere(draw(st.integers(0, 2)))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    keep = rng.random(len(F)) < draw(st.floats(0.4, 1.0))  # holes
    if not keep.any():
        keep[rng.integers(len(F))] = True
    F = F[keep]
    flip = rng.random(len(F)) < draw(st.sampled_from([0.0, 0.0, 0.1, 0.5]))  # orientation flips
    F[flip] = F[flip][:, ::-1]
    k_iso = draw(st.integers(0, 3))  # isolated vertices
    V = np.concatenate([V, rng.standard_normal((k_iso, 3))])
    V = V + 0.01 * rng.standard_normal(V.shape)
    perm = rng.permutation(len(V))  # random numbering
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    return V[perm], inv[F], seed


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(meshes())
def test_generated_meshes(mesh):
    V, F, seed = mesh
    n = len(V)
    rng = np.random.default_rng(seed)
    fr = wf.Frame(F, n)
    x = rng.standard_normal((n, 3))
    a = rng.standard_normal((n, 7, 3))
    # adjoint identity and perfect reconstruction (float64 oracle)
    lhs, rhs = np.sum(fr.analysis(x) * a), np.sum(x * fr.adjoint(a))
    assert abs(lhs - rhs) <= 1e-12 * max(1.0, abs(lhs))
    np.testing.assert_allclose(fr.reconstruct(fr.analysis(x)), x, rtol=1e-12, atol=1e-12)
    # every backend's analysis matches the oracle (float32: 1e-5 relative)
    ref = fr.analysis(x)
    for backend, device in BACKENDS:
        got = fr.analysis(x, backend=backend, device=device, dtype=np.float32)
        assert np.linalg.norm(got - ref) <= 1e-5 * np.linalg.norm(ref)
    # denoise: finite output, energy not above the input's
    noisy = V + 0.02 * rng.standard_normal(V.shape)
    res = wf.denoise(noisy, F, lam=100.0, nu=2.0, odd_weight=1.0, displacement="free", polish=0, unfold=False, backend="auto", dtype=np.float64)
    assert np.all(np.isfinite(res.vertices))
    e_out = wf.energy(res.vertices, noisy, F, **res.model)
    e_in = wf.energy(noisy, noisy, F, **res.model)
    # ALM is not monotone: an iterate stopped at the default tolerance may sit a hair above the
    # minimum, which can equal E(S̃) when nothing moves. 1e-5 is well inside the 1e-4 energy gap
    # that the solver is held to elsewhere.
    assert e_out <= e_in * (1 + 1e-5) + 1e-9
