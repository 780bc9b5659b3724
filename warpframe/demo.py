"""The built-in demo: procedural meshes, the paper's mixed noise, warpframe against Taubin."""

from __future__ import annotations

import time
from pathlib import Path

from . import meshes
from .metrics import normal_error, snr
from .noise import add_mixed_noise

#: The demo's noise: 20 % impulses uniform in ±2 mean edge lengths, Gaussian σ = 0.3 edges.
NOISE = {"impulse_ratio": 0.2, "sigma": 0.3, "amplitude": 2.0, "scale": "edge"}


def demo_meshes():
    """[(name, vertices, faces)]: the paper's Ω1 offset sphere and a sharp-edged CAD part."""
    V1, F1 = meshes.omega1(5)
    V2, F2 = meshes.cad_part(28)
    return [("omega1", V1, F1), ("cad_part", V2, F2)]


def run_demo(out_dir, *, backend: str = "auto", device=None, force: bool = False, seed: int = 0) -> list[dict]:
    """Run the demo, write PLYs and ``demo.png`` into ``out_dir``, and return the table rows."""
    import trimesh

    from .api import denoise_mesh
    from .io import check_output, save_mesh
    from .render import render_grid

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = ["clean", "noisy", "warpframe", "taubin"]
    todo = [out / f"{m}_{k}.ply" for m, _, _ in demo_meshes() for k in names] + [out / "demo.png"]
    for p in todo:  # refuse before doing any work
        check_output(p, force=force)
    rows, grid, titles = [], [], []
    for name, V, F in demo_meshes():
        clean = trimesh.Trimesh(V, F, process=False)
        noisy_V, _ = add_mixed_noise(V, F, seed=seed, **NOISE)
        noisy = trimesh.Trimesh(noisy_V, F, process=False)
        t = time.perf_counter()
        ours, res = denoise_mesh(noisy, backend=backend, device=device, return_result=True)
        t_ours = time.perf_counter() - t
        taubin = noisy.copy()
        t = time.perf_counter()
        trimesh.smoothing.filter_taubin(taubin)
        t_taubin = time.perf_counter() - t
        for label, m, secs in [("noisy", noisy, 0.0), ("warpframe", ours, t_ours), ("trimesh Taubin", taubin, t_taubin)]:
            rows.append({"mesh": name, "vertices": len(V), "method": label, "snr": snr(m.vertices, V),
                         "theta": normal_error(m.vertices, F, V), "seconds": secs})
        rows[-2]["backend"] = res.backend
        for k, m in zip(names, [clean, noisy, ours, taubin]):
            save_mesh(m, out / f"{name}_{k}.ply", force=force)
        grid.append([(clean.vertices, F), (noisy.vertices, F), (ours.vertices, F), (taubin.vertices, F)])
        titles.append([f"{name}: clean", "noisy", "warpframe", "trimesh Taubin"])
    render_grid(grid, out / "demo.png", titles=titles, size=3.6)
    return rows


def format_table(rows) -> str:
    lines = [f"{'mesh':<10} {'vertices':>8}  {'method':<16} {'SNR (dB)':>9} {'θ (deg)':>8} {'time (s)':>9}"]
    for r in rows:
        lines.append(f"{r['mesh']:<10} {r['vertices']:>8}  {r['method']:<16} {r['snr']:>9.2f} {r['theta']:>8.2f} {r['seconds']:>9.2f}")
    return "\n".join(lines)


__all__ = ["run_demo", "format_table", "demo_meshes", "NOISE"]
