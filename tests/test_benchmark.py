"""The throughput benchmark's measurements, through the public backend interface, on a small
mesh: what it records must be consistent with itself and with the solver it measures."""

import json

import numpy as np
import pytest

from warpframe import benchmark as bm
from warpframe.meshes import torus
from warpframe.topology import build_topology


@pytest.fixture(scope="module")
def small():
    V, F = torus(30, 20)
    return V, F, build_topology(F, len(V))


@pytest.mark.parametrize("backend, device", bm.available_backends())
def test_measure_backend_records_a_consistent_throughput(small, backend, device):
    V, F, topo = small
    rec = bm.measure_backend(backend, device, "torus", topo, V, dtype=np.float32, repeats=2, full_iters=20)
    for key in ("apg_iter_ms", "pd_iter_ms", "analysis_ms", "adjoint_ms", "denoise_fixed_s"):
        assert np.isfinite(rec[key]) and rec[key] > 0, key
    itemsize = 8 if backend == "numpy" else 4
    assert rec["bytes_per_vertex_iter"] == bm.bytes_per_vertex_iteration(itemsize) == 96 * itemsize + 84
    # GB/s and vertex-iterations per second are the same measurement in two units
    assert rec["apg_gbps"] == pytest.approx(rec["bytes_per_vertex_iter"] * rec["vertex_iters_per_s"] / 1e9)
    assert rec["pd_bytes_per_vertex_iter"] == bm.bytes_per_vertex_pd_iteration(itemsize) == 108 * itemsize + 84
    assert rec["pd_gbps"] == pytest.approx(rec["pd_bytes_per_vertex_iter"] * len(V) / rec["pd_iter_ms"] * 1e-6)
    assert rec["n"] == len(V) and rec["denoise_fixed_iters"] == 20
    if backend != "numpy":
        # the state holds at least S̃, X, Ȳ, y1 (3 lanes each), y2 (6) and the columns (7)
        assert rec["device_bytes_per_vertex"] >= (4 * 1 + 6 + 7) * 3 * itemsize


def test_bench_state_solves_the_benchmark_model(small):
    # the state the benchmark times is a real solver state: its iterations lower the energy
    V, F, topo = small
    noisy = V + 0.01 * np.random.default_rng(0).standard_normal(V.shape)
    st = bm.bench_state("warp", topo, noisy, np.float64, "cpu")
    _, e0 = st.dual_update(1.0)
    for sigma in (1.0, 1.5, 2.25, 3.4):
        st.apg(sigma, 1.0 / (sigma * (1 + 1.2) + bm.BENCH_MODEL["lam"]), 10)
        _, e = st.dual_update(sigma)
    assert e < e0


def test_ordering_and_reports(small, tmp_path):
    V, F, topo = small
    rows = bm.ordering("warp", "cpu", np.float32, V, F, 2)
    assert len(rows) == 3 and all(v > 0 for v in rows.values())
    rec = bm.measure_backend("warp", "cpu", "torus_0k", topo, V, dtype=np.float32, repeats=2, full_iters=0)
    result = {"machine": bm.machine(), "quick": True, "records": [rec], "triad_gbps": {"numpy_1_thread": 10.0},
              "ordering": {"warp/cpu": rows}, "ordering_n": len(V),
              "compile": {"warp_cpu": {"first_compile_s": 1.0, "cached_load_s": 0.1}},
              "schedules": [{"mesh": "m", "n": 1, "model": "defaults", "schedule": "fast",
                             "apg_iterations_to_1e-3": 10, "final_gap": 1e-4}],
              "topology_s": {"torus_0k": {"n": len(V), "seconds": 0.01}}, "peak_rss_mb": 1.0}
    bm.write_reports(result, tmp_path)
    md = (tmp_path / "throughput_quick.md").read_text()
    assert f"| torus_0k | {len(V)} | warp/cpu | {rec['apg_iter_ms']:.2f} |" in md
    assert json.loads((tmp_path / "throughput_quick.json").read_text())["records"][0]["n"] == len(V)
    assert (tmp_path / "throughput_quick.png").stat().st_size > 0
