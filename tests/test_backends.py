"""The fast backends' kernels against the NumPy oracle, on every backend and device available:
Warp on the CPU always (and CUDA when present), OpenCL on every device found (PoCL in CI)."""

import numpy as np
import pytest

import warpframe as wf
import warpframe.backends
from warpframe.backends import warp as wb
from warpframe.backends.core import neighbour_tables, reverse_codes
from warpframe.kernels.layout import ELL_K, ELL_SLICE, LAYOUTS
from warpframe.meshes import cad_part, icosphere
from warpframe.model import (FrameOps, component_normalization, energy_terms, largest_eigenvalue, normalize, odd_weights,
                             project)
from warpframe.normal_filter import face_adjacency
from warpframe.options import fidelity_weights
from warpframe.refine import (NORMAL_FILTER_SIGMA_R, NORMAL_FILTER_SIGMA_S, NORMAL_FILTER_SWEEPS, TAUBIN_LAMBDA, TAUBIN_MU,
                              filter_normals, refine)
from warpframe.solver import LANCZOS_STEPS, pd_steps
from warpframe.topology import build_topology

from backends import fast_backends
from conftest import RTOL, high_valence_mesh

BACKENDS = fast_backends()
IDS = [f"{b}-{d}" for b, d in BACKENDS]
DTYPES = [np.float32, np.float64]
parametrize_backends = pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)


def has_opencl():
    return any(b == "opencl" for b, _ in BACKENDS)


def rel(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)


def _skip_no_fp64(backend, device, dtype):
    if backend == "opencl" and dtype == np.float64:
        from warpframe.backends import opencl as ob

        if not ob.supports_fp64(ob.list_devices()[device]):
            pytest.skip("OpenCL device has no cl_khr_fp64")


def test_opencl_runs_in_this_suite():
    # CI installs PoCL through the test extra (and Debian's where the wheel's cannot build for
    # the CPU, .ci/run): the OpenCL tests must not silently vanish there
    import os

    from warpframe.backends import opencl as ob

    broken = ob.unusable_devices()
    if not has_opencl() and broken and not os.environ.get("CI"):
        pytest.skip("no OpenCL device here builds kernels, so the OpenCL tests cannot run: " + "; ".join(broken)
                    + " (apt install pocl-opencl-icd gives a PoCL that builds; CI fails here instead)")
    assert has_opencl(), f"no OpenCL device builds kernels: {broken or 'none found'}; install pocl-binary-distribution"


def test_a_device_whose_compiler_fails_is_passed_over_with_its_reason(monkeypatch):
    # the PoCL wheel lists a Zen 5 CPU but cannot compile for it: "auto" must fall back on
    # Warp, and asking for OpenCL must name the compiler's error and the way out
    from warpframe.backends import opencl as ob

    class Platform:
        version = "OpenCL 3.0 PoCL 3.0-rc2  Linux, Release, RELOC, LLVM 14.0.6, SLEEF, DISTRO"

    class Device:
        name, platform, type, int_ptr = "pthread-AMD EPYC", Platform(), 2, -1

    monkeypatch.setattr(ob, "_all_devices", lambda: [Device()])
    monkeypatch.setitem(ob._failures, -1, "error: unknown target CPU 'generic'")
    assert ob.list_devices() == [] and not ob.available()
    assert ob.unusable_devices() == [
        "pthread-AMD EPYC (PoCL 3.0-rc2, LLVM 14.0.6): error: unknown target CPU 'generic'"]
    if not wb.cuda_available():
        assert warpframe.backends.resolve("auto") == "warp"
    with pytest.raises(ValueError, match=r"unknown target CPU 'generic'.*pocl-opencl-icd.*backend='warp'"):
        ob.pick_device(None)


@parametrize_backends
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("d", [1, 3, 4])
def test_analysis_and_adjoint_match_oracle(mixed, backend, device, dtype, d):
    _skip_no_fp64(backend, device, dtype)
    V, F = mixed
    fr = wf.Frame(F, len(V))
    rng = np.random.default_rng(d)
    x = rng.standard_normal((len(V), d))
    a = rng.standard_normal((len(V), 7, d))
    assert rel(fr.analysis(x, backend=backend, device=device, dtype=dtype), fr.analysis(x)) < RTOL[dtype]
    assert rel(fr.adjoint(a, backend=backend, device=device, dtype=dtype), fr.adjoint(a)) < RTOL[dtype]


@parametrize_backends
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_the_lanczos_steps_normal_operator_from_gathered_columns_matches_the_oracle(backend, device, layout, dtype):
    # W_highᵀ W_high x as op_norm_sq forms it (high_pass_columns, then gather_adjoint), against
    # the oracle's two operators, in the device's vertex order: rims, a non-manifold vertex, an
    # isolated one and rows longer than the padded table's slots
    _skip_no_fp64(backend, device, dtype)
    V, F = high_valence_mesh()
    topo = build_topology(F, len(V))
    x = np.random.default_rng(4).standard_normal((len(V), 3))
    ops = FrameOps(topo)
    want = ops.high_adjoint(ops.high(x))
    mesh = warpframe.backends.get(backend).mesh(topo, device=device, dtype=dtype, layout=layout)
    dev, n = mesh.dev, mesh.n
    cb, out = dev.zeros((n, 1, 7), dev.real, lanes=True), dev.zeros((n, 1), dev.real, lanes=True)
    dev.bind("high_pass_columns", n, [n, 1, mesh.upload(x), mesh.offsets, mesh.nbrs, mesh.regular, cb]).run()
    dev.bind("gather_adjoint", n, [n, 1, cb, mesh.offsets, mesh.nbrs, mesh.rcode, out]).run()
    assert rel(mesh.download(out, 3), want) < RTOL[dtype]


@parametrize_backends
def test_adjoint_identity_float64(mixed, backend, device):
    _skip_no_fp64(backend, device, np.float64)
    V, F = mixed
    fr = wf.Frame(F, len(V))
    rng = np.random.default_rng(5)
    x = rng.standard_normal((len(V), 3))
    a = rng.standard_normal((len(V), 7, 3))
    lhs = np.sum(fr.analysis(x, backend=backend, device=device, dtype=np.float64) * a)
    rhs = np.sum(x * fr.adjoint(a, backend=backend, device=device, dtype=np.float64))
    assert abs(lhs - rhs) <= 1e-12 * abs(lhs)


@parametrize_backends
@pytest.mark.parametrize("layout", LAYOUTS)
def test_noisy_high_pass_keeps_an_edges_precision_far_from_the_origin(mixed, backend, device, layout):
    """The solver's Ht = W_high S̃ in float32, from S̃'s split into its rounding and remainder and
    from differences along the edges: within a few roundings of the float64 rows themselves,
    where the rows of the float32 coordinates alone err by the coordinates' rounding (a mesh
    1000 edges from the origin: grid boundary, valence-5 and non-manifold vertices, an isolated one)."""
    V, F = mixed
    topo = build_topology(F, len(V))
    S = 1000.0 + V + 0.01 * np.random.default_rng(3).standard_normal(V.shape)
    ref = FrameOps(topo).high(S)
    be = warpframe.backends.get(backend)
    mesh = be.mesh(topo, device=device, dtype=np.float32, layout=layout)
    state = be.solver(mesh, S, lam=1.0, nu=1.0, w1=1.0, group="coordinate", odd_weight=1.0)
    err = np.abs(mesh.download(state.Ht, 3) - ref).max()
    ulp = np.spacing(np.float32(np.abs(ref).max()))
    assert err <= 8 * ulp
    from_float32 = np.abs(FrameOps(topo).high(S.astype(np.float32).astype(np.float64)) - ref).max()
    assert from_float32 > 100 * err


def _projection_cases(n, d, nu, rng):
    """Coefficients with zero groups, groups exactly at the threshold, and large ones."""
    eta = rng.standard_normal((n, 6, d)) * 2 * nu
    eta[0] = 0.0  # a zero vertex
    eta[1, :, 0] = 0.0  # one zero coordinate group
    g = rng.standard_normal(6)
    eta[2, :, 0] = g * (nu / np.linalg.norm(g))  # a coordinate group exactly at the threshold
    eta[3] *= nu / np.linalg.norm(eta[3])  # a vertex group exactly at the threshold
    eta[4, 0, 0] = nu  # elementwise: exactly at the threshold
    eta[4, 1, 0] = -nu
    return eta


@pytest.mark.parametrize("backend, device", BACKENDS + [("numpy", None)], ids=IDS + ["numpy"])
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("group", ["none", "coordinate", "vertex"])
def test_group_projection_in_prox_and_dual(backend, device, dtype, group):
    _skip_no_fp64(backend, device, dtype)
    V, F = icosphere(1)
    n, nu = len(V), 0.7
    topo = build_topology(F, n)
    eta = _projection_cases(n, 3, nu, np.random.default_rng(0))
    expect = project(eta, nu, group)
    be = warpframe.backends.get(backend)
    mesh = be.mesh(topo, device=device, dtype=dtype)
    kw = dict(lam=1.0, nu=nu, w1=1.0, group=group, odd_weight=1.0)
    zero = np.zeros((n, 3))
    # the fused prox and gather: one APG step with τ = 1 from S = S̃ = 0 and y1 = 0 lands on
    # W_highᵀ P(y2), the projection through prox_cols's per-vertex columns
    st = be.solver(mesh, zero, **kw)
    st.set_dual(zero, eta)
    st.apg(1.0, 1.0, 1)
    ref = FrameOps(topo).high_adjoint(expect)
    assert rel(st.result(), ref) < 10 * RTOL[dtype]
    # the dual step at S = S̃ = 0 gives y2 ← P(y2), and the residual Σ(Δy)²
    st = be.solver(mesh, zero, **kw)
    st.set_dual(zero, eta)
    res, _ = st.dual_update(1.0)
    np.testing.assert_allclose(st.dual()[1], expect, rtol=RTOL[dtype] * 10, atol=RTOL[dtype] * nu)
    assert res == pytest.approx(np.sum((expect - eta) ** 2), rel=1e-5)


@pytest.fixture(scope="module")
def noisy_sphere():
    V, F = icosphere(2)
    V = V * (1 + 0.15 * np.sign(V[:, :1]))  # a crease at x = 0
    noisy, _ = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=4)
    return V, F, noisy


@parametrize_backends
@pytest.mark.parametrize(
    "fidelity, group, nu, odd",
    [("l1+l2", "coordinate", 2.0, 1.0), ("l1", "vertex", 2.0, 1.0), ("l2", "none", 0.005, 1.0), ("l1+l2", "vertex", 2.0, 1.0),
     ("l1+l2", "coordinate", 3.0, 0.0), ("l1+l2", "vertex", 4.0, 0.0), ("l1+l2", "none", 2.0, 0.4)],
)
def test_denoise_matches_numpy_energy(noisy_sphere, backend, device, fidelity, group, nu, odd):
    V, F, noisy = noisy_sphere
    kw = dict(fidelity=fidelity, group=group, nu=nu, odd_weight=odd, tol=1e-6)
    ref = wf.denoise(noisy, F, backend="numpy", **kw)
    got = wf.denoise(noisy, F, backend=backend, device=device, **kw)
    assert got.converged and got.backend == backend
    assert abs(got.energy[-1] - ref.energy[-1]) <= 1e-4 * ref.energy[-1]
    assert np.max(np.abs(got.vertices - ref.vertices)) < 1e-3 * np.ptp(noisy)


@parametrize_backends
@pytest.mark.parametrize("dtype", DTYPES)
def test_bitwise_reproducible(noisy_sphere, backend, device, dtype):
    _skip_no_fp64(backend, device, dtype)
    V, F, noisy = noisy_sphere
    a = wf.denoise(noisy, F, backend=backend, device=device, dtype=dtype, max_outer=15)
    b = wf.denoise(noisy, F, backend=backend, device=device, dtype=dtype, max_outer=15)
    assert np.array_equal(a.vertices, b.vertices)
    assert a.energy == b.energy and a.residual == b.residual


@parametrize_backends
def test_permuted_input_gives_permuted_output(noisy_sphere, backend, device):
    V, F, noisy = noisy_sphere
    perm = np.random.default_rng(11).permutation(len(V))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    a = wf.denoise(noisy, F, backend=backend, device=device, tol=1e-6)
    b = wf.denoise(noisy[perm], inv[F], backend=backend, device=device, tol=1e-6)
    np.testing.assert_allclose(b.vertices, a.vertices[perm], atol=2e-4 * np.ptp(noisy))
    assert b.energy[-1] == pytest.approx(a.energy[-1], rel=1e-4)


@parametrize_backends
def test_odd_sizes(backend, device):
    # n = 1: a lone (isolated) vertex through the operator
    fr = wf.Frame(np.zeros((0, 3), dtype=int), 1)
    x1 = np.array([[2.0, 1.0, 0.5]])
    np.testing.assert_allclose(fr.analysis(x1, backend=backend, device=device)[0], fr.analysis(x1)[0], rtol=1e-6)
    # a single triangle
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2]])
    r = wf.denoise(V + 0.01, F, backend=backend, device=device, auto=False)  # solved (auto keeps it as it is)
    assert np.all(np.isfinite(r.vertices)) and r.vertices.shape == (3, 3)
    # prime n (162 sphere vertices + one isolated = 163)
    Vs, Fs = icosphere(2)
    Vp = np.concatenate([Vs, [[5.0, 5.0, 5.0]]])
    assert len(Vp) == 163
    x = np.random.default_rng(0).standard_normal((163, 3))
    frp = wf.Frame(Fs, 163)
    assert rel(frp.analysis(x, backend=backend, device=device, dtype=np.float32), frp.analysis(x)) < 1e-5
    rp = wf.denoise(Vp, Fs, backend=backend, device=device)
    np.testing.assert_allclose(rp.vertices[-1], Vp[-1], rtol=1e-6)  # the isolated vertex stays put (float32)


def test_warp_and_opencl_agree(mixed, noisy_sphere):
    if not has_opencl():
        pytest.skip("no OpenCL device")
    V, F = mixed
    fr = wf.Frame(F, len(V))
    x = np.random.default_rng(9).standard_normal((len(V), 3))
    a = np.random.default_rng(10).standard_normal((len(V), 7, 3))
    for dt in DTYPES:
        assert rel(fr.analysis(x, backend="warp", dtype=dt), fr.analysis(x, backend="opencl", dtype=dt)) < RTOL[dt]
        assert rel(fr.adjoint(a, backend="warp", dtype=dt), fr.adjoint(a, backend="opencl", dtype=dt)) < RTOL[dt]
    Vs, Fs, noisy = noisy_sphere
    rw = wf.denoise(noisy, Fs, backend="warp", device="cpu", tol=1e-6)
    ro = wf.denoise(noisy, Fs, backend="opencl", tol=1e-6)
    assert ro.energy[-1] == pytest.approx(rw.energy[-1], rel=1e-5)
    np.testing.assert_allclose(ro.vertices, rw.vertices, atol=1e-4 * np.ptp(noisy))


def test_device_validation():
    with pytest.raises(ValueError, match="device"):
        wb.resolve_device("tpu")
    with pytest.raises(ValueError, match="dtype"):
        wb.float_type(np.float16)
    if has_opencl():
        from warpframe.backends import opencl as ob

        with pytest.raises(ValueError, match="out of range"):
            ob.pick_device(99)
        with pytest.raises(ValueError, match="No OpenCL device matches"):
            ob.pick_device("no-such-device")


def test_auto_picks_the_cpu_backend_the_committed_measurements_favour():
    # backend="auto" on a CPU-only machine follows bench/results: AUTO_CPU must be the faster
    # CPU backend per APG iteration at every size in the committed throughput tables
    import json
    from pathlib import Path

    from warpframe.backends import AUTO_CPU

    results = Path(__file__).resolve().parents[1] / "bench" / "results"
    rows = {}
    for path in sorted(results.glob("throughput_*.json")):
        for r in json.loads(path.read_text())["records"]:
            if r["device"] == "cpu" or r["backend"] == "opencl":
                rows.setdefault((path.name, r["mesh"]), {})[r["backend"]] = r["apg_iter_ms"]
    compared = {k: v for k, v in rows.items() if "warp" in v and "opencl" in v}
    assert compared, "no committed throughput table compares warp and opencl on the CPU"
    other = "warp" if AUTO_CPU == "opencl" else "opencl"
    slower = {k: v for k, v in compared.items() if v[AUTO_CPU] >= v[other]}
    assert not slower, f"AUTO_CPU = {AUTO_CPU!r} is slower than {other} in {slower}"
    if has_opencl():
        assert warpframe.backends.resolve("auto") == ("warp" if wb.cuda_available() else AUTO_CPU)
    assert warpframe.backends.resolve("auto", "cpu") == "warp"


def test_auto_without_a_cuda_driver_leaves_warp_unloaded():
    # "auto" probes for the CUDA driver library before importing Warp: without the library it
    # picks a CPU backend with Warp never imported, and Warp, once loaded, agrees there is no CUDA
    import json
    import subprocess
    import sys
    import tempfile

    code = """import json, sys
from warpframe.backends import resolve, warp as wb
present, name = wb._cuda_driver_present(), resolve("auto")
loaded = "warp" in sys.modules
print(json.dumps(dict(present=present, name=name, loaded=loaded, cuda=wb.cuda_available(),
                      warp_cuda=wb._warp()[0].is_cuda_available())))"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tempfile.gettempdir(),
                       timeout=300)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    assert got["cuda"] == got["warp_cuda"]
    if not got["present"]:
        assert not got["warp_cuda"], "Warp found CUDA where the driver probe found no library"
        assert not got["loaded"] and got["name"] == ("opencl" if has_opencl() else "warp"), got
    else:
        assert got["loaded"] and got["name"] == ("warp" if got["cuda"] else "opencl" if has_opencl() else "warp")


def _pd_states(mixed, backend, device, group, odd, fidelity, seed):
    """(topology, noisy input, model keywords, 7 step rows, [the backend's state, the oracle's]) of
    a primal-dual solve in float64 on the mixed mesh."""
    _skip_no_fp64(backend, device, np.float64)
    V, F = mixed
    topo = build_topology(F, len(V))
    noisy = V + 0.05 * np.random.default_rng(seed).standard_normal(V.shape)
    w1, lam = fidelity_weights(fidelity, 30.0)
    kw = dict(lam=lam, nu=3.0, w1=w1, group=group, odd_weight=odd)
    states = [warpframe.backends.get(b).solver(warpframe.backends.get(b).mesh(topo, device=dv, dtype=np.float64),
                                               noisy, **kw) for b, dv in ((backend, device), ("numpy", None))]
    return topo, noisy, kw, pd_steps(0.02, 1.2, lam, 7), states


@pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)
@pytest.mark.parametrize("group, odd, fidelity", [("coordinate", 0.0, "l1+l2"), ("vertex", 1.0, "l1+l2"),
                                                  ("none", 0.4, "l1+l2"), ("coordinate", 1.0, "l2")])
def test_primal_dual_steps_and_gap_match_oracle(mixed, backend, device, group, odd, fidelity):
    # pd_dual, pd_primal and pd_gap against the oracle's float64 iteration, step by step, on a
    # mesh with boundary, irregular, non-manifold and isolated vertices; float64 on the device
    topo, noisy, kw, steps, states = _pd_states(mixed, backend, device, group, odd, fidelity, 3)
    w1, lam = kw["w1"], kw["lam"]
    for block in (steps[:3], steps[3:]):
        for st in states:
            st.pd_iterations(block)
        got, ref = states
        assert rel(got.result(), ref.result()) < 1e-10
        assert rel(got.dual()[1], ref.dual()[1]) < 1e-10
        (g, e), (g_ref, e_ref) = got.gap(), ref.gap()
        assert e == pytest.approx(e_ref, rel=1e-10) and g == pytest.approx(g_ref, rel=1e-8)
        assert g > 1e-6 * e  # not yet converged: the comparison is not of two trivial states
    assert rel(got.result(), noisy) > 1e-3  # the iterate moved
    # the certificate is the primal minus the dual objective: recompute the dual objective
    # −G*(−Kᵀy) from scratch with the oracle's operator and the first state's y
    ops = FrameOps(topo)
    D = odd_weights(odd)
    w = ops.high_adjoint(D * got.dual()[1])  # −Kᵀy with y = −y2
    conj = np.sum(w * noisy) + np.sum(np.maximum(np.abs(w) - w1, 0) ** 2) / (2 * lam)
    assert g == pytest.approx(e + conj, rel=1e-9)


@pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)
@pytest.mark.parametrize("group, odd, fidelity", [("coordinate", 0.0, "l1+l2"), ("vertex", 1.0, "l1+l2"),
                                                  ("none", 0.4, "l1+l2"), ("coordinate", 1.0, "l2")])
def test_a_certifying_block_certifies_the_extrapolation_its_last_dual_step_read(mixed, backend, device, group, odd,
                                                                                 fidelity):
    # the last iteration of a certifying block forms the gap of (X̄_{k-1}, y2_k) with no operator
    # application of its own; the solution is then that X̄: against the oracle, and the oracle
    # against the primal and dual objectives recomputed from scratch
    topo, noisy, kw, steps, states = _pd_states(mixed, backend, device, group, odd, fidelity, 4)
    w1, lam = kw["w1"], kw["lam"]
    before = warpframe.backends.get("numpy").solver(FrameOps(topo), noisy, **kw)
    before.pd_iterations(steps[:3])
    before.pd_iterations(steps[3:-1])
    for st in states:
        with pytest.raises(RuntimeError):
            st.certificate()
        st.pd_iterations(steps[:3], certify=True)
        st.pd_iterations(steps[3:], certify=True)
        st.energy(), st.gap()  # other reads of the per-vertex sums leave the certificate as it was
    got, ref = states
    (g, e, h), (g_ref, e_ref, h_ref) = got.certificate(), ref.certificate()
    assert e == pytest.approx(e_ref, rel=1e-10) and g == pytest.approx(g_ref, rel=1e-8)
    assert h == pytest.approx(h_ref, rel=1e-8)
    assert rel(got.result(), ref.result()) < 1e-10 and rel(got.dual()[1], ref.dual()[1]) < 1e-10
    np.testing.assert_allclose(ref.result(), before.Xb, rtol=0, atol=1e-14)  # X̄ after 6 of the 7 iterations
    Xc, y2 = ref.result(), ref.dual()[1]
    assert e_ref == pytest.approx(energy_terms(Xc, noisy, topo, lam=lam, nu=3.0, fidelity=fidelity, group=group,
                                               odd_weight=odd)["total"], rel=1e-12)
    w = FrameOps(topo).high_adjoint(odd_weights(odd) * y2)  # −Kᵀy with y = −y2
    conj = np.maximum(np.abs(w) - w1, 0) ** 2 / (2 * lam)
    dual = -(np.sum(w * noisy) + np.sum(conj))
    assert g_ref == pytest.approx(e_ref - dual, rel=1e-9) and g_ref > 1e-6 * e_ref
    # the entry half, Σ g(z) + g*(w) − w·z at z = X̄ − S̃; the group half (the rest) is ≥ 0 too
    z = Xc - noisy
    entry = np.sum(w1 * np.abs(z) + 0.5 * lam * z * z + conj - w * z)
    assert h_ref == pytest.approx(entry, rel=1e-9) and 0 < h_ref < g_ref
    # an iteration without a certificate leaves none to read, and the solution is the iterate again
    for st in states:
        st.pd_iterations(steps[:1])
        with pytest.raises(RuntimeError):
            st.certificate()
    assert rel(got.result(), ref.result()) < 1e-10 and rel(ref.result(), ref.X) == 0


@pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)
def test_retarget_goes_on_from_the_iterate_with_the_dual_in_the_new_ball(mixed, backend, device):
    # the whiteness guard's warm start: new λ and ν, the same X, y2 scaled into the ν-ball, X̄
    # restarted at X; against the oracle step by step, and the oracle against its definition
    _skip_no_fp64(backend, device, np.float64)
    V, F = mixed
    topo = build_topology(F, len(V))
    noisy = V + 0.05 * np.random.default_rng(5).standard_normal(V.shape)
    kw = dict(lam=30.0, nu=3.0, w1=1.0, group="vertex", odd_weight=1.0)
    be = warpframe.backends.get(backend)
    got = be.solver(be.mesh(topo, device=device, dtype=np.float64), noisy, **kw)
    ref = warpframe.backends.get("numpy").solver(FrameOps(topo), noisy, **kw)
    steps = pd_steps(0.02, 1.2, 30.0, 4)
    for st in (got, ref):
        st.pd_iterations(steps)
    X, y2 = ref.result(), ref.dual()[1]
    for st in (got, ref):
        st.retarget(lam=60.0, nu=2.0)
    fresh = warpframe.backends.get("numpy").solver(FrameOps(topo), noisy, **{**kw, "lam": 60.0, "nu": 2.0})
    fresh.X, fresh.y2 = X, y2 * (2.0 / 3.0)
    assert np.max(np.linalg.norm(fresh.y2, axis=(1, 2))) <= 2.0 * (1 + 1e-12)  # feasible in the new ball
    steps = pd_steps(0.01, 1.2, 60.0, 3)
    for st in (got, ref, fresh):
        st.pd_iterations(steps)
    assert rel(ref.result(), fresh.result()) < 1e-14 and rel(ref.dual()[1], fresh.dual()[1]) < 1e-14
    assert rel(got.result(), ref.result()) < 1e-10 and rel(got.dual()[1], ref.dual()[1]) < 1e-10
    (g, e), (g_ref, e_ref) = got.gap(), ref.gap()
    assert e == pytest.approx(e_ref, rel=1e-10) and g == pytest.approx(g_ref, rel=1e-8)
    assert e == pytest.approx(energy_terms(got.result(), noisy, topo, lam=60.0, nu=2.0, fidelity="l1+l2",
                                           group="vertex", odd_weight=1.0)["total"], rel=1e-10)


@pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)
@pytest.mark.parametrize("fidelity, group, odd", [("l1+l2", "coordinate", 0.0), ("l1", "vertex", 1.0),
                                                  ("l2", "none", 0.4)])
def test_energy_on_the_device_matches_the_model(mixed, backend, device, fidelity, group, odd):
    # the initial energy E(S̃) that the solver now takes from the backend, and E(X) after steps,
    # against the model's energy_terms on the host (also for "l1", where λ = 0)
    _skip_no_fp64(backend, device, np.float64)
    V, F = mixed
    topo = build_topology(F, len(V))
    noisy = V + 0.05 * np.random.default_rng(4).standard_normal(V.shape)
    w1, lam = fidelity_weights(fidelity, 30.0)
    be = warpframe.backends.get(backend)
    st = be.solver(be.mesh(topo, device=device, dtype=np.float64), noisy, lam=lam, nu=3.0, w1=w1, group=group,
                   odd_weight=odd)
    model = dict(lam=30.0, nu=3.0, fidelity=fidelity, group=group, odd_weight=odd)
    assert st.energy() == pytest.approx(energy_terms(noisy, noisy, topo, **model)["total"], rel=1e-12)
    st.apg(1.0, 0.01, 4)
    X = st.result()
    assert rel(X, noisy) > 1e-4
    assert st.energy() == pytest.approx(energy_terms(X, noisy, topo, **model)["total"], rel=1e-10)


@pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)
def test_gap_after_alm_steps_matches_oracle(noisy_sphere, backend, device):
    # after ALM steps the gap gathers the columns of y2 that dual_step wrote
    _skip_no_fp64(backend, device, np.float64)
    V, F, noisy = noisy_sphere
    topo = build_topology(F, len(V))
    kw = dict(lam=11.0, nu=2.0, w1=1.0, group="coordinate", odd_weight=1.0)
    out = []
    for b, dv in ((backend, device), ("numpy", None)):
        be = warpframe.backends.get(b)
        st = be.solver(be.mesh(topo, device=dv, dtype=np.float64), noisy, **kw)
        for sigma in (1.0, 1.5, 2.25):
            st.apg(sigma, 1.0 / (sigma * 2.3 + 11.0), 5)
            st.dual_update(sigma)
        out.append(st.gap())
        if b != "numpy":  # after APG steps the columns are those of the inner iterate, not of y2
            st.apg(1.0, 0.05, 1)
            with pytest.raises(RuntimeError, match="columns of the current y2"):
                st.gap()
    assert out[0] == pytest.approx(out[1], rel=1e-9)


# --------------------------------------------------------------------------- neighbour-table layouts


def _decode_hybrid(offsets, table):
    """Each vertex's row read back from a "hyb" table the way frame.cl's row_of/entry_at do."""
    def slot(v, j):
        return ((v // ELL_SLICE) * ELL_K + j) * ELL_SLICE + v % ELL_SLICE

    rows = []
    for v in range(len(offsets) - 1):
        deg = offsets[v + 1] - offsets[v]
        row = -table[slot(v, ELL_K - 1)] - ELL_K if deg > ELL_K else 0
        rows.append([table[slot(v, j) if row == 0 or j < ELL_K - 1 else row + j] for j in range(deg)])
    return rows


def test_hybrid_table_holds_every_csr_row_in_order():
    V, F = high_valence_mesh()
    topo = build_topology(F, len(V))
    offsets, nbrs, rcode = neighbour_tables(topo, "hyb")
    assert np.array_equal(offsets, topo.offsets)
    csr_codes = reverse_codes(topo)
    rows = [list(topo.neighbors[a:b]) for a, b in zip(topo.offsets[:-1], topo.offsets[1:])]
    assert _decode_hybrid(offsets, nbrs) == rows
    assert _decode_hybrid(offsets, rcode) == [list(csr_codes[a:b]) for a, b in zip(topo.offsets[:-1], topo.offsets[1:])]
    heavy = np.count_nonzero(topo.valence > ELL_K)
    slots = -(-len(V) // ELL_SLICE) * ELL_SLICE * ELL_K
    # padded to whole slices of ELL_K slots; the spill holds only what the heavy rows do not keep
    assert heavy == 3 and len(nbrs) == slots + int(np.sum(topo.valence[topo.valence > ELL_K] - (ELL_K - 1)))


@parametrize_backends
def test_layouts_give_the_oracle_and_identical_iterates(backend, device):
    # both layouts on a mesh with rows longer than the table (the spill): the operators match the
    # oracle, and the solver's iterates agree bit for bit (the same entries in the same order)
    _skip_no_fp64(backend, device, np.float64)
    V, F = high_valence_mesh()
    topo = build_topology(F, len(V))
    ops = FrameOps(topo)
    be = warpframe.backends.get(backend)
    rng = np.random.default_rng(8)
    x, a = rng.standard_normal((len(V), 3)), rng.standard_normal((len(V), 7, 3))
    noisy = V + 0.05 * rng.standard_normal(V.shape)
    kw = dict(lam=30.0, nu=3.0, w1=1.0, group="coordinate", odd_weight=1.0)
    out = {}
    for layout in LAYOUTS:
        mesh = be.mesh(topo, device=device, dtype=np.float64, layout=layout)
        assert mesh.dev.layout == layout
        assert rel(mesh.analysis(x), ops.analysis(x)) < RTOL[np.float64]
        assert rel(mesh.adjoint(a), ops.adjoint(a)) < RTOL[np.float64]
        st = be.solver(mesh, noisy, **kw)
        st.apg(1.0, 0.05, 4)
        st.dual_update(1.0)
        st.pd_iterations(pd_steps(0.02, 1.2, 30.0, 3))
        out[layout] = (st.result(), st.dual()[1], mesh.op_norm_sq(5))
    assert rel(out["csr"][0], noisy) > 1e-4
    for got, ref in zip(out["hyb"], out["csr"]):
        assert np.array_equal(got, ref)


@parametrize_backends
def test_unknown_layout_is_refused(backend, device):
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="layout 'ell'"):
        warpframe.backends.get(backend).mesh(build_topology(F, len(V)), device=device, layout="ell")


# --------------------------------------------------------------------------- the operator norm


def test_largest_eigenvalue_is_the_exact_one_after_n_steps_and_a_lower_bound_before():
    rng = np.random.default_rng(2)
    Q, _ = np.linalg.qr(rng.standard_normal((12, 12)))
    A = Q @ np.diag(np.r_[np.linspace(0.0, 1.0, 11), 3.0]) @ Q.T
    x0 = rng.standard_normal((12, 3))
    assert largest_eigenvalue(lambda x: A @ x, x0, 12) == pytest.approx(3.0, rel=1e-10)
    early = [largest_eigenvalue(lambda x: A @ x, x0, k) for k in (1, 2, 4)]
    assert all(e <= 3.0 + 1e-12 for e in early) and early == sorted(early)
    assert largest_eigenvalue(lambda x: 0 * x, x0, 5) == 0.0  # a closed Krylov space goes on as 0


@parametrize_backends
@pytest.mark.parametrize("dtype", DTYPES)
def test_device_lanczos_is_the_host_recurrence(mixed, backend, device, dtype):
    """The operator norm's Lanczos with every vector on the device gives the host recurrence's
    Ritz value from the same starts (in the device's vertex order), after any number of steps."""
    _skip_no_fp64(backend, device, dtype)
    V, F = mixed
    topo = build_topology(F, len(V))
    ops = FrameOps(topo)
    mesh = warpframe.backends.get(backend).mesh(topo, device=device, dtype=dtype)
    x0 = mesh.to_caller_order(np.random.default_rng(0).standard_normal((len(V), 3)))
    for steps in (1, 4, 15):
        host = largest_eigenvalue(lambda x: ops.high_adjoint(ops.high(x)), x0, steps)
        assert mesh.op_norm_sq(steps, 0) == pytest.approx(host, rel=1e-6 if dtype == np.float32 else 1e-12)


@pytest.mark.parametrize("backend, device", BACKENDS + [("numpy", None)], ids=IDS + ["numpy"])
def test_operator_norm_estimate_is_within_one_percent_below_the_dense_norm(backend, device):
    # the solver's 15 Lanczos steps on a mesh with boundary, fans and irregular vertices, against
    # the largest eigenvalue of the dense W_highᵀ W_high
    _skip_no_fp64(backend, device, np.float64)
    V, F = high_valence_mesh()
    topo = build_topology(F, len(V))
    ops = FrameOps(topo)
    dense = ops.high_adjoint(ops.high(np.eye(len(V))))
    exact = np.linalg.eigvalsh((dense + dense.T) / 2)[-1]
    be = warpframe.backends.get(backend)
    est = be.solver(be.mesh(topo, device=device, dtype=np.float64), V, lam=1.0, nu=1.0, w1=1.0, group="coordinate",
                    odd_weight=1.0).op_norm_sq(LANCZOS_STEPS, 0)
    assert exact * 0.99 <= est <= exact * (1 + 1e-9)


@pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_refine_stages_on_the_device_match_the_host_oracle(backend, device, layout, dtype):
    # vertex normals, polish and normal displacement as kernels, against warpframe.refine on the
    # same solved positions: rims, a non-manifold vertex, an isolated one and rows longer than
    # the padded table's slots; the solver state stays as it was
    _skip_no_fp64(backend, device, dtype)
    V, F = high_valence_mesh()
    topo = build_topology(F, len(V))
    noisy = V + 0.05 * np.random.default_rng(7).standard_normal(V.shape)
    be = warpframe.backends.get(backend)
    st = be.solver(be.mesh(topo, device=device, dtype=dtype, layout=layout), noisy, lam=30.0, nu=3.0, w1=1.0,
                   group="vertex", odd_weight=0.0)
    st.pd_iterations(pd_steps(0.02, 1.2, 30.0, 6))
    solved = st.result()
    assert rel(solved, noisy) > 1e-4
    tol = {np.float32: 2e-4, np.float64: 1e-10}[dtype]  # float32: of the positions, up to 20 from the origin
    alone = topo.valence == 0  # the isolated vertex: no stage moves it
    assert np.count_nonzero(alone) == 1
    for stages in (dict(polish=8, sharpness=8.0, displacement="normal", pin_boundary=False),
                   dict(polish=3, sharpness=0.0, displacement="free", pin_boundary=True),
                   dict(polish=2, sharpness=3.0, displacement="free", pin_boundary=False),
                   dict(polish=0, sharpness=8.0, displacement="normal", pin_boundary=True)):
        want = refine(noisy, solved, topo, **stages)
        got = noisy + st.refined(**stages, lam=TAUBIN_LAMBDA, mu=TAUBIN_MU)
        assert rel(want, solved) > 1e-4, stages  # the stages do move the vertices
        assert rel(got - solved, want - solved) < tol, stages
        assert np.array_equal(got[alone], noisy[alone]) and np.array_equal(want[alone], noisy[alone])
    assert np.array_equal(st.result(), solved)


@pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_normal_filtering_on_the_device_matches_the_host_oracle(backend, device, layout, dtype):
    # bilateral normal filtering and the vertex update as kernels, in the solver's frame, against
    # warpframe.refine.filter_normals in float64: rims (held), a non-manifold vertex, an isolated
    # one, fans of valence 9 and 20, a fin on an edge (three faces) and a duplicated face, a lone
    # triangle (a component without edge pairs), and a second copy of the mesh 1000 times as
    # large and far off, whose spatial σ is in its own unit; the faces in the device's order
    _skip_no_fp64(backend, device, dtype)
    V, F = high_valence_mesh()
    fin = np.array([[F[0, 0], F[0, 1], len(V)]])
    V = np.concatenate([V, V[F[0, 2]][None] + [0.0, 0.0, 0.5], [[30.0, 0, 0], [31, 0, 0], [30, 1, 0]]])
    F = np.concatenate([F, fin, F[:1], [[len(V) - 3, len(V) - 2, len(V) - 1]]])
    V = np.concatenate([V, 1000.0 * V + 5e4])
    F = np.concatenate([F, F + len(V) // 2])
    topo = build_topology(F, len(V))
    size = np.where(np.arange(len(V)) < len(V) // 2, 1.0, 1000.0)[:, None]
    noisy = V + 0.05 * size * np.random.default_rng(3).standard_normal(V.shape)
    centre, scale = component_normalization(noisy, topo)
    be = warpframe.backends.get(backend)
    mesh = be.mesh(topo, device=device, dtype=dtype, layout=layout)
    assert mesh.filter_normals(noisy, 0, sweeps=NORMAL_FILTER_SWEEPS, sigma_s=1.0, sigma_r=0.35).max() == 0
    assert mesh._face_pairs is None  # no iteration: no tables built
    tol = {np.float32: 2e-4, np.float64: 1e-10}[dtype]
    rim = face_adjacency(topo)[1]
    assert np.count_nonzero(rim) > 10 and np.count_nonzero(topo.valence == 0) == 2
    for k in (1, 2):
        want = filter_normals(noisy, topo, k)
        got = noisy + scale * mesh.filter_normals(normalize(noisy, centre, scale), k, sweeps=NORMAL_FILTER_SWEEPS,
                                                  sigma_s=NORMAL_FILTER_SIGMA_S, sigma_r=NORMAL_FILTER_SIGMA_R)
        for half in (slice(0, len(V) // 2), slice(len(V) // 2, None)):  # each copy against its own motion
            assert np.abs(want[half] - noisy[half]).max() > 0.02 * size[half].max()  # it moves
            assert rel(got[half] - noisy[half], want[half] - noisy[half]) < tol, (k, half)
        still = rim | (topo.valence == 0)
        assert np.array_equal(got[still], noisy[still]) and np.array_equal(want[still], noisy[still])


@pytest.mark.parametrize("backend, device", BACKENDS, ids=IDS)
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("dtype", DTYPES)
def test_whiteness_terms_on_the_device_match_the_host_oracle(backend, device, layout, dtype):
    # the whiteness guard's residual correlation as kernels, in the solver's frame, against
    # warpframe.estimate.residual_correlation in float64: fans of valence 9 and 20, rims, an
    # isolated vertex, and a copy 1000 times as large whose heights count in its own unit; white,
    # rough and smooth removed parts (about 0, negative and positive), and nothing removed (0)
    _skip_no_fp64(backend, device, dtype)
    from warpframe.estimate import residual_correlation
    from warpframe.refine import taubin

    V, F = high_valence_mesh()
    V = np.concatenate([V, 1000.0 * V + 5e4])
    F = np.concatenate([F, F + len(V) // 2])
    topo = build_topology(F, len(V))
    size = np.where(np.arange(len(V)) < len(V) // 2, 1.0, 1000.0)[:, None]
    white = 0.05 * size * np.random.default_rng(3).standard_normal(V.shape)
    frame = component_normalization(V + white, topo)
    mesh = warpframe.backends.get(backend).mesh(topo, device=device, dtype=dtype, layout=layout)
    tol = {np.float32: 1e-5, np.float64: 1e-12}[dtype]
    got = {}
    for name, removed in (("white", white), ("rough", white - taubin(white, topo, 1, mu=0.0)),
                          ("smooth", taubin(white, topo, 10, mu=0.0))):
        noisy = V + removed
        want = residual_correlation(noisy, V, topo, frame=frame)
        got[name] = mesh.residual_correlation(normalize(noisy, *frame), normalize(V, *frame))
        assert got[name] == pytest.approx(want, abs=tol), name
    assert got["rough"] < -0.1 < got["white"] < 0.1 < got["smooth"]
    assert mesh.residual_correlation(normalize(V, *frame), normalize(V, *frame)) == 0.0


@pytest.mark.parametrize("backend, device", [("numpy", None), *fast_backends()])
def test_the_guard_reads_the_residual_correlation_of_the_result_it_judges(backend, device):
    # without the normal filtering (which comes after the guard) the kept result is the one judged
    from warpframe.estimate import residual_correlation

    # a sphere and a part 1000 times its size, each in its own unit: the frame does not cancel
    (V1, F1), (V2, F2) = icosphere(3), cad_part(6)
    X1 = wf.add_mixed_noise(V1, F1, impulse_ratio=0.0, sigma=0.2, amplitude=0.0, seed=1)[0]
    X2 = wf.add_mixed_noise(V2, F2, impulse_ratio=0.0, sigma=0.1, amplitude=0.0, seed=2)[0]
    X, F = np.vstack([X1, 1000.0 * X2 + 5000.0]), np.vstack([F1, F2 + len(V1)])
    res = wf.denoise(X, F, backend=backend, device=device, normal_filter=0)
    topo = build_topology(F, len(X))
    want = residual_correlation(X, res.vertices, topo)
    one_unit = (np.zeros((len(X), 1)), np.ones((len(X), 1)))
    assert abs(residual_correlation(X, res.vertices, topo, frame=one_unit) - want) > 1e-2  # the frame matters
    assert res.residual_correlation == pytest.approx(want, abs=0 if backend == "numpy" else 1e-5)


@pytest.mark.parametrize("backend, device", [("numpy", None), *fast_backends()])
def test_pin_boundary_holds_every_vertex_of_an_open_edge_non_manifold_ones_included(backend, device):
    # a grid with a fin on an interior edge (its ends become non-manifold, on the fin's open
    # edges) and a lone triangle hung on an interior vertex (a bow-tie: non-manifold, on the
    # triangle's open edges), under outliers (the normal filtering runs too)
    from warpframe.meshes import tri_grid
    from warpframe.topology import NONMANIFOLD

    V, F = tri_grid(20, 20)
    a, b = F[200, 0], F[200, 1]
    v = F[300, 0]
    extra = np.array([V[[a, b]].mean(axis=0) + [0.0, 0.0, 0.05], V[v] + [0.05, 0.0, 0.05], V[v] + [0.0, 0.05, 0.05]])
    n = len(V)
    V, F = np.vstack([V, extra]), np.vstack([F, [[a, b, n], [v, n + 1, n + 2]]])
    topo = build_topology(F, len(V))
    rim = topo.open_rim()
    assert set(np.flatnonzero(topo.kind == NONMANIFOLD)) >= {a, b, v} and rim[[a, b, v]].all()
    X = wf.add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=0)[0]
    res = wf.denoise(X, F, backend=backend, device=device, pin_boundary=True, normal_filter=2)
    assert np.array_equal(res.vertices[rim], X[rim]) and not np.allclose(res.vertices[~rim], X[~rim])
    assert res.surface()["max_boundary_displacement"] == 0.0
    free = wf.denoise(X, F, backend=backend, device=device, normal_filter=2)
    assert np.abs(free.vertices[[a, b, v]] - X[[a, b, v]]).max() > 0  # the fin and the bow-tie move unpinned


@pytest.mark.parametrize("backend, device", [("numpy", None), *fast_backends()])
def test_vertex_normals_of_faces_that_cancel_are_zero_and_the_backends_agree(backend, device):
    # a double-sided mesh (every face and its reversed copy): no vertex has a normal, so moving
    # along the normals keeps the solve's result; then one vertex whose faces alone are doubled.
    # The sums of rounding had a direction of noise, and each backend moved that vertex its own way.
    from warpframe.metrics import vertex_normals

    V, F = icosphere(2)
    X = wf.add_mixed_noise(V, F, impulse_ratio=0.0, sigma=0.2, amplitude=0.0, seed=3)[0]
    both = np.vstack([F, F[:, ::-1]])
    assert not vertex_normals(X, both).any()
    kw = dict(backend=backend, device=device, auto=False, lam=100.0, nu=6.0, polish=0, normal_filter=0)
    along = wf.denoise(X, both, displacement="normal", **kw).vertices
    free = wf.denoise(X, both, displacement="free", **kw).vertices
    np.testing.assert_allclose(along, free, rtol=0, atol=1e-12 if backend == "numpy" else 1e-7)  # float32's rounding
    v = F[0, 0]
    doubled = np.vstack([F, F[np.any(F == v, axis=1)][:, ::-1]])
    assert not vertex_normals(X, doubled)[v].any() and vertex_normals(X, doubled)[F[0, 1]].any()
    got = wf.denoise(X, doubled, **{**kw, "polish": 4}).vertices
    want = wf.denoise(X, doubled, **{**kw, "polish": 4, "backend": "numpy", "device": None}).vertices
    assert np.abs(got - want).max() < 1e-4 * np.ptp(X)
