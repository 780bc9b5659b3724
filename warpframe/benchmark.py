"""Throughput benchmark: every backend side by side, baselines measured in the same run.

``python bench/throughput.py [--quick]`` or ``warpframe bench [--quick]``. For each backend and
mesh size it measures the analysis, the adjoint, one APG iteration and a full denoise with a
fixed iteration count (medians over repeats), converts the APG time into effective GB/s with the
bytes-moved model below and compares it with a STREAM-style triad measured in the same process
(one thread with NumPy; all threads with an OpenCL kernel; a device copy on CUDA). It also
records memory, kernel compile/load times, random against locality-ordered numbering, and the
number of APG iterations each σ schedule needs to reach an energy gap of 1e-3.

Bytes-moved model per vertex and APG iteration (one lane of 3 values, element size s):
prox reads Ȳ (3s), Ht = W_high S̃ (18s), y2 (18s), writes the 7 adjoint columns (21s) and reads
offsets, 6 neighbour indices and the regular flag (32 B); the fused step reads its share of the
columns (21s), y1, Ȳ, X (9s), writes Ȳ, X (6s) and reads offsets, neighbours and reverse codes
(52 B). Neighbour values are assumed to come from cache (vertices are locality-ordered), so
this is the compulsory traffic: 96·s + 84 bytes. (Before the device iterated on the displacement
from S̃, docs/design.md §6, prox read no Ht and the step read S̃: 81·s + 84.)

The same model per vertex and iteration of the default primal-dual solver (docs/design.md §3b):
``pd_dual`` reads X̄ (3s), Ht (18s) and y2 (18s), writes y2 (18s) and the 7 columns (21s) and
reads offsets, 6 neighbour indices and the regular flag (32 B); ``pd_primal`` reads its share of
the columns (21s) and X (3s), writes X and X̄ (6s) and reads offsets, neighbours and reverse
codes (52 B): 108·s + 84 bytes.
"""

from __future__ import annotations

import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from . import backends
from .meshes import icosphere, subdivide, torus
from .options import PAPER, SCHEDULES, SURFACE, Options, Schedule, fidelity_weights
from .solver import Denoiser, pd_steps
from .topology import build_topology


def bytes_per_vertex_iteration(itemsize: int) -> int:
    return 96 * itemsize + 84


def bytes_per_vertex_pd_iteration(itemsize: int) -> int:
    return 108 * itemsize + 84


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return float("nan")


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def machine() -> dict:
    info = {"python": platform.python_version(), "machine": platform.machine(), "cores": os.cpu_count(), "gpu": "none"}
    try:
        fields = dict(line.split(":", 1) for line in Path("/proc/cpuinfo").read_text().splitlines() if ":" in line)
        fields = {k.strip(): v.strip() for k, v in fields.items()}
        if "model name" in fields:  # the family tells CPU generations of one name apart (AMD 26: Zen 5)
            info["cpu"] = fields["model name"] + (f" (family {fields['cpu family']})" if "cpu family" in fields else "")
    except OSError:
        pass
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=10)
        if out.returncode == 0 and out.stdout.strip():
            info["gpu"] = out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return info


# --------------------------------------------------------------------------- bandwidth baselines


def triad_numpy(n: int = 20_000_000, repeats: int = 5) -> float:
    """One-thread STREAM triad a = b + s·c in NumPy (float64), GB/s."""
    b = np.random.default_rng(0).random(n)
    c = np.random.default_rng(1).random(n)
    a = np.empty_like(b)

    def run():
        np.multiply(c, 3.0, out=a)
        np.add(a, b, out=a)

    run()
    t = _median_time(run, repeats)
    # multiply: read c, write a; add: read a, b, write a -> 5 passes over n doubles
    return 5 * 8 * n / t / 1e9


def triad_opencl(n: int = 20_000_000, repeats: int = 5) -> float | None:
    """All-thread STREAM triad as an OpenCL kernel on the default OpenCL device, GB/s."""
    from .backends import opencl as ob

    if not ob.available():
        return None
    import pyopencl as cl

    ctx, queue, _ = ob.context(None)
    prg = cl.Program(ctx, "__kernel void triad(__global float *a, __global const float *b, "
                          "__global const float *c, float s) { int i = get_global_id(0); a[i] = b[i] + s * c[i]; }").build()
    mf = cl.mem_flags
    hb = np.random.default_rng(0).random(n).astype(np.float32)
    B = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=hb)
    C = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=hb)
    A = cl.Buffer(ctx, mf.WRITE_ONLY, size=hb.nbytes)
    k = cl.Kernel(prg, "triad")
    k.set_args(A, B, C, np.float32(3.0))

    def run():
        cl.enqueue_nd_range_kernel(queue, k, (n,), None)
        queue.finish()

    run()
    return 3 * 4 * n / _median_time(run, repeats) / 1e9


def copy_bandwidth_warp(device: str, n: int = 50_000_000, repeats: int = 5) -> float:
    """Device-to-device copy bandwidth (read + write), GB/s."""
    import warp as wp

    a = wp.zeros(n, dtype=wp.float32, device=device)
    b = wp.zeros(n, dtype=wp.float32, device=device)

    def run():
        wp.copy(b, a)
        wp.synchronize_device(device)

    run()
    return 2 * 4 * n / _median_time(run, repeats) / 1e9


# --------------------------------------------------------------------------- meshes


def bench_meshes(quick: bool, meshes_dir: Path | None):
    """[(name, V, F)]: periodic-lattice tori of exact sizes, icospheres, and subdivided real models."""
    out = []
    sizes = [(100, 100), (400, 250)] if quick else [(100, 100), (400, 250), (1250, 800), (2500, 1600)]
    for nu, nv in sizes:
        V, F = torus(nu, nv)
        out.append((f"torus_{len(V) // 1000}k", V, F))
    if not quick:
        V, F = icosphere(8)
        out.append(("icosphere_655k", V, F))
        if meshes_dir is not None and (meshes_dir / "clean/armadillo_43k.ply").exists():
            import trimesh

            m = trimesh.load(meshes_dir / "clean/armadillo_43k.ply", process=False, force="mesh")
            V2, F2 = subdivide(m.vertices, m.faces, 2)
            out.append((f"armadillo_x16_{len(V2) // 1000}k", V2, F2))
    return out


# --------------------------------------------------------------------------- measurements


#: The model every throughput measurement runs: the surface defaults (its cost does not depend
#: on the values of λ, ν and ω).
BENCH_MODEL = {**SURFACE.keywords(), "fidelity": "l1+l2", "group": "coordinate"}


def bench_state(backend, topo, S, dtype, device=None, reorder=True):
    """A solver state through the public backend interface."""
    be = backends.get(backend)
    mesh = be.mesh(topo, device=device, dtype=dtype, reorder=reorder)
    w1, lam = fidelity_weights(BENCH_MODEL["fidelity"], BENCH_MODEL["lam"])
    return be.solver(mesh, S, lam=lam, nu=BENCH_MODEL["nu"], w1=w1, group=BENCH_MODEL["group"],
                     odd_weight=BENCH_MODEL["odd_weight"])


def _timed(fn, st):
    """``fn`` followed by a device synchronisation, so that the clock sees all of its work."""
    def run():
        fn()
        st.synchronize()

    return run


def measure_backend(backend, device, name, topo, V, *, dtype, repeats, full_iters):
    """Times of one backend on one mesh; all device work synchronised before the clock stops."""
    n = topo.n_vertices
    rss0 = rss_mb()
    t = time.perf_counter()
    st = bench_state(backend, topo, V, dtype, device)
    setup = time.perf_counter() - t
    rec = {"backend": backend, "device": str(device or "cpu"), "mesh": name, "n": n, "dtype": np.dtype(dtype).name,
           "setup_s": setup}
    inner = 2 if backend == "numpy" and n > 200_000 else 10
    _timed(lambda: st.apg(1.0, 0.2, 2), st)()
    rec["apg_iter_ms"] = 1e3 * _median_time(_timed(lambda: st.apg(1.0, 0.2, inner), st), repeats) / inner
    steps = pd_steps(1e-3, 1.5, BENCH_MODEL["lam"], inner)  # σ₀τ₀ · 1.5 = 1: stable whatever ‖W_high‖² ≤ 1.5
    _timed(lambda: st.pd_iterations(steps), st)()
    rec["pd_iter_ms"] = 1e3 * _median_time(_timed(lambda: st.pd_iterations(steps), st), repeats) / inner
    for key, fn in (("analysis_ms", st.high_pass), ("adjoint_ms", st.high_pass_adjoint)):
        fn()
        rec[key] = 1e3 * _median_time(_timed(fn, st), repeats)
    itemsize = 8 if backend == "numpy" else np.dtype(dtype).itemsize
    bpv = bytes_per_vertex_iteration(itemsize)
    rec["bytes_per_vertex_iter"] = bpv
    rec["apg_gbps"] = bpv * n / (rec["apg_iter_ms"] / 1e3) / 1e9
    rec["vertex_iters_per_s"] = n / (rec["apg_iter_ms"] / 1e3)
    rec["pd_bytes_per_vertex_iter"] = bytes_per_vertex_pd_iteration(itemsize)
    rec["pd_gbps"] = rec["pd_bytes_per_vertex_iter"] * n / (rec["pd_iter_ms"] / 1e3) / 1e9
    rec["host_rss_delta_mb"] = rss_mb() - rss0
    if backend != "numpy":
        rec["device_bytes_per_vertex"] = st.device_bytes() / n
    if full_iters and not (backend == "numpy" and n > 200_000):
        sched = Schedule("bench", sigma0=1.0, growth=1.5, step=0.0, inner_iters=10, sigma_max=200.0)
        opts = Options(**BENCH_MODEL, backend=backend, device=device, dtype=dtype, tol=1e-30,
                       max_outer=full_iters // 10, schedule=sched, normalize=False)
        t = time.perf_counter()
        res = Denoiser(topo, options=opts).denoise_field(V)  # one-shot: tables, power iteration and solve
        rec["denoise_fixed_s"] = time.perf_counter() - t
        rec["denoise_fixed_iters"] = res.inner_iterations
    return rec


def compile_times() -> dict:
    """First-compile and cached-load time of each kernel module, in fresh subprocesses."""
    import tempfile

    out = {}
    code_warp = ("import time, numpy as np; t=time.perf_counter();"
                 "from warpframe.backends import warp as wb; wb.open_device('cpu', np.float32).load();"
                 "print(time.perf_counter()-t)")
    code_cl = ("import time, numpy as np; from warpframe.backends import opencl as ob; ob.context(None);"
               "t=time.perf_counter(); [ob.open_device(None, dt) for dt in (np.float32, np.float64)];"
               "print(time.perf_counter()-t)")
    with tempfile.TemporaryDirectory() as d:
        for key, code, var in [("warp_cpu", code_warp, "WARP_CACHE_PATH"), ("opencl", code_cl, "POCL_CACHE_DIR")]:
            env = dict(os.environ, **{var: os.path.join(d, key)})
            times = []
            for _ in range(2):
                p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600, cwd=d)
                try:
                    times.append(float(p.stdout.strip().splitlines()[-1]))
                except (ValueError, IndexError):
                    times.append(float("nan"))
            out[key] = {"first_compile_s": times[0], "cached_load_s": times[1]}
    return out


def ordering(backend, device, dtype, V, F, repeats):
    """APG iteration time: as generated, randomly permuted (renumbered by RCM), and permuted without renumbering."""
    n = len(V)
    perm = np.random.default_rng(0).permutation(n)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(n)
    rows = {}
    for label, VV, FF, reorder in [("generated order", V, F, False), ("random order, RCM renumbering (default)", V[perm], inv[F], True),
                                   ("random order, no renumbering", V[perm], inv[F], False)]:
        topo = build_topology(FF, n)
        st = bench_state(backend, topo, VV, dtype, device, reorder=reorder)
        _timed(lambda: st.apg(1.0, 0.2, 2), st)()
        rows[label] = 1e3 * _median_time(_timed(lambda: st.apg(1.0, 0.2, 10), st), repeats) / 10
    return rows


#: The models whose schedules are measured: the paper's and the surface defaults (see
#: :mod:`warpframe.options`); the refine stages do not touch the solve.
SCHEDULE_MODELS = {"paper model": PAPER.keywords(), "defaults": SURFACE.keywords()}


def schedule_efficiency(meshes_dir: Path | None, quick: bool, schedules=None) -> list[dict]:
    """APG iterations that each σ schedule needs to reach a relative energy gap of 1e-3, for each
    model of :data:`SCHEDULE_MODELS`; ``schedules`` maps names to :class:`Schedule` (default: the
    package's "fast" and "paper")."""
    import trimesh

    from . import add_mixed_noise
    from .model import component_normalization, normalize

    schedules = schedules or {"fast": SCHEDULES["fast"], "paper": SCHEDULES["paper"]}
    cases = []
    if meshes_dir is not None:
        for rel in (["pairs/fandisk/original.ply"] if quick else ["pairs/fandisk/original.ply", "pairs/bunny/original.ply"]):
            if (meshes_dir / rel).exists():
                m = trimesh.load(meshes_dir / rel, process=False, force="mesh")
                cases.append((rel, np.asarray(m.vertices), np.asarray(m.faces)))
    if not cases:
        V, F = icosphere(5)
        cases.append(("icosphere_10k", V, F))
    out = []
    common = {"fidelity": "l1+l2", "group": "coordinate", "backend": "warp", "device": "cpu", "dtype": np.float64}
    for name, V, F in cases:
        noisy, _ = add_mixed_noise(V, F, impulse_ratio=0.2, sigma=0.2, amplitude=1.0, seed=0)
        topo = build_topology(F, len(V))
        Sn = normalize(noisy, *component_normalization(noisy, topo))
        # the surface frame's coordinates, solved as they are: a field with no normalisation of its own
        dn = Denoiser(topo, **common, normalize=False)
        for model, mkw in SCHEDULE_MODELS.items():
            # a long, tight reference run: 20 APG steps per outer iteration, σ up to 1e4
            ref = dn.denoise_field(Sn, **mkw, tol=1e-9, max_outer=2000,
                                   schedule=Schedule("reference", 1.0, 1.3, 0.0, 20, 1e4))
            e_ref = min(ref.energy)
            for sname, sched in schedules.items():
                hist = []
                dn.denoise_field(Sn, **mkw, tol=1e-30, max_outer=400 if sched.growth > 1 else 200, schedule=sched,
                                 callback=lambda info: hist.append(info["energy"]) or (info["energy"] - e_ref) / e_ref < 1e-3)
                gaps = [(e - e_ref) / e_ref for e in hist]
                k = next((i for i, g in enumerate(gaps) if g < 1e-3), None)
                out.append({"mesh": name, "n": len(V), "model": model, "schedule": sname, "reference_energy": e_ref,
                            "apg_iterations_to_1e-3": None if k is None else (k + 1) * sched.inner_iters,
                            "final_gap": gaps[-1]})
    return out


def schedule_table(records) -> str:
    rows = ["| mesh | n | model | schedule | APG iterations (= W/Wᵀ pairs) | final gap |", "|---|---|---|---|---|---|"]
    for r in records:
        rows.append(f"| {r['mesh']} | {r['n']} | {r['model']} | {r['schedule']} | "
                    f"{r['apg_iterations_to_1e-3']} | {r['final_gap']:.1e} |")
    return "\n".join(rows)


# --------------------------------------------------------------------------- driver


def available_backends():
    from .backends import opencl as ob
    from .backends import warp as wb

    out = [("numpy", None), ("warp", "cpu")]
    if wb.cuda_available():
        out.append(("warp", "cuda:0"))
    if ob.available():
        out.append(("opencl", None))
    return out


#: What ``--quick`` measures: a smoke run of under a minute on two cores. Two small tori (the
#: scaling line needs two sizes), short fixed-iteration solves, small bandwidth arrays and a
#: small ordering mesh; no compile-time subprocesses and no σ-schedule study (each takes minutes).
QUICK = {"tori": [(100, 100), (250, 160)], "repeats": 2, "full_iters": 20, "triad_n": 2_000_000, "ordering": (100, 100)}


def _records_table(records) -> list[str]:
    """One line per throughput record, under a header."""
    lines = [f"  {'backend':<15} {'mesh':<18} {'n':>8} {'APG iter':>10} {'W':>9} {'Wᵀ':>9} {'GB/s':>7} {'PD iter':>10} "
             f"{'denoise':>9}"]
    for r in records:
        den = f"{r['denoise_fixed_s']:.2f} s" if "denoise_fixed_s" in r else "–"
        lines.append(f"  {r['backend'] + '/' + r['device']:<15} {r['mesh']:<18} {r['n']:>8} {r['apg_iter_ms']:>7.2f} ms "
                     f"{r['analysis_ms']:>6.2f} ms {r['adjoint_ms']:>6.2f} ms {r['apg_gbps']:>7.2f} "
                     f"{r['pd_iter_ms']:>7.2f} ms {den:>9}")
    return lines


def run(out_dir, *, quick: bool = False, meshes_dir=None, echo=print) -> dict:
    """Run the benchmark and write ``throughput_{quick,full}.{json,md,png}`` into ``out_dir``;
    ``echo`` receives one readable line at a time (tables, never raw records)."""
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meshes_dir = Path(meshes_dir) if meshes_dir else None
    repeats = QUICK["repeats"] if quick else 5
    triad = {"n": QUICK["triad_n"], "repeats": QUICK["repeats"]} if quick else {}
    info = machine()
    echo(f"machine: {info.get('cpu', info['machine'])}, {info['cores']} cores, GPU: {info['gpu']}, Python {info['python']}")
    result = {"machine": info, "quick": quick, "records": []}
    result["triad_gbps"] = {"numpy_1_thread": triad_numpy(**triad), "opencl_all_threads": triad_opencl(**triad)}
    pairs = available_backends()
    for be, dev in pairs:
        if be == "warp" and dev and dev.startswith("cuda"):
            result["triad_gbps"][f"copy_{dev}"] = copy_bandwidth_warp(dev, **({"n": 10 * QUICK["triad_n"]} if quick else {}))
    labels = {"numpy_1_thread": "NumPy triad (1 thread)", "opencl_all_threads": "OpenCL triad (all threads)"}
    echo("bandwidth baselines: " + ", ".join(
        f"{labels.get(k, k.replace('_', ' '))} " + ("–" if v is None else f"{v:.2f} GB/s")
        for k, v in result["triad_gbps"].items()))
    if quick:
        meshes = []
        for nu, nv in QUICK["tori"]:
            V, F = torus(nu, nv)
            meshes.append((f"torus_{len(V) // 1000}k", V, F))
    else:
        meshes = bench_meshes(quick, meshes_dir)
    echo("throughput (float32; NumPy float64; medians):")
    for name, V, F in meshes:
        t = time.perf_counter()
        topo = build_topology(F, len(V))
        tb = time.perf_counter() - t
        result.setdefault("topology_s", {})[name] = {"n": len(V), "seconds": tb}
        recs = []
        for be, dev in pairs:
            if be == "numpy" and len(V) > 1_100_000:
                continue
            full_iters = QUICK["full_iters"] if quick else (100 if len(V) <= 1_100_000 else 50)
            rec = measure_backend(be, dev, name, topo, V, dtype=np.float32, repeats=repeats, full_iters=full_iters)
            result["records"].append(rec)
            recs.append(rec)
        table = _records_table(recs)
        if name == meshes[0][0]:
            echo(table[0])
        for line in table[1:]:
            echo(line)
        echo(f"  {'':<15} {name}: topology built in {tb:.2f} s")
    # ordering and compile times
    Vo, Fo = torus(*QUICK["ordering"]) if quick else torus(1250, 800)
    result["ordering"] = {}
    for be, dev in pairs:
        if be == "numpy":
            continue
        result["ordering"][f"{be}/{dev or 'default'}"] = ordering(be, dev, np.float32, Vo, Fo, repeats)
    result["ordering_n"] = len(Vo)
    echo(f"vertex numbering (n = {len(Vo)}, ms per APG iteration):")
    for be, row in result["ordering"].items():
        echo(f"  {be:<15} " + "   ".join(f"{label}: {ms:.2f}" for label, ms in row.items()))
    if quick:
        result["compile"], result["schedules"] = {}, []
        echo("kernel compile times and σ schedules: skipped in a quick run")
    else:
        result["compile"] = compile_times()
        echo("kernel modules (s):")
        for k, v in result["compile"].items():
            echo(f"  {k:<15} first compile {v['first_compile_s']:.2f}   cached load {v['cached_load_s']:.2f}")
        result["schedules"] = schedule_efficiency(meshes_dir, quick)
        echo("σ schedules, APG iterations to a relative energy gap of 1e-3:")
        for r in result["schedules"]:
            echo(f"  {r['mesh']} (n = {r['n']}), {r['model']}, {r['schedule']}: {r['apg_iterations_to_1e-3']} "
                 f"iterations, final gap {r['final_gap']:.1e}")
    result["peak_rss_mb"] = peak_rss_mb()
    write_reports(result, out_dir)
    tag = "quick" if quick else "full"
    echo(f"wrote throughput_{tag}.json, .md and .png to {out_dir} in {time.perf_counter() - t_start:.1f} s "
         f"(peak RSS {result['peak_rss_mb']:.0f} MB)")
    return result


def write_reports(result: dict, out_dir: Path) -> None:
    tag = "quick" if result["quick"] else "full"
    from .io import json_text

    (out_dir / f"throughput_{tag}.json").write_text(json_text(result))
    m = result["machine"]
    tri = result["triad_gbps"]
    lines = [f"# Throughput ({tag} run)", "",
             f"Machine: {m.get('cpu', '?')}, {m['cores']} cores, GPU: {m['gpu']}, Python {m['python']}.",
             f"Bandwidth measured in the same run: NumPy triad (1 thread) {tri['numpy_1_thread']:.2f} GB/s"
             + (f", OpenCL triad (all threads) {tri['opencl_all_threads']:.2f} GB/s" if tri.get("opencl_all_threads") else "")
             + "".join(f", {k} {v:.1f} GB/s" for k, v in tri.items() if k.startswith("copy_")) + ".",
             "", "Times are medians; float32 for the fast backends, float64 for NumPy. GB/s uses the bytes-moved model in "
             "`warpframe/benchmark.py` (compulsory traffic in float32: 468 B per vertex and APG iteration, 516 B per "
             "primal-dual iteration, the default solver's).", ""]
    ref = {}
    for r in result["records"]:
        if r["backend"] == "numpy":
            ref[r["mesh"]] = r["apg_iter_ms"]
    hdr = ["mesh", "n", "backend", "APG iter (ms)", "W (ms)", "Wᵀ (ms)", "denoise, 100 iters (s)", "GB/s", "of baseline",
           "PD iter (ms)", "PD GB/s", "PD of baseline", "speed-up vs NumPy", "Mvertex-iter/s", "device B/vertex"]
    lines += ["| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    for r in result["records"]:
        base = tri["numpy_1_thread"] if r["backend"] in ("numpy", "warp") and r["device"] == "cpu" else tri.get("opencl_all_threads")
        if r["device"].startswith("cuda"):
            base = tri.get(f"copy_{r['device']}")
        frac = f"{100 * r['apg_gbps'] / base:.0f} %" if base else "–"
        pd_frac = f"{100 * r['pd_gbps'] / base:.0f} %" if base and "pd_gbps" in r else "–"
        pd = f"{r['pd_iter_ms']:.2f} | {r['pd_gbps']:.2f}" if "pd_gbps" in r else "– | –"
        sp = f"{ref[r['mesh']] / r['apg_iter_ms']:.1f}×" if r["mesh"] in ref and r["backend"] != "numpy" else ("1.0×" if r["backend"] == "numpy" else "–")
        den = f"{r['denoise_fixed_s']:.2f}" if "denoise_fixed_s" in r else "–"
        if "denoise_fixed_iters" in r and r["denoise_fixed_iters"] != 100:
            den += f" ({r['denoise_fixed_iters']} it)"
        dev = f"{r['backend']}/{r['device']}"
        lines.append(f"| {r['mesh']} | {r['n']} | {dev} | {r['apg_iter_ms']:.2f} | {r['analysis_ms']:.2f} | {r['adjoint_ms']:.2f} | "
                     f"{den} | {r['apg_gbps']:.2f} | {frac} | {pd} | {pd_frac} | {sp} | "
                     f"{r['vertex_iters_per_s'] / 1e6:.1f} | "
                     f"{r.get('device_bytes_per_vertex', float('nan')):.0f} |")
    lines += ["", "Baseline for the fraction: NumPy/Warp CPU against the one-thread triad (Warp's CPU backend runs one "
              "thread), OpenCL against the all-thread triad, CUDA against the device copy.", ""]
    # scaling
    for be in sorted({(r["backend"], r["device"]) for r in result["records"]}):
        rs = sorted([r for r in result["records"] if (r["backend"], r["device"]) == be and r["mesh"].startswith("torus")], key=lambda r: r["n"])
        if len(rs) >= 2:
            a, b = rs[1] if len(rs) > 2 else rs[0], rs[-1]
            slope = (b["apg_iter_ms"] / a["apg_iter_ms"]) / (b["n"] / a["n"])
            lines.append(f"- Scaling {be[0]}/{be[1]}: time per APG iteration from n = {a['n']} to {b['n']} grows "
                         f"{b['apg_iter_ms'] / a['apg_iter_ms']:.1f}× for {b['n'] / a['n']:.1f}× the vertices ({slope:.2f}× of linear).")
    lines += ["", f"## Vertex numbering (n = {result['ordering_n']}, ms per APG iteration)", "",
              "| backend | " + " | ".join(next(iter(result["ordering"].values())).keys()) + " | random/generated with RCM |",
              "|---|" + "---|" * (len(next(iter(result["ordering"].values()))) + 1)]
    for be, row in result["ordering"].items():
        vals = list(row.values())
        lines.append(f"| {be} | " + " | ".join(f"{v:.2f}" for v in vals) + f" | {vals[1] / vals[0]:.2f}× |")
    lines += ["", "## Kernel modules: compile and load (s)", "", "| module | first compile | cached load |", "|---|---|---|"]
    for k, v in result["compile"].items():
        lines.append(f"| {k} | {v['first_compile_s']:.2f} | {v['cached_load_s']:.2f} |")
    lines += ["", "## σ schedules: APG iterations to a relative energy gap of 1e-3 (20 % impulses)", "",
              schedule_table(result["schedules"])]
    lines += ["", "## Topology build (s)", "", "| mesh | n | seconds |", "|---|---|---|"]
    for k, v in result["topology_s"].items():
        lines.append(f"| {k} | {v['n']} | {v['seconds']:.2f} |")
    lines += ["", f"Peak host RSS of the benchmark process: {result['peak_rss_mb']:.0f} MB."]
    (out_dir / f"throughput_{tag}.md").write_text("\n".join(lines) + "\n")
    _plot(result, out_dir / f"throughput_{tag}.png")


def _plot(result, path):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for be in sorted({(r["backend"], r["device"]) for r in result["records"]}):
        rs = sorted([r for r in result["records"] if (r["backend"], r["device"]) == be and r["mesh"].startswith("torus")], key=lambda r: r["n"])
        if rs:
            ax.loglog([r["n"] for r in rs], [r["vertex_iters_per_s"] for r in rs], "o-", label=f"{be[0]}/{be[1]}")
    ax.set_xlabel("vertices")
    ax.set_ylabel("vertex-iterations per second")
    ax.set_title("APG throughput")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
